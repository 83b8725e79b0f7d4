//! The vehicle's attitude along a logged flight (its ATTITUDE messages, gathered with the
//! labels by [`super::labels`]), interpolated to frame capture times so that training rows
//! carry the attitude the bridge will have live.
//!
//! Times are tlog record times (UNIX µs, the logger's receive clock: the clock a `collect`
//! session stamps its frames with). ATTITUDE streams at 10–50 Hz, so receive jitter of a few
//! milliseconds is a fraction of a degree at landing yaw rates.

use crate::regress::Attitude;

/// Attitude samples of one vehicle, in time order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AttitudeTrack {
    t_us: Vec<i64>,
    att: Vec<Attitude>,
    /// Longest gap interpolated across, µs.
    max_gap_us: i64,
}

impl AttitudeTrack {
    /// A track of `samples` (receive µs, attitude), interpolated across gaps of at most
    /// `max_gap_us`. Order does not matter; of samples with the same time the first is kept.
    pub fn new(mut samples: Vec<(i64, Attitude)>, max_gap_us: i64) -> AttitudeTrack {
        samples.sort_by_key(|s| s.0);
        samples.dedup_by_key(|s| s.0);
        AttitudeTrack {
            t_us: samples.iter().map(|s| s.0).collect(),
            att: samples.iter().map(|s| s.1).collect(),
            max_gap_us,
        }
    }

    /// Samples held.
    pub fn len(&self) -> usize {
        self.t_us.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t_us.is_empty()
    }

    /// The attitude at `t_us`, interpolated between the samples around it (yaw the short way
    /// round); None before the first sample, after the last, or inside a longer gap.
    pub fn at(&self, t_us: i64) -> Option<Attitude> {
        let i = self.t_us.partition_point(|&t| t < t_us);
        if i < self.t_us.len() && self.t_us[i] == t_us {
            return Some(self.att[i]);
        }
        if i == 0 || i == self.t_us.len() {
            return None;
        }
        let (t0, t1) = (self.t_us[i - 1], self.t_us[i]);
        if t1 - t0 > self.max_gap_us {
            return None;
        }
        let f = (t_us - t0) as f64 / (t1 - t0) as f64;
        let (a, b) = (self.att[i - 1], self.att[i]);
        let lerp = |x: f64, y: f64| x + f * (y - x);
        let dyaw = wrap_pi(b.yaw - a.yaw);
        Some(Attitude {
            roll: lerp(a.roll, b.roll),
            pitch: lerp(a.pitch, b.pitch),
            yaw: wrap_pi(a.yaw + f * dyaw),
        })
    }
}

/// Angle wrapped to (−π, π].
fn wrap_pi(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = a - t * (a / t).round();
    if w <= -std::f64::consts::PI {
        w + t
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(yaw: f64) -> Attitude {
        Attitude {
            roll: 0.1,
            pitch: -0.2,
            yaw,
        }
    }

    #[test]
    fn interpolates_yaw_the_short_way_and_never_extrapolates_or_bridges_gaps() {
        let track = AttitudeTrack::new(
            vec![
                (1_100_000, at(-3.0)),
                (1_000_000, at(3.0)),
                (1_000_000, at(1.0)),
                (3_000_000, at(0.0)),
            ],
            500_000,
        );
        assert_eq!(track.len(), 3);
        let mid = track.at(1_050_000).unwrap();
        // 3.0 → −3.0 crosses ±π: the midpoint is π, not 0.
        assert!(
            (mid.yaw.abs() - std::f64::consts::PI).abs() < 1e-6,
            "{}",
            mid.yaw
        );
        assert!((mid.roll - 0.1).abs() < 1e-6 && (mid.pitch + 0.2).abs() < 1e-6);
        assert_eq!(track.at(1_000_000).unwrap().yaw, 3.0);
        assert!(track.at(999_999).is_none());
        assert!(
            track.at(2_000_000).is_none(),
            "a 1.9 s gap is not interpolated"
        );
        assert!(track.at(3_000_001).is_none());
    }
}
