//! 2D tracking of blobs on the image plane: a constant-velocity Kalman filter per track
//! ([`kalman`]) and the association / confirmation / primary-track rules ([`tracker`]).
//! Pure: blobs with timestamps in, the primary track's observation out.

pub mod kalman;
pub mod settings;
pub mod tracker;

pub use settings::TrackingSettings;
pub use tracker::{Track, TrackObservation, Tracker, TrackerStats};
