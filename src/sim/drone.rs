//! The quadcopter model and its silhouette through a pinhole camera.
//!
//! The model is built in the body frame FRD (x forward, y right, z down, metres) from an
//! ellipsoidal body, four arms, motors, four rotor discs (spinning props seen as discs) and a
//! landing gear, so the silhouette's area changes with yaw and with the viewing angle as a real
//! multirotor's does. Each part is projected with the camera's local affine model at the part
//! (exact to first order in part size / distance, ≤ 1e-3 relative at 45 m).

use nalgebra::{Matrix3, Rotation3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::raster::Shape;
use crate::camera::PinholeCamera;

/// Position and attitude of the drone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DronePose {
    /// Centre of the body, site NED, metres.
    pub position: Vector3<f64>,
    /// Roll, radians (right wing down positive).
    pub roll: f64,
    /// Pitch, radians (nose up positive).
    pub pitch: f64,
    /// Yaw, radians from north towards east.
    pub yaw: f64,
}

impl DronePose {
    /// Rotation body (FRD) → site NED.
    pub fn rotation(&self) -> Rotation3<f64> {
        Rotation3::from_euler_angles(self.roll, self.pitch, self.yaw)
    }
}

/// Geometry of a quadcopter in X configuration, metres (body frame FRD).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QuadModel {
    /// Motor-to-motor diagonal, metres (DJI Matrice 210: 0.89 m).
    pub wheelbase_m: f64,
    /// Semi-axes of the ellipsoidal body (forward, right, down), metres.
    pub body_semi_axes_m: [f64; 3],
    /// Radius of the arm tubes, metres.
    pub arm_radius_m: f64,
    /// Radius of the rotor discs (half the propeller diameter), metres.
    pub rotor_radius_m: f64,
    /// Height of the rotor discs above the arms, metres.
    pub rotor_height_m: f64,
    /// Whether to draw the landing gear (two skids on four legs).
    pub landing_gear: bool,
    /// Grey level of the silhouette before exposure (0..255).
    pub radiance: f32,
}

impl Default for QuadModel {
    fn default() -> Self {
        QuadModel {
            wheelbase_m: 0.89,
            body_semi_axes_m: [0.20, 0.13, 0.08],
            arm_radius_m: 0.022,
            rotor_radius_m: 0.20,
            rotor_height_m: 0.05,
            landing_gear: true,
            radiance: 45.0,
        }
    }
}

impl QuadModel {
    /// Widest extent (rotor tip to rotor tip), metres.
    pub fn span_m(&self) -> f64 {
        self.wheelbase_m + 2.0 * self.rotor_radius_m
    }

    /// The silhouette's parts in image coordinates; `None` when the drone is behind the
    /// camera or too close to it for the affine model.
    pub fn silhouette(&self, cam: &PinholeCamera, pose: &DronePose) -> Option<Vec<Shape>> {
        let depth = cam.to_camera(&pose.position).z;
        if depth < 5.0 * self.span_m() {
            return None;
        }
        let rot = pose.rotation();
        let at = |b: Vector3<f64>| pose.position + rot * b;
        let mut shapes = Vec::with_capacity(20);
        let [ba, bb, bc] = self.body_semi_axes_m;
        shapes.push(ellipsoid(cam, at(Vector3::zeros()), &rot, [ba, bb, bc])?);
        let arm = self.wheelbase_m / 2.0;
        for k in 0..4 {
            let ang = std::f64::consts::FRAC_PI_4 + k as f64 * std::f64::consts::FRAC_PI_2;
            let dir = Vector3::new(ang.cos(), ang.sin(), 0.0);
            let motor = dir * arm;
            shapes.push(capsule(
                cam,
                at(dir * bb * 0.6),
                at(motor),
                self.arm_radius_m,
            )?);
            // Motor can, then the rotor disc above it.
            shapes.push(ellipsoid(cam, at(motor), &rot, [0.035, 0.035, 0.035])?);
            let hub = motor + Vector3::new(0.0, 0.0, -self.rotor_height_m);
            let r = self.rotor_radius_m;
            shapes.push(ellipsoid(cam, at(hub), &rot, [r, r, 0.006])?);
        }
        if self.landing_gear {
            let (x, y_top, y_skid, z) = (0.12, 0.09, 0.18, 0.26);
            for side in [-1.0, 1.0] {
                for fwd in [-1.0, 1.0] {
                    shapes.push(capsule(
                        cam,
                        at(Vector3::new(fwd * x * 0.6, side * y_top, bc * 0.5)),
                        at(Vector3::new(fwd * x, side * y_skid, z)),
                        0.012,
                    )?);
                }
                shapes.push(capsule(
                    cam,
                    at(Vector3::new(-0.2, side * y_skid, z)),
                    at(Vector3::new(0.2, side * y_skid, z)),
                    0.012,
                )?);
            }
        }
        Some(shapes)
    }
}

