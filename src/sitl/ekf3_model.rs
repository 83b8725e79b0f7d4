//! A small, pure model of the parts of ArduPilot's EKF3 (4.7-dev, commit 90700977) that decide
//! what the vehicle does with VISION_POSITION_ESTIMATE: its own position estimate, driven by the
//! IMU between fixes and corrected by GPS, ExtNav and the barometer, with EKF3's gates, resets,
//! timeouts, source sets and status flags. It is what the simulated autopilot navigates on.
//!
//! State: per NED axis position, velocity and accelerometer bias (site NED, m, m/s, m/s²), one
//! 3×3 covariance per axis (EKF3's 24-state filter couples the axes through attitude; this model
//! does not). The filter runs at the *fusion horizon*, `lag` behind the newest time it was
//! advanced to, in steps of EKF3's 12 ms (`EKF_TARGET_DT`); `lag` is EKF3's `maxTimeDelay_ms`:
//! the largest of the GPS lag and `MIN(VISO_DELAY_MS, 250)` (AP_NavEKF3_core.cpp:70-83). What
//! the vehicle reports is the horizon state carried forward on the IMU to the present (EKF3's
//! output predictor, without its smoothing of corrections).
//!
//! Modelled, with the source that decides it:
//! - ExtNav intake (`writeExtNavData`, AP_NavEKF3_Measurements.cpp:1071-1120, fed through
//!   GCS_Common.cpp:4046-4049 and AP_VisualOdom_MAV.cpp:33-34): `posErr = cbrt(c0²+c6²+c11²)`
//!   when covariance[0] is finite (else 0), floored at VISO_POS_M_NSE, one scalar for N and E;
//!   the whole sample dropped if x, y or z is NaN; samples closer than 20 ms dropped; sample time
//!   = jitter-corrected arrival (JitterCorrection.cpp: least-delay offset, 500 ms max lag) −
//!   VISO_DELAY_MS − 6 ms; a yaw stored only when roll, pitch, yaw and angErr are finite; a NaN
//!   reaching `constrain_float` gives the range midpoint and an internal error (AP_Math.cpp:297).
//! - `reset_counter` (AP_VisualOdom_Backend.cpp:83-91, Measurements.cpp:1089-1094): a changed
//!   counter (a first non-zero one too) flags the sample; at the horizon, on ExtNav in
//!   AID_ABSOLUTE, the position is reset to it without any gate (`ResetPositionNE`,
//!   AP_NavEKF3_PosVelFusion.cpp:634-641); on another source the flag is lost.
//! - Source sets (AP_NavEKF_Source.cpp): a change of the horizontal position source arms a reset
//!   to the first sample of the new source at the horizon (PosVelFusion.cpp:546-551, GPS :614-628,
//!   ExtNav :634-641); `useVelXYSource` with EK3_SRC_OPTIONS bit 0 (:169-186). GPS velocity is
//!   fused only in the GPS-position branch (PosVelFusion.cpp:559-562): after a switch to ExtNav
//!   bit 0 changes nothing at this commit.
//! - The innovation gate EK3_POS_I_GATE, shared by GPS and ExtNav: `maxPosInnov2 =
//!   max(gate/100, 1)² (varInnovN + varInnovE)`, pass when the test ratio is below 1; EK3_GLITCH_RAD
//!   ≤ 0 clips instead; a passing sample with `P_NN + P_EE > GLITCH_RAD²`, or any sample after a
//!   timeout, resets the position to the source and sets its variance to (GLITCH_RAD/2)²
//!   (PosVelFusion.cpp:812-857).
//! - Timeouts (AP_NavEKF3_Control.cpp:317-400, constants AP_NavEKF3.h:479-481): 7 s without a
//!   passing position (10 s with velocity aiding) → `posTimeout`; 15 s without any aiding →
//!   AID_NONE ("stopped aiding"), left for AID_ABSOLUTE with a reset when ExtNav or GPS data
//!   comes back (Control.cpp:470-501). `horiz_pos_abs = !posTimeout && AID_ABSOLUTE`
//!   (Control.cpp:767, :780); Copter's `ekf_check` (ArduCopter/ekf_check.cpp:30-90, 10 Hz,
//!   10 failing iterations) then raises the EKF failsafe about 1 s later.
//! - The GPS-glitch flag (Control.cpp:790; VehicleStatus.cpp:241-317): `!gpsAccuracyGood &&
//!   AID_ABSOLUTE && posxy source == GPS`, `gpsAccuracyGood` (filtered, peak-held speed accuracy
//!   failing above 1.5 m/s and passing below 1.0, innovations failing for 1 s or passing for
//!   10 s) updated only on a GPS report with a 3D fix, so it freezes when the fix is lost.
//! - Yaw: a stored ExtNav yaw is fused only when the active yaw source is 6 = ExtNav
//!   (AP_NavEKF3_MagFusion.cpp:368-377); the model records whether it was and the heading error
//!   the sample carried (what the EKF would have been pulled to), not a heading state.
//!
//! Not modelled: the height innovation timeout, ExtNav velocity (VISION_SPEED_ESTIMATE), the
//! output observer's smoothing, lane switching, the GSF yaw estimator.

