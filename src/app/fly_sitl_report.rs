//! What `fly-sitl` reports: the `--json` object (also `mission.json`) and its text form.

use serde::Serialize;

use crate::mission::machine::MissionTimes;
use crate::mission::MissionScore;

/// The `--json` object and `mission.json`.
#[derive(Debug, Serialize)]
pub struct FlyReport {
    pub scenario: String,
    pub with_bridge: bool,
    pub finished: String,
    pub pad_ned_m: [f64; 3],
    pub pad_from_camera_m: f64,
    pub approach_length_m: f64,
    pub home: [f64; 3],
    #[serde(flatten)]
    pub score: MissionScore,
    pub collection_frames: u64,
    pub collection_tracked: u64,
    pub bridge_frames: u64,
    pub bridge_tracked: u64,
    pub times: Times,
    pub events: Vec<(f64, String)>,
    pub interrupted: bool,
}

/// [`MissionTimes`] as JSON, s from the start.
#[derive(Debug, Serialize)]
pub struct Times {
    pub armed_s: Option<f64>,
    pub recording_s: Option<(f64, f64)>,
    pub gps_cut_s: Option<f64>,
    pub gps_cut_confirmed_s: Option<f64>,
    pub approach_s: Option<f64>,
    pub land_s: Option<f64>,
    pub disarmed_s: Option<f64>,
}

impl From<MissionTimes> for Times {
    fn from(t: MissionTimes) -> Times {
        Times {
            armed_s: t.armed_s,
            recording_s: t.recording,
            gps_cut_s: t.gps_cut_s,
            gps_cut_confirmed_s: t.gps_cut_confirmed_s,
            approach_s: t.approach_s,
            land_s: t.land_s,
            disarmed_s: t.disarmed_s,
        }
    }
}

fn fmt(v: Option<f64>, unit: &str) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.2} {unit}"))
}

pub fn print_report(r: &FlyReport) {
    let s = &r.score;
    println!(
        "fly-sitl {}: {} ({})",
        r.scenario,
        if r.with_bridge {
            "landing on the camera's estimates"
        } else {
            "control run without the bridge"
        },
        r.finished
    );
    println!(
        "  pad {:.1} m from the camera, approach {:.1} m; GPS cut {} before the disarm",
        r.pad_from_camera_m,
        r.approach_length_m,
        fmt(s.cut_to_disarm_s, "s")
    );
    println!(
        "  touchdown (truth) {} from the pad | EKF vs truth in the outage: horizontal p95 {}, max {} ({} samples)",
        fmt(s.touchdown_error_m, "m"),
        fmt(s.ekf_horizontal_p95_m, "m"),
        fmt(s.ekf_horizontal_max_m, "m"),
        s.ekf_samples_in_outage
    );
    println!(
        "  EKF_STATUS_REPORT in the outage: {} reports, {} without horiz_pos_abs, {} in const_pos_mode, flags seen {:#06x}",
        s.ekf_reports_in_outage, s.ekf_no_horiz_abs, s.ekf_const_pos_mode, s.ekf_flags_union
    );
    println!(
        "  failsafes {:?} | unrequested mode changes {:?} | source-set ACKs {:?} | estimates sent {}",
        s.failsafes, s.unrequested_mode_changes, s.source_set_acks, s.estimates_sent
    );
    println!(
        "  collection {} frames ({} tracked) | bridge {} frames ({} tracked)",
        r.collection_frames, r.collection_tracked, r.bridge_frames, r.bridge_tracked
    );
}
