//! `[vision]` settings: how the detector finds the drone. Every key is documented with its
//! unit in `config/default.toml`.

use serde::{Deserialize, Serialize};

use super::mask::{validate_polygon, Polygon};
use crate::camera::CameraSettings;
use crate::check::Check;
use crate::error::Result;

/// Foreground detection method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DetectMethod {
    /// The paper's method: absolute difference against a background reference that is
    /// learned while the drone is masked out, thresholded per pixel.
    Absdiff,
    /// OpenCV's Gaussian-mixture background subtractor (MOG2) finds the candidates; the
    /// full-resolution measurement is the same as for `absdiff`.
    Mog2,
}

/// Which sign of difference to the background counts as an object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Polarity {
    /// Darker or brighter than the background.
    Any,
    /// Only darker than the background (a drone against the sky).
    Dark,
    /// Only brighter.
    Bright,
}

/// Settings of the detector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VisionSettings {
    pub method: DetectMethod,
    /// Candidate search runs on the image scaled by this factor: 1, 0.5, 0.25 or 0.125.
    pub processing_scale: f64,
    /// Background learning rate per frame (share of the new frame blended in).
    pub learning_rate: f64,
    /// Start-up span, frames: the reference starts as the per-pixel median of 7 frames
    /// spread over it, so the drone present at start-up is not in it once it has moved.
    /// 0 = start from the first frame alone.
    pub bootstrap_frames: u32,
    /// The full-resolution background is refreshed band by band, each row once per this
    /// many frames.
    pub full_res_update_every: u32,
    /// Candidate threshold floor at processing scale, grey levels.
    pub threshold_min: f64,
    /// Candidate threshold as a multiple of each pixel's mean absolute deviation from the
    /// background (swaying foliage raises its own threshold).
    pub threshold_k: f64,
    /// Learning rate of that per-pixel deviation, per frame.
    pub deviation_rate: f64,
    /// Full-resolution threshold floor, grey levels.
    pub refine_threshold_min: f64,
    /// Full-resolution threshold as a multiple of the local noise σ around the blob.
    pub refine_threshold_k: f64,
    /// Blobs smaller or larger than this are dropped, pixels² at full resolution.
    pub min_area: f64,
    pub max_area: f64,
    /// At most this many candidates are measured per frame (largest first).
    pub max_candidates: usize,
    /// Full-resolution pixels of above-threshold pixels closer than this are one object.
    pub merge_px: u32,
    pub polarity: Polarity,
    /// Ignore polygons, full-resolution pixels: `[[x, y], [x, y], ...]` each.
    pub ignore: Vec<Polygon>,
    /// MOG2 history, frames.
    pub mog2_history: u32,
    /// MOG2 squared Mahalanobis distance threshold.
    pub mog2_var_threshold: f64,
}

impl Default for VisionSettings {
    fn default() -> Self {
        VisionSettings {
            method: DetectMethod::Absdiff,
            processing_scale: 0.25,
            learning_rate: 0.02,
            bootstrap_frames: 18,
            full_res_update_every: 32,
            threshold_min: 7.0,
            threshold_k: 4.0,
            deviation_rate: 0.01,
            refine_threshold_min: 10.0,
            refine_threshold_k: 4.0,
            min_area: 6.0,
            max_area: 40_000.0,
            max_candidates: 24,
            merge_px: 2,
            polarity: Polarity::Any,
            ignore: Vec::new(),
            mog2_history: 500,
            mog2_var_threshold: 16.0,
        }
    }
}

impl VisionSettings {
    /// Integer downscale factor of the processing scale (1, 2, 4 or 8).
    pub fn scale_div(&self) -> i32 {
        (1.0 / self.processing_scale).round() as i32
    }

    /// Check ranges; ignore polygons are checked against the camera's image size.
    pub fn validate(&self, c: &Check, camera: &CameraSettings) -> Result<()> {
        if ![1.0, 0.5, 0.25, 0.125].contains(&self.processing_scale) {
            return Err(c.fail(
                "vision.processing_scale",
                format!(
                    "{} is not one of 1, 0.5, 0.25, 0.125",
                    self.processing_scale
                ),
            ));
        }
        c.range("vision.learning_rate", self.learning_rate, 1e-5, 1.0)?;
        c.at_least_one(
            "vision.full_res_update_every",
            self.full_res_update_every as usize,
        )?;
        c.range("vision.threshold_min", self.threshold_min, 1.0, 255.0)?;
        c.range("vision.threshold_k", self.threshold_k, 0.0, 100.0)?;
        c.range("vision.deviation_rate", self.deviation_rate, 1e-5, 1.0)?;
        c.range(
            "vision.refine_threshold_min",
            self.refine_threshold_min,
            1.0,
            255.0,
        )?;
        c.range(
            "vision.refine_threshold_k",
            self.refine_threshold_k,
            0.0,
            100.0,
        )?;
        c.range("vision.min_area", self.min_area, 0.0, 1e8)?;
        c.positive("vision.max_area", self.max_area)?;
        if self.max_area <= self.min_area {
            return Err(c.fail(
                "vision.max_area",
                format!(
                    "{} must be larger than vision.min_area ({})",
                    self.max_area, self.min_area
                ),
            ));
        }
        c.at_least_one("vision.max_candidates", self.max_candidates)?;
        c.range("vision.merge_px", self.merge_px as f64, 0.0, 32.0)?;
        c.at_least_one("vision.mog2_history", self.mog2_history as usize)?;
        c.positive("vision.mog2_var_threshold", self.mog2_var_threshold)?;
        for (i, p) in self.ignore.iter().enumerate() {
            validate_polygon(p, camera.width, camera.height)
                .map_err(|m| c.fail(&format!("vision.ignore[{i}]"), m))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use crate::config::Settings;

    #[test]
    fn invalid_ignore_polygon_names_its_key() {
        let e = Settings::from_toml_str(
            "[vision]\nignore = [[[0, 0], [10, 0], [0, 10]], [[0, 0], [5, 5]]]\n",
            "s.toml",
        )
        .unwrap_err();
        let msg = e.to_string();
        assert!(msg.starts_with("s.toml: key `vision.ignore[1]`: "), "{msg}");
        assert_eq!(e.exit_code(), 2);
        let e = Settings::from_toml_str(
            "[vision]\nignore = [[[0, 0], [2000, 0], [0, 10]]]\n",
            "s.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("outside the 1440x1080 image"), "{e}");
        let e =
            Settings::from_toml_str("[tracking]\nprimary_min_hits = 1\n", "s.toml").unwrap_err();
        assert!(
            e.to_string().contains("key `tracking.primary_min_hits`"),
            "{e}"
        );
        let e =
            Settings::from_toml_str("[vision]\nprocessing_scale = 0.3\n", "s.toml").unwrap_err();
        assert!(
            e.to_string().contains("key `vision.processing_scale`"),
            "{e}"
        );
    }
}
