//! Per-frame rendering: backdrop + drone + bird + foreground, then the camera (exposure
//! drift, sensor noise, optional JPEG), with the drone's true visible mask as ground truth.
//!
//! Speed matters (the bridge will run on rendered frames in real time): the static backdrop
//! is generated once, per frame only the swaying trees and the small silhouettes are drawn,
//! and noise comes from a pre-drawn Gaussian table read at random offsets.

use opencv::core::{Mat, Vector};
use opencv::imgcodecs;
use opencv::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use super::backdrop::Backdrop;
use super::bird::BirdState;
use super::drone::{DronePose, QuadModel};
use super::raster::{rasterize, Coverage};
use crate::camera::PinholeCamera;

/// The camera's imperfections.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorSpec {
    /// Sensor noise, grey levels (standard deviation).
    pub noise_sigma: f32,
    /// Exposure drift: relative gain amplitude of a slow and of a faster term, and their
    /// periods, seconds. Gain = 1 + a1·sin(2πt/p1 + φ1) + a2·sin(2πt/p2 + φ2).
    pub drift: (f64, f64),
    pub drift_period_s: (f64, f64),
    /// JPEG round trip at this quality (1–100) for in-memory frames; `None` = no artefacts.
    /// Frames written to MJPG files get the codec's artefacts regardless.
    pub jpeg_quality: Option<i32>,
    /// Supersampling of silhouette boundary pixels (per axis).
    pub supersampling: usize,
    /// Auto-exposure steps: (time s, factor): from that time on the gain is multiplied by
    /// the factor (a camera re-exposing when the sun comes out).
    #[serde(default)]
    pub exposure_steps: Vec<(f64, f64)>,
}

impl Default for SensorSpec {
    fn default() -> Self {
        SensorSpec {
            noise_sigma: 2.0,
            drift: (0.04, 0.012),
            drift_period_s: (29.0, 7.3),
            jpeg_quality: None,
            supersampling: 5,
            exposure_steps: Vec::new(),
        }
    }
}

/// Ground truth of the drone in one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct DroneTruth {
    /// Centroid of the visible silhouette (coverage-weighted), pixels.
    pub u: f64,
    pub v: f64,
    /// Visible silhouette area Σ coverage, pixels².
    pub area: f64,
    /// Area of the whole silhouette ignoring occlusion and the image edge, pixels².
    pub full_area: f64,
    /// Bounding box of pixels at least half covered: (x, y, w, h), pixels.
    pub bbox: (i32, i32, i32, i32),
    /// Visible coverage per pixel (the true mask).
    pub mask: Coverage,
    /// Pose the frame was rendered with.
    pub pose: DronePose,
    /// Distance from the camera, metres.
    pub distance_m: f64,
    /// Mean grey-level difference between the drone and what it hides, over its silhouette,
    /// after exposure: how much it stands out (a dark drone in front of dark trees does not).
    pub contrast: f64,
}

/// A drone that stands out from what it hides by less than this many noise σ is not
/// detectable by differencing against the background, however large it is.
pub const DETECTABLE_NOISE_SIGMAS: f64 = 3.0;

impl DroneTruth {
    /// Whether it is visible (see [`DroneTruth::visible`]) and stands out from its
    /// background by at least [`DETECTABLE_NOISE_SIGMAS`] × `noise_sigma` grey levels.
    pub fn detectable(&self, noise_sigma: f64) -> bool {
        self.visible() && self.contrast >= DETECTABLE_NOISE_SIGMAS * noise_sigma
    }

    /// Whether enough of the drone is visible to be measured (≥ 4 px² and ≥ 30 % of it).
    pub fn visible(&self) -> bool {
        self.area >= 4.0 && self.area >= 0.3 * self.full_area
    }
}

/// Ground truth of the bird in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BirdTruth {
    pub u: f64,
    pub v: f64,
    /// Visible area, pixels².
    pub area: f64,
}

/// What was rendered.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderTruth {
    /// Exposure gain applied (1 = nominal).
    pub gain: f64,
    pub drone: Option<DroneTruth>,
    /// Every bird or insect in the frame.
    pub birds: Vec<BirdTruth>,
}

const NOISE_TABLE: usize = 1 << 20;

/// Renders frames of one scene.
pub struct Renderer {
    camera: PinholeCamera,
    backdrop: Backdrop,
    model: QuadModel,
    sensor: SensorSpec,
    drift_phase: (f64, f64),
    noise: Vec<f32>,
    rng: ChaCha8Rng,
    radiance: Vec<f32>,
}

/// One distractor rasterized: its layers as (coverage, opacity), whether it is in front of
/// the drone, and its radiance.
type DistractorLayers = (Vec<(Coverage, f32)>, bool, f32);

