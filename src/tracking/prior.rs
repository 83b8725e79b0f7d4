//! Where the drone should appear in the next frame, from what the bridge knows without it:
//! the trusted track carried forward, the vehicle's last good GNSS position or its own
//! estimate, projected through the model's camera. Image space only, so the tracker stays a
//! 2D stage.

use crate::blobs::PixelRect;

/// The drone's expected place and size in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImagePrior {
    /// Capture time it was predicted for, µs.
    pub t_us: i64,
    /// Expected centroid, pixels.
    pub u: f64,
    pub v: f64,
    /// Farthest the centroid can be from it, pixels (the reference's gate and reach).
    pub radius_px: f64,
    /// Expected ln silhouette area (ln px²) and its σ (the size model's noise with the
    /// range's uncertainty), when the model can say.
    pub ln_area: Option<(f64, f64)>,
    /// Expected span of the drone, pixels.
    pub span_px: f64,
}

/// How many σ of the expected area a blob may be off.
pub const AREA_GATE_SIGMAS: f64 = 4.0;

impl ImagePrior {
    /// Whether a blob centred at (`u`, `v`) with silhouette area `area` (px²) and largest
    /// box side `size` (px) can be the drone.
    pub fn admits(&self, u: f64, v: f64, area: f64, size: f64) -> bool {
        let near = (u - self.u).hypot(v - self.v) <= self.radius_px + 0.5 * size;
        let sized = self
            .ln_area
            .is_none_or(|(mu, sd)| area > 0.0 && (area.ln() - mu).abs() <= AREA_GATE_SIGMAS * sd);
        near && sized
    }

    /// How far (in radii) a blob is from the expected place: smaller is better.
    pub fn distance(&self, u: f64, v: f64) -> f64 {
        (u - self.u).hypot(v - self.v) / self.radius_px.max(1.0)
    }

    /// Whether the prior is sharp enough to say where the drone is, not just roughly: its
    /// radius is within a few drone spans.
    pub fn sharp(&self) -> bool {
        self.radius_px <= SHARP_SPANS * self.span_px.max(4.0)
    }

    /// The region the drone occupies if it is where expected: the radius plus a span each
    /// way, full-resolution pixels.
    pub fn region(&self) -> PixelRect {
        let m = self.radius_px + self.span_px;
        PixelRect {
            x: (self.u - m).floor() as i32,
            y: (self.v - m).floor() as i32,
            w: (2.0 * m).ceil() as i32 + 1,
            h: (2.0 * m).ceil() as i32 + 1,
        }
    }
}

/// A prior whose radius is at most this many drone spans is sharp.
const SHARP_SPANS: f64 = 3.0;

#[cfg(test)]
mod tests {
    use super::*;

    fn prior() -> ImagePrior {
        ImagePrior {
            t_us: 0,
            u: 500.0,
            v: 400.0,
            radius_px: 20.0,
            ln_area: Some((400f64.ln(), 0.1)),
            span_px: 30.0,
        }
    }

    #[test]
    fn admits_near_and_right_sized_blobs_only() {
        let p = prior();
        assert!(p.admits(510.0, 405.0, 420.0, 25.0));
        // Too far.
        assert!(!p.admits(560.0, 400.0, 400.0, 25.0));
        // Right place, a third of the area (ln 3 = 1.1 > 4 × 0.1).
        assert!(!p.admits(500.0, 400.0, 133.0, 15.0));
        assert!(p.sharp());
        let r = p.region();
        assert!(r.x <= 450 && r.x + r.w >= 550);
    }
}
