//! The regression core: blob measurements (u, v, area, w, h) → site NED position + per-axis σ.
//!
//! Every regressor predicts one value per axis (as the paper does) and a per-axis σ calibrated
//! on held-out rows so that about `sigma_coverage` of errors fall within ±1.96σ; the bridge
//! sends σ² as the message covariance. [`fit`] is the single entry point that trains any
//! regressor, calibrates σ and returns a [`Model`].

pub mod best;
pub mod gbdt;
pub mod geometric;
pub mod kernel;
pub mod lm;
pub mod lsboost;
pub mod metrics;
pub mod model_file;
pub mod planar;
pub mod settings;
pub mod sigma;
pub mod split;
pub mod svr;
pub mod validate;

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use settings::{RegressionSettings, TrainingSettings};

/// The regressors `train --regressor` and `eval --compare` know.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum RegressorKind {
    /// The paper's baseline: 100 least-squares boosted trees per axis.
    Lsboost,
    /// Gaussian kernel regression (random features + ridge), the paper's first comparison.
    Kernel,
    /// Linear epsilon-insensitive SVM regression, the paper's second comparison.
    Svr,
    /// groundcam's regressor: self-calibrated camera geometry + boosted residuals.
    Best,
}

impl RegressorKind {
    /// All regressors, in the order of the comparison table.
    pub const ALL: [RegressorKind; 4] = [
        RegressorKind::Kernel,
        RegressorKind::Svr,
        RegressorKind::Lsboost,
        RegressorKind::Best,
    ];

    /// The name used on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            RegressorKind::Lsboost => "lsboost",
            RegressorKind::Kernel => "kernel",
            RegressorKind::Svr => "svr",
            RegressorKind::Best => "best",
        }
    }
}

/// One blob measurement in image coordinates (pixels; origin top-left, u right, v down).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// Centroid column, px.
    pub u: f64,
    /// Centroid row, px.
    pub v: f64,
    /// Blob area, px².
    pub area: f64,
    /// Bounding-box width, px.
    pub w: Option<f64>,
    /// Bounding-box height, px.
    pub h: Option<f64>,
    /// The vehicle's attitude at the frame's capture time (from its ATTITUDE stream), when
    /// known: what turns a quadcopter's yaw-dependent silhouette into a usable range cue.
    #[serde(default)]
    pub att: Option<Attitude>,
}

/// A vehicle attitude: ZYX Euler angles body (FRD) → local NED, radians, as MAVLink's ATTITUDE
/// reports them (yaw 0 = north, positive towards east).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Attitude {
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
}

impl Attitude {
    /// Rotation body → NED.
    pub fn rotation(&self) -> nalgebra::Rotation3<f64> {
        nalgebra::Rotation3::from_euler_angles(self.roll, self.pitch, self.yaw)
    }
}

/// A measurement a model can use, in the order the model file lists them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FeatureName {
    U,
    V,
    Area,
    W,
    H,
}

impl FeatureName {
    /// Value of this feature in `o` (NaN when the observation lacks it).
    pub fn value(self, o: &Observation) -> f64 {
        match self {
            FeatureName::U => o.u,
            FeatureName::V => o.v,
            FeatureName::Area => o.area,
            FeatureName::W => o.w.unwrap_or(f64::NAN),
            FeatureName::H => o.h.unwrap_or(f64::NAN),
        }
    }
}

/// The paper's features.
pub const PAPER_FEATURES: [FeatureName; 3] = [FeatureName::U, FeatureName::V, FeatureName::Area];

/// A position estimate in the model's site NED frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Position, metres (north, east, down).
    pub ned: Vector3<f64>,
    /// Per-axis standard deviation, metres.
    pub sigma: Vector3<f64>,
}

/// Labelled training rows.
#[derive(Debug, Clone, Copy)]
pub struct TrainData<'a> {
    pub obs: &'a [Observation],
    /// True positions, site NED metres.
    pub labels: &'a [Vector3<f64>],
    /// Capture times, seconds (used to hold out contiguous time for calibration).
    pub times: &'a [f64],
    /// Image size (width, height) in pixels, when known: lets `best` calibrate the camera
    /// from a flight at one height (principal point at the image centre).
    pub image: Option<(u32, u32)>,
}

impl TrainData<'_> {
    fn pick(&self, idx: &[usize]) -> OwnedData {
        OwnedData {
            obs: split::pick(self.obs, idx),
            labels: split::pick(self.labels, idx),
            times: split::pick(self.times, idx),
            image: self.image,
        }
    }
}

