//! `best`: groundcam's regressor.
//!
//! 1. Self-calibrate the camera from the labelled pairs ([`super::geometric`]): every pixel
//!    then has a viewing ray, known far better than the range along it.
//! 2. Range cues ([`cues`]): blob area, and bounding-box width and height when present, each
//!    with a learned view-dependent size factor and noise model — on the view in the drone's
//!    body frame when the rows carry the vehicle's attitude, with a second cue set on the NED
//!    view alone for frames whose attitude is unknown. The cues are fused by generalised
//!    least squares in ln D with their measured correlation; a cue that disagrees with the
//!    other two beyond its noise is left out, and disagreement widens the variance. What the
//!    area's smooth view factor misses at the body views the training saw is kept in a kernel
//!    table over body views ([`view_table`]), when held-out time confirms it.
//! 3. A soft prior on the training flight volume weights the range along the ray; the
//!    estimate is the posterior median. This is what a regressor trained on the same volume
//!    learns implicitly, made explicit with a handful of parameters, so it needs little data.
//! 4. Boosted trees on the residuals with physically meaningful inputs correct what the
//!    geometry misses — kept only if they lower the error on held-out contiguous time, since
//!    residual boosting that shines on random frames can be worse on new flights.

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

mod cues;
mod view_support;
mod view_table;

pub use cues::{CueKind, CueSet, RangeCue, PHI};
pub use view_support::ViewSupport;
pub use view_table::ViewTable;

use cues::{cue_estimates, expected_ln_measure, fit_cue_set, fuse, fuse_detail, ray, Ray, FOLDS};

use super::gbdt::{Binned, Gbdt, GbdtParams, Growth};
use super::geometric::{calibrate, CameraFit};
use super::metrics::axis_metrics;
use super::settings::BestSettings;
use super::{FeatureName, Observation, TrainData};
use crate::camera::PinholeCamera;
use crate::error::{Error, Result};

/// Prior on positions (site NED, m): a mixture of "inside the training volume" (a box, flat
/// inside, Gaussian fall-off of width `tau` outside) and "anywhere" (flat, with the density
/// of the box grown by half the largest extent on every side). The first part is what makes
/// range from a noisy area sharp; the second keeps a drone that really is outside the
/// training volume from being dragged onto its wall (and keeps a flight at one height from
/// pinning every estimate to that height).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VolumePrior {
    pub lo: [f64; 3],
    pub hi: [f64; 3],
    pub tau: [f64; 3],
    /// ln of the inside part's weight per unit volume, ln((1 − ε)/V_box).
    pub log_inside: f64,
    /// ln of the outside part's weight per unit volume, ln(ε/V_wide).
    pub log_outside: f64,
}

impl VolumePrior {
    /// The prior for labels spanning `lo..hi` with soft edges `margin` × extent (at least
    /// 0.5 m) and a share `outside` of positions expected outside it.
    pub fn new(lo: [f64; 3], hi: [f64; 3], margin: f64, outside: f64) -> VolumePrior {
        let ext = [0, 1, 2].map(|k| (hi[k] - lo[k]).max(0.0));
        let widest = ext.iter().copied().fold(1.0, f64::max);
        let tau = ext.map(|e| (margin * e).max(0.5));
        // The inside part's volume counts its soft edges, so a flat box is not a spike.
        let v_box: f64 = (0..3).map(|k| ext[k] + 2.5 * tau[k]).product();
        let v_wide: f64 = ext.iter().map(|e| e + widest).product();
        VolumePrior {
            lo,
            hi,
            tau,
            log_inside: ((1.0 - outside).max(1e-12) / v_box).ln(),
            log_outside: (outside.max(1e-12) / v_wide).ln(),
        }
    }

    fn contains(&self, x: &Vector3<f64>) -> bool {
        (0..3).all(|k| x[k] >= self.lo[k] && x[k] <= self.hi[k])
    }

