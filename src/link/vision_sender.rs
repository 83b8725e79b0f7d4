//! VISION_POSITION_ESTIMATE: building the message and deciding whether to send it.
//!
//! Field knowledge behind the rules (DESIGN.md §5):
//! - `usec` is the frame's capture time on our monotonic clock. ArduPilot jitter-corrects it
//!   against its own clock, so it must be monotonic and never ahead of the time of sending;
//!   it is clamped to `now` and forced strictly increasing.
//! - x, y, z are NED metres relative to the autopilot's EKF origin (the caller converts).
//! - `covariance` is the row-major upper triangle of the 6×6 pose covariance (x, y, z, roll,
//!   pitch, yaw): indices 0, 6, 11 are the position variances, 15, 18, 20 the attitude ones.
//!   ArduPilot folds 0/6/11 into one error figure; PX4 (EKF2_EV_NOISE_MD = 0) uses them per
//!   axis. Zeros or NaN make autopilots ignore or over-trust the estimate, so σ is floored at
//!   `min_sigma_m`.
//! - A ground camera measures no attitude, so roll, pitch and yaw are NaN: ArduPilot turns the
//!   Euler angles into a quaternion (`AP_VisualOdom::handle_pose_estimate`, `from_euler`),
//!   which is all NaN then, and `NavEKF3_core::writeExtNavData`
//!   (AP_NavEKF3_Measurements.cpp) stores no yaw sample when `quat.is_nan()`; PX4's
//!   mavlink_receiver builds `q` from the same angles and EKF2 (`UpdateExtVisionSample`,
//!   EKF2.cpp) uses an orientation only when it is finite and of unit norm. Echoing the
//!   vehicle's own ATTITUDE (as before) would let `EK3_SRCn_YAW = 6` fuse its own delayed yaw.
//!   The attitude variances (15, 18, 20) stay finite: ArduPilot constrains them
//!   (`constrain_float` in AP_VisualOdom_MAV.cpp), and a NaN there raises the internal error
//!   `constraining_nan` (AP_Math.cpp), which blocks arming.
//! - `reset_counter` tells the EKF the frame of reference changed: bumped only when the
//!   vehicle view's `reset_epoch` changes (reboot, new EKF origin), never on re-acquiring the
//!   drone. EKF3 resets its position to a sample whose counter changed, skipping its
//!   innovation gate (AP_NavEKF3_PosVelFusion.cpp, `SelectVelPosFusion` → `ResetPositionNE`;
//!   the change is detected in AP_VisualOdom_Backend.cpp, `get_reset_timestamp_ms`), and PX4
//!   EKF2 resets to it too (ev_control.cpp): a bump on a wrong re-acquisition would move the
//!   vehicle's estimate to it in one step. The integrity gate decides whether a new track is
//!   the drone; the counter only says the coordinates changed meaning.
//! - A stale position (older than `max_track_age_ms`) is never sent, and a capture time is
//!   never sent twice.

use super::apm::{self, MavMessage};
use super::gnss_monitor::GnssState;
use super::settings::{OutputMessage, SendMode, SenderSettings};
use super::vehicle::VehicleView;

/// One position estimate from the camera pipeline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionSample {
    /// Capture time of the frame it came from, monotonic µs (the same clock as `now_us`).
    pub capture_t_us: u64,
    /// North, east, down, metres, relative to the EKF origin.
    pub ned_m: [f64; 3],
    /// Per-axis 1-σ uncertainty of `ned_m`, metres.
    pub sigma_m: [f64; 3],
    /// Identity of the track it belongs to (reports; a change of track is not a change of
    /// the frame of reference).
    pub track_id: u64,
}

/// Why an estimate was not sent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SkipReason {
    /// `send = "degraded"`, GNSS is not degraded and the EKF is not on its vision set.
    GnssNotDegraded,
    /// Older than `max_track_age_ms`.
    Stale { age_ms: f64 },
    /// Captured no later than an estimate already sent.
    NotNewer,
    /// Over `max_rate_hz`.
    RateLimited,
    /// A position or σ is NaN or infinite (an upstream bug; never sent).
    NonFinite,
}

/// The sender's verdict on one sample.
#[derive(Debug, Clone, PartialEq)]
pub enum Decision {
    Send(apm::VISION_POSITION_ESTIMATE_DATA),
    Skip(SkipReason),
}

/// Counts of what the sender decided.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SenderCounters {
    pub sent: u64,
    pub gnss_not_degraded: u64,
    pub stale: u64,
    pub not_newer: u64,
    pub rate_limited: u64,
    pub non_finite: u64,
}

