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

/// Source codes of `EK3_SRCn_*` (AP_NavEKF_Source.h:29-46).
pub mod source {
    pub const NONE: u8 = 0;
    pub const BARO: u8 = 1;
    pub const GPS: u8 = 3;
    pub const EXTNAV: u8 = 6;
}

/// `[autopilot.ekf3]`: EKF3 and VisualOdom parameters as ArduPilot names them (defaults are
/// ArduPilot 4.7-dev Copter's), and the simulated sensors the model runs on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Ekf3Params {
    /// EK3_POS_I_GATE, percent σ (500 = 5 σ), shared by GPS and ExtNav (AP_NavEKF3.cpp:35).
    pub ek3_pos_i_gate: f64,
    /// EK3_VEL_I_GATE, percent σ (GPS velocity).
    pub ek3_vel_i_gate: f64,
    /// EK3_HGT_I_GATE, percent σ.
    pub ek3_hgt_i_gate: f64,
    /// EK3_GLITCH_RAD, m (≤ 0: clip innovations instead of rejecting).
    pub ek3_glitch_rad: f64,
    /// EK3_ACC_P_NSE, m/s² (velocity process noise).
    pub ek3_acc_p_nse: f64,
    /// EK3_ABIAS_P_NSE, m/s³ (accelerometer bias process noise).
    pub ek3_abias_p_nse: f64,
    /// EK3_POSNE_M_NSE, m (GPS position noise floor).
    pub ek3_posne_m_nse: f64,
    /// EK3_VELNE_M_NSE, m/s (GPS velocity noise floor).
    pub ek3_velne_m_nse: f64,
    /// EK3_VELD_M_NSE, m/s (GPS vertical velocity noise floor).
    pub ek3_veld_m_nse: f64,
    /// EK3_ALT_M_NSE, m (barometer noise).
    pub ek3_alt_m_nse: f64,
    /// EK3_SRC_OPTIONS (bit 0: fuse all sets' velocities; 0 in 4.7, 1 up to 4.6).
    pub ek3_src_options: u8,
    /// EK3_SRCn_POSXY / VELXY / POSZ / VELZ / YAW (0 none, 1 baro/compass, 3 GPS, 6 ExtNav).
    pub ek3_src1_posxy: u8,
    pub ek3_src1_velxy: u8,
    pub ek3_src1_posz: u8,
    pub ek3_src1_velz: u8,
    pub ek3_src1_yaw: u8,
    pub ek3_src2_posxy: u8,
    pub ek3_src2_velxy: u8,
    pub ek3_src2_posz: u8,
    pub ek3_src2_velz: u8,
    pub ek3_src2_yaw: u8,
    pub ek3_src3_posxy: u8,
    pub ek3_src3_velxy: u8,
    pub ek3_src3_posz: u8,
    pub ek3_src3_velz: u8,
    pub ek3_src3_yaw: u8,
    /// VISO_POS_M_NSE, m (floor of posErr, AP_VisualOdom.cpp:99).
    pub viso_pos_m_nse: f64,
    /// VISO_YAW_M_NSE, rad (floor of angErr, AP_VisualOdom.cpp:107).
    pub viso_yaw_m_nse: f64,
    /// VISO_DELAY_MS, ms (AP_VisualOdom.cpp:77-83).
    pub viso_delay_ms: f64,
    /// The GPS driver's lag, ms (u-blox: 220; it sets the fusion horizon with VISO_DELAY_MS).
    pub gps_lag_ms: f64,
    /// Simulated accelerometer: white noise per 12 ms step, σ m/s² (per axis).
    pub imu_noise_mps2: f64,
    /// Simulated accelerometer bias (with tilt error: the unmodelled horizontal acceleration),
    /// a Gauss–Markov process of this σ, m/s², and correlation time, s.
    pub imu_bias_mps2: f64,
    pub imu_bias_time_s: f64,
    /// Simulated barometer noise, σ m (Gauss–Markov, 5 s).
    pub baro_noise_m: f64,
    /// GPS receiver update rate, Hz (GPS_RATE_MS 200 → 5 Hz).
    pub gps_rate_hz: f64,
}