    fn log_density(&self, x: &Vector3<f64>) -> f64 {
        let mut s = 0.0;
        for k in 0..3 {
            let out = (self.lo[k] - x[k]).max(x[k] - self.hi[k]).max(0.0);
            let z = out / self.tau[k];
            s -= 0.5 * z * z;
        }
        let inside = self.log_inside + s;
        let (a, b) = (inside.max(self.log_outside), inside.min(self.log_outside));
        a + (b - a).exp().ln_1p()
    }
}

/// Range estimates of one observation, ln metres with their σ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeCues {
    /// Area, width, height (None: unused or unmeasured).
    pub per_cue: [Option<(f64, f64)>; 3],
    /// The fused estimate (σ widened by the cues' disagreement).
    pub fused: (f64, f64),
    /// σ of the fused ln range from the cues' calibrated noise alone (ln units).
    pub plain_sd: f64,
    /// χ² of the cues about the fused range and its degrees of freedom: a blob the drone's
    /// shape cannot make (a tree crown as tall as it is wide where the drone is flat) has
    /// cues that disagree at every range.
    pub agreement: (f64, usize),
}

/// The fitted `best` model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BestModel {
    pub features: Vec<FeatureName>,
    /// The self-calibrated camera (site NED).
    pub camera: PinholeCamera,
    /// Bearing noise, radians (robust reprojection error / focal length).
    pub bearing_sigma_rad: f64,
    /// Range cues on the NED view: for observations without attitude.
    pub cues: CueSet,
    /// Range cues on the body-frame view, for observations with the vehicle's attitude
    /// (None: the training rows had none).
    pub attitude_cues: Option<CueSet>,
    /// Flight-volume prior, if enabled.
    pub prior: Option<VolumePrior>,
    /// Boosted correction of ln(range) along the ray, if it earned its place on held-out
    /// data. The camera measures bearing far better than range, so what the geometry misses
    /// is almost all along the ray; one correction there is cheaper and better behaved than
    /// one per NED axis.
    pub residual: Option<Gbdt>,
}

/// Inputs of the residual correction: u, v, ln range, its σ, ray direction (3), ln area,
/// and the width/height cues' disagreement with the fused range.
const RESIDUAL_INPUTS: usize = 10;

/// Geometry-only prediction and the inputs of the residual correction.
struct GeoPrediction {
    dir: Vector3<f64>,
    range: f64,
    sigma: Vector3<f64>,
    inputs: [f64; RESIDUAL_INPUTS],
    n_inputs: usize,
}

impl GeoPrediction {
    fn inputs(&self) -> &[f64] {
        &self.inputs[..self.n_inputs]
    }
}

fn residual_params(s: &BestSettings) -> GbdtParams {
    GbdtParams {
        trees: s.residual_trees,
        learning_rate: s.residual_learning_rate,
        max_splits: s.residual_max_leaves - 1,
        min_leaf: s.residual_min_leaf,
        min_parent: 2 * s.residual_min_leaf,
        l2: 1.0,
        growth: Growth::BestFirst,
    }
}

impl BestModel {
    /// Number of inputs the residual correction reads for a model on `features`: 8, plus one
    /// per bounding-box cue (width, height) among them.
    pub fn residual_inputs(features: &[FeatureName]) -> usize {
        8 + [FeatureName::W, FeatureName::H]
            .iter()
            .filter(|f| features.contains(f))
            .count()
    }

    /// K⁻¹ of the camera. A model is checked at load ([`super::validate`]) and a calibration
    /// result before use, so K is invertible; a singular one would give NaN rays, not a panic.
    fn kinv(&self) -> nalgebra::Matrix3<f64> {
        self.camera
            .k
            .try_inverse()
            .unwrap_or_else(|| nalgebra::Matrix3::repeat(f64::NAN))
    }

    /// Mean over the axes of the geometry-only MAD on `h` (m).
    fn holdout_mad(&self, h: &TrainData) -> f64 {
        let mut err = [Vec::new(), Vec::new(), Vec::new()];
        for (o, t) in h.obs.iter().zip(h.labels) {
            let g = self.predict_geometry(o);
            let p = self.camera.centre + g.dir * g.range;
            for k in 0..3 {
                err[k].push(p[k] - t[k]);
            }
        }
        (0..3).map(|k| axis_metrics(&err[k]).mad).sum::<f64>() / 3.0
    }