/// The 21-float upper triangle of the pose covariance: position variances `max(σ, floor)²`
/// on indices 0, 6, 11, `attitude_var` on 15, 18, 20, zeros elsewhere.
pub fn pose_covariance(sigma_m: [f64; 3], min_sigma_m: f64, attitude_var: f64) -> [f32; 21] {
    let mut c = [0f32; 21];
    for (idx, s) in [0usize, 6, 11].into_iter().zip(sigma_m) {
        let s = if s.is_finite() {
            s.max(min_sigma_m)
        } else {
            min_sigma_m
        };
        c[idx] = (s * s) as f32;
    }
    for idx in [15, 18, 20] {
        c[idx] = attitude_var as f32;
    }
    c
}

/// ODOMETRY quality (1 worst .. 100 best) from the per-axis σ: 100 − 20 × the larger
/// horizontal σ in metres (σ 0.5 m → 90, 2 m → 60), at least 1.
pub fn quality(sigma_m: [f64; 3]) -> i8 {
    let h = sigma_m[0].max(sigma_m[1]);
    (100.0 - 20.0 * h).round().clamp(1.0, 100.0) as i8
}

/// The ODOMETRY carrying what `d` says: MAV_FRAME_LOCAL_NED pose (PX4's mavlink_receiver maps
/// it to POSE_FRAME_NED), no orientation (NaN quaternion: EKF2 requires a finite unit one),
/// no velocity (NaN, and a NaN first velocity covariance = unknown), estimator VISION.
fn odometry(d: &apm::VISION_POSITION_ESTIMATE_DATA, quality: i8) -> apm::ODOMETRY_DATA {
    let mut velocity_covariance = [0f32; 21];
    velocity_covariance[0] = f32::NAN;
    apm::ODOMETRY_DATA {
        time_usec: d.usec,
        x: d.x,
        y: d.y,
        z: d.z,
        q: [f32::NAN; 4],
        vx: f32::NAN,
        vy: f32::NAN,
        vz: f32::NAN,
        rollspeed: f32::NAN,
        pitchspeed: f32::NAN,
        yawspeed: f32::NAN,
        pose_covariance: d.covariance,
        velocity_covariance,
        frame_id: apm::MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: apm::MavFrame::MAV_FRAME_BODY_FRD,
        reset_counter: d.reset_counter,
        estimator_type: apm::MavEstimatorType::MAV_ESTIMATOR_TYPE_VISION,
        quality,
    }
}

/// Roll, pitch, yaw sent: NaN, "not measured" (see the module notes).
pub const NO_ATTITUDE: (f32, f32, f32) = (f32::NAN, f32::NAN, f32::NAN);

/// Builds VISION_POSITION_ESTIMATE and applies the send policy. Pure: time comes in.
#[derive(Debug, Clone)]
pub struct VisionSender {
    cfg: SenderSettings,
    last_capture_us: Option<u64>,
    last_usec: u64,
    /// Theoretical arrival time of the rate limiter (GCRA), µs.
    tat_us: Option<u64>,
    reset_counter: u8,
    last_epoch: Option<u32>,
    counters: SenderCounters,
    /// An estimate went out since the last "track lost" ODOMETRY.
    sent_since_lost: bool,
}

impl VisionSender {
    /// A sender with the `[sender]` settings.
    pub fn new(cfg: SenderSettings) -> VisionSender {
        VisionSender {
            cfg,
            last_capture_us: None,
            last_usec: 0,
            tat_us: None,
            reset_counter: 0,
            last_epoch: None,
            counters: SenderCounters::default(),
            sent_since_lost: false,
        }
    }

    /// The `reset_counter` the next estimate carries.
    pub fn reset_counter(&self) -> u8 {
        self.reset_counter
    }

    /// Mark a discontinuity (e.g. the caller changed how it converts to the EKF frame).
    pub fn bump_reset_counter(&mut self) {
        self.reset_counter = self.reset_counter.wrapping_add(1);
    }

    /// What has been decided so far.
    pub fn counters(&self) -> SenderCounters {
        self.counters
    }

