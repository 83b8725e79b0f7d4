//! A camera with square pixels and no skew, fitted to labelled image points.
//!
//! The alignment's scan uses the general 3×4 projection matrix (11 degrees of freedom,
//! linear, cheap). Off the true offset that matrix absorbs much of the slide between image
//! and labels by skewing and stretching its pixels, so a wrong offset can look good. A real
//! sensor's pixels are square and unskewed: with those two constraints (9 degrees of freedom)
//! the slide stays in the residual. The principal point stays free (sensors are decentred,
//! video is cropped), and is checked for plausibility by the caller.

use nalgebra::{Matrix3, Rotation3, SVector, Vector2, Vector3};

use crate::camera::PinholeCamera;
use crate::regress::lm::{minimise, reprojection, Loss};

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
    let f0 = 0.5 * (start.fx() + start.fy());
    let p = V9::from_column_slice(&[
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
    let loss = Loss::Huber {
        sigmas: HUBER_SIGMAS,
    };
    let p = minimise(p, &steps, ITERATIONS, loss, &|p: &V9| {
        reprojection(&build(p), uv, xyz)
    });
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
