//! 2D tracking of blobs on the image plane: a constant-velocity Kalman filter per track
//! ([`kalman`]) and the association / confirmation / primary-track rules ([`tracker`]).
//! Pure: blobs with timestamps in, the primary track's observation out.

pub mod kalman;
pub mod prior;
pub mod settings;
pub mod track;
pub mod tracker;

pub use prior::ImagePrior;
pub use settings::TrackingSettings;
pub use track::Track;
pub use tracker::{TrackObservation, Tracker, TrackerStats};
