//! Full-resolution measurement of objects inside a region of interest.
//!
//! The centroid and area are estimated from the difference to the background reference,
//! not from a binary mask: interior pixels count fully, boundary pixels count by the share of
//! the object's contrast they show (their coverage), with the sign of the object's contrast,
//! so sensor noise around the object averages out instead of biasing area and centroid.
//! This is what makes sub-pixel centroids and ≤ 10 % area errors possible on 20-pixel drones.
//! The background may be a little stale (it is refreshed band by band, and not at all under
//! the tracked drone): the median difference on the region's outer ring, which is background,
//! is taken as a local offset (exposure drift) and removed first.
//!
//! Darker and brighter-than-background pixels form separate objects. That keeps a drone apart
//! from its ghost (where the background still holds an old image of it, the difference has
//! the opposite sign) and lets a ghost be recognised: its pixels look like their surroundings
//! in the current frame. Ghost pixels are handed back so the background can be healed there.

use opencv::core::{Mat, Point, Scalar, Size, BORDER_CONSTANT, CV_32S};
use opencv::imgproc;
use opencv::prelude::*;

use super::blobs::{Blob, PixelRect};
use super::mask::IgnoreMask;
use super::settings::Polarity;

/// Thresholds and rules of the measurement.
#[derive(Debug, Clone, Copy)]
pub struct MeasureParams {
    /// Threshold floor, grey levels.
    pub threshold_min: f64,
    /// Threshold as a multiple of the noise σ.
    pub threshold_k: f64,
    /// Global full-resolution noise σ estimate, grey levels.
    pub noise_sigma: f64,
    /// Above-threshold pixels closer than this many pixels are one object.
    pub merge_px: u32,
    pub polarity: Polarity,
}

/// Reusable buffers (avoid allocating per ROI).
#[derive(Default)]
pub struct MeasureScratch {
    signed: Vec<f32>,
    above: Vec<u8>,
    ring: Vec<i16>,
    values: Vec<i16>,
    core: Vec<f32>,
    dilated: Mat,
    labels: Mat,
    stats: Mat,
    centroids: Mat,
}

/// What one region holds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RoiMeasurement {
    /// Objects, full-resolution pixels.
    pub blobs: Vec<Blob>,
    /// Pixels (x, y) of ghosts that already look like background in this frame: the
    /// background should take the current frame there.
    pub heal: Vec<(i32, i32)>,
}

/// Width of the ring that estimates the local offset and noise, pixels.
const RING: usize = 2;
/// A component whose pixels differ from the ring (in the current frame) by less than this
/// share of its difference to the background is a ghost.
const GHOST_SHARE: f64 = 0.35;
/// Marks in `above`.
const DARK: u8 = 1;
const BRIGHT: u8 = 2;

/// Median of integers, interpolated within the median's unit bin (a sub-integer estimate
/// of the median of the underlying continuous values).
fn interpolated_median(v: &mut [i16]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable(mid);
    let m = *m;
    let below = v.iter().filter(|&&x| x < m).count() as f64;
    let at = v.iter().filter(|&&x| x == m).count().max(1) as f64;
    m as f64 - 0.5 + (v.len() as f64 / 2.0 - below) / at
}