struct OwnedData {
    obs: Vec<Observation>,
    labels: Vec<Vector3<f64>>,
    times: Vec<f64>,
    image: Option<(u32, u32)>,
}

impl OwnedData {
    fn view(&self) -> TrainData<'_> {
        TrainData {
            obs: &self.obs,
            labels: &self.labels,
            times: &self.times,
            image: self.image,
        }
    }
}

/// The fitted point predictor of each regressor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum PointModel {
    Lsboost(lsboost::LsBoostModel),
    Kernel(kernel::KernelModel),
    Svr(svr::SvrModel),
    Best(Box<best::BestModel>),
}

impl PointModel {
    /// Position (site NED, m) and, for models that know it, an uncalibrated σ shape (m).
    pub fn predict(&self, o: &Observation) -> (Vector3<f64>, Option<Vector3<f64>>) {
        match self {
            PointModel::Lsboost(m) => (m.predict(o), None),
            PointModel::Kernel(m) => (m.predict(o), None),
            PointModel::Svr(m) => (m.predict(o), None),
            PointModel::Best(m) => {
                let (p, s) = m.predict(o);
                (p, Some(s))
            }
        }
    }

    fn kind(&self) -> RegressorKind {
        match self {
            PointModel::Lsboost(_) => RegressorKind::Lsboost,
            PointModel::Kernel(_) => RegressorKind::Kernel,
            PointModel::Svr(_) => RegressorKind::Svr,
            PointModel::Best(_) => RegressorKind::Best,
        }
    }
}

/// A fitted regressor with its σ model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Model {
    /// Which regressor this is.
    pub regressor: RegressorKind,
    /// Measurements used, in order.
    pub features: Vec<FeatureName>,
    /// Position predictor.
    pub point: PointModel,
    /// σ predictor, calibrated on held-out rows.
    pub sigma: sigma::SigmaModel,
}

impl Model {
    /// Predict one observation.
    pub fn predict(&self, o: &Observation) -> Estimate {
        let (ned, shape) = self.point.predict(o);
        Estimate {
            ned,
            sigma: self.sigma.sigma(o, shape),
        }
    }

    /// Predict many observations.
    pub fn predict_all(&self, obs: &[Observation]) -> Vec<Estimate> {
        obs.iter().map(|o| self.predict(o)).collect()
    }
}

/// Features a regressor uses on data with (`has_bbox`) or without bounding boxes.
pub fn features_for(
    kind: RegressorKind,
    settings: &RegressionSettings,
    has_bbox: bool,
) -> Vec<FeatureName> {
    let mut f = PAPER_FEATURES.to_vec();
    if kind == RegressorKind::Best && settings.best.use_bbox && has_bbox {
        f.extend([FeatureName::W, FeatureName::H]);
    }
    f
}

fn fit_point(
    kind: RegressorKind,
    features: &[FeatureName],
    reg: &RegressionSettings,
    seed: u64,
    data: TrainData,
    holdout: Option<TrainData>,
) -> Result<PointModel> {
    Ok(match kind {
        RegressorKind::Lsboost => PointModel::Lsboost(lsboost::LsBoostModel::fit(
            &reg.lsboost,
            features,
            data.obs,
            data.labels,
        )),
        RegressorKind::Kernel => PointModel::Kernel(kernel::KernelModel::fit(
            &reg.kernel,
            features,
            seed,
            data.obs,
            data.labels,
        )?),
        RegressorKind::Svr => PointModel::Svr(svr::SvrModel::fit(
            &reg.svr,
            features,
            seed,
            data.obs,
            data.labels,
        )),
        RegressorKind::Best => PointModel::Best(Box::new(best::BestModel::fit(
            &reg.best, features, data, holdout,
        )?)),
    })
}

