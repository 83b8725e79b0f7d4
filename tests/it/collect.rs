//! `groundcam collect` as a field crew runs it: the real binary, a rendered video played as a
//! camera, a fake autopilot over UDP loopback. Crash safety is checked with SIGKILL, a clean
//! stop with SIGINT, and a full disk with /dev/full.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::fake_autopilot::{ApTransport, FakeAutopilot, FakeAutopilotConfig};
use groundcam::features::read_features;
use groundcam::session::SessionInfo;
use groundcam::sim::{TestFlight, TestFlightSpec};
use groundcam::telemetry::TlogReader;

fn render(dir: &Path) -> PathBuf {
    let flight = TestFlight::generate(&TestFlightSpec {
        seed: 4,
        width: 640,
        height: 480,
        focal_px: 1300.0,
        duration_s: 30.0,
        bird: false,
        ..TestFlightSpec::default()
    });
    let video = dir.join("cam.avi");
    groundcam::sim::video::write_mjpg(&flight, &video, None).unwrap();
    video
}

fn spawn_collect(ap: &FakeAutopilot, video: &Path, out: &Path, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_groundcam"))
        .args([
            "collect",
            "--mavlink",
            &format!("udpout:{}", ap.local_addr()),
        ])
        .args([
            "--video",
            video.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn count_lines(p: &Path) -> usize {
    std::fs::read_to_string(p)
        .map(|s| s.lines().count())
        .unwrap_or(0)
}

fn tlog_records(p: &Path) -> usize {
    TlogReader::open(p)
        .map(|r| r.filter(|x| x.is_ok()).count())
        .unwrap_or(0)
}

/// Poll (every 50 ms, at most `secs`) until `cond` holds.
fn wait_until(secs: f64, what: &str, mut cond: impl FnMut() -> bool) {
    let end = Instant::now() + Duration::from_secs_f64(secs);
    while !cond() {
        assert!(Instant::now() < end, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_session_keeps_everything_up_to_the_last_second() {
    let dir = tempfile::tempdir().unwrap();
    let video = render(dir.path());
    let ap = FakeAutopilot::start(
        ApTransport::UdpIn("127.0.0.1:0".parse().unwrap()),
        FakeAutopilotConfig::default(),
    )
    .await;
    let out = dir.path().join("session");
    let mut child = spawn_collect(&ap, &video, &out, &["--save-video"]);
    let (features, tlog) = (out.join("features.csv"), out.join("telemetry.tlog"));
    tokio::task::spawn_blocking({
        let (features, tlog) = (features.clone(), tlog.clone());
        move || {
            wait_until(60.0, "rows and telemetry on disk", || {
                count_lines(&features) > 60 && tlog_records(&tlog) > 30
            })
        }
    })
    .await
    .unwrap();
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();

    let info = SessionInfo::load(&out.join("session.json")).unwrap();
    assert_eq!((info.width, info.height), (640, 480));
    assert!(info.video);
    let table = read_features(&features, false).unwrap();
    assert!(table.rows.len() >= 60);
    // Features and telemetry share the session clock (UNIX seconds).
    let t0 = table.rows[0].t;
    assert!(
        (t0 - info.started_unix_s).abs() < 30.0,
        "{t0} vs {}",
        info.started_unix_s
    );
    let mut reader = TlogReader::open(&tlog).unwrap();
    let mut heartbeats = 0;
    let mut first_us = None;
    for rec in reader.by_ref() {
        let rec = rec.unwrap();
        first_us.get_or_insert(rec.t_us);
        if matches!(rec.message, groundcam::telemetry::MavMessage::HEARTBEAT(_))
            && rec.header.system_id == 1
        {
            heartbeats += 1;
        }
    }
    assert!(heartbeats >= 1);
    assert!((first_us.unwrap() as f64 * 1e-6 - info.started_unix_s).abs() < 30.0);
    // Nothing torn: records are written whole (at most the last one is cut short).
    let report = reader.report().clone();
    assert_eq!(report.skipped_bytes, 0, "{report}");
    // It presented itself and asked for the streams it needs.
    let heard = ap.heard();
    assert!(heard
        .iter()
        .any(|h| matches!(h.msg, groundcam::link::apm::MavMessage::HEARTBEAT(_))));
    // train reads the session folder; this fake's telemetry holds no usable flight (it
    // reports one fixed position), which train says in one line.
    let res = Command::new(env!("CARGO_BIN_EXE_groundcam"))
        .args([
            "train",
            "--session",
            out.to_str().unwrap(),
            "--out",
            dir.path().join("m.json").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&res.stderr);
    assert_eq!(res.status.code(), Some(2), "{err}");
    assert!(err.trim_end().lines().count() == 1, "{err}");
    // A second collect into the same folder is refused.
    let again = spawn_collect(&ap, &video, &out, &[])
        .wait_with_output()
        .unwrap();
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("already holds a session"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ctrl_c_closes_cleanly_and_a_full_disk_stops_with_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let video = render(dir.path());
    let ap = FakeAutopilot::start(
        ApTransport::UdpIn("127.0.0.1:0".parse().unwrap()),
        FakeAutopilotConfig::default(),
    )
    .await;
    let out = dir.path().join("s1");
    let child = spawn_collect(&ap, &video, &out, &[]);
    let features = out.join("features.csv");
    let pid = child.id();
    tokio::task::spawn_blocking(move || wait_until(60.0, "rows", || count_lines(&features) > 30))
        .await
        .unwrap();
    Command::new("kill")
        .args(["-INT", &pid.to_string()])
        .status()
        .unwrap();
    let done = child.wait_with_output().unwrap();
    assert!(
        done.status.success(),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );
    assert!(String::from_utf8_lossy(&done.stdout).contains("telemetry messages"));

    // A full disk: the telemetry file is /dev/full. (A fresh autopilot: the fake answers the
    // first peer it heard.)
    let ap = FakeAutopilot::start(
        ApTransport::UdpIn("127.0.0.1:0".parse().unwrap()),
        FakeAutopilotConfig::default(),
    )
    .await;
    let out = dir.path().join("s2");
    std::fs::create_dir_all(&out).unwrap();
    std::os::unix::fs::symlink("/dev/full", out.join("telemetry.tlog")).unwrap();
    let res = spawn_collect(&ap, &video, &out, &[])
        .wait_with_output()
        .unwrap();
    let err = String::from_utf8_lossy(&res.stderr);
    assert_eq!(res.status.code(), Some(1), "{err}");
    let last = err.trim_end().lines().last().unwrap_or("");
    assert!(
        last.contains("telemetry.tlog") && last.contains("collection stopped"),
        "{err}"
    );
    assert!(
        read_features(&out.join("features.csv"), false).is_ok()
            || count_lines(&out.join("features.csv")) == 1
    );
}