/// Measure the objects in `rect` of `frame` against `background` (both CV_8UC1, same size).
pub fn measure_roi(
    frame: &Mat,
    background: &Mat,
    rect: PixelRect,
    p: &MeasureParams,
    ignore: Option<&IgnoreMask>,
    s: &mut MeasureScratch,
) -> opencv::Result<RoiMeasurement> {
    let mut out = RoiMeasurement::default();
    let (w, h) = (rect.w as usize, rect.h as usize);
    if w < 2 * RING + 3 || h < 2 * RING + 3 {
        return Ok(out);
    }
    let stride = frame.cols() as usize;
    let fb = frame.data_bytes()?;
    let bb = background.data_bytes()?;
    s.ring.clear();
    s.values.clear();
    for r in 0..h {
        let off = (rect.y as usize + r) * stride + rect.x as usize;
        let (fr, br) = (&fb[off..off + w], &bb[off..off + w]);
        let edge_row = r < RING || r + RING >= h;
        for c in 0..w {
            if edge_row || c < RING || c + RING >= w {
                s.ring.push(fr[c] as i16 - br[c] as i16);
                s.values.push(fr[c] as i16);
            }
        }
    }
    let offset = interpolated_median(&mut s.ring);
    let ring_value = interpolated_median(&mut s.values);
    let oi = offset.round() as i16;
    for d in s.ring.iter_mut() {
        *d = (*d - oi).abs();
    }
    let ring_sigma = if s.ring.len() >= 16 {
        interpolated_median(&mut s.ring).max(0.0) / 0.6745
    } else {
        0.0
    };
    let sigma = p.noise_sigma.max(ring_sigma);
    let thr = p.threshold_min.max(p.threshold_k * sigma) as f32;
    let off = offset as f32;
    s.signed.clear();
    s.above.clear();
    s.above.resize(w * h, 0);
    let (mut any_dark, mut any_bright) = (false, false);
    let (want_dark, want_bright) = match p.polarity {
        Polarity::Any => (true, true),
        Polarity::Dark => (true, false),
        Polarity::Bright => (false, true),
    };
    for r in 0..h {
        let o = (rect.y as usize + r) * stride + rect.x as usize;
        let (fr, br) = (&fb[o..o + w], &bb[o..o + w]);
        for c in 0..w {
            let d = fr[c] as f32 - br[c] as f32 - off;
            s.signed.push(d);
            let mark = if d < -thr && want_dark {
                DARK
            } else if d > thr && want_bright {
                BRIGHT
            } else {
                continue;
            };
            if ignore.is_none_or(|m| m.keeps(rect.x + c as i32, rect.y + r as i32)) {
                s.above[r * w + c] = mark;
                any_dark |= mark == DARK;
                any_bright |= mark == BRIGHT;
            }
        }
    }
    let k = 2 * p.merge_px as i32 + 1;
    let kernel =
        imgproc::get_structuring_element(imgproc::MORPH_RECT, Size::new(k, k), Point::new(-1, -1))?;
    for (mark, present) in [(DARK, any_dark), (BRIGHT, any_bright)] {
        if !present {
            continue;
        }
        let only: Vec<u8> = s
            .above
            .iter()
            .map(|&a| if a == mark { 255 } else { 0 })
            .collect();
        let only = Mat::new_rows_cols_with_data(h as i32, w as i32, &only)?;
        imgproc::dilate(
            &only,
            &mut s.dilated,
            &kernel,
            Point::new(-1, -1),
            1,
            BORDER_CONSTANT,
            Scalar::all(0.0),
        )?;
        // BBDT: about 3x faster than OpenCV 4.6's default for 8-connectivity.
        let n = imgproc::connected_components_with_stats_with_algorithm(
            &s.dilated,
            &mut s.labels,
            &mut s.stats,
            &mut s.centroids,
            8,
            CV_32S,
            imgproc::CCL_GRANA,
        )?;
        let labels = s.labels.data_typed::<i32>()?;
        for l in 1..n {
            let st = |k| s.stats.at_2d::<i32>(l, k).map(|&v| v as usize);
            let part = Component {
                signed: &s.signed,
                above: &s.above,
                mark,
                labels,
                w,
                h,
                label: l,
                bbox: (
                    st(imgproc::CC_STAT_LEFT)?,
                    st(imgproc::CC_STAT_TOP)?,
                    st(imgproc::CC_STAT_WIDTH)?,
                    st(imgproc::CC_STAT_HEIGHT)?,
                ),
            };
            let Some(b) = part.measure(&mut s.core, rect) else {
                continue;
            };
            // A ghost looks like its surroundings in the current frame.
            let frame_contrast = part.frame_contrast(fb, stride, rect, ring_value, &mut s.values);
            if frame_contrast < GHOST_SHARE * b.contrast {
                let tol = (3.0 * sigma).max(6.0);
                part.background_like(fb, stride, rect, ring_value, tol, &mut out.heal);
            } else {
                out.blobs.push(b);
            }
        }
    }
    Ok(out)
}

