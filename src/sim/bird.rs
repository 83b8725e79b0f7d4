//! A bird: a small dark flapping silhouette that crosses the image, the classic distractor
//! for the tracker. It is modelled directly in image space (the tracker only ever sees
//! its image); `depth_m` decides whether it passes in front of or behind the drone.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::raster::Shape;

/// Where the bird is in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BirdState {
    /// Body centre, pixels.
    pub u: f64,
    pub v: f64,
    /// Direction of flight in the image, radians (0 = +u).
    pub heading: f64,
    /// Wing span, pixels.
    pub span_px: f64,
    /// Wing-beat phase, radians.
    pub flap_phase: f64,
    /// Distance from the camera, metres (for occlusion order against the drone).
    pub depth_m: f64,
}

/// A straight pass across the image at constant image speed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BirdPass {
    /// Time the bird is at `at`, seconds.
    pub t_ref_s: f64,
    /// Position at `t_ref_s`, pixels.
    pub at: (f64, f64),
    /// Image velocity, pixels/s.
    pub velocity: (f64, f64),
    /// Wing span, pixels.
    pub span_px: f64,
    /// Wing beats per second.
    pub flap_hz: f64,
    /// Distance from the camera, metres.
    pub depth_m: f64,
    /// Grey level before exposure.
    pub radiance: f32,
}

impl BirdPass {
    /// The bird at time `t_s`, or `None` when it is well outside a `width`×`height` image.
    pub fn state(&self, t_s: f64, width: u32, height: u32) -> Option<BirdState> {
        let dt = t_s - self.t_ref_s;
        let (u, v) = (
            self.at.0 + self.velocity.0 * dt,
            self.at.1 + self.velocity.1 * dt,
        );
        let m = self.span_px;
        if u < -m || v < -m || u > width as f64 + m || v > height as f64 + m {
            return None;
        }
        Some(BirdState {
            u,
            v,
            heading: self.velocity.1.atan2(self.velocity.0),
            span_px: self.span_px,
            flap_phase: std::f64::consts::TAU * self.flap_hz * t_s,
            depth_m: self.depth_m,
        })
    }
}

impl BirdState {
    /// Body and wings in image coordinates.
    pub fn silhouette(&self) -> Vec<Shape> {
        let fwd = Vector2::new(self.heading.cos(), self.heading.sin());
        let side = Vector2::new(-fwd.y, fwd.x);
        let c = Vector2::new(self.u, self.v);
        let s = self.span_px;
        let body = Shape::ellipse(
            c,
            fwd * fwd.transpose() * (0.2 * s).powi(2)
                + side * side.transpose() * (0.06 * s).powi(2),
        );
        // Wings sweep between spread (cos = 1) and folded/raised (cos = −1): the projected
        // wing length and so the area change by ~3x over a beat.
        let spread = 0.55 + 0.45 * self.flap_phase.cos();
        let half = 0.5 * s * spread;
        let up = Vector2::new(0.0, -1.0) * 0.25 * s * self.flap_phase.sin();
        let mut shapes = vec![body];
        for sgn in [-1.0, 1.0] {
            let shoulder = c + fwd * 0.03 * s;
            let tip = shoulder + side * sgn * half + up - fwd * 0.08 * s;
            shapes.push(Shape::Capsule {
                a: shoulder,
                b: tip,
                r: 0.05 * s,
            });
        }
        shapes
    }
}
