//! Levenberg–Marquardt with a forward-difference Jacobian, for the small camera fits (a
//! handful of parameters, one cheap projection per frame and parameter): the planar
//! self-calibration's refinement and the time alignment's square-pixel camera.

use nalgebra::{SMatrix, SVector, Vector2, Vector3};

use crate::camera::PinholeCamera;

/// The residual pairs (u, v error, pixels) of `cam` on image points `uv` and positions `xyz`
/// (site NED, m); a position behind the camera counts as 1000 px in each.
pub fn reprojection(cam: &PinholeCamera, uv: &[Vector2<f64>], xyz: &[Vector3<f64>]) -> Vec<f64> {
    let mut r = Vec::with_capacity(2 * uv.len());
    for (q, x) in uv.iter().zip(xyz) {
        let [qu, qv] = q.data.0[0];
        let (du, dv) = match cam.project(x) {
            Some(p) => (p.u - qu, p.v - qv),
            None => (1e3, 1e3),
        };
        r.push(du);
        r.push(dv);
    }
    r
}

/// How the residuals are weighed. Residuals come in pairs (a frame's u and v error, pixels).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Loss {
    /// Plain least squares.
    Squares,
    /// Huber on each pair's radius, the threshold `sigmas` robust (median-radius) σ of the
    /// residuals at the start of each iteration: frames on a foliage blob weigh linearly.
    Huber { sigmas: f64 },
}

/// Minimise the loss of `residuals(p)` from `p`, with forward-difference steps `steps`, for at
/// most `iterations` iterations (each tries up to 8 dampings). Stops when an iteration gains
/// less than 1e-10 of the cost.
pub fn minimise<const N: usize>(
    mut p: SVector<f64, N>,
    steps: &[f64; N],
    iterations: usize,
    loss: Loss,
    residuals: &dyn Fn(&SVector<f64, N>) -> Vec<f64>,
) -> SVector<f64, N> {
    let radius = |r: &[f64], i: usize| r[i - i % 2].hypot(r[i - i % 2 + 1]);
    let threshold = |r: &[f64]| -> f64 {
        match loss {
            Loss::Squares => f64::INFINITY,
            Loss::Huber { sigmas } => {
                let mut m: Vec<f64> = r.chunks(2).map(|e| e[0].hypot(e[1])).collect();
                m.sort_by(f64::total_cmp);
                // For a 2-D Gaussian the median radius is 1.1774 σ.
                (sigmas * m[m.len() / 2] / 1.1774).max(1e-6)
            }
        }
    };
    let cost = |r: &[f64], k: f64| -> f64 {
        r.chunks(2)
            .map(|e| {
                let s = e[0].hypot(e.get(1).copied().unwrap_or(0.0));
                if s <= k {
                    0.5 * s * s
                } else {
                    k * (s - 0.5 * k)
                }
            })
            .sum()
    };
    let mut r = residuals(&p);
    let mut lambda = 1e-3;
    for _ in 0..iterations {
        let k = threshold(&r);
        let c0 = cost(&r, k);
        let cols: Vec<Vec<f64>> = (0..N)
            .map(|j| {
                let mut q = p;
                q[j] += steps[j];
                residuals(&q)
                    .iter()
                    .zip(&r)
                    .map(|(a, b)| (a - b) / steps[j])
                    .collect()
            })
            .collect();
        let mut jtj = SMatrix::<f64, N, N>::zeros();
        let mut jtr = SVector::<f64, N>::zeros();
        for i in 0..r.len() {
            let s = radius(&r, i);
            let w = if s <= k { 1.0 } else { k / s };
            for a in 0..N {
                jtr[a] += w * cols[a][i] * r[i];
                for b in a..N {
                    jtj[(a, b)] += w * cols[a][i] * cols[b][i];
                }
            }
        }
        for a in 0..N {
            for b in 0..a {
                jtj[(a, b)] = jtj[(b, a)];
            }
        }
        let mut improved = false;
        for _ in 0..8 {
            let mut m = jtj;
            for d in 0..N {
                m[(d, d)] += lambda * jtj[(d, d)].max(1e-12);
            }
            let Some(step) = m.cholesky().map(|ch| ch.solve(&(-jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let cand = p + step;
            let rn = residuals(&cand);
            let cn = cost(&rn, k);
            if cn < c0 {
                improved = (c0 - cn) / c0.max(1e-300) > 1e-10;
                p = cand;
                r = rn;
                lambda = (lambda / 3.0).max(1e-9);
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_fit_converges_and_huber_ignores_an_outlier_pair() {
        // y = 2x + 1 sampled as (residual pairs of) points; one pair far off.
        let xs: Vec<f64> = (0..20).map(|i| i as f64).collect();
        let res = |p: &SVector<f64, 2>, outlier: bool| -> Vec<f64> {
            xs.iter()
                .map(|&x| {
                    let y = 2.0 * x + 1.0 + if outlier && x == 5.0 { 100.0 } else { 0.0 };
                    p[0] * x + p[1] - y
                })
                .collect()
        };
        let p0 = SVector::<f64, 2>::new(0.0, 0.0);
        let sq = minimise(p0, &[1e-6, 1e-6], 50, Loss::Squares, &|p| res(p, false));
        assert!(
            (sq[0] - 2.0).abs() < 1e-6 && (sq[1] - 1.0).abs() < 1e-5,
            "{sq:?}"
        );
        let hub = minimise(p0, &[1e-6, 1e-6], 50, Loss::Huber { sigmas: 3.0 }, &|p| {
            res(p, true)
        });
        let plain = minimise(p0, &[1e-6, 1e-6], 50, Loss::Squares, &|p| res(p, true));
        assert!(
            (hub[0] - 2.0).abs() < (plain[0] - 2.0).abs() / 3.0,
            "{hub:?} vs {plain:?}"
        );
    }
}