use std::collections::VecDeque;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// EKF3's prediction step, µs (`EKF_TARGET_DT`, AP_NavEKF3_core.h).
pub const STEP_US: u64 = 12_000;
/// The vehicle's reported estimate is recorded on this grid, µs.
pub const TRACK_US: u64 = 100_000;
/// Barometer samples reach the EKF at most every `sensorIntervalMin_ms` = 50 ms
/// (AP_NavEKF3.h:500, AP_NavEKF3_Measurements.cpp:781), µs.
const BARO_US: u64 = 50_000;

pub use super::ekf3_params::{Ekf3Params, SourceSet};

/// Source codes of `EK3_SRCn_*` (AP_NavEKF_Source.h:29-46).
pub mod source {
    pub const NONE: u8 = 0;
    pub const BARO: u8 = 1;
    pub const GPS: u8 = 3;
    pub const EXTNAV: u8 = 6;
}

/// A GPS report the EKF reads (`readGpsData`): position and velocity, site NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GpsFix {
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
    /// Reported accuracies: horizontal and vertical position (m), speed (m/s).
    pub h_acc_m: f64,
    pub v_acc_m: f64,
    pub speed_acc_mps: f64,
}

/// What the receiver gives at one of its update times.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GpsReading {
    /// Nothing arrives (no receiver, or a silent one).
    Silent,
    /// A report without a 3D fix: "Waiting for 3D fix", nothing is evaluated
    /// (Measurements.cpp:569-574).
    NoFix,
    Fix(GpsFix),
}

/// The sensors the model reads, as functions of time (the same answer whenever asked).
pub trait Ekf3Inputs {
    /// The accelerometer's kinematic acceleration over the step ending at `t_us` (NED m/s²,
    /// gravity removed, errors included).
    fn accel(&mut self, t_us: u64) -> Vector3<f64>;
    /// The receiver's report measured at `t_us`.
    fn gps(&mut self, t_us: u64) -> GpsReading;
    /// The barometer's height at `t_us`, as NED down, m.
    fn baro_down(&mut self, t_us: u64) -> f64;
}

/// A VISION_POSITION_ESTIMATE as the vehicle received it, its position already in site NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExtNavInput {
    /// Receipt, vehicle µs.
    pub arrival_us: u64,
    /// The message's `usec` (the sender's clock).
    pub usec: u64,
    /// Position, site NED m (NaN components as sent).
    pub position: Vector3<f64>,
    pub attitude_rad: [f32; 3],
    pub covariance: [f32; 21],
    pub reset_counter: u8,
    /// Sent yaw minus the true yaw at the sample time, rad (what fusing it would do).
    pub yaw_error_rad: f64,
}

/// Why the position was reset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ResetCause {
    /// A changed `reset_counter` on ExtNav.
    ResetCounter,
    /// A switch of the horizontal position source, to ExtNav or to GPS.
    SourceToExtNav,
    SourceToGps,
    /// The first sample accepted after `posTimeout`, or with variance above GLITCH_RAD².
    Timeout,
    /// Leaving AID_NONE.
    AidingResumed,
}

