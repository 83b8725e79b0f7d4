//! Per-axis σ of a prediction, calibrated on held-out rows.
//!
//! A ground camera measures bearing far better than range, so errors grow with distance and
//! differ per axis. Models that know their own uncertainty (`best`: posterior spread along the
//! viewing ray, bearing noise across it) give a σ shape that only needs one scale factor per
//! axis; for the others a small boosted model learns the shape as E[log|error|] from the
//! features. Either way the scale is set so that the target share of held-out errors falls
//! within its ±zσ (±1.96σ for 95 %), and so do the shares of the tail levels the held-out
//! errors are numerous enough to judge (99 %, 99.9 %).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::gbdt::{Binned, Gbdt, GbdtParams, Growth};
use super::metrics::{percentile, two_sided_z};
use super::{feature_columns, FeatureName, Observation, PointModel};

/// Smallest σ a model reports, metres (a numerical floor only: the MAVLink sender applies the
/// autopilot-facing floor, since zero variances make autopilots ignore or over-trust a source).
pub const SIGMA_FLOOR_M: f64 = 1e-6;

/// Beyond the target coverage, σ must also hold in the tails where the held-out errors can
/// say: the share of errors outside ±zσ at these coverages is checked too, each where at
/// least [`MIN_TAIL_ROWS`] errors lie beyond it.
///
/// A range error from a silhouette that looks smaller or larger from a view than the size
/// model expects lasts seconds, so the errors of a landing are not a normal sample: a σ set
/// only at 95 % put 4–5σ errors on the wire at 100 m. The EKF's innovation gate is a
/// multiple of σ, so the tail is what decides whether a wrong estimate gets in.
const TAIL_COVERAGES: [f64; 2] = [0.99, 0.999];
const MIN_TAIL_ROWS: f64 = 10.0;

/// For errors `z` in units of their σ shape: the scale that makes ±zσ hold at `coverage`,
/// and the factor (≥ 1) on it that makes it hold at each [`TAIL_COVERAGES`] level the sample
/// can judge too.
fn scale_for_coverage(z: &[f64], coverage: f64) -> (f64, f64) {
    let n = z.len() as f64;
    let core = percentile(z, coverage) / two_sided_z(coverage);
    let tails = TAIL_COVERAGES
        .into_iter()
        .filter(|&c| c > coverage && n * (1.0 - c) >= MIN_TAIL_ROWS)
        .map(|c| percentile(z, c) / two_sided_z(c))
        .fold(core, f64::max);
    let tail = if core > 0.0 { tails / core } else { 1.0 };
    (core, if tail.is_finite() { tail.max(1.0) } else { 1.0 })
}

fn no_tail() -> [f64; 3] {
    [1.0; 3]
}

/// How σ is computed from an observation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum SigmaModel {
    /// σ_k = scale_k · exp(shape_k(features)).
    Learned {
        features: Vec<FeatureName>,
        shape: [Gbdt; 3],
        scale: [f64; 3],
        /// Per-axis factor (≥ 1) that makes the σ hold in the tails too (see
        /// [`SigmaModel::tail`]); 1 in model files written before it existed.
        #[serde(default = "no_tail")]
        tail: [f64; 3],
    },
    /// σ_k = scale_k · (the point model's own σ shape)_k.
    Scaled {
        scale: [f64; 3],
        #[serde(default = "no_tail")]
        tail: [f64; 3],
    },
}

fn shape_params(n: usize) -> GbdtParams {
    GbdtParams {
        trees: 40,
        learning_rate: 0.1,
        max_splits: 7,
        min_leaf: (n / 20).max(10),
        min_parent: (n / 10).max(20),
        l2: 1.0,
        growth: Growth::BestFirst,
    }
}

fn log_abs(r: f64) -> f64 {
    (r.abs() + 1e-6).ln()
}

