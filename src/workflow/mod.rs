//! The workflows several commands share, below `app` (which parses, calls them and prints):
//! training a model (`train`, `sim`, `fly-sitl`, `eval`), loading one into the bridge's
//! estimator, opening the bridge's frame source and MAVLink link, and recording the site
//! background during a collection. They return
//! `crate::Result` and write their reports to the writer they are given.

pub mod io;
pub mod model;
pub mod progress;
pub mod report;
pub mod site_recording;
pub mod training;
pub mod video_training;
