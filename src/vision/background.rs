//! The background reference the detector differences against.
//!
//! A running mean at two resolutions: the processing scale (candidate search, updated every
//! frame with OpenCV) and full resolution (measurement, refreshed every few frames by a
//! fixed-point pass). It must not contain the drone, or the difference shows the drone's trail
//! and biases the centroid (the flaw of a plain two-frame difference). So the region the
//! tracker holds is not learned at all (at full resolution it only follows the exposure
//! drift its surroundings show), pixels currently seen as foreground are learned ten
//! times slower (a parked object still fades in eventually), and the reference starts as the
//! per-pixel median of a few frames spread over the start-up, which removes the drone
//! present at start-up once it has moved by its own size (a running mean would keep a trail).
//! A per-pixel deviation, learned with a clamp and started from the start-up frames' median
//! absolute deviation, lets swaying foliage raise its own threshold.

use opencv::core::{
    self, Mat, Rect, Scalar, Size, BORDER_CONSTANT, CV_32F, CV_32FC1, CV_8U, CV_8UC1,
};
use opencv::imgproc;
use opencv::prelude::*;

use super::reseed::{fill, ring_spread, Patch, MAX_RING_SPREAD};
use super::site_background::{fit_band, SiteBackground};
use crate::blobs::PixelRect;

/// Foreground pixels are learned at this share of the background rate.
const FOREGROUND_RATE_SHARE: f64 = 0.1;
/// Clamp of the deviation update, in multiples of the current threshold.
const DEVIATION_CLAMP: f64 = 1.5;
/// Largest rate of one full-resolution band visit.
const MAX_FULL_RES_RATE: f64 = 0.25;
/// Frames sampled for the start-up median.
const BOOT_SAMPLES: usize = 7;
/// A common brightness change of the whole frame beyond this share is an exposure step
/// (the slow drift of a real exposure is a small fraction of a per cent per frame, and the
/// running mean follows that by itself).
const EXPOSURE_STEP_MIN: f64 = 0.005;
/// Every this many processing pixels are sampled for the exposure ratio ...
const EXPOSURE_SAMPLE_STRIDE: usize = 7;
/// ... among those with a reference of at least this grey level (dark pixels say little
/// about a ratio) ...
const EXPOSURE_MIN_LEVEL: u8 = 24;
/// ... and at least this many are needed.
const EXPOSURE_MIN_SAMPLES: usize = 200;

/// Parameters of the background model.
#[derive(Debug, Clone, Copy)]
pub struct BackgroundParams {
    pub learning_rate: f64,
    pub bootstrap_frames: u32,
    pub full_res_update_every: u32,
    pub deviation_rate: f64,
    pub threshold_min: f64,
    pub threshold_k: f64,
}

/// Running-mean background at processing scale and full resolution.
pub struct Background {
    p: BackgroundParams,
    div: i32,
    learned: u64,
    since_full: u32,
    small_f: Mat,
    small_u8: Mat,
    dev_f: Mat,
    thr_u8: Mat,
    /// Full-resolution mean, grey levels in 9.7 fixed point (fits i16).
    full_acc: Vec<i16>,
    full_u8: Mat,
    noise_sigma: f64,
    boot_small: Vec<Vec<u8>>,
    boot_full: Vec<Vec<u8>>,
    booting: bool,
    // scratch
    learn_small: Mat,
    learn_bg_small: Mat,
    grown: Mat,
    kernel: Mat,
    diff_f: Mat,
    tmp_f: Mat,
    rates: Vec<i16>,
}

/// `r` (full-resolution pixels) at 1/`div` scale, rounded outwards and clipped.
fn scaled_rect(r: PixelRect, div: i32, w: i32, h: i32) -> Option<Rect> {
    let x0 = (r.x.div_euclid(div)).clamp(0, w);
    let y0 = (r.y.div_euclid(div)).clamp(0, h);
    let x1 = ((r.x + r.w + div - 1).div_euclid(div)).clamp(0, w);
    let y1 = ((r.y + r.h + div - 1).div_euclid(div)).clamp(0, h);
    (x1 > x0 && y1 > y0).then(|| Rect::new(x0, y0, x1 - x0, y1 - y0))
}

