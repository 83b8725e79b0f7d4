//! Interop: pymavlink (an independent MAVLink implementation, from PyPI) plays the autopilot
//! over UDP loopback and checks every message groundcam sends (tests/interop/*.py).

use std::process::Stdio;
use std::time::Duration;

use crate::common::{wait_state, within};
use groundcam::clock::SystemClock;
use groundcam::config::Settings;
use groundcam::link::param_check::Finding;
use groundcam::link::{
    AutopilotLink, LinkOptions, LinkState, LinkUrl, MavLink, PositionSample, Session,
    SessionConfig, SessionEvent, VisionSender,
};
use tokio::io::AsyncReadExt;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pymavlink_autopilot_accepts_everything_groundcam_sends() {
    let root = env!("CARGO_MANIFEST_DIR");
    let python = crate::common::mavpeer::python();
    let clock = SystemClock::shared();
    let link = MavLink::open(
        LinkOptions::new(LinkUrl::parse("udpin:127.0.0.1:0").unwrap()),
        clock.clone(),
    );
    wait_state(&link, 5.0, |s| s == LinkState::Listening).await;
    let port = link.local_addr().unwrap().port();

    let mut settings = Settings::default();
    settings.sender.switch_source_set = true;
    let session = Session::spawn(
        link.clone(),
        clock.clone(),
        SessionConfig::from_settings(&settings, None),
    );
    session.set_estimate_ready(true);
    let mut events = session.events();
    let mut sender = VisionSender::new(settings.sender.clone());
    let sigma = [0.5, 0.8, 2.0];

    let mut child = tokio::process::Command::new(&python)
        .arg(format!("{root}/tests/interop/pymavlink_autopilot.py"))
        .args([
            "--port",
            &port.to_string(),
            "--expect-x",
            "12.5",
            "--expect-sigma",
        ])
        .args(sigma.map(|s: f64| s.to_string()))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .expect("start pymavlink");
    let mut stdout = child.stdout.take().unwrap();
    let mut stderr = child.stderr.take().unwrap();

    // The camera side: a 25 fps stream of estimates, decided against the session's view.
    let status = within(60.0, "the pymavlink autopilot to finish", async {
        let mut frame = tokio::time::interval(Duration::from_millis(40));
        loop {
            tokio::select! {
                st = child.wait() => return st.unwrap(),
                _ = frame.tick() => {
                    let capture = clock.monotonic_us();
                    let sample = PositionSample {
                        capture_t_us: capture,
                        ned_m: [12.5, -3.25, -20.0],
                        sigma_m: sigma,
                        track_id: 1,
                    };
                    if let Ok(msg) = sender.decide_message(clock.monotonic_us(), &sample, &session.view()) {
                        let _ = link.send(&msg).await;
                    }
                }
            }
        }
    })
    .await;
    let mut out = String::new();
    let mut err = String::new();
    stdout.read_to_string(&mut out).await.unwrap();
    stderr.read_to_string(&mut err).await.unwrap();
    assert!(status.success(), "pymavlink checks failed:\n{out}\n{err}");
    let report: serde_json::Value = serde_json::from_str(out.trim()).expect("one JSON line");
    assert_eq!(report["errors"], serde_json::json!([]));
    assert_eq!(report["switch"]["param1"], 2.0);
    assert_eq!(report["estimates_while_good"], 0);
    assert!(report["estimates"].as_u64().unwrap() >= 20);
    // One estimate per 25 fps frame: the rate pymavlink measured is the camera's.
    let rate = report["rate_hz"].as_f64().unwrap();
    assert!(rate > 10.0, "{report}");
    // pymavlink decoded every estimate the sender produced after the switch to no fix.
    assert!(sender.counters().sent >= report["estimates"].as_u64().unwrap());
    assert_eq!(sender.counters().non_finite, 0);
    // The parameter check read pymavlink's PARAM_VALUE answers and named the one wrong value.
    let mut findings = Vec::new();
    while let Ok(e) = events.try_recv() {
        if let SessionEvent::Param(f) = e {
            findings.push(f);
        }
    }
    let wrong: Vec<String> = findings
        .iter()
        .filter_map(|f| match f {
            Finding::Wrong { name, value, .. } => Some(format!("{name}={value}")),
            _ => None,
        })
        .collect();
    assert_eq!(wrong, vec!["EK3_SRC2_YAW=0".to_string()], "{findings:?}");
    let ok = findings
        .iter()
        .filter(|f| matches!(f, Finding::Ok { .. }))
        .count();
    assert_eq!(ok, 6, "{findings:?}");
    assert!(report["timesync_answers"].as_u64().unwrap() >= 3);
    eprintln!("pymavlink report: {report}");
}
