//! Scoring a SITL run from what actually crossed the socket: every VISION_POSITION_ESTIMATE
//! the simulated vehicle received, against the truth at the frame's capture time, in the
//! vehicle's EKF-origin NED frame. Pure: the caller supplies the truth as a function.
//!
//! The figures are the DESIGN.md §4 "replay/sim JSON": `metrics`, `first_estimate_s`,
//! `coverage`, `sent_while_good`, `rate_hz`, `latency_ms`. [`score_vehicle`] scores what the
//! vehicle made of them: its EKF model's own estimate against the truth
//! ([`VehicleEstimateScore`]).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::ekf3_model::{Ekf3Log, PositionReset, ResetCause};
use super::vehicle::ReceivedVision;
use super::world::FrameTruth;
use crate::geo::Geodetic;
use crate::regress::metrics::{metrics, percentile, Metrics};

/// Capture → on-the-socket latency, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LatencyFigures {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// The scores of one SITL run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunScore {
    /// Estimates received against the truth (EKF-origin NED, metres).
    pub metrics: Metrics,
    /// Outage start → first estimate received, seconds (`None`: none arrived).
    pub first_estimate_s: Option<f64>,
    /// Share of outage frames with a visible drone that produced a received estimate.
    pub coverage: f64,
    /// Estimates received while GNSS was good (outside outages and their recovery tails).
    pub sent_while_good: u64,
    /// Estimates received in the `recover_after_s` tail after an outage ended (the bridge
    /// keeps sending until it trusts GNSS again; by design, not counted as a fault).
    pub sent_in_recovery: u64,
    /// Estimates per second of outage time in which they flowed (first to last), Hz.
    pub rate_hz: f64,
    /// Frame capture → message received by the vehicle, ms.
    pub latency_ms: LatencyFigures,
    /// Frames the camera delivered inside outages with the drone visible.
    pub outage_frames: u64,
    /// Estimates received in total.
    pub received: u64,
    /// The integrity figures: estimates off the truth by more than what their σ allows.
    pub integrity: IntegrityScore,
}

/// How far off the worst estimates were, and whether their σ said so.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct IntegrityScore {
    /// Largest 3D error of a received estimate, metres.
    pub max_error_m: f64,
    /// Estimates with an axis off by more than max(5 m, 4σ of that axis): positions that are
    /// not the drone's, as the autopilot would take them.
    pub violations: u64,
    /// Share of per-axis errors inside ±1.96σ (n, e, d): 95 % when σ means what it says.
    pub sigma_coverage: [f64; 3],
}

/// Floor of the integrity bound, metres: an estimate this close to the truth is the drone's,
/// whatever its σ.
pub const VIOLATION_FLOOR_M: f64 = 5.0;
/// σ multiple of the integrity bound.
pub const VIOLATION_SIGMAS: f64 = 4.0;

/// Whether an estimate with error `e` and per-axis σ `sigma` (metres) is not the drone's.
pub fn is_violation(e: &Vector3<f64>, sigma: &[f64; 3]) -> bool {
    (0..3).any(|k| e[k].abs() > VIOLATION_FLOOR_M.max(VIOLATION_SIGMAS * sigma[k]))
}

/// What to score.
pub struct ScoreInput<'a> {
    /// Everything the vehicle received, in order.
    pub vision: &'a [ReceivedVision],
    /// Bridge monotonic µs of vehicle time 0 (both share a clock in SITL).
    pub start_monotonic_us: u64,
    /// Outage windows, vehicle seconds.
    pub outages: &'a [(f64, f64)],
    /// The bridge's GNSS recovery hysteresis, seconds.
    pub recover_after_s: f64,
    /// The frames the camera delivered: `t_us` the capture stamp on the bridge's monotonic
    /// clock (what VISION_POSITION_ESTIMATE.usec carries), `t_s` vehicle seconds.
    pub frames: &'a [FrameTruth],
}

fn in_windows(w: &[(f64, f64)], t: f64) -> Option<usize> {
    w.iter().position(|&(a, b)| t >= a && t < b)
}

