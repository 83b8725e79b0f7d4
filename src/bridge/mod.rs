//! The bridge: camera → position → autopilot (`groundcam run`).
//!
//! - [`core`]: the pure per-frame decision (estimator, sender);
//! - [`estimator`]: the pure per-frame stage (regressor, smoother, frame conversion);
//! - [`vision_thread`]: frame source + detector + tracker on their own thread;
//! - [`run`]: the async loop that decides and sends, with status lines;
//! - [`status`]: status line and latency figures.

pub mod core;
pub mod estimator;
pub mod run;
pub mod settings;
pub mod status;
pub mod vision_thread;

pub use core::{BridgeCore, SentEstimate};
pub use estimator::{BridgeEstimate, Estimator};
pub use run::{run_bridge, BridgeOptions, BridgeReport};
pub use settings::BridgeSettings;
pub use vision_thread::{FrameTapFactory, SourceFactory, VisionEvent};
