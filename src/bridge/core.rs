//! The bridge's per-frame decision, pure: the primary track's observation of one frame and
//! the vehicle view in, at most one VISION_POSITION_ESTIMATE out, and where the drone should
//! be in the next frame.
//!
//! [`super::run::run_bridge`] calls it from its I/O loop; the offline SITL driver
//! ([`crate::sitl::offline`]) calls it on simulated time. Both therefore send exactly what
//! this decides: observation → regressor → [`IntegrityGate`] (can this be the drone?) →
//! smoother → EKF frame → [`VisionSender`] (GNSS state, staleness, rate cap). A refused
//! estimate sends nothing and moves nothing.

use nalgebra::Vector3;
use serde::Serialize;

use super::estimator::Estimator;
use crate::config::Settings;
use crate::geo::LocalNed;
use crate::integrity::image_prior::image_prior;
use crate::integrity::{
    self, GateContext, IntegrityGate, Reference, ReferenceKind, Refusal, RefusalCounts, Verdict,
};
use crate::link::apm::MavMessage;
use crate::link::operator::OperatorEvent;
use crate::link::settings::GnssSettings;
use crate::link::vision_sender::{SenderCounters, SkipReason};
use crate::link::{GeoPoint, PositionSample, VehicleView, VisionSender};
use crate::regress::{Attitude, Observation};
use crate::tracking::{ImagePrior, TrackObservation};

/// Oldest ATTITUDE (receipt time vs the frame's capture time, µs) the regressor is given. At
/// the usual 10–50 Hz the latest sample is at most tens of ms old; one older than this means
/// the stream has stopped, and a stale heading would put the silhouette's size factor on the
/// wrong view — without attitude the model falls back to its NED-view range cues.
const ATTITUDE_MAX_AGE_US: i64 = 500_000;

/// A track not seen for this long is lost: the next one starts the smoother afresh instead of
/// blending into the old one, µs.
const TRACK_LOST_AFTER_US: i64 = 500_000;

/// One estimate that was (or is about to be) written to the link.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SentEstimate {
    /// Frame capture time, µs (monotonic).
    pub capture_us: u64,
    /// When the write returned, µs (monotonic; 0 until written).
    pub written_us: u64,
    /// Position sent (EKF-origin NED, m) and its σ (m).
    pub ned: [f64; 3],
    pub sigma: [f64; 3],
    /// The regressor's own position before smoothing, in the same frame (m).
    pub raw_ned: [f64; 3],
    pub track: u64,
    /// Index of the frame it came from.
    pub frame: u64,
}

/// A message the bridge decided to send, with what it says.
#[derive(Debug, Clone)]
pub struct Outgoing {
    pub message: MavMessage,
    pub estimate: SentEstimate,
}

/// What became of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FrameDecision {
    /// The tracker had no measurement of the primary track.
    NoTrack,
    /// The integrity gate refused the estimate.
    Refused(Refusal),
    /// No EKF origin yet (or the model has no site origin): nothing can be expressed in the
    /// autopilot's frame.
    NoOrigin,
    /// The sender held it back (GNSS good, stale, rate cap, ...).
    Held(SkipReason),
    /// The model and the autopilot cannot belong together (its EKF origin is farther from
    /// the model's site than `integrity.max_site_distance_m`): nothing is sent.
    Incompatible,
    /// Sent.
    Sent,
}

/// The per-frame state of the bridge.
pub struct BridgeCore {
    estimator: Estimator,
    gate: IntegrityGate,
    sender: VisionSender,
    gnss: GnssSettings,
    site: Option<LocalNed>,
    last_tracked_us: Option<i64>,
    current_track: Option<u64>,
    last_frame_us: Option<i64>,
    frame_period_us: i64,
    prior: Option<ImagePrior>,
    refusing: Option<(u64, Refusal)>,
    decision: FrameDecision,
    /// The EKF origin last judged, and whether it is too far from the site.
    origin_checked: Option<(GeoPoint, bool)>,
    /// Capture time of the last frame whose estimate passed the gate and the sender's own
    /// checks (sent, or held only because GNSS is good or by the rate cap), µs.
    last_plausible_us: Option<i64>,
    /// The track of the current unbroken run of plausible estimates and the capture time of
    /// its first, µs.
    plausible_run: Option<(u64, i64)>,
    /// Whether the last plausible estimate was close enough to the vehicle's own for EKF3 to
    /// reset to ([`IntegrityGate::fits_reset`]).
    plausible_fits_reset: bool,
    /// Capture time of the last frame whose estimate was sent, µs.
    last_sent_us: Option<i64>,
    lost_announced: bool,
    events: Vec<OperatorEvent>,
    messages: Vec<MavMessage>,
}

