//! A camera with square pixels and no skew, fitted to labelled image points.
//!
//! The alignment's scan uses the general 3×4 projection matrix (11 degrees of freedom,
//! linear, cheap). Off the true offset that matrix absorbs much of the slide between image
//! and labels by skewing and stretching its pixels, so a wrong offset can look good. A real
//! sensor's pixels are square and unskewed: with those two constraints (9 degrees of freedom)
//! the slide stays in the residual. The principal point stays free (sensors are decentred,
//! video is cropped), and is checked for plausibility by the caller.

use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, Vector2, Vector3};

use crate::camera::PinholeCamera;

type V9 = SVector<f64, 9>;

/// Levenberg–Marquardt iterations.
const ITERATIONS: usize = 25;
/// Huber threshold in robust σ (frames on a foliage blob weigh linearly, not squared).
const HUBER_SIGMAS: f64 = 3.0;

/// Refine `start` (any pinhole, e.g. from the DLT) to the nearest square-pixel, zero-skew
/// camera on the Huber-weighted reprojection error, pixels.
pub fn fit_square_pixels(
    start: &PinholeCamera,
    uv: &[Vector2<f64>],
    xyz: &[Vector3<f64>],
) -> PinholeCamera {
    let base = start.r;
    let build = |p: &V9| -> PinholeCamera {
        let f = p[0].exp();
        PinholeCamera {
            k: Matrix3::new(f, 0.0, p[1], 0.0, f, p[2], 0.0, 0.0, 1.0),
            r: Rotation3::new(Vector3::new(p[3], p[4], p[5])) * base,
            centre: Vector3::new(p[6], p[7], p[8]),
            width: start.width,
            height: start.height,
        }
    };
    let residuals = |c: &PinholeCamera| -> Vec<f64> {
        uv.iter()
            .zip(xyz)
            .flat_map(|(q, x)| match c.project(x) {
                Some(p) => [p.u - q.x, p.v - q.y],
                None => [1e3, 1e3],
            })
            .collect()
    };
    let huber_k = |r: &[f64]| -> f64 {
        let mut m: Vec<f64> = r.chunks(2).map(|e| e[0].hypot(e[1])).collect();
        m.sort_by(f64::total_cmp);
        (HUBER_SIGMAS * m[m.len() / 2] / 1.1774).max(1e-6)
    };
    let weight = |e: f64, k: f64| if e <= k { 1.0 } else { k / e };
    let cost = |r: &[f64], k: f64| -> f64 {
        r.chunks(2)
            .map(|e| {
                let s = e[0].hypot(e[1]);
                if s <= k {
                    0.5 * s * s
                } else {
                    k * (s - 0.5 * k)
                }
            })
            .sum()
    };
    let f0 = 0.5 * (start.fx() + start.fy());
    let mut p = V9::from_column_slice(&[
        f0.max(1.0).ln(),
        start.k[(0, 2)],
        start.k[(1, 2)],
        0.0,
        0.0,
        0.0,
        start.centre.x,
        start.centre.y,
        start.centre.z,
    ]);
    let scale = start.centre.norm().max(1.0);
    let steps = [
        1e-6,
        1e-3,
        1e-3,
        1e-6,
        1e-6,
        1e-6,
        1e-5 * scale,
        1e-5 * scale,
        1e-5 * scale,
    ];
    let mut r = residuals(&build(&p));
    let mut lambda = 1e-3;
    for _ in 0..ITERATIONS {
        let k = huber_k(&r);
        let c0 = cost(&r, k);
        // Numeric Jacobian: nine parameters, one cheap projection per frame each.
        let cols: Vec<Vec<f64>> = (0..9)
            .map(|j| {
                let mut q = p;
                q[j] += steps[j];
                residuals(&build(&q))
                    .iter()
                    .zip(&r)
                    .map(|(a, b)| (a - b) / steps[j])
                    .collect()
            })
            .collect();
        let mut jtj = SMatrix::<f64, 9, 9>::zeros();
        let mut jtr = V9::zeros();
        for i in 0..r.len() {
            let w = weight(r[i - i % 2].hypot(r[i - i % 2 + 1]), k);
            for a in 0..9 {
                jtr[a] += w * cols[a][i] * r[i];
                for b in a..9 {
                    jtj[(a, b)] += w * cols[a][i] * cols[b][i];
                }
            }
        }
        for a in 0..9 {
            for b in 0..a {
                jtj[(a, b)] = jtj[(b, a)];
            }
        }
        let mut improved = false;
        for _ in 0..8 {
            let mut m = jtj;
            for d in 0..9 {
                m[(d, d)] += lambda * jtj[(d, d)].max(1e-12);
            }
            let Some(step) = m.cholesky().map(|ch| ch.solve(&(-jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let cand = p + step;
            let rn = residuals(&build(&cand));
            let cn = cost(&rn, k);
            if cn < c0 {
                improved = (c0 - cn) / c0.max(1e-300) > 1e-9;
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
    build(&p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_skewed_start_converges_to_the_true_square_pixel_camera() {
        let truth = PinholeCamera::look_at(
            Vector3::new(-10.0, 50.0, -1.5),
            Vector3::new(50.0, 50.0, -12.0),
            1400.0,
            1440,
            1080,
        );
        let xyz: Vec<Vector3<f64>> = (0..300)
            .map(|i| {
                let t = i as f64 * 0.1;
                Vector3::new(
                    40.0 + 20.0 * (0.3 * t).sin(),
                    50.0 + 25.0 * (0.2 * t).cos(),
                    -3.0 - 15.0 * (0.11 * t).sin().abs(),
                )
            })
            .collect();
        let uv: Vec<Vector2<f64>> = xyz
            .iter()
            .map(|x| {
                let p = truth.project(x).unwrap();
                Vector2::new(p.u, p.v)
            })
            .collect();
        let mut start = truth.clone();
        start.k[(0, 1)] = 60.0;
        start.k[(1, 1)] *= 1.08;
        start.k[(0, 2)] += 30.0;
        start.centre += Vector3::new(1.0, -1.0, 0.5);
        let fit = fit_square_pixels(&start, &uv, &xyz);
        assert!((fit.fx() - 1400.0).abs() < 1.0, "{:?}", fit.k);
        assert!(
            (fit.centre - truth.centre).norm() < 0.01,
            "{:?}",
            fit.centre
        );
    }
}
