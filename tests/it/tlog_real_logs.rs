//! Optional: the third-party real tlogs in `../shared/data/tlogs` (see its README). Users'
//! clones do not have them: each test then says so and passes.

use crate::common::mavpeer;

use std::collections::BTreeMap;
use std::path::PathBuf;

use groundcam::telemetry::labels::{labels_from_tlog, LabelSettings, OriginSource};
use groundcam::telemetry::tlog::{read_file, SkipReason, TlogSlice};
use groundcam::telemetry::{MavMessage, TlogReader, TlogReport};
use mavlink::Message;

fn shared_log(name: &str) -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/tlogs")
        .join(name);
    if p.exists() {
        Some(p)
    } else {
        eprintln!("skipping: {} is not present", p.display());
        None
    }
}

fn counts(path: &std::path::Path) -> (BTreeMap<String, u64>, TlogReport) {
    let data = read_file(path).unwrap();
    let mut it = TlogSlice::new(&data);
    let mut c = BTreeMap::new();
    for rec in it.by_ref() {
        *c.entry(rec.message.message_name().to_string()).or_insert(0) += 1;
    }
    (c, it.report().clone())
}

/// Our per-type counts equal pymavlink's, apart from its BAD_DATA pseudo-messages and the
/// frames whose enum fields hold values outside the dialect in messages groundcam does not
/// read (pymavlink does not check enums; the `mavlink` crate refuses them, and the report
/// lists them as undecodable; those groundcam reads are kept with a stand-in).
fn assert_counts_match_pymavlink(
    path: &std::path::Path,
    ours: &BTreeMap<String, u64>,
    report: &TlogReport,
) {
    let theirs = mavpeer::peer("counts", path);
    for (kind, n) in theirs.as_object().unwrap() {
        if kind == "BAD_DATA" {
            continue;
        }
        let id = MavMessage::message_id_from_name(kind).unwrap();
        let undecodable = report
            .skipped
            .iter()
            .filter(|s| s.reason == SkipReason::Undecodable(id))
            .count() as u64;
        assert_eq!(
            ours.get(kind).copied().unwrap_or(0) + undecodable,
            n.as_u64().unwrap(),
            "{kind} in {}",
            path.display()
        );
    }
}

fn pymavlink_count(path: &std::path::Path, kind: &str) -> u64 {
    mavpeer::peer("counts", path)[kind].as_u64().unwrap_or(0)
}

#[test]
fn ardusub_log_has_the_documented_counts() {
    let Some(path) = shared_log("ardusub_small.tlog") else {
        return;
    };
    let (c, report) = counts(&path);
    eprintln!("{}: {report}", path.display());
    assert_eq!(c["GLOBAL_POSITION_INT"], 792);
    assert_eq!(c["GPS_RAW_INT"], 528);
    assert_eq!(c["EKF_STATUS_REPORT"], 792);
    assert_eq!(c["GPS_INPUT"], 1011);
    // pymavlink also finds 4 bad frames in this log.
    assert_eq!(report.skipped_ranges, 4);
    assert_counts_match_pymavlink(&path, &c, &report);
    // Streaming gives the same.
    let streamed = TlogReader::open(&path)
        .unwrap()
        .map(|r| r.unwrap())
        .filter(|r| matches!(r.message, MavMessage::GLOBAL_POSITION_INT(_)))
        .count();
    assert_eq!(streamed, 792);
}

#[test]
fn vtol_log_has_the_documented_counts_and_rtk_fix_throughout() {
    let Some(path) = shared_log("uavlogviewer_vtol.tlog") else {
        return;
    };
    let (c, report) = counts(&path);
    eprintln!("{}: {report}", path.display());
    assert_eq!(c["GLOBAL_POSITION_INT"], 807);
    assert_eq!(c["GPS_RAW_INT"], 799);
    assert_eq!(c["SIMSTATE"], 889);
    assert_eq!(c["EKF_STATUS_REPORT"], 812);
    // ArduPlane 3.10 acknowledges SET_MODE with COMMAND_ACK.command = 11, a message id that is
    // no MAV_CMD: three valid frames the crate alone cannot decode. They are kept, with a
    // stand-in for the command (issue 15: they used to count as corrupt bytes).
    assert_eq!(report.skipped_ranges, 0, "{report}");
    assert_eq!(report.substituted, 3, "{report}");
    let (_, sub) = report.first_substitution.unwrap();
    assert_eq!((sub.field, sub.raw), ("COMMAND_ACK.command", 11));
    assert_eq!(c["COMMAND_ACK"], pymavlink_count(&path, "COMMAND_ACK"));
    assert_counts_match_pymavlink(&path, &c, &report);
    let data = read_file(&path).unwrap();
    assert!(TlogSlice::new(&data).all(|r| match r.message {
        MavMessage::GPS_RAW_INT(g) => g.fix_type as u8 == 6,
        _ => true,
    }));
}

#[test]
fn vtol_log_labels_with_default_settings() {
    let Some(path) = shared_log("uavlogviewer_vtol.tlog") else {
        return;
    };
    let (labels, _) = labels_from_tlog(&path, &LabelSettings::default(), None, None).unwrap();
    let st = &labels.stats;
    eprintln!("{st}");
    // RTK fixed throughout, MAVLink 1 (no h_acc/v_acc), no GPS_GLOBAL_ORIGIN, no vision.
    assert_eq!(st.system_id, 1);
    assert_eq!(st.origin_source, OriginSource::FirstLabel);
    assert_eq!(
        st.rejected_fix + st.rejected_accuracy + st.rejected_vision,
        0
    );
    assert_eq!(st.accepted + st.duplicates + st.rejected_no_gps, 807);
    assert!(st.accepted > 780, "{st}");
    // A plane in SITL flies a few hundred metres around; labels start at the origin.
    let max_range = labels
        .track
        .labels()
        .iter()
        .map(|l| l.ned.xy().norm())
        .fold(0.0, f64::max);
    assert!(labels.track.labels()[0].ned.norm() < 1e-9);
    assert!((100.0..5_000.0).contains(&max_range), "{max_range}");
}

#[test]
fn ardusub_log_labels_follow_the_fix_flapping() {
    let Some(path) = shared_log("ardusub_small.tlog") else {
        return;
    };
    // RTK fixed is never reached: the default rejects everything, with a clear message.
    let e = labels_from_tlog(&path, &LabelSettings::default(), None, None).unwrap_err();
    assert!(e.to_string().contains("below fix type 6"), "{e}");
    let lax = LabelSettings {
        required_fix: 3,
        ..LabelSettings::default()
    };
    let (labels, _) = labels_from_tlog(&path, &lax, None, None).unwrap();
    let st = &labels.stats;
    eprintln!("{st}");
    assert_eq!(st.origin_source, OriginSource::GpsGlobalOrigin);
    // The fix drops to NO_GPS 17 times between 79 and 151 s: those periods are rejected.
    assert!(st.rejected_fix > 0 && st.accepted > 0, "{st}");
    assert_eq!(
        st.accepted + st.duplicates + st.rejected_no_gps + st.rejected_fix,
        792
    );
}
