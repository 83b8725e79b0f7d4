//! The vision front end: frame sources, drone detection by background differencing, blobs.
//!
//! Pipeline position (DESIGN.md §1): [`FrameSource`] → [`Detector`] → [`Blob`]s →
//! [`crate::tracking::Tracker`], glued by [`VisionPipeline`]. The detector is pure (frames
//! in, blobs out); only the sources touch files, devices and clocks.
//!
//! - [`source`]: the trait, what `--video` / `--camera` name, paced playback;
//!   [`capture`]: video files (MJPG straight to grey); [`live`]: cameras and streams with
//!   stall detection and reconnect; [`frame`]: the timestamped grey frame.
//! - [`detect`]: candidates at processing scale ([`candidates`]), measured at full resolution
//!   ([`measure`]) against the reference of [`background`] (patched from its surroundings by
//!   [`reseed`] where it took in a drone that held still); [`mask`]: ignore polygons;
//!   [`settings`]: `[vision]`.

pub mod background;
pub mod candidates;
pub mod capture;
pub mod detect;
pub mod frame;
pub mod live;
pub mod mask;
pub mod measure;
pub mod pipeline;
pub mod reseed;
pub mod settings;
pub mod site_background;
pub mod source;
#[cfg(test)]
pub(crate) mod test_frames;

pub use crate::blobs::{Blob, PixelRect};
pub use detect::Detector;
pub use frame::Frame;
pub use pipeline::VisionPipeline;
pub use settings::VisionSettings;
pub use source::{FrameSource, Paced, SourceError, SourceInfo, SourceSpec, SourceStats};
