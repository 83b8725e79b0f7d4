//! Self-calibration of the uncalibrated ground camera from labelled pairs.
//!
//! Every training row pairs an image point (u, v) with the drone's true position X in site NED:
//! that is exactly the data a projection matrix P (3×4, 11 degrees of freedom) is estimated
//! from. The direct linear transform on normalised coordinates (Hartley) gives a first P;
//! Levenberg–Marquardt then minimises the reprojection error in pixels with Huber weights, so
//! a few tracker glitches or label outliers do not bend the camera. P is finally decomposed
//! into intrinsics K, rotation R and centre C (RQ decomposition), which give every pixel's
//! viewing ray and the local image scale that range-from-size needs.

use nalgebra::{Matrix3, Matrix3x4, Rotation3, SMatrix, SVector, Vector2, Vector3, Vector4};

use crate::camera::PinholeCamera;

/// Result of a self-calibration.
#[derive(Debug, Clone)]
pub struct CameraFit {
    /// The camera, in site NED.
    pub camera: PinholeCamera,
    /// RMS reprojection error of the (Huber-weighted) fit, pixels.
    pub rms_px: f64,
    /// Robust (median-based) reprojection error scale, pixels.
    pub robust_sigma_px: f64,
}

/// Why a camera could not be calibrated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("{0} labelled points are too few to calibrate the camera (need at least 12)")]
    TooFew(usize),
    #[error(
        "the training positions span only {0:.2} m in their thinnest direction and the \
         camera could not be calibrated from that plane (image size unknown, or the plane \
         faces the camera squarely); fly the training pattern at several heights"
    )]
    Planar(f64),
    #[error("the fitted camera puts most training positions behind it")]
    Behind,
    #[error(
        "the pixel or position values are too extreme to calibrate a camera from (check the \
         u, v and n, e, d columns)"
    )]
    Degenerate,
    #[error(
        "the labelled positions barely move ({0:.2} m across): fly the training pattern over \
         the site"
    )]
    NoMotion(f64),
}

type M12 = SMatrix<f64, 12, 12>;
type V12 = SVector<f64, 12>;

struct Normaliser {
    img: Matrix3<f64>,
    world: nalgebra::Matrix4<f64>,
}

fn normaliser(uv: &[Vector2<f64>], xyz: &[Vector3<f64>]) -> Normaliser {
    let n = uv.len() as f64;
    let cu = uv.iter().sum::<Vector2<f64>>() / n;
    let du = uv.iter().map(|p| (p - cu).norm()).sum::<f64>() / n;
    let su = std::f64::consts::SQRT_2 / du.max(1e-12);
    let cx = xyz.iter().sum::<Vector3<f64>>() / n;
    let dx = xyz.iter().map(|p| (p - cx).norm()).sum::<f64>() / n;
    let sx = 3f64.sqrt() / dx.max(1e-12);
    let img = Matrix3::new(su, 0.0, -su * cu.x, 0.0, su, -su * cu.y, 0.0, 0.0, 1.0);
    let mut world = nalgebra::Matrix4::identity() * sx;
    world[(3, 3)] = 1.0;
    for k in 0..3 {
        world[(k, 3)] = -sx * cx[k];
    }
    Normaliser { img, world }
}

/// Standard deviations of the positions along their principal axes, smallest first (m).
fn spreads(xyz: &[Vector3<f64>]) -> [f64; 3] {
    let n = xyz.len() as f64;
    let c = xyz.iter().sum::<Vector3<f64>>() / n;
    let cov = xyz
        .iter()
        .map(|p| (p - c) * (p - c).transpose())
        .sum::<Matrix3<f64>>()
        / n;
    let ev = cov.symmetric_eigenvalues();
    let mut s = [ev[0], ev[1], ev[2]].map(|v| v.max(0.0).sqrt());
    s.sort_by(f64::total_cmp);
    s
}

/// Reprojection RMS and robust σ (px) of `camera` on the pairs.
fn fit_quality(camera: &PinholeCamera, uv: &[Vector2<f64>], xyz: &[Vector3<f64>]) -> (f64, f64) {
    let errs: Vec<f64> = uv
        .iter()
        .zip(xyz)
        .map(|(p, x)| match camera.project(x) {
            Some(q) => ((q.u - p.x).powi(2) + (q.v - p.y).powi(2)).sqrt(),
            None => f64::INFINITY,
        })
        .collect();
    let mut sorted = errs.clone();
    sorted.sort_by(f64::total_cmp);
    let finite: Vec<f64> = errs.iter().copied().filter(|e| e.is_finite()).collect();
    let rms = (finite.iter().map(|e| e * e).sum::<f64>() / finite.len().max(1) as f64).sqrt();
    // For a 2D Gaussian, the median radius is 1.1774 σ.
    (rms, sorted[sorted.len() / 2] / 1.1774)
}

