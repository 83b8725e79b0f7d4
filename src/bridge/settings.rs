//! `[bridge]` settings.

use serde::{Deserialize, Serialize};

use crate::check::Check;
use crate::error::Result;
use crate::geo::autopilot::NedConvention;
use crate::link::apm::MavAutopilot;

/// `[bridge] ned_convention`: a fixed convention, or the one of the autopilot heard.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NedChoice {
    /// From the target's HEARTBEAT: PX4's for MAV_AUTOPILOT_PX4, ArduPilot's otherwise.
    Auto,
    Exact,
    ArduPilot,
    Px4,
}

impl NedChoice {
    /// The fixed convention, `None` for `Auto`.
    pub fn fixed(self) -> Option<NedConvention> {
        match self {
            NedChoice::Auto => None,
            NedChoice::Exact => Some(NedConvention::Exact),
            NedChoice::ArduPilot => Some(NedConvention::ArduPilot),
            NedChoice::Px4 => Some(NedConvention::Px4),
        }
    }

    /// The convention of an autopilot of type `a` (HEARTBEAT `autopilot`).
    pub fn for_autopilot(a: MavAutopilot) -> NedConvention {
        if a == MavAutopilot::MAV_AUTOPILOT_PX4 {
            NedConvention::Px4
        } else {
            NedConvention::ArduPilot
        }
    }
}

/// `[bridge]`: what `groundcam run` uses when the command line does not say.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BridgeSettings {
    /// Model file used when `--model` is not given ("" = none: `--model` is required).
    pub model: String,
    /// Camera used when neither `--camera` nor `--video` is given: an index ("0"), a device
    /// ("/dev/video0") or a stream URL ("rtsp://..."); "" = none.
    pub camera: String,
    /// How the autopilot turns latitude/longitude into its EKF's local NED: "auto" (from the
    /// autopilot type in its HEARTBEAT), "ardupilot", "px4" or "exact" (WGS84 tangent plane).
    /// Positions are sent in that convention so they agree with the EKF's own GNSS fusion.
    pub ned_convention: NedChoice,
    /// Seconds between status lines (0 = none).
    pub status_interval_s: f64,
}

impl Default for BridgeSettings {
    fn default() -> Self {
        BridgeSettings {
            model: String::new(),
            camera: String::new(),
            ned_convention: NedChoice::Auto,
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
