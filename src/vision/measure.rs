//! Full-resolution measurement of objects inside a region of interest.
//!
//! The centroid and area are estimated from the difference to the background reference,
//! not from a binary mask: interior pixels count fully, boundary pixels count by the share of
//! the object's contrast they show (their coverage), with the sign of the object's contrast,
//! so sensor noise around the object averages out instead of biasing area and centroid.
//! This is what makes sub-pixel centroids and ≤ 10 % area errors possible on 20-pixel drones.
//!
//! A second area, the *silhouette* that ranging uses, fixes two biases of that one (both
//! measured against the renderer's true coverage on the default flight, see `Blob`):
//! - Coverage from the compositing equation `frame = α·object + (1 − α)·background` with the
//!   object's own grey (median of its interior) and *each pixel's* background value. A dark
//!   drone in front of a tree differs from it by 10–25 grey levels where it differs from the
//!   sky by 160; one object-wide contrast counts its pixels over the tree as 10 % covered
//!   (the default landing's pad arrival read 25–30 % short). Where the background is as dark
//!   (bright) as the object, α cannot be told and the object-wide contrast is used.
//! - A pixel counts as fully covered only when it and its 8 neighbours all show ≥ 75 %
//!   coverage. "Above the detection threshold with all neighbours above it" (a few per cent
//!   of the contrast) is no test of full cover: a thin arm or an edge-on rotor disc one or two
//!   pixels wide passes it while covering half of each pixel, so small blobs read big. The
//!   object's grey is taken again over the pixels first found ≥ 90 % covered, for the same
//!   reason.
//!
//! The tracker keeps the first area and its centroid: when it used the silhouette's (area and
//! centroid), one seed of the northwest scenario lost the drone to a foliage track at the
//! landing's start, with the same frames tracked fine on the first area (why was not found).
//!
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

use super::mask::IgnoreMask;
use super::settings::Polarity;
use crate::blobs::{Blob, PixelRect};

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
    grey: Vec<u8>,
    above: Vec<u8>,
    ring: Vec<i16>,
    values: Vec<i16>,
    core: Vec<f32>,
    alpha: Vec<f32>,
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
    /// background should take the current frame there, unless the place is known to hold
    /// the drone.
    pub heal: Vec<(i32, i32)>,
}

/// Width of the ring that estimates the local offset and noise, pixels.
const RING: usize = 2;
/// A component whose pixels differ from the ring (in the current frame) by less than this
/// share of its difference to the background is a ghost.
const GHOST_SHARE: f64 = 0.35;
/// Coverage every pixel of a 3×3 neighbourhood must show for its centre to count as fully
/// covered (see `Component::solid`).
const SOLID: f32 = 0.75;
/// Least growth of an object's box when its unseen share is measured, pixels.
const UNSEEN_GROW_MIN_PX: usize = 2;
/// Marks in `above`.
const DARK: u8 = 1;
const BRIGHT: u8 = 2;

/// Median (upper middle) of `v`, reordering it; `v` must not be empty.
fn median_f32(v: &mut [f32]) -> f32 {
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1
}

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
    let view = RegionView {
        frame: frame.data_bytes()?,
        background: background.data_bytes()?,
        stride: frame.cols() as usize,
        rect,
    };
    let ring = ring_statistics(&view, s);
    let sigma = p.noise_sigma.max(ring.sigma);
    let thr = p.threshold_min.max(p.threshold_k * sigma) as f32;
    let (any_dark, any_bright) = mark_above(&view, ring.offset as f32, thr, p, ignore, s);
    let k = 2 * p.merge_px as i32 + 1;
    let kernel =
        imgproc::get_structuring_element(imgproc::MORPH_RECT, Size::new(k, k), Point::new(-1, -1))?;
    let levels = Levels {
        threshold: thr,
        sigma,
        ring_value: ring.value,
    };
    for (mark, present) in [(DARK, any_dark), (BRIGHT, any_bright)] {
        if present {
            measure_components(&view, mark, &kernel, &levels, s, &mut out)?;
        }
    }
    Ok(out)
}