impl Background {
    /// A model for frames processed at 1/`div` scale, started from `full` (CV_8UC1) and its
    /// downscaled `small`.
    pub fn new(
        p: BackgroundParams,
        div: i32,
        full: &Mat,
        small: &Mat,
    ) -> opencv::Result<Background> {
        let mut small_f = Mat::default();
        small.convert_to(&mut small_f, CV_32F, 1.0, 0.0)?;
        let dev0 = p.threshold_min / p.threshold_k.max(1e-6);
        let dev_f = Mat::new_size_with_default(small.size()?, CV_32FC1, Scalar::all(dev0))?;
        let fb = full.data_bytes()?;
        let mut bg = Background {
            p,
            div,
            learned: 1,
            since_full: 0,
            small_f,
            small_u8: small.try_clone()?,
            dev_f,
            thr_u8: Mat::default(),
            full_acc: fb.iter().map(|&v| (v as i16) << 7).collect(),
            full_u8: full.try_clone()?,
            noise_sigma: 0.0,
            boot_small: vec![small.data_bytes()?.to_vec()],
            boot_full: vec![fb.to_vec()],
            booting: p.bootstrap_frames > 0,
            learn_small: Mat::default(),
            learn_bg_small: Mat::default(),
            grown: Mat::default(),
            kernel: imgproc::get_structuring_element(
                imgproc::MORPH_RECT,
                Size::new(3, 3),
                core::Point::new(-1, -1),
            )?,
            diff_f: Mat::default(),
            tmp_f: Mat::default(),
            rates: Vec::new(),
        };
        bg.refresh_threshold()?;
        Ok(bg)
    }

    /// Background at processing scale, CV_8UC1.
    pub fn small(&self) -> &Mat {
        &self.small_u8
    }

    /// Background at full resolution, CV_8UC1.
    pub fn full(&self) -> &Mat {
        &self.full_u8
    }

    /// Per-pixel candidate threshold at processing scale, CV_8UC1.
    pub fn threshold(&self) -> &Mat {
        &self.thr_u8
    }

    /// Full-resolution noise σ (grey levels) measured at the last full refresh.
    pub fn noise_sigma(&self) -> f64 {
        self.noise_sigma
    }

    /// Frames learned so far.
    pub fn frames_learned(&self) -> u64 {
        self.learned
    }

    /// Whether the start-up median is still being collected.
    pub fn booting(&self) -> bool {
        self.booting
    }

    fn refresh_threshold(&mut self) -> opencv::Result<()> {
        self.dev_f
            .convert_to(&mut self.tmp_f, CV_8U, self.p.threshold_k, 0.0)?;
        core::max(
            &self.tmp_f,
            &Scalar::all(self.p.threshold_min.ceil()),
            &mut self.thr_u8,
        )?;
        Ok(())
    }

    /// Follow an exposure step at once: when the frame `small` (processing scale) is brighter
    /// or darker than the reference by a common factor beyond [`EXPOSURE_STEP_MIN`] (the
    /// median ratio over a sparse sample, which a drone, birds and foliage cannot move), both
    /// references are scaled by it. A camera that re-exposes (auto-exposure, the sun out of a
    /// cloud) changes every pixel by several per cent in one frame; learned at the running
    /// rate, the whole sky would be foreground for seconds and the drone lost in it. Returns
    /// the factor applied, if any.
    pub fn follow_exposure_step(&mut self, small: &Mat) -> opencv::Result<Option<f64>> {
        if self.booting {
            return Ok(None);
        }
        let f = small.data_bytes()?;
        let r = self.small_u8.data_bytes()?;
        let mut ratios: Vec<f32> = f
            .iter()
            .zip(r)
            .step_by(EXPOSURE_SAMPLE_STRIDE)
            .filter(|(_, &b)| b >= EXPOSURE_MIN_LEVEL)
            .map(|(&a, &b)| a as f32 / b as f32)
            .collect();
        if ratios.len() < EXPOSURE_MIN_SAMPLES {
            return Ok(None);
        }
        let mid = ratios.len() / 2;
        let g = *ratios.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1 as f64;
        if (g - 1.0).abs() < EXPOSURE_STEP_MIN {
            return Ok(None);
        }
        let mut scaled = Mat::default();
        self.small_f.convert_to(&mut scaled, CV_32F, g, 0.0)?;
        self.small_f = scaled;
        self.small_f
            .convert_to(&mut self.small_u8, CV_8U, 1.0, 0.0)?;
        let top = 255i32 << 7;
        for a in self.full_acc.iter_mut() {
            *a = ((*a as f64 * g).round() as i32).clamp(0, top) as i16;
        }
        let fu = self.full_u8.data_bytes_mut()?;
        for (o, &a) in fu.iter_mut().zip(&self.full_acc) {
            *o = ((a as i32 + 64) >> 7).clamp(0, 255) as u8;
        }
        tracing::debug!(
            "background: exposure step of {:+.1} % followed",
            100.0 * (g - 1.0)
        );
        Ok(Some(g))
    }