/// One position reset: when (horizon µs), why, and how far it moved the estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PositionReset {
    pub t_us: u64,
    pub cause: ResetCause,
    pub moved_m: f64,
}

/// What happened inside the model, for scoring.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Ekf3Log {
    /// ExtNav samples taken in, fused (passed the gate), rejected by the gate.
    pub extnav_received: u64,
    pub extnav_fused: u64,
    /// Horizon µs of every ExtNav sample the position gate rejected.
    pub extnav_rejected_us: Vec<u64>,
    /// Dropped at intake: a NaN position component; closer than 20 ms to the previous one.
    pub extnav_dropped_nan: u64,
    pub extnav_dropped_fast: u64,
    /// GPS position samples the gate rejected.
    pub gps_rejected: u64,
    pub resets: Vec<PositionReset>,
    /// Horizon µs at which `posTimeout` was raised, and at which Copter's EKF failsafe fired.
    pub pos_timeouts_us: Vec<u64>,
    pub failsafes_us: Vec<u64>,
    /// Horizon µs at which aiding stopped (AID_NONE).
    pub aiding_stopped_us: Vec<u64>,
    /// Yaw samples stored; fused (yaw source ExtNav); largest |error| of a fused one, rad.
    pub yaw_stored: u64,
    pub yaw_fused: u64,
    pub yaw_fused_max_error_rad: f64,
    /// `constrain_float` given a NaN (INTERNAL_ERROR constraining_nan: arming blocked).
    pub internal_errors: u64,
    /// The reported estimate every [`TRACK_US`]: (µs, position, velocity), site NED.
    pub track: Vec<(u64, Vector3<f64>, Vector3<f64>)>,
}

/// EKF_STATUS_REPORT's view of the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ekf3Status {
    pub horiz_pos_abs: bool,
    pub horiz_vel: bool,
    pub const_pos_mode: bool,
    pub gps_glitching: bool,
    /// sqrt of the position and velocity test ratios (what EKF_STATUS_REPORT carries).
    pub pos_variance: f64,
    pub vel_variance: f64,
    pub failsafe: bool,
}