impl Default for Ekf3Params {
    fn default() -> Self {
        // AP_NavEKF3.cpp:23-39 (Copter), AP_NavEKF_Source.cpp:32-141, AP_VisualOdom.cpp:77-115.
        Ekf3Params {
            ek3_pos_i_gate: 500.0,
            ek3_vel_i_gate: 500.0,
            ek3_hgt_i_gate: 500.0,
            ek3_glitch_rad: 25.0,
            ek3_acc_p_nse: 0.35,
            ek3_abias_p_nse: 0.02,
            ek3_posne_m_nse: 0.5,
            ek3_velne_m_nse: 0.3,
            ek3_veld_m_nse: 0.5,
            ek3_alt_m_nse: 2.0,
            ek3_src_options: 0,
            ek3_src1_posxy: 3,
            ek3_src1_velxy: 3,
            ek3_src1_posz: 1,
            ek3_src1_velz: 3,
            ek3_src1_yaw: 1,
            ek3_src2_posxy: 0,
            ek3_src2_velxy: 0,
            ek3_src2_posz: 1,
            ek3_src2_velz: 0,
            ek3_src2_yaw: 0,
            ek3_src3_posxy: 0,
            ek3_src3_velxy: 0,
            ek3_src3_posz: 1,
            ek3_src3_velz: 0,
            ek3_src3_yaw: 0,
            viso_pos_m_nse: 0.2,
            viso_yaw_m_nse: 0.2,
            viso_delay_ms: 10.0,
            gps_lag_ms: 220.0,
            imu_noise_mps2: 0.05,
            imu_bias_mps2: 0.05,
            imu_bias_time_s: 60.0,
            baro_noise_m: 0.05,
            gps_rate_hz: 5.0,
        }
    }
}

/// One source set (`EK3_SRCn_*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SourceSet {
    pub posxy: u8,
    pub velxy: u8,
    pub posz: u8,
    pub velz: u8,
    pub yaw: u8,
}

impl Ekf3Params {
    /// Source set `n` (1..=3).
    pub fn set(&self, n: u8) -> SourceSet {
        match n {
            2 => SourceSet {
                posxy: self.ek3_src2_posxy,
                velxy: self.ek3_src2_velxy,
                posz: self.ek3_src2_posz,
                velz: self.ek3_src2_velz,
                yaw: self.ek3_src2_yaw,
            },
            3 => SourceSet {
                posxy: self.ek3_src3_posxy,
                velxy: self.ek3_src3_velxy,
                posz: self.ek3_src3_posz,
                velz: self.ek3_src3_velz,
                yaw: self.ek3_src3_yaw,
            },
            _ => SourceSet {
                posxy: self.ek3_src1_posxy,
                velxy: self.ek3_src1_velxy,
                posz: self.ek3_src1_posz,
                velz: self.ek3_src1_velz,
                yaw: self.ek3_src1_yaw,
            },
        }
    }

    /// `useVelXYSource` (AP_NavEKF_Source.cpp:169-186): the active set's, or with
    /// EK3_SRC_OPTIONS bit 0 any set's horizontal velocity source.
    pub fn use_vel_xy_source(&self, src: u8, active: u8) -> bool {
        self.set(active).velxy == src
            || (self.ek3_src_options & 1 == 1 && (1..=3).any(|n| self.set(n).velxy == src))
    }

    /// `useVelZSource` (AP_NavEKF_Source.cpp:188-205), the same rule for vertical velocity.
    pub fn use_vel_z_source(&self, src: u8, active: u8) -> bool {
        self.set(active).velz == src
            || (self.ek3_src_options & 1 == 1 && (1..=3).any(|n| self.set(n).velz == src))
    }

    /// The fusion horizon's lag behind the present, µs (AP_NavEKF3_core.cpp:70-83).
    pub fn lag_us(&self) -> u64 {
        let viso = self.viso_delay_ms.clamp(0.0, 250.0);
        let gps = self.gps_lag_ms.clamp(0.0, 250.0);
        ((viso.max(gps) * 1000.0) as u64 / STEP_US) * STEP_US
    }

