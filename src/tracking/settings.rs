//! `[tracking]` settings: the 2D tracker's regularity rules. Every key is documented with its
//! unit in `config/default.toml`.

use serde::{Deserialize, Serialize};

use crate::check::Check;
use crate::error::Result;

/// Settings of the tracker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackingSettings {
    /// Hits that confirm a new track.
    pub confirm_hits: u32,
    /// Consecutive misses after which a confirmed track is dropped.
    pub max_misses: u32,
    /// Consecutive misses after which an unconfirmed track is dropped.
    pub tentative_max_misses: u32,
    /// Gate: squared Mahalanobis distance of a detection from the prediction.
    pub gate_chi2: f64,
    /// The gate is never smaller than this radius, pixels.
    pub min_gate_px: f64,
    /// Process noise: white acceleration on the image plane, 1 σ: the larger of
    /// `accel_sigma_px_s2` (pixels/s²) and `accel_sigma_sizes_s2` × the track's size (a
    /// multirotor's image acceleration scales with its image size; sizes/s²).
    pub accel_sigma_px_s2: f64,
    pub accel_sigma_sizes_s2: f64,
    /// Measurement noise of a blob centroid, pixels (1 σ).
    pub meas_sigma_px: f64,
    /// Velocity uncertainty of a new track, pixels/s (1 σ).
    pub init_speed_sigma_px_s: f64,
    /// A detection continues a track only if its area is within this factor of the
    /// track's smoothed area (either way).
    pub area_ratio_max: f64,
    /// Weight of a new area in the track's smoothed area (0..1).
    pub area_smoothing: f64,
    /// Hits a confirmed track needs before it may become the primary (UAV) track.
    pub primary_min_hits: u32,
    /// Largest mean frame-to-frame |ln(area ratio)| of a primary candidate: wing-beating
    /// birds flicker, a drone's area changes slowly.
    pub primary_max_area_jitter: f64,
    /// A primary candidate must have moved at least this far from where it started, pixels
    /// (ghosts and swaying foliage stay put).
    pub primary_min_travel_px: f64,
    /// A confirmed track re-acquired after at least this many missed frames is on probation:
    /// its next `probation_hits` measurements must agree with its previous velocity and area
    /// before they are reported.
    pub probation_after_misses: u32,
    pub probation_hits: u32,
    /// Most tracks kept at once.
    pub max_tracks: usize,
}

impl Default for TrackingSettings {
    fn default() -> Self {
        TrackingSettings {
            confirm_hits: 3,
            max_misses: 25,
            tentative_max_misses: 2,
            gate_chi2: 16.0,
            min_gate_px: 4.0,
            accel_sigma_px_s2: 100.0,
            accel_sigma_sizes_s2: 3.0,
            meas_sigma_px: 0.7,
            init_speed_sigma_px_s: 400.0,
            area_ratio_max: 1.6,
            area_smoothing: 0.3,
            primary_min_hits: 10,
            primary_max_area_jitter: 0.12,
            primary_min_travel_px: 5.0,
            probation_after_misses: 3,
            probation_hits: 3,
            max_tracks: 32,
        }
    }
}

impl TrackingSettings {
    /// Check ranges.
    pub fn validate(&self, c: &Check) -> Result<()> {
        c.at_least_one("tracking.confirm_hits", self.confirm_hits as usize)?;
        c.at_least_one("tracking.max_misses", self.max_misses as usize)?;
        c.positive("tracking.gate_chi2", self.gate_chi2)?;
        c.range("tracking.min_gate_px", self.min_gate_px, 0.0, 1e4)?;
        c.positive("tracking.accel_sigma_px_s2", self.accel_sigma_px_s2)?;
        c.range(
            "tracking.accel_sigma_sizes_s2",
            self.accel_sigma_sizes_s2,
            0.0,
            1e4,
        )?;
        c.at_least_one(
            "tracking.probation_after_misses",
            self.probation_after_misses as usize,
        )?;
        c.at_least_one("tracking.probation_hits", self.probation_hits as usize)?;
        c.positive("tracking.meas_sigma_px", self.meas_sigma_px)?;
        c.positive("tracking.init_speed_sigma_px_s", self.init_speed_sigma_px_s)?;
        if !self.area_ratio_max.is_finite() || self.area_ratio_max <= 1.0 {
            return Err(c.fail(
                "tracking.area_ratio_max",
                format!("{} must be greater than 1", self.area_ratio_max),
            ));
        }
        c.range("tracking.area_smoothing", self.area_smoothing, 0.0, 1.0)?;
        c.at_least_one("tracking.primary_min_hits", self.primary_min_hits as usize)?;
        c.positive(
            "tracking.primary_max_area_jitter",
            self.primary_max_area_jitter,
        )?;
        c.range(
            "tracking.primary_min_travel_px",
            self.primary_min_travel_px,
            0.0,
            1e5,
        )?;
        c.at_least_one("tracking.max_tracks", self.max_tracks)?;
        if self.primary_min_hits < self.confirm_hits {
            return Err(c.fail(
                "tracking.primary_min_hits",
                format!(
                    "{} is below tracking.confirm_hits ({})",
                    self.primary_min_hits, self.confirm_hits
                ),
            ));
        }
        Ok(())
    }
}
