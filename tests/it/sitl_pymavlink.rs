//! Interop: pymavlink (from PyPI, an independent MAVLink implementation) talks to the SITL
//! peer over UDP loopback: it checks the simulated autopilot's messages and commands, and that
//! a replayed tlog keeps its recorded timing (tests/interop/sitl_peer_check.py).

use std::process::Stdio;

use crate::common::within;
use groundcam::clock::SystemClock;
use groundcam::link::apm::{self, MavMessage};
use groundcam::link::LinkUrl;
use groundcam::sitl::autopilot::SimAutopilot;
use groundcam::sitl::peer::{PeerOptions, SitlPeer};
use groundcam::sitl::replay::{ReplayOptions, TlogReplay};
use groundcam::sitl::scenario::Scenario;
use groundcam::telemetry::{FlushPolicy, TlogWriter};
use mavlink::{MavHeader, MavlinkVersion};
use rand::{Rng, SeedableRng};
use serde_json::Value;
use tokio::io::{AsyncBufReadExt, AsyncReadExt, BufReader};
use tokio::process::{Child, ChildStdout, Command};

use crate::common::mavpeer::python;

/// Start the checker in `mode` and read the UDP port it bound.
async fn checker(args: &[String]) -> (Child, BufReader<ChildStdout>, u16) {
    let script = format!(
        "{}/tests/interop/sitl_peer_check.py",
        env!("CARGO_MANIFEST_DIR")
    );
    let mut child = Command::new(python())
        .arg(script)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .expect("start pymavlink");
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    within(20.0, "pymavlink's port", out.read_line(&mut line))
        .await
        .unwrap();
    let port = line
        .trim()
        .strip_prefix("PORT ")
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("expected PORT n, got {line:?}"));
    (child, out, port)
}

