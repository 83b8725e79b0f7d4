//! Model files (DESIGN.md §4): versioned JSON holding the regressor, the features it reads,
//! the image size, the geodetic site origin of its NED frame, the fitted parameters and the
//! validation metrics it was accepted with.
//!
//! A file of another `format_version` or with a feature list this build does not know is
//! refused with a one-line error naming the file and the field.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::metrics::Metrics;
use super::{FeatureName, Model, RegressorKind};
use crate::error::{Error, Result};
use crate::geo::GeoOrigin;

/// The model-file format this build reads and writes.
pub const FORMAT_VERSION: u32 = 4;

/// Image size the model was trained on, pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ImageSize {
    pub width: u32,
    pub height: u32,
}

/// Held-out validation of the model, keyed by split name ("random", "blocked").
pub type Validation = BTreeMap<String, Metrics>;

/// The whole model file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelFile {
    pub format_version: u32,
    pub regressor: RegressorKind,
    pub features: Vec<FeatureName>,
    pub image: ImageSize,
    /// Geodetic origin of the model's site NED frame (WGS84 latitude/longitude in degrees,
    /// altitude in metres in the labels' datum: AMSL for labels from MAVLink telemetry).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub origin: Option<GeoOrigin>,
    /// Fitted parameters (point model + σ model).
    pub model: Model,
    /// Validation metrics of a fit on the training part, per split.
    pub validation: Validation,
    /// Rows the saved model was fitted on.
    pub trained_rows: usize,
    /// groundcam version that wrote the file.
    pub software: String,
}

impl ModelFile {
    /// Wrap a fitted model.
    pub fn new(
        model: Model,
        image: ImageSize,
        origin: Option<GeoOrigin>,
        validation: Validation,
        trained_rows: usize,
    ) -> Self {
        ModelFile {
            format_version: FORMAT_VERSION,
            regressor: model.regressor,
            features: model.features.clone(),
            image,
            origin,
            model,
            validation,
            trained_rows,
            software: format!("groundcam {}", env!("CARGO_PKG_VERSION")),
        }
    }

    /// Write as JSON (to a temporary file renamed into place, so a crash never leaves half a
    /// model behind).
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string(self)
            .map_err(|e| Error::Runtime(format!("serialising model: {e}")))?;
        let tmp = path.with_extension("json.tmp");
        std::fs::write(&tmp, text).map_err(|e| Error::io(path, "write", e))?;
        std::fs::rename(&tmp, path).map_err(|e| Error::io(path, "write", e))
    }

    /// Read and check a model file.
    pub fn load(path: &Path) -> Result<ModelFile> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, "read", e))?;
        Self::from_json(&text, path)
    }

    /// Parse and check model JSON; `path` names the source in errors.
    pub fn from_json(text: &str, path: &Path) -> Result<ModelFile> {
        let value: serde_json::Value = serde_json::from_str(text)
            .map_err(|e| Error::bad_input(path, format!("not a JSON model file: {e}")))?;
        let version = value.get("format_version").ok_or_else(|| {
            Error::bad_input(
                path,
                "field `format_version`: missing (not a groundcam model file?)",
            )
        })?;
        if version.as_u64() != Some(FORMAT_VERSION as u64) {
            return Err(Error::bad_input(
                path,
                format!("field `format_version`: {version} is not supported (this groundcam reads version {FORMAT_VERSION})"),
            ));
        }
        if let Some(list) = value.get("features").and_then(|f| f.as_array()) {
            for (i, f) in list.iter().enumerate() {
                if serde_json::from_value::<FeatureName>(f.clone()).is_err() {
                    return Err(Error::bad_input(
                        path,
                        format!(
                            "field `features[{i}]`: unknown feature {f} (known: u, v, area, w, h)"
                        ),
                    ));
                }
            }
        }
        let file: ModelFile = serde_path_to_error::deserialize(value).map_err(|e| {
            let field = e.path().to_string();
            Error::bad_input(path, format!("field `{field}`: {}", e.into_inner()))
        })?;
        if file.features != file.model.features {
            return Err(Error::bad_input(
                path,
                "field `features`: does not match the features the fitted model reads",
            ));
        }
        if file.regressor != file.model.regressor {
            return Err(Error::bad_input(
                path,
                "field `regressor`: does not match the fitted model",
            ));
        }
        Ok(file)
    }
}