/// A track's estimates must have been plausible this long, without a break, before the
/// session asks the EKF to switch to the camera, µs.
///
/// EKF3 moves its position to the first ExtNav sample after a switch to an ExtNav source set,
/// with no innovation gate (AP_NavEKF3_PosVelFusion.cpp: `posxy_source_reset` →
/// `ResetPositionNE`). A new track's first estimates come from a smoother that has just
/// restarted on one frame, whose range error at 60–110 m is several metres; by ten frames at
/// 25 fps the smoother has averaged them. Waiting costs little against EKF3's 7 s position
/// timeout, and estimates already flowing (the landing case) are older than this anyway.
const PROVEN_BEFORE_SWITCH_US: i64 = 400_000;

/// Estimates this far apart are two spells of sending (the second is announced), µs.
const SENDING_GAP_US: i64 = 2_000_000;

/// Frame period assumed before two frames have been seen, µs (25 fps).
const DEFAULT_FRAME_PERIOD_US: i64 = 40_000;

impl BridgeCore {
    /// A bridge deciding with `settings` and estimating with `estimator`.
    pub fn new(settings: &Settings, estimator: Estimator) -> BridgeCore {
        BridgeCore {
            site: estimator.site_origin().map(LocalNed::new),
            estimator,
            gate: IntegrityGate::new(&settings.integrity),
            sender: VisionSender::new(settings.sender.clone()),
            gnss: settings.gnss.clone(),
            last_tracked_us: None,
            current_track: None,
            last_frame_us: None,
            frame_period_us: DEFAULT_FRAME_PERIOD_US,
            prior: None,
            refusing: None,
            decision: FrameDecision::NoTrack,
            origin_checked: None,
            last_plausible_us: None,
            plausible_run: None,
            plausible_fits_reset: false,
            last_sent_us: None,
            lost_announced: false,
            events: Vec::new(),
            messages: Vec::new(),
        }
    }

    /// Refuse a camera whose frames (`width`×`height` px) are not the model's: its
    /// self-calibrated camera and size cues hold for the image it was trained on only.
    pub fn check_source(&self, width: u32, height: u32) -> crate::Result<()> {
        match self.estimator.image() {
            Some((w, h)) if (w, h) != (width, height) => Err(crate::Error::bad_input(
                "camera",
                format!(
                    "frames are {width}x{height} px but the model was trained on {w}x{h} px: \
                     train a model on this camera's images (or record at {w}x{h})"
                ),
            )),
            _ => Ok(()),
        }
    }

    /// Whether the autopilot's EKF origin is too far from the model's site for the two to
    /// belong together (logged once per origin).
    fn origin_too_far(&mut self, origin: Option<GeoPoint>) -> bool {
        let (Some(o), Some(site)) = (origin, self.site.as_ref()) else {
            return false;
        };
        if let Some((_, far)) = self.origin_checked.filter(|(seen, _)| *seen == o) {
            return far;
        }
        let d = site.ned(&crate::geo::Geodetic::new(
            o.lat_deg,
            o.lon_deg,
            o.alt_msl_m,
        ));
        let limit = self.gate.settings().max_site_distance_m;
        let far = d.x.hypot(d.y) > limit;
        if far {
            tracing::error!(
                "the autopilot's EKF origin ({:.6}, {:.6}) is {:.0} km from the model's site: \
                 they cannot belong together (integrity.max_site_distance_m = {limit} m); \
                 nothing is sent",
                o.lat_deg,
                o.lon_deg,
                d.x.hypot(d.y) / 1000.0
            );
        }
        self.origin_checked = Some((o, far));
        far
    }