    /// Decide about `sample` at `now_us`, given the vehicle view; on `Send`, the caller writes
    /// the message (`MavMessage::VISION_POSITION_ESTIMATE`) to the link.
    pub fn decide(&mut self, now_us: u64, s: &PositionSample, view: &VehicleView) -> Decision {
        let reason = self.check(now_us, s, view);
        if let Some(r) = reason {
            let c = &mut self.counters;
            match r {
                SkipReason::GnssNotDegraded => c.gnss_not_degraded += 1,
                SkipReason::Stale { .. } => c.stale += 1,
                SkipReason::NotNewer => c.not_newer += 1,
                SkipReason::RateLimited => c.rate_limited += 1,
                SkipReason::NonFinite => c.non_finite += 1,
            }
            return Decision::Skip(r);
        }
        if self.last_epoch.is_some_and(|e| e != view.reset_epoch) {
            self.bump_reset_counter();
        }
        self.last_epoch = Some(view.reset_epoch);
        self.last_capture_us = Some(s.capture_t_us);
        let usec = s.capture_t_us.min(now_us).max(self.last_usec + 1);
        self.last_usec = usec;
        self.counters.sent += 1;
        self.sent_since_lost = true;
        let (roll, pitch, yaw) = NO_ATTITUDE;
        Decision::Send(apm::VISION_POSITION_ESTIMATE_DATA {
            usec,
            x: s.ned_m[0] as f32,
            y: s.ned_m[1] as f32,
            z: s.ned_m[2] as f32,
            roll,
            pitch,
            yaw,
            covariance: pose_covariance(
                s.sigma_m,
                self.cfg.min_sigma_m,
                self.cfg.attitude_variance_rad2,
            ),
            reset_counter: self.reset_counter,
        })
    }

    /// Like [`decide`](Self::decide), wrapping a `Send` into the dialect's message enum.
    pub fn decide_message(
        &mut self,
        now_us: u64,
        s: &PositionSample,
        view: &VehicleView,
    ) -> Result<MavMessage, SkipReason> {
        match self.decide(now_us, s, view) {
            Decision::Send(d) => Ok(match self.cfg.message {
                OutputMessage::VisionPositionEstimate => MavMessage::VISION_POSITION_ESTIMATE(d),
                OutputMessage::Odometry => MavMessage::ODOMETRY(odometry(&d, quality(s.sigma_m))),
            }),
            Decision::Skip(r) => Err(r),
        }
    }

    /// With `message = "odometry"`, once after estimates went out and the track is lost:
    /// an ODOMETRY with quality −1 ("failed") and a NaN position (which neither EKF uses) at
    /// `now_us`.
    pub fn track_lost_message(&mut self, now_us: u64) -> Option<MavMessage> {
        if self.cfg.message != OutputMessage::Odometry || !self.sent_since_lost {
            return None;
        }
        self.sent_since_lost = false;
        let usec = now_us.max(self.last_usec + 1);
        self.last_usec = usec;
        let d = apm::VISION_POSITION_ESTIMATE_DATA {
            usec,
            x: f32::NAN,
            y: f32::NAN,
            z: f32::NAN,
            roll: f32::NAN,
            pitch: f32::NAN,
            yaw: f32::NAN,
            covariance: [f32::NAN; 21],
            reset_counter: self.reset_counter,
        };
        Some(MavMessage::ODOMETRY(odometry(&d, -1)))
    }

    fn check(&mut self, now_us: u64, s: &PositionSample, view: &VehicleView) -> Option<SkipReason> {
        if s.ned_m.iter().chain(&s.sigma_m).any(|v| !v.is_finite()) {
            return Some(SkipReason::NonFinite);
        }
        let age_us = now_us.saturating_sub(s.capture_t_us);
        if age_us as f64 > self.cfg.max_track_age_ms * 1000.0 {
            return Some(SkipReason::Stale {
                age_ms: age_us as f64 / 1000.0,
            });
        }
        if self.last_capture_us.is_some_and(|l| s.capture_t_us <= l) {
            return Some(SkipReason::NotNewer);
        }
        // Until the switch back to the GNSS set is acknowledged the EKF may still be on
        // ExtNav: stopping then would leave it with no position at all.
        if self.cfg.send == SendMode::Degraded
            && view.gnss != GnssState::Degraded
            && !view.ekf_may_use_vision
        {
            return Some(SkipReason::GnssNotDegraded);
        }
        // GCRA with a tolerance of half a period: the long-run rate never exceeds the cap,
        // while a camera's frame jitter around the cap does not drop every other frame.
        let period = (1e6 / self.cfg.max_rate_hz) as u64;
        let t = s.capture_t_us;
        if let Some(tat) = self.tat_us {
            if t + period / 2 < tat {
                return Some(SkipReason::RateLimited);
            }
        }
        self.tat_us = Some(self.tat_us.unwrap_or(t).max(t) + period);
        None
    }
}