impl Renderer {
    /// A renderer for `camera` over `backdrop`; `seed` drives the noise.
    pub fn new(
        camera: PinholeCamera,
        backdrop: Backdrop,
        model: QuadModel,
        sensor: SensorSpec,
        seed: u64,
    ) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let normal = Normal::new(0.0f32, sensor.noise_sigma.max(0.0)).expect("sigma is finite");
        let noise = (0..NOISE_TABLE).map(|_| normal.sample(&mut rng)).collect();
        let drift_phase = (
            rng.gen_range(0.0..std::f64::consts::TAU),
            rng.gen_range(0.0..std::f64::consts::TAU),
        );
        let n = camera.width as usize * camera.height as usize;
        Renderer {
            camera,
            backdrop,
            model,
            sensor,
            drift_phase,
            noise,
            rng,
            radiance: vec![0.0; n],
        }
    }

    /// The camera.
    pub fn camera(&self) -> &PinholeCamera {
        &self.camera
    }

    /// The backdrop.
    pub fn backdrop(&self) -> &Backdrop {
        &self.backdrop
    }

    /// The drone model.
    pub fn model(&self) -> &QuadModel {
        &self.model
    }

    /// Exposure gain at `t_s`.
    pub fn gain(&self, t_s: f64) -> f64 {
        let tau = std::f64::consts::TAU;
        let (a1, a2) = self.sensor.drift;
        let (p1, p2) = self.sensor.drift_period_s;
        let steps: f64 = self
            .sensor
            .exposure_steps
            .iter()
            .filter(|(at, _)| *at <= t_s)
            .map(|(_, f)| f)
            .product();
        steps
            * (1.0
                + a1 * (tau * t_s / p1.max(1e-3) + self.drift_phase.0).sin()
                + a2 * (tau * t_s / p2.max(1e-3) + self.drift_phase.1).sin())
    }

    /// Render time `t_s` into `out` (row-major grey, width×height bytes), with the birds and
    /// insects `birds` in the frame.
    pub fn render(
        &mut self,
        t_s: f64,
        drone: Option<&DronePose>,
        birds: &[BirdState],
        out: &mut [u8],
    ) -> RenderTruth {
        let (w, h) = (self.camera.width, self.camera.height);
        assert_eq!(out.len(), w as usize * h as usize, "output buffer size");
        self.backdrop.compose(t_s, &mut self.radiance);
        let ss = self.sensor.supersampling;
        let drone_cov = drone.and_then(|p| {
            let shapes = self.model.silhouette(&self.camera, p)?;
            let depth = (p.position - self.camera.centre).norm();
            Some((rasterize(&shapes, w, h, ss), *p, depth, self.model.radiance))
        });
        // Each distractor as layers of (coverage, opacity), and whether it is in front.
        let drone_depth = drone_cov.as_ref().map(|d| d.2);
        let bird_cov: Vec<DistractorLayers> = birds
            .iter()
            .map(|b| {
                let layers = b
                    .layers()
                    .into_iter()
                    .map(|(shapes, a)| (rasterize(&shapes, w, h, ss), a))
                    .collect();
                (
                    layers,
                    drone_depth.is_some_and(|d| b.depth_m < d),
                    b.radiance,
                )
            })
            .collect();
        let paint = |rad: &mut [f32], cov: &Coverage, value: f32, opacity: f32| {
            for r in 0..cov.h {
                let row = (cov.y0 as usize + r) * w as usize + cov.x0 as usize;
                for c in 0..cov.w {
                    let a = cov.alpha[r * cov.w + c] * opacity;
                    if a > 0.0 {
                        let o = &mut rad[row + c];
                        *o = *o * (1.0 - a) + value * a;
                    }
                }
            }
        };
        let mut contrast = 0.0;
        for front in [false, true] {
            if front {
                if let Some(d) = &drone_cov {
                    contrast = mean_contrast(&self.radiance, w as usize, &d.0, d.3);
                    paint(&mut self.radiance, &d.0, d.3, 1.0);
                }
            }
            for (layers, in_front, value) in &bird_cov {
                if *in_front == front {
                    for (cov, a) in layers {
                        paint(&mut self.radiance, cov, *value, *a);
                    }
                }
            }
        }
        self.backdrop.compose_foreground(&mut self.radiance);

        let gain = self.gain(t_s) as f32;
        let wu = w as usize;
        for (orow, rrow) in out.chunks_exact_mut(wu).zip(self.radiance.chunks_exact(wu)) {
            // Each row reads the noise table at a fresh random offset.
            let off = self.rng.gen_range(0..NOISE_TABLE - wu);
            let nrow = &self.noise[off..off + wu];
            for ((o, &r), &n) in orow.iter_mut().zip(rrow).zip(nrow) {
                *o = (r * gain + n + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
        if let Some(q) = self.sensor.jpeg_quality {
            jpeg_round_trip(out, w, h, q);
        }

        let drone_truth = drone_cov.map(|(cov, pose, depth, _)| {
            let full_area = cov.area();
            let mut vis = cov;
            for r in 0..vis.h {
                for c in 0..vis.w {
                    let a = &mut vis.alpha[r * vis.w + c];
                    if *a > 0.0 {
                        let (x, y) = (vis.x0 + c as i32, vis.y0 + r as i32);
                        let mut keep = 1.0 - self.backdrop.foreground_alpha(x, y);
                        for (layers, in_front, _) in &bird_cov {
                            if *in_front {
                                for (cov, op) in layers {
                                    keep *= 1.0 - cov.at(x, y) * op;
                                }
                            }
                        }
                        *a *= keep;
                    }
                }
            }
            let (u, v) = vis.centroid().unwrap_or((f64::NAN, f64::NAN));
            DroneTruth {
                u,
                v,
                area: vis.area(),
                full_area: full_area_unclipped(&self.model, &self.camera, &pose, full_area),
                bbox: vis.bbox(0.5).unwrap_or((0, 0, 0, 0)),
                mask: vis,
                pose,
                distance_m: depth,
                contrast: contrast * gain as f64,
            }
        });
        let birds = bird_cov
            .iter()
            .filter_map(|(layers, _, _)| {
                let (cov, _) = layers.last()?;
                let (u, v) = cov.centroid()?;
                Some(BirdTruth {
                    u,
                    v,
                    area: cov.area(),
                })
            })
            .collect();
        RenderTruth {
            gain: gain as f64,
            drone: drone_truth,
            birds,
        }
    }
}

/// Coverage-weighted mean |value − background| over `cov` (radiance, row-major `w` wide).
fn mean_contrast(rad: &[f32], w: usize, cov: &Coverage, value: f32) -> f64 {
    let (mut sum, mut wsum) = (0.0f64, 0.0f64);
    for r in 0..cov.h {
        let row = (cov.y0 as usize + r) * w + cov.x0 as usize;
        for c in 0..cov.w {
            let a = cov.alpha[r * cov.w + c] as f64;
            if a > 0.0 {
                sum += a * (value - rad[row + c]).abs() as f64;
                wsum += a;
            }
        }
    }
    if wsum > 0.0 {
        sum / wsum
    } else {
        0.0
    }
}

/// Area of the silhouette without clipping at the image edge (render once more on a canvas
/// big enough when the drone touches the edge).
fn full_area_unclipped(
    model: &QuadModel,
    cam: &PinholeCamera,
    pose: &DronePose,
    clipped: f64,
) -> f64 {
    let Some(shapes) = model.silhouette(cam, pose) else {
        return clipped;
    };
    let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for s in &shapes {
        let b = s.bounds();
        u0 = u0.min(b.0);
        v0 = v0.min(b.1);
        u1 = u1.max(b.2);
        v1 = v1.max(b.3);
    }
    if u0 >= 1.0 && v0 >= 1.0 && u1 <= cam.width as f64 - 1.0 && v1 <= cam.height as f64 - 1.0 {
        return clipped;
    }
    let shifted: Vec<_> = shapes
        .iter()
        .map(|s| {
            let d = nalgebra::Vector2::new(2.0 - u0, 2.0 - v0);
            match *s {
                super::raster::Shape::Ellipse {
                    c,
                    q,
                    semi_minor,
                    half_extent,
                } => super::raster::Shape::Ellipse {
                    c: c + d,
                    q,
                    semi_minor,
                    half_extent,
                },
                super::raster::Shape::Capsule { a, b, r } => super::raster::Shape::Capsule {
                    a: a + d,
                    b: b + d,
                    r,
                },
            }
        })
        .collect();
    rasterize(
        &shifted,
        (u1 - u0 + 4.0) as u32 + 1,
        (v1 - v0 + 4.0) as u32 + 1,
        3,
    )
    .area()
}

/// Encode and decode in place as JPEG at `quality` (adds block and ringing artefacts).
pub fn jpeg_round_trip(buf: &mut [u8], w: u32, h: u32, quality: i32) {
    let Ok(m) = Mat::new_rows_cols_with_data(h as i32, w as i32, buf) else {
        return;
    };
    let mut enc = Vector::<u8>::new();
    let params =
        Vector::<i32>::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, quality.clamp(1, 100)]);
    if imgcodecs::imencode(".jpg", &m, &mut enc, &params).unwrap_or(false) {
        if let Ok(dec) = imgcodecs::imdecode(&enc, imgcodecs::IMREAD_GRAYSCALE) {
            if let Ok(bytes) = dec.data_bytes() {
                if bytes.len() == buf.len() {
                    buf.copy_from_slice(bytes);
                }
            }
        }
    }
}
