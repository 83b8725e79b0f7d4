//! Pinhole camera in the site's local NED frame.
//!
//! Conventions: world points are metres in site NED (north, east, down). The camera frame has
//! x to the image's right, y down the image, z forward along the optical axis. Image
//! coordinates are pixels with the origin at the top-left corner, u right, v down. A pixel's
//! centre is at integer + 0.5 is NOT assumed: u = fx·x/z + cx exactly.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Matrix3x4, Rotation3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::check::Check;

/// A distortion-free pinhole camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PinholeCamera {
    /// Intrinsics (pixels): [[fx, s, cx], [0, fy, cy], [0, 0, 1]].
    pub k: Matrix3<f64>,
    /// Rotation world (NED) → camera.
    pub r: Rotation3<f64>,
    /// Camera centre in site NED, metres.
    pub centre: Vector3<f64>,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
}

/// Where a point lands in the image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Image column, pixels.
    pub u: f64,
    /// Image row, pixels.
    pub v: f64,
    /// Depth along the optical axis, metres (> 0 in front of the camera).
    pub depth: f64,
}

impl PinholeCamera {
    /// A camera at `centre` looking at `target` (both site NED, metres) with focal length
    /// `f` pixels, square pixels, principal point at the image centre, no roll (image rows
    /// stay level with the horizon).
    pub fn look_at(
        centre: Vector3<f64>,
        target: Vector3<f64>,
        f: f64,
        width: u32,
        height: u32,
    ) -> Self {
        let fwd = (target - centre).normalize();
        let down = Vector3::new(0.0, 0.0, 1.0);
        let mut right = down.cross(&fwd);
        if right.norm() < 1e-9 {
            // Looking straight up or down: pick east as image-right.
            right = Vector3::new(0.0, 1.0, 0.0);
        }
        let right = right.normalize();
        let img_down = fwd.cross(&right);
        let m = Matrix3::from_rows(&[right.transpose(), img_down.transpose(), fwd.transpose()]);
        let k = Matrix3::new(
            f,
            0.0,
            width as f64 / 2.0,
            0.0,
            f,
            height as f64 / 2.0,
            0.0,
            0.0,
            1.0,
        );
        PinholeCamera {
            k,
            r: Rotation3::from_matrix_unchecked(m),
            centre,
            width,
            height,
        }
    }

    /// A camera at `centre` aimed and zoomed so that every point of `points` is inside the
    /// frame with `margin` (share of the half-frame, e.g. 0.02) to spare on the tightest side.
    pub fn framing(
        centre: Vector3<f64>,
        points: &[Vector3<f64>],
        margin: f64,
        width: u32,
        height: u32,
    ) -> Self {
        let mean = points.iter().fold(Vector3::zeros(), |a, p| a + p) / points.len() as f64;
        let mut cam = PinholeCamera::look_at(centre, mean, 1000.0, width, height);
        // Re-aim so that the angular extent of the points is centred, then zoom.
        for _ in 0..20 {
            let (lo, hi) = cam.normalized_extent(points);
            let mid = (lo + hi) / 2.0;
            let dir_cam = Vector3::new(mid.x, mid.y, 1.0);
            let dir_world = cam.r.inverse() * dir_cam;
            cam = PinholeCamera::look_at(centre, centre + dir_world, 1000.0, width, height);
        }
        let (lo, hi) = cam.normalized_extent(points);
        let half = (hi - lo) / 2.0;
        let f =
            ((width as f64 / 2.0) / half.x).min((height as f64 / 2.0) / half.y) * (1.0 - margin);
        cam.k[(0, 0)] = f;
        cam.k[(1, 1)] = f;
        cam
    }

    fn normalized_extent(&self, points: &[Vector3<f64>]) -> (Vector2<f64>, Vector2<f64>) {
        let mut lo = Vector2::repeat(f64::INFINITY);
        let mut hi = Vector2::repeat(f64::NEG_INFINITY);
        for p in points {
            let c = self.to_camera(p);
            let n = Vector2::new(c.x / c.z, c.y / c.z);
            lo = lo.inf(&n);
            hi = hi.sup(&n);
        }
        (lo, hi)
    }

    /// Focal length in x, pixels.
    pub fn fx(&self) -> f64 {
        self.k[(0, 0)]
    }

    /// Focal length in y, pixels.
    pub fn fy(&self) -> f64 {
        self.k[(1, 1)]
    }

    /// A world point (site NED, m) in the camera frame (m).
    pub fn to_camera(&self, p: &Vector3<f64>) -> Vector3<f64> {
        let ([x, y, z], [cx, cy, cz]) = (p.data.0[0], self.centre.data.0[0]);
        mat_vec(self.r.matrix(), &Vector3::new(x - cx, y - cy, z - cz))
    }

