//! The vehicle's attitude along a logged flight (its ATTITUDE messages), interpolated to frame
//! capture times so that training rows carry the attitude the bridge will have live.
//!
//! Times are tlog record times (UNIX µs, the logger's receive clock: the clock a `collect`
//! session stamps its frames with). ATTITUDE streams at 10–50 Hz, so receive jitter of a few
//! milliseconds is a fraction of a degree at landing yaw rates.

use std::path::Path;

use super::tlog::{read_file, MavMessage, TlogRecord, TlogSlice};
use crate::error::Result;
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
    /// The ATTITUDE messages of `system` among `records`; samples are interpolated across
    /// gaps of at most `max_gap_us`. Non-finite angles are skipped.
    pub fn from_records<'a>(
        records: impl IntoIterator<Item = &'a TlogRecord>,
        system: u8,
        max_gap_us: i64,
    ) -> AttitudeTrack {
        let mut samples: Vec<(i64, Attitude)> = records
            .into_iter()
            .filter(|r| r.header.system_id as u64 == system as u64)
            .filter_map(|r| match &r.message {
                MavMessage::ATTITUDE(a) => {
                    let att = Attitude {
                        roll: a.roll as f64,
                        pitch: a.pitch as f64,
                        yaw: a.yaw as f64,
                    };
                    [att.roll, att.pitch, att.yaw]
                        .iter()
                        .all(|x| x.is_finite())
                        .then_some((r.t_us.min(i64::MAX as u64) as i64, att))
                }
                _ => None,
            })
            .collect();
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

/// The attitude track of `system` in the tlog at `path`.
pub fn attitude_from_tlog(path: &Path, system: u8, max_gap_us: i64) -> Result<AttitudeTrack> {
    let data = read_file(path)?;
    let records: Vec<TlogRecord> = TlogSlice::new(&data).collect();
    Ok(AttitudeTrack::from_records(&records, system, max_gap_us))
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::MavHeader;
    use mavlink::MavlinkVersion;

    fn rec(t_us: u64, system: u8, yaw: f32) -> TlogRecord {
        TlogRecord {
            t_us,
            offset: 0,
            len: 0,
            version: MavlinkVersion::V2,
            signed: false,
            header: MavHeader {
                system_id: system.into(),
                component_id: 1,
                sequence: 0,
            },
            message: MavMessage::ATTITUDE(mavlink::dialects::ardupilotmega::ATTITUDE_DATA {
                time_boot_ms: 0,
                roll: 0.1,
                pitch: -0.2,
                yaw,
                rollspeed: 0.0,
                pitchspeed: 0.0,
                yawspeed: 0.0,
            }),
        }
    }

    #[test]
    fn interpolates_yaw_the_short_way_and_never_extrapolates_or_bridges_gaps() {
        let recs = [
            rec(1_000_000, 1, 3.0),
            rec(1_100_000, 1, -3.0),
            rec(1_100_000, 2, 0.0),
            rec(3_000_000, 1, 0.0),
        ];
        let track = AttitudeTrack::from_records(&recs, 1, 500_000);
        assert_eq!(track.len(), 3);
        let mid = track.at(1_050_000).unwrap();
        // 3.0 → −3.0 crosses ±π: the midpoint is π, not 0.
        assert!(
            (mid.yaw.abs() - std::f64::consts::PI).abs() < 1e-6,
            "{}",
            mid.yaw
        );
        assert!((mid.roll - 0.1).abs() < 1e-6 && (mid.pitch + 0.2).abs() < 1e-6);
        assert_eq!(track.at(1_000_000).unwrap().yaw as f32, 3.0);
        assert!(track.at(999_999).is_none());
        assert!(
            track.at(2_000_000).is_none(),
            "a 1.9 s gap is not interpolated"
        );
        assert!(track.at(3_000_001).is_none());
    }
}
