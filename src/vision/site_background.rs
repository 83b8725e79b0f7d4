//! The site's background: the per-pixel median of frames sampled over the collection flight.
//!
//! A drone that hovers still from the moment the bridge starts (or holds over the pad when a
//! companion computer reboots) is in every frame of the start-up median, so the detector's
//! reference takes it in and never shows it. Filling the patch from its surroundings
//! ([`super::reseed`]) is only sound on a smooth ring (sky); in front of a tree line it would
//! draw a ghost. The only clean source of what lies behind the drone there is a view of the
//! same place without it: the collection flight moves the drone all over the site, so no
//! pixel sees it in most of the sampled frames, and their median is the site as the camera
//! sees it. `collect` writes it into the session, `train` keeps it beside the model, and the
//! bridge fills the patch from it, mapped onto today's light by an exposure gain fitted on
//! the band around the patch, and only where that band agrees with it within the sensor's
//! noise (a camera moved since the collection does not, and then nothing is changed).

use std::path::{Path, PathBuf};

use opencv::core::{Mat, Vector, CV_8UC1};
use opencv::imgcodecs;
use opencv::prelude::*;

use super::reseed::{Patch, MAX_RING_SPREAD};
use super::{Frame, FrameSource, SourceError, SourceInfo, SourceStats};
use crate::error::{Error, Result};

/// Time between sampled frames, µs: longer than a drone takes to cross its own span at
/// survey speed, so consecutive samples do not see it in the same place.
pub const SAMPLE_INTERVAL_US: i64 = 2_000_000;
/// Most samples kept; when full, every other one is dropped and the spacing doubles, so the
/// samples stay spread over the whole flight (memory: this many grey frames).
const MAX_SAMPLES: usize = 32;
/// Fewest samples a median is taken of: with 9, the drone must sit on a pixel in 5 samples
/// spread over 16 s or more to enter the median.
pub const MIN_SAMPLES: usize = 9;
/// Width of the band around a patch on which the site background is matched, pixels.
const BAND_PX: usize = 3;
/// The band's gain must lie within this factor of 1 (an exposure change; more is not the
/// same view).
const MAX_GAIN_FACTOR: f64 = 2.0;

/// The model's file `M.json` → its site background `M.background.png`.
pub fn beside_model(model: &Path) -> PathBuf {
    model.with_extension("background.png")
}

/// A grey image of the site without the drone, full resolution, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct SiteBackground {
    width: usize,
    height: usize,
    pixels: Vec<u8>,
}

impl SiteBackground {
    /// A `width`×`height` image (pixels) from its row-major grey levels.
    pub fn new(width: usize, height: usize, pixels: Vec<u8>) -> Option<SiteBackground> {
        (width > 0 && height > 0 && pixels.len() == width * height).then_some(SiteBackground {
            width,
            height,
            pixels,
        })
    }

    /// Image width, pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Image height, pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Grey level at pixel column `x`, row `y`.
    pub fn at(&self, x: usize, y: usize) -> u8 {
        self.pixels[y * self.width + x]
    }

