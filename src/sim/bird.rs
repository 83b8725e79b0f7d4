//! A bird: a small dark flapping silhouette that crosses the image, the classic distractor
//! for the tracker. It is modelled directly in image space (the tracker only ever sees
//! its image); `depth_m` decides whether it passes in front of or behind the drone. A path may
//! zigzag (birds do not fly straight), and a blurred pass is an insect close to the lens: a
//! large, soft, fast dark blob.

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
    /// Defocus blur, pixels (0: sharp; an insect near the lens is a soft disc).
    pub blur_px: f64,
    /// Grey level before exposure.
    pub radiance: f32,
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
    /// Sideways zigzag about the straight path: amplitude, pixels, and frequency, Hz.
    #[serde(default)]
    pub zigzag_px: f64,
    #[serde(default = "default_zigzag_hz")]
    pub zigzag_hz: f64,
    /// Defocus blur, pixels (0: a sharp bird; tens of pixels: an insect near the lens).
    #[serde(default)]
    pub blur_px: f64,
}

fn default_zigzag_hz() -> f64 {
    0.8
}

impl BirdPass {
    /// The bird at time `t_s`, or `None` when it is well outside a `width`×`height` image.
    pub fn state(&self, t_s: f64, width: u32, height: u32) -> Option<BirdState> {
        let dt = t_s - self.t_ref_s;
        let tau = std::f64::consts::TAU;
        let (vx, vy) = self.velocity;
        let speed = vx.hypot(vy).max(1e-9);
        // Sideways unit vector, and the zigzag's offset and rate along it.
        let (nx, ny) = (-vy / speed, vx / speed);
        let w = tau * self.zigzag_hz;
        let off = self.zigzag_px * (w * dt).sin();
        let off_rate = self.zigzag_px * w * (w * dt).cos();
        let (u, v) = (
            self.at.0 + vx * dt + nx * off,
            self.at.1 + vy * dt + ny * off,
        );
        let m = self.span_px + 2.0 * self.blur_px;
        if u < -m || v < -m || u > width as f64 + m || v > height as f64 + m {
            return None;
        }
        Some(BirdState {
            u,
            v,
            heading: (vy + ny * off_rate).atan2(vx + nx * off_rate),
            span_px: self.span_px,
            flap_phase: tau * self.flap_hz * t_s,
            depth_m: self.depth_m,
            blur_px: self.blur_px,
            radiance: self.radiance,
        })
    }
}

/// Opacity of each of the five nested layers a blurred pass is painted with.
pub const BLUR_LAYER_ALPHA: f32 = 0.12;

impl BirdState {
    /// The shapes to paint and the opacity of each set: the sharp silhouette at full
    /// opacity, or for a blurred pass five nested soft discs (an out-of-focus blob is
    /// translucent at its rim and denser in its middle).
    pub fn layers(&self) -> Vec<(Vec<Shape>, f32)> {
        if self.blur_px <= 0.0 {
            return vec![(self.silhouette(), 1.0)];
        }
        let c = Vector2::new(self.u, self.v);
        let fwd = Vector2::new(self.heading.cos(), self.heading.sin());
        let side = Vector2::new(-fwd.y, fwd.x);
        [1.0, 0.75, 0.5, 0.25, 0.0]
            .iter()
            .map(|k| {
                let a = 0.5 * self.span_px + k * self.blur_px;
                let b = 0.3 * self.span_px + k * self.blur_px;
                let e = fwd * fwd.transpose() * a * a + side * side.transpose() * b * b;
                (vec![Shape::ellipse(c, e)], BLUR_LAYER_ALPHA)
            })
            .collect()
    }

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
