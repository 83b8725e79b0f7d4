//! Telemetry logs: the tlog reader and writer, and training labels from a vehicle's telemetry.
//!
//! Everything here is timestamped in UNIX microseconds on the logger's clock (the tlog record
//! time). Positions are site NED in metres (see [`crate::geo`]).

pub mod align;
pub mod attitude;
pub mod dataset;
pub mod labels;
pub mod timebase;
pub mod tlog;
pub mod tlog_report;
pub mod tlog_writer;

pub use tlog::{MavMessage, TlogReader, TlogRecord, TlogReport, TlogSlice};
pub use tlog_writer::{FlushPolicy, TlogWriter};