    /// Whether a proven estimate is ready to send: one passed the integrity gate and the
    /// sender's checks (all but "GNSS is good") within the last [`TRACK_LOST_AFTER_US`] of
    /// frames, at the end of a run of such estimates of one track at least
    /// [`PROVEN_BEFORE_SWITCH_US`] long. The session switches the EKF to its vision source
    /// set only then, since EKF3 jumps to the first sample it gets after the switch.
    ///
    /// The last of them must also lie where the vehicle's own estimate allows EKF3 to reset
    /// ([`IntegrityGate::fits_reset`]).
    pub fn estimate_ready(&self) -> bool {
        if !self.plausible_fits_reset {
            return false;
        }
        match (
            self.last_plausible_us,
            self.last_frame_us,
            self.plausible_run,
        ) {
            (Some(p), Some(f), Some((_, since))) => {
                f - p <= TRACK_LOST_AFTER_US && p.saturating_sub(since) >= PROVEN_BEFORE_SWITCH_US
            }
            _ => false,
        }
    }

    /// Note that the estimate of `track` captured at `t_us` is plausible, and whether EKF3
    /// may reset to it (`fits_reset`).
    fn note_plausible(&mut self, track: u64, t_us: i64, fits_reset: bool) {
        self.plausible_fits_reset = fits_reset;
        let continues = matches!(self.plausible_run, Some((tr, _)) if tr == track)
            && self
                .last_plausible_us
                .is_some_and(|l| t_us.saturating_sub(l) <= TRACK_LOST_AFTER_US);
        if !continues {
            self.plausible_run = Some((track, t_us));
        }
        self.last_plausible_us = Some(t_us);
    }

    /// Changes the pilot must know about since the last call (vision active, drone lost and
    /// back, estimates refused), as pure data: the caller sends them at the link edge.
    pub fn take_events(&mut self) -> Vec<OperatorEvent> {
        std::mem::take(&mut self.events)
    }

    /// Messages to send besides the frame's estimate (the "track lost" ODOMETRY).
    pub fn take_messages(&mut self) -> Vec<MavMessage> {
        std::mem::take(&mut self.messages)
    }

    /// What became of the last frame.
    pub fn last_decision(&self) -> FrameDecision {
        self.decision
    }

    /// Estimates refused by the integrity gate so far, by reason.
    pub fn refusals(&self) -> RefusalCounts {
        self.gate.counts()
    }

    /// Where the drone should be in the next frame (for the tracker and the background).
    pub fn image_prior(&self) -> Option<ImagePrior> {
        self.prior
    }

    /// The track whose estimates are being produced, if any.
    pub fn current_track(&self) -> Option<u64> {
        self.current_track
    }

    /// What the sender decided so far.
    pub fn sender_counters(&self) -> SenderCounters {
        self.sender.counters()
    }

    /// Decide about the frame captured at `frame_t_us` (µs, the bridge's monotonic clock)
    /// whose primary track gave `obs`, at `now_us` with the vehicle as `view` says.
    pub fn on_frame(
        &mut self,
        now_us: u64,
        frame_t_us: i64,
        obs: Option<&TrackObservation>,
        view: &VehicleView,
    ) -> Option<Outgoing> {
        if let Some(last) = self.last_frame_us {
            let dt = frame_t_us - last;
            if dt > 0 {
                self.frame_period_us = dt;
            }
        }
        self.last_frame_us = Some(frame_t_us);
        self.estimator
            .set_autopilot(view.target.map(|t| t.autopilot));
        let ctx = match &self.site {
            Some(site) => integrity::context(view, site, self.gate.settings(), &self.gnss),
            None => GateContext::default(),
        };
        self.decision = FrameDecision::NoTrack;
        if self.origin_too_far(view.origin) {
            self.decision = FrameDecision::Incompatible;
            self.prior = None;
            return None;
        }
        let out = obs.and_then(|o| self.decide(now_us, o, view, &ctx));
        if obs.is_none() {
            let lost = self
                .last_tracked_us
                .is_some_and(|t| frame_t_us - t > TRACK_LOST_AFTER_US);
            if lost && self.current_track.take().is_some() {
                self.estimator.reset();
                let was_sending = self
                    .last_sent_us
                    .is_some_and(|s| frame_t_us - s <= SENDING_GAP_US);
                if was_sending {
                    self.events.push(OperatorEvent::DroneLost);
                    self.lost_announced = true;
                }
                self.messages.extend(self.sender.track_lost_message(now_us));
            }
        }
        let next_us = frame_t_us + self.frame_period_us;
        let att = attitude_at(view, next_us);
        self.prior = self.gate.expected(next_us, &ctx).and_then(|p| {
            image_prior(
                self.estimator.model(),
                next_us,
                &p,
                self.gate.settings().gate_sigmas,
                att.as_ref(),
            )
        });
        out
    }

