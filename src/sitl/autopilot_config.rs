//! How a simulated autopilot is configured: the scenario's `[autopilot]` section (identity,
//! boot time, EKF origin rule, noise, reboot, stream rates, the EKF3 model's parameters
//! `[autopilot.ekf3]`: ArduPilot's defaults unless set) and [`AutopilotConfig`], everything
//! [`super::autopilot::SimAutopilot`] needs besides the truth.

use serde::{Deserialize, Serialize};

pub use super::ekf3_model::Ekf3Params;
use super::gnss::{GnssOutage, ReceiverQuality};
use super::scenario::Scenario;
use crate::geo::Geodetic;

/// How the simulated autopilot gets its EKF origin.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OriginMode {
    /// From the first good GNSS fix after boot, at the vehicle's position then (ArduPilot).
    FirstFix,
    /// Only from SET_GPS_GLOBAL_ORIGIN (a vehicle that navigates without GNSS from boot).
    External,
}

/// `[autopilot]`: the simulated ArduPilot vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AutopilotSection {
    pub system_id: u8,
    pub component_id: u8,
    /// Time since boot at the flight start, seconds (time_boot_ms starts there).
    pub boot_s: f64,
    pub ekf_origin: OriginMode,
    /// Horizontal noise of the EKF's position (GLOBAL_POSITION_INT) with good GNSS, σ metres.
    pub position_noise_m: f64,
    /// Vertical noise of the EKF's position, σ metres.
    pub altitude_noise_m: f64,
    /// Correlation time of that noise (first-order Gauss–Markov), seconds.
    pub noise_time_constant_s: f64,
    /// Noise on ATTITUDE roll/pitch/yaw, σ radians.
    pub attitude_noise_rad: f64,
    /// Reboot at this time (seconds from the start); absent: no reboot.
    pub reboot_at_s: Option<f64>,
    /// Silence during the reboot, seconds.
    pub reboot_silence_s: f64,
    /// Telemetry keeps streaming this long after the flight ends, seconds.
    pub linger_s: f64,
    /// Stream rates at boot, Hz (0 = off until requested).
    pub rates_hz: StreamRates,
    /// `[autopilot.ekf3]`: the EKF3 model's ArduPilot parameters and simulated sensors.
    pub ekf3: Ekf3Params,
}

impl Default for AutopilotSection {
    fn default() -> Self {
        AutopilotSection {
            system_id: 1,
            component_id: 1,
            boot_s: 40.0,
            ekf_origin: OriginMode::FirstFix,
            position_noise_m: 0.02,
            altitude_noise_m: 0.03,
            noise_time_constant_s: 2.0,
            attitude_noise_rad: 0.002,
            reboot_at_s: None,
            reboot_silence_s: 2.0,
            linger_s: 1.0,
            rates_hz: StreamRates::default(),
            ekf3: Ekf3Params::default(),
        }
    }
}

/// Telemetry stream rates, Hz.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StreamRates {
    pub heartbeat: f64,
    pub gps_raw_int: f64,
    pub global_position_int: f64,
    pub attitude: f64,
    pub ekf_status_report: f64,
    pub system_time: f64,
    pub gps_global_origin: f64,
    /// SIM_STATE (the simulator's truth); ArduPilot streams it only when asked.
    pub sim_state: f64,
    /// SIMSTATE (ArduPilot: in the EXTRA1 stream set; 0 here until asked, so that a scenario
    /// streams only what the bridge's link shows from a real vehicle).
    pub simstate: f64,
}

impl Default for StreamRates {
    fn default() -> Self {
        StreamRates {
            heartbeat: 1.0,
            gps_raw_int: 5.0,
            global_position_int: 10.0,
            attitude: 20.0,
            ekf_status_report: 2.0,
            system_time: 1.0,
            gps_global_origin: 0.0,
            sim_state: 0.0,
            simstate: 0.0,
        }
    }
}

impl StreamRates {
    /// (message id, Hz) of every stream, in a fixed order.
    pub fn by_id(&self) -> [(u32, f64); 9] {
        use super::autopilot as id;
        [
            (id::HEARTBEAT, self.heartbeat),
            (id::GPS_RAW_INT, self.gps_raw_int),
            (id::GLOBAL_POSITION_INT, self.global_position_int),
            (id::ATTITUDE, self.attitude),
            (id::EKF_STATUS_REPORT, self.ekf_status_report),
            (id::SYSTEM_TIME, self.system_time),
            (
                super::responder::GPS_GLOBAL_ORIGIN_ID,
                self.gps_global_origin,
            ),
            (id::SIM_STATE, self.sim_state),
            (id::SIMSTATE, self.simstate),
        ]
    }
}

/// Everything the simulated autopilot needs besides the truth.
#[derive(Debug, Clone)]
pub struct AutopilotConfig {
    /// Site NED origin (AMSL altitude).
    pub site: Geodetic,
    /// Geoid height above the ellipsoid, metres.
    pub geoid_separation_m: f64,
    pub autopilot: AutopilotSection,
    /// The receiver outside outages.
    pub gnss: ReceiverQuality,
    /// Outage windows, seconds from the start.
    pub outages: Vec<GnssOutage>,
    /// UNIX µs of vehicle time 0 (SYSTEM_TIME).
    pub start_unix_us: u64,
    pub seed: u64,
}

impl AutopilotConfig {
    /// The configuration a scenario describes (outages resolved against its trajectory).
    pub fn from_scenario(s: &Scenario, outages: Vec<GnssOutage>) -> AutopilotConfig {
        AutopilotConfig {
            site: s.site_origin(),
            geoid_separation_m: s.site.geoid_separation_m,
            autopilot: s.autopilot.clone(),
            gnss: s.gnss.clone(),
            outages,
            start_unix_us: (s.start_unix_s * 1e6) as u64,
            seed: s.seed,
        }
    }
}
