//! Software in the loop: a simulated ArduPilot vehicle and a tlog replay that the real bridge
//! talks to over a real socket, and the scenario files that describe a simulated flight.
//!
//! Pure parts (time in, messages out; no sockets, files or clocks):
//! - [`scenario`]: scenario files (`sitl/scenarios/*.toml`, `default` and `short` embedded):
//!   site, camera, drone (opaque for the renderer), flight segments, GNSS outages, autopilot,
//!   seed;
//! - [`trajectory`]: the flown multirotor trajectory (position, velocity, attitude) at any time;
//! - [`gnss`]: what the GNSS receiver reports, in good times and in outage windows;
//! - [`autopilot`]: [`autopilot::SimAutopilot`], an ArduCopter-like vehicle flying a truth
//!   trajectory;
//! - [`replay`]: [`replay::TlogReplay`], a recorded flight as the autopilot, with injected
//!   outages and the log's own GNSS truth;
//! - [`live_world`]: [`live_world::LiveWorld`], the ground camera drawn from the vehicle's
//!   SIM_STATE truth (its I/O edge and [`live_world::LiveWorldSource`] beside it);
//! - [`responder`]: how both answer commands; [`vehicle`]: the [`vehicle::SimVehicle`] trait
//!   they share, and the record of what the bridge sent ([`vehicle::ReceivedVision`]).
//!
//! I/O edge: [`peer::SitlPeer`] runs either vehicle on UDP or TCP, paced by an injected clock,
//! and records every frame that crosses the socket (tlog file and memory).
//!
//! Wiring, as `groundcam sim` does it (the bridge connects to the peer like to a vehicle):
//!
//! ```no_run
//! use groundcam::clock::SystemClock;
//! use groundcam::link::LinkUrl;
//! use groundcam::sitl::{autopilot::SimAutopilot, peer::{PeerOptions, SitlPeer}, scenario::Scenario};
//! use groundcam::sitl::vehicle::SimVehicle;
//!
//! # async fn sim() -> groundcam::Result<()> {
//! let scenario = Scenario::embedded("default").expect("embedded");
//! let traj = scenario.trajectory(); // the renderer samples the same truth per frame
//! let camera = scenario.camera_model(&traj);
//! let clock = SystemClock::shared();
//! // The bridge listens on udpin:127.0.0.1:14550; the vehicle sends to it.
//! let mut opts = PeerOptions::new(LinkUrl::parse("udpout:127.0.0.1:14550")?);
//! opts.tlog = Some("out/landing.tlog".into());
//! let peer = SitlPeer::start(SimAutopilot::from_scenario(&scenario)?, clock.clone(), opts).await?;
//! // ... render frames at traj.sample(t) through `camera`, run the bridge ...
//! peer.wait_finished().await;
//! let report = peer.stop().await?;
//! for v in &report.vehicle.record().vision {
//!     // Score against the truth at the frame's capture time, in the EKF frame.
//!     let capture_s = (v.usec - report.start_monotonic_us) as f64 * 1e-6;
//!     let truth = report.vehicle.truth_in_ekf(capture_s, v.origin.expect("origin"));
//!     let _error = v.position_ned_m - truth;
//! }
//! # let _ = camera; Ok(()) }
//! ```

pub mod autopilot;
pub mod autopilot_config;
pub mod autopilot_sensors;
pub mod distractors;
pub mod ekf3_model;
pub mod ekf3_params;
pub mod flight;
pub mod gnss;
pub mod live_world;
pub mod log_camera;
pub mod noise;
pub mod offline;
pub mod peer;
pub mod replay;
pub mod responder;
pub mod scenario;
pub mod scenes;
pub mod score;
pub mod sites;
pub mod trajectory;
pub mod vehicle;
pub mod world;