    fn decide(
        &mut self,
        now_us: u64,
        o: &TrackObservation,
        view: &VehicleView,
        ctx: &GateContext,
    ) -> Option<Outgoing> {
        self.last_tracked_us = Some(o.t_us);
        self.current_track = Some(o.track);
        let observation = Observation {
            u: o.u,
            v: o.v,
            area: o.area,
            w: Some(o.w as f64),
            h: Some(o.h as f64),
            att: attitude_at(view, o.t_us),
        };
        let est = integrity::widen_for_unseen(
            self.estimator.model(),
            &self.estimator.predict(&observation),
            o.unseen_share,
        );
        let input = integrity::input(
            self.estimator.model(),
            o.t_us,
            o.track,
            &observation,
            &est,
            o.unseen_share,
        );
        let sigma_scale = match self.gate.check(&input, ctx) {
            Verdict::Refuse(r) => {
                self.note_refusal(o.track, r);
                self.decision = FrameDecision::Refused(r);
                return None;
            }
            Verdict::Accept { sigma_scale } => sigma_scale,
        };
        self.note_accepted(o.track);
        let sm = self.estimator.smooth(o.t_us, o.track, &est);
        let max_speed = self.gate.settings().max_speed_mps;
        self.gate.commit(
            o.track,
            Reference {
                t_us: o.t_us,
                position: sm.ned,
                velocity: sm.velocity,
                sigma_m: sm.sigma,
                velocity_sigma_mps: sm.velocity_sigma.map(|v| v.min(max_speed)),
                kind: ReferenceKind::Track(o.track),
            },
        );
        self.decision = FrameDecision::NoOrigin;
        // The smoother averages frames as if their errors were independent; the range error
        // of a blob's size is not (a view factor or a segmentation bias lasts seconds), so the
        // σ sent is never below the single frame's calibrated σ.
        let sent_sigma = sm.sigma.zip_map(&est.sigma, f64::max);
        let (ned, sigma) = self.estimator.to_ekf(&sm.ned, &sent_sigma, view.origin)?;
        let raw = self
            .estimator
            .to_ekf(&est.ned, &est.sigma, view.origin)
            .map_or(ned, |r| r.0);
        let sample = PositionSample {
            capture_t_us: o.t_us.max(0) as u64,
            ned_m: to_array(ned),
            sigma_m: to_array(sigma.component_mul(&sigma_scale)),
            track_id: o.track,
        };
        let fits_reset = self.gate.fits_reset(o.t_us, &sm.ned, ctx);
        let message = match self.sender.decide_message(now_us, &sample, view) {
            Ok(m) => m,
            Err(r) => {
                if matches!(r, SkipReason::GnssNotDegraded | SkipReason::RateLimited) {
                    self.note_plausible(o.track, o.t_us, fits_reset);
                }
                self.decision = FrameDecision::Held(r);
                return None;
            }
        };
        self.note_plausible(o.track, o.t_us, fits_reset);
        if self
            .last_sent_us
            .is_none_or(|s| o.t_us - s > SENDING_GAP_US)
        {
            self.events.push(OperatorEvent::VisionActive);
        }
        if std::mem::take(&mut self.lost_announced) {
            self.events.push(OperatorEvent::DroneBack);
        }
        self.last_sent_us = Some(o.t_us);
        self.decision = FrameDecision::Sent;
        Some(Outgoing {
            message,
            estimate: SentEstimate {
                capture_us: sample.capture_t_us,
                written_us: 0,
                ned: sample.ned_m,
                sigma: sample.sigma_m,
                raw_ned: to_array(raw),
                track: o.track,
                frame: o.frame,
            },
        })
    }