/// Train `kind` on `data`: fit on most of the rows, calibrate σ on a held-out contiguous share
/// (`training.calibration_fraction`), then refit the point model on every row.
pub fn fit(
    kind: RegressorKind,
    reg: &RegressionSettings,
    training: &TrainingSettings,
    has_bbox: bool,
    data: TrainData,
) -> Result<Model> {
    let n = data.obs.len();
    if n < 20 {
        return Err(Error::Usage(format!(
            "{n} labelled rows are too few to train a model (need at least 20)"
        )));
    }
    let features = features_for(kind, reg, has_bbox);
    // `best` learns from what the camera geometry can explain: rows where the tracker
    // followed something else (foliage before take-off, a ghost) are left out.
    let kept;
    let data = if kind == RegressorKind::Best {
        match geometric_inliers(data) {
            Some(idx) if idx.len() < n && idx.len() >= 20 => {
                tracing::info!(
                    "best: {} of {n} rows left out: their pixel does not fit the camera the other rows calibrate (tracker on another object?)",
                    n - idx.len()
                );
                kept = data.pick(&idx);
                kept.view()
            }
            _ => data,
        }
    } else {
        data
    };
    // Hold out contiguous stretches of time (with guards) for σ and the model's own choices:
    // neighbouring 25 Hz frames would make both look better than they are on new minutes.
    let every = (1.0 / training.calibration_fraction).round().max(2.0) as usize;
    let cal = split::blocked_split(data.times, 2 * every, every, training.guard_s);
    let fit_part = data.pick(&cal.train);
    let cal_part = data.pick(&cal.validation);
    let first = fit_point(
        kind,
        &features,
        reg,
        training.seed,
        fit_part.view(),
        Some(cal_part.view()),
    )?;
    let sigma = match &first {
        // The σ the bridge sends as covariance: calibrated on K contiguous folds of time,
        // each predicted by a refit that did not see it, so it holds on new minutes of flight
        // and not just on two held-out stretches.
        PointModel::Best(b) => {
            best_sigma_cross_fitted(b, reg, training, data).unwrap_or_else(|| {
                sigma::SigmaModel::calibrate(
                    &first,
                    &features,
                    &cal_part.obs,
                    &cal_part.labels,
                    training.sigma_coverage,
                )
            })
        }
        _ => sigma::SigmaModel::calibrate(
            &first,
            &features,
            &cal_part.obs,
            &cal_part.labels,
            training.sigma_coverage,
        ),
    };
    let point = match first {
        // The residual correction decision made on the held-out part carries over.
        PointModel::Best(ref b) => PointModel::Best(Box::new(b.refit(&reg.best, data)?)),
        _ => fit_point(kind, &features, reg, training.seed, data, None)?,
    };
    debug_assert_eq!(point.kind(), kind);
    // `best` may have dropped cues it measured no use for.
    let features = match &point {
        PointModel::Best(b) => b.features.clone(),
        _ => features,
    };
    Ok(Model {
        regressor: kind,
        features,
        point,
        sigma,
    })
}

/// Rows whose pixel agrees with the camera the rows calibrate; `None` if no camera can be
/// fitted. A consensus search first (DLT on 400 seeded random draws of 12 rows not stuck on a
/// still pixel while their labels fly, the camera most rows agree with within 25 px wins), so that a stretch of frames on the wrong object
/// cannot bend the starting camera; then two rounds of dropping reprojection errors beyond
/// max(10 robust σ, 20 px) of the camera refitted on the agreeing rows.
pub fn geometric_inliers(data: TrainData) -> Option<Vec<usize>> {
    use rand::seq::SliceRandom;
    use rand::SeedableRng;
    let (w, h) = data.image.unwrap_or((0, 0));
    let n = data.obs.len();
    let uv_all: Vec<Vector2<f64>> = data.obs.iter().map(|o| Vector2::new(o.u, o.v)).collect();
    let agreeing = |cam: &crate::camera::PinholeCamera, limit: f64| -> Vec<usize> {
        (0..n)
            .filter(|&i| {
                cam.project(&data.labels[i])
                    .is_some_and(|q| (q.u - uv_all[i].x).hypot(q.v - uv_all[i].y) <= limit)
            })
            .collect()
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x0001_e70f_5eed);
    let all: Vec<usize> = (0..n).collect();
    // Draws come from rows that are not stuck: a camera that does not move sees a flying
    // drone move, so a row whose pixel stays put while its label flies metres is on
    // something else (a swaying crown at the tree line, a ghost), and when such rows are
    // most of the flight, random draws of 12 are almost never all on the drone.
    let moving = not_stuck(data.times, &uv_all, data.labels);
    let pool = if moving.len() >= 3 * CONSENSUS_DRAW {
        moving
    } else {
        all.clone()
    };
    // The image's size, or when it is not known the extent the pixels reach.
    let lens_scale_px = if w > 0 && h > 0 {
        f64::from(w.max(h))
    } else {
        uv_all.iter().map(|p| p.x.max(p.y)).fold(1.0, f64::max)
    };
    let mut idx: Vec<usize> = Vec::new();
    for _ in 0..CONSENSUS_DRAWS {
        let draw: Vec<usize> = pool
            .choose_multiple(&mut rng, CONSENSUS_DRAW.min(n))
            .copied()
            .collect();
        let uv: Vec<Vector2<f64>> = draw.iter().map(|&i| uv_all[i]).collect();
        let xyz: Vec<Vector3<f64>> = draw.iter().map(|&i| data.labels[i]).collect();
        if let Ok(fit) = geometric::calibrate_with(&uv, &xyz, w, h, 0) {
            if !lens_plausible(&fit.camera, lens_scale_px) {
                continue;
            }
            let agree = agreeing(&fit.camera, 25.0);
            if agree.len() > idx.len() {
                idx = agree;
            }
        }
    }
    if idx.len() < 12 {
        idx = all;
    }
    for _ in 0..3 {
        let uv: Vec<Vector2<f64>> = idx.iter().map(|&i| uv_all[i]).collect();
        let xyz: Vec<Vector3<f64>> = idx.iter().map(|&i| data.labels[i]).collect();
        let fit = geometric::calibrate(&uv, &xyz, w, h).ok()?;
        let next = agreeing(&fit.camera, (10.0 * fit.robust_sigma_px).max(20.0));
        if next == idx {
            break;
        }
        idx = next;
    }
    Some(idx)
}