#[cfg(test)]
mod tests {
    use super::super::vehicle::Attitude;
    use super::*;

    const MS: u64 = 1_000;

    fn degraded() -> VehicleView {
        VehicleView {
            gnss: GnssState::Degraded,
            attitude: Some(Attitude {
                t_us: 0,
                roll: 0.05,
                pitch: -0.02,
                yaw: 1.2,
                rates: [0.0; 3],
            }),
            ..Default::default()
        }
    }

    fn sample(t: u64) -> PositionSample {
        PositionSample {
            capture_t_us: t,
            ned_m: [10.0, -5.0, -20.0],
            sigma_m: [0.5, 0.7, 2.0],
            track_id: 1,
        }
    }

    fn send(
        s: &mut VisionSender,
        now: u64,
        p: &PositionSample,
        v: &VehicleView,
    ) -> apm::VISION_POSITION_ESTIMATE_DATA {
        match s.decide(now, p, v) {
            Decision::Send(d) => d,
            other => panic!("expected a send, got {other:?}"),
        }
    }

    #[test]
    fn message_fields_and_covariance() {
        let mut s = VisionSender::new(SenderSettings::default());
        let d = send(&mut s, 1_010 * MS, &sample(1_000 * MS), &degraded());
        assert_eq!(d.usec, 1_000 * MS);
        assert_eq!((d.x, d.y, d.z), (10.0, -5.0, -20.0));
        assert!(d.roll.is_nan() && d.pitch.is_nan() && d.yaw.is_nan());
        assert_eq!(d.covariance[0], 0.25);
        assert!((d.covariance[6] - 0.49).abs() < 1e-6);
        assert_eq!(d.covariance[11], 4.0);
        for i in [15, 18, 20] {
            assert_eq!(d.covariance[i], 10.0);
        }
        for (i, c) in d.covariance.iter().enumerate() {
            assert!(c.is_finite());
            if ![0, 6, 11, 15, 18, 20].contains(&i) {
                assert_eq!(*c, 0.0, "off-diagonal {i}");
            }
        }
        assert_eq!(d.reset_counter, 0);
    }

