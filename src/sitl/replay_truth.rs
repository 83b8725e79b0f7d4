//! The log's own GNSS truth: the GLOBAL_POSITION_INT positions of a replayed tlog, with
//! their times, against which a replay scores the bridge's estimates.

use crate::geo::Geodetic;
use crate::link::apm::MavMessage;
use crate::sitl::gnss::{outage_at, GnssOutage};

/// One GNSS position from the log (GLOBAL_POSITION_INT), the truth estimates are scored
/// against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssTruth {
    /// Log time (UNIX µs, the tlog record time).
    pub unix_us: u64,
    /// µs since the first record (log time).
    pub log_us: u64,
    /// When the replay emits it, vehicle µs.
    pub due_us: u64,
    /// Position, AMSL altitude.
    pub position: Geodetic,
    /// Fix type of the latest GPS_RAW_INT recorded before it (as recorded, 255 = none yet).
    pub recorded_fix: u8,
    /// Inside an injected outage window.
    pub in_outage: bool,
}

/// The GLOBAL_POSITION_INTs of a log, in log order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GnssTrack {
    points: Vec<GnssTruth>,
}

impl GnssTrack {
    /// Collect from (log µs, vehicle µs, message) in log order.
    pub fn from_frames<'a>(
        frames: impl Iterator<Item = (u64, u64, &'a MavMessage)>,
        first_unix_us: u64,
        outages: &[GnssOutage],
    ) -> GnssTrack {
        let mut fix = 255u8;
        let mut points = Vec::new();
        for (log_us, due_us, message) in frames {
            match message {
                MavMessage::GPS_RAW_INT(g) => fix = g.fix_type as u8,
                MavMessage::GLOBAL_POSITION_INT(g) => points.push(GnssTruth {
                    unix_us: first_unix_us + log_us,
                    log_us,
                    due_us,
                    position: Geodetic::from_mavlink(g.lat, g.lon, g.alt),
                    recorded_fix: fix,
                    in_outage: outage_at(outages, log_us as f64 * 1e-6).is_some(),
                }),
                _ => {}
            }
        }
        GnssTrack { points }
    }

    /// Every position, in order.
    pub fn points(&self) -> &[GnssTruth] {
        &self.points
    }

    /// The position at log time `log_us`, interpolated between the two neighbouring points
    /// when they are at most `max_gap_us` apart.
    pub fn at(&self, log_us: u64, max_gap_us: u64) -> Option<Geodetic> {
        let i = self.points.partition_point(|g| g.log_us <= log_us);
        let (a, b) = (self.points.get(i.checked_sub(1)?)?, self.points.get(i));
        let Some(b) = b else {
            return (log_us == a.log_us).then_some(a.position);
        };
        if b.log_us - a.log_us > max_gap_us {
            return None;
        }
        let w = (log_us - a.log_us) as f64 / (b.log_us - a.log_us).max(1) as f64;
        let lerp = |x: f64, y: f64| x + (y - x) * w;
        Some(Geodetic::new(
            lerp(a.position.lat_deg, b.position.lat_deg),
            lerp(a.position.lon_deg, b.position.lon_deg),
            lerp(a.position.alt_m, b.position.alt_m),
        ))
    }
}
