//! The pure heart of the bridge: one tracked blob → a position in the autopilot's frame.
//!
//! Observation → regressor (site NED + σ) → smoother (site NED) → site → EKF-origin NED in the
//! autopilot's own convention (DESIGN.md §5: positions must be relative to the EKF origin, not
//! to the model's site origin) with the covariance carried through the same Jacobian.

use std::sync::Arc;

use nalgebra::{Matrix3, Vector3};

use crate::geo::autopilot::{EkfFrame, NedConvention, SiteToEkf};
use crate::geo::GeoOrigin;
use crate::link::GeoPoint;
use crate::regress::{Estimate, Model, Observation};
use crate::smooth::{Smoothed, Smoother, SmootherSettings};
use crate::vision::site_background::SiteBackground;

/// One estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BridgeEstimate {
    /// Capture time of the frame, µs.
    pub t_us: i64,
    /// Track the blob belongs to.
    pub track: u64,
    /// Regressor output, site NED metres, before smoothing.
    pub raw_site_ned: Vector3<f64>,
    /// Smoothed position, site NED metres, and its per-axis σ.
    pub site_ned: Vector3<f64>,
    pub site_sigma: Vector3<f64>,
    /// The same in the autopilot's EKF-origin NED, when the EKF origin is known.
    pub ekf: Option<(Vector3<f64>, Vector3<f64>)>,
    /// The unsmoothed regressor output in the EKF-origin NED (to measure the smoother).
    pub raw_ekf: Option<Vector3<f64>>,
    /// The smoother's gate rejected this measurement (the output is its prediction).
    pub rejected: bool,
}

/// Model + smoother + frame conversion.
pub struct Estimator {
    model: Model,
    smoother: Smoother,
    site_origin: Option<GeoOrigin>,
    convention: NedConvention,
    follow_autopilot: bool,
    to_ekf: Option<(GeoPoint, SiteToEkf)>,
    last_track: Option<u64>,
    image: Option<(u32, u32)>,
    site_background: Option<Arc<SiteBackground>>,
}

impl Estimator {
    /// An estimator for `model`, whose site frame is anchored at `site_origin` (None: the
    /// model cannot be placed on the earth, and no EKF-frame position is produced).
    pub fn new(
        model: Model,
        site_origin: Option<GeoOrigin>,
        smoother: SmootherSettings,
        convention: NedConvention,
    ) -> Self {
        Estimator {
            model,
            smoother: Smoother::new(smoother),
            site_origin,
            convention,
            follow_autopilot: false,
            to_ekf: None,
            last_track: None,
            image: None,
            site_background: None,
        }
    }

    /// The site without the drone, recorded with the model's training flight: the camera
    /// side refills its reference from it where a still drone was taken in.
    pub fn with_site_background(mut self, site: Option<SiteBackground>) -> Self {
        self.site_background = site.map(Arc::new);
        self
    }

    /// The site background, for the vision pipeline.
    pub fn site_background(&self) -> Option<Arc<SiteBackground>> {
        self.site_background.clone()
    }

    /// The image size (width, height, pixels) the model was trained on: its self-calibrated
    /// camera and size cues hold for that image only.
    pub fn with_image(mut self, width: u32, height: u32) -> Self {
        self.image = Some((width, height));
        self
    }

    /// Take the NED convention from the autopilot's type (see [`Self::set_autopilot`])
    /// instead of the fixed one given to [`Self::new`] (used until the autopilot is heard).
    pub fn following_autopilot(mut self) -> Self {
        self.follow_autopilot = true;
        self
    }

    /// The target autopilot's type (HEARTBEAT `autopilot`), if known: with
    /// [`Self::following_autopilot`], positions go out in its NED convention.
    pub fn set_autopilot(&mut self, autopilot: Option<crate::link::apm::MavAutopilot>) {
        let Some(a) = autopilot.filter(|_| self.follow_autopilot) else {
            return;
        };
        let c = super::settings::NedChoice::for_autopilot(a);
        if c != self.convention {
            tracing::info!("positions go out in the {c:?} NED convention");
            self.convention = c;
            self.to_ekf = None;
        }
    }

