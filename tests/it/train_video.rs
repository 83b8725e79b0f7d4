//! `train --video V --tlog T`: a rendered flight's video and a matching telemetry log written
//! separately, their clocks tied by --video-start or found by --align auto.

use std::process::Command;

use groundcam::geo::{GeoOrigin, LocalNed};
use groundcam::link::apm;
use groundcam::sim::{TestFlight, TestFlightSpec};
use groundcam::telemetry::tlog_writer::TlogWriter;
use groundcam::telemetry::MavMessage;
use mavlink::{MavHeader, MavlinkVersion};

/// UNIX time of the video's first frame, s: deliberately not a whole number of frames.
const VIDEO_START_S: f64 = 1_765_432_100.0 + 12.345;

fn flight(dir: &std::path::Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let flight = TestFlight::generate(&TestFlightSpec {
        seed: 8,
        width: 960,
        height: 720,
        focal_px: 1900.0,
        duration_s: 40.0,
        bird: false,
        ..TestFlightSpec::default()
    });
    let video = dir.join("flight.avi");
    let truth = groundcam::sim::video::write_mjpg(&flight, &video, None).unwrap();
    // Telemetry from 20 s before to 20 s after the video, 10 Hz, RTK fixed throughout.
    let origin = GeoOrigin::new(46.5, 6.6, 420.0);
    let ned = LocalNed::new(origin);
    let tlog = dir.join("flight.tlog");
    let mut w = TlogWriter::create(&tlog).unwrap();
    let h = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let fps = flight.plan.fps;
    let pos_at = |t_video: f64| {
        let k = (t_video * fps).clamp(0.0, (truth.len() - 1) as f64);
        let (i, f) = (k.floor() as usize, k.fract());
        let j = (i + 1).min(truth.len() - 1);
        let p = |n: usize| flight.drone_pose(n as u64).position;
        p(i) * (1.0 - f) + p(j) * f
    };
    for k in 0..800 {
        let t_log = VIDEO_START_S - 20.0 + k as f64 * 0.1;
        let t_us = (t_log * 1e6) as u64;
        let g = ned.geodetic(&pos_at(t_log - VIDEO_START_S));
        let gps = apm::GPS_RAW_INT_DATA {
            time_usec: t_us,
            fix_type: apm::GpsFixType::GPS_FIX_TYPE_RTK_FIXED,
            lat: (g.lat_deg * 1e7).round() as i32,
            lon: (g.lon_deg * 1e7).round() as i32,
            alt: (g.alt_m * 1e3).round() as i32,
            satellites_visible: 25,
            h_acc: 15,
            v_acc: 25,
            ..Default::default()
        };
        w.write_message(t_us, h, MavlinkVersion::V2, &MavMessage::GPS_RAW_INT(gps))
            .unwrap();
        let gpi = apm::GLOBAL_POSITION_INT_DATA {
            time_boot_ms: 60_000 + k * 100,
            lat: (g.lat_deg * 1e7).round() as i32,
            lon: (g.lon_deg * 1e7).round() as i32,
            alt: (g.alt_m * 1e3).round() as i32,
            ..Default::default()
        };
        w.write_message(
            t_us + 300,
            h,
            MavlinkVersion::V2,
            &MavMessage::GLOBAL_POSITION_INT(gpi),
        )
        .unwrap();
    }
    w.flush().unwrap();
    (video, tlog)
}

fn train(args: &[&str]) -> (String, serde_json::Value) {
    let out = Command::new(env!("CARGO_BIN_EXE_groundcam"))
        .arg("train")
        .args(args)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let model = args[args.iter().position(|a| *a == "--out").unwrap() + 1];
    let v = serde_json::from_str(&std::fs::read_to_string(model).unwrap()).unwrap();
    (stdout, v)
}