    /// Fit on `data`. With a `holdout` (contiguous time the fit did not see), the
    /// bounding-box cues are kept only if they lower the held-out error — a box's width and
    /// height follow the drone's tilt and heading, and on one flight that can fit well and
    /// predict the next minutes badly — and the residual correction only if it lowers the
    /// held-out MAD by `residual_min_gain` on average over the axes.
    pub fn fit(
        s: &BestSettings,
        features: &[FeatureName],
        data: TrainData,
        holdout: Option<TrainData>,
    ) -> Result<Self> {
        // One calibration for every cue set tried: the camera does not depend on them.
        let camera = Self::calibrate_camera(data)?;
        let mut model = Self::fit_geometry_on(s, features, data, &camera)?;
        if let Some(h) = &holdout {
            // Each bounding-box cue must earn its place on held-out time: the box's height
            // follows the rotor discs' foreshortening and the landing gear, and can describe
            // the survey well and an approach badly even where the width does not.
            let without = |drop: &[FeatureName]| -> Vec<FeatureName> {
                features
                    .iter()
                    .copied()
                    .filter(|f| !drop.contains(f))
                    .collect()
            };
            if features.contains(&FeatureName::W) || features.contains(&FeatureName::H) {
                let mut scored = vec![(model.holdout_mad(h), "area, width, height")];
                let mut best_mad = scored[0].0;
                for (drop, name) in [
                    (&[FeatureName::H][..], "area, width"),
                    (&[FeatureName::W, FeatureName::H][..], "area"),
                ] {
                    let alt = Self::fit_geometry_on(s, &without(drop), data, &camera)?;
                    let mad = alt.holdout_mad(h);
                    scored.push((mad, name));
                    if mad <= best_mad {
                        best_mad = mad;
                        model = alt;
                    }
                }
                let list: Vec<String> = scored
                    .iter()
                    .map(|(m, n)| format!("{m:.3} m with {n}"))
                    .collect();
                tracing::info!("best: held-out MAD {}", list.join(", "));
            }
        }
        if s.residual_trees == 0 {
            return Ok(model);
        }
        model.fit_residual(s, data);
        if let Some(h) = holdout {
            let truth = h.labels;
            let mut with = [Vec::new(), Vec::new(), Vec::new()];
            let mut without = [Vec::new(), Vec::new(), Vec::new()];
            for (o, t) in h.obs.iter().zip(truth) {
                let g = model.predict_geometry(o);
                let plain = model.camera.centre + g.dir * g.range;
                let full = model.predict(o).0;
                for k in 0..3 {
                    without[k].push(plain[k] - t[k]);
                    with[k].push(full[k] - t[k]);
                }
            }
            let mad = |e: &[Vec<f64>; 3]| [0, 1, 2].map(|k| axis_metrics(&e[k]).mad);
            let (mw, mo) = (mad(&with), mad(&without));
            let gain: f64 = (0..3).map(|k| 1.0 - mw[k] / mo[k].max(1e-12)).sum::<f64>() / 3.0;
            let gain_m: f64 = (0..3).map(|k| mo[k] - mw[k]).sum::<f64>() / 3.0;
            tracing::info!(
                "best: residual correction changes held-out MAD by {:+.1} % ({:+.4} m)",
                -100.0 * gain,
                -gain_m
            );
            if gain < s.residual_min_gain || gain_m < s.residual_min_gain_m {
                model.residual = None;
            }
        }
        Ok(model)
    }

    /// Refit on `data` with the same structure (residual correction on or off) as `self`.
    /// The cue set chosen on held-out time carries over.
    pub fn refit(&self, s: &BestSettings, data: TrainData) -> Result<Self> {
        let mut model = Self::fit_geometry(s, &self.features, data)?;
        if self.residual.is_some() {
            model.fit_residual(s, data);
        }
        Ok(model)
    }

    fn fit_geometry(s: &BestSettings, features: &[FeatureName], data: TrainData) -> Result<Self> {
        let fit = Self::calibrate_camera(data)?;
        Self::fit_geometry_on(s, features, data, &fit)
    }