    /// Project a world point; `None` when it is behind the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<Projection> {
        let c = self.to_camera(p);
        let depth = c.data.0[0][2];
        if depth <= 1e-9 {
            return None;
        }
        let [hx, hy, hz] = mat_vec(&self.k, &c).data.0[0];
        Some(Projection {
            u: hx / hz,
            v: hy / hz,
            depth,
        })
    }

    /// Whether pixel (u, v) lies inside the image.
    pub fn in_image(&self, u: f64, v: f64) -> bool {
        u >= 0.0 && v >= 0.0 && u < self.width as f64 && v < self.height as f64
    }

    /// The 3×4 projection matrix P = K [R | −R C].
    pub fn projection_matrix(&self) -> Matrix3x4<f64> {
        let rm = *self.r.matrix();
        let t = -(rm * self.centre);
        let mut rt = Matrix3x4::zeros();
        rt.fixed_view_mut::<3, 3>(0, 0).copy_from(&rm);
        rt.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
        self.k * rt
    }

    /// Unit direction (site NED) of the viewing ray through pixel (u, v).
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        let kinv = self.k.try_inverse().expect("intrinsics are invertible");
        let d = kinv * Vector3::new(u, v, 1.0);
        (self.r.inverse() * d).normalize()
    }

    /// The optical axis (site NED, unit).
    pub fn axis(&self) -> Vector3<f64> {
        self.r.inverse() * Vector3::z()
    }

    /// Jacobian (pixels per metre) of the image position with respect to a world displacement
    /// at world point `p`: the local affine camera around `p`.
    pub fn jacobian(&self, p: &Vector3<f64>) -> Matrix2x3<f64> {
        let c = self.to_camera(p);
        let (x, y, z) = (c.x, c.y, c.z);
        // d(K·c/z)/dc for K's first two rows, then chained with R.
        let k = &self.k;
        let dnx = Vector3::new(1.0 / z, 0.0, -x / (z * z));
        let dny = Vector3::new(0.0, 1.0, 0.0) / z + Vector3::new(0.0, 0.0, -y / (z * z));
        let row_u = dnx * k[(0, 0)] + dny * k[(0, 1)];
        let row_v = dny * k[(1, 1)];
        let jc = Matrix2x3::from_rows(&[row_u.transpose(), row_v.transpose()]);
        jc * self.r.matrix()
    }

    /// Image footprint of a small ellipsoid centred at `p` whose shape matrix (world frame,
    /// m²) is `m` (the ellipsoid is {x : (x−p)ᵀ m⁻¹ (x−p) ≤ 1}), under the local affine camera.
    /// Exact to first order in size/distance; see [`PinholeCamera::sphere_footprint`] for the
    /// exact sphere.
    pub fn ellipsoid_footprint(&self, p: &Vector3<f64>, m: &Matrix3<f64>) -> Option<Footprint> {
        let proj = self.project(p)?;
        let j = self.jacobian(p);
        let e: Matrix2<f64> = j * m * j.transpose();
        let det = e.determinant().max(0.0);
        Some(Footprint {
            u: proj.u,
            v: proj.v,
            area: std::f64::consts::PI * det.sqrt(),
            width: 2.0 * e[(0, 0)].max(0.0).sqrt(),
            height: 2.0 * e[(1, 1)].max(0.0).sqrt(),
        })
    }

    /// Exact image footprint of a sphere of `radius` metres centred at `p`: its silhouette is
    /// an ellipse whose centre is slightly off the projected sphere centre. Assumes square
    /// pixels without skew (fx = fy), as [`PinholeCamera::look_at`] builds.
    pub fn sphere_footprint(&self, p: &Vector3<f64>, radius: f64) -> Option<Footprint> {
        let c = self.to_camera(p);
        let dist = c.norm();
        if c.z <= radius || dist <= radius {
            return None;
        }
        let f = self.fx();
        let sin_a = radius / dist;
        let cos_a = (1.0 - sin_a * sin_a).sqrt();
        let cos_t = c.z / dist;
        let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
        let denom = cos_t * cos_t - sin_a * sin_a;
        if denom <= 0.0 {
            return None;
        }
        // Semi-axes of the silhouette ellipse on the image plane (pixels): the major one is
        // radial (away from the principal point).
        let a = f * sin_a * cos_a / denom;
        let b = f * sin_a / denom.sqrt();
        let centre_r = f * sin_t * cos_t / denom;
        let radial = Vector2::new(c.x, c.y);
        let dir = if radial.norm() > 1e-12 {
            radial.normalize()
        } else {
            Vector2::new(1.0, 0.0)
        };
        let u = self.k[(0, 2)] + centre_r * dir.x;
        let v = self.k[(1, 2)] + centre_r * dir.y;
        let half_w = (a * a * dir.x * dir.x + b * b * dir.y * dir.y).sqrt();
        let half_h = (a * a * dir.y * dir.y + b * b * dir.x * dir.x).sqrt();
        Some(Footprint {
            u,
            v,
            area: std::f64::consts::PI * a * b,
            width: 2.0 * half_w,
            height: 2.0 * half_h,
        })
    }
}

/// An object's silhouette in the image: centroid, area and bounding box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Footprint {
    /// Centroid column, pixels.
    pub u: f64,
    /// Centroid row, pixels.
    pub v: f64,
    /// Area, pixels².
    pub area: f64,
    /// Bounding-box width, pixels.
    pub width: f64,
    /// Bounding-box height, pixels.
    pub height: f64,
}