#[derive(Debug, Clone, Copy)]
struct ExtNavSample {
    t_us: u64,
    position: Vector3<f64>,
    pos_err: f64,
    pos_reset: bool,
    yaw_stored: bool,
    yaw_error_rad: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Aiding {
    None,
    Absolute,
}

/// The EKF3 model.
#[derive(Debug, Clone)]
pub struct Ekf3Model {
    p: Ekf3Params,
    lag_us: u64,
    /// Fusion horizon, µs (a multiple of [`STEP_US`]).
    t_h: u64,
    /// Position, velocity and accelerometer bias per axis (N, E, D), and covariances.
    x: [Vector3<f64>; 3],
    cov: [Matrix3<f64>; 3],
    active_set: u8,
    posxy_last: u8,
    posxy_source_reset: bool,
    aiding: Aiding,
    pos_timeout: bool,
    /// Where AID_NONE holds the position (lastKnownPositionNE).
    last_known: Vector3<f64>,
    last_pos_pass_us: u64,
    last_vel_pass_us: u64,
    pos_test_ratio: f64,
    vel_test_ratio: f64,
    // GPS
    next_gps_us: u64,
    last_gps_received_us: Option<u64>,
    latest_gps: Option<GpsFix>,
    gps_spd_acc_pass: bool,
    gps_innov_pass: bool,
    s_acc_1: f64,
    s_acc_2: f64,
    last_gps_check_us: Option<u64>,
    gps_innov_pass_us: u64,
    gps_innov_fail_us: u64,
    gps_accuracy_good: bool,
    next_baro_us: u64,
    // ExtNav intake
    jitter_offset: Option<i64>,
    jitter_min: i64,
    jitter_count: u32,
    visodom_counter: u8,
    visodom_reset_ms: u64,
    ekf_reset_ms: u64,
    last_extnav_us: Option<u64>,
    extnav: VecDeque<ExtNavSample>,
    last_extnav_meas_us: Option<u64>,
    // ekf_check
    next_check_us: u64,
    fail_count: u32,
    failsafe: bool,
    log: Ekf3Log,
}

fn wrap_pi(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    a - t * ((a + std::f64::consts::PI) / t).floor()
}

/// ArduPilot's `constrain_float`: a NaN gives the midpoint (and an internal error).
fn constrain(v: f64, lo: f64, hi: f64, internal_errors: &mut u64) -> f64 {
    if v.is_nan() {
        *internal_errors += 1;
        return 0.5 * (lo + hi);
    }
    v.clamp(lo, hi)
}

impl Ekf3Model {
    /// A filter aligned at `t0_us` on GPS at `position`/`velocity` (site NED), on source set 1.
    pub fn new(p: Ekf3Params, t0_us: u64, position: Vector3<f64>, velocity: Vector3<f64>) -> Self {
        let t_h = (t0_us / STEP_US) * STEP_US;
        let gps_period = (1e6 / p.gps_rate_hz) as u64;
        let lag_us = p.lag_us();
        let cov0 = Matrix3::from_diagonal(&Vector3::new(0.25, 0.09, 0.01));
        Ekf3Model {
            posxy_last: p.set(1).posxy,
            lag_us,
            t_h,
            x: [0, 1, 2].map(|k| Vector3::new(position[k], velocity[k], 0.0)),
            cov: [cov0; 3],
            active_set: 1,
            posxy_source_reset: false,
            aiding: Aiding::Absolute,
            pos_timeout: false,
            last_known: position,
            last_pos_pass_us: t_h,
            last_vel_pass_us: t_h,
            pos_test_ratio: 0.0,
            vel_test_ratio: 0.0,
            next_gps_us: t_h.div_ceil(gps_period) * gps_period,
            last_gps_received_us: None,
            latest_gps: None,
            gps_spd_acc_pass: true,
            gps_innov_pass: true,
            s_acc_1: 0.0,
            s_acc_2: 0.0,
            last_gps_check_us: None,
            gps_innov_pass_us: t_h,
            gps_innov_fail_us: t_h,
            gps_accuracy_good: true,
            next_baro_us: t_h.div_ceil(BARO_US) * BARO_US,
            jitter_offset: None,
            jitter_min: i64::MAX,
            jitter_count: 0,
            visodom_counter: 0,
            visodom_reset_ms: 0,
            ekf_reset_ms: 0,
            last_extnav_us: None,
            extnav: VecDeque::new(),
            last_extnav_meas_us: None,
            next_check_us: (t_h + lag_us).div_ceil(TRACK_US) * TRACK_US,
            fail_count: 0,
            failsafe: false,
            log: Ekf3Log::default(),
            p,
        }
    }

    pub fn params(&self) -> &Ekf3Params {
        &self.p
    }

    /// The active source set (1..=3).
    pub fn source_set(&self) -> u8 {
        self.active_set
    }

    /// The active horizontal position source.
    pub fn posxy_source(&self) -> u8 {
        self.p.set(self.active_set).posxy
    }

    /// MAV_CMD_SET_EKF_SOURCE_SET: immediate and unconditional (AP_NavEKF_Source.cpp:152-166).
    pub fn set_source_set(&mut self, set: u8) {
        if (1..=3).contains(&set) {
            self.active_set = set;
        }
    }

    pub fn log(&self) -> &Ekf3Log {
        &self.log
    }

    /// The fusion horizon, µs.
    pub fn horizon_us(&self) -> u64 {
        self.t_h
    }

    pub fn status(&self) -> Ekf3Status {
        let abs = self.aiding == Aiding::Absolute;
        Ekf3Status {
            horiz_pos_abs: abs && !self.pos_timeout,
            horiz_vel: abs && !self.pos_timeout,
            const_pos_mode: !abs,
            gps_glitching: !self.gps_accuracy_good && abs && self.posxy_source() == source::GPS,
            pos_variance: self.pos_test_ratio.sqrt(),
            vel_variance: self.vel_test_ratio.sqrt(),
            failsafe: self.failsafe,
        }
    }