/// One connected component of one polarity: its pixels are those of `labels == label` (the
/// dilated support); `above == mark` marks its above-threshold ones.
struct Component<'a> {
    signed: &'a [f32],
    above: &'a [u8],
    mark: u8,
    labels: &'a [i32],
    w: usize,
    h: usize,
    label: i32,
    bbox: (usize, usize, usize, usize),
}

impl Component<'_> {
    fn is_above(&self, r: usize, c: usize) -> bool {
        self.above[r * self.w + c] == self.mark
    }

    /// Above threshold with all 8 neighbours above threshold: fully covered.
    fn interior(&self, r: usize, c: usize) -> bool {
        self.is_above(r, c)
            && r > 0
            && c > 0
            && r + 1 < self.h
            && c + 1 < self.w
            && (r - 1..=r + 1).all(|rr| (c - 1..=c + 1).all(|cc| self.is_above(rr, cc)))
    }

    fn pixels(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        let (bx, by, bw, bh) = self.bbox;
        (by..by + bh)
            .flat_map(move |r| (bx..bx + bw).map(move |c| (r, c)))
            .filter(|&(r, c)| self.labels[r * self.w + c] == self.label)
    }

    /// |median current-frame value of the above-threshold pixels − `ring_value`|, grey levels.
    fn frame_contrast(
        &self,
        fb: &[u8],
        stride: usize,
        rect: PixelRect,
        ring_value: f64,
        buf: &mut Vec<i16>,
    ) -> f64 {
        buf.clear();
        for (r, c) in self.pixels() {
            if self.is_above(r, c) {
                buf.push(fb[(rect.y as usize + r) * stride + rect.x as usize + c] as i16);
            }
        }
        (interpolated_median(buf) - ring_value).abs()
    }

    /// Support pixels whose current value is within `tol` of `ring_value`, image coordinates.
    fn background_like(
        &self,
        fb: &[u8],
        stride: usize,
        rect: PixelRect,
        ring_value: f64,
        tol: f64,
        out: &mut Vec<(i32, i32)>,
    ) {
        for (r, c) in self.pixels() {
            let v = fb[(rect.y as usize + r) * stride + rect.x as usize + c] as f64;
            if (v - ring_value).abs() <= tol {
                out.push((rect.x + c as i32, rect.y + r as i32));
            }
        }
    }

    fn measure(&self, core: &mut Vec<f32>, rect: PixelRect) -> Option<Blob> {
        let sign: f32 = if self.mark == DARK { -1.0 } else { 1.0 };
        let (mut pixels, mut peak) = (0u32, 0.0f32);
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        core.clear();
        for (r, c) in self.pixels() {
            if !self.is_above(r, c) {
                continue;
            }
            let d = self.signed[r * self.w + c] * sign;
            pixels += 1;
            x0 = x0.min(c);
            y0 = y0.min(r);
            x1 = x1.max(c);
            y1 = y1.max(r);
            peak = peak.max(d);
            if self.interior(r, c) {
                core.push(d);
            }
        }
        if pixels == 0 {
            return None;
        }
        let contrast = if core.is_empty() {
            peak
        } else {
            let mid = core.len() / 2;
            *core.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1
        } as f64;
        if contrast <= 0.0 {
            return None;
        }
        let inv = 1.0 / contrast;
        let (mut a_sum, mut au, mut av) = (0.0, 0.0, 0.0);
        for (r, c) in self.pixels() {
            let i = r * self.w + c;
            // Pixels above threshold with the other sign belong to another object.
            if self.above[i] != 0 && self.above[i] != self.mark {
                continue;
            }
            let a = if self.interior(r, c) {
                1.0
            } else {
                // Unclamped below: noise around the object averages to zero.
                ((self.signed[i] * sign) as f64 * inv).clamp(-1.0, 1.0)
            };
            a_sum += a;
            au += a * (c as f64 + 0.5);
            av += a * (r as f64 + 0.5);
        }
        if a_sum <= 0.0 {
            return None;
        }
        Some(Blob {
            u: rect.x as f64 + au / a_sum,
            v: rect.y as f64 + av / a_sum,
            area: a_sum,
            pixels,
            x: rect.x + x0 as i32,
            y: rect.y + y0 as i32,
            w: (x1 - x0 + 1) as i32,
            h: (y1 - y0 + 1) as i32,
            contrast,
            polarity: sign as i8,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{Rect, CV_8UC1};

    #[test]
    fn interpolated_median_resolves_sub_integer_offsets() {
        // 60 % zeros, 40 % ones: the continuous median lies inside the zero bin.
        let mut v: Vec<i16> = std::iter::repeat_n(0, 60)
            .chain(std::iter::repeat_n(1, 40))
            .collect();
        let m = interpolated_median(&mut v);
        assert!((m - (-0.5 + 50.0 / 60.0)).abs() < 1e-12, "{m}");
        assert_eq!(interpolated_median(&mut []), 0.0);
    }

    #[test]
    fn offset_and_noise_come_from_the_ring() {
        // A 9x9 dark square in a 31x31 region, background offset by +3 grey levels.
        let (w, h) = (31, 31);
        let bg = Mat::new_rows_cols_with_default(h, w, CV_8UC1, Scalar::all(100.0)).unwrap();
        let mut f = Mat::new_rows_cols_with_default(h, w, CV_8UC1, Scalar::all(103.0)).unwrap();
        Mat::roi_mut(&mut f, Rect::new(11, 11, 9, 9))
            .unwrap()
            .set_to(&Scalar::all(23.0), &opencv::core::no_array())
            .unwrap();
        let p = MeasureParams {
            threshold_min: 10.0,
            threshold_k: 4.0,
            noise_sigma: 1.0,
            merge_px: 2,
            polarity: Polarity::Any,
        };
        let mut s = MeasureScratch::default();
        let m = measure_roi(&f, &bg, PixelRect { x: 0, y: 0, w, h }, &p, None, &mut s).unwrap();
        assert_eq!(m.blobs.len(), 1);
        assert!(m.heal.is_empty());
        let b = m.blobs[0];
        assert!((b.area - 81.0).abs() < 1e-6, "{b:?}");
        assert!((b.u - 15.5).abs() < 1e-9 && (b.v - 15.5).abs() < 1e-9);
        assert_eq!((b.polarity, b.contrast), (-1, 80.0));
    }

    #[test]
    fn object_and_its_ghost_are_told_apart() {
        // The background still shows the object at its old place (x 4..10); it has moved to
        // x 14..20. The old place is brighter than the background now but looks like sky.
        let (w, h) = (31, 21);
        let mut bg = Mat::new_rows_cols_with_default(h, w, CV_8UC1, Scalar::all(200.0)).unwrap();
        Mat::roi_mut(&mut bg, Rect::new(4, 7, 7, 7))
            .unwrap()
            .set_to(&Scalar::all(60.0), &opencv::core::no_array())
            .unwrap();
        let mut f = Mat::new_rows_cols_with_default(h, w, CV_8UC1, Scalar::all(200.0)).unwrap();
        Mat::roi_mut(&mut f, Rect::new(14, 7, 7, 7))
            .unwrap()
            .set_to(&Scalar::all(60.0), &opencv::core::no_array())
            .unwrap();
        let p = MeasureParams {
            threshold_min: 10.0,
            threshold_k: 4.0,
            noise_sigma: 1.0,
            merge_px: 2,
            polarity: Polarity::Any,
        };
        let mut s = MeasureScratch::default();
        let m = measure_roi(&f, &bg, PixelRect { x: 0, y: 0, w, h }, &p, None, &mut s).unwrap();
        assert_eq!(m.blobs.len(), 1, "{:?}", m.blobs);
        assert!(
            (m.blobs[0].u - 17.5).abs() < 1e-9 && (m.blobs[0].area - 49.0).abs() < 1e-9,
            "{:?}",
            m.blobs[0]
        );
        assert!(m.heal.contains(&(7, 10)) && !m.heal.contains(&(17, 10)));
    }
}
