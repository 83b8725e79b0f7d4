//! `[integrity]` settings: what a multirotor can do, how well the vehicle knows its own
//! height, and how much evidence a new track needs. Every key is documented with its unit
//! in `config/default.toml`.

use serde::{Deserialize, Serialize};

use crate::check::Check;
use crate::error::Result;

/// Settings of the integrity gate between the regressor and the sender.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IntegritySettings {
    /// Fastest the vehicle flies, m/s (horizontal and vertical together).
    pub max_speed_mps: f64,
    /// Hardest the vehicle accelerates, m/s².
    pub max_accel_mps2: f64,
    /// An estimate farther than this many σ (its own and the reference's together, per axis)
    /// beyond what the vehicle can have flown is refused.
    pub gate_sigmas: f64,
    /// σ of the vehicle's own height (GLOBAL_POSITION_INT on a barometric height source)
    /// against the camera's, metres: barometer noise, drift over a flight, and the offset
    /// between the heights the model was trained on and the ones it now sees.
    pub height_sigma_m: f64,
    /// The vehicle's height is used for this long after its last report, seconds.
    pub height_max_age_s: f64,
    /// σ of the vehicle's own position estimate when it is the only reference (no good
    /// GNSS position known: a bridge restarted with GNSS lost), metres; after a good GNSS
    /// position it starts from that fix's σ and grows by `ekf_drift_mps` per second of
    /// dead reckoning, up to `ekf_sigma_m`.
    pub ekf_sigma_m: f64,
    pub ekf_drift_mps: f64,
    /// Consecutive estimates of a new track (or of one back from a gap) that must agree with
    /// the reference before any is sent.
    pub prove_frames: u32,
    /// After that, σ is inflated by `acquire_sigma_scale`, shrinking to 1 over this time of
    /// continued agreement, seconds.
    pub prove_s: f64,
    pub acquire_sigma_scale: f64,
    /// A trusted track that had no estimate accepted for this long must prove itself again,
    /// seconds.
    pub trust_timeout_s: f64,
    /// Beyond the training volume σ grows in proportion, reaching twice its value this far
    /// out; estimates farther out than this are refused, metres.
    pub volume_margin_m: f64,
    /// Largest distance between the model's site origin and the autopilot's EKF origin,
    /// metres: farther apart, the model and the vehicle cannot belong together.
    pub max_site_distance_m: f64,
}

impl Default for IntegritySettings {
    fn default() -> Self {
        IntegritySettings {
            max_speed_mps: 20.0,
            max_accel_mps2: 8.0,
            gate_sigmas: 4.0,
            height_sigma_m: 1.0,
            height_max_age_s: 1.0,
            ekf_sigma_m: 5.0,
            ekf_drift_mps: 0.5,
            prove_frames: 5,
            prove_s: 2.0,
            acquire_sigma_scale: 2.0,
            trust_timeout_s: 1.0,
            volume_margin_m: 15.0,
            max_site_distance_m: 5000.0,
        }
    }
}

impl IntegritySettings {
    pub(crate) fn validate(&self, c: &Check) -> Result<()> {
        c.range("integrity.max_speed_mps", self.max_speed_mps, 0.1, 200.0)?;
        c.range("integrity.max_accel_mps2", self.max_accel_mps2, 0.1, 100.0)?;
        c.range("integrity.gate_sigmas", self.gate_sigmas, 1.0, 100.0)?;
        c.positive("integrity.height_sigma_m", self.height_sigma_m)?;
        c.range(
            "integrity.height_max_age_s",
            self.height_max_age_s,
            0.0,
            60.0,
        )?;
        c.positive("integrity.ekf_sigma_m", self.ekf_sigma_m)?;
        c.positive("integrity.ekf_drift_mps", self.ekf_drift_mps)?;
        c.at_least_one("integrity.prove_frames", self.prove_frames as usize)?;
        c.range("integrity.prove_s", self.prove_s, 0.0, 60.0)?;
        c.range(
            "integrity.acquire_sigma_scale",
            self.acquire_sigma_scale,
            1.0,
            100.0,
        )?;
        c.range(
            "integrity.trust_timeout_s",
            self.trust_timeout_s,
            0.04,
            60.0,
        )?;
        c.positive("integrity.volume_margin_m", self.volume_margin_m)?;
        c.positive("integrity.max_site_distance_m", self.max_site_distance_m)
    }
}