    /// Take in a VISION_POSITION_ESTIMATE (`writeExtNavData` and what feeds it).
    pub fn on_extnav(&mut self, m: &ExtNavInput) {
        let c = |i: usize| m.covariance[i] as f64;
        let ie = &mut self.log.internal_errors;
        // GCS_Common.cpp:4046-4049: only when covariance[0] is finite, else both stay 0.
        let (pos_raw, ang_raw) = if c(0).is_nan() {
            (0.0, 0.0)
        } else {
            (
                (c(0).powi(2) + c(6).powi(2) + c(11).powi(2)).cbrt(),
                (c(15).powi(2) + c(18).powi(2) + c(20).powi(2)).cbrt(),
            )
        };
        // AP_VisualOdom_MAV.cpp:33-34.
        let pos_err = constrain(pos_raw, self.p.viso_pos_m_nse, 100.0, ie);
        let ang_err = constrain(ang_raw, self.p.viso_yaw_m_nse, 1.5, ie);
        // AP_VisualOdom_Backend.cpp:83-91: the counter starts at 0.
        if m.reset_counter != self.visodom_counter {
            self.visodom_counter = m.reset_counter;
            self.visodom_reset_ms = m.arrival_us / 1000;
        }
        self.log.extnav_received += 1;
        // JitterCorrection.cpp:50-89.
        let diff = m.arrival_us as i64 - m.usec as i64;
        let off = match self.jitter_offset {
            Some(o) if diff >= o => o,
            _ => diff,
        };
        let mut estimate = m.usec as i64 + off;
        let mut off = off;
        if estimate + 500_000 < m.arrival_us as i64 {
            estimate = m.arrival_us as i64 - 500_000;
            off = estimate - m.usec as i64;
        }
        if self.jitter_count == 0 {
            self.jitter_min = diff;
        }
        self.jitter_count += 1;
        self.jitter_min = self.jitter_min.min(diff);
        if self.jitter_count == 100 {
            off = self.jitter_min;
            self.jitter_count = 0;
        }
        self.jitter_offset = Some(off);
        // Measurements.cpp:1075: x, y and z must all be finite.
        if !m.position.iter().all(|v| v.is_finite()) {
            self.log.extnav_dropped_nan += 1;
            return;
        }
        // Measurements.cpp:1081: 20 ms minimum spacing, before the reset bookkeeping.
        let local_us = estimate.max(0) as u64;
        if self.last_extnav_us.is_some_and(|l| local_us < l + 20_000) {
            self.log.extnav_dropped_fast += 1;
            return;
        }
        self.last_extnav_us = Some(local_us);
        let pos_reset = self.visodom_reset_ms != self.ekf_reset_ms;
        self.ekf_reset_ms = self.visodom_reset_ms;
        // Measurements.cpp:1100-1105: minus the delay and half a filter step, not before the
        // oldest IMU sample.
        let delay = (self.p.viso_delay_ms.max(0.0) * 1000.0) as u64 + STEP_US / 2;
        let t_us = local_us.saturating_sub(delay).max(self.t_h);
        let attitude_finite = m.attitude_rad.iter().all(|a| a.is_finite());
        let yaw_stored = attitude_finite && !ang_err.is_nan();
        self.log.yaw_stored += yaw_stored as u64;
        self.extnav.push_back(ExtNavSample {
            t_us,
            position: m.position,
            pos_err,
            pos_reset,
            yaw_stored,
            yaw_error_rad: wrap_pi(m.yaw_error_rad),
        });
    }

    /// Run the filter until its horizon is `now_us − lag`, reading `inputs`.
    pub fn advance(&mut self, now_us: u64, inputs: &mut dyn Ekf3Inputs) {
        let target = now_us.saturating_sub(self.lag_us);
        while self.t_h + STEP_US <= target {
            self.t_h += STEP_US;
            self.step(inputs);
        }
    }