impl SigmaModel {
    /// Calibrate σ for `point` on held-out `obs`/`labels` so that a share `coverage` of the
    /// errors lies within its ±zσ on each axis (±1.96σ for 0.95), and the tails hold too
    /// ([`TAIL_COVERAGES`]).
    pub fn calibrate(
        point: &PointModel,
        features: &[FeatureName],
        obs: &[Observation],
        labels: &[Vector3<f64>],
        coverage: f64,
    ) -> SigmaModel {
        let preds: Vec<(Vector3<f64>, Option<Vector3<f64>>)> =
            obs.iter().map(|o| point.predict(o)).collect();
        let resid: Vec<Vector3<f64>> = preds.iter().zip(labels).map(|((p, _), l)| p - l).collect();
        let scale_for = |k: usize, shape: &dyn Fn(usize) -> f64| -> (f64, f64) {
            let z: Vec<f64> = (0..resid.len())
                .map(|i| resid[i][k].abs() / shape(i).max(1e-9))
                .collect();
            scale_for_coverage(&z, coverage)
        };
        if preds.iter().all(|(_, s)| s.is_some()) {
            let fit = [0, 1, 2].map(|k| scale_for(k, &|i: usize| preds[i].1.unwrap()[k]));
            return SigmaModel::Scaled {
                scale: fit.map(|f| f.0),
                tail: fit.map(|f| f.1),
            };
        }
        // Learned shape, cross-fitted over two interleaved halves so the scale is not set on
        // the rows the shape was fitted to.
        let cols = feature_columns(features, obs);
        let n = obs.len();
        let halves: [Vec<usize>; 2] = [
            (0..n).filter(|i| (i / 8) % 2 == 0).collect(),
            (0..n).filter(|i| (i / 8) % 2 == 1).collect(),
        ];
        let fit_shape = |rows: &[usize], k: usize| -> Gbdt {
            let sub: Vec<Vec<f64>> = cols
                .iter()
                .map(|c| rows.iter().map(|&i| c[i]).collect())
                .collect();
            let y: Vec<f64> = rows.iter().map(|&i| log_abs(resid[i][k])).collect();
            Gbdt::fit(&Binned::new(&sub, 256), &y, &shape_params(rows.len()))
        };
        let fit = [0, 1, 2].map(|k| {
            let other = [fit_shape(&halves[1], k), fit_shape(&halves[0], k)];
            let mut in_half = vec![0usize; n];
            for &i in &halves[1] {
                in_half[i] = 1;
            }
            let shape = |i: usize| {
                let r: Vec<f64> = features.iter().map(|f| f.value(&obs[i])).collect();
                other[in_half[i]].predict(&r).exp()
            };
            scale_for(k, &shape)
        });
        let all: Vec<usize> = (0..n).collect();
        let shape = [fit_shape(&all, 0), fit_shape(&all, 1), fit_shape(&all, 2)];
        SigmaModel::Learned {
            features: features.to_vec(),
            shape,
            scale: fit.map(|f| f.0),
            tail: fit.map(|f| f.1),
        }
    }

    /// A scaled σ from held-out residuals (prediction − truth) and the model's own σ shapes
    /// for them.
    pub fn scaled(resid: &[Vector3<f64>], shapes: &[Vector3<f64>], coverage: f64) -> SigmaModel {
        let fit = [0, 1, 2].map(|k| {
            let z: Vec<f64> = resid
                .iter()
                .zip(shapes)
                .map(|(r, s)| r[k].abs() / s[k].max(1e-9))
                .collect();
            scale_for_coverage(&z, coverage)
        });
        SigmaModel::Scaled {
            scale: fit.map(|f| f.0),
            tail: fit.map(|f| f.1),
        }
    }

    /// Per-axis factor (≥ 1) by which the target-coverage σ grew to hold at the tail levels
    /// as well ([`TAIL_COVERAGES`]); [`SigmaModel::sigma`] includes it. Everything downstream
    /// weighs frames by that σ: the smoother (a wider σ smooths the seconds-long range
    /// errors of a view the size model reads wrong, which the vehicle's EKF then follows
    /// less), the integrity gate, and EKF3, which gates innovations at a multiple of σ.
    pub fn tail(&self) -> Vector3<f64> {
        let t = match self {
            SigmaModel::Scaled { tail, .. } | SigmaModel::Learned { tail, .. } => tail,
        };
        Vector3::from(*t).map(|x| if x.is_finite() { x.max(1.0) } else { 1.0 })
    }

