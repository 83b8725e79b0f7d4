//! The vehicle side of a SITL run, as the socket [`super::peer`] sees it: something that has
//! frames due at given times and answers what it receives ([`SimVehicle`], implemented by the
//! simulated autopilot and the tlog replay), and the record of what the bridge sent it.
//!
//! Times are *vehicle time*: microseconds since the run started (t = 0 is the flight start or
//! the first log record). A vehicle never reads a clock; the peer (or an offline driver) tells
//! it the time.

use std::path::Path;

use mavlink::MavHeader;
use nalgebra::Vector3;

use crate::error::Result;
use crate::geo::Geodetic;
use crate::link::apm::{self, MavMessage};
use crate::link::framing::RawFrame;
use crate::telemetry::TlogWriter;

/// One frame a vehicle wants on the wire.
#[derive(Debug, Clone)]
pub struct Outgoing {
    /// When it is due, vehicle µs (its content was computed for this instant).
    pub due_us: u64,
    /// The frame as it goes on the wire.
    pub frame: RawFrame,
    /// The message it carries.
    pub message: MavMessage,
}

/// A simulated vehicle the peer can run on a socket.
pub trait SimVehicle: Send + 'static {
    /// Vehicle µs of the next frame due, `None` once nothing more is scheduled (the vehicle
    /// still answers what it receives).
    fn next_due_us(&self) -> Option<u64>;
    /// Append every frame due at or before `now_us`, in order, each computed for its own due
    /// time (so output does not depend on how late the caller is).
    fn poll(&mut self, now_us: u64, out: &mut Vec<Outgoing>);
    /// Take in a frame from the bridge received at `now_us`; append replies (due now).
    fn receive(
        &mut self,
        now_us: u64,
        frame: &RawFrame,
        message: &MavMessage,
        out: &mut Vec<Outgoing>,
    );
    /// What the bridge sent so far.
    fn record(&self) -> &BridgeRecord;
}

/// A message the vehicle received from the bridge.
#[derive(Debug, Clone, PartialEq)]
pub struct Heard {
    /// Receipt time, vehicle µs.
    pub t_us: u64,
    pub header: MavHeader,
    pub message: MavMessage,
}

/// A VISION_POSITION_ESTIMATE the vehicle received, with what the vehicle knew then.
#[derive(Debug, Clone, PartialEq)]
pub struct ReceivedVision {
    /// Receipt time, vehicle µs.
    pub t_us: u64,
    /// Sender (system, component).
    pub sender: (u8, u8),
    /// The message's `usec` (the bridge's capture time on its own monotonic clock).
    pub usec: u64,
    /// Position, NED metres relative to the EKF origin the bridge believes in.
    pub position_ned_m: Vector3<f64>,
    /// Roll, pitch, yaw, radians.
    pub attitude_rad: [f32; 3],
    /// The 21-float upper-triangle covariance (position block at indices 0, 6, 11).
    pub covariance: [f32; 21],
    pub reset_counter: u8,
    /// GNSS was inside an outage window at receipt.
    pub in_outage: bool,
    /// The vehicle's EKF origin at receipt.
    pub origin: Option<Geodetic>,
    /// The EKF source set active at receipt (1..3).
    pub source_set: u8,
}

impl ReceivedVision {
    /// Build from a received message and the vehicle's context.
    pub fn new(
        t_us: u64,
        header: &MavHeader,
        v: &apm::VISION_POSITION_ESTIMATE_DATA,
        in_outage: bool,
        origin: Option<Geodetic>,
        source_set: u8,
    ) -> ReceivedVision {
        ReceivedVision {
            t_us,
            sender: (header.system_id as u8, header.component_id),
            usec: v.usec,
            position_ned_m: Vector3::new(v.x as f64, v.y as f64, v.z as f64),
            attitude_rad: [v.roll, v.pitch, v.yaw],
            covariance: v.covariance,
            reset_counter: v.reset_counter,
            in_outage,
            origin,
            source_set,
        }
    }

    /// Per-axis position σ (metres) from the covariance diagonal.
    pub fn sigma_m(&self) -> [f64; 3] {
        [0, 6, 11].map(|i| (self.covariance[i].max(0.0) as f64).sqrt())
    }
}

/// Everything the bridge sent a vehicle.
#[derive(Debug, Clone, Default)]
pub struct BridgeRecord {
    /// Every decoded message, in order of receipt.
    pub heard: Vec<Heard>,
    /// The VISION_POSITION_ESTIMATEs among them, with context.
    pub vision: Vec<ReceivedVision>,
}

/// Run a vehicle without a socket from vehicle time 0 to `until_us`: every frame it emits,
/// in order (the collection flight's telemetry, a test's tlog).
pub fn run_offline<V: SimVehicle + ?Sized>(v: &mut V, until_us: u64) -> Vec<Outgoing> {
    let mut out = Vec::new();
    while let Some(due) = v.next_due_us() {
        if due > until_us {
            break;
        }
        v.poll(due, &mut out);
    }
    out
}

/// Write frames as a tlog, each stamped `start_unix_us + due_us` (UNIX µs).
pub fn write_tlog(path: &Path, frames: &[Outgoing], start_unix_us: u64) -> Result<()> {
    let mut w = TlogWriter::create(path)?.with_policy(crate::telemetry::FlushPolicy::Interval {
        interval_us: 1_000_000,
    });
    for f in frames {
        w.write_frame(start_unix_us + f.due_us, f.frame.as_bytes())?;
    }
    w.flush()
}