/// Score a run. `truth(t_s, origin)`: the true position at vehicle second `t_s` in the
/// NED frame of EKF origin `origin` (`None` where the truth is unknown, e.g. a log gap).
pub fn score(
    input: &ScoreInput,
    truth: impl Fn(f64, Geodetic) -> Option<Vector3<f64>>,
) -> RunScore {
    let capture_s = |v: &ReceivedVision| (v.usec as f64 - input.start_monotonic_us as f64) * 1e-6;
    let mut est = Vec::new();
    let mut tru = Vec::new();
    let mut latency = Vec::new();
    let (mut good, mut tail) = (0u64, 0u64);
    let mut integrity = IntegrityScore::default();
    let mut inside = [0u64; 3];
    for v in input.vision {
        let rx_s = v.t_us as f64 * 1e-6;
        latency.push((rx_s - capture_s(v)) * 1e3);
        if in_windows(input.outages, rx_s).is_none() {
            let after_end = input
                .outages
                .iter()
                .any(|&(_, b)| rx_s >= b && rx_s < b + input.recover_after_s + 1.0);
            if after_end {
                tail += 1;
            } else {
                good += 1;
            }
        }
        if let Some(t) = v.origin.and_then(|o| truth(capture_s(v), o)) {
            let e = v.position_ned_m - t;
            let sigma = v.sigma_m();
            integrity.max_error_m = integrity.max_error_m.max(e.norm());
            integrity.violations += is_violation(&e, &sigma) as u64;
            for k in 0..3 {
                inside[k] += (e[k].abs() <= 1.96 * sigma[k]) as u64;
            }
            est.push(v.position_ned_m);
            tru.push(t);
        }
    }
    let first_estimate_s = input.outages.first().and_then(|&(a, b)| {
        input
            .vision
            .iter()
            .map(|v| v.t_us as f64 * 1e-6)
            .find(|&t| t >= a && t < b)
            .map(|t| t - a)
    });
    let mut sent: Vec<u64> = input.vision.iter().map(|v| v.usec).collect();
    sent.sort_unstable();
    let outage_frames: Vec<&FrameTruth> = input
        .frames
        .iter()
        .filter(|f| f.visible && in_windows(input.outages, f.t_s).is_some())
        .collect();
    let covered = outage_frames
        .iter()
        .filter(|f| sent.binary_search(&(f.t_us as u64)).is_ok())
        .count();
    let in_outage: Vec<f64> = input
        .vision
        .iter()
        .map(|v| v.t_us as f64 * 1e-6)
        .filter(|&t| in_windows(input.outages, t).is_some())
        .collect();
    let rate_hz = match (in_outage.first(), in_outage.last()) {
        (Some(a), Some(b)) if b > a => (in_outage.len() - 1) as f64 / (b - a),
        _ => 0.0,
    };
    RunScore {
        metrics: metrics(&est, &tru, None),
        first_estimate_s,
        coverage: covered as f64 / outage_frames.len().max(1) as f64,
        sent_while_good: good,
        sent_in_recovery: tail,
        rate_hz,
        latency_ms: LatencyFigures {
            p50: percentile(&latency, 0.5),
            p99: percentile(&latency, 0.99),
            max: latency.iter().copied().fold(0.0, f64::max),
        },
        outage_frames: outage_frames.len() as u64,
        received: input.vision.len() as u64,
        integrity: IntegrityScore {
            sigma_coverage: inside.map(|n| n as f64 / est.len().max(1) as f64),
            ..integrity
        },
    }
}