/// Image ellipse of an ellipsoid centred at `p` (site NED) with body-frame semi-axes `s`.
fn ellipsoid(
    cam: &PinholeCamera,
    p: Vector3<f64>,
    rot: &Rotation3<f64>,
    s: [f64; 3],
) -> Option<Shape> {
    let proj = cam.project(&p)?;
    let d = Matrix3::from_diagonal(&Vector3::new(s[0] * s[0], s[1] * s[1], s[2] * s[2]));
    let m = rot.matrix() * d * rot.matrix().transpose();
    let j = cam.jacobian(&p);
    Some(Shape::ellipse(
        Vector2::new(proj.u, proj.v),
        j * m * j.transpose(),
    ))
}

/// Image capsule of a tube of radius `r` metres from `a` to `b` (site NED).
fn capsule(cam: &PinholeCamera, a: Vector3<f64>, b: Vector3<f64>, r: f64) -> Option<Shape> {
    let pa = cam.project(&a)?;
    let pb = cam.project(&b)?;
    let depth = 0.5 * (pa.depth + pb.depth);
    Some(Shape::Capsule {
        a: Vector2::new(pa.u, pa.v),
        b: Vector2::new(pb.u, pb.v),
        r: cam.fx() * r / depth,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::raster::rasterize;

    fn camera() -> PinholeCamera {
        PinholeCamera::look_at(
            Vector3::new(0.0, 0.0, -1.5),
            Vector3::new(60.0, 0.0, -15.0),
            3000.0,
            1440,
            1080,
        )
    }

    fn pose(yaw: f64) -> DronePose {
        DronePose {
            position: Vector3::new(60.0, 0.0, -15.0),
            roll: 0.0,
            pitch: 0.0,
            yaw,
        }
    }

    #[test]
    fn silhouette_is_centred_and_sized_like_the_drone() {
        let q = QuadModel::default();
        let cam = camera();
        let cov = rasterize(&q.silhouette(&cam, &pose(0.3)).unwrap(), 1440, 1080, 4);
        let (u, v) = cov.centroid().unwrap();
        assert!(
            (u - 720.0).abs() < 3.0 && (v - 540.0).abs() < 8.0,
            "{u} {v}"
        );
        let (_, _, w, _) = cov.bbox(0.5).unwrap();
        let dist = (Vector3::new(60.0, 0.0, -15.0) - cam.centre).norm();
        let span_px = 3000.0 * q.span_m() / dist;
        assert!(
            (w as f64) > 0.6 * span_px && (w as f64) < 1.05 * span_px,
            "{w} vs {span_px}"
        );
    }

    #[test]
    fn area_changes_with_yaw_and_viewing_angle() {
        let q = QuadModel::default();
        let cam = camera();
        let area = |p: &DronePose| rasterize(&q.silhouette(&cam, p).unwrap(), 1440, 1080, 4).area();
        let a0 = area(&pose(0.0));
        let a90 = area(&pose(std::f64::consts::FRAC_PI_2));
        assert!((a0 / a90 - 1.0).abs() > 0.03, "{a0} {a90}");
        // Seen from further below (the drone higher), rotor discs open up: more area per m².
        let high = DronePose {
            position: Vector3::new(40.0, 0.0, -40.0),
            ..pose(0.0)
        };
        let cam_high = PinholeCamera::look_at(cam.centre, high.position, 3000.0, 1440, 1080);
        let d_low = (pose(0.0).position - cam.centre).norm();
        let d_high = (high.position - cam.centre).norm();
        let a_high = rasterize(&q.silhouette(&cam_high, &high).unwrap(), 1440, 1080, 4).area();
        let norm_low = a0 * d_low * d_low;
        let norm_high = a_high * d_high * d_high;
        assert!(norm_high > 1.3 * norm_low, "{norm_high} {norm_low}");
    }
}
