//! Helpers of the candidate search at processing scale: area downscaling and the scan for
//! regions that hold foreground.

use opencv::core::{Mat, Size};
use opencv::imgproc;
use opencv::prelude::*;

use crate::blobs::PixelRect;

/// Tile size of the foreground scan, processing pixels.
pub const TILE: usize = 16;

/// Rectangles (processing pixels) around 8-connected groups of tiles holding foreground,
/// grown by one pixel for the dilation that follows.
pub fn active_regions(mask: &[u8], w: usize, h: usize, tile: usize) -> Vec<PixelRect> {
    let (tw, th) = (w.div_ceil(tile), h.div_ceil(tile));
    let mut active = vec![false; tw * th];
    for y in 0..h {
        let row = &mask[y * w..(y + 1) * w];
        let ty = y / tile;
        for (tx, chunk) in row.chunks(tile).enumerate() {
            if !active[ty * tw + tx] && chunk.iter().any(|&b| b != 0) {
                active[ty * tw + tx] = true;
            }
        }
    }
    let mut seen = vec![false; tw * th];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for start in 0..tw * th {
        if !active[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        while let Some(i) = stack.pop() {
            let (tx, ty) = (i % tw, i / tw);
            x0 = x0.min(tx);
            y0 = y0.min(ty);
            x1 = x1.max(tx);
            y1 = y1.max(ty);
            for ny in ty.saturating_sub(1)..=(ty + 1).min(th - 1) {
                for nx in tx.saturating_sub(1)..=(tx + 1).min(tw - 1) {
                    let j = ny * tw + nx;
                    if active[j] && !seen[j] {
                        seen[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        let px0 = (x0 * tile).saturating_sub(1);
        let py0 = (y0 * tile).saturating_sub(1);
        let px1 = ((x1 + 1) * tile + 1).min(w);
        let py1 = ((y1 + 1) * tile + 1).min(h);
        out.push(PixelRect {
            x: px0 as i32,
            y: py0 as i32,
            w: (px1 - px0) as i32,
            h: (py1 - py0) as i32,
        });
    }
    out
}

/// Size of the processing image for `div` (repeated halving rounds down).
pub fn small_size(w: i32, h: i32, div: i32) -> (i32, i32) {
    let (mut w, mut h, mut d) = (w, h, div);
    while d > 1 {
        w /= 2;
        h /= 2;
        d /= 2;
    }
    (w.max(1), h.max(1))
}

/// Area-average downscale by `div` (a power of two) through repeated halving: OpenCV's
/// INTER_AREA has a fast path for exact halves (~0.1 ms at 1440×1080).
pub fn downscale(src: &Mat, div: i32, tmp: &mut Mat, dst: &mut Mat) -> opencv::Result<()> {
    if div <= 1 {
        src.copy_to(dst)?;
        return Ok(());
    }
    let mut d = div;
    let mut first = true;
    while d > 1 {
        let from: &Mat = if first { src } else { dst };
        let size = Size::new((from.cols() / 2).max(1), (from.rows() / 2).max(1));
        imgproc::resize(from, tmp, size, 0.0, 0.0, imgproc::INTER_AREA)?;
        std::mem::swap(tmp, dst);
        first = false;
        d /= 2;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn active_regions_group_touching_tiles() {
        let (w, h) = (100, 60);
        let mut m = vec![0u8; w * h];
        m[5 * w + 5] = 255; // tile (0,0)
        m[20 * w + 17] = 255; // tile (1,1): diagonal neighbour, same group
        m[50 * w + 90] = 255; // far away
        let r = active_regions(&m, w, h, 16);
        assert_eq!(r.len(), 2);
        assert_eq!(
            r[0],
            PixelRect {
                x: 0,
                y: 0,
                w: 33,
                h: 33
            }
        );
        assert_eq!(
            r[1],
            PixelRect {
                x: 79,
                y: 47,
                w: 18,
                h: 13
            }
        );
        assert!(active_regions(&vec![0u8; w * h], w, h, 16).is_empty());
    }

    #[test]
    fn halving_matches_a_box_average_and_sizes_round_down() {
        assert_eq!(small_size(1441, 1081, 4), (360, 270));
        assert_eq!(small_size(100, 50, 1), (100, 50));
        let data: Vec<u8> = (0..64u32).map(|i| (i * 4) as u8).collect();
        let src = Mat::new_rows_cols_with_data(8, 8, &data)
            .unwrap()
            .try_clone()
            .unwrap();
        let (mut tmp, mut dst) = (Mat::default(), Mat::default());
        downscale(&src, 4, &mut tmp, &mut dst).unwrap();
        assert_eq!((dst.cols(), dst.rows()), (2, 2));
        // Top-left 4x4 block: mean of (r*8 + c)*4 for r, c < 4 = 4 * (8*1.5 + 1.5) = 54.
        assert_eq!(*dst.at_2d::<u8>(0, 0).unwrap(), 54);
    }
}
