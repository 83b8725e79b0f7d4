//! Settings: raw TOML → typed, validated [`Settings`].
//!
//! `config/default.toml` is the documented source of every default and is embedded in the
//! binary; a user file passed with `--config` may set any subset of keys. Unknown keys and
//! invalid values are errors that name the file and the dotted key.
//!
//! Each stage owns its settings section (`regress::RegressionSettings`, ...); this module
//! composes them and owns the loading and the checking helpers.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::bridge::BridgeSettings;
use crate::camera::CameraSettings;
use crate::check::{parse_toml, Check};
use crate::error::{Error, Result};
use crate::integrity::IntegritySettings;
use crate::link::settings::{GnssSettings, LinkSettings, SenderSettings};
use crate::link::{GeoPoint, SessionConfig};
use crate::regress::settings::{RegressionSettings, TrainingSettings};
use crate::smooth::SmootherSettings;
use crate::telemetry::labels::LabelSettings;
use crate::tracking::TrackingSettings;
use crate::vision::VisionSettings;

/// The embedded default configuration (the same text as `config/default.toml`).
pub const DEFAULT_TOML: &str = include_str!("../config/default.toml");

/// All settings of groundcam, validated.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Settings {
    /// The ground camera's image geometry.
    pub camera: CameraSettings,
    /// How `train` and `eval` split and validate data.
    pub training: TrainingSettings,
    /// Regressor hyper-parameters.
    pub regression: RegressionSettings,
    /// Training labels from telemetry logs.
    pub labels: LabelSettings,
    /// The 3D smoother between regressor and sender.
    pub smoother: SmootherSettings,
    /// Defaults of `groundcam run`.
    pub bridge: BridgeSettings,
    /// The MAVLink connection to the autopilot.
    pub link: LinkSettings,
    /// When GNSS counts as degraded.
    pub gnss: GnssSettings,
    /// VISION_POSITION_ESTIMATE policy and EKF source switching.
    pub sender: SenderSettings,
    /// Drone detection.
    pub vision: VisionSettings,
    /// 2D tracking.
    pub tracking: TrackingSettings,
    /// The integrity gate between the regressor and the sender.
    pub integrity: IntegritySettings,
}

impl Settings {
    /// Load settings: the embedded defaults, overridden by `path` when given.
    pub fn load(path: Option<&Path>) -> Result<Settings> {
        match path {
            None => Settings::from_toml_str(DEFAULT_TOML, "<embedded config/default.toml>"),
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|e| Error::io(p, "read", e))?;
                Settings::from_toml_str(&text, &p.display().to_string())
            }
        }
    }

    /// Parse and validate TOML text; `origin` names the file in error messages.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Settings> {
        let settings: Settings = parse_toml(text, origin)?;
        settings.validate(origin)?;
        Ok(settings)
    }

    /// Check every value's range and consistency.
    pub fn validate(&self, origin: &str) -> Result<()> {
        let c = Check::new(origin);
        self.camera.validate(&c)?;
        self.training.validate(&c)?;
        self.regression.validate(&c)?;
        self.labels.validate(&c)?;
        self.smoother.validate(&c)?;
        self.bridge.validate(&c)?;
        self.link.validate(&c)?;
        self.gnss.validate(&c)?;
        self.sender.validate(&c)?;
        self.vision.validate(&c, &self.camera)?;
        self.tracking.validate(&c)?;
        self.integrity.validate(&c)
    }
}

// The link's session is built from three sections of the settings; the conversion lives
// here, where the sections are composed, so that `link` does not depend on `config`.
impl SessionConfig {
    /// From the validated settings; `site_origin` from the model, if it has one.
    pub fn from_settings(s: &Settings, site_origin: Option<GeoPoint>) -> SessionConfig {
        SessionConfig {
            link: s.link.clone(),
            gnss: s.gnss.clone(),
            sender: s.sender.clone(),
            site_origin,
            tick: std::time::Duration::from_millis(SESSION_TICK_MS),
        }
    }
}

/// How often the link session's time-driven work runs (GNSS silence, retries, heartbeat), ms.
const SESSION_TICK_MS: u64 = 50;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_toml_documents_exactly_the_defaults() {
        let parsed = Settings::from_toml_str(DEFAULT_TOML, "default.toml").unwrap();
        assert_eq!(parsed, Settings::default());
    }

    #[test]
    fn partial_file_keeps_other_defaults() {
        let s = Settings::from_toml_str("[camera]\nwidth = 1920\n", "x.toml").unwrap();
        assert_eq!(s.camera.width, 1920);
        assert_eq!(s.camera.height, 1080);
    }

    #[test]
    fn unknown_key_names_file_and_key() {
        let e = Settings::from_toml_str("[camera]\nwidht = 1920\n", "site.toml").unwrap_err();
        let msg = e.to_string();
        assert!(msg.starts_with("site.toml: key `camera"), "{msg}");
        assert!(msg.contains("widht"), "{msg}");
        assert!(!msg.contains('\n'), "{msg}");
        assert_eq!(e.exit_code(), 2);
    }

    #[test]
    fn wrong_type_names_key_and_line() {
        let e = Settings::from_toml_str("[camera]\n\nheight = \"tall\"\n", "s.toml").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("key `camera.height`"), "{msg}");
        assert!(msg.contains("line 3"), "{msg}");
    }

    #[test]
    fn out_of_range_value_names_key() {
        let e = Settings::from_toml_str("[camera]\nwidth = 3\n", "s.toml").unwrap_err();
        assert!(e.to_string().contains("key `camera.width`"), "{e}");
    }
}
