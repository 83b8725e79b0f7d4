//! The mission's vocabulary: its configuration, what it is told ([`Telemetry`], [`Input`]),
//! what it asks for ([`Command`]), where it is ([`Stage`]) and what it notes
//! ([`MissionEvent`], [`MissionTimes`]). Frames and units: site NED metres, m/s, radians from
//! north, seconds of the edge's clock.

use nalgebra::Vector3;

use super::plan::MissionPlan;

/// ArduCopter flight modes (HEARTBEAT custom_mode) the mission uses.
pub const MODE_GUIDED: u32 = 4;
pub const MODE_LAND: u32 = 9;

/// The simulated GPS's enable parameter (ArduPilot `libraries/SITL/SITL.cpp`: `SIM_GPS1_`
/// group, `ENABLE`).
pub const GPS_ENABLE_PARAM: &str = "SIM_GPS1_ENABLE";

/// How the mission is flown.
#[derive(Debug, Clone, PartialEq)]
pub struct MissionConfig {
    pub plan: MissionPlan,
    /// Fly and record the collection legs and train (false: a model is at hand, or the
    /// control run without the bridge; the legs are skipped).
    pub collect: bool,
    /// Start the bridge at the approach start (false: the control run).
    pub bridge: bool,
    /// Hover at the approach start with the bridge running before the GPS cut, s.
    pub settle_s: f64,
    /// Wanted time from the GPS cut to touchdown, s (the hover after the cut is sized for it).
    pub cut_lead_s: f64,
    /// Shortest hover after the cut, s.
    pub min_hold_after_cut_s: f64,
    /// ArduCopter's LAND descent speed near the ground (LAND_SPEED, default 0.5 m/s).
    pub land_speed_mps: f64,
    /// A waypoint is reached within this distance, m.
    pub accept_radius_m: f64,
    /// Seconds between repeats of a command not yet in effect.
    pub retry_s: f64,
    /// Seconds between position targets.
    pub target_period_s: f64,
    /// Acceleration of the moving target at the start and end of each piece, m/s²
    /// (ArduCopter's WPNAV_ACCEL default is 2.5).
    pub carrot_accel_mps2: f64,
    /// Give up arming after this long, s.
    pub arm_timeout_s: f64,
    /// LAND only once the vehicle holds still above the pad: within this horizontal distance
    /// of the approach's end (m) and slower than `still_mps`, or after `stop_timeout_s`.
    /// ArduCopter's LAND starts from the stopping point: entered at approach speed it lands
    /// metres beyond the pad (5.5 m at 4 m/s, measured against SITL).
    pub still_radius_m: f64,
    pub still_mps: f64,
    pub stop_timeout_s: f64,
}

impl MissionConfig {
    /// The defaults for `plan`.
    pub fn new(plan: MissionPlan) -> MissionConfig {
        MissionConfig {
            plan,
            collect: true,
            bridge: true,
            settle_s: 4.0,
            cut_lead_s: 20.0,
            min_hold_after_cut_s: 3.0,
            land_speed_mps: 0.5,
            accept_radius_m: 1.0,
            retry_s: 1.0,
            target_period_s: 0.25,
            carrot_accel_mps2: 1.5,
            arm_timeout_s: 180.0,
            still_radius_m: 0.3,
            still_mps: 0.2,
            stop_timeout_s: 10.0,
        }
    }

    /// The hover after the cut, s: the cut comes `cut_lead_s` before the expected touchdown
    /// (approach at its speed plus the speed-up and slow-down, [`STOP_ESTIMATE_S`] to stop above the pad, LAND from the final
    /// height at `land_speed_mps`, 1 s to disarm), never less than `min_hold_after_cut_s`.
    pub fn hold_after_cut_s(&self) -> f64 {
        let p = &self.plan;
        let approach = p.approach_length_m() / p.approach_speed_mps
            + p.approach_speed_mps / self.carrot_accel_mps2;
        let land = -p.approach_end.z / self.land_speed_mps + 1.0;
        (self.cut_lead_s - approach - STOP_ESTIMATE_S - land).max(self.min_hold_after_cut_s)
    }
}

/// Seconds a multirotor takes to stop above the pad after the approach (the hover before
/// LAND is sized with it).
pub const STOP_ESTIMATE_S: f64 = 2.0;

/// What the edge knows of the vehicle at the time of a step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Telemetry {
    /// HEARTBEAT custom_mode, once heard.
    pub mode: Option<u32>,
    /// HEARTBEAT base_mode has MAV_MODE_FLAG_SAFETY_ARMED.
    pub armed: bool,
    /// The vehicle's own position estimate (GLOBAL_POSITION_INT), site NED metres.
    pub position: Option<Vector3<f64>>,
    /// The vehicle's own velocity estimate (GLOBAL_POSITION_INT), NED m/s.
    pub velocity: Option<Vector3<f64>>,
    /// GPS_RAW_INT fix_type.
    pub gps_fix: u8,
    /// The last PARAM_VALUE of [`GPS_ENABLE_PARAM`].
    pub gps_enable: Option<f32>,
}

/// What the edge reports back.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// Training finished (Err: why not).
    Trained(Result<(), String>),
}

/// What to send or do.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// MAV_CMD_DO_SET_MODE with this ArduCopter custom mode.
    SetMode(u32),
    /// MAV_CMD_COMPONENT_ARM_DISARM, arm.
    Arm,
    /// MAV_CMD_NAV_TAKEOFF to this height above home, m.
    Takeoff {
        height_m: f64,
    },
    /// A position target with velocity feed-forward: site NED m, NED m/s, yaw rad.
    Target {
        position: Vector3<f64>,
        velocity: Vector3<f64>,
        yaw_rad: f64,
    },
    /// PARAM_SET.
    SetParam {
        name: &'static str,
        value: f32,
    },
    StartRecording,
    StopRecording,
    Train,
    StartBridge,
}

/// Where the mission is.
#[derive(Debug, Clone, PartialEq)]
pub enum Stage {
    WaitReady,
    Guided,
    Arming {
        since_s: f64,
    },
    TakingOff,
    /// Flying leg `leg` (of the plan's legs), towards its point `point`.
    Legs {
        leg: usize,
        point: usize,
    },
    Holding {
        leg: usize,
        until_s: f64,
    },
    Training,
    ToApproach,
    Settling {
        until_s: f64,
    },
    CuttingGps,
    HoldAfterCut {
        until_s: f64,
    },
    Approach,
    /// Holding above the pad until still (since when).
    Stopping {
        since_s: f64,
    },
    Landing,
    /// Commanding stopped (a mode the mission did not ask for): waiting for the disarm.
    Observing,
    /// Landed and disarmed.
    Done,
    Failed(String),
}

/// Something that happened, with its time (s).
#[derive(Debug, Clone, PartialEq)]
pub struct MissionEvent {
    pub t_s: f64,
    pub what: String,
}

/// The times the score needs, s of the edge's clock.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MissionTimes {
    pub armed_s: Option<f64>,
    pub recording: Option<(f64, f64)>,
    pub gps_cut_s: Option<f64>,
    pub gps_cut_confirmed_s: Option<f64>,
    pub approach_s: Option<f64>,
    pub land_s: Option<f64>,
    pub disarmed_s: Option<f64>,
}
