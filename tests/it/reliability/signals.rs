//! SIGINT and SIGTERM, sent to the real binary once it says it is running ("Ctrl-C stops", or
//! a sim's training report): `replay` and `sim` exit 130 and mark their metrics interrupted;
//! `run` and `collect` end cleanly (0) on either signal, and `collect`'s video keeps its index.

use std::io::{BufRead, BufReader};
use std::process::{Child, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use super::fixtures::*;

/// A running command whose stdout and stderr lines arrive on a channel as they are printed.
struct Running {
    child: Child,
    lines: mpsc::Receiver<String>,
    seen: Vec<String>,
}

fn start(args: &[&str]) -> Running {
    let mut child = groundcam(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, lines) = mpsc::channel();
    for stream in [
        Box::new(child.stdout.take().unwrap()) as Box<dyn std::io::Read + Send>,
        Box::new(child.stderr.take().unwrap()),
    ] {
        let tx = tx.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stream).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
    }
    Running {
        child,
        lines,
        seen: Vec::new(),
    }
}

impl Running {
    /// Wait (watchdog `limit_s`) for a line containing `text`.
    fn wait_line(&mut self, text: &str, limit_s: f64) {
        loop {
            match self.lines.recv_timeout(Duration::from_secs_f64(limit_s)) {
                Ok(l) => {
                    let hit = l.contains(text);
                    self.seen.push(l);
                    if hit {
                        return;
                    }
                }
                Err(_) => {
                    let _ = self.child.kill();
                    panic!("no line with {text:?} after {limit_s} s: {:#?}", self.seen);
                }
            }
        }
    }

    fn signal(&self, name: &str) {
        let pid = self.child.id().to_string();
        let st = std::process::Command::new("kill")
            .args([&format!("-{name}"), &pid])
            .status()
            .unwrap();
        assert!(st.success());
    }

    /// Exit code (watchdog `limit_s`) and every line printed.
    fn finish(mut self, limit_s: f64) -> (Option<i32>, String) {
        let deadline = std::time::Instant::now() + Duration::from_secs_f64(limit_s);
        let status = loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                break st;
            }
            if std::time::Instant::now() > deadline {
                let _ = self.child.kill();
                panic!(
                    "still running {limit_s} s after the signal: {:#?}",
                    self.seen
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        while let Ok(l) = self.lines.recv_timeout(Duration::from_secs(2)) {
            self.seen.push(l);
        }
        (status.code(), self.seen.join("\n"))
    }
}

fn replay_fixture(d: &std::path::Path) -> (String, String, String) {
    let csv = synth_csv(d, "synth.csv", 300, 5);
    let model = d.join("best.json");
    train_model(&csv, "best", &model);
    let log = d.join("flight.tlog");
    write_flight_tlog(&log, 30.0, true, &|t| t);
    let video = d.join("blank.avi");
    // The models' image size: another size is refused before the first frame.
    blank_video(&video, 25, 1440, 1080);
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();
    (s(&log), s(&video), s(&model))
}

#[test]
fn an_interrupted_replay_exits_130_and_says_its_metrics_are_partial() {
    let dir = tempfile::tempdir().unwrap();
    let (log, video, model) = replay_fixture(dir.path());
    for sig in ["INT", "TERM"] {
        // The video's first frame is 10 s into the log: the replay is waiting for it.
        let mut r = start(&[
            "replay",
            "--tlog",
            &log,
            "--video",
            &video,
            "--model",
            &model,
            "--time-offset",
            "10",
            "--json",
        ]);
        r.wait_line("Ctrl-C stops", 60.0);
        r.signal(sig);
        let (code, out) = r.finish(30.0);
        assert_eq!(code, Some(130), "SIG{sig}: {out}");
        assert!(out.contains("\"interrupted\": true"), "SIG{sig}: {out}");
        assert!(out.contains("replay interrupted"), "SIG{sig}: {out}");
    }
}

#[test]
fn run_and_collect_stop_cleanly_on_sigterm_and_the_video_keeps_its_index() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (_, _, model) = replay_fixture(d);
    let long = d.join("long.avi");
    blank_video(&long, 500, 1440, 1080);
    let long = long.to_str().unwrap();

    let mut r = start(&[
        "run",
        "--model",
        &model,
        "--video",
        long,
        "--mavlink",
        "udpout:127.0.0.1:9",
    ]);
    r.wait_line("Ctrl-C stops", 60.0);
    r.signal("TERM");
    let (code, out) = r.finish(30.0);
    assert_eq!(code, Some(0), "{out}");
    assert!(out.contains("SIGTERM received"), "{out}");

    let session = d.join("session");
    let mut c = start(&[
        "collect",
        "--mavlink",
        "udpin:127.0.0.1:0",
        "--video",
        long,
        "--out",
        session.to_str().unwrap(),
        "--save-video",
    ]);
    c.wait_line("Ctrl-C stops", 60.0);
    // Some frames on disk (the muxer's first buffer flushed) before the signal.
    let avi = session.join("video.avi");
    let watchdog = std::time::Instant::now();
    while std::fs::metadata(&avi).map_or(0, |m| m.len()) < 40_000 {
        assert!(
            watchdog.elapsed() < Duration::from_secs(60),
            "no video written"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    c.signal("TERM");
    let (code, out) = c.finish(30.0);
    assert_eq!(code, Some(0), "{out}");
    let bytes = std::fs::read(&avi).unwrap();
    assert!(
        bytes.windows(4).any(|w| w == b"idx1"),
        "video.avi has no index after SIGTERM"
    );
    assert!(session.join("session.json").exists());
}

#[test]
fn an_interrupted_sim_exits_130_and_its_metrics_say_interrupted() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("sim");
    let mut r = start(&[
        "sim",
        "--scenario",
        "short",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    // The training report ends with "saved …"; the landing is flown next.
    r.wait_line("saved ", 300.0);
    r.signal("INT");
    let (code, out) = r.finish(60.0);
    assert_eq!(code, Some(130), "{out}");
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("metrics.json")).unwrap())
            .unwrap();
    assert_eq!(m["interrupted"], serde_json::json!(true), "{m}");
}