    /// Refill the reference under `r` (full-resolution pixels), at both scales: for a drone
    /// the start-up median took in because it held still in every sampled frame. From the
    /// `site` background where its band around `r` agrees with the reference (see
    /// [`super::site_background`]), else by interpolating a smooth ring (see
    /// [`super::reseed`]). Returns `None` while the reference is still being built,
    /// `Some(false)`, changing nothing, where neither is sound (a textured ring and no
    /// matching site background: an interpolation there would be a ghost) or `r` leaves no
    /// room for a ring inside the image.
    pub fn reseed(
        &mut self,
        r: PixelRect,
        site: Option<&SiteBackground>,
    ) -> opencv::Result<Option<bool>> {
        if self.booting {
            return Ok(None);
        }
        let (w, h) = (self.full_u8.cols() as usize, self.full_u8.rows() as usize);
        let Some(p) = Patch::clipped(r.x, r.y, r.w, r.h, w, h) else {
            return Ok(Some(false));
        };
        if let Some(site) = site {
            if self.fill_from_site(&p, r, site)? {
                return Ok(Some(true));
            }
        }
        self.fill_from_ring(&p, r).map(Some)
    }

    fn fill_from_site(
        &mut self,
        p: &Patch,
        r: PixelRect,
        site: &SiteBackground,
    ) -> opencv::Result<bool> {
        let (w, h) = (self.full_u8.cols() as usize, self.full_u8.rows() as usize);
        let acc = &self.full_acc;
        let Some(fit) = fit_band(site, p, w, h, |x, y| acc[y * w + x] as f64 / 128.0) else {
            return Ok(false);
        };
        if !fit.agrees() {
            tracing::debug!(
                "background: the site background does not match around the drone's place \
                 (spread {:.1} grey levels, gain {:.2})",
                fit.spread,
                fit.gain
            );
            return Ok(false);
        }
        let map = |v: u8| (fit.gain * v as f64).clamp(0.0, 255.0);
        let fu = self.full_u8.data_bytes_mut()?;
        for y in p.y..p.y + p.h {
            for x in p.x..p.x + p.w {
                let v = map(site.at(x, y));
                let k = y * w + x;
                self.full_acc[k] = (v * 128.0).round() as i16;
                fu[k] = v.round() as u8;
            }
        }
        let (sw, sh) = (self.small_u8.cols(), self.small_u8.rows());
        if let Some(sr) = scaled_rect(r, self.div, sw, sh) {
            let d = self.div as usize;
            let sf = self.small_f.data_typed_mut::<f32>()?;
            for sy in sr.y as usize..(sr.y + sr.height) as usize {
                for sx in sr.x as usize..(sr.x + sr.width) as usize {
                    let (mut sum, mut n) = (0.0, 0.0);
                    for y in sy * d..((sy + 1) * d).min(h) {
                        for x in sx * d..((sx + 1) * d).min(w) {
                            sum += map(site.at(x, y));
                            n += 1.0;
                        }
                    }
                    if n > 0.0 {
                        sf[sy * sw as usize + sx] = (sum / n) as f32;
                    }
                }
            }
            self.small_f
                .convert_to(&mut self.small_u8, CV_8U, 1.0, 0.0)?;
        }
        tracing::debug!(
            "background: refilled {}x{} px from the site background (gain {:.3}, band spread {:.1})",
            p.w,
            p.h,
            fit.gain,
            fit.spread
        );
        Ok(true)
    }