    /// The camera self-calibrated from `data`'s pixel ↔ position pairs.
    fn calibrate_camera(data: TrainData) -> Result<CameraFit> {
        let uv: Vec<Vector2<f64>> = data.obs.iter().map(|o| Vector2::new(o.u, o.v)).collect();
        let (w, h) = data.image.unwrap_or((0, 0));
        calibrate(&uv, data.labels, w, h)
            .map_err(|e| Error::bad_input("training data", format!("best: {e}")))
    }

    /// Range cues and prior on `data` seen through the camera `fit` calibrated from it.
    fn fit_geometry_on(
        s: &BestSettings,
        features: &[FeatureName],
        data: TrainData,
        fit: &CameraFit,
    ) -> Result<Self> {
        let camera = fit.camera.clone();
        super::validate::check_camera("camera", &camera).map_err(|e| {
            Error::bad_input(
                "training data",
                format!("best: the self-calibrated camera is unusable ({e})"),
            )
        })?;
        let f = (camera.fx() * camera.fy()).sqrt();
        let Some(kinv) = camera.k.try_inverse() else {
            return Err(Error::bad_input(
                "training data",
                "best: the self-calibrated camera has singular intrinsics",
            ));
        };
        let rays: Vec<Ray> = data
            .obs
            .iter()
            .map(|o| ray(&camera, &kinv, o.u, o.v, o.att.as_ref()))
            .collect();
        let ln_d: Vec<f64> = data
            .labels
            .iter()
            .map(|x| (x - camera.centre).norm().max(1e-6).ln())
            .collect();

        // Contiguous time folds: held-out errors of a cue over other minutes of flight, not
        // over neighbouring frames.
        let mut order: Vec<usize> = (0..data.obs.len()).collect();
        order.sort_by(|&a, &b| data.times[a].total_cmp(&data.times[b]));
        let mut folds = vec![0usize; data.obs.len()];
        for (rank, &i) in order.iter().enumerate() {
            folds[i] = rank * FOLDS / order.len().max(1);
        }
        let mut kinds = vec![CueKind::Area];
        if features.contains(&FeatureName::W) {
            kinds.push(CueKind::Width);
        }
        if features.contains(&FeatureName::H) {
            kinds.push(CueKind::Height);
        }
        let kinds = &kinds[..];
        let cues = fit_cue_set(kinds, data.obs, &rays, &ln_d, &folds, false).ok_or_else(|| {
            Error::bad_input(
                "training data",
                "best: no usable range cue (area must be positive)",
            )
        })?;
        // The body-view set only when nearly every row has attitude: fitted on a minority,
        // it would describe a few views of the airframe and be used on all of them.
        let with_att = data.obs.iter().filter(|o| o.att.is_some()).count();
        let attitude_cues = if with_att * 10 >= data.obs.len() * 9 {
            fit_cue_set(kinds, data.obs, &rays, &ln_d, &folds, true)
        } else {
            None
        };
        let prior = s.volume_prior.then(|| {
            let mut lo = [f64::INFINITY; 3];
            let mut hi = [f64::NEG_INFINITY; 3];
            for x in data.labels {
                for k in 0..3 {
                    lo[k] = lo[k].min(x[k]);
                    hi[k] = hi[k].max(x[k]);
                }
            }
            VolumePrior::new(lo, hi, s.prior_margin, s.prior_outside_share)
        });
        Ok(BestModel {
            features: features.to_vec(),
            bearing_sigma_rad: fit.robust_sigma_px / f,
            camera,
            cues,
            attitude_cues,
            prior,
            residual: None,
        })
    }

    fn fit_residual(&mut self, s: &BestSettings, data: TrainData) {
        let preds: Vec<GeoPrediction> = data.obs.iter().map(|o| self.predict_geometry(o)).collect();
        let ncol = preds[0].n_inputs;
        let cols: Vec<Vec<f64>> = (0..ncol)
            .map(|c| preds.iter().map(|p| p.inputs[c]).collect())
            .collect();
        let binned = Binned::new(&cols, 256);
        let target: Vec<f64> = preds
            .iter()
            .zip(data.labels)
            .map(|(p, t)| (t - self.camera.centre).norm().max(1e-6).ln() - p.range.ln())
            .collect();
        self.residual = Some(Gbdt::fit(&binned, &target, &residual_params(s)));
    }