    /// σ (m per axis) for observation `o`, given the point model's own σ shape if it has one.
    pub fn sigma(&self, o: &Observation, own_shape: Option<Vector3<f64>>) -> Vector3<f64> {
        let s = match self {
            SigmaModel::Scaled { scale, .. } => {
                let shape = own_shape.unwrap_or_else(|| Vector3::repeat(1.0));
                Vector3::new(scale[0] * shape.x, scale[1] * shape.y, scale[2] * shape.z)
                    .component_mul(&self.tail())
            }
            SigmaModel::Learned {
                features,
                shape,
                scale,
                ..
            } => {
                let mut r = [0.0; 5];
                for (slot, f) in r.iter_mut().zip(features) {
                    *slot = f.value(o);
                }
                let r = &r[..features.len()];
                Vector3::new(
                    scale[0] * shape[0].predict(r).exp(),
                    scale[1] * shape[1].predict(r).exp(),
                    scale[2] * shape[2].predict(r).exp(),
                )
                .component_mul(&self.tail())
            }
        };
        s.map(|x| {
            if x.is_finite() {
                x.max(SIGMA_FLOOR_M)
            } else {
                1e3
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    /// `n` errors on every axis, unit σ shape: a share `heavy` drawn with σ `wide`, the rest
    /// with σ 1.
    fn errors(n: usize, heavy: f64, wide: f64) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let unit = Normal::new(0.0, 1.0).unwrap();
        let resid = (0..n)
            .map(|i| {
                let s = if (i as f64) < heavy * n as f64 {
                    wide
                } else {
                    1.0
                };
                Vector3::from_fn(|_, _| s * unit.sample(&mut rng))
            })
            .collect();
        (resid, vec![Vector3::repeat(1.0); n])
    }

    fn held(resid: &[Vector3<f64>], scale: f64, z: f64) -> f64 {
        resid.iter().filter(|r| r.x.abs() <= z * scale).count() as f64 / resid.len() as f64
    }

    #[test]
    fn sigma_set_at_95_percent_also_holds_in_the_tail_of_heavy_tailed_errors() {
        // 4 % of the errors five times wider: a view the size model reads wrong for seconds.
        let (resid, shapes) = errors(3000, 0.04, 5.0);
        let model = SigmaModel::scaled(&resid, &shapes, 0.95);
        let SigmaModel::Scaled { scale, .. } = model else {
            panic!("scaled")
        };
        assert!(held(&resid, scale[0], 1.96) >= 0.95);
        // Counter-check: the scale of the 95 % level alone leaves the 99 % tail uncovered ...
        assert!(held(&resid, scale[0], two_sided_z(0.99)) < 0.985);
        // ... and the σ the model gives, with its tail factor, covers it (and still 95 %).
        let o = Observation {
            u: 0.0,
            v: 0.0,
            area: 1.0,
            w: None,
            h: None,
            att: None,
        };
        let sigma = model.sigma(&o, Some(Vector3::repeat(1.0))).x;
        assert!(model.tail().x > 1.2, "{:?}", model.tail());
        assert!(held(&resid, sigma, two_sided_z(0.99)) >= 0.99 - 1e-9);
        assert!(held(&resid, sigma, 1.96) >= 0.95);
    }

    #[test]
    fn normal_errors_keep_their_sigma() {
        let (resid, shapes) = errors(3000, 0.0, 1.0);
        let model = SigmaModel::scaled(&resid, &shapes, 0.95);
        let SigmaModel::Scaled { scale, .. } = model else {
            panic!("scaled")
        };
        for s in scale {
            assert!((s - 1.0).abs() < 0.08, "{scale:?}");
        }
        for t in model.tail().iter() {
            assert!(*t < 1.1, "{:?}", model.tail());
        }
    }
}