/// Calibrate a camera from image points `uv` (px) and positions `xyz` (site NED, m).
/// `width`/`height` are recorded in the result.
pub fn calibrate(
    uv: &[Vector2<f64>],
    xyz: &[Vector3<f64>],
    width: u32,
    height: u32,
) -> Result<CameraFit, CalibrationError> {
    calibrate_with(uv, xyz, width, height, 30)
}

/// [`calibrate`] with at most `lm_iterations` Levenberg–Marquardt refinements of the DLT
/// (0: the DLT alone, a few times cheaper, for coarse searches).
pub fn calibrate_with(
    uv: &[Vector2<f64>],
    xyz: &[Vector3<f64>],
    width: u32,
    height: u32,
    lm_iterations: usize,
) -> Result<CameraFit, CalibrationError> {
    let n = uv.len();
    if n < 12 {
        return Err(CalibrationError::TooFew(n));
    }
    // Non-finite values would never let the eigen-solver below converge.
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite() && x.abs() < 1e12);
    if !(uv.iter().all(|p| finite(p.as_slice())) && xyz.iter().all(|p| finite(p.as_slice()))) {
        return Err(CalibrationError::Degenerate);
    }
    let [thin, middle, _] = spreads(xyz);
    if middle < 1.0 {
        return Err(CalibrationError::NoMotion(middle));
    }
    let camera = if thin < (0.05 * middle).max(0.5) {
        // A flight (nearly) at one height: the general projection matrix is undetermined,
        // the square-pixel camera with a central principal point is not.
        if width == 0 || height == 0 {
            return Err(CalibrationError::Planar(thin));
        }
        super::planar::calibrate_planar(uv, xyz, width, height)
            .ok_or(CalibrationError::Planar(thin))?
    } else {
        general_camera(uv, xyz, width, height, lm_iterations)?
    };
    if xyz.iter().filter(|x| camera.to_camera(x).z > 0.0).count() * 2 < n {
        return Err(CalibrationError::Behind);
    }
    let (rms_px, robust_sigma_px) = fit_quality(&camera, uv, xyz);
    Ok(CameraFit {
        camera,
        rms_px,
        robust_sigma_px,
    })
}

/// Image points and their positions, both Hartley-normalised (homogeneous positions).
type NormalisedPairs = [(Vector2<f64>, Vector4<f64>)];

/// The general camera (3×4 projection matrix): DLT, then `lm_iterations` of
/// Levenberg–Marquardt, decomposed into K, R and C.
fn general_camera(
    uv: &[Vector2<f64>],
    xyz: &[Vector3<f64>],
    width: u32,
    height: u32,
    lm_iterations: usize,
) -> Result<PinholeCamera, CalibrationError> {
    let norm = normaliser(uv, xyz);
    let pts: Vec<(Vector2<f64>, Vector4<f64>)> = uv
        .iter()
        .zip(xyz)
        .map(|(p, x)| {
            let h = norm.img * Vector3::new(p.x, p.y, 1.0);
            (Vector2::new(h.x, h.y), norm.world * x.push(1.0))
        })
        .collect();

    let p = refine_dlt(&pts, dlt(&pts), lm_iterations);
    decompose(&p, &norm, width, height)
}

/// The DLT's projection matrix (rows stacked, unit norm), normalised coordinates.
fn dlt(pts: &NormalisedPairs) -> V12 {
    // DLT: the smallest eigenvector of AᵀA.
    let mut ata = M12::zeros();
    for (p, x) in pts {
        let mut r1 = V12::zeros();
        let mut r2 = V12::zeros();
        for k in 0..4 {
            r1[k] = x[k];
            r1[8 + k] = -p.x * x[k];
            r2[4 + k] = x[k];
            r2[8 + k] = -p.y * x[k];
        }
        ata += r1 * r1.transpose() + r2 * r2.transpose();
    }
    let eig = ata.symmetric_eigen();
    let imin = eig.eigenvalues.imin();
    eig.eigenvectors.column(imin).into_owned()
}