/// The frame and the background of one region: the images' bytes and row stride, pixels.
struct RegionView<'a> {
    frame: &'a [u8],
    background: &'a [u8],
    stride: usize,
    rect: PixelRect,
}

/// What the region's outer ring (background) says.
struct RingStatistics {
    /// Median frame − background difference: the local exposure offset, grey levels.
    offset: f64,
    /// Median current-frame value, grey levels.
    value: f64,
    /// Robust σ of the difference about the offset, grey levels (0 on a short ring).
    sigma: f64,
}

fn ring_statistics(v: &RegionView, s: &mut MeasureScratch) -> RingStatistics {
    let (fb, bb, stride, rect) = (v.frame, v.background, v.stride, v.rect);
    let (w, h) = (rect.w as usize, rect.h as usize);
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
    RingStatistics {
        offset,
        value: ring_value,
        sigma: ring_sigma,
    }
}

/// Mark the region's pixels darker (brighter) than the background by more than `thr` after
/// the exposure offset `off`, in `s.above`, with their signed differences in `s.signed` and
/// frame values in `s.grey`; whether any of each sign was marked.
fn mark_above(
    v: &RegionView,
    off: f32,
    thr: f32,
    p: &MeasureParams,
    ignore: Option<&IgnoreMask>,
    s: &mut MeasureScratch,
) -> (bool, bool) {
    let (fb, bb, stride, rect) = (v.frame, v.background, v.stride, v.rect);
    let (w, h) = (rect.w as usize, rect.h as usize);
    s.signed.clear();
    s.grey.clear();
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
        s.grey.extend_from_slice(fr);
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
    (any_dark, any_bright)
}

/// A region's grey levels: the detection threshold, the noise σ and the ring's frame value.
struct Levels {
    threshold: f32,
    sigma: f64,
    ring_value: f64,
}

