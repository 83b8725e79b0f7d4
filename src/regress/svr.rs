//! Linear epsilon-insensitive support vector regression, the paper's second comparison, with
//! MATLAB `fitrsvm`'s defaults: linear kernel, ε = iqr(y)/13.49, box constraint
//! C = iqr(y)/1.349, one model per axis.
//!
//! Solved in the dual by coordinate descent (Ho & Lin 2012, the LIBLINEAR algorithm for
//! L1-loss SVR), which scales to 10⁵ rows where a kernel SMO solver (linfa-svm) keeps an
//! n×n kernel cache. Predictors are standardised for conditioning and the intercept is an
//! extra constant predictor (regularised, as LIBLINEAR does); MATLAB uses raw predictors and
//! an unregularised bias, a small difference at these C values.

use nalgebra::Vector3;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::metrics::percentile;
use super::settings::SvrSettings;
use super::{FeatureName, Observation};

/// A fitted linear SVR per axis on standardised predictors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SvrModel {
    pub features: Vec<FeatureName>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    /// Weights per axis: one per feature, then the intercept.
    pub weights: [Vec<f64>; 3],
}

impl SvrModel {
    /// Fit on observations and site-NED labels (m).
    pub fn fit(
        s: &SvrSettings,
        features: &[FeatureName],
        seed: u64,
        obs: &[Observation],
        labels: &[Vector3<f64>],
    ) -> Self {
        let p = features.len();
        let n = obs.len() as f64;
        let cols: Vec<Vec<f64>> = features
            .iter()
            .map(|f| obs.iter().map(|o| f.value(o)).collect())
            .collect();
        let mean: Vec<f64> = cols.iter().map(|c| c.iter().sum::<f64>() / n).collect();
        let std: Vec<f64> = cols
            .iter()
            .zip(&mean)
            .map(|(c, m)| {
                (c.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n)
                    .sqrt()
                    .max(1e-12)
            })
            .collect();
        // Row-major standardised design with a trailing 1 for the intercept.
        let x: Vec<f64> = (0..obs.len())
            .flat_map(|i| {
                (0..p)
                    .map(move |j| (j, i))
                    .map(|(j, i)| (cols[j][i] - mean[j]) / std[j])
                    .chain(std::iter::once(1.0))
                    .collect::<Vec<_>>()
            })
            .collect();
        let axis = |k: usize| {
            let y: Vec<f64> = labels.iter().map(|l| l[k]).collect();
            let iqr = percentile(&y, 0.75) - percentile(&y, 0.25);
            let iqr = if iqr > 0.0 { iqr } else { 1.0 };
            let eps = s.epsilon.resolve(|| iqr / 13.49);
            let c = s.box_constraint.resolve(|| iqr / 1.349);
            dual_cd(
                &x,
                p + 1,
                &y,
                eps,
                c,
                s.max_passes,
                seed.wrapping_add(k as u64),
            )
        };
        SvrModel {
            features: features.to_vec(),
            mean,
            std,
            weights: [axis(0), axis(1), axis(2)],
        }
    }

    /// Predict site NED (m).
    pub fn predict(&self, o: &Observation) -> Vector3<f64> {
        let axis = |k: usize| {
            let w = &self.weights[k];
            let mut s = w[self.features.len()];
            for (j, f) in self.features.iter().enumerate() {
                s += w[j] * (f.value(o) - self.mean[j]) / self.std[j];
            }
            s
        };
        Vector3::new(axis(0), axis(1), axis(2))
    }
}

/// Dual coordinate descent for min_w ½|w|² + C Σ max(0, |wᵀxᵢ − yᵢ| − ε); `x` row-major n×p.
fn dual_cd(
    x: &[f64],
    p: usize,
    y: &[f64],
    eps: f64,
    c: f64,
    max_passes: usize,
    seed: u64,
) -> Vec<f64> {
    let n = y.len();
    let mut w = vec![0.0; p];
    let mut beta = vec![0.0; n];
    let qd: Vec<f64> = (0..n)
        .map(|i| x[i * p..(i + 1) * p].iter().map(|v| v * v).sum())
        .collect();
    let mut order: Vec<usize> = (0..n).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut first_violation = None;
    for _ in 0..max_passes {
        order.shuffle(&mut rng);
        let mut max_v: f64 = 0.0;
        for &i in &order {
            let xi = &x[i * p..(i + 1) * p];
            let g = xi.iter().zip(&w).map(|(a, b)| a * b).sum::<f64>() - y[i];
            let (gp, gn) = (g + eps, g - eps);
            let b = beta[i];
            let viol = if b == 0.0 {
                (-gp).max(gn).max(0.0)
            } else if b >= c {
                gp.max(0.0)
            } else if b <= -c {
                (-gn).max(0.0)
            } else if b > 0.0 {
                gp.abs()
            } else {
                gn.abs()
            };
            max_v = max_v.max(viol);
            if viol == 0.0 {
                continue;
            }
            let h = qd[i].max(1e-12);
            let d = if gp < h * b {
                -gp / h
            } else if gn > h * b {
                -gn / h
            } else {
                -b
            };
            let nb = (b + d).clamp(-c, c);
            let delta = nb - b;
            if delta != 0.0 {
                beta[i] = nb;
                for (wj, xj) in w.iter_mut().zip(xi) {
                    *wj += delta * xj;
                }
            }
        }
        let first = *first_violation.get_or_insert(max_v.max(1e-12));
        if max_v <= 1e-3 * first {
            break;
        }
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn recovers_a_linear_function_and_ignores_an_outlier() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut obs = Vec::new();
        let mut labels = Vec::new();
        for _ in 0..3000 {
            let o = Observation {
                u: rng.gen_range(0.0..1000.0),
                v: rng.gen_range(0.0..800.0),
                area: rng.gen_range(20.0..400.0),
                w: None,
                h: None,
                att: None,
            };
            labels.push(Vector3::new(
                0.1 * o.u - 0.05 * o.v + 3.0 + rng.gen_range(-0.2..0.2),
                0.02 * o.area,
                -10.0,
            ));
            obs.push(o);
        }
        labels[0].x += 1e4;
        let s = SvrSettings {
            epsilon: crate::check::AutoOr::Value(0.1),
            ..SvrSettings::default()
        };
        let m = SvrModel::fit(&s, &super::super::PAPER_FEATURES, 1, &obs, &labels);
        let probe = Observation {
            u: 500.0,
            v: 400.0,
            area: 100.0,
            w: None,
            h: None,
            att: None,
        };
        let p = m.predict(&probe);
        assert!((p.x - (50.0 - 20.0 + 3.0)).abs() < 0.2, "{p}");
        assert!((p.y - 2.0).abs() < 0.2, "{p}");
    }
}