    fn fill_from_ring(&mut self, p: &Patch, r: PixelRect) -> opencv::Result<bool> {
        let w = self.full_u8.cols() as usize;
        let p = *p;
        // The patch and its ring, as a local plane.
        let (lx, ly, lw, lh) = (p.x - 1, p.y - 1, p.w + 2, p.h + 2);
        let local = Patch {
            x: 1,
            y: 1,
            w: p.w,
            h: p.h,
        };
        let mut plane: Vec<f64> = (0..lw * lh)
            .map(|i| self.full_acc[(ly + i / lw) * w + lx + i % lw] as f64 / 128.0)
            .collect();
        if ring_spread(&plane, lw, &local) > MAX_RING_SPREAD {
            return Ok(false);
        }
        fill(&mut plane, lw, &local);
        let fu = self.full_u8.data_bytes_mut()?;
        for j in 0..p.h {
            for i in 0..p.w {
                let v = plane[(j + 1) * lw + i + 1].clamp(0.0, 255.0);
                let k = (p.y + j) * w + p.x + i;
                self.full_acc[k] = (v * 128.0).round() as i16;
                fu[k] = v.round() as u8;
            }
        }
        let (sw, sh) = (self.small_u8.cols(), self.small_u8.rows());
        if let Some(sr) = scaled_rect(r, self.div, sw, sh) {
            if let Some(sp) =
                Patch::clipped(sr.x, sr.y, sr.width, sr.height, sw as usize, sh as usize)
            {
                let sw = sw as usize;
                let (lx, ly, lw, lh) = (sp.x - 1, sp.y - 1, sp.w + 2, sp.h + 2);
                let local = Patch {
                    x: 1,
                    y: 1,
                    w: sp.w,
                    h: sp.h,
                };
                let sf = self.small_f.data_typed_mut::<f32>()?;
                let mut plane: Vec<f64> = (0..lw * lh)
                    .map(|i| sf[(ly + i / lw) * sw + lx + i % lw] as f64)
                    .collect();
                fill(&mut plane, lw, &local);
                for j in 0..sp.h {
                    for i in 0..sp.w {
                        sf[(sp.y + j) * sw + sp.x + i] = plane[(j + 1) * lw + i + 1] as f32;
                    }
                }
                self.small_f
                    .convert_to(&mut self.small_u8, CV_8U, 1.0, 0.0)?;
            }
        }
        Ok(true)
    }

    /// Take the current frame as background at `pixels` (full-resolution (x, y)) and at
    /// the processing pixels covering them: ghosts found by the measurement.
    pub fn heal(&mut self, pixels: &[(i32, i32)], full: &Mat, small: &Mat) -> opencv::Result<()> {
        if pixels.is_empty() || self.booting {
            return Ok(());
        }
        let w = full.cols() as usize;
        let (sw, sh) = (small.cols(), small.rows());
        let f = full.data_bytes()?;
        let sv = small.data_bytes()?;
        let fu = self.full_u8.data_bytes_mut()?;
        let mut smalls = Vec::with_capacity(pixels.len() / 4 + 1);
        for &(x, y) in pixels {
            let i = y as usize * w + x as usize;
            fu[i] = f[i];
            self.full_acc[i] = (f[i] as i16) << 7;
            let (sx, sy) = (x / self.div, y / self.div);
            if sx < sw && sy < sh {
                smalls.push(sy as usize * sw as usize + sx as usize);
            }
        }
        smalls.sort_unstable();
        smalls.dedup();
        let su = self.small_u8.data_bytes_mut()?;
        for &i in &smalls {
            su[i] = sv[i];
        }
        let sf = self.small_f.data_typed_mut::<f32>()?;
        for &i in &smalls {
            sf[i] = sv[i] as f32;
        }
        Ok(())
    }