/// What the vehicle's own estimate (its EKF3 model) did: position against the truth during
/// the outages, and what the EKF did with the estimates over the whole run.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct VehicleEstimateScore {
    /// Reported estimates (10 Hz) scored: those inside outage windows.
    pub samples: u64,
    /// Horizontal and vertical error p95, and the largest horizontal error, m.
    pub horizontal_p95_m: f64,
    pub vertical_p95_m: f64,
    pub horizontal_max_m: f64,
    /// ExtNav samples fused, and rejected by the position innovation gate (EK3_POS_I_GATE).
    pub extnav_fused: u64,
    pub gate_rejections: u64,
    /// Most gate rejections within one second (a storm: the EKF refusing a stream).
    pub max_rejections_per_s: u64,
    /// Dropped at intake: NaN position; closer than 20 ms to the previous sample.
    pub extnav_dropped_nan: u64,
    pub extnav_dropped_fast: u64,
    /// Every position reset (when, why, how far it moved the estimate), and the largest, m.
    pub resets: Vec<PositionReset>,
    pub largest_reset_m: f64,
    /// `posTimeout` raised (7 s without a passing position), Copter EKF failsafes, AID_NONE.
    pub pos_timeouts: u64,
    pub failsafes: u64,
    pub aiding_stopped: u64,
    /// Yaw samples stored from the messages, fused (yaw source ExtNav), and the largest heading
    /// error a fused one carried, degrees.
    pub yaw_stored: u64,
    pub yaw_fused: u64,
    pub yaw_fused_max_error_deg: f64,
    /// NaNs that reached ArduPilot's `constrain_float` (each an internal error).
    pub internal_errors: u64,
}

impl VehicleEstimateScore {
    /// Resets of one cause.
    pub fn resets_of(&self, cause: ResetCause) -> usize {
        self.resets.iter().filter(|r| r.cause == cause).count()
    }
}