    /// Geometry + prior estimate, before the residual correction.
    fn predict_geometry(&self, o: &Observation) -> GeoPrediction {
        let cam = &self.camera;
        let kinv = self.kinv();
        let r = ray(cam, &kinv, o.u, o.v, o.att.as_ref());
        let set = self.cue_set(o);
        let (est, sd, present) = cue_estimates(set, &r, o);
        let (t_hat, var) = fuse(&est, &sd, &present, &set.corr);
        let sd_t = var.max(0.0).sqrt();
        let (range, range_sd) = self.range_posterior(&r.dir, t_hat, sd_t);
        // The range's σ includes what the training's views cannot say (a common error of
        // every size cue); the range itself and the residual trees' inputs are the fusion's.
        let view = set.view_var(&r);
        let range_sd = if view > 0.0 && sd_t > 0.0 {
            range_sd * ((var + view) / var).sqrt()
        } else {
            range_sd
        };
        let perp = range * self.bearing_sigma_rad;
        let sigma = r
            .dir
            .map(|d| (range_sd * range_sd * d * d + perp * perp * (1.0 - d * d)).sqrt());
        let mut inputs = [0.0; RESIDUAL_INPUTS];
        inputs[..8].copy_from_slice(&[
            o.u,
            o.v,
            t_hat,
            sd_t,
            r.dir.x,
            r.dir.y,
            r.dir.z,
            o.area.ln(),
        ]);
        let mut n_inputs = 8;
        for (name, kind) in [
            (FeatureName::W, CueKind::Width),
            (FeatureName::H, CueKind::Height),
        ] {
            if self.features.contains(&name) {
                let k = kind.slot();
                inputs[n_inputs] = if present[k] { est[k] - t_hat } else { f64::NAN };
                n_inputs += 1;
            }
        }
        GeoPrediction {
            dir: r.dir,
            range,
            sigma,
            inputs,
            n_inputs,
        }
    }

    /// The cue set for `o`: the body-view one when `o` carries attitude and the model has it.
    fn cue_set(&self, o: &Observation) -> &CueSet {
        match &self.attitude_cues {
            Some(set) if !self.falls_back(o) => set,
            _ => &self.cues,
        }
    }

    /// Whether `o` lacks the attitude this model's body-view cues need, so that it is read
    /// with the NED-view cues instead.
    fn falls_back(&self, o: &Observation) -> bool {
        self.attitude_cues.is_some() && o.att.is_none()
    }

    /// Diagnostics: each cue's range estimate (ln metres, σ) for area, width, height (None
    /// where the cue is unused or unmeasured), and the fused one.
    pub fn range_cues(&self, o: &Observation) -> RangeCues {
        let kinv = self.kinv();
        let r = ray(&self.camera, &kinv, o.u, o.v, o.att.as_ref());
        let set = self.cue_set(o);
        let (est, sd, present) = cue_estimates(set, &r, o);
        let f = fuse_detail(&est, &sd, &present, &set.corr);
        let view = set.view_var(&r);
        RangeCues {
            per_cue: [0, 1, 2].map(|k| present[k].then_some((est[k], sd[k]))),
            fused: (f.t, (f.var + view).max(0.0).sqrt()),
            plain_sd: (f.plain_var + view).max(0.0).sqrt(),
            agreement: (f.chi2, f.dof),
        }
    }

    /// The training flight volume (site NED box: lowest and highest north, east, down,
    /// metres), when the model has its prior.
    pub fn training_volume(&self) -> Option<([f64; 3], [f64; 3])> {
        self.prior.as_ref().map(|p| (p.lo, p.hi))
    }