    pub(crate) fn validate(&self, c: &crate::config::Check) -> crate::Result<()> {
        for (k, v, lo, hi) in [
            ("ek3_pos_i_gate", self.ek3_pos_i_gate, 100.0, 1000.0),
            ("ek3_vel_i_gate", self.ek3_vel_i_gate, 100.0, 1000.0),
            ("ek3_hgt_i_gate", self.ek3_hgt_i_gate, 100.0, 1000.0),
            ("ek3_glitch_rad", self.ek3_glitch_rad, 0.0, 100.0),
            ("ek3_acc_p_nse", self.ek3_acc_p_nse, 0.01, 1.0),
            (
                "ek3_abias_p_nse",
                self.ek3_abias_p_nse,
                0.00001,
                0.005 * 1000.0,
            ),
            ("ek3_posne_m_nse", self.ek3_posne_m_nse, 0.1, 10.0),
            ("ek3_velne_m_nse", self.ek3_velne_m_nse, 0.05, 5.0),
            ("ek3_veld_m_nse", self.ek3_veld_m_nse, 0.05, 5.0),
            ("ek3_alt_m_nse", self.ek3_alt_m_nse, 0.1, 100.0),
            ("viso_pos_m_nse", self.viso_pos_m_nse, 0.0, 100.0),
            ("viso_yaw_m_nse", self.viso_yaw_m_nse, 0.0, 1.5),
            ("viso_delay_ms", self.viso_delay_ms, 0.0, 250.0),
            ("gps_lag_ms", self.gps_lag_ms, 0.0, 250.0),
            ("imu_noise_mps2", self.imu_noise_mps2, 0.0, 10.0),
            ("imu_bias_mps2", self.imu_bias_mps2, 0.0, 10.0),
            ("imu_bias_time_s", self.imu_bias_time_s, 0.1, 1.0e5),
            ("baro_noise_m", self.baro_noise_m, 0.0, 100.0),
            ("gps_rate_hz", self.gps_rate_hz, 0.5, 50.0),
        ] {
            c.range(&format!("autopilot.ekf3.{k}"), v, lo, hi)?;
        }
        for n in 1..=3u8 {
            let s = self.set(n);
            for (k, v, ok) in [
                ("posxy", s.posxy, &[0u8, 3, 4, 6][..]),
                ("velxy", s.velxy, &[0, 3, 6][..]),
                ("posz", s.posz, &[0, 1, 2, 3, 4, 6][..]),
                ("yaw", s.yaw, &[0, 1, 2, 3, 6, 8][..]),
            ] {
                if !ok.contains(&v) {
                    return Err(c.fail(
                        &format!("autopilot.ekf3.ek3_src{n}_{k}"),
                        format!("{v} is not one of {ok:?}"),
                    ));
                }
            }
        }
        Ok(())
    }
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
            next_baro_us: t_h.div_ceil(100_000) * 100_000,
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
            self.next_baro_us += 100_000;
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

    /// setAidingMode's AID_ABSOLUTE checks (Control.cpp:317-400).
    fn control_modes(&mut self, t: u64) {
        if self.aiding != Aiding::Absolute {
            return;
        }
        let since = |u: u64| t.saturating_sub(u);
        let min_test = 7_000_000;
        let pos_used = since(self.last_pos_pass_us) <= min_test;
        let vel_used = since(self.last_vel_pass_us) <= min_test;
        let vel_aiding = pos_used || vel_used;
        if !pos_used && !vel_used && since(self.last_pos_pass_us) > 15_000_000 {
            self.aiding = Aiding::None;
            self.pos_timeout = true;
            self.last_known = self.position();
            self.log.aiding_stopped_us.push(t);
            return;
        }
        if !pos_used {
            let max_loss = if vel_aiding { 10_000_000 } else { 7_000_000 };
            if since(self.last_pos_pass_us) > max_loss && !self.pos_timeout {
                self.pos_timeout = true;
                self.log.pos_timeouts_us.push(t);
            }
        }
    }

    /// calcGpsGoodForFlight (VehicleStatus.cpp:241-317), run on a report with a 3D fix.
    fn gps_good_for_flight(&mut self, t: u64, s_acc: f64) {
        let dt = self
            .last_gps_check_us
            .map_or(0.0, |l| t.saturating_sub(l) as f64 * 1e-6);
        self.last_gps_check_us = Some(t);
        let alpha2 = (dt / 10.0).clamp(0.0, 1.0);
        self.s_acc_1 = (0.2 * s_acc + 0.8 * self.s_acc_1).clamp(0.0, 10.0);
        self.s_acc_2 = self.s_acc_1.max((1.0 - alpha2) * self.s_acc_2);
        if self.s_acc_2 > 1.5 {
            self.gps_spd_acc_pass = false;
        } else if self.s_acc_2 < 1.0 {
            self.gps_spd_acc_pass = true;
        }
        if self.vel_test_ratio < 1.0 && self.pos_test_ratio < 1.0 {
            self.gps_innov_pass_us = t;
        } else if self.vel_test_ratio > 0.7 || self.pos_test_ratio > 0.7 {
            self.gps_innov_fail_us = t;
        }
        if t.saturating_sub(self.gps_innov_pass_us) > 1_000_000 {
            self.gps_innov_pass = false;
        } else if t.saturating_sub(self.gps_innov_fail_us) > 10_000_000 {
            self.gps_innov_pass = true;
        }
        self.gps_accuracy_good = self.gps_spd_acc_pass && self.gps_innov_pass;
    }