/// Focal lengths a consensus camera may have, as multiples of the image's larger side: a
/// horizontal field of view between about 10° (6×) and 136° (0.2×) — any real lens. A DLT on
/// twelve rows can return a camera with a focal length of a few pixels that squeezes every
/// label into one small patch of the image; it then "agrees" with every row of a blob that
/// never moved (a crown at the tree line held for most of a collection) and wins the
/// consensus against the drone.
const LENS_FOCAL_MIN: f64 = 0.2;
const LENS_FOCAL_MAX: f64 = 6.0;
/// Largest fx/fy of a consensus camera (video pixels are square; 2 allows anamorphic video).
const LENS_ASPECT_MAX: f64 = 2.0;

/// Whether `cam` could be a real lens on an image whose larger side is `scale_px` pixels.
fn lens_plausible(cam: &crate::camera::PinholeCamera, scale_px: f64) -> bool {
    let (fx, fy) = (cam.k[(0, 0)].abs(), cam.k[(1, 1)].abs());
    let in_range = |f: f64| (LENS_FOCAL_MIN * scale_px..=LENS_FOCAL_MAX * scale_px).contains(&f);
    in_range(fx) && in_range(fy) && fx.max(fy) <= LENS_ASPECT_MAX * fx.min(fy)
}

/// Rows per consensus draw of [`geometric_inliers`] (the DLT needs 6; 12 steady it), and
/// draws: with three in four drawable rows on the drone, 400 draws of 12 miss an all-drone
/// draw with probability (1 − 0.75¹²)⁴⁰⁰ ≈ 3e-6.
const CONSENSUS_DRAW: usize = 12;
const CONSENSUS_DRAWS: usize = 400;

/// A row is stuck when, about this long before or after it, its label has moved at least
/// [`STUCK_LABEL_M`] while its pixel moved less than [`STUCK_PIXEL_PX`]: s, m, px. A drone
/// 150 m away flying 6 m across the view of an 800 px focal length moves 32 px; a crown at
/// the tree line or a ghost that the tracker kept wanders by a few pixels as its
/// segmentation changes. Only flight straight along the viewing ray keeps the pixel, and
/// those rows are only left out of the draws, not of the fit.
pub(crate) const STUCK_AFTER_S: f64 = 2.0;
const STUCK_LABEL_M: f64 = 6.0;
pub(crate) const STUCK_PIXEL_PX: f64 = 8.0;

