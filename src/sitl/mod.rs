//! Software in the loop: a simulated ArduPilot vehicle and a tlog replay that the real bridge
//! talks to over a real socket.
//!
//! Pure parts (time in, messages out; no sockets, files or clocks):
//! - [`scenario`]: scenario files (`sitl/scenarios/*.toml`): site, camera, drone, flight,
//!   GNSS outages, autopilot, seed;
//! - [`trajectory`]: the flown trajectory, sampled at any time;
//! - [`gnss`]: what the GNSS receiver reports, in good times and in outage windows.

pub mod autopilot;
pub mod gnss;
pub mod peer;
pub mod replay;
pub mod responder;
pub mod scenario;
pub mod trajectory;
pub mod vehicle;