/// Wait for the checker to finish; its last stdout line as JSON.
async fn report(mut child: Child, mut out: BufReader<ChildStdout>) -> Value {
    let status = within(40.0, "pymavlink to finish", child.wait())
        .await
        .unwrap();
    let mut rest = String::new();
    out.read_to_string(&mut rest).await.unwrap();
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .await
        .unwrap();
    let last = rest.lines().last().unwrap_or_default();
    assert!(status.success(), "pymavlink checks failed: {last}\n{err}");
    serde_json::from_str(last).expect("one JSON line")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pymavlink_decodes_the_simulated_autopilot_and_its_answers() {
    let mut s = Scenario::embedded("short").unwrap();
    let o = &mut s.gnss_outages[0];
    (o.segment, o.start_offset_s, o.end_offset_s) = (None, 0.0, 0.0);
    (o.start_s, o.end_s) = (Some(0.8), Some(2.0));
    s.check().unwrap();
    let args: Vec<String> = [
        "autopilot".to_string(),
        "--lat".into(),
        s.site.lat_deg.to_string(),
        "--lon".into(),
        s.site.lon_deg.to_string(),
        "--boot-s".into(),
        s.autopilot.boot_s.to_string(),
        "--outage".into(),
        "0.8".into(),
        "2.0".into(),
    ]
    .to_vec();
    let (child, out, port) = checker(&args).await;
    let peer = SitlPeer::start(
        SimAutopilot::from_scenario(&s).unwrap(),
        SystemClock::shared(),
        PeerOptions::new(LinkUrl::parse(&format!("udpout:127.0.0.1:{port}")).unwrap()),
    )
    .await
    .unwrap();
    let r = report(child, out).await;
    assert_eq!(r["errors"], serde_json::json!([]), "{r}");
    assert_eq!(r["attitude_steps_ms"], serde_json::json!([20]), "{r}");
    let report = peer.stop().await.unwrap();
    // What pymavlink asked for took effect on the vehicle.
    assert_eq!(report.vehicle.source_set(), 2);
    assert_eq!(report.stats.crc_errors, 0);
    assert!(report.stats.frames_received >= 4);
    eprintln!("pymavlink saw: {}", r["seen"]);
}

/// A tlog with irregular gaps (40–250 ms) between 80 frames of system 1, one in four MAVLink 1.
fn irregular_log() -> (Vec<u8>, Vec<u64>) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let mut w = TlogWriter::new(Vec::new(), "mem", FlushPolicy::EveryRecord);
    let mut t = 1_700_000_000_000_000u64;
    let mut times = Vec::new();
    for i in 0..80u32 {
        let msg = if i % 5 == 0 {
            MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
                mavtype: apm::MavType::MAV_TYPE_QUADROTOR,
                autopilot: apm::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                base_mode: apm::MavModeFlag::empty(),
                ..Default::default()
            })
        } else {
            MavMessage::ATTITUDE(apm::ATTITUDE_DATA {
                time_boot_ms: i * 100,
                ..Default::default()
            })
        };
        let version = if i % 4 == 3 {
            MavlinkVersion::V1
        } else {
            MavlinkVersion::V2
        };
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: i as u8,
        };
        w.write_message(t, header, version, &msg).unwrap();
        times.push(t);
        t += rng.gen_range(40_000..250_000);
    }
    (w.into_inner().unwrap(), times)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replayed_tlog_keeps_its_recorded_timing() {
    let (data, times) = irregular_log();
    let speed = 3.0;
    let args = vec![
        "timing".to_string(),
        "--count".into(),
        times.len().to_string(),
    ];
    let (child, out, port) = checker(&args).await;
    let replay = TlogReplay::from_bytes(
        &data,
        "irregular.tlog",
        ReplayOptions {
            speed,
            ..Default::default()
        },
    )
    .unwrap();
    let peer = SitlPeer::start(
        replay,
        SystemClock::shared(),
        PeerOptions::new(LinkUrl::parse(&format!("udpout:127.0.0.1:{port}")).unwrap()),
    )
    .await
    .unwrap();
    let r = report(child, out).await;
    peer.stop().await.unwrap();
    let arrivals = r["arrivals"].as_array().unwrap();
    assert_eq!(arrivals.len(), times.len());
    // In order, with the recorded sequence numbers and ids.
    for (i, a) in arrivals.iter().enumerate() {
        assert_eq!(a["seq"].as_u64().unwrap(), i as u64 % 256);
        assert_eq!((a["sys"].as_u64(), a["comp"].as_u64()), (Some(1), Some(1)));
    }
    // Intervals between consecutive messages, as received vs. as recorded / speed.
    let mut errs_ms: Vec<f64> = Vec::new();
    let mut rel: Vec<f64> = Vec::new();
    for i in 1..times.len() {
        let want = (times[i] - times[i - 1]) as f64 * 1e-6 / speed;
        let got = arrivals[i]["t"].as_f64().unwrap() - arrivals[i - 1]["t"].as_f64().unwrap();
        errs_ms.push((got - want).abs() * 1e3);
        rel.push((got - want).abs() / want);
    }
    errs_ms.sort_by(f64::total_cmp);
    rel.sort_by(f64::total_cmp);
    let median_rel = rel[rel.len() / 2];
    let p90_ms = errs_ms[errs_ms.len() * 9 / 10];
    let span_want = (times[times.len() - 1] - times[0]) as f64 * 1e-6 / speed;
    let span_got =
        arrivals.last().unwrap()["t"].as_f64().unwrap() - arrivals[0]["t"].as_f64().unwrap();
    eprintln!(
        "replay timing: median relative interval error {:.2} %, p90 {:.2} ms, span {:.4} s vs {:.4} s",
        median_rel * 100.0,
        p90_ms,
        span_got,
        span_want
    );
    assert!(median_rel < 0.05, "median relative error {median_rel}");
    assert!(p90_ms < 8.0, "p90 {p90_ms} ms");
    assert!(
        ((span_got - span_want) / span_want).abs() < 0.02,
        "{span_got} vs {span_want}"
    );
}