    /// Read a grey PNG; an unreadable or empty file is bad input naming it.
    pub fn load(path: &Path) -> Result<SiteBackground> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, "read", e))?;
        let buf = Vector::<u8>::from_slice(&bytes);
        let m = imgcodecs::imdecode(&buf, imgcodecs::IMREAD_GRAYSCALE)
            .map_err(|e| Error::bad_input(path, format!("not an image: {e}")))?;
        if m.empty() || m.typ() != CV_8UC1 {
            return Err(Error::bad_input(path, "not a readable grey image"));
        }
        let m = if m.is_continuous() {
            m
        } else {
            m.try_clone()
                .map_err(|e| Error::bad_input(path, e.to_string()))?
        };
        let px = m
            .data_bytes()
            .map_err(|e| Error::bad_input(path, e.to_string()))?
            .to_vec();
        SiteBackground::new(m.cols() as usize, m.rows() as usize, px)
            .ok_or_else(|| Error::bad_input(path, "empty image"))
    }

    /// Write as a PNG, atomically: a killed process leaves the previous file or the new one.
    pub fn save(&self, path: &Path) -> Result<()> {
        let m = Mat::new_rows_cols_with_data(self.height as i32, self.width as i32, &self.pixels)
            .map_err(|e| Error::Runtime(format!("{}: {e}", path.display())))?;
        let mut buf = Vector::<u8>::new();
        imgcodecs::imencode(".png", &m, &mut buf, &Vector::new())
            .map_err(|e| Error::Runtime(format!("{}: encoding: {e}", path.display())))?;
        let tmp = path.with_extension("png.tmp");
        std::fs::write(&tmp, buf.as_slice()).map_err(|e| Error::io(&tmp, "write", e))?;
        std::fs::rename(&tmp, path).map_err(|e| Error::io(path, "write", e))
    }
}

/// The exposure gain taking the site background onto a reference image over a band.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BandFit {
    /// reference ≈ gain · site (grey levels).
    pub gain: f64,
    /// Robust spread (1.4826 × median absolute residual) of the band about the fit, grey
    /// levels.
    pub spread: f64,
}

/// Fit `reference(x, y)` (grey levels) ≈ gain · `site` on the band of [`BAND_PX`] pixels
/// around `p` (full-resolution pixels; the band is clipped to the image), with one refit
/// after dropping residuals beyond 3 robust σ. A gain alone, as the detector follows an
/// exposure step ([`super::background::Background::follow_exposure_step`]): a free offset
/// as well is ill-determined on a band of nearly one grey level (sky), and a level one grey
/// level off inside the patch moves a small drone's measured area by several per cent.
/// `None` when the band is too small or dark, or the site's size is not the reference's.
pub fn fit_band(
    site: &SiteBackground,
    p: &Patch,
    width: usize,
    height: usize,
    reference: impl Fn(usize, usize) -> f64,
) -> Option<BandFit> {
    if site.width != width || site.height != height {
        return None;
    }
    let (x0, y0) = (p.x.saturating_sub(BAND_PX), p.y.saturating_sub(BAND_PX));
    let (x1, y1) = (
        (p.x + p.w + BAND_PX).min(width),
        (p.y + p.h + BAND_PX).min(height),
    );
    let inside = |x: usize, y: usize| x >= p.x && x < p.x + p.w && y >= p.y && y < p.y + p.h;
    let pairs: Vec<(f64, f64)> = (y0..y1)
        .flat_map(|y| (x0..x1).map(move |x| (x, y)))
        .filter(|&(x, y)| !inside(x, y))
        .map(|(x, y)| (site.at(x, y) as f64, reference(x, y)))
        .collect();
    let fit = |keep: &dyn Fn(&(f64, f64)) -> bool| -> Option<f64> {
        let (mut n, mut ss, mut sr) = (0usize, 0.0, 0.0);
        for q in pairs.iter().filter(|q| keep(q)) {
            n += 1;
            ss += q.0 * q.0;
            sr += q.0 * q.1;
        }
        (n >= 16 && ss > 0.0).then(|| sr / ss)
    };
    let spread_of = |g: f64| {
        let mut r: Vec<f64> = pairs.iter().map(|q| (q.1 - g * q.0).abs()).collect();
        let mid = r.len() / 2;
        1.4826 * *r.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1
    };
    let g = fit(&|_| true)?;
    let s = spread_of(g).max(0.5);
    let gain = fit(&|q| (q.1 - g * q.0).abs() <= 3.0 * s)?;
    Some(BandFit {
        gain,
        spread: spread_of(gain),
    })
}

impl BandFit {
    /// Whether the band says the site background is today's view: the same scene within
    /// the sensor's noise ([`MAX_RING_SPREAD`], the bar the smooth-ring fill uses) under a
    /// plausible exposure change.
    pub fn agrees(&self) -> bool {
        self.spread <= MAX_RING_SPREAD
            && self.gain >= 1.0 / MAX_GAIN_FACTOR
            && self.gain <= MAX_GAIN_FACTOR
    }
}

