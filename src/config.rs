//! Settings: raw TOML → typed, validated [`Settings`].
//!
//! `config/default.toml` is the documented source of every default and is embedded in the
//! binary; a user file passed with `--config` may set any subset of keys. Unknown keys and
//! invalid values are errors that name the file and the dotted key.
//!
//! Each stage owns its settings section (`regress::RegressionSettings`, ...); this module
//! composes them and owns the loading and the checking helpers.

use std::path::Path;

use serde::{Deserialize, Deserializer, Serialize};

use crate::bridge::BridgeSettings;
use crate::error::{Error, Result};
use crate::integrity::IntegritySettings;
use crate::link::settings::{GnssSettings, LinkSettings, SenderSettings};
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
    fn validate(&self, c: &Check) -> Result<()> {
        c.range("camera.width", self.width as f64, 16.0, 16384.0)?;
        c.range("camera.height", self.height as f64, 16.0, 16384.0)
    }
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
        let c = Check { origin };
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

/// Deserialize TOML `text` into `T`; an error names `origin`, the key path and the line.
pub fn parse_toml<T: serde::de::DeserializeOwned>(text: &str, origin: &str) -> Result<T> {
    let de = toml::Deserializer::new(text);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        let inner = e.into_inner();
        let line = inner
            .span()
            .map(|s| format!(" (line {})", line_of(text, s.start)))
            .unwrap_or_default();
        Error::Config {
            path: origin.to_string(),
            key: if key == "." {
                "<top level>".into()
            } else {
                key
            },
            msg: format!("{}{}", inner.message().trim(), line),
        }
    })
}

fn line_of(text: &str, byte: usize) -> usize {
    text[..byte.min(text.len())].matches('\n').count() + 1
}

/// Range and consistency checks that produce [`Error::Config`] naming the key.
pub struct Check<'a> {
    origin: &'a str,
}

impl<'a> Check<'a> {
    /// Checks whose errors name the file `origin`.
    pub fn new(origin: &'a str) -> Self {
        Check { origin }
    }

    /// An error for `key` with message `msg`.
    pub fn fail(&self, key: &str, msg: impl Into<String>) -> Error {
        Error::Config {
            path: self.origin.to_string(),
            key: key.to_string(),
            msg: msg.into(),
        }
    }

    /// `lo <= value <= hi`, finite.
    pub fn range(&self, key: &str, value: f64, lo: f64, hi: f64) -> Result<()> {
        if !value.is_finite() || value < lo || value > hi {
            return Err(self.fail(key, format!("{value} is outside [{lo}, {hi}]")));
        }
        Ok(())
    }

    /// `value > 0`, finite.
    pub fn positive(&self, key: &str, value: f64) -> Result<()> {
        if !value.is_finite() || value <= 0.0 {
            return Err(self.fail(key, format!("{value} must be a positive number")));
        }
        Ok(())
    }

    /// `value >= 1` (a count).
    pub fn at_least_one(&self, key: &str, value: usize) -> Result<()> {
        if value == 0 {
            return Err(self.fail(key, "must be at least 1"));
        }
        Ok(())
    }
}

/// A setting that is either the string `"auto"` or an explicit value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AutoOr<T> {
    /// Let the algorithm choose (documented per setting).
    Auto,
    /// An explicit value.
    Value(T),
}

impl<T: Copy> AutoOr<T> {
    /// The explicit value, or `auto()` when automatic.
    pub fn resolve(self, auto: impl FnOnce() -> T) -> T {
        match self {
            AutoOr::Auto => auto(),
            AutoOr::Value(v) => v,
        }
    }
}

impl<T: Serialize> Serialize for AutoOr<T> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match self {
            AutoOr::Auto => s.serialize_str("auto"),
            AutoOr::Value(v) => v.serialize(s),
        }
    }
}

impl<'de, T: Deserialize<'de>> Deserialize<'de> for AutoOr<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw<T> {
            Str(String),
            Val(T),
        }
        match Raw::<T>::deserialize(d) {
            Ok(Raw::Str(s)) if s == "auto" => Ok(AutoOr::Auto),
            Ok(Raw::Str(s)) => Err(serde::de::Error::custom(format!(
                "expected \"auto\" or a number, found \"{s}\""
            ))),
            Ok(Raw::Val(v)) => Ok(AutoOr::Value(v)),
            Err(_) => Err(serde::de::Error::custom("expected \"auto\" or a number")),
        }
    }
}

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

    #[test]
    fn auto_or_parses_both_forms() {
        #[derive(Deserialize)]
        struct T {
            a: AutoOr<f64>,
            b: AutoOr<f64>,
        }
        let t: T = toml::from_str("a = \"auto\"\nb = 2.5\n").unwrap();
        assert_eq!(t.a, AutoOr::Auto);
        assert_eq!(t.b, AutoOr::Value(2.5));
        assert!(toml::from_str::<T>("a = \"big\"\nb = 1.0\n").is_err());
    }
}
