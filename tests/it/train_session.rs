//! `train --session`: frames and telemetry of a field session on one clock → a model placed on
//! the earth. The session is written here the way `collect` writes it: features.csv with UNIX
//! seconds, telemetry.tlog with GLOBAL_POSITION_INT / GPS_RAW_INT / GPS_GLOBAL_ORIGIN frames.

use std::process::Command;

use groundcam::features::{write_features, FeatureRow, FeatureTable};
use groundcam::geo::{GeoOrigin, LocalNed};
use groundcam::link::apm;
use groundcam::regress::Observation;
use groundcam::telemetry::tlog_writer::TlogWriter;
use groundcam::telemetry::MavMessage;
use mavlink::{MavHeader, MavlinkVersion};
use nalgebra::Vector3;

const T0_US: u64 = 1_765_000_000_000_000;

fn position(t: f64) -> Vector3<f64> {
    Vector3::new(
        50.0 + 40.0 * (0.11 * t).sin(),
        50.0 + 40.0 * (0.07 * t).cos(),
        -20.0 - 8.0 * (0.13 * t).sin(),
    )
}

fn write_session(dir: &std::path::Path, seconds: f64, fix_drop: (f64, f64)) {
    let origin = GeoOrigin::new(47.397742, 8.545594, 488.0);
    let ned = LocalNed::new(origin);
    let cam = groundcam::synth::framing_camera(
        groundcam::synth::paper_camera_position(),
        groundcam::synth::paper_bounds(),
    );
    let mut rows = Vec::new();
    let n = (seconds * 25.0) as u64;
    for k in 0..n {
        let t = k as f64 / 25.0;
        let fp = cam
            .sphere_footprint(&position(t), groundcam::synth::DRONE_RADIUS_M)
            .unwrap();
        rows.push(FeatureRow {
            t: T0_US as f64 * 1e-6 + t,
            frame: k,
            obs: Observation {
                u: fp.u.round(),
                v: fp.v.round(),
                area: fp.area.round(),
                w: None,
                h: None,
                att: None,
            },
            track: Some(1),
            ned: None,
        });
    }
    write_features(
        &dir.join("features.csv"),
        &FeatureTable {
            rows,
            has_bbox: false,
            labelled: false,
        },
    )
    .unwrap();
    let mut w = TlogWriter::create(&dir.join("telemetry.tlog")).unwrap();
    let header = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let o = apm::GPS_GLOBAL_ORIGIN_DATA {
        latitude: (origin.lat_deg * 1e7).round() as i32,
        longitude: (origin.lon_deg * 1e7).round() as i32,
        altitude: (origin.alt_m * 1e3).round() as i32,
        ..Default::default()
    };
    w.write_message(
        T0_US,
        header,
        MavlinkVersion::V2,
        &MavMessage::GPS_GLOBAL_ORIGIN(o),
    )
    .unwrap();
    for k in 0..(seconds * 10.0) as u64 {
        let t = k as f64 / 10.0;
        let t_us = T0_US + (t * 1e6) as u64;
        let fix = if (fix_drop.0..fix_drop.1).contains(&t) {
            apm::GpsFixType::GPS_FIX_TYPE_NO_FIX
        } else {
            apm::GpsFixType::GPS_FIX_TYPE_RTK_FIXED
        };
        let g = ned.geodetic(&position(t));
        let gps = apm::GPS_RAW_INT_DATA {
            time_usec: t_us,
            fix_type: fix,
            lat: (g.lat_deg * 1e7).round() as i32,
            lon: (g.lon_deg * 1e7).round() as i32,
            alt: (g.alt_m * 1e3).round() as i32,
            eph: 70,
            epv: 120,
            satellites_visible: 24,
            h_acc: 20,
            v_acc: 30,
            ..Default::default()
        };
        w.write_message(
            t_us,
            header,
            MavlinkVersion::V2,
            &MavMessage::GPS_RAW_INT(gps),
        )
        .unwrap();
        let gpi = apm::GLOBAL_POSITION_INT_DATA {
            time_boot_ms: (t * 1000.0) as u32 + 5000,
            lat: (g.lat_deg * 1e7).round() as i32,
            lon: (g.lon_deg * 1e7).round() as i32,
            alt: (g.alt_m * 1e3).round() as i32,
            relative_alt: ((g.alt_m - origin.alt_m) * 1e3).round() as i32,
            ..Default::default()
        };
        w.write_message(
            t_us + 500,
            header,
            MavlinkVersion::V2,
            &MavMessage::GLOBAL_POSITION_INT(gpi),
        )
        .unwrap();
    }
    w.flush().unwrap();
}

#[test]
fn a_collected_session_trains_a_model_with_its_origin() {
    let dir = tempfile::tempdir().unwrap();
    write_session(dir.path(), 120.0, (60.0, 70.0));
    let model = dir.path().join("site.json");
    let out = Command::new(env!("CARGO_BIN_EXE_groundcam"))
        .args([
            "train",
            "--session",
            dir.path().to_str().unwrap(),
            "--out",
            model.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("random") && stdout.contains("time-blocked"),
        "{stdout}"
    );
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&model).unwrap()).unwrap();
    assert!((file["origin"]["lat_deg"].as_f64().unwrap() - 47.397742).abs() < 1e-7);
    assert!((file["origin"]["alt_m"].as_f64().unwrap() - 488.0).abs() < 1e-3);
    // The fix drop (and its margins) leaves frames out; the rest is labelled.
    let labelled = std::fs::read_to_string(dir.path().join("site.features.csv")).unwrap();
    let rows = labelled.lines().count() - 1;
    assert!(rows > 2400 && rows < 2750, "{rows}");
    for split in ["random", "blocked"] {
        let mad = file["validation"][split]["axes"]["n"]["mad"]
            .as_f64()
            .unwrap();
        assert!(mad < 0.5, "{split}: {mad}");
    }
}

#[test]
fn a_session_without_usable_labels_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    write_session(dir.path(), 20.0, (0.0, 1e9));
    let out = Command::new(env!("CARGO_BIN_EXE_groundcam"))
        .args([
            "train",
            "--session",
            dir.path().to_str().unwrap(),
            "--out",
            dir.path().join("m.json").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("telemetry.tlog"), "{err}");
}
