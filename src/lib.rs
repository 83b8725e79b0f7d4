//! groundcam: a single uncalibrated ground camera as a positioning source for a drone.
//!
//! Pipeline (DESIGN.md §1): frame source → detector → 2D tracker → features → regressor
//! (site NED + per-axis σ) → 3D smoother → MAVLink bridge. The stages between the frame source
//! and the bridge are pure; only `app`, `workflow` and the I/O edges touch files, sockets
//! and clocks.

pub mod app;
pub mod blobs;
pub mod bridge;
pub mod camera;
pub mod check;
pub mod cli;
pub mod clock;
pub mod config;
pub mod error;
pub mod features;
pub mod geo;
pub mod integrity;
pub mod link;
pub mod mission;
pub mod regress;
pub mod session;
pub mod sim;
pub mod sitl;
pub mod smooth;
pub mod synth;
pub mod telemetry;
pub mod tracking;
pub mod vision;
pub mod workflow;

pub use error::{Error, Result};
