//! Rendered test flights: a static pinhole camera filming a quadcopter over a sky / tree /
//! ground backdrop, with the drone's true silhouette as ground truth.
//!
//! Layout: [`raster`] (anti-aliased coverage of 2D shapes), [`drone`] (quadcopter model and
//! its projected silhouette), [`bird`] (a flapping distractor), [`backdrop`] (sky, ground,
//! swaying trees, posts), [`render`] (per-frame composition + camera effects + truth),
//! [`flight`] (paths), [`scene`] (seeded test-flight generator), [`video`] (MJPG + truth CSV
//! writers) and [`source`] (a [`crate::vision::FrameSource`] over the renderer). The simulator
//! of issue 6 builds on [`render::Renderer`], driving [`drone::DronePose`] from its own
//! vehicle model.

pub mod backdrop;
pub mod bird;
pub mod drone;
pub mod flight;
pub mod raster;
pub mod render;
pub mod scene;
pub mod score;
pub mod source;
pub mod video;

pub use render::{DroneTruth, RenderTruth, Renderer, SensorSpec};
pub use scene::{TestFlight, TestFlightSpec};
pub use source::SimSource;
