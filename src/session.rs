//! The field-data session folder (DESIGN.md §4), written by `collect`, read by `train`:
//! `session.json`, `features.csv` (t = UNIX seconds on the session clock), `telemetry.tlog`
//! (every MAVLink message received, UNIX µs on the same clock), optional `video.avi`, and
//! `background.png` (the site without the drone) once the flight is long enough.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::vision::SourceInfo;

/// File names inside a session folder.
pub const SESSION_JSON: &str = "session.json";
pub const FEATURES_CSV: &str = "features.csv";
pub const TELEMETRY_TLOG: &str = "telemetry.tlog";
pub const VIDEO_AVI: &str = "video.avi";
/// The site without the drone: the median of frames sampled over the flight
/// ([`crate::vision::site_background`]), rewritten as the flight goes on.
pub const BACKGROUND_PNG: &str = "background.png";

/// session.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionInfo {
    /// Version of this file's layout.
    pub format_version: u32,
    /// groundcam version that recorded it.
    pub software: String,
    /// UNIX time the session started, seconds.
    pub started_unix_s: f64,
    /// The camera or video the frames came from.
    pub source: String,
    /// Image size, pixels.
    pub width: u32,
    pub height: u32,
    /// Frame rate of the source, Hz.
    pub fps: f64,
    /// MAVLink URL the telemetry came from.
    pub mavlink: String,
    /// Whether `video.avi` was recorded.
    pub video: bool,
    /// The settings the session ran with.
    pub config: serde_json::Value,
}

/// Paths of a session folder.
#[derive(Debug, Clone)]
pub struct SessionPaths {
    pub dir: PathBuf,
}

impl SessionPaths {
    pub fn new(dir: &Path) -> Self {
        SessionPaths {
            dir: dir.to_path_buf(),
        }
    }
    pub fn info(&self) -> PathBuf {
        self.dir.join(SESSION_JSON)
    }
    pub fn features(&self) -> PathBuf {
        self.dir.join(FEATURES_CSV)
    }
    pub fn telemetry(&self) -> PathBuf {
        self.dir.join(TELEMETRY_TLOG)
    }
    pub fn video(&self) -> PathBuf {
        self.dir.join(VIDEO_AVI)
    }
    pub fn background(&self) -> PathBuf {
        self.dir.join(BACKGROUND_PNG)
    }
}

impl SessionInfo {
    /// session.json (`format_version` 1) for the frames of `info`, recorded by this groundcam
    /// (`recorder`: the command when it is not `collect`, e.g. `"sim"`), starting at
    /// `started_unix_s` (UNIX s), with telemetry from `mavlink` and the settings `config`.
    pub fn of_source(
        recorder: Option<&str>,
        info: &SourceInfo,
        started_unix_s: f64,
        mavlink: String,
        video: bool,
        config: serde_json::Value,
    ) -> SessionInfo {
        let version = env!("CARGO_PKG_VERSION");
        SessionInfo {
            format_version: 1,
            software: match recorder {
                Some(r) => format!("groundcam {version} {r}"),
                None => format!("groundcam {version}"),
            },
            started_unix_s,
            source: info.name.clone(),
            width: info.width,
            height: info.height,
            fps: info.fps.unwrap_or(0.0),
            mavlink,
            video,
            config,
        }
    }

    /// Write (atomically: a killed process leaves the previous version or the new one).
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| Error::Runtime(format!("session.json: {e}")))?;
        let tmp = path.with_extension("json.tmp");
        std::fs::write(&tmp, text).map_err(|e| Error::io(path, "write", e))?;
        std::fs::rename(&tmp, path).map_err(|e| Error::io(path, "write", e))
    }

    /// Read.
    pub fn load(path: &Path) -> Result<SessionInfo> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, "read", e))?;
        let v: SessionInfo =
            serde_json::from_str(&text).map_err(|e| Error::bad_input(path, format!("{e}")))?;
        if v.format_version != 1 {
            return Err(Error::bad_input(
                path,
                format!(
                    "field `format_version`: {} is not supported (this groundcam reads 1)",
                    v.format_version
                ),
            ));
        }
        Ok(v)
    }
}