fn offset_printed(stdout: &str) -> f64 {
    let i = stdout.find("video start ").expect("offset printed") + "video start ".len();
    stdout[i..]
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

#[test]
fn align_auto_finds_the_offset_within_a_frame_and_the_model_is_accurate() {
    let dir = tempfile::tempdir().unwrap();
    let (video, tlog) = flight(dir.path());
    let (v, t) = (video.to_str().unwrap(), tlog.to_str().unwrap());
    let m1 = dir.path().join("auto.json");
    let (stdout, model) = train(&[
        "--video",
        v,
        "--tlog",
        t,
        "--align",
        "auto",
        "--out",
        m1.to_str().unwrap(),
    ]);
    let found = offset_printed(&stdout);
    assert!(
        (found - VIDEO_START_S).abs() < 0.04,
        "found {found}, true {VIDEO_START_S}\n{stdout}"
    );
    assert!(stdout.contains("estimated ±"), "{stdout}");
    // Within the regression core's realistic-noise bounds (≈ 3 m at 100 m) on held-out
    // time, better on the random split (its neighbouring frames leak), and an honest σ.
    for (split, bound) in [("random", 1.5), ("blocked", 3.0)] {
        let v = &model["validation"][split];
        for a in ["n", "e", "d"] {
            let mad = v["axes"][a]["mad"].as_f64().unwrap();
            assert!(mad < bound, "{split} {a}: MAD {mad} m\n{stdout}");
            let cover = v["sigma_coverage"][a].as_f64().unwrap();
            assert!(cover >= 0.9, "{split} {a}: ±1.96σ covers {cover}\n{stdout}");
        }
    }
    assert!(
        std::fs::metadata(dir.path().join("auto.features.csv"))
            .unwrap()
            .len()
            > 10_000
    );

    // Given start, and an alignment search near a rough start.
    let m2 = dir.path().join("given.json");
    let start = format!("{VIDEO_START_S}");
    let (stdout, _) = train(&[
        "--video",
        v,
        "--tlog",
        t,
        "--video-start",
        &start,
        "--out",
        m2.to_str().unwrap(),
    ]);
    assert!(
        (offset_printed(&stdout) - VIDEO_START_S).abs() < 1e-3,
        "{stdout}"
    );
    let rough = format!("{}", VIDEO_START_S - 3.0);
    let (stdout, _) = train(&[
        "--video",
        v,
        "--tlog",
        t,
        "--video-start",
        &rough,
        "--align",
        "auto",
        "--align-window",
        "10",
        "--out",
        m2.to_str().unwrap(),
    ]);
    assert!(
        (offset_printed(&stdout) - VIDEO_START_S).abs() < 0.04,
        "{stdout}"
    );
}

/// A search window that misses the true offset: whatever offset fits best inside it is
/// wrong, so it must be refused (exit 2, one line naming the video), never used to label.
#[test]
fn an_alignment_window_without_the_true_offset_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (video, tlog) = flight(dir.path());
    let wrong = format!("{}", VIDEO_START_S + 12.0);
    let model = dir.path().join("m.json");
    let out = Command::new(env!("CARGO_BIN_EXE_groundcam"))
        .args(["train", "--video", video.to_str().unwrap()])
        .args(["--tlog", tlog.to_str().unwrap(), "--video-start", &wrong])
        .args(["--align", "auto", "--align-window", "4"])
        .args(["--out", model.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--align auto") && err.contains(video.to_str().unwrap()),
        "{err}"
    );
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(!model.exists());
}

#[test]
fn a_video_without_a_tie_to_the_log_is_a_usage_error() {
    let dir = tempfile::tempdir().unwrap();
    let (video, tlog) = flight(dir.path());
    let out = Command::new(env!("CARGO_BIN_EXE_groundcam"))
        .args([
            "train",
            "--video",
            video.to_str().unwrap(),
            "--tlog",
            tlog.to_str().unwrap(),
        ])
        .args(["--out", dir.path().join("m.json").to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--align auto") && err.trim_end().lines().count() == 1,
        "{err}"
    );
}
