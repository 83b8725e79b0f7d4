//! Per-axis σ of a prediction, calibrated on held-out rows.
//!
//! A ground camera measures bearing far better than range, so errors grow with distance and
//! differ per axis. Models that know their own uncertainty (`best`: posterior spread along the
//! viewing ray, bearing noise across it) give a σ shape that only needs one scale factor per
//! axis; for the others a small boosted model learns the shape as E[log|error|] from the
//! features. Either way the scale is set so that the target share of held-out errors falls
//! within ±1.96σ.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::gbdt::{Binned, Gbdt, GbdtParams, Growth};
use super::metrics::percentile;
use super::{feature_columns, FeatureName, Observation, PointModel};

/// Smallest σ a model reports, metres (a numerical floor only: the MAVLink sender applies the
/// autopilot-facing floor, since zero variances make autopilots ignore or over-trust a source).
pub const SIGMA_FLOOR_M: f64 = 1e-6;

/// How σ is computed from an observation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum SigmaModel {
    /// σ_k = scale_k · exp(shape_k(features)).
    Learned {
        features: Vec<FeatureName>,
        shape: [Gbdt; 3],
        scale: [f64; 3],
    },
    /// σ_k = scale_k · (the point model's own σ shape)_k.
    Scaled { scale: [f64; 3] },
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
    /// errors lies within ±1.96σ on each axis.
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
        let scale_for = |k: usize, shape: &dyn Fn(usize) -> f64| -> f64 {
            let z: Vec<f64> = (0..resid.len())
                .map(|i| resid[i][k].abs() / shape(i).max(1e-9))
                .collect();
            percentile(&z, coverage) / 1.96
        };
        if preds.iter().all(|(_, s)| s.is_some()) {
            let scale = [0, 1, 2].map(|k| scale_for(k, &|i: usize| preds[i].1.unwrap()[k]));
            return SigmaModel::Scaled { scale };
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
        let scale = [0, 1, 2].map(|k| {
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
            scale,
        }
    }

    /// A scaled σ from held-out residuals (prediction − truth) and the model's own σ shapes
    /// for them.
    pub fn scaled(resid: &[Vector3<f64>], shapes: &[Vector3<f64>], coverage: f64) -> SigmaModel {
        let scale = [0, 1, 2].map(|k| {
            let z: Vec<f64> = resid
                .iter()
                .zip(shapes)
                .map(|(r, s)| r[k].abs() / s[k].max(1e-9))
                .collect();
            percentile(&z, coverage) / 1.96
        });
        SigmaModel::Scaled { scale }
    }

    /// σ (m per axis) for observation `o`, given the point model's own σ shape if it has one.
    pub fn sigma(&self, o: &Observation, own_shape: Option<Vector3<f64>>) -> Vector3<f64> {
        let s = match self {
            SigmaModel::Scaled { scale } => {
                let shape = own_shape.unwrap_or_else(|| Vector3::repeat(1.0));
                Vector3::new(scale[0] * shape.x, scale[1] * shape.y, scale[2] * shape.z)
            }
            SigmaModel::Learned {
                features,
                shape,
                scale,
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