/// Rows that are not stuck (see [`STUCK_AFTER_S`]); a row with no partner about that long
/// before or after it counts as not stuck. Partners are searched by time, in any row order.
fn not_stuck(times: &[f64], uv: &[Vector2<f64>], labels: &[Vector3<f64>]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..times.len()).collect();
    order.sort_by(|&a, &b| times[a].total_cmp(&times[b]));
    let sorted_t: Vec<f64> = order.iter().map(|&i| times[i]).collect();
    let partner = |i: usize, dt: f64| -> Option<usize> {
        let want = times[i] + dt;
        let k = sorted_t.partition_point(|&t| t < want);
        // The nearest row in time to `want` of the two around it.
        let j = [k.checked_sub(1), Some(k)]
            .into_iter()
            .flatten()
            .filter_map(|k| order.get(k).copied())
            .min_by(|&a, &b| (times[a] - want).abs().total_cmp(&(times[b] - want).abs()))?;
        ((times[j] - want).abs() <= 0.5 * STUCK_AFTER_S).then_some(j)
    };
    (0..times.len())
        .filter(|&i| {
            ![STUCK_AFTER_S, -STUCK_AFTER_S].iter().any(|&dt| {
                partner(i, dt).is_some_and(|j| {
                    (labels[j] - labels[i]).norm() >= STUCK_LABEL_M
                        && (uv[j] - uv[i]).norm() < STUCK_PIXEL_PX
                })
            })
        })
        .collect()
}

/// Folds of the cross-fitted σ calibration of `best`.
const SIGMA_FOLDS: usize = 5;
/// At most this many training rows per σ fold refit.
const SIGMA_FIT_ROWS: usize = 20_000;

fn best_sigma_cross_fitted(
    chosen: &best::BestModel,
    reg: &RegressionSettings,
    training: &TrainingSettings,
    data: TrainData,
) -> Option<sigma::SigmaModel> {
    let mut resid = Vec::with_capacity(data.obs.len());
    let mut shapes = Vec::with_capacity(data.obs.len());
    for f in 0..SIGMA_FOLDS {
        let s = split::fold_split(data.times, SIGMA_FOLDS, f, training.guard_s);
        if s.train.len() < 20 || s.validation.is_empty() {
            continue;
        }
        // The residual distribution, not the last centimetre of fit, is what σ needs: on
        // big sets each fold's refit sees an evenly spread subset of its training rows.
        let stride = s.train.len().div_ceil(SIGMA_FIT_ROWS).max(1);
        let train: Vec<usize> = s.train.iter().step_by(stride).copied().collect();
        let part = data.pick(&train);
        // A fold whose remaining flight cannot calibrate the camera (e.g. too flat once a
        // fifth of it is gone) gives no residuals; the others still do.
        let model = match chosen.refit(&reg.best, part.view()) {
            Ok(m) => m,
            Err(e) => {
                tracing::debug!("σ fold {f} skipped: {e}");
                continue;
            }
        };
        for &i in &s.validation {
            let (p, shape) = model.predict(&data.obs[i]);
            resid.push(p - data.labels[i]);
            shapes.push(shape);
        }
    }
    if resid.len() < 20 {
        return None;
    }
    Some(sigma::SigmaModel::scaled(
        &resid,
        &shapes,
        training.sigma_coverage,
    ))
}

/// Feature row of `o` for the listed features.
pub fn feature_row(features: &[FeatureName], o: &Observation, out: &mut Vec<f64>) {
    out.clear();
    out.extend(features.iter().map(|f| f.value(o)));
}

/// Column-major feature matrix for the listed features.
pub fn feature_columns(features: &[FeatureName], obs: &[Observation]) -> Vec<Vec<f64>> {
    features
        .iter()
        .map(|f| obs.iter().map(|o| f.value(o)).collect())
        .collect()
}

/// Score `model` on labelled rows: Metrics JSON with σ coverage.
pub fn score(model: &Model, obs: &[Observation], labels: &[Vector3<f64>]) -> metrics::Metrics {
    let est = model.predict_all(obs);
    let pred: Vec<Vector3<f64>> = est.iter().map(|e| e.ned).collect();
    let sigma: Vec<Vector3<f64>> = est.iter().map(|e| e.sigma).collect();
    metrics::metrics(&pred, labels, Some(&sigma))
}

/// The validation split of `kind` over rows with capture times `times` (s).
pub fn validation_split(
    kind: settings::SplitKind,
    times: &[f64],
    training: &TrainingSettings,
) -> split::Split {
    match kind {
        settings::SplitKind::Random => {
            split::random_split(times.len(), training.validation_fraction, training.seed)
        }
        settings::SplitKind::Blocked => {
            let every = (1.0 / training.validation_fraction).round().max(2.0) as usize;
            split::blocked_split(times, training.blocks, every, training.guard_s)
        }
    }
}

#[cfg(test)]
mod tests;