    /// The NED convention positions are sent in.
    pub fn convention(&self) -> NedConvention {
        self.convention
    }

    /// The model's image size, when known.
    pub fn image(&self) -> Option<(u32, u32)> {
        self.image
    }

    /// Forget the smoother state (the track was lost).
    pub fn reset(&mut self) {
        self.smoother.reset();
        self.last_track = None;
    }

    fn conversion(&mut self, ekf_origin: Option<GeoPoint>) -> Option<&SiteToEkf> {
        let site = self.site_origin?;
        let ekf = ekf_origin?;
        if self.to_ekf.as_ref().is_none_or(|(o, _)| *o != ekf) {
            let frame = EkfFrame::new(
                GeoOrigin::new(ekf.lat_deg, ekf.lon_deg, ekf.alt_msl_m),
                self.convention,
            );
            self.to_ekf = Some((ekf, SiteToEkf::new(site, frame)));
        }
        self.to_ekf.as_ref().map(|(_, c)| c)
    }

    /// The model it estimates with.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The model's site origin, if it has one.
    pub fn site_origin(&self) -> Option<GeoOrigin> {
        self.site_origin
    }

    /// The regressor's estimate for `obs` (site NED, metres, and σ).
    pub fn predict(&self, obs: &Observation) -> Estimate {
        self.model.predict(obs)
    }

    /// Absorb an accepted estimate of track `track` captured at `t_us` into the smoother
    /// (which restarts on a new track).
    pub fn smooth(&mut self, t_us: i64, track: u64, est: &Estimate) -> Smoothed {
        if self.last_track.is_some_and(|t| t != track) {
            self.smoother.reset();
        }
        self.last_track = Some(track);
        self.smoother.update(t_us, est.ned, est.sigma)
    }