    #[test]
    fn odometry_carries_the_estimate_with_a_quality_and_minus_one_when_lost() {
        let mut s = VisionSender::new(SenderSettings {
            message: OutputMessage::Odometry,
            ..Default::default()
        });
        // Nothing sent yet: nothing to withdraw.
        assert!(s.track_lost_message(50 * MS).is_none());
        let m = s
            .decide_message(110 * MS, &sample(100 * MS), &degraded())
            .unwrap();
        let MavMessage::ODOMETRY(o) = m else {
            panic!("{m:?}")
        };
        assert_eq!(o.frame_id, apm::MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!((o.x, o.y, o.z, o.time_usec), (10.0, -5.0, -20.0, 100 * MS));
        assert_eq!(o.quality, 86, "sigma 0.7 m horizontal");
        assert!(o.q.iter().all(|q| q.is_nan()), "no orientation");
        assert_eq!(o.pose_covariance[0], 0.25);
        assert!(o.velocity_covariance[0].is_nan(), "velocity unknown");
        let lost = s.track_lost_message(300 * MS).unwrap();
        let MavMessage::ODOMETRY(l) = lost else {
            panic!()
        };
        assert_eq!(l.quality, -1);
        assert!(l.x.is_nan() && l.y.is_nan() && l.z.is_nan());
        assert!(l.time_usec > o.time_usec);
        assert!(s.track_lost_message(400 * MS).is_none(), "once per loss");
        assert_eq!(quality([5.0, 1.0, 9.0]), 1);
        assert_eq!(quality([0.0, 0.0, 9.0]), 100);
        // Counter-check: the default message is VISION_POSITION_ESTIMATE, never withdrawn.
        let mut v = VisionSender::new(SenderSettings::default());
        assert!(matches!(
            v.decide_message(110 * MS, &sample(100 * MS), &degraded()),
            Ok(MavMessage::VISION_POSITION_ESTIMATE(_))
        ));
        assert!(v.track_lost_message(300 * MS).is_none());
    }

    #[test]
    fn sigma_is_floored_never_zero() {
        let c = pose_covariance([0.0, 1e-9, f64::NAN], 0.1, 10.0);
        for i in [0, 6, 11] {
            assert!((c[i] - 0.01).abs() < 1e-7, "{i}: {}", c[i]);
        }
    }

    #[test]
    fn degraded_mode_sends_only_while_degraded() {
        let mut s = VisionSender::new(SenderSettings::default());
        let good = VehicleView {
            gnss: GnssState::Good,
            ..degraded()
        };
        let unknown = VehicleView {
            gnss: GnssState::Unknown,
            ..degraded()
        };
        assert_eq!(
            s.decide(10 * MS, &sample(10 * MS), &good),
            Decision::Skip(SkipReason::GnssNotDegraded)
        );
        assert_eq!(
            s.decide(50 * MS, &sample(50 * MS), &unknown),
            Decision::Skip(SkipReason::GnssNotDegraded)
        );
        send(&mut s, 90 * MS, &sample(90 * MS), &degraded());
        let mut always = VisionSender::new(SenderSettings {
            send: SendMode::Always,
            ..Default::default()
        });
        send(&mut always, 10 * MS, &sample(10 * MS), &good);
        assert_eq!(s.counters().gnss_not_degraded, 2);
        assert_eq!(s.counters().sent, 1);
    }

    #[test]
    fn stale_and_repeated_positions_are_never_sent() {
        let mut s = VisionSender::new(SenderSettings::default());
        let v = degraded();
        // 201 ms old: stale (max_track_age_ms = 200).
        assert!(matches!(
            s.decide(1_201 * MS, &sample(1_000 * MS), &v),
            Decision::Skip(SkipReason::Stale { .. })
        ));
        send(&mut s, 1_100 * MS, &sample(1_000 * MS), &v);
        // The same capture again, or an older one: refused.
        assert_eq!(
            s.decide(1_150 * MS, &sample(1_000 * MS), &v),
            Decision::Skip(SkipReason::NotNewer)
        );
        assert_eq!(
            s.decide(1_150 * MS, &sample(990 * MS), &v),
            Decision::Skip(SkipReason::NotNewer)
        );
        let bad = PositionSample {
            ned_m: [f64::NAN, 0.0, 0.0],
            ..sample(1_200 * MS)
        };
        assert_eq!(
            s.decide(1_200 * MS, &bad, &v),
            Decision::Skip(SkipReason::NonFinite)
        );
    }

    #[test]
    fn usec_is_monotonic_and_never_ahead_of_now() {
        let mut s = VisionSender::new(SenderSettings {
            max_rate_hz: 200.0,
            ..Default::default()
        });
        let v = degraded();
        // A capture stamp slightly in the future (clock read after the grab): clamped to now.
        let d = send(&mut s, 1_000 * MS, &sample(1_002 * MS), &v);
        assert_eq!(d.usec, 1_000 * MS);
        let d2 = send(&mut s, 1_000 * MS + 500, &sample(1_008 * MS), &v);
        assert_eq!(d2.usec, 1_000 * MS + 500);
        assert!(d2.usec > d.usec);
    }

    #[test]
    fn rate_cap_with_jitter_tolerance() {
        let mut s = VisionSender::new(SenderSettings {
            max_rate_hz: 25.0,
            ..Default::default()
        });
        let v = degraded();
        // 25 fps with ±5 ms jitter: all pass at a 25 Hz cap.
        let mut sent = 0;
        for i in 0..100u64 {
            let jitter = if i % 2 == 0 { 5 * MS } else { 0 };
            let t = 1_000 * MS + i * 40 * MS - jitter;
            if let Decision::Send(_) = s.decide(t + MS, &sample(t), &v) {
                sent += 1;
            }
        }
        assert_eq!(sent, 100);
        // 100 fps at a 25 Hz cap: a quarter pass.
        let mut s = VisionSender::new(SenderSettings {
            max_rate_hz: 25.0,
            ..Default::default()
        });
        let mut sent = 0;
        for i in 0..400u64 {
            let t = 1_000 * MS + i * 10 * MS;
            if let Decision::Send(_) = s.decide(t, &sample(t), &v) {
                sent += 1;
            }
        }
        assert!((99..=101).contains(&sent), "{sent}");
    }

    #[test]
    fn reset_counter_changes_with_the_frame_of_reference_not_the_track() {
        let mut s = VisionSender::new(SenderSettings::default());
        let mut v = degraded();
        assert_eq!(
            send(&mut s, 100 * MS, &sample(100 * MS), &v).reset_counter,
            0
        );
        // Another track (a re-acquisition) is the same frame of reference: EKF3 would reset
        // its position to this sample without its innovation gate if the counter moved.
        let other = PositionSample {
            track_id: 2,
            ..sample(300 * MS)
        };
        assert_eq!(send(&mut s, 300 * MS, &other, &v).reset_counter, 0);
        // A reboot or new EKF origin is another frame: the counter moves once.
        v.reset_epoch = 5;
        let p = PositionSample {
            track_id: 2,
            ..sample(400 * MS)
        };
        assert_eq!(send(&mut s, 400 * MS, &p, &v).reset_counter, 1);
        let p = PositionSample {
            track_id: 3,
            ..sample(500 * MS)
        };
        assert_eq!(send(&mut s, 500 * MS, &p, &v).reset_counter, 1);
        s.bump_reset_counter();
        assert_eq!(s.reset_counter(), 2);
    }

    /// ArduPilot's path from the message to a stored ExtNav yaw sample, step by step:
    /// `Quaternion::from_euler(roll, pitch, yaw)` (quaternion.cpp), then
    /// `writeExtNavData` stores a yaw only if `!quat.is_nan() && !isnan(angErr)`
    /// (AP_NavEKF3_Measurements.cpp), with angErr = cbrt(c15² + c18² + c20²) floored and
    /// capped by `constrain_float` (AP_VisualOdom_MAV.cpp), which is NaN-safe only with
    /// finite input.
    fn ardupilot_stores_yaw(d: &apm::VISION_POSITION_ESTIMATE_DATA) -> bool {
        let (r, p, y) = (d.roll / 2.0, d.pitch / 2.0, d.yaw / 2.0);
        let q = [
            r.cos() * p.cos() * y.cos() + r.sin() * p.sin() * y.sin(),
            r.sin() * p.cos() * y.cos() - r.cos() * p.sin() * y.sin(),
            r.cos() * p.sin() * y.cos() + r.sin() * p.cos() * y.sin(),
            r.cos() * p.cos() * y.sin() - r.sin() * p.sin() * y.cos(),
        ];
        let c = &d.covariance;
        let ang_err = (c[15] * c[15] + c[18] * c[18] + c[20] * c[20]).cbrt();
        !q.iter().any(|v| v.is_nan()) && !ang_err.is_nan()
    }

    /// PX4 EKF2 (`UpdateExtVisionSample`): orientation valid when finite and of unit norm.
    fn px4_uses_orientation(d: &apm::VISION_POSITION_ESTIMATE_DATA) -> bool {
        let (r, p, y) = (d.roll as f64, d.pitch as f64, d.yaw as f64);
        let q = nalgebra::UnitQuaternion::from_euler_angles(r, p, y);
        let v = q.coords;
        v.iter().all(|x| x.is_finite()) && (v.norm() - 1.0).abs() < 1e-5
    }

    #[test]
    fn the_sent_attitude_can_never_be_fused() {
        let mut s = VisionSender::new(SenderSettings::default());
        let with = degraded();
        let without = VehicleView {
            attitude: None,
            ..degraded()
        };
        for (i, v) in [with, without].iter().enumerate() {
            let t = (100 + 100 * i as u64) * MS;
            let d = send(&mut s, t, &sample(t), v);
            assert!(!ardupilot_stores_yaw(&d), "{d:?}");
            assert!(!px4_uses_orientation(&d), "{d:?}");
            // The angle variances stay finite (a NaN is an ArduPilot internal error), and the
            // position is whole: EKF3 drops a sample with any NaN position or posErr.
            for i in [0, 6, 11, 15, 18, 20] {
                assert!(d.covariance[i].is_finite() && d.covariance[i] > 0.0);
            }
            assert!(d.x.is_finite() && d.y.is_finite() && d.z.is_finite());
        }
        // Counter-check: the vehicle's own attitude echoed back, as sent before, would be
        // stored by EKF3 (and fused with EK3_SRCn_YAW = 6) and used by EKF2.
        let a = with.attitude.unwrap();
        let mut echoed = send(&mut s, 400 * MS, &sample(400 * MS), &with);
        (echoed.roll, echoed.pitch, echoed.yaw) = (a.roll, a.pitch, a.yaw);
        assert!(ardupilot_stores_yaw(&echoed));
        assert!(px4_uses_orientation(&echoed));
        // ... and so would zeros with a finite variance (the old no-ATTITUDE case).
        (echoed.roll, echoed.pitch, echoed.yaw) = (0.0, 0.0, 0.0);
        assert!(ardupilot_stores_yaw(&echoed));
    }
}