    /// The estimate the vehicle reports at `now_us` (≥ the horizon): the horizon state carried
    /// forward on the IMU. (position, velocity), site NED.
    pub fn output(&self, now_us: u64, inputs: &mut dyn Ekf3Inputs) -> (Vector3<f64>, Vector3<f64>) {
        let mut p = Vector3::from_fn(|k, _| self.x[k][0]);
        let mut v = Vector3::from_fn(|k, _| self.x[k][1]);
        let b = Vector3::from_fn(|k, _| self.x[k][2]);
        let mut t = self.t_h;
        while t < now_us {
            let dt_us = STEP_US.min(now_us - t);
            t += dt_us;
            let dt = dt_us as f64 * 1e-6;
            let a = inputs.accel(t.div_ceil(STEP_US) * STEP_US) - b;
            p += v * dt + a * (0.5 * dt * dt);
            v += a * dt;
        }
        (p, v)
    }

    fn position(&self) -> Vector3<f64> {
        Vector3::from_fn(|k, _| self.x[k][0])
    }

    fn predict(&mut self, a_meas: Vector3<f64>) {
        let dt = STEP_US as f64 * 1e-6;
        let f = Matrix3::new(1.0, dt, -0.5 * dt * dt, 0.0, 1.0, -dt, 0.0, 0.0, 1.0);
        let q = Matrix3::from_diagonal(&Vector3::new(
            0.0,
            (self.p.ek3_acc_p_nse * dt).powi(2),
            (self.p.ek3_abias_p_nse * dt).powi(2),
        ));
        for k in 0..3 {
            let x = self.x[k];
            let a = a_meas[k] - x[2];
            self.x[k] = Vector3::new(x[0] + x[1] * dt + 0.5 * a * dt * dt, x[1] + a * dt, x[2]);
            self.cov[k] = f * self.cov[k] * f.transpose() + q;
        }
    }

    /// Scalar update of axis `k`, state element `i` (0 position, 1 velocity).
    fn update(&mut self, k: usize, i: usize, z: f64, r: f64) {
        let p = self.cov[k];
        let s = p[(i, i)] + r;
        let gain = p.column(i) / s;
        let innov = z - self.x[k][i];
        self.x[k] += gain * innov;
        self.cov[k] = p - gain * p.row(i);
    }

    fn reset_ne(&mut self, pos: &Vector3<f64>, cause: ResetCause) {
        let before = self.position();
        for k in 0..2 {
            self.x[k][0] = pos[k];
        }
        self.log.resets.push(PositionReset {
            t_us: self.t_h,
            cause,
            moved_m: (pos.xy() - before.xy()).norm(),
        });
    }

    fn reset_d(&mut self, down: f64) {
        self.x[2][0] = down;
    }

    fn step(&mut self, inputs: &mut dyn Ekf3Inputs) {
        let t = self.t_h;
        self.predict(inputs.accel(t));
        self.control_modes(t);
        // GPS reports measured up to the horizon (readGpsData; calcGpsGoodForFlight on each).
        let mut gps = None;
        let gps_period = (1e6 / self.p.gps_rate_hz) as u64;
        while self.next_gps_us <= t {
            match inputs.gps(self.next_gps_us) {
                GpsReading::Fix(f) => {
                    self.last_gps_received_us = Some(t);
                    self.latest_gps = Some(f);
                    self.gps_good_for_flight(t, f.speed_acc_mps);
                    gps = Some(f);
                }
                GpsReading::NoFix | GpsReading::Silent => {}
            }
            self.next_gps_us += gps_period;
        }
        let mut baro = None;
        while self.next_baro_us <= t {
            baro = Some(inputs.baro_down(self.next_baro_us));
            self.next_baro_us += BARO_US;
        }
        // storedExtNav.recall: the newest sample at or before the horizon; older ones go.
        let mut ext = None;
        while self.extnav.front().is_some_and(|s| s.t_us <= t) {
            ext = self.extnav.pop_front();
        }
        if let Some(e) = ext {
            self.last_extnav_meas_us = Some(e.t_us);
        }
        self.select_fusion(t, gps, ext);
        self.fuse_height(t, baro, gps, ext);
        if t + self.lag_us >= self.next_check_us {
            let now = self.next_check_us;
            self.next_check_us += TRACK_US;
            let (p, v) = self.output(now, inputs);
            self.log.track.push((now, p, v));
            self.ekf_check(t);
        }
    }
}

#[path = "ekf3_fusion.rs"]
mod fusion;

#[cfg(test)]
#[path = "ekf3_model_tests.rs"]
mod tests;
