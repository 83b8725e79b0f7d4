//! tlog interoperability with pymavlink, the independent peer: pymavlink writes (as MAVProxy
//! does) and groundcam reads exactly; groundcam writes and pymavlink's tlog reader
//! (`mavutil.mavlink_connection`) reads the same content back.

use crate::common::mavpeer;

use groundcam::telemetry::tlog::{read_file, TlogSlice};
use groundcam::telemetry::{FlushPolicy, MavMessage, TlogWriter};
use mavlink::dialects::ardupilotmega::{
    GpsFixType, MavAutopilot, MavModeFlag, MavState, MavType, GLOBAL_POSITION_INT_DATA,
    GPS_RAW_INT_DATA, HEARTBEAT_DATA,
};
use mavlink::{MavHeader, MavlinkVersion};
use mavpeer::{assert_same_fields, fields, peer};

#[test]
fn groundcam_reads_pymavlink_tlogs_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pymavlink.tlog");
    let written = peer("write", &path);
    let written = written.as_array().unwrap();
    assert_eq!(written.len(), 41);

    let data = read_file(&path).unwrap();
    let mut it = TlogSlice::new(&data);
    let records: Vec<_> = it.by_ref().collect();
    assert!(it.report().is_clean(), "{}", it.report());
    assert_eq!(records.len(), written.len());
    let mut versions = [0, 0];
    for (i, (rec, w)) in records.iter().zip(written).enumerate() {
        let what = format!("record {i}");
        assert_eq!(rec.t_us, w["t_us"].as_u64().unwrap(), "{what}");
        let version = match rec.version {
            MavlinkVersion::V1 => 1,
            MavlinkVersion::V2 => 2,
        };
        versions[version - 1] += 1;
        assert_eq!(version as u64, w["version"].as_u64().unwrap(), "{what}");
        assert_eq!(
            rec.header.system_id as u64,
            w["src_system"].as_u64().unwrap()
        );
        assert_eq!(
            rec.header.component_id as u64,
            w["src_component"].as_u64().unwrap()
        );
        assert_eq!(
            rec.header.sequence as u64,
            w["seq"].as_u64().unwrap(),
            "{what}"
        );
        assert_eq!(rec.signed, w.get("signed").is_some(), "{what}");
        let (kind, ours) = fields(&rec.message);
        assert_eq!(kind, w["type"].as_str().unwrap(), "{what}");
        assert_same_fields(&ours, &w["fields"], &what);
    }
    assert!(versions[0] >= 10 && versions[1] >= 10, "{versions:?}");

    // Copying the raw frames through groundcam's writer reproduces the file byte for byte.
    let mut w = TlogWriter::new(Vec::new(), "copy", FlushPolicy::EveryRecord);
    for rec in &records {
        w.write_frame(rec.t_us, &data[rec.frame_range()]).unwrap();
    }
    assert_eq!(w.into_inner().unwrap(), data);
}

/// The sequence groundcam writes: (t_us, header, version, message).
fn sequence() -> Vec<(u64, MavHeader, MavlinkVersion, MavMessage)> {
    let t0 = 1_712_345_678_901_234u64;
    let mut out = Vec::new();
    for i in 0..60u32 {
        let header = MavHeader {
            system_id: if i % 10 == 9 { 255 } else { 1 },
            component_id: if i % 10 == 9 { 190 } else { 1 },
            sequence: (i * 3 % 256) as u8,
        };
        let version = if i % 5 == 2 {
            MavlinkVersion::V1
        } else {
            MavlinkVersion::V2
        };
        let msg = match i % 3 {
            0 => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: i,
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_STANDBY,
                mavlink_version: 3,
            }),
            1 => MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: 1_000 + i * 100,
                lat: -353_629_847 + i as i32,
                lon: 1_491_649_392 - i as i32 * 3,
                alt: 587_850 + i as i32,
                relative_alt: 6_750,
                vx: -188,
                vy: 6,
                vz: 0,
                hdg: 14_037,
            }),
            _ => MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                time_usec: 608_463_000 + i as u64,
                fix_type: GpsFixType::GPS_FIX_TYPE_RTK_FIXED,
                lat: -353_629_847,
                lon: 1_491_649_392,
                alt: 587_850,
                eph: 121,
                epv: 200,
                vel: 187,
                cog: 18_282,
                satellites_visible: 10,
                alt_ellipsoid: 610_000,
                h_acc: 12 + i,
                v_acc: 30,
                vel_acc: 50,
                hdg_acc: 0,
                yaw: 0,
            }),
        };
        out.push((t0 + i as u64 * 33_333, header, version, msg));
    }
    out
}

#[test]
fn pymavlink_reads_groundcam_tlogs_with_identical_content() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("groundcam.tlog");
    let seq = sequence();
    {
        let mut w = TlogWriter::create(&path).unwrap();
        for (t, h, v, m) in &seq {
            w.write_message(*t, *h, *v, m).unwrap();
        }
    }
    let read = peer("read", &path);
    let read = read.as_array().unwrap();
    assert_eq!(
        read.len(),
        seq.len(),
        "pymavlink read {} messages",
        read.len()
    );
    for (i, ((t, h, v, m), r)) in seq.iter().zip(read).enumerate() {
        let what = format!("message {i}");
        assert_eq!(r["t_us"].as_u64().unwrap(), *t, "{what}");
        assert_eq!(
            r["src_system"].as_u64().unwrap(),
            h.system_id as u64,
            "{what}"
        );
        assert_eq!(r["src_component"].as_u64().unwrap(), h.component_id as u64);
        assert_eq!(r["seq"].as_u64().unwrap(), h.sequence as u64, "{what}");
        let (kind, mut ours) = fields(m);
        assert_eq!(r["type"].as_str().unwrap(), kind, "{what}");
        if *v == MavlinkVersion::V1 && kind == "GPS_RAW_INT" {
            // MAVLink 1 carries no extension fields: pymavlink fills them with zeros.
            for k in [
                "alt_ellipsoid",
                "h_acc",
                "v_acc",
                "vel_acc",
                "hdg_acc",
                "yaw",
            ] {
                ours[k] = 0.into();
            }
        }
        assert_same_fields(&ours, &r["fields"], &what);
    }
}
