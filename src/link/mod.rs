//! The MAVLink side of the bridge: the link to the autopilot and the pure logic around it.
//!
//! I/O edge:
//! - [`url`]: `serial:`/`udpin:`/`udpout:`/`tcpin:`/`tcpout:` URLs;
//! - [`connection::MavLink`]: the real link (tokio; reconnects with backoff; counts garbage and
//!   CRC errors; optional MAVLink 2 signing), behind the [`edge::AutopilotLink`] trait, with
//!   [`edge::FakeLink`] as the in-memory fake.
//!
//! Pure stages (timestamps in, messages out; no sockets, no clocks):
//! - [`framing`]: frame scanner and encoder; [`signing`]: MAVLink 2 signatures;
//! - [`autopilot::AutopilotTracker`]: target selection, latest telemetry, reboot detection,
//!   stream requests;
//! - [`gnss_monitor::GnssMonitor`]: EKF3-style GNSS quality with hysteresis;
//! - [`vision_sender::VisionSender`]: VISION_POSITION_ESTIMATE building and send policy;
//! - [`commands`]: EKF source-set switching with ACK/retry, origin setting;
//! - [`heartbeat`]: our 1 Hz HEARTBEAT;
//! - [`vehicle`]: the value types describing the vehicle ([`vehicle::VehicleView`]).
//!
//! [`session`] runs the pure stages against a link in one task and publishes a
//! [`vehicle::VehicleView`] the camera pipeline reads per frame.
//!
//! Wiring, as the bridge does it (one estimate per processed frame):
//!
//! ```no_run
//! use groundcam::clock::SystemClock;
//! use groundcam::config::Settings;
//! use groundcam::link::*;
//!
//! # async fn bridge(settings: Settings) -> groundcam::Result<()> {
//! let clock = SystemClock::shared();
//! let url = LinkUrl::parse(&settings.link.url)?;
//! let link = MavLink::open(LinkOptions::from_settings(url, &settings.link)?, clock.clone());
//! let session = Session::spawn(link.clone(), clock.clone(), SessionConfig::from_settings(&settings, None));
//! let mut sender = VisionSender::new(settings.sender.clone());
//! # let (capture_t_us, ned_m, sigma_m, track_id) = (0, [0.0; 3], [1.0; 3], 1);
//! // Per frame: NED relative to session.view().origin, σ from the model.
//! let sample = PositionSample { capture_t_us, ned_m, sigma_m, track_id };
//! if let Ok(msg) = sender.decide_message(clock.monotonic_us(), &sample, &session.view()) {
//!     match link.send(&msg).await {
//!         Ok(written) => { let _latency_us = written.t_us - capture_t_us; }
//!         Err(_down) => {} // counted in link.stats(); the link reconnects by itself
//!     }
//! }
//! # Ok(()) }
//! ```

pub use mavlink::dialects::ardupilotmega as apm;

pub mod autopilot;
pub mod commands;
pub mod connection;
pub mod edge;
pub mod framing;
pub mod gnss_monitor;
pub mod heartbeat;
pub mod lenient;
pub mod operator;
pub mod param_check;
pub mod session;
pub mod session_core;
pub mod settings;
pub mod signing;
pub mod transport;
pub mod url;
pub mod vehicle;
pub mod vision_sender;

pub use connection::{LinkOptions, MavLink};
pub use edge::{
    AutopilotLink, FakeLink, FakePeer, Inbox, LinkError, LinkState, LinkStats, Received, Written,
};
pub use gnss_monitor::GnssState;
pub use session::{Session, SessionConfig, SessionEvent};
pub use session_core::SessionCore;
pub use url::LinkUrl;
pub use vehicle::{GeoPoint, VehicleView};
pub use vision_sender::{PositionSample, VisionSender};