    /// Learn from the current frame. `small`/`full` are the frame at both scales,
    /// `diff_small` its absolute difference to [`Background::small`], `fg_small` the
    /// foreground mask (255 = foreground, either polarity) and `protect` the full-resolution
    /// regions that must not be learned (held by the primary track).
    pub fn learn(
        &mut self,
        small: &Mat,
        full: &Mat,
        diff_small: &Mat,
        fg_small: &Mat,
        protect: &[PixelRect],
    ) -> opencv::Result<()> {
        if self.booting {
            return self.learn_boot(small, full);
        }
        let rate = self.p.learning_rate;
        let (sw, sh) = (small.cols(), small.rows());
        self.learn_small = Mat::new_rows_cols_with_default(sh, sw, CV_8UC1, Scalar::all(255.0))?;
        for r in protect {
            if let Some(rr) = scaled_rect(*r, self.div, sw, sh) {
                Mat::roi_mut(&mut self.learn_small, rr)?
                    .set_to(&Scalar::all(0.0), &core::no_array())?;
            }
        }
        let mut not_fg = Mat::default();
        core::bitwise_not(fg_small, &mut not_fg, &core::no_array())?;
        core::bitwise_and(
            &self.learn_small,
            &not_fg,
            &mut self.learn_bg_small,
            &core::no_array(),
        )?;
        let (fg_rate, bg_rate) = split_rate(rate);
        imgproc::accumulate_weighted(small, &mut self.small_f, fg_rate, &self.learn_small)?;
        imgproc::accumulate_weighted(small, &mut self.small_f, bg_rate, &self.learn_bg_small)?;
        self.small_f
            .convert_to(&mut self.small_u8, CV_8U, 1.0, 0.0)?;

        // Deviation, clamped so a passing object cannot inflate it much.
        diff_small.convert_to(&mut self.diff_f, CV_32F, 1.0, 0.0)?;
        self.dev_f.convert_to(
            &mut self.tmp_f,
            CV_32F,
            self.p.threshold_k * DEVIATION_CLAMP,
            0.0,
        )?;
        let mut clamped = Mat::default();
        core::min(&self.diff_f, &self.tmp_f, &mut clamped)?;
        imgproc::accumulate_weighted(
            &clamped,
            &mut self.dev_f,
            self.p.deviation_rate,
            &self.learn_small,
        )?;
        self.refresh_threshold()?;

        self.learn_full_res(full, fg_small, rate)?;
        self.learned += 1;
        Ok(())
    }

    /// Start-up: sample frames evenly over `bootstrap_frames` and keep the reference at the
    /// per-pixel median of the samples so far.
    fn learn_boot(&mut self, small: &Mat, full: &Mat) -> opencv::Result<()> {
        let every = (self.p.bootstrap_frames as u64 / (BOOT_SAMPLES as u64 - 1)).max(1);
        if self.learned % every == 0 && self.boot_small.len() < BOOT_SAMPLES {
            self.boot_small.push(small.data_bytes()?.to_vec());
            self.boot_full.push(full.data_bytes()?.to_vec());
            if self.boot_small.len() % 2 == 1 {
                let ms = median_planes(&self.boot_small);
                self.small_u8.data_bytes_mut()?.copy_from_slice(&ms);
                self.small_u8
                    .convert_to(&mut self.small_f, CV_32F, 1.0, 0.0)?;
                let mf = median_planes(&self.boot_full);
                self.full_u8.data_bytes_mut()?.copy_from_slice(&mf);
                for (a, &m) in self.full_acc.iter_mut().zip(&mf) {
                    *a = (m as i16) << 7;
                }
                if self.boot_small.len() == BOOT_SAMPLES {
                    // Start the deviation from the samples' median absolute deviation: robust
                    // to the drone (in a minority of samples), high where foliage sways.
                    let dev: Vec<Vec<u8>> = self
                        .boot_small
                        .iter()
                        .map(|s| s.iter().zip(&ms).map(|(a, b)| a.abs_diff(*b)).collect())
                        .collect();
                    let mad = median_planes(&dev);
                    let floor = (self.p.threshold_min / self.p.threshold_k.max(1e-6)) as f32;
                    let d = self.dev_f.data_typed_mut::<f32>()?;
                    for (o, &m) in d.iter_mut().zip(&mad) {
                        *o = (m as f32).max(floor);
                    }
                    self.refresh_threshold()?;
                    self.noise_sigma =
                        sparse_noise_sigma(full.data_bytes()?, &mf, full.cols() as usize, None);
                    self.booting = false;
                    self.boot_small = Vec::new();
                    self.boot_full = Vec::new();
                }
            }
        }
        self.learned += 1;
        Ok(())
    }