    /// A site NED position and its per-axis σ in the EKF-origin NED frame of `ekf_origin`
    /// (the covariance carried through the same Jacobian); `None` without either origin.
    pub fn to_ekf(
        &mut self,
        ned: &Vector3<f64>,
        sigma: &Vector3<f64>,
        ekf_origin: Option<GeoPoint>,
    ) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let c = self.conversion(ekf_origin)?;
        let j = c.jacobian(ned);
        let cov: Matrix3<f64> = j * Matrix3::from_diagonal(&sigma.map(|x| x * x)) * j.transpose();
        Some((
            c.point(ned),
            Vector3::new(cov[(0, 0)], cov[(1, 1)], cov[(2, 2)]).map(f64::sqrt),
        ))
    }

    /// Predict, smooth and convert in one step (what the bridge does with an accepted
    /// estimate), for the blob `obs` of track `track` captured at `t_us`; `ekf_origin` is the
    /// autopilot's current EKF origin (GPS_GLOBAL_ORIGIN), if known.
    pub fn process(
        &mut self,
        t_us: i64,
        track: u64,
        obs: &Observation,
        ekf_origin: Option<GeoPoint>,
    ) -> BridgeEstimate {
        let est = self.predict(obs);
        let s = self.smooth(t_us, track, &est);
        let raw_ekf = self.to_ekf(&est.ned, &est.sigma, ekf_origin).map(|r| r.0);
        let ekf = self.to_ekf(&s.ned, &s.sigma, ekf_origin);
        BridgeEstimate {
            t_us,
            track,
            raw_site_ned: est.ned,
            site_ned: s.ned,
            site_sigma: s.sigma,
            ekf,
            raw_ekf,
            rejected: s.rejected,
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::config::Settings;
    use crate::regress::{fit, RegressorKind, TrainData};
    use crate::synth::{synthesise, Noise, SynthSpec};

    /// A `best` model fitted on the paper's synthetic protocol (1440×1080), and its camera.
    pub(crate) fn model() -> (Model, crate::camera::PinholeCamera) {
        let s = Settings::default();
        let (t, cam) = synthesise(&SynthSpec::paper(1500, 2, Noise::Pixel));
        let m = fit(
            RegressorKind::Best,
            &s.regression,
            &s.training,
            false,
            TrainData {
                obs: &t.observations(),
                labels: &t.labels(),
                times: &t.times(),
                image: Some((1440, 1080)),
            },
        )
        .unwrap();
        (m, cam)
    }

    #[test]
    fn the_ned_convention_follows_the_autopilot_heard() {
        use crate::link::apm::MavAutopilot;
        let site = GeoOrigin::new(47.0, 8.0, 500.0);
        // An EKF origin 5.5 km away: the two autopilots' spheres differ by metres there.
        let far = GeoPoint {
            lat_deg: 47.05,
            lon_deg: 8.0,
            alt_msl_m: 500.0,
        };
        let (p, s) = (
            Vector3::new(300.0, 200.0, -20.0),
            Vector3::new(1.0, 1.0, 1.0),
        );
        let mut est = Estimator::new(
            model().0,
            Some(site),
            SmootherSettings::default(),
            NedConvention::ArduPilot,
        )
        .following_autopilot();
        let (ardupilot, _) = est.to_ekf(&p, &s, Some(far)).unwrap();
        est.set_autopilot(Some(MavAutopilot::MAV_AUTOPILOT_PX4));
        assert_eq!(est.convention(), NedConvention::Px4);
        let (px4, _) = est.to_ekf(&p, &s, Some(far)).unwrap();
        assert!((ardupilot - px4).norm() > 0.5, "{ardupilot} {px4}");
        // Counter-check: a fixed convention stays whatever the autopilot.
        let mut fixed = Estimator::new(
            model().0,
            Some(site),
            SmootherSettings::default(),
            NedConvention::ArduPilot,
        );
        fixed.set_autopilot(Some(MavAutopilot::MAV_AUTOPILOT_PX4));
        assert_eq!(fixed.convention(), NedConvention::ArduPilot);
        assert_eq!(fixed.to_ekf(&p, &s, Some(far)).unwrap().0, ardupilot);
    }

    #[test]
    fn converts_to_the_ekf_origin_and_resets_on_a_new_track() {
        let (m, cam) = model();
        let site = GeoOrigin::new(47.0, 8.0, 500.0);
        let mut est = Estimator::new(
            m,
            Some(site),
            SmootherSettings::default(),
            NedConvention::ArduPilot,
        );
        let truth = Vector3::new(40.0, 60.0, -20.0);
        let fp = cam
            .sphere_footprint(&truth, crate::synth::DRONE_RADIUS_M)
            .unwrap();
        let obs = Observation {
            u: fp.u,
            v: fp.v,
            area: fp.area,
            w: None,
            h: None,
            att: None,
        };
        let out = est.process(0, 1, &obs, None);
        assert!(out.ekf.is_none());
        // EKF origin 100 m north and 10 m above the site origin.
        let ekf_origin = GeoPoint {
            lat_deg: 47.0 + 100.0 / 111_195.0,
            lon_deg: 8.0,
            alt_msl_m: 510.0,
        };
        let out = est.process(40_000, 1, &obs, Some(ekf_origin));
        let (ned, sigma) = out.ekf.unwrap();
        assert!(
            (ned - (out.site_ned + Vector3::new(-100.0, 0.0, 10.0))).norm() < 0.3,
            "{ned}"
        );
        // ArduPilot's sphere scales the axes by a few tenths of a percent.
        assert!((sigma - out.site_sigma).norm() < 5e-3 * sigma.norm());
        assert!((out.site_ned - truth).norm() < 1.0, "{}", out.site_ned);
        // A jump to another track does not get smoothed into the old one.
        let far = Vector3::new(90.0, 10.0, -12.0);
        let fp = cam
            .sphere_footprint(&far, crate::synth::DRONE_RADIUS_M)
            .unwrap();
        let obs2 = Observation {
            u: fp.u,
            v: fp.v,
            area: fp.area,
            w: None,
            h: None,
            att: None,
        };
        let out = est.process(80_000, 2, &obs2, Some(ekf_origin));
        assert!((out.site_ned - far).norm() < 1.0 && !out.rejected);
    }
}
