//! What the bridge reports: per-second status lines and the run's totals.

use serde::Serialize;

use crate::integrity::RefusalCounts;
use crate::link::{GnssState, LinkStats};
use crate::regress::metrics::percentile;

/// Latency figures, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LatencyMs {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
    pub samples: usize,
}

impl LatencyMs {
    /// From samples in µs.
    pub fn from_us(samples: &[u64]) -> LatencyMs {
        if samples.is_empty() {
            return LatencyMs::default();
        }
        let v: Vec<f64> = samples.iter().map(|&x| x as f64 / 1000.0).collect();
        LatencyMs {
            p50: percentile(&v, 0.5),
            p99: percentile(&v, 0.99),
            max: v.iter().copied().fold(0.0, f64::max),
            samples: v.len(),
        }
    }
}

/// Counters of one status interval.
#[derive(Debug, Clone, Default)]
pub struct Interval {
    pub frames: u64,
    pub tracked: u64,
    pub sent: u64,
    pub latency_us: Vec<u64>,
    pub process_us: Vec<u64>,
}

/// The per-second status line: fps, track state, GNSS state, estimates sent, link state,
/// frame-to-send latency.
pub fn status_line(
    interval_s: f64,
    iv: &Interval,
    track: Option<u64>,
    gnss: GnssState,
    total_sent: u64,
    refused: &RefusalCounts,
    link: &LinkStats,
) -> String {
    let lat = LatencyMs::from_us(&iv.latency_us);
    let proc_ms = LatencyMs::from_us(&iv.process_us);
    let track = match track {
        Some(id) => format!("track {id}"),
        None => "no track".to_string(),
    };
    let latency = if lat.samples > 0 {
        format!("latency p50 {:.1} ms p99 {:.1} ms", lat.p50, lat.p99)
    } else {
        "latency -".to_string()
    };
    format!(
        "{:5.1} fps ({:.1} ms/frame) | {track} ({}/{} frames) | GNSS {gnss:?} | sent {} ({} total) | refused {} ({}) | link {:?} ({} garbage bytes, {} CRC errors) | {latency}",
        iv.frames as f64 / interval_s.max(1e-9),
        proc_ms.p50,
        iv.tracked,
        iv.frames,
        iv.sent,
        total_sent,
        refused.total(),
        refused.summary(),
        link.state,
        link.garbage_bytes,
        link.crc_errors,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_percentiles_in_ms() {
        let l = LatencyMs::from_us(&[1000, 2000, 3000, 4000, 100_000]);
        assert_eq!(l.p50, 3.0);
        assert_eq!(l.max, 100.0);
        assert_eq!(l.samples, 5);
        assert_eq!(LatencyMs::from_us(&[]).samples, 0);
    }
}