/// Picks the frames to sample: the first, then one at least [`SAMPLE_INTERVAL_US`] after
/// the last picked.
#[derive(Debug, Clone, Default)]
pub struct Sampler {
    last_us: Option<i64>,
}

impl Sampler {
    /// Whether the frame captured at `t_us` (µs) is sampled.
    pub fn take(&mut self, t_us: i64) -> bool {
        let due = self.last_us.is_none_or(|l| t_us - l >= SAMPLE_INTERVAL_US);
        if due {
            self.last_us = Some(t_us);
        }
        due
    }
}

/// Collects sampled frames of one size and gives their per-pixel median.
#[derive(Debug, Clone, Default)]
pub struct BackgroundRecorder {
    size: Option<(usize, usize)>,
    samples: Vec<Vec<u8>>,
    /// Keep one of this many offered samples.
    stride: u64,
    offered: u64,
}

impl BackgroundRecorder {
    /// An empty recorder.
    pub fn new() -> Self {
        BackgroundRecorder {
            stride: 1,
            ..Default::default()
        }
    }

    /// Offer a sampled `width`×`height` grey frame (row-major); frames of another size than
    /// the first are ignored (a source does not change size; a mixed median would be noise).
    pub fn push(&mut self, width: usize, height: usize, pixels: &[u8]) {
        if pixels.len() != width * height
            || *self.size.get_or_insert((width, height)) != (width, height)
        {
            return;
        }
        self.offered += 1;
        if (self.offered - 1) % self.stride != 0 {
            return;
        }
        self.samples.push(pixels.to_vec());
        if self.samples.len() == MAX_SAMPLES {
            let kept: Vec<Vec<u8>> = self.samples.drain(..).step_by(2).collect();
            self.samples = kept;
            self.stride *= 2;
        }
    }

    /// Samples held.
    pub fn samples(&self) -> usize {
        self.samples.len()
    }

    /// The per-pixel median of the samples, once there are [`MIN_SAMPLES`].
    pub fn median(&self) -> Option<SiteBackground> {
        let (w, h) = self.size?;
        if self.samples.len() < MIN_SAMPLES {
            return None;
        }
        let n = self.samples.len();
        let mut column = vec![0u8; n];
        let pixels = (0..w * h)
            .map(|i| {
                for (c, s) in column.iter_mut().zip(&self.samples) {
                    *c = s[i];
                }
                *column.select_nth_unstable(n / 2).1
            })
            .collect();
        SiteBackground::new(w, h, pixels)
    }
}

/// A frame source that samples the frames passing through it into a [`BackgroundRecorder`].
pub struct Recording<'a> {
    inner: &'a mut dyn FrameSource,
    sampler: Sampler,
    recorder: BackgroundRecorder,
}

impl<'a> Recording<'a> {
    /// Record what `inner` gives.
    pub fn new(inner: &'a mut dyn FrameSource) -> Self {
        Recording {
            inner,
            sampler: Sampler::default(),
            recorder: BackgroundRecorder::new(),
        }
    }

    /// The samples so far.
    pub fn recorder(&self) -> &BackgroundRecorder {
        &self.recorder
    }
}

impl FrameSource for Recording<'_> {
    fn info(&self) -> &SourceInfo {
        self.inner.info()
    }

    fn next_frame(&mut self) -> std::result::Result<Option<Frame>, SourceError> {
        let f = self.inner.next_frame()?;
        if let Some(f) = f.as_ref().filter(|f| self.sampler.take(f.t_us)) {
            self.recorder
                .push(f.width() as usize, f.height() as usize, f.pixels());
        }
        Ok(f)
    }

    fn stats(&self) -> SourceStats {
        self.inner.stats()
    }
}

#[cfg(test)]
#[path = "site_background_tests.rs"]
mod tests;