    /// The drone's expected silhouette area at site NED `p` seen with attitude `att` (the
    /// area cue read backwards): ln px² and its σ; `None` behind the camera or without an
    /// area cue.
    pub fn expected_ln_area(
        &self,
        p: &Vector3<f64>,
        att: Option<&super::Attitude>,
    ) -> Option<(f64, f64)> {
        let proj = self.camera.project(p)?;
        let kinv = self.camera.k.try_inverse()?;
        let r = ray(&self.camera, &kinv, proj.u, proj.v, att);
        let o = Observation {
            u: proj.u,
            v: proj.v,
            area: 1.0,
            w: None,
            h: None,
            att: att.copied(),
        };
        let d = (p - self.camera.centre).norm();
        expected_ln_measure(self.cue_set(&o), &r, CueKind::Area, d.max(1e-6).ln())
    }

    /// Range along `dir` given the fused ln-range `t_hat` ± `sd_t`: posterior median under
    /// the volume prior (uniform in volume inside it), or the measurement alone without one.
    /// Returns (range m, its standard deviation m).
    fn range_posterior(&self, dir: &Vector3<f64>, t_hat: f64, sd_t: f64) -> (f64, f64) {
        let Some(prior) = &self.prior else {
            let d = t_hat.exp();
            return (d, d * sd_t);
        };
        if sd_t < 1e-9 {
            let d = t_hat.exp();
            return (d, d * sd_t);
        }
        const SPAN: f64 = 5.0;
        let lo = t_hat - SPAN * sd_t;
        let hi = t_hat + SPAN * sd_t;
        let c = &self.camera.centre;
        if prior.contains(&(c + dir * lo.exp())) && prior.contains(&(c + dir * hi.exp())) {
            // The whole likely stretch of the ray is inside the (convex) volume: the prior is
            // flat there and, uniform in volume, weights ln-range by e^{3t}, which shifts the
            // log-normal's median by 3σ².
            let mu = t_hat + 3.0 * sd_t * sd_t;
            let var = sd_t * sd_t;
            let sd_d = ((var.exp() - 1.0) * (2.0 * mu + var).exp()).sqrt();
            return (mu.exp(), sd_d);
        }
        const K: usize = 41;
        let step = (hi - lo) / (K - 1) as f64;
        let mut w = [0.0; K];
        let mut best = f64::NEG_INFINITY;
        for (j, slot) in w.iter_mut().enumerate() {
            let t = lo + step * j as f64;
            let z = (t - t_hat) / sd_t;
            let x = c + dir * t.exp();
            *slot = -0.5 * z * z + 3.0 * t + prior.log_density(&x);
            best = best.max(*slot);
        }
        for x in w.iter_mut() {
            *x = (*x - best).exp();
        }
        let total: f64 = w.iter().sum();
        let (mut m1, mut m2) = (0.0, 0.0);
        for (j, wj) in w.iter().enumerate() {
            let d = (lo + step * j as f64).exp();
            m1 += wj * d;
            m2 += wj * d * d;
        }
        m1 /= total;
        m2 /= total;
        // Median: cumulative weight with midpoint interpolation.
        let half = 0.5 * total;
        let mut acc = 0.0;
        let mut median_t = t_hat;
        for (j, wj) in w.iter().enumerate() {
            if acc + wj >= half {
                let frac = (half - acc) / wj.max(1e-300);
                median_t = lo + step * (j as f64 - 0.5 + frac);
                break;
            }
            acc += wj;
        }
        (median_t.exp(), (m2 - m1 * m1).max(0.0).sqrt())
    }

    /// Predict site NED (m) and the uncalibrated per-axis σ shape (m).
    pub fn predict(&self, o: &Observation) -> (Vector3<f64>, Vector3<f64>) {
        let g = self.predict_geometry(o);
        // The trees learned on the inputs of the cue set the training rows used; a frame that
        // falls back to the NED-view cues (no ATTITUDE) feeds them another distribution.
        let range = match &self.residual {
            Some(corr) if !self.falls_back(o) => g.range * corr.predict(g.inputs()).exp(),
            _ => g.range,
        };
        (self.camera.centre + g.dir * range, g.sigma)
    }
}