/// Score the EKF logs of a run (one per boot) against `truth(t_s)` (site NED), the position
/// errors inside `outages` (vehicle seconds) only.
pub fn score_vehicle(
    logs: &[&Ekf3Log],
    outages: &[(f64, f64)],
    truth: impl Fn(f64) -> Vector3<f64>,
) -> VehicleEstimateScore {
    let mut s = VehicleEstimateScore::default();
    let (mut h, mut v) = (Vec::new(), Vec::new());
    let mut rejected = Vec::new();
    for log in logs {
        for (t_us, p, _) in &log.track {
            let t = *t_us as f64 * 1e-6;
            if in_windows(outages, t).is_some() {
                let e = p - truth(t);
                h.push(e.xy().norm());
                v.push(e.z.abs());
            }
        }
        s.extnav_fused += log.extnav_fused;
        rejected.extend(log.extnav_rejected_us.iter().copied());
        s.extnav_dropped_nan += log.extnav_dropped_nan;
        s.extnav_dropped_fast += log.extnav_dropped_fast;
        s.resets.extend(log.resets.iter().copied());
        s.pos_timeouts += log.pos_timeouts_us.len() as u64;
        s.failsafes += log.failsafes_us.len() as u64;
        s.aiding_stopped += log.aiding_stopped_us.len() as u64;
        s.yaw_stored += log.yaw_stored;
        s.yaw_fused += log.yaw_fused;
        s.yaw_fused_max_error_deg = s
            .yaw_fused_max_error_deg
            .max(log.yaw_fused_max_error_rad.to_degrees());
        s.internal_errors += log.internal_errors;
    }
    rejected.sort_unstable();
    s.gate_rejections = rejected.len() as u64;
    s.max_rejections_per_s = (0..rejected.len())
        .map(|i| rejected[i..].partition_point(|&t| t < rejected[i] + 1_000_000) as u64)
        .max()
        .unwrap_or(0);
    s.samples = h.len() as u64;
    s.horizontal_p95_m = percentile(&h, 0.95);
    s.vertical_p95_m = percentile(&v, 0.95);
    s.horizontal_max_m = h.iter().copied().fold(0.0, f64::max);
    s.largest_reset_m = s.resets.iter().map(|r| r.moved_m).fold(0.0, f64::max);
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vision(t_us: u64, usec: u64, x: f64) -> ReceivedVision {
        ReceivedVision {
            t_us,
            sender: (1, 197),
            usec,
            position_ned_m: Vector3::new(x, 0.0, -5.0),
            attitude_rad: [0.0; 3],
            covariance: [0.0; 21],
            reset_counter: 0,
            in_outage: true,
            origin: Some(Geodetic::new(47.0, 8.0, 400.0)),
            source_set: 1,
        }
    }

    #[test]
    fn scores_what_arrived_against_the_truth_at_capture_time() {
        let start = 1_000_000_000u64;
        // Outage 10–20 s; frames every 40 ms from 9 to 20 s, all visible.
        let frames: Vec<FrameTruth> = (225..500)
            .map(|k| FrameTruth {
                t_us: (start + k * 40_000) as i64,
                t_s: k as f64 * 0.04,
                visible: true,
                drone_px: None,
                nearest_bird_px: None,
            })
            .collect();
        // Estimates for every frame from 10.2 s on, received 3 ms after capture, 0.5 m off;
        // one stray estimate at 5 s (GNSS good) and one at 21 s (recovery tail).
        let mut v: Vec<ReceivedVision> = frames
            .iter()
            .filter(|f| f.t_s >= 10.2)
            .map(|f| vision(f.t_us as u64 - start + 3_000, f.t_us as u64, f.t_s + 0.5))
            .collect();
        v.insert(0, vision(5_000_000, start + 4_990_000, 5.0));
        v.push(vision(21_000_000, start + 20_990_000, 21.0));
        let input = ScoreInput {
            vision: &v,
            start_monotonic_us: start,
            outages: &[(10.0, 20.0)],
            recover_after_s: 10.0,
            frames: &frames,
        };
        let s = score(&input, |t, _| Some(Vector3::new(t, 0.0, -5.0)));
        assert_eq!(s.sent_while_good, 1);
        assert_eq!(s.sent_in_recovery, 1);
        assert!((s.first_estimate_s.unwrap() - 0.203).abs() < 1e-6);
        assert_eq!(s.outage_frames, 250);
        assert!((s.coverage - 245.0 / 250.0).abs() < 1e-9, "{}", s.coverage);
        assert!((s.rate_hz - 25.0).abs() < 0.01, "{}", s.rate_hz);
        assert!((s.latency_ms.p50 - 3.0).abs() < 1e-6);
        // The good-time stray is scored too (0 m off); the rest 0.5 m.
        assert!((s.metrics.axes.n.mean - 0.5).abs() < 0.01);
    }

    #[test]
    fn nothing_received_scores_zero_coverage_and_no_first_estimate() {
        let frames = [FrameTruth {
            t_us: 10,
            t_s: 1.0,
            visible: true,
            drone_px: None,
            nearest_bird_px: None,
        }];
        let input = ScoreInput {
            vision: &[],
            start_monotonic_us: 0,
            outages: &[(0.0, 2.0)],
            recover_after_s: 10.0,
            frames: &frames,
        };
        let s = score(&input, |_, _| None);
        assert_eq!(s.first_estimate_s, None);
        assert_eq!(s.coverage, 0.0);
        assert_eq!(s.metrics.samples, 0);
    }

    #[test]
    fn the_vehicle_is_scored_inside_outages_and_rejection_storms_are_counted() {
        let truth = |t: f64| Vector3::new(t, 0.0, -5.0);
        let log = Ekf3Log {
            // 1 m off east outside the outage, 0.5 m inside, and one 2 m sample inside.
            track: (0..100u64)
                .map(|k| {
                    let t = k as f64 * 0.1;
                    let off = match k {
                        50 => 2.0,
                        _ if t >= 4.0 => 0.5,
                        _ => 1.0,
                    };
                    (
                        k * 100_000,
                        truth(t) + Vector3::new(0.0, off, 0.1),
                        Vector3::zeros(),
                    )
                })
                .collect(),
            // Three rejections within 0.5 s, one alone later.
            extnav_rejected_us: vec![5_000_000, 5_200_000, 5_500_000, 8_000_000],
            resets: vec![PositionReset {
                t_us: 4_000_000,
                cause: ResetCause::SourceToExtNav,
                moved_m: 1.5,
            }],
            ..Ekf3Log::default()
        };
        let s = score_vehicle(&[&log], &[(4.0, 10.0)], truth);
        assert_eq!(s.samples, 60);
        assert!((s.horizontal_p95_m - 0.5).abs() < 1e-9, "{s:?}");
        assert!((s.horizontal_max_m - 2.0).abs() < 1e-9);
        assert!((s.vertical_p95_m - 0.1).abs() < 1e-9);
        assert_eq!((s.gate_rejections, s.max_rejections_per_s), (4, 3));
        assert_eq!(s.resets_of(ResetCause::SourceToExtNav), 1);
        assert!((s.largest_reset_m - 1.5).abs() < 1e-12);
    }
}
