//! Gaussian kernel regression as MATLAB's `fitrkernel(..., 'Learner', 'leastsquares')` does
//! it: the Gaussian kernel approximated by a random Fourier feature expansion
//! (Rahimi & Recht), then a ridge regression on the expanded features, one per axis.
//!
//! MATLAB's defaults are kept (raw predictors, kernel scale 1, λ = 1/n), which is how the paper
//! ran it; on pixel-valued predictors a unit kernel scale makes the random features nearly
//! random noise, hence the paper's poor kernel figures. `standardize = true` with
//! `kernel_scale = "auto"` (median pairwise distance of a subsample, in the spirit of MATLAB's
//! subsampling heuristic) is the fair variant. The ridge problem is solved exactly (normal
//! equations, Cholesky) rather than by MATLAB's LBFGS.

use nalgebra::{DMatrix, DVector, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::settings::KernelSettings;
use super::{FeatureName, Observation};

/// A fitted random-feature ridge model for the three axes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KernelModel {
    pub features: Vec<FeatureName>,
    /// Standardisation: mean and standard deviation per feature.
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    /// Kernel length scale, in (standardised, if `standardize`) predictor units.
    pub scale: f64,
    /// Random frequencies, d × p (row-major), and phases (d).
    pub freq: Vec<f64>,
    pub phase: Vec<f64>,
    /// Ridge coefficients per axis (d each) and intercepts.
    pub beta: [Vec<f64>; 3],
    pub intercept: [f64; 3],
}

/// MATLAB's automatic expansion size: 2^ceil(min(log2(p) + 5, 15)).
pub fn auto_expansion_dims(p: usize) -> usize {
    let e = ((p as f64).log2() + 5.0).min(15.0).ceil();
    2usize.pow(e as u32)
}

