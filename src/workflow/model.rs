//! A model file loaded into the bridge's estimator: the regressor (site NED, metres), its
//! geodetic site origin (the estimates go out relative to the autopilot's EKF origin) and the
//! site background kept beside it (`M.background.png`).

use std::path::Path;

use crate::bridge::Estimator;
use crate::config::Settings;
use crate::error::Error;
use crate::geo::autopilot::NedConvention;
use crate::link::GeoPoint;
use crate::regress::model_file::ModelFile;
use crate::vision::site_background::{self, SiteBackground};

/// Load the model and make the estimator; refuses a model that cannot be placed on the earth.
pub fn estimator_for(path: &Path, settings: &Settings) -> crate::Result<(Estimator, ModelFile)> {
    let file = ModelFile::load(path)?;
    let Some(origin) = file.origin else {
        return Err(Error::bad_input(
            path,
            "field `origin`: the model has no geodetic site origin, so its positions cannot be \
             sent relative to the autopilot's EKF origin (train from telemetry, or with --origin)",
        ));
    };
    let est = Estimator::new(
        file.model.clone(),
        Some(origin),
        settings.smoother.clone(),
        settings
            .bridge
            .ned_convention
            .fixed()
            .unwrap_or(NedConvention::ArduPilot),
    )
    .with_image(file.image.width, file.image.height);
    let est = if settings.bridge.ned_convention.fixed().is_none() {
        est.following_autopilot()
    } else {
        est
    };
    let est = est.with_site_background(site_background_for(path, &file)?);
    Ok((est, file))
}

/// The site background kept beside the model (`M.background.png`), if there is one; one of
/// another size than the model's image is refused (it is of another camera or site).
pub fn site_background_for(
    model: &Path,
    file: &ModelFile,
) -> crate::Result<Option<SiteBackground>> {
    let path = site_background::beside_model(model);
    if !path.exists() {
        return Ok(None);
    }
    let bg = SiteBackground::load(&path)?;
    if (bg.width() as u32, bg.height() as u32) != (file.image.width, file.image.height) {
        return Err(Error::bad_input(
            &path,
            format!(
                "the site background is {}x{} but the model {} was trained on {}x{} images: \
                 it is of another camera (train again, or remove it)",
                bg.width(),
                bg.height(),
                model.display(),
                file.image.width,
                file.image.height
            ),
        ));
    }
    tracing::info!("site background: {}", path.display());
    Ok(Some(bg))
}

/// The model's site origin as the link's origin-setting wants it (altitude AMSL).
pub fn site_point(file: &ModelFile) -> Option<GeoPoint> {
    file.origin.map(|o| GeoPoint {
        lat_deg: o.lat_deg,
        lon_deg: o.lon_deg,
        alt_msl_m: o.alt_m,
    })
}