    /// Refresh one band of rows of the full-resolution mean (band `n mod K` of K =
    /// `full_res_update_every`), with the rate compounded over the K frames between visits of a
    /// row, and the per-pixel rate taken from the processing-scale masks. Memory bandwidth,
    /// not arithmetic, limits a full-image pass (~4 ms here), so each frame pays 1/K of it; the
    /// measurement corrects what this leaves stale (exposure drift) with a local offset.
    fn learn_full_res(&mut self, full: &Mat, fg_small: &Mat, rate: f64) -> opencv::Result<()> {
        let k = self.p.full_res_update_every.max(1);
        let (w, h) = (full.cols() as usize, full.rows() as usize);
        let (sw, sh) = (
            self.learn_small.cols() as usize,
            self.learn_small.rows() as usize,
        );
        let div = self.div as usize;
        // Bands are whole processing rows.
        let band = h.div_ceil(k as usize).div_ceil(div) * div;
        let b = (self.since_full % k) as usize;
        self.since_full = self.since_full.wrapping_add(1);
        let (y0, y1) = ((b * band).min(h), ((b + 1) * band).min(h));
        if y0 >= y1 {
            return Ok(());
        }
        // Rates in 1/65536 (≤ 0.5) and a 9.7 fixed-point mean: the update is a 16-bit
        // multiply-high, which SSE2 has (a 32-bit multiply is not in baseline x86-64).
        // A row sees one frame per visit, so a compounded rate would imprint whatever passes
        // at that moment; cap it. Foreground is not learned at full resolution at all (the
        // processing scale heals ghosts; this image is only measured against).
        let compounded = 1.0 - (1.0 - rate).powi(k as i32);
        let r_bg = (compounded.min(MAX_FULL_RES_RATE) * 65536.0)
            .round()
            .clamp(0.0, 32767.0) as i16;
        let r_fg = 0i16;
        // Foreground grown by one processing pixel: the low-resolution mask is coarse.
        imgproc::dilate(
            fg_small,
            &mut self.grown,
            &self.kernel,
            core::Point::new(-1, -1),
            1,
            BORDER_CONSTANT,
            Scalar::all(0.0),
        )?;
        let (learn, fg) = (self.learn_small.data_bytes()?, self.grown.data_bytes()?);
        let (sy0, sy1) = (
            (y0 / div).min(sh),
            (y1.div_ceil(div)).min(sh).max((y0 / div + 1).min(sh)),
        );
        self.rates.clear();
        self.rates.extend(
            learn[sy0 * sw..sy1 * sw]
                .iter()
                .zip(&fg[sy0 * sw..sy1 * sw])
                .map(|(&l, &f)| match (l, f) {
                    (0, _) => 0,
                    (_, 0) => r_bg,
                    _ => r_fg,
                }),
        );
        let src = full.data_bytes()?;
        let drift = self.band_exposure_step(src, w, y0..y1, sy0, r_bg);
        let out = self.full_u8.data_bytes_mut()?;
        let mut rate_row = vec![0i16; w];
        for y in y0..y1 {
            if y == y0 || y % div == 0 {
                // One processing row serves `div` full rows: expand its rates once.
                let sy = (y / div).clamp(sy0, sy1 - 1) - sy0;
                let rrow = &self.rates[sy * sw..][..sw];
                for (x, r) in rate_row.iter_mut().enumerate() {
                    *r = rrow[(x / div).min(sw - 1)];
                }
            }
            let (srow, arow, orow) = (
                &src[y * w..][..w],
                &mut self.full_acc[y * w..][..w],
                &mut out[y * w..][..w],
            );
            for (((a, &s), &r), o) in arow
                .iter_mut()
                .zip(srow)
                .zip(&rate_row)
                .zip(orow.iter_mut())
            {
                let d = ((s as i16) << 7).wrapping_sub(*a);
                let step = if r == 0 {
                    // Not learned here: follow the exposure as the learned pixels do.
                    ((*a as i32 * drift) >> 16) as i16
                } else {
                    ((d as i32 * r as i32) >> 16) as i16
                };
                // Round towards the target so small differences still converge.
                let na = *a + step + (d > 0 && step == 0 && r > 0) as i16;
                *a = na;
                *o = ((na + 64) >> 7) as u8;
            }
        }
        let sigma = sparse_noise_sigma(
            &src[y0 * w..y1 * w],
            &out[y0 * w..y1 * w],
            w,
            Some((&self.rates, sw, div, r_bg)),
        );
        if sigma > 0.0 {
            self.noise_sigma = if self.noise_sigma > 0.0 {
                0.8 * self.noise_sigma + 0.2 * sigma
            } else {
                sigma
            };
        }
        Ok(())
    }
}