/// The objects of one polarity (`mark`): components of the marked pixels dilated by the
/// merge kernel, each measured, and told a drone or a ghost (its heal pixels go to `out`).
fn measure_components(
    v: &RegionView,
    mark: u8,
    kernel: &Mat,
    levels: &Levels,
    s: &mut MeasureScratch,
    out: &mut RoiMeasurement,
) -> opencv::Result<()> {
    let (fb, stride, rect) = (v.frame, v.stride, v.rect);
    let (thr, sigma, ring_value) = (levels.threshold, levels.sigma, levels.ring_value);
    let (w, h) = (rect.w as usize, rect.h as usize);
    let only: Vec<u8> = s
        .above
        .iter()
        .map(|&a| if a == mark { 255 } else { 0 })
        .collect();
    let only = Mat::new_rows_cols_with_data(h as i32, w as i32, &only)?;
    imgproc::dilate(
        &only,
        &mut s.dilated,
        kernel,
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
            grey: &s.grey,
            threshold: thr as f64,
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
        let Some(b) = part.measure(&mut s.core, &mut s.alpha, rect) else {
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
    Ok(())
}

/// One connected component of one polarity: its pixels are those of `labels == label` (the
/// dilated support); `above == mark` marks its above-threshold ones.
struct Component<'a> {
    signed: &'a [f32],
    /// Current-frame values, region order.
    grey: &'a [u8],
    /// Detection threshold, grey levels: the least object-to-background difference at which
    /// a pixel's coverage can be measured.
    threshold: f64,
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

    /// Pixel `i` (region order) is above threshold with the other sign: another object's.
    fn foreign(&self, i: usize) -> bool {
        self.above[i] != 0 && self.above[i] != self.mark
    }

    /// Above threshold with all 8 neighbours above threshold: fully covered.
    fn interior(&self, r: usize, c: usize) -> bool {
        self.is_above(r, c) && self.all_3x3(r, c, |rr, cc| self.is_above(rr, cc))
    }

    /// `test` holds on the 3×3 neighbourhood of (r, c), which lies inside the region.
    fn all_3x3(&self, r: usize, c: usize, test: impl Fn(usize, usize) -> bool) -> bool {
        r > 0
            && c > 0
            && r + 1 < self.h
            && c + 1 < self.w
            && (r - 1..=r + 1).all(|rr| (c - 1..=c + 1).all(|cc| test(rr, cc)))
    }

    /// Coverage of each support pixel (`alpha`, region order) from the compositing equation
    /// with the object's grey `object`; where the background is within the threshold of the
    /// object's grey, coverage cannot be told and the object-wide `contrast` is used.
    fn coverage(&self, object: f64, contrast: f64, alpha: &mut Vec<f32>) {
        let sg: f64 = if self.mark == DARK { -1.0 } else { 1.0 };
        alpha.clear();
        alpha.resize(self.w * self.h, 0.0);
        for (r, c) in self.pixels() {
            let i = r * self.w + c;
            if self.foreign(i) {
                continue;
            }
            let d = self.signed[i] as f64;
            // Object minus this pixel's background (on the frame's exposure), grey levels.
            let span = object - self.grey[i] as f64 + d;
            alpha[i] = if span * sg >= self.threshold {
                d / span
            } else {
                d * sg / contrast
            } as f32;
        }
    }

    /// Solidly covered: this pixel and its 8 neighbours all show at least `min` coverage
    /// (`alpha`, region order). Such a pixel counts as fully covered in the silhouette, which
    /// keeps shading on the drone's body from adding noise; the others count by their own
    /// coverage.
    fn solid(&self, alpha: &[f32], r: usize, c: usize, min: f32) -> bool {
        self.all_3x3(r, c, |rr, cc| alpha[rr * self.w + cc] >= min)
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

    fn measure(&self, core: &mut Vec<f32>, alpha: &mut Vec<f32>, rect: PixelRect) -> Option<Blob> {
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
            median_f32(core)
        } as f64;
        if contrast <= 0.0 {
            return None;
        }
        // The object's grey from its interior is lightened by partly covered pixels when the
        // object is thin (edge-on rotor discs): taken again over the pixels the first pass
        // found ≥ 90 % covered.
        let first = self.object_grey(core);
        self.coverage(first, contrast, alpha);
        core.clear();
        for (r, c) in self.pixels() {
            let i = r * self.w + c;
            if self.is_above(r, c) && alpha[i] >= 0.9 {
                core.push(self.grey[i] as f32);
            }
        }
        let object = if core.is_empty() {
            first
        } else {
            median_f32(core) as f64
        };
        if !core.is_empty() {
            self.coverage(object, contrast, alpha);
        }
        let (inv, sg) = (1.0 / contrast, sign as f64);
        let (mut a_sum, mut au, mut av, mut silhouette) = (0.0, 0.0, 0.0, 0.0);
        for (r, c) in self.pixels() {
            let i = r * self.w + c;
            if self.foreign(i) {
                continue;
            }
            // Unclamped below: noise around the object averages to zero.
            let a = if self.interior(r, c) {
                1.0
            } else {
                (self.signed[i] as f64 * sg * inv).clamp(-1.0, 1.0)
            };
            a_sum += a;
            au += a * (c as f64 + 0.5);
            av += a * (r as f64 + 0.5);
            silhouette += if self.solid(alpha, r, c, SOLID) {
                1.0
            } else {
                (alpha[i] as f64).clamp(-1.0, 1.0)
            };
        }
        if a_sum <= 0.0 {
            return None;
        }
        Some(Blob {
            u: rect.x as f64 + au / a_sum,
            v: rect.y as f64 + av / a_sum,
            area: a_sum,
            // A blob of a few noise-level pixels can sum to no coverage under the per-pixel
            // spans; its size for ranging is then the detection's (the features CSV and
            // the range cues need a positive area).
            silhouette: if silhouette > 0.0 { silhouette } else { a_sum },
            pixels,
            x: rect.x + x0 as i32,
            y: rect.y + y0 as i32,
            w: (x1 - x0 + 1) as i32,
            h: (y1 - y0 + 1) as i32,
            contrast,
            polarity: sign as i8,
            unseen_share: self.unseen_share(object, (x0, y0, x1, y1)),
        })
    }

    /// Share of the pixels around the object (its box `(x0, y0, x1, y1)`, inclusive, grown
    /// by half its larger side, within the region) whose background is within the detection
    /// threshold of the object's grey `object`: there the difference cannot see the object,
    /// so a silhouette that reaches there is measured short by about this share.
    ///
    /// Half the larger side: the object's hidden part lies beside its seen part, and a
    /// drone half hidden shows a box half as long as itself.
    fn unseen_share(&self, object: f64, (x0, y0, x1, y1): (usize, usize, usize, usize)) -> f64 {
        let grow = ((x1 - x0).max(y1 - y0) + 1)
            .div_ceil(2)
            .max(UNSEEN_GROW_MIN_PX);
        let (c0, r0) = (x0.saturating_sub(grow), y0.saturating_sub(grow));
        let (c1, r1) = ((x1 + grow).min(self.w - 1), (y1 + grow).min(self.h - 1));
        let (mut blind, mut all) = (0usize, 0usize);
        for r in r0..=r1 {
            for c in c0..=c1 {
                let i = r * self.w + c;
                if self.foreign(i) {
                    continue;
                }
                // This pixel's background on the frame's exposure, grey levels.
                let background = self.grey[i] as f64 - self.signed[i] as f64;
                all += 1;
                blind += usize::from((object - background).abs() < self.threshold);
            }
        }
        if all == 0 {
            0.0
        } else {
            blind as f64 / all as f64
        }
    }

    /// The object's own grey level in the current frame, grey levels: the median over its
    /// interior (fully covered) pixels, or over its above-threshold ones when it has no
    /// interior (a thin or tiny object).
    fn object_grey(&self, buf: &mut Vec<f32>) -> f64 {
        let collect = |buf: &mut Vec<f32>, keep: &dyn Fn(usize, usize) -> bool| {
            buf.clear();
            buf.extend(
                self.pixels()
                    .filter(|&(r, c)| keep(r, c))
                    .map(|(r, c)| self.grey[r * self.w + c] as f32),
            );
        };
        collect(buf, &|r, c| self.interior(r, c));
        if buf.is_empty() {
            collect(buf, &|r, c| self.is_above(r, c));
        }
        if buf.is_empty() {
            return 0.0;
        }
        median_f32(buf) as f64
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

    /// Frame and background of `w`×`h` from a background function and a drone drawn with
    /// exact (supersampled) coverage `cover(x, y)` ∈ [0, 1] at grey `drone`, plus seeded
    /// Gaussian sensor noise of σ 2 grey levels on the frame.
    fn composite(
        w: i32,
        h: i32,
        background: impl Fn(i32, i32) -> f64,
        cover: impl Fn(f64, f64) -> bool,
        drone: f64,
    ) -> (Mat, Mat, f64) {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let noise = Normal::new(0.0, 2.0).unwrap();
        let (mut fb, mut bb) = (Vec::new(), Vec::new());
        let mut area = 0.0;
        const SS: usize = 8;
        for y in 0..h {
            for x in 0..w {
                let mut inside = 0;
                for sy in 0..SS {
                    for sx in 0..SS {
                        let px = x as f64 + (sx as f64 + 0.5) / SS as f64;
                        let py = y as f64 + (sy as f64 + 0.5) / SS as f64;
                        inside += cover(px, py) as usize;
                    }
                }
                let a = inside as f64 / (SS * SS) as f64;
                area += a;
                let b = background(x, y);
                bb.push(b.round() as u8);
                let f = a * drone + (1.0 - a) * b + noise.sample(&mut rng);
                fb.push(f.round().clamp(0.0, 255.0) as u8);
            }
        }
        let f = Mat::new_rows_cols_with_data(h, w, &fb)
            .unwrap()
            .try_clone()
            .unwrap();
        let b = Mat::new_rows_cols_with_data(h, w, &bb)
            .unwrap()
            .try_clone()
            .unwrap();
        (f, b, area)
    }

    fn measure_one(f: &Mat, b: &Mat) -> Blob {
        let p = MeasureParams {
            threshold_min: 10.0,
            threshold_k: 4.0,
            noise_sigma: 2.0,
            merge_px: 2,
            polarity: Polarity::Dark,
        };
        let (w, h) = (f.cols(), f.rows());
        let mut s = MeasureScratch::default();
        let m = measure_roi(f, b, PixelRect { x: 0, y: 0, w, h }, &p, None, &mut s).unwrap();
        // The largest: at σ 2 a few single noise pixels pass a threshold of 10.
        *m.blobs
            .iter()
            .max_by(|a, b| a.area.total_cmp(&b.area))
            .expect("a blob")
    }

    /// The blob's silhouette is within `tol` (relative) of the true area `area`, px².
    fn assert_silhouette(blob: &Blob, area: f64, tol: f64) {
        let rel = blob.silhouette / area - 1.0;
        assert!(rel.abs() < tol, "silhouette {} vs {area}", blob.silhouette);
    }

    #[test]
    fn a_drone_in_front_of_a_tree_keeps_its_area() {
        // Sky 205 above row 34, a textured tree (54/66 checkerboard) below; the drone (grey
        // 42) is a 24×16 rectangle with 6 of its rows over the tree, where it differs from
        // the background by 12–24 grey levels instead of 163. Noise breaks the "above
        // threshold all around" interior there, and one object-wide contrast counts those
        // pixels as 7–15 % covered.
        let (f, b, area) = composite(
            60,
            50,
            |x, y| match (y < 34, (x + y) % 2 == 0) {
                (true, _) => 205.0,
                (false, true) => 54.0,
                (false, false) => 66.0,
            },
            |x, y| (18.0..42.0).contains(&x) && (24.0..40.0).contains(&y),
            42.0,
        );
        let blob = measure_one(&f, &b);
        assert_silhouette(&blob, area, 0.03);
        // The object-wide contrast (the tracker's area) loses much of the rows over the tree.
        assert!(blob.area < 0.9 * area, "{} vs {area}", blob.area);
    }

    #[test]
    fn the_share_around_a_drone_that_hides_it_is_measured() {
        // A dark drone (grey 42, 24×8) half in front of dark trees (grey 45, left of x 30):
        // only its half over the sky (205) differs from the background. Around it, trees
        // make a fifth or more of the pixels where it could not be seen.
        let drone = |x: f64, y: f64| (18.0..42.0).contains(&x) && (20.0..28.0).contains(&y);
        let (f, b, area) = composite(
            60,
            50,
            |x, _| if x < 30 { 45.0 } else { 205.0 },
            drone,
            42.0,
        );
        let half = measure_one(&f, &b);
        assert!(
            half.silhouette < 0.6 * area,
            "{} vs {area}",
            half.silhouette
        );
        assert!(half.unseen_share > 0.2, "{half:?}");
        // Counter-check: the same drone in front of the sky alone is seen whole.
        let (f, b, area) = composite(60, 50, |_, _| 205.0, drone, 42.0);
        let whole = measure_one(&f, &b);
        assert_silhouette(&whole, area, 0.03);
        assert!(whole.unseen_share < 0.02, "{whole:?}");
    }

    #[test]
    fn thin_arms_count_by_their_coverage() {
        // A far quadcopter seen from near its rotor plane: four rotor discs foreshortened to
        // ellipses 1.6 px tall and a body, all rotated by 17°, so that many pixels along
        // the discs are partly covered yet above threshold with all of their neighbours.
        let (cx, cy) = (30.0, 25.0);
        let (sn, cs) = 17f64.to_radians().sin_cos();
        let (f, b, area) = composite(
            60,
            50,
            |_, _| 205.0,
            |x, y| {
                let (dx, dy) = (x - cx, y - cy);
                let (p, q) = (dx * cs + dy * sn, -dx * sn + dy * cs);
                let disc = |c: f64, r: f64| ((p - c) / 4.5).powi(2) + ((q - r) / 0.8).powi(2) < 1.0;
                disc(-7.0, -1.0)
                    || disc(7.0, -1.0)
                    || disc(-4.0, 0.6)
                    || disc(4.0, 0.6)
                    || (p.abs() < 2.0 && q.abs() < 1.2)
            },
            42.0,
        );
        let blob = measure_one(&f, &b);
        assert_silhouette(&blob, area, 0.05);
        // "Above threshold with every neighbour above it" counts partly covered pixels whole.
        assert!(blob.area > 1.05 * area, "{} vs {area}", blob.area);
    }
}
