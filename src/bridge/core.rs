//! The bridge's per-frame decision, pure: the primary track's observation of one frame and
//! the vehicle view in, at most one VISION_POSITION_ESTIMATE out.
//!
//! [`super::run::run_bridge`] calls it from its I/O loop; the offline SITL driver
//! ([`crate::sitl::offline`]) calls it on simulated time. Both therefore send exactly what
//! this decides: observation → [`Estimator`] (regressor, smoother, EKF frame) →
//! [`VisionSender`] (GNSS state, staleness, rate cap, reset_counter).

use nalgebra::Vector3;
use serde::Serialize;

use super::estimator::Estimator;
use crate::config::Settings;
use crate::link::apm::MavMessage;
use crate::link::vision_sender::SenderCounters;
use crate::link::{PositionSample, VehicleView, VisionSender};
use crate::regress::{Attitude, Observation};
use crate::tracking::TrackObservation;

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

/// The per-frame state of the bridge.
pub struct BridgeCore {
    estimator: Estimator,
    sender: VisionSender,
    last_tracked_us: Option<i64>,
    current_track: Option<u64>,
}

impl BridgeCore {
    /// A bridge deciding with `settings` and estimating with `estimator`.
    pub fn new(settings: &Settings, estimator: Estimator) -> BridgeCore {
        BridgeCore {
            estimator,
            sender: VisionSender::new(settings.sender.clone()),
            last_tracked_us: None,
            current_track: None,
        }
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
        let Some(o) = obs else {
            let lost = self
                .last_tracked_us
                .is_some_and(|t| frame_t_us - t > TRACK_LOST_AFTER_US);
            if lost && self.current_track.take().is_some() {
                self.estimator.reset();
            }
            return None;
        };
        self.last_tracked_us = Some(frame_t_us);
        self.current_track = Some(o.track);
        let observation = Observation {
            u: o.u,
            v: o.v,
            area: o.area,
            w: Some(o.w as f64),
            h: Some(o.h as f64),
            att: view
                .attitude
                .filter(|a| (a.t_us as i64 - o.t_us).abs() <= ATTITUDE_MAX_AGE_US)
                .map(|a| {
                    let (roll, pitch, yaw) = a.at(o.t_us);
                    Attitude { roll, pitch, yaw }
                }),
        };
        let est = self
            .estimator
            .process(o.t_us, o.track, &observation, view.origin);
        let (ned, sigma) = est.ekf?;
        let raw = est.raw_ekf.unwrap_or(ned);
        let sample = PositionSample {
            capture_t_us: o.t_us.max(0) as u64,
            ned_m: to_array(ned),
            sigma_m: to_array(sigma),
            track_id: o.track,
        };
        let message = self.sender.decide_message(now_us, &sample, view).ok()?;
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
}

fn to_array(v: Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}
