//! The operator's mission against an external simulated vehicle (ArduPilot SITL): take off
//! with GPS, fly and record the collection pattern, train, fly to the approach start, cut the
//! simulated GPS, fly the approach and land on the camera's estimates (`groundcam fly-sitl`).
//!
//! Pure parts (no sockets, no clock): [`plan`] (the scenario's flight as waypoints),
//! [`machine`] (the mission as a state machine: time and telemetry in, commands out) and
//! [`score`] (what happened, from the simulator's truth). The I/O edge is
//! `app::fly_sitl`.

pub mod machine;
pub mod plan;
pub mod score;
pub mod types;

pub use machine::{
    Command, Input, Mission, MissionConfig, MissionEvent, MissionTimes, Stage, Telemetry,
};
pub use plan::{MissionPlan, PlanError};
pub use score::{score_mission, MissionScore, Recording};
