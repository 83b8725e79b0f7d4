//! The simulated autopilot's SIM_STATE and SIMSTATE, read by pymavlink (an independent MAVLink
//! implementation) over UDP loopback the way a live-world frame source reads ArduPilot SITL:
//! nothing until asked for with MAV_CMD_SET_MESSAGE_INTERVAL, then at the requested interval,
//! each carrying the scenario's truth at its instant in ArduPilot's fields and units
//! (libraries/SITL/SITL.cpp `SIM::sim_state_send`: degE7 in the float `lat`/`lon` too,
//! body-frame specific force, body → NED quaternion, yaw in (−π, π]).

use std::process::Stdio;

use crate::common::within;
use groundcam::clock::SystemClock;
use groundcam::geo::LocalNed;
use groundcam::link::apm::MavMessage;
use groundcam::link::LinkUrl;
use groundcam::sitl::autopilot::SimAutopilot;
use groundcam::sitl::peer::{Direction, PeerFrame, PeerOptions, SitlPeer};
use groundcam::sitl::scenario::Scenario;
use groundcam::sitl::trajectory::{wrap_pi, TruthSource};
use nalgebra::{UnitQuaternion, Vector3};
use serde_json::Value;
use tokio::io::{AsyncBufReadExt, AsyncReadExt, BufReader};
use tokio::process::Command;

/// The companion: waits for two HEARTBEATs (counting any SIM_STATE / SIMSTATE before asking),
/// asks for SIM_STATE every 20 ms and SIMSTATE every 100 ms, keeps 120 SIM_STATE and every
/// SIMSTATE until then, and prints one JSON line.
const COMPANION: &str = r#"
import json, os, sys, time
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
m = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190,
                               dialect="ardupilotmega")
print(f"PORT {m.port.getsockname()[1]}", flush=True)
A = mavutil.mavlink
deadline = time.monotonic() + 25.0
seen = {}
def recv():
    while time.monotonic() < deadline:
        msg = m.recv_match(blocking=True, timeout=1.0)
        if msg is not None:
            seen[msg.get_type()] = seen.get(msg.get_type(), 0) + 1
        if msg is not None and msg.get_type() != "BAD_DATA":
            return msg
    sys.exit(f"timed out; received {seen}")
before = {"SIM_STATE": 0, "SIMSTATE": 0}
beats = 0
while beats < 2:
    msg = recv()
    t = msg.get_type()
    if t == "HEARTBEAT":
        beats += 1
    elif t in before:
        before[t] += 1
for msg_id, us in ((A.MAVLINK_MSG_ID_SIM_STATE, 20000), (A.MAVLINK_MSG_ID_SIMSTATE, 100000)):
    m.mav.command_long_send(1, 1, A.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, us, 0, 0, 0, 0, 0)
acks, sim_state, simstate = {}, [], []
while len(sim_state) < 120:
    msg = recv()
    t = msg.get_type()
    if t == "COMMAND_ACK" and msg.command == A.MAV_CMD_SET_MESSAGE_INTERVAL:
        acks[len(acks)] = msg.result
    elif t in ("SIM_STATE", "SIMSTATE"):
        d = msg.to_dict()
        d["seq"] = msg.get_seq()
        (sim_state if t == "SIM_STATE" else simstate).append(d)
print(json.dumps({"before": before, "acks": list(acks.values()), "sim_state": sim_state,
                  "simstate": simstate}))
"#;

use crate::common::mavpeer::python;

/// The peer's sent frames of message `id`, in order.
fn sent(frames: &[PeerFrame], id: u32) -> Vec<&PeerFrame> {
    use mavlink::Message;
    frames
        .iter()
        .filter(|f| f.direction == Direction::Sent && f.message.message_id() == id)
        .collect()
}

