//! Self-calibration from a (nearly) planar flight.
//!
//! A training flight at one height puts every position on a plane, and a general projection
//! matrix (11 degrees of freedom) is then undetermined: the DLT cannot tell focal length from
//! distance. A real camera has square pixels, no skew and its principal point near the image
//! centre; with those, the plane-to-image homography fixes the focal length (the two
//! orthonormality constraints of Zhang's method, solved in least squares for 1/f²) and the
//! pose. Levenberg–Marquardt then refines focal length, rotation and centre on the
//! reprojection error. Range along each ray still comes from blob size, so the model does not
//! need the drone to stay on the plane afterwards.

use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, Vector2, Vector3};

use super::lm::{minimise, reprojection, Loss};
use crate::camera::PinholeCamera;

type M9 = SMatrix<f64, 9, 9>;
type V9 = SVector<f64, 9>;

/// Calibrate from pairs on (or near) a plane, with the principal point at the image centre.
/// Returns `None` if the view of the plane does not determine the focal length (e.g. the
/// plane faces the camera squarely).
pub fn calibrate_planar(
    uv: &[Vector2<f64>],
    xyz: &[Vector3<f64>],
    width: u32,
    height: u32,
) -> Option<PinholeCamera> {
    let n = xyz.len();
    let c = xyz.iter().sum::<Vector3<f64>>() / n as f64;
    let cov = xyz
        .iter()
        .map(|p| (p - c) * (p - c).transpose())
        .sum::<Matrix3<f64>>()
        / n as f64;
    let eig = cov.symmetric_eigen();
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let e1: Vector3<f64> = eig.eigenvectors.column(order[0]).into_owned();
    let e2: Vector3<f64> = eig.eigenvectors.column(order[1]).into_owned();
    let e3 = e1.cross(&e2);
    let basis = Matrix3::from_columns(&[e1, e2, e3]);
    let plane: Vec<Vector2<f64>> = xyz
        .iter()
        .map(|p| {
            let q = basis.transpose() * (p - c);
            Vector2::new(q.x, q.y)
        })
        .collect();
    let (cx, cy) = (width as f64 / 2.0, height as f64 / 2.0);
    let centred: Vec<Vector2<f64>> = uv
        .iter()
        .map(|p| Vector2::new(p.x - cx, p.y - cy))
        .collect();
    let h = homography(&plane, &centred)?;
    let pose = |f: f64| pose_from_homography(&h, f, &basis, &c, width, height);
    // Zhang's focal constraint is ill-conditioned when the out-of-plane spread or the image
    // noise is comparable to the perspective effect (a slightly wavy flight seen from afar):
    // it can come out negative or far off. So it is one start among focal lengths from a
    // wide-angle lens to a long zoom (0.3–30 image widths); each is refined on a subsample
    // and the one that reprojects best is refined on everything.
    let w = width.max(1) as f64;
    let probe: Vec<usize> = (0..n).step_by((n / 2000).max(1)).collect();
    let (puv, pxyz): (Vec<_>, Vec<_>) = probe.iter().map(|&i| (uv[i], xyz[i])).unzip();
    let best = zhang_focal(&h)
        .into_iter()
        .chain((0..16).map(|k| w * 0.3 * 100f64.powf(k as f64 / 15.0)))
        .filter_map(pose)
        .map(|cam| {
            let cam = refine(cam, &puv, &pxyz);
            (reprojection_cost(&cam, &puv, &pxyz), cam)
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))?
        .1;
    Some(refine(best, uv, xyz))
}

/// Focal length (px) from the two orthonormality constraints on `h = λ K [r1 r2 t]` with
/// `K = diag(f, f, 1)` (least squares in 1/f²), if they give a positive 1/f².
fn zhang_focal(h: &Matrix3<f64>) -> Option<f64> {
    let (h1, h2) = (h.column(0), h.column(1));
    let a1 = h1[0] * h2[0] + h1[1] * h2[1];
    let b1 = h1[2] * h2[2];
    let a2 = h1[0] * h1[0] + h1[1] * h1[1] - h2[0] * h2[0] - h2[1] * h2[1];
    let b2 = h1[2] * h1[2] - h2[2] * h2[2];
    let x = -(a1 * b1 + a2 * b2) / (a1 * a1 + a2 * a2);
    (x.is_finite() && x > 0.0).then(|| 1.0 / x.sqrt())
}

/// Camera pose for focal length `f` (px) from the centred-image homography `h` of the plane
/// spanned by the first two columns of `basis` through `c` (site NED, m).
fn pose_from_homography(
    h: &Matrix3<f64>,
    f: f64,
    basis: &Matrix3<f64>,
    c: &Vector3<f64>,
    width: u32,
    height: u32,
) -> Option<PinholeCamera> {
    let (cx, cy) = (width as f64 / 2.0, height as f64 / 2.0);
    let kinv = Matrix3::new(1.0 / f, 0.0, 0.0, 0.0, 1.0 / f, 0.0, 0.0, 0.0, 1.0);
    let m = kinv * h;
    let mut lambda = 2.0 / (m.column(0).norm() + m.column(1).norm());
    if (m.column(2) * lambda).z < 0.0 {
        lambda = -lambda;
    }
    let r1 = m.column(0) * lambda;
    let r2 = m.column(1) * lambda;
    let t = m.column(2) * lambda;
    let r_plane = Matrix3::from_columns(&[r1.into_owned(), r2.into_owned(), r1.cross(&r2)]);
    let svd = r_plane.svd(true, true);
    let mut rot = svd.u? * svd.v_t?;
    if rot.determinant() < 0.0 {
        rot = -rot;
    }
    let r_world = rot * basis.transpose();
    let centre = c - basis * rot.transpose() * t;
    let k = Matrix3::new(f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0);
    Some(PinholeCamera {
        k,
        r: Rotation3::from_matrix(&r_world),
        centre,
        width,
        height,
    })
}