    /// SelectVelPosFusion (PosVelFusion.cpp:546-641) and the horizontal part of FuseVelPosNED.
    fn select_fusion(&mut self, t: u64, gps: Option<GpsFix>, ext: Option<ExtNavSample>) {
        let posxy = self.posxy_source();
        if posxy != self.posxy_last {
            self.posxy_source_reset = posxy != source::NONE;
            self.posxy_last = posxy;
        }
        if self.aiding == Aiding::None {
            // readyToUseExtNav / readyToUseGPS (Control.cpp:470-501): back to AID_ABSOLUTE with
            // a reset to the source.
            let pos = match (posxy, ext, gps) {
                (source::EXTNAV, Some(e), _) => Some(e.position),
                (source::GPS, _, Some(g)) if self.gps_accuracy_good => Some(g.position),
                _ => None,
            };
            if let Some(p) = pos {
                self.aiding = Aiding::Absolute;
                self.pos_timeout = false;
                self.last_pos_pass_us = t;
                self.reset_ne(&p, ResetCause::AidingResumed);
                self.posxy_source_reset = false;
            } else if t % 100_000 < STEP_US {
                // Constant position mode: the last known position as a measurement
                // (PosVelFusion.cpp:673-678), with the GPS position noise.
                let r = self.p.ek3_posne_m_nse.powi(2);
                for k in 0..2 {
                    self.update(k, 0, self.last_known[k], r);
                }
            }
            return;
        }
        if let Some(e) = ext {
            if e.yaw_stored && self.p.set(self.active_set).yaw == source::EXTNAV {
                self.log.yaw_fused += 1;
                self.log.yaw_fused_max_error_rad =
                    self.log.yaw_fused_max_error_rad.max(e.yaw_error_rad.abs());
            }
        }
        let use_gps_vel = self.p.use_vel_xy_source(source::GPS, self.active_set);
        match (posxy, gps, ext) {
            (source::GPS, Some(g), _) => {
                if self.posxy_source_reset {
                    self.posxy_source_reset = false;
                    self.reset_ne(&g.position, ResetCause::SourceToGps);
                }
                if use_gps_vel {
                    self.fuse_velocity(t, &g);
                }
                if self.p.use_vel_z_source(source::GPS, self.active_set) {
                    // fuseVelVertData (PosVelFusion.cpp:563), GPS speed accuracy floored at
                    // EK3_VELD_M_NSE.
                    let r = g.speed_acc_mps.clamp(self.p.ek3_veld_m_nse, 50.0).powi(2);
                    let inn = g.velocity.z - self.x[2][1];
                    let gate = (0.01 * self.p.ek3_vel_i_gate).max(1.0).powi(2);
                    if inn * inn < gate * (self.cov[2][(1, 1)] + r) {
                        self.update(2, 1, g.velocity.z, r);
                    }
                }
                let r = g.h_acc_m.clamp(self.p.ek3_posne_m_nse, 100.0).powi(2);
                let passed = self.fuse_position(t, &g.position, r);
                self.log.gps_rejected += (!passed) as u64;
            }
            (source::EXTNAV, _, Some(e)) => {
                if e.pos_reset || self.posxy_source_reset {
                    let cause = if self.posxy_source_reset {
                        ResetCause::SourceToExtNav
                    } else {
                        ResetCause::ResetCounter
                    };
                    self.posxy_source_reset = false;
                    self.reset_ne(&e.position, cause);
                    if self.p.set(self.active_set).posz == source::EXTNAV {
                        self.reset_d(e.position.z);
                    }
                }
                let r = e.pos_err.clamp(0.01, 100.0).powi(2);
                if self.fuse_position(t, &e.position, r) {
                    self.log.extnav_fused += 1;
                } else {
                    self.log.extnav_rejected_us.push(t);
                }
            }
            _ => {}
        }
    }

    fn fuse_velocity(&mut self, t: u64, g: &GpsFix) {
        let r = g.speed_acc_mps.clamp(self.p.ek3_velne_m_nse, 50.0).powi(2);
        let gate = (0.01 * self.p.ek3_vel_i_gate).max(1.0).powi(2);
        let (inn, var): (Vec<f64>, Vec<f64>) = (0..2)
            .map(|k| (g.velocity[k] - self.x[k][1], self.cov[k][(1, 1)] + r))
            .unzip();
        self.vel_test_ratio = (inn[0].powi(2) + inn[1].powi(2)) / (gate * (var[0] + var[1]));
        if self.vel_test_ratio < 1.0 {
            self.last_vel_pass_us = t;
            for k in 0..2 {
                self.update(k, 1, g.velocity[k], r);
            }
        }
    }

