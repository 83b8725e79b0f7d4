//! Model files (DESIGN.md §4): versioned JSON holding the regressor, the features it reads,
//! the image size, the geodetic site origin of its NED frame, the fitted parameters and the
//! validation metrics it was accepted with.
//!
//! A file of another `format_version` or with a feature list this build does not know is
//! refused with a one-line error naming the file and the field, and so is one whose values
//! could not be used safely (a tree that loops, a degenerate camera, a negative σ, an origin
//! off the globe: [`ModelFile::check`]).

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
        file.check().map_err(|msg| Error::bad_input(path, msg))?;
        Ok(file)
    }

    /// Everything the file feeds into arithmetic (see [`super::validate`]): the image size,
    /// the site origin (latitude within ±90°, longitude within ±180°, altitude −1000..20000
    /// m, as `train --origin` takes it) and the fitted model itself.
    pub fn check(&self) -> std::result::Result<(), super::validate::Invalid> {
        let ImageSize { width, height } = self.image;
        if !(16..=16384).contains(&width) || !(16..=16384).contains(&height) {
            return Err(format!(
                "field `image`: {width}x{height} px is outside 16..16384 pixels"
            ));
        }
        if let Some(o) = &self.origin {
            if !(o.lat_deg.is_finite() && (-90.0..=90.0).contains(&o.lat_deg)) {
                return Err(format!(
                    "field `origin.lat_deg`: latitude {} is outside [-90, 90] degrees",
                    o.lat_deg
                ));
            }
            if !(o.lon_deg.is_finite() && (-180.0..=180.0).contains(&o.lon_deg)) {
                return Err(format!(
                    "field `origin.lon_deg`: longitude {} is outside [-180, 180] degrees",
                    o.lon_deg
                ));
            }
            if !(o.alt_m.is_finite() && (-1000.0..=20000.0).contains(&o.alt_m)) {
                return Err(format!(
                    "field `origin.alt_m`: altitude {} m is outside [-1000, 20000] m",
                    o.alt_m
                ));
            }
        }
        super::validate::check_model("model", &self.model, (width, height))
    }
}