/// `p` refined by Levenberg–Marquardt on the reprojection error, at most `lm_iterations`.
fn refine_dlt(pts: &NormalisedPairs, mut p: V12, lm_iterations: usize) -> V12 {
    // Levenberg–Marquardt on the reprojection error (normalised image units), Huber-weighted.
    let residuals = |p: &V12| -> Vec<Vector2<f64>> {
        pts.iter()
            .map(|(uv, x)| {
                let a = p.fixed_rows::<4>(0).dot(x);
                let b = p.fixed_rows::<4>(4).dot(x);
                let c = p.fixed_rows::<4>(8).dot(x);
                Vector2::new(a / c - uv.x, b / c - uv.y)
            })
            .collect()
    };
    let huber_scale = |r: &[Vector2<f64>]| -> f64 {
        let mut m: Vec<f64> = r.iter().map(|e| e.norm()).collect();
        m.sort_by(f64::total_cmp);
        (1.4826 * m[m.len() / 2] * 3.0).max(1e-12)
    };
    let cost = |r: &[Vector2<f64>], k: f64| -> f64 {
        r.iter()
            .map(|e| {
                let s = e.norm();
                if s <= k {
                    0.5 * s * s
                } else {
                    k * (s - 0.5 * k)
                }
            })
            .sum()
    };
    let mut lambda = 1e-3;
    let mut res = residuals(&p);
    for _ in 0..lm_iterations {
        let k = huber_scale(&res);
        let c0 = cost(&res, k);
        let mut jtj = M12::zeros();
        let mut jtr = V12::zeros();
        for ((_, x), e) in pts.iter().zip(&res) {
            let a = p.fixed_rows::<4>(0).dot(x);
            let b = p.fixed_rows::<4>(4).dot(x);
            let c = p.fixed_rows::<4>(8).dot(x);
            let s = e.norm();
            let w = if s <= k { 1.0 } else { k / s };
            let mut ju = V12::zeros();
            let mut jv = V12::zeros();
            for m in 0..4 {
                ju[m] = x[m] / c;
                ju[8 + m] = -a * x[m] / (c * c);
                jv[4 + m] = x[m] / c;
                jv[8 + m] = -b * x[m] / (c * c);
            }
            jtj += w * (ju * ju.transpose() + jv * jv.transpose());
            jtr += w * (ju * e.x + jv * e.y);
        }
        // The scale of P is free: pin it with a penalty along p.
        jtj += p * p.transpose();
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj;
            for d in 0..12 {
                a[(d, d)] += lambda * jtj[(d, d)].max(1e-12);
            }
            let Some(step) = a.cholesky().map(|ch| ch.solve(&(-jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let cand = (p + step).normalize();
            let r_new = residuals(&cand);
            if cost(&r_new, k) < c0 {
                p = cand;
                res = r_new;
                lambda = (lambda / 3.0).max(1e-9);
                improved = true;
                break;
            }
            lambda *= 10.0;
        }
        if !improved || lambda > 1e8 {
            break;
        }
    }
    p
}

/// The camera of normalised projection matrix `p`, in pixels and site NED.
fn decompose(
    p: &V12,
    norm: &Normaliser,
    width: u32,
    height: u32,
) -> Result<PinholeCamera, CalibrationError> {
    // Back to pixels and site NED.
    let pn = Matrix3x4::from_row_slice(p.as_slice());
    // Finite, bounded pixels (the features reader checks them) always give an invertible
    // normaliser; anything else is reported, not a panic.
    let img_inv = norm.img.try_inverse().ok_or(CalibrationError::Degenerate)?;
    let mut pm: Matrix3x4<f64> = img_inv * pn * norm.world;
    let mut m = pm.fixed_view::<3, 3>(0, 0).into_owned();
    if m.determinant() < 0.0 {
        pm = -pm;
        m = -m;
    }
    let centre = -(m.try_inverse().ok_or(CalibrationError::Behind)? * pm.column(3));
    let (k, r) = rq(&m);
    let k = k / k[(2, 2)];
    Ok(PinholeCamera {
        k,
        r: Rotation3::from_matrix_unchecked(r),
        centre,
        width,
        height,
    })
}

/// RQ decomposition M = K R with K upper triangular (positive diagonal) and R a rotation.
fn rq(m: &Matrix3<f64>) -> (Matrix3<f64>, Matrix3<f64>) {
    let flip = Matrix3::new(0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0);
    let qr = (flip * m).transpose().qr();
    let (q, r) = (qr.q(), qr.r());
    let mut k = flip * r.transpose() * flip;
    let mut rot = flip * q.transpose();
    for i in 0..3 {
        if k[(i, i)] < 0.0 {
            for row in 0..3 {
                k[(row, i)] = -k[(row, i)];
            }
            for col in 0..3 {
                rot[(i, col)] = -rot[(i, col)];
            }
        }
    }
    (k, rot)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn scene(
        n: usize,
        noise_px: f64,
        seed: u64,
    ) -> (PinholeCamera, Vec<Vector2<f64>>, Vec<Vector3<f64>>) {
        let cam = crate::synth::framing_camera(
            Vector3::new(-30.0, -30.0, 0.0),
            crate::synth::paper_bounds(),
        );
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut uv = Vec::new();
        let mut xyz = Vec::new();
        for _ in 0..n {
            let x = Vector3::new(
                rng.gen_range(0.0..100.0),
                rng.gen_range(0.0..100.0),
                rng.gen_range(-30.0..-10.0),
            );
            let p = cam.project(&x).unwrap();
            uv.push(Vector2::new(
                p.u + noise_px * rng.gen_range(-1.0..1.0),
                p.v + noise_px * rng.gen_range(-1.0..1.0),
            ));
            xyz.push(x);
        }
        (cam, uv, xyz)
    }

    #[test]
    fn recovers_the_camera_from_exact_pairs() {
        let (cam, uv, xyz) = scene(500, 0.0, 1);
        let fit = calibrate(&uv, &xyz, 1440, 1080).unwrap();
        assert!(
            (fit.camera.centre - cam.centre).norm() < 1e-6,
            "{}",
            fit.camera.centre
        );
        assert!(
            (fit.camera.k - cam.k).abs().max() < 1e-5,
            "{}",
            fit.camera.k
        );
        assert!((fit.camera.r.matrix() - cam.r.matrix()).abs().max() < 1e-9);
        assert!(fit.rms_px < 1e-6);
    }

    #[test]
    fn shrugs_off_outliers() {
        let (cam, mut uv, xyz) = scene(1000, 0.5, 2);
        for p in uv.iter_mut().take(30) {
            p.x += 200.0;
        }
        let fit = calibrate(&uv, &xyz, 1440, 1080).unwrap();
        assert!(
            (fit.camera.centre - cam.centre).norm() < 0.5,
            "{}",
            fit.camera.centre
        );
        assert!(fit.robust_sigma_px < 0.6, "{}", fit.robust_sigma_px);
    }

    #[test]
    fn tiny_inputs_and_planes_without_an_image_size_are_refused() {
        let (_, uv, mut xyz) = scene(200, 0.0, 3);
        assert_eq!(
            calibrate(&uv[..5], &xyz[..5], 1440, 1080).unwrap_err(),
            CalibrationError::TooFew(5)
        );
        for x in xyz.iter_mut() {
            x.z = -20.0;
        }
        // Without the image size the plane cannot be calibrated (no principal point).
        assert!(matches!(
            calibrate(&uv, &xyz, 0, 0),
            Err(CalibrationError::Planar(_))
        ));
    }

    #[test]
    fn extreme_or_non_finite_values_are_an_error_not_a_panic_or_a_hang() {
        // Issue 15: one u = 1e300 made the normaliser singular and `calibrate` panicked; a NaN
        // never lets the eigen-solver converge.
        let cam = crate::synth::framing_camera(
            crate::synth::paper_camera_position(),
            crate::synth::paper_bounds(),
        );
        let xyz: Vec<Vector3<f64>> = (0..30)
            .map(|i| {
                let t = i as f64;
                Vector3::new(10.0 + 3.0 * t, 80.0 - 2.0 * t, -12.0 - (t % 7.0))
            })
            .collect();
        let mut uv: Vec<Vector2<f64>> = xyz
            .iter()
            .map(|x| {
                let p = cam.project(x).unwrap();
                Vector2::new(p.u, p.v)
            })
            .collect();
        uv[5].x = 1e300;
        assert_eq!(
            calibrate(&uv, &xyz, 1440, 1080).unwrap_err(),
            CalibrationError::Degenerate
        );
        uv[5].x = f64::NAN;
        assert!(calibrate(&uv, &xyz, 1440, 1080).is_err());
    }
}