/// Image geometry of the ground camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraSettings {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl Default for CameraSettings {
    fn default() -> Self {
        CameraSettings {
            width: 1440,
            height: 1080,
        }
    }
}

impl CameraSettings {
    /// Range checks of the image size, naming `camera.width` / `camera.height`.
    pub(crate) fn validate(&self, c: &Check) -> crate::error::Result<()> {
        c.range("camera.width", self.width as f64, 16.0, 16384.0)?;
        c.range("camera.height", self.height as f64, 16.0, 16384.0)
    }
}

/// `m · x`, written out in nalgebra's own order of operations (so the result is the same to the
/// last bit). The generic product is a chain of calls with per-element checks when this crate is
/// built without optimisation (the tests), and projection is the inner loop of every camera fit:
/// in a debug-built `train --align auto` it was 44 % of the profile (`perf`).
fn mat_vec(m: &Matrix3<f64>, x: &Vector3<f64>) -> Vector3<f64> {
    let ([c0, c1, c2], [x, y, z]) = (m.data.0, x.data.0[0]);
    Vector3::new(
        c0[0] * x + c1[0] * y + c2[0] * z,
        c0[1] * x + c1[1] * y + c2[1] * z,
        c0[2] * x + c1[2] * y + c2[2] * z,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_written_out_product_is_nalgebras_to_the_last_bit() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..1000 {
            let m = Matrix3::from_fn(|_, _| rng.gen_range(-1e3..1e3));
            let x = Vector3::from_fn(|_, _| rng.gen_range(-1e3..1e3));
            assert_eq!(mat_vec(&m, &x), m * x);
        }
    }

    fn paper_camera() -> PinholeCamera {
        let mut corners = Vec::new();
        for n in [0.0, 100.0] {
            for e in [0.0, 100.0] {
                for d in [-10.0, -30.0] {
                    corners.push(Vector3::new(n, e, d));
                }
            }
        }
        PinholeCamera::framing(Vector3::new(-30.0, -30.0, 0.0), &corners, 0.02, 1440, 1080)
    }

    #[test]
    fn look_at_puts_target_on_principal_point() {
        let cam = PinholeCamera::look_at(
            Vector3::zeros(),
            Vector3::new(10.0, 0.0, 0.0),
            800.0,
            640,
            480,
        );
        let p = cam.project(&Vector3::new(10.0, 0.0, 0.0)).unwrap();
        assert!((p.u - 320.0).abs() < 1e-9 && (p.v - 240.0).abs() < 1e-9);
        // East is image-right, down is image-down when looking north.
        let e = cam.project(&Vector3::new(10.0, 1.0, 0.0)).unwrap();
        assert!(e.u > 320.0);
        let d = cam.project(&Vector3::new(10.0, 0.0, 1.0)).unwrap();
        assert!(d.v > 240.0);
    }

    #[test]
    fn framing_fits_every_point() {
        let cam = paper_camera();
        let corner = Vector3::new(100.0, 100.0, -30.0);
        let p = cam.project(&corner).unwrap();
        assert!(cam.in_image(p.u, p.v));
        let ray = cam.ray(p.u, p.v);
        let back = cam.centre + ray * (corner - cam.centre).norm();
        assert!((back - corner).norm() < 1e-6);
        // Projection matrix agrees with project().
        let h = cam.projection_matrix() * corner.push(1.0);
        assert!((h.x / h.z - p.u).abs() < 1e-6 && (h.y / h.z - p.v).abs() < 1e-6);
    }

    #[test]
    fn sphere_on_axis_is_a_disc() {
        let cam = PinholeCamera::look_at(
            Vector3::zeros(),
            Vector3::new(1.0, 0.0, 0.0),
            1000.0,
            1000,
            1000,
        );
        let fp = cam
            .sphere_footprint(&Vector3::new(50.0, 0.0, 0.0), 0.5)
            .unwrap();
        let sin_a: f64 = 0.5 / 50.0;
        let r_img = 1000.0 * sin_a / (1.0 - sin_a * sin_a).sqrt();
        assert!((fp.area - std::f64::consts::PI * r_img * r_img).abs() < 1e-6);
        assert!((fp.width - 2.0 * r_img).abs() < 1e-9);
    }

    #[test]
    fn affine_footprint_matches_exact_sphere_off_axis() {
        let cam = paper_camera();
        let p = Vector3::new(90.0, 5.0, -28.0);
        let exact = cam.sphere_footprint(&p, 0.45).unwrap();
        let approx = cam
            .ellipsoid_footprint(&p, &(Matrix3::identity() * 0.45 * 0.45))
            .unwrap();
        assert!(
            (exact.area / approx.area - 1.0).abs() < 1e-3,
            "{exact:?} {approx:?}"
        );
        assert!((exact.u - approx.u).abs() < 0.05 && (exact.v - approx.v).abs() < 0.05);
        assert!((exact.width / approx.width - 1.0).abs() < 1e-3);
    }
}