    /// Log when a track's estimates start being refused, or for another reason.
    fn note_refusal(&mut self, track: u64, r: Refusal) {
        if self.refusing != Some((track, r)) {
            if r != Refusal::Proving {
                self.events.push(OperatorEvent::Refused(refusal_text(r)));
            }
            tracing::warn!(
                "integrity: refusing estimates of track {track} ({}); refused so far: {}",
                refusal_text(r),
                self.gate.counts().summary()
            );
            self.refusing = Some((track, r));
        }
    }

    fn note_accepted(&mut self, track: u64) {
        if self.refusing.take().is_some() || self.gate.trusted_track() != Some(track) {
            tracing::info!("integrity: estimates of track {track} accepted");
        }
    }
}

/// What a refusal means, for the log and the pilot (at most 31 characters, to fit STATUSTEXT
/// after its prefix).
fn refusal_text(r: Refusal) -> &'static str {
    match r {
        Refusal::Volume => "outside the trained volume",
        Refusal::Shape => "blob not shaped like the drone",
        Refusal::Size => "blob size does not fit range",
        Refusal::Height => "height disagrees with vehicle",
        Refusal::Motion => "a jump the vehicle cannot fly",
        Refusal::Prior => "not where the drone can be",
        Refusal::Proving => "a new track, proving itself",
        Refusal::NoReference => "no reference for the drone",
    }
}

/// The vehicle's attitude carried to `t_us`, when its ATTITUDE stream is fresh.
fn attitude_at(view: &VehicleView, t_us: i64) -> Option<Attitude> {
    view.attitude
        .filter(|a| (a.t_us as i64 - t_us).abs() <= ATTITUDE_MAX_AGE_US)
        .map(|a| {
            let (roll, pitch, yaw) = a.at(t_us);
            Attitude { roll, pitch, yaw }
        })
}