/// Pair what pymavlink decoded with the frames the peer sent, by sequence number in order.
fn pair<'a>(got: &'a [Value], frames: &[&'a PeerFrame]) -> Vec<(&'a Value, &'a PeerFrame)> {
    let mut out = Vec::new();
    let mut i = 0;
    for g in got {
        let seq = g["seq"].as_u64().unwrap() as u8;
        while i < frames.len() && frames[i].header.sequence != seq {
            i += 1;
        }
        assert!(i < frames.len(), "no sent frame with sequence {seq}");
        out.push((g, frames[i]));
        i += 1;
    }
    out
}

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pymavlink_reads_the_truth_from_sim_state_once_it_asks_for_it() {
    let s = Scenario::embedded("short").unwrap();
    let truth = s.trajectory();
    let site = LocalNed::new(s.site_origin());

    let mut child = Command::new(python())
        .args(["-c", COMPANION])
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
    let port: u16 = line
        .trim()
        .strip_prefix("PORT ")
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("expected PORT n, got {line:?}"));
    let peer = SitlPeer::start(
        SimAutopilot::from_scenario(&s).unwrap(),
        SystemClock::shared(),
        PeerOptions::new(LinkUrl::parse(&format!("udpout:127.0.0.1:{port}")).unwrap()),
    )
    .await
    .unwrap();
    // Its report is larger than a pipe's buffer: read it while it runs.
    let mut rest = String::new();
    within(60.0, "pymavlink's report", out.read_to_string(&mut rest))
        .await
        .unwrap();
    let status = within(10.0, "pymavlink to exit", child.wait())
        .await
        .unwrap();
    let mut err = String::new();
    let mut stderr = child.stderr.take().unwrap();
    stderr.read_to_string(&mut err).await.unwrap();
    assert!(status.success(), "pymavlink failed: {rest}\n{err}");
    let r: Value = serde_json::from_str(rest.lines().last().unwrap_or_default()).unwrap();
    let report = peer.stop().await.unwrap();

    // Not streamed until asked for (ArduPilot: SIM_STATE is in no stream set).
    assert_eq!(r["before"]["SIM_STATE"], 0, "{}", r["before"]);
    assert_eq!(r["before"]["SIMSTATE"], 0, "{}", r["before"]);
    assert_eq!(r["acks"], serde_json::json!([0, 0]), "both ACCEPTED");

    // At the requested intervals, in vehicle time.
    let frames = sent(&report.frames, 108);
    let due: Vec<u64> = frames.iter().map(|f| f.due_us.unwrap()).collect();
    assert!(due.len() >= 120);
    assert!(due.windows(2).all(|w| w[1] - w[0] == 20_000), "{due:?}");
    let slow = sent(&report.frames, 164);
    let slow_due: Vec<u64> = slow.iter().map(|f| f.due_us.unwrap()).collect();
    assert!(slow_due.len() >= 20);
    assert!(slow_due.windows(2).all(|w| w[1] - w[0] == 100_000));

    // Each decoded SIM_STATE is the truth at the instant it was due.
    let got = r["sim_state"].as_array().unwrap();
    assert_eq!(got.len(), 120);
    let mut moved = 0.0f64;
    for (g, frame) in pair(got, &frames) {
        assert!(matches!(frame.message, MavMessage::SIM_STATE(_)));
        let t = truth.truth(frame.due_us.unwrap() as f64 * 1e-6);
        let at = site.geodetic(&t.position_ned_m);
        moved = moved.max(t.velocity_ned_mps.norm());
        let lat_int = f(g, "lat_int");
        let lon_int = f(g, "lon_int");
        assert!((lat_int - at.lat_deg * 1e7).abs() <= 1.0, "{g}");
        assert!((lon_int - at.lon_deg * 1e7).abs() <= 1.0, "{g}");
        // The float lat/lon hold degE7 as well (f32 steps: 32 and 128 units here).
        assert!((f(g, "lat") - lat_int).abs() <= 64.0, "{g}");
        assert!((f(g, "lon") - lon_int).abs() <= 64.0, "{g}");
        // AMSL on the simulator's centimetre grid, truncated (SIM_Aircraft.cpp).
        assert!(
            (f(g, "alt") - (at.alt_m * 100.0).trunc() / 100.0).abs() < 1e-4,
            "{g}"
        );
        let v = Vector3::new(f(g, "vn"), f(g, "ve"), f(g, "vd"));
        assert!((v - t.velocity_ned_mps).norm() < 1e-4, "{g}");
        let yaw = f(g, "yaw");
        assert!((wrap_pi(yaw - t.yaw_rad)).abs() < 1e-5, "{g}");
        assert!(yaw > -std::f64::consts::PI - 1e-6 && yaw <= std::f64::consts::PI + 1e-6);
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            f(g, "q1"),
            f(g, "q2"),
            f(g, "q3"),
            f(g, "q4"),
        ));
        let want = UnitQuaternion::from_euler_angles(t.roll_rad, t.pitch_rad, t.yaw_rad);
        assert!(q.angle_to(&want) < 1e-4, "{g}");
        // What an accelerometer on the airframe reads: gravity up is −z in the body.
        let force = want.inverse() * (t.acceleration_ned_mps2 - Vector3::new(0.0, 0.0, 9.80665));
        let a = Vector3::new(f(g, "xacc"), f(g, "yacc"), f(g, "zacc"));
        assert!((a - force).norm() < 1e-4, "{g}");
        let w = Vector3::new(f(g, "xgyro"), f(g, "ygyro"), f(g, "zgyro"));
        assert!((w - t.body_rates_rps).norm() < 1e-5, "{g}");
    }
    assert!(moved > 1.0, "the vehicle flew while it was watched");

    // SIMSTATE: the same truth, int degE7 as `lat`/`lng`.
    let got = r["simstate"].as_array().unwrap();
    assert!(!got.is_empty());
    for (g, frame) in pair(got, &slow) {
        let t = truth.truth(frame.due_us.unwrap() as f64 * 1e-6);
        let at = site.geodetic(&t.position_ned_m);
        assert!((f(g, "lat") - at.lat_deg * 1e7).abs() <= 1.0, "{g}");
        assert!((f(g, "lng") - at.lon_deg * 1e7).abs() <= 1.0, "{g}");
        assert!((wrap_pi(f(g, "yaw") - t.yaw_rad)).abs() < 1e-5, "{g}");
    }
}
