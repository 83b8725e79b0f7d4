//! `[autopilot.ekf3]`: the simulated vehicle's EKF3 and VisualOdom parameters as ArduPilot
//! names them (defaults ArduPilot 4.7-dev Copter's: AP_NavEKF3.cpp:23-39,
//! AP_NavEKF_Source.cpp:32-141, AP_VisualOdom.cpp:77-115) and the simulated sensors the
//! [`super::ekf3_model`] runs on.

use serde::{Deserialize, Serialize};

use super::ekf3_model::STEP_US;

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

    pub(crate) fn validate(&self, c: &crate::check::Check) -> crate::Result<()> {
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
