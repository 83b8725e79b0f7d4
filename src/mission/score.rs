//! What a mission did, scored from the simulator's truth (pure).
//!
//! Inputs are what the edge recorded on its link, each stamped with its receipt time (s of
//! the edge's clock): the truth (SIM_STATE), the vehicle's own estimate (GLOBAL_POSITION_INT),
//! EKF_STATUS_REPORT flags, STATUSTEXT, and the mission's own events and times. Positions are
//! site NED metres.

use nalgebra::Vector3;
use serde::Serialize;

use super::machine::{MissionEvent, MissionTimes};

/// EKF_STATUS_REPORT flag bits (MAVLink EKF_STATUS_FLAGS).
pub const EKF_POS_HORIZ_ABS: u16 = 16;
pub const EKF_CONST_POS_MODE: u16 = 128;
pub const EKF_GPS_GLITCH: u16 = 32768;

/// What the edge recorded.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    /// (t, truth position).
    pub truth: Vec<(f64, Vector3<f64>)>,
    /// (t, the vehicle's estimate).
    pub estimate: Vec<(f64, Vector3<f64>)>,
    /// (t, EKF_STATUS_REPORT flags).
    pub ekf_flags: Vec<(f64, u16)>,
    /// (t, severity, text).
    pub statustext: Vec<(f64, u8, String)>,
    /// (t, result) of each COMMAND_ACK to MAV_CMD_SET_EKF_SOURCE_SET on the bridge's link.
    pub source_set_acks: Vec<(f64, String)>,
    /// VISION_POSITION_ESTIMATE the bridge sent.
    pub estimates_sent: u64,
}

/// The figures of one mission.
#[derive(Debug, Clone, Default, Serialize)]
pub struct MissionScore {
    /// Horizontal distance of the truth at the disarm from the pad, m.
    pub touchdown_error_m: Option<f64>,
    /// The truth at the disarm, site NED m.
    pub touchdown_ned_m: Option<[f64; 3]>,
    /// From the GPS cut (first PARAM_SET) to the disarm, s.
    pub cut_to_disarm_s: Option<f64>,
    /// The vehicle's horizontal estimate against the truth from the cut to the disarm, m.
    pub ekf_horizontal_p95_m: Option<f64>,
    pub ekf_horizontal_max_m: Option<f64>,
    pub ekf_samples_in_outage: usize,
    /// EKF_STATUS_REPORT in the outage: reports, reports without a horizontal absolute
    /// position, reports in constant-position mode, the flags or-ed together.
    pub ekf_reports_in_outage: usize,
    pub ekf_no_horiz_abs: usize,
    pub ekf_const_pos_mode: usize,
    pub ekf_flags_union: u16,
    /// STATUSTEXT containing "failsafe" (case-insensitive), with their times.
    pub failsafes: Vec<(f64, String)>,
    /// Mode changes the mission did not ask for.
    pub unrequested_mode_changes: Vec<(f64, String)>,
    /// Source-set switch acknowledgements on the bridge's link.
    pub source_set_acks: Vec<(f64, String)>,
    pub estimates_sent: u64,
}

/// Linear interpolation of the truth at `t` (held at the ends); `None` without any.
pub fn truth_at(truth: &[(f64, Vector3<f64>)], t: f64) -> Option<Vector3<f64>> {
    let i = truth.partition_point(|s| s.0 <= t);
    match (i.checked_sub(1).map(|j| truth[j]), truth.get(i)) {
        (Some(a), Some(b)) if b.0 > a.0 => {
            let w = (t - a.0) / (b.0 - a.0);
            Some(a.1 + (b.1 - a.1) * w)
        }
        (Some(a), _) => Some(a.1),
        (None, Some(b)) => Some(b.1),
        (None, None) => None,
    }
}

/// The 95th percentile (nearest rank) of `v`.
fn p95(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let rank = ((0.95 * v.len() as f64).ceil() as usize).clamp(1, v.len());
    Some(v[rank - 1])
}

