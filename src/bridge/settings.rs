//! `[bridge]` settings.

use serde::{Deserialize, Serialize};

use crate::config::Check;
use crate::error::Result;
use crate::geo::autopilot::NedConvention;

/// `[bridge]`: what `groundcam run` uses when the command line does not say.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BridgeSettings {
    /// Model file used when `--model` is not given ("" = none: `--model` is required).
    pub model: String,
    /// Camera used when neither `--camera` nor `--video` is given: an index ("0"), a device
    /// ("/dev/video0") or a stream URL ("rtsp://..."); "" = none.
    pub camera: String,
    /// How the autopilot turns latitude/longitude into its EKF's local NED: "ardupilot",
    /// "px4" or "exact" (WGS84 tangent plane). Positions are sent in that convention so they
    /// agree with the EKF's own GNSS fusion.
    pub ned_convention: NedConvention,
    /// Seconds between status lines (0 = none).
    pub status_interval_s: f64,
}

impl Default for BridgeSettings {
    fn default() -> Self {
        BridgeSettings {
            model: String::new(),
            camera: String::new(),
            ned_convention: NedConvention::ArduPilot,
            status_interval_s: 1.0,
        }
    }
}

impl BridgeSettings {
    pub(crate) fn validate(&self, c: &Check) -> Result<()> {
        c.range(
            "bridge.status_interval_s",
            self.status_interval_s,
            0.0,
            3600.0,
        )
    }
}
