//! Helpers for tests that use pymavlink (`.venv`, created by scripts/setup.sh) as the
//! independent MAVLink peer, and for comparing its view of messages with ours.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

use groundcam::telemetry::MavMessage;
use serde_json::{json, Value};

/// The venv's Python. Missing is a failure, not a skip: CI runs scripts/setup.sh.
pub fn python() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    assert!(
        p.exists(),
        "{} is missing: run scripts/setup.sh (it installs pymavlink)",
        p.display()
    );
    p
}

/// Run `tests/tlog_peer.py MODE PATH` and parse its JSON output.
pub fn peer(mode: &str, path: &Path) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/tlog_peer.py");
    let out = Command::new(python())
        .arg(script)
        .arg(mode)
        .arg(path)
        .output()
        .expect("run pymavlink peer");
    assert!(
        out.status.success(),
        "tlog_peer.py {mode} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("peer prints JSON")
}

/// pymavlink's message type name and field dict (same names and integer encodings as
/// pymavlink's `to_dict()`) for the messages the interop tests use.
pub fn fields(msg: &MavMessage) -> (&'static str, Value) {
    match msg {
        MavMessage::HEARTBEAT(m) => (
            "HEARTBEAT",
            json!({
                "type": m.mavtype as u32, "autopilot": m.autopilot as u32,
                "base_mode": m.base_mode.bits(), "custom_mode": m.custom_mode,
                "system_status": m.system_status as u32, "mavlink_version": m.mavlink_version,
            }),
        ),
        MavMessage::GLOBAL_POSITION_INT(m) => (
            "GLOBAL_POSITION_INT",
            json!({
                "time_boot_ms": m.time_boot_ms, "lat": m.lat, "lon": m.lon, "alt": m.alt,
                "relative_alt": m.relative_alt, "vx": m.vx, "vy": m.vy, "vz": m.vz, "hdg": m.hdg,
            }),
        ),
        MavMessage::GPS_RAW_INT(m) => (
            "GPS_RAW_INT",
            json!({
                "time_usec": m.time_usec, "fix_type": m.fix_type as u32, "lat": m.lat,
                "lon": m.lon, "alt": m.alt, "eph": m.eph, "epv": m.epv, "vel": m.vel,
                "cog": m.cog, "satellites_visible": m.satellites_visible,
                "alt_ellipsoid": m.alt_ellipsoid, "h_acc": m.h_acc, "v_acc": m.v_acc,
                "vel_acc": m.vel_acc, "hdg_acc": m.hdg_acc, "yaw": m.yaw,
            }),
        ),
        other => panic!("no field map for {other:?}"),
    }
}

/// Every field pymavlink reports equals ours (pymavlink's v1 dicts lack extension fields).
pub fn assert_same_fields(ours: &Value, theirs: &Value, what: &str) {
    let theirs = theirs.as_object().expect("field dict");
    for (k, v) in theirs {
        assert_eq!(
            ours.get(k),
            Some(v),
            "{what}: field {k}: ours {ours}, pymavlink {v}"
        );
    }
}
