//! The drone's expected place in the image: a [`Prediction`] (site NED) projected through
//! the model's self-calibrated camera, with the size the model's area cue expects there.

use super::reference::Prediction;
use crate::regress::{Attitude, Model, PointModel};
use crate::tracking::prior::ImagePrior;

/// A multirotor's silhouette (thin arms, rotor discs) covers about a sixth of the square of
/// its span: span ≈ 2.5 √area.
const SPAN_PER_ROOT_AREA: f64 = 2.5;

/// The prior for a frame captured at `t_us` when the drone is expected at `p` (gate `gate`
/// σ), seen with attitude `att`. `None` when the model has no camera (only `best` models
/// calibrate one) or the expected position is behind it.
pub fn image_prior(
    model: &Model,
    t_us: i64,
    p: &Prediction,
    gate: f64,
    att: Option<&Attitude>,
) -> Option<ImagePrior> {
    let PointModel::Best(b) = &model.point else {
        return None;
    };
    let cam = &b.camera;
    let proj = cam.project(&p.position)?;
    let depth = proj.depth.max(0.1);
    // The admitted region's largest extent, seen at the expected depth, plus the bearing
    // noise at that range.
    let radius_m = p.radius_m(&nalgebra::Vector3::zeros(), gate).max();
    let radius_px = cam.fx() * radius_m / depth + gate * cam.fx() * b.bearing_sigma_rad;
    let range = (p.position - cam.centre).norm().max(0.1);
    let ln_area = b.expected_ln_area(&p.position, att).map(|(mu, sd)| {
        // The range is uncertain by the radius (as a σ: radius / gate); area ∝ 1/D².
        let sd_ln_range = radius_m / gate / range;
        (mu, sd.hypot(2.0 * sd_ln_range))
    });
    let span_px = ln_area.map_or(0.0, |(mu, _)| SPAN_PER_ROOT_AREA * (0.5 * mu).exp());
    Some(ImagePrior {
        t_us,
        u: proj.u,
        v: proj.v,
        radius_px,
        ln_area,
        span_px,
    })
}