/// Sum of squared reprojection errors (px²); points behind the camera count 10⁶ px² each.
fn reprojection_cost(cam: &PinholeCamera, uv: &[Vector2<f64>], xyz: &[Vector3<f64>]) -> f64 {
    uv.iter()
        .zip(xyz)
        .map(|(q, x)| match cam.project(x) {
            Some(p) => (p.u - q.x).powi(2) + (p.v - q.y).powi(2),
            None => 1e6,
        })
        .sum()
}

/// Normalised DLT homography mapping `from` (plane coordinates) to `to` (image coordinates).
fn homography(from: &[Vector2<f64>], to: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    let norm = |pts: &[Vector2<f64>]| {
        let c = pts.iter().sum::<Vector2<f64>>() / pts.len() as f64;
        let d = pts.iter().map(|p| (p - c).norm()).sum::<f64>() / pts.len() as f64;
        let s = std::f64::consts::SQRT_2 / d.max(1e-12);
        Matrix3::new(s, 0.0, -s * c.x, 0.0, s, -s * c.y, 0.0, 0.0, 1.0)
    };
    let (ta, tb) = (norm(from), norm(to));
    let mut ata = M9::zeros();
    for (p, q) in from.iter().zip(to) {
        let a = ta * Vector3::new(p.x, p.y, 1.0);
        let b = tb * Vector3::new(q.x, q.y, 1.0);
        let r1 =
            V9::from_column_slice(&[a.x, a.y, 1.0, 0.0, 0.0, 0.0, -b.x * a.x, -b.x * a.y, -b.x]);
        let r2 =
            V9::from_column_slice(&[0.0, 0.0, 0.0, a.x, a.y, 1.0, -b.y * a.x, -b.y * a.y, -b.y]);
        ata += r1 * r1.transpose() + r2 * r2.transpose();
    }
    let eig = ata.symmetric_eigen();
    let v = eig.eigenvectors.column(eig.eigenvalues.imin()).into_owned();
    let hn = Matrix3::from_row_slice(v.as_slice());
    Some(tb.try_inverse()? * hn * ta)
}

/// Levenberg–Marquardt on (f, rotation vector, centre) with the principal point fixed.
fn refine(cam: PinholeCamera, uv: &[Vector2<f64>], xyz: &[Vector3<f64>]) -> PinholeCamera {
    type V7 = SVector<f64, 7>;
    let (cx, cy) = (cam.k[(0, 2)], cam.k[(1, 2)]);
    let base_rot = cam.r;
    let build = |p: &V7| -> PinholeCamera {
        let f = p[0].exp();
        let delta = Rotation3::new(Vector3::new(p[1], p[2], p[3]));
        PinholeCamera {
            k: Matrix3::new(f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0),
            r: delta * base_rot,
            centre: Vector3::new(p[4], p[5], p[6]),
            width: cam.width,
            height: cam.height,
        }
    };
    let p = V7::from_column_slice(&[
        cam.fx().ln(),
        0.0,
        0.0,
        0.0,
        cam.centre.x,
        cam.centre.y,
        cam.centre.z,
    ]);
    let steps = [1e-6, 1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4];
    let p = minimise(p, &steps, 30, Loss::Squares, &|p: &V7| {
        reprojection(&build(p), uv, xyz)
    });
    build(&p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn recovers_focal_length_and_pose_from_a_flight_at_one_height() {
        let cam = crate::synth::framing_camera(
            crate::synth::paper_camera_position(),
            crate::synth::paper_bounds(),
        );
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut uv = Vec::new();
        let mut xyz = Vec::new();
        for _ in 0..800 {
            let x = Vector3::new(
                rng.gen_range(0.0..100.0),
                rng.gen_range(0.0..100.0),
                -20.0 + rng.gen_range(-0.1..0.1),
            );
            let p = cam.project(&x).unwrap();
            uv.push(Vector2::new(
                p.u + rng.gen_range(-0.5..0.5),
                p.v + rng.gen_range(-0.5..0.5),
            ));
            xyz.push(x);
        }
        let fit = calibrate_planar(&uv, &xyz, 1440, 1080).unwrap();
        assert!(
            (fit.fx() / cam.fx() - 1.0).abs() < 0.01,
            "{} vs {}",
            fit.fx(),
            cam.fx()
        );
        assert!((fit.centre - cam.centre).norm() < 1.0, "{}", fit.centre);
        let probe = Vector3::new(50.0, 50.0, -15.0);
        let (a, b) = (cam.project(&probe).unwrap(), fit.project(&probe).unwrap());
        assert!(
            (a.u - b.u).abs() < 3.0 && (a.v - b.v).abs() < 3.0,
            "{a:?} {b:?}"
        );
    }
}