impl Background {
    /// The relative change this band visit makes to the learned pixels' mean, in 1/65536:
    /// rate × (median of frame / mean − 1) over a sparse sample of the pixels learned at
    /// `r_bg` (full-resolution `rows` of width `w`; `self.rates` starts at processing row
    /// `sy0`). The pixels that are not
    /// learned (under the tracked drone, foreground) take the same step: exposure drift is
    /// a gain on the whole scene, and a reference frozen under a drone that hovers for a
    /// second falls 3–5 grey levels behind the sky around it (the default landing's far
    /// turn read its area 7–9 % large from that: every support pixel over the stale patch
    /// counts a few per cent covered).
    fn band_exposure_step(
        &self,
        src: &[u8],
        w: usize,
        rows: std::ops::Range<usize>,
        sy0: usize,
        r_bg: i16,
    ) -> i32 {
        let (div, sw) = (self.div as usize, self.learn_small.cols() as usize);
        const ROW_STEP: usize = 4;
        const COL_STEP: usize = 8;
        let mut ratios: Vec<f32> = Vec::with_capacity(rows.len() * w / (ROW_STEP * COL_STEP) + 1);
        for y in rows.step_by(ROW_STEP) {
            let sy = (y / div).saturating_sub(sy0);
            let Some(rrow) = self.rates.get(sy * sw..(sy + 1) * sw) else {
                continue;
            };
            for x in (0..w).step_by(COL_STEP) {
                let a = self.full_acc[y * w + x];
                if rrow[(x / div).min(sw - 1)] == r_bg && a >= 1 << 7 {
                    ratios.push(((src[y * w + x] as i32) << 7) as f32 / a as f32);
                }
            }
        }
        if ratios.len() < 16 || r_bg == 0 {
            return 0;
        }
        let mid = ratios.len() / 2;
        let m = *ratios.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1;
        ((m as f64 - 1.0) * r_bg as f64).round() as i32
    }
}

/// Per-pixel median of equally long byte planes (lower median for even counts), by an
/// odd-even transposition network applied plane-wise (vectorises; no per-pixel sorting).
fn median_planes(planes: &[Vec<u8>]) -> Vec<u8> {
    let n = planes.len();
    let mut p: Vec<Vec<u8>> = planes.to_vec();
    for round in 0..n {
        let mut i = round % 2;
        while i + 1 < n {
            let (lo, hi) = p.split_at_mut(i + 1);
            for (a, b) in lo[i].iter_mut().zip(hi[0].iter_mut()) {
                let (x, y) = (*a, *b);
                *a = x.min(y);
                *b = x.max(y);
            }
            i += 2;
        }
    }
    p.swap_remove((n - 1) / 2)
}

/// Rates (all learnable pixels, background-only pixels) whose combination gives background
/// pixels `rate` and foreground pixels `rate × FOREGROUND_RATE_SHARE`.
fn split_rate(rate: f64) -> (f64, f64) {
    let fg = rate * FOREGROUND_RATE_SHARE;
    let bg = 1.0 - (1.0 - rate) / (1.0 - fg);
    (fg, bg.clamp(0.0, 1.0))
}