fn to_array(v: Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::GeoOrigin;
    use crate::link::vehicle::{Stamped, VehiclePosition};
    use crate::smooth::SmootherSettings;

    fn core() -> BridgeCore {
        let s = Settings::default();
        let (m, _) = crate::bridge::estimator::tests::model();
        let est = Estimator::new(
            m,
            Some(GeoOrigin::new(47.0, 8.0, 500.0)),
            SmootherSettings::default(),
            crate::geo::autopilot::NedConvention::ArduPilot,
        )
        .with_image(1440, 1080);
        BridgeCore::new(&s, est)
    }

    fn obs(t_us: i64) -> TrackObservation {
        TrackObservation {
            t_us,
            frame: 0,
            u: 720.0,
            v: 500.0,
            area: 300.0,
            w: 20,
            h: 15,
            unseen_share: 0.0,
            track: 1,
        }
    }

    #[test]
    fn a_camera_of_another_size_than_the_model_is_refused() {
        let c = core();
        assert!(c.check_source(1440, 1080).is_ok());
        let e = c.check_source(320, 240).unwrap_err();
        assert_eq!(e.exit_code(), 2, "{e}");
        assert!(e.to_string().contains("320x240"), "{e}");
    }

    #[test]
    fn an_ekf_origin_thousands_of_km_from_the_site_stops_everything() {
        let mut c = core();
        let here = GeoPoint {
            lat_deg: 47.0,
            lon_deg: 8.0,
            alt_msl_m: 500.0,
        };
        let far = GeoPoint {
            lat_deg: -33.0,
            lon_deg: 151.0,
            alt_msl_m: 10.0,
        };
        let view = |origin: GeoPoint| VehicleView {
            origin: Some(origin),
            position: Some(Stamped {
                t_us: 0,
                value: VehiclePosition {
                    lat_deg: 47.0,
                    lon_deg: 8.0,
                    alt_msl_m: 510.0,
                    relative_alt_m: 10.0,
                    vel_ned_mps: [0.0; 3],
                },
            }),
            ..Default::default()
        };
        c.on_frame(0, 0, Some(&obs(0)), &view(far));
        assert_eq!(c.last_decision(), FrameDecision::Incompatible);
        // Counter-check: the same frame with the EKF origin at the site is judged on.
        c.on_frame(40_000, 40_000, Some(&obs(40_000)), &view(here));
        assert_ne!(c.last_decision(), FrameDecision::Incompatible);
    }

    #[test]
    fn a_refusal_is_told_once_as_an_operator_event() {
        let mut c = core();
        let view = VehicleView::default();
        c.on_frame(0, 0, Some(&obs(0)), &view);
        let FrameDecision::Refused(r) = c.last_decision() else {
            panic!("{:?}", c.last_decision())
        };
        assert_eq!(
            c.take_events(),
            vec![OperatorEvent::Refused(refusal_text(r))]
        );
        // The same refusal of the same track again: nothing new to tell.
        c.on_frame(40_000, 40_000, Some(&obs(40_000)), &view);
        assert_eq!(c.last_decision(), FrameDecision::Refused(r));
        assert!(c.take_events().is_empty());
        assert!(!c.estimate_ready(), "nothing plausible to send");
        for r in [
            Refusal::Volume,
            Refusal::Shape,
            Refusal::Size,
            Refusal::Height,
            Refusal::Motion,
            Refusal::Prior,
            Refusal::NoReference,
        ] {
            let text = OperatorEvent::Refused(refusal_text(r)).text();
            assert!(
                text.len() <= 50 && text.ends_with(refusal_text(r)),
                "{text}"
            );
        }
    }

    /// A vehicle whose last good fix puts it at site NED `p` (site origin 47°, 8°, 500 m),
    /// GNSS still good, position stamped `t_us`.
    fn view_at(p: &nalgebra::Vector3<f64>, t_us: i64) -> VehicleView {
        let site = crate::geo::LocalNed::new(GeoOrigin::new(47.0, 8.0, 500.0));
        let g = site.geodetic(p);
        let fix = Stamped {
            t_us: t_us as u64,
            value: VehiclePosition {
                lat_deg: g.lat_deg,
                lon_deg: g.lon_deg,
                alt_msl_m: g.alt_m,
                relative_alt_m: -p.z,
                vel_ned_mps: [0.0; 3],
            },
        };
        VehicleView {
            origin: Some(GeoPoint {
                lat_deg: 47.0,
                lon_deg: 8.0,
                alt_msl_m: 500.0,
            }),
            gnss: crate::link::GnssState::Good,
            position: Some(fix),
            last_good_position: Some(fix),
            ..Default::default()
        }
    }

    #[test]
    fn the_ekf_is_switched_only_once_a_track_has_proved_itself() {
        use crate::synth::{synthesise, Noise, SynthSpec};
        let mut c = core();
        let (t, _) = synthesise(&SynthSpec::paper(40, 11, Noise::None));
        let (o, p) = (t.observations()[0], t.labels()[0]);
        let still = |t_us: i64, track: u64| TrackObservation {
            t_us,
            frame: (t_us / 40_000) as u64,
            u: o.u,
            v: o.v,
            area: o.area,
            w: o.w.unwrap_or(20.0) as i32,
            h: o.h.unwrap_or(15.0) as i32,
            unseen_share: 0.0,
            track,
        };
        // When each track's estimates first counted as plausible and when the switch was
        // first allowed, µs.
        let mut first_plausible: [Option<i64>; 2] = [None; 2];
        let mut first_ready: [Option<i64>; 2] = [None; 2];
        for k in 0..60 {
            let t_us = k * 40_000;
            let track = if k < 30 { 1 } else { 2 };
            let i = (track - 1) as usize;
            c.on_frame(
                t_us as u64,
                t_us,
                Some(&still(t_us, track)),
                &view_at(&p, t_us),
            );
            let plausible = matches!(
                c.last_decision(),
                FrameDecision::Sent | FrameDecision::Held(SkipReason::GnssNotDegraded)
            );
            if plausible && first_plausible[i].is_none() {
                first_plausible[i] = Some(t_us);
            }
            if c.estimate_ready() && first_ready[i].is_none() && first_plausible[i].is_some() {
                first_ready[i] = Some(t_us);
            }
        }
        for i in 0..2 {
            let (Some(a), Some(b)) = (first_plausible[i], first_ready[i]) else {
                panic!(
                    "track {}: plausible {first_plausible:?}, ready {first_ready:?}",
                    i + 1
                );
            };
            // 0.4 s of proof, to the frame. Counter-check: the old rule (any plausible
            // estimate within 0.5 s) allowed the switch at the first plausible estimate, and
            // for the second track at once, the first track's estimates being still fresh.
            assert!(
                (400_000..440_000).contains(&(b - a)),
                "track {}: first plausible at {a} µs, switch allowed at {b} µs",
                i + 1
            );
        }
    }
}