/// Score `rec` against `pad` (site NED) with the mission's `times` and `events`.
pub fn score_mission(
    rec: &Recording,
    times: &MissionTimes,
    events: &[MissionEvent],
    pad: Vector3<f64>,
) -> MissionScore {
    let mut s = MissionScore {
        failsafes: rec
            .statustext
            .iter()
            .filter(|m| m.2.to_ascii_lowercase().contains("failsafe"))
            .map(|m| (m.0, m.2.clone()))
            .collect(),
        unrequested_mode_changes: events
            .iter()
            .filter(|e| e.what.starts_with("unrequested"))
            .map(|e| (e.t_s, e.what.clone()))
            .collect(),
        source_set_acks: rec.source_set_acks.clone(),
        estimates_sent: rec.estimates_sent,
        ..MissionScore::default()
    };
    if let Some(t) = times.disarmed_s {
        if let Some(p) = truth_at(&rec.truth, t) {
            s.touchdown_error_m = Some((p - pad).xy().norm());
            s.touchdown_ned_m = Some([p.x, p.y, p.z]);
        }
    }
    let Some(cut) = times.gps_cut_s else {
        return s;
    };
    let end = times.disarmed_s.unwrap_or(f64::INFINITY);
    s.cut_to_disarm_s = times.disarmed_s.map(|d| d - cut);
    let inside = |t: f64| t >= cut && t <= end;
    let errors: Vec<f64> = rec
        .estimate
        .iter()
        .filter(|e| inside(e.0))
        .filter_map(|e| truth_at(&rec.truth, e.0).map(|t| (e.1 - t).xy().norm()))
        .collect();
    s.ekf_samples_in_outage = errors.len();
    s.ekf_horizontal_max_m = errors.iter().copied().reduce(f64::max);
    s.ekf_horizontal_p95_m = p95(errors);
    for &(_, f) in rec.ekf_flags.iter().filter(|e| inside(e.0)) {
        s.ekf_reports_in_outage += 1;
        s.ekf_no_horiz_abs += (f & EKF_POS_HORIZ_ABS == 0) as usize;
        s.ekf_const_pos_mode += (f & EKF_CONST_POS_MODE != 0) as usize;
        s.ekf_flags_union |= f;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(n: usize, f: impl Fn(f64) -> Vector3<f64>) -> Vec<(f64, Vector3<f64>)> {
        (0..n).map(|i| i as f64 * 0.1).map(|t| (t, f(t))).collect()
    }

    #[test]
    fn touchdown_and_the_estimate_are_scored_against_the_interpolated_truth() {
        let pad = Vector3::new(12.0, 4.0, 0.0);
        let rec = Recording {
            truth: line(300, |t| Vector3::new(12.0 + 0.01 * t, 4.0, 0.0)),
            // Estimates halfway between truth samples, 0.3 m east of the truth; one 2 m off.
            estimate: (0..290)
                .map(|i| {
                    let t = i as f64 * 0.1 + 0.05;
                    let off = if i == 200 { 2.0 } else { 0.3 };
                    (t, Vector3::new(12.0 + 0.01 * t, 4.0 + off, 0.0))
                })
                .collect(),
            ekf_flags: vec![(5.0, 0x3ff), (20.0, 0x3ff & !16), (40.0, 0x3ff)],
            statustext: vec![(21.0, 2, "EKF Failsafe: changed to LAND Mode".into())],
            ..Recording::default()
        };
        let times = MissionTimes {
            gps_cut_s: Some(10.0),
            disarmed_s: Some(25.0),
            ..MissionTimes::default()
        };
        let s = score_mission(&rec, &times, &[], pad);
        assert!((s.touchdown_error_m.unwrap() - 0.25).abs() < 1e-9);
        assert!((s.cut_to_disarm_s.unwrap() - 15.0).abs() < 1e-9);
        assert_eq!(s.ekf_samples_in_outage, 150);
        assert!((s.ekf_horizontal_p95_m.unwrap() - 0.3).abs() < 1e-9);
        assert!((s.ekf_horizontal_max_m.unwrap() - 2.0).abs() < 1e-9);
        assert_eq!((s.ekf_reports_in_outage, s.ekf_no_horiz_abs), (1, 1));
        assert_eq!(s.failsafes.len(), 1);
    }

    #[test]
    fn without_a_cut_nothing_is_scored_over_an_outage() {
        let s = score_mission(
            &Recording::default(),
            &MissionTimes::default(),
            &[],
            Vector3::zeros(),
        );
        assert!(s.ekf_horizontal_p95_m.is_none() && s.touchdown_error_m.is_none());
    }
}