/// Noise σ (grey levels) from the median |frame − background| on a sparse grid (median /
/// 0.6745 for Gaussian noise), using only pixels learned at the background rate when `rates`
/// are given.
fn sparse_noise_sigma(
    frame: &[u8],
    bg: &[u8],
    w: usize,
    rates: Option<(&[i16], usize, usize, i16)>,
) -> f64 {
    let h = frame.len() / w.max(1);
    let mut d: Vec<u8> = Vec::with_capacity((w / 7 + 1) * (h / 7 + 1));
    for y in (3..h).step_by(7) {
        for x in (3..w).step_by(7) {
            if let Some((r, sw, div, r_bg)) = rates {
                let (sy, sx) = (y / div, x / div);
                if sx >= sw || r.get(sy * sw + sx) != Some(&r_bg) {
                    continue;
                }
            }
            let i = y * w + x;
            d.push(frame[i].abs_diff(bg[i]));
        }
    }
    if d.is_empty() {
        return 0.0;
    }
    let mid = d.len() / 2;
    let (_, m, _) = d.select_nth_unstable(mid);
    // Integer differences: interpolate the median within its unit bin for small σ.
    let m = *m as f64;
    let below = d.iter().filter(|&&x| (x as f64) < m).count() as f64;
    let at = d.iter().filter(|&&x| (x as f64) == m).count().max(1) as f64;
    let med = m - 0.5 + (d.len() as f64 / 2.0 - below) / at;
    med.max(0.0) / 0.6745
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_median_and_rate_split() {
        let planes = vec![vec![1, 9, 5], vec![7, 3, 5], vec![4, 4, 200]];
        assert_eq!(median_planes(&planes), vec![4, 4, 5]);
        let seven: Vec<Vec<u8>> = [9u8, 1, 8, 2, 7, 3, 250].iter().map(|&v| vec![v]).collect();
        assert_eq!(median_planes(&seven), vec![7]);
        let (fg, bg) = split_rate(0.05);
        assert!((fg - 0.005).abs() < 1e-12);
        assert!(((1.0 - fg) * (1.0 - bg) - 0.95).abs() < 1e-12);
    }

    /// A scene of two levels (sky 200 above, trees 60 below) under a 5 % exposure ramp, a
    /// region held by the tracker across both: the reference under it must follow the
    /// exposure as its surroundings do (frozen, it would fall 10 grey levels behind the sky).
    #[test]
    fn region_not_learned_follows_the_exposure() {
        let (w, h, div) = (256, 256, 4);
        let scene = |gain: f64| {
            let px: Vec<u8> = (0..w * h)
                .map(|i| ((if i / w < h / 2 { 200.0 } else { 60.0 }) * gain).round() as u8)
                .collect();
            let full = Mat::new_rows_cols_with_data(h as i32, w as i32, &px)
                .unwrap()
                .try_clone()
                .unwrap();
            let mut small = Mat::default();
            imgproc::resize(
                &full,
                &mut small,
                Size::new((w / div) as i32, (h / div) as i32),
                0.0,
                0.0,
                imgproc::INTER_AREA,
            )
            .unwrap();
            (full, small)
        };
        let p = BackgroundParams {
            learning_rate: 0.05,
            bootstrap_frames: 0,
            full_res_update_every: 4,
            deviation_rate: 0.01,
            threshold_min: 10.0,
            threshold_k: 4.0,
        };
        let (full, small) = scene(1.0);
        let mut bg = Background::new(p, div as i32, &full, &small).unwrap();
        let held = PixelRect {
            x: 96,
            y: 96,
            w: 64,
            h: 64,
        };
        let fg = Mat::new_rows_cols_with_default(64, 64, CV_8UC1, Scalar::all(0.0)).unwrap();
        for n in 0..=200 {
            let (full, small) = scene(1.0 + 0.05 * n as f64 / 200.0);
            let mut diff = Mat::default();
            core::absdiff(&small, bg.small(), &mut diff).unwrap();
            bg.learn(&small, &full, &diff, &fg, &[held]).unwrap();
        }
        let f = bg.full().data_bytes().unwrap();
        for row in [100, 120, 140, 150] {
            let inside = f[row * w + 128] as i32;
            let outside = f[row * w + 20] as i32;
            assert!(
                (inside - outside).abs() <= 1,
                "row {row}: held {inside}, around it {outside}"
            );
        }
    }

    #[test]
    fn noise_sigma_of_gaussian_noise() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let n = Normal::new(0.0, 2.5).unwrap();
        let bg = vec![100u8; 700 * 700];
        let frame: Vec<u8> = bg
            .iter()
            .map(|&b| (b as f64 + n.sample(&mut rng)).round() as u8)
            .collect();
        let s = sparse_noise_sigma(&frame, &bg, 700, None);
        assert!((s - 2.5).abs() < 0.15, "{s}");
    }
}