impl KernelModel {
    /// Fit on observations and site-NED labels (m).
    pub fn fit(
        s: &KernelSettings,
        features: &[FeatureName],
        seed: u64,
        obs: &[Observation],
        labels: &[Vector3<f64>],
    ) -> crate::Result<Self> {
        let p = features.len();
        let n = obs.len();
        let mut mean = vec![0.0; p];
        let mut std = vec![0.0; p];
        for (j, f) in features.iter().enumerate() {
            let col: Vec<f64> = obs.iter().map(|o| f.value(o)).collect();
            if s.standardize {
                mean[j] = col.iter().sum::<f64>() / n as f64;
                let var = col.iter().map(|x| (x - mean[j]).powi(2)).sum::<f64>() / n as f64;
                std[j] = var.sqrt().max(1e-12);
            } else {
                std[j] = 1.0;
            }
        }
        let standardise = |o: &Observation| -> Vec<f64> {
            features
                .iter()
                .enumerate()
                .map(|(j, f)| (f.value(o) - mean[j]) / std[j])
                .collect()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6b65_726e);
        let scale = s.kernel_scale.resolve(|| {
            let m = n.min(500);
            let sample: Vec<Vec<f64>> = (0..m)
                .map(|_| standardise(&obs[rng.gen_range(0..n)]))
                .collect();
            let mut d = Vec::with_capacity(m * (m - 1) / 2);
            for a in 0..m {
                for b in a + 1..m {
                    let dist: f64 = sample[a]
                        .iter()
                        .zip(&sample[b])
                        .map(|(x, y)| (x - y).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    d.push(dist);
                }
            }
            super::metrics::percentile(&d, 0.5).max(1e-6)
        });
        let dims = s.expansion_dims.resolve(|| auto_expansion_dims(p));
        let freq: Vec<f64> = (0..dims * p)
            .map(|_| StandardNormal.sample(&mut rng))
            .collect();
        let phase: Vec<f64> = (0..dims)
            .map(|_| rng.gen_range(0.0..std::f64::consts::TAU))
            .collect();
        let mut model = KernelModel {
            features: features.to_vec(),
            mean,
            std,
            scale,
            freq,
            phase,
            beta: [vec![], vec![], vec![]],
            intercept: [0.0; 3],
        };
        let mut z = DMatrix::<f64>::zeros(n, dims);
        let mut buf = vec![0.0; dims];
        for (i, o) in obs.iter().enumerate() {
            model.expand(o, &mut buf);
            z.row_mut(i).copy_from_slice(&buf);
        }
        let zmean: Vec<f64> = (0..dims).map(|j| z.column(j).mean()).collect();
        for (j, m) in zmean.iter().enumerate() {
            z.column_mut(j).add_scalar_mut(-m);
        }
        let lambda = s.lambda.resolve(|| 1.0 / n as f64);
        let mut gram = z.tr_mul(&z) / n as f64;
        for j in 0..dims {
            gram[(j, j)] += lambda;
        }
        // λ > 0 makes the Gram matrix positive definite in exact arithmetic; a configured
        // λ = 0 or rounding on a degenerate expansion may not: add jitter before giving up.
        let mean_diag = (0..dims).map(|j| gram[(j, j)]).sum::<f64>() / dims.max(1) as f64;
        let chol = [0.0, 1e-9, 1e-6, 1e-3]
            .iter()
            .find_map(|&jitter| {
                let mut g = gram.clone();
                for j in 0..dims {
                    g[(j, j)] += jitter * mean_diag.max(1e-12);
                }
                g.cholesky()
            })
            .ok_or_else(|| {
                crate::Error::bad_input(
                    "training data",
                    "kernel: the ridge system is singular even with jitter (degenerate or non-finite features)",
                )
            })?;
        for k in 0..3 {
            let y = DVector::from_iterator(n, labels.iter().map(|l| l[k]));
            let ymean = y.mean();
            let yc = y.add_scalar(-ymean);
            let rhs = z.tr_mul(&yc) / n as f64;
            let beta = chol.solve(&rhs);
            let zb: f64 = beta.iter().zip(&zmean).map(|(b, m)| b * m).sum();
            model.intercept[k] = ymean - zb;
            model.beta[k] = beta.iter().copied().collect();
        }
        Ok(model)
    }

    fn expand(&self, o: &Observation, out: &mut [f64]) {
        let p = self.features.len();
        let mut x = [0.0; 5];
        for (j, f) in self.features.iter().enumerate() {
            x[j] = (f.value(o) - self.mean[j]) / self.std[j] / self.scale;
        }
        let norm = (2.0 / out.len() as f64).sqrt();
        for (d, slot) in out.iter_mut().enumerate() {
            let w = &self.freq[d * p..(d + 1) * p];
            let dot: f64 = w.iter().zip(&x[..p]).map(|(a, b)| a * b).sum();
            *slot = norm * (dot + self.phase[d]).cos();
        }
    }

    /// Predict site NED (m).
    pub fn predict(&self, o: &Observation) -> Vector3<f64> {
        let mut z = vec![0.0; self.phase.len()];
        self.expand(o, &mut z);
        let axis = |k: usize| {
            self.intercept[k] + self.beta[k].iter().zip(&z).map(|(b, v)| b * v).sum::<f64>()
        };
        Vector3::new(axis(0), axis(1), axis(2))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_dims_follow_matlab_rule() {
        assert_eq!(auto_expansion_dims(3), 128);
        assert_eq!(auto_expansion_dims(1), 32);
        assert_eq!(auto_expansion_dims(5), 256);
        assert_eq!(auto_expansion_dims(100_000), 32768);
    }

    #[test]
    fn fits_a_smooth_function() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let obs: Vec<Observation> = (0..2000)
            .map(|_| Observation {
                u: rng.gen_range(0.0..100.0),
                v: rng.gen_range(0.0..100.0),
                area: rng.gen_range(10.0..20.0),
                w: None,
                h: None,
                att: None,
            })
            .collect();
        let f = |o: &Observation| Vector3::new((o.u / 30.0).sin(), o.v / 50.0, o.area / 10.0);
        let labels: Vec<Vector3<f64>> = obs.iter().map(f).collect();
        let s = KernelSettings {
            standardize: true,
            kernel_scale: crate::check::AutoOr::Auto,
            ..KernelSettings::default()
        };
        let m = KernelModel::fit(&s, &super::super::PAPER_FEATURES, 3, &obs, &labels).unwrap();
        let err: f64 = obs
            .iter()
            .map(|o| (m.predict(o) - f(o)).norm())
            .sum::<f64>()
            / obs.len() as f64;
        assert!(err < 0.05, "{err}");
        assert_eq!(m.phase.len(), 128);
    }
}