    /// The horizontal position test and fusion (PosVelFusion.cpp:812-857); true when it passed.
    fn fuse_position(&mut self, t: u64, z: &Vector3<f64>, r: f64) -> bool {
        // velAiding as setAidingMode last judged it (Control.cpp:339-347).
        let vel_aiding = t.saturating_sub(self.last_pos_pass_us) <= 7_000_000
            || t.saturating_sub(self.last_vel_pass_us) <= 7_000_000;
        let gate = (0.01 * self.p.ek3_pos_i_gate).max(1.0).powi(2);
        let inn = [z.x - self.x[0][0], z.y - self.x[1][0]];
        let mut var = [self.cov[0][(0, 0)] + r, self.cov[1][(0, 0)] + r];
        self.pos_test_ratio = (inn[0].powi(2) + inn[1].powi(2)) / (gate * (var[0] + var[1]));
        let mut passed = false;
        if self.pos_test_ratio < 1.0 {
            passed = true;
        } else if self.p.ek3_glitch_rad <= 0.0 {
            // Clipped: the innovation variance grows to a test ratio of 1.
            var = var.map(|v| v * self.pos_test_ratio);
            passed = true;
        }
        if passed {
            self.last_pos_pass_us = t;
        }
        if !(passed || self.pos_timeout) {
            return false;
        }
        let glitch2 = self.p.ek3_glitch_rad.powi(2);
        let too_large =
            self.p.ek3_glitch_rad > 0.0 && self.cov[0][(0, 0)] + self.cov[1][(0, 0)] > glitch2;
        if (self.pos_timeout || too_large) && (!vel_aiding || self.gps_accuracy_good) {
            // ResetPosition(DEFAULT): fresh GPS first, else this ExtNav sample (:131-163).
            let gps_fresh = self
                .last_gps_received_us
                .is_some_and(|g| t.saturating_sub(g) < 250_000);
            let to = match (gps_fresh, self.latest_gps) {
                (true, Some(g)) => g.position,
                _ => *z,
            };
            self.reset_ne(&to, ResetCause::Timeout);
            for k in 0..2 {
                self.cov[k].row_mut(0).fill(0.0);
                self.cov[k].column_mut(0).fill(0.0);
                self.cov[k][(0, 0)] = (0.5 * self.p.ek3_glitch_rad).powi(2);
            }
            self.pos_timeout = false;
            self.pos_test_ratio = 0.0;
            self.last_pos_pass_us = t;
            return true;
        }
        for (k, &v) in var.iter().enumerate() {
            // Sequential scalar fusion with the (possibly inflated) innovation variance.
            let r_k = v - self.cov[k][(0, 0)];
            self.update(k, 0, z[k], r_k);
        }
        passed
    }

    /// Height from the active source (selectHeightForFusion), 5σ-gated; ExtNav height falls
    /// back to baro 500 ms after the last sample (PosVelFusion.cpp:1211, :1288-1326).
    fn fuse_height(
        &mut self,
        t: u64,
        baro: Option<f64>,
        gps: Option<GpsFix>,
        ext: Option<ExtNavSample>,
    ) {
        let posz = self.p.set(self.active_set).posz;
        let ext_fresh = self
            .last_extnav_meas_us
            .is_some_and(|m| t.saturating_sub(m) < 500_000);
        let (z, r) = match posz {
            source::EXTNAV if ext_fresh => match ext {
                Some(e) => (e.position.z, e.pos_err.clamp(0.1, 10.0).powi(2)),
                None => return,
            },
            source::GPS => match gps {
                Some(g) => (
                    g.position.z,
                    g.v_acc_m.max(1.5 * self.p.ek3_posne_m_nse).powi(2),
                ),
                None => return,
            },
            _ => match baro {
                Some(b) => (b, self.p.ek3_alt_m_nse.powi(2)),
                None => return,
            },
        };
        let gate = (0.01 * self.p.ek3_hgt_i_gate).max(1.0).powi(2);
        let inn = z - self.x[2][0];
        if inn * inn < gate * (self.cov[2][(0, 0)] + r) {
            self.update(2, 0, z, r);
        }
    }

    /// Copter's ekf_check at 10 Hz: 10 failing iterations raise the failsafe.
    fn ekf_check(&mut self, t: u64) {
        let has_position = self.aiding == Aiding::Absolute && !self.pos_timeout;
        if !has_position {
            if !self.failsafe {
                self.fail_count += 1;
                if self.fail_count >= 10 {
                    self.failsafe = true;
                    self.log.failsafes_us.push(t);
                }
            }
        } else if self.fail_count > 0 {
            self.fail_count -= 1;
            if self.fail_count == 0 {
                self.failsafe = false;
            }
        }
    }
}

#[cfg(test)]
#[path = "ekf3_model_tests.rs"]
mod tests;
