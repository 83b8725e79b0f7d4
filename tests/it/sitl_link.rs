//! The simulated autopilot and the tlog replay on real loopback sockets, against the bridge's
//! own link code (src/link MavLink + Session + VisionSender), unchanged.

use std::net::SocketAddr;
use std::time::Duration;

use crate::common::{wait_state, wait_stats, within};
use groundcam::clock::{SharedClock, SystemClock};
use groundcam::config::Settings;
use groundcam::link::apm::MavMessage;
use groundcam::link::gnss_monitor::GnssState;
use groundcam::link::{
    AutopilotLink, LinkOptions, LinkState, LinkUrl, MavLink, PositionSample, Session,
    SessionConfig, SessionEvent, VehicleView, VisionSender,
};
use groundcam::sitl::autopilot::SimAutopilot;
use groundcam::sitl::gnss::GnssOutage;
use groundcam::sitl::peer::{PeerOptions, SitlPeer};
use groundcam::sitl::replay::{ReplayOptions, TlogReplay};
use groundcam::sitl::scenario::Scenario;
use groundcam::sitl::vehicle::{run_offline, write_tlog, SimVehicle};

/// The short scenario with its outage moved to [start, end) seconds.
fn short_with_outage(start: f64, end: f64) -> Scenario {
    let mut s = Scenario::embedded("short").unwrap();
    let o = &mut s.gnss_outages[0];
    (o.segment, o.start_offset_s, o.end_offset_s) = (None, 0.0, 0.0);
    (o.start_s, o.end_s) = (Some(start), Some(end));
    s.check().unwrap();
    s
}

async fn bridge_link(clock: &SharedClock) -> (MavLink, SocketAddr) {
    let link = MavLink::open(
        LinkOptions::new(LinkUrl::parse("udpin:127.0.0.1:0").unwrap()),
        clock.clone(),
    );
    wait_state(&link, 5.0, |s| s == LinkState::Listening).await;
    let addr = link.local_addr().unwrap();
    (link, addr)
}

fn settings() -> Settings {
    let mut s = Settings::default();
    s.sender.switch_source_set = true;
    s.gnss.recover_after_s = 0.5;
    s
}

async fn wait_view(
    session: &Session,
    what: &str,
    pred: impl Fn(&VehicleView) -> bool,
) -> VehicleView {
    let mut w = session.watch();
    let v = within(10.0, what, w.wait_for(|v| pred(v))).await.unwrap();
    *v
}

/// Vehicle seconds of a session timestamp.
fn vehicle_s<V: SimVehicle>(peer: &SitlPeer<V>, t_us: u64) -> f64 {
    (t_us as f64 - peer.start_monotonic_us() as f64) * 1e-6
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_bridge_sees_gnss_degrade_inside_the_window_and_its_estimates_are_recorded() {
    let clock = SystemClock::shared();
    let (link, addr) = bridge_link(&clock).await;
    let settings = settings();
    let session = Session::spawn(
        link.clone(),
        clock.clone(),
        SessionConfig::from_settings(&settings, None),
    );
    session.set_estimate_ready(true);
    let mut events = session.events();
    let scenario = short_with_outage(1.5, 3.0);
    let peer = SitlPeer::start(
        SimAutopilot::from_scenario(&scenario).unwrap(),
        clock.clone(),
        PeerOptions::new(LinkUrl::parse(&format!("udpout:{addr}")).unwrap()),
    )
    .await
    .unwrap();

    let v = wait_view(&session, "target, origin, good GNSS", |v| {
        v.target.is_some() && v.origin.is_some() && v.gnss == GnssState::Good
    })
    .await;
    let target = v.target.unwrap();
    assert_eq!((target.system, target.component), (1, 1));
    let origin = peer.vehicle().origin().unwrap();
    let seen = v.origin.unwrap();
    assert!((seen.lat_deg - origin.lat_deg).abs() < 1e-9);
    assert!((seen.alt_msl_m - origin.alt_m).abs() < 1e-6);

    // The camera side: one estimate per 40 ms frame carrying the truth in the EKF frame.
    let mut sender = VisionSender::new(settings.sender.clone());
    let mut frame = tokio::time::interval(Duration::from_millis(40));
    let mut sent = 0;
    within(15.0, "the flight past the outage", async {
        loop {
            frame.tick().await;
            let capture = clock.monotonic_us();
            let t_s = vehicle_s(&peer, capture);
            if t_s > 4.3 {
                return;
            }
            let ned = peer.vehicle().truth_in_ekf(t_s, origin);
            let sample = PositionSample {
                capture_t_us: capture,
                ned_m: [ned.x, ned.y, ned.z],
                sigma_m: [0.3, 0.3, 0.6],
                track_id: 1,
            };
            if let Ok(msg) = sender.decide_message(clock.monotonic_us(), &sample, &session.view()) {
                if link.send(&msg).await.is_ok() {
                    sent += 1;
                }
            }
        }
    })
    .await;

    let mut transitions = Vec::new();
    while let Ok(e) = events.try_recv() {
        if let SessionEvent::Gnss(tr) = e {
            transitions.push((tr.to, vehicle_s(&peer, tr.t_us)));
        }
    }
    within(5.0, "every estimate at the vehicle", async {
        while peer.vehicle().record().vision.len() < sent {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    })
    .await;
    let report = peer.stop().await.unwrap();
    let degraded = transitions
        .iter()
        .find(|(to, _)| *to == GnssState::Degraded)
        .map(|(_, t)| *t)
        .expect("GNSS degraded");
    let recovered = transitions
        .iter()
        .find(|(to, t)| *to == GnssState::Good && *t > degraded)
        .map(|(_, t)| *t)
        .expect("GNSS recovered");
    // Declared within a second of the first bad report, recovered after the window plus the
    // monitor's 0.5 s of good reports.
    assert!((1.5..2.5).contains(&degraded), "{transitions:?}");
    assert!((3.5..4.3).contains(&recovered), "{transitions:?}");

    let ap = &report.vehicle;
    let vision = &ap.record().vision;
    assert_eq!(
        vision.len(),
        sent,
        "every estimate sent reached the vehicle"
    );
    assert!(sent > 20, "{sent}");
    let first = vision[0].t_us as f64 * 1e-6;
    assert!(first - 1.5 <= 1.0, "first estimate {first:.2} s");
    for v in vision {
        let t = v.t_us as f64 * 1e-6;
        assert!(
            t >= degraded - 0.05 && t <= recovered + 0.1,
            "estimate at {t}"
        );
        // Sent while GNSS was bad (inside the window, or the monitor's recovery wait).
        assert!(v.in_outage || (3.0..recovered + 0.1).contains(&t));
        // Exactly what the camera sent: the truth at its capture time, in the EKF frame.
        let capture_s = (v.usec - report.start_monotonic_us) as f64 * 1e-6;
        let truth = ap.truth_in_ekf(capture_s, origin);
        assert!(
            (v.position_ned_m - truth).norm() < 1e-3,
            "{v:?} vs {truth:?}"
        );
        assert_eq!(v.origin, Some(origin));
        assert_eq!(v.sender, (1, 197));
    }
    // The vision source set while degraded, the GNSS one after.
    let sets: Vec<u8> = ap.source_set_log().iter().map(|(_, s)| *s).collect();
    assert_eq!(sets, vec![1, 2, 1], "{:?}", ap.source_set_log());
    let switch_to_vision = ap.source_set_log()[1].0 as f64 * 1e-6;
    assert!(switch_to_vision - degraded < 0.5);
    let s = report.stats;
    eprintln!(
        "peer: {} frames sent, {} received, latest frame {} µs after its due time",
        s.frames_sent, s.frames_received, s.max_late_us
    );
    assert_eq!((s.crc_errors, s.decode_errors, s.send_errors), (0, 0, 0));
    assert!(s.frames_sent > 100 && s.frames_received > sent as u64);
    let st = link.stats();
    assert_eq!((st.crc_errors, st.garbage_bytes), (0, 0));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reboot_is_detected_and_the_origin_read_again() {
    let clock = SystemClock::shared();
    let (link, addr) = bridge_link(&clock).await;
    let session = Session::spawn(
        link.clone(),
        clock.clone(),
        SessionConfig::from_settings(&settings(), None),
    );
    session.set_estimate_ready(true);
    let mut events = session.events();
    let mut s = Scenario::embedded("short").unwrap();
    s.autopilot.reboot_at_s = Some(1.0);
    s.autopilot.reboot_silence_s = 0.8;
    let peer = SitlPeer::start(
        SimAutopilot::from_scenario(&s).unwrap(),
        clock.clone(),
        PeerOptions::new(LinkUrl::parse(&format!("udpout:{addr}")).unwrap()),
    )
    .await
    .unwrap();
    let first = wait_view(&session, "the first origin", |v| v.origin.is_some())
        .await
        .origin
        .unwrap();
    let mut rebooted = false;
    let second = within(10.0, "a reboot and a new origin", async {
        loop {
            match events.recv().await.unwrap() {
                SessionEvent::Rebooted(_) => rebooted = true,
                // The tracker forgot the old origin on the reboot: this one is simply new.
                SessionEvent::OriginReceived { origin, .. } if rebooted => return origin,
                _ => {}
            }
        }
    })
    .await;
    assert_ne!(
        first, second,
        "set again where the vehicle was after the reboot"
    );
    let v = session.view();
    assert_eq!(v.reboots, 1);
    assert!(v.reset_epoch >= 1);
    let report = peer.stop().await.unwrap();
    assert_eq!(report.vehicle.reboots(), &[1_000_000]);
    let o = report.vehicle.origin().unwrap();
    assert!((o.lat_deg - second.lat_deg).abs() < 1e-9);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replayed_log_with_an_injected_outage_degrades_gnss_on_the_bridge() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("flight.tlog");
    let mut ap = SimAutopilot::from_scenario(&Scenario::embedded("short").unwrap()).unwrap();
    let frames = run_offline(&mut ap, 6_000_000);
    write_tlog(&log, &frames, 1_700_000_000_000_000).unwrap();

    let clock = SystemClock::shared();
    let (link, addr) = bridge_link(&clock).await;
    let session = Session::spawn(
        link.clone(),
        clock.clone(),
        SessionConfig::from_settings(&settings(), None),
    );
    session.set_estimate_ready(true);
    let mut events = session.events();
    let replay = TlogReplay::open(
        &log,
        ReplayOptions {
            speed: 2.0,
            outages: vec![GnssOutage::parse_window("2:4").unwrap()],
            ..Default::default()
        },
    )
    .unwrap();
    let truth_n = replay.gnss_truth().points().len();
    assert!((55..=61).contains(&truth_n), "{truth_n}");
    let mut opts = PeerOptions::new(LinkUrl::parse(&format!("udpout:{addr}")).unwrap());
    opts.tlog = Some(dir.path().join("crossed.tlog"));
    let peer = SitlPeer::start(replay, clock.clone(), opts).await.unwrap();
    within(10.0, "the end of the log", peer.wait_finished()).await;
    let mut transitions = Vec::new();
    while let Ok(e) = events.try_recv() {
        if let SessionEvent::Gnss(tr) = e {
            transitions.push((tr.to, vehicle_s(&peer, tr.t_us)));
        }
    }
    let report = peer.stop().await.unwrap();
    // Log seconds 2..4 at twice the speed: vehicle seconds 1..2.
    let degraded = transitions
        .iter()
        .find(|(to, _)| *to == GnssState::Degraded)
        .map(|(_, t)| *t)
        .expect("degraded");
    assert!((1.0..1.6).contains(&degraded), "{transitions:?}");
    let r = &report.vehicle;
    assert!(r.stats().rewritten >= 10 + 4, "{:?}", r.stats());
    assert_eq!(r.stats().emitted, frames.len() as u64);
    assert_eq!(
        report.stats.frames_sent,
        frames.len() as u64 + replies(&report.frames)
    );
    // The bridge asked for what the log lacks and got ACKs from the replayed autopilot.
    assert!(r
        .record()
        .heard
        .iter()
        .any(|h| matches!(h.message, MavMessage::COMMAND_LONG(_))));
    // Every frame the replay sent reached the bridge's link.
    let sent = report.stats.frames_sent;
    wait_stats(&link, 5.0, "every replayed frame", |s| s.frames_rx >= sent).await;
}

/// Frames the replay sent that are not from the log: its answers to the bridge.
fn replies(frames: &[groundcam::sitl::peer::PeerFrame]) -> u64 {
    frames
        .iter()
        .filter(|f| f.direction == groundcam::sitl::peer::Direction::Sent)
        .filter(|f| match f.message {
            // ACKs, and PARAM_VALUE for the bridge's start-up parameter check.
            MavMessage::COMMAND_ACK(_) | MavMessage::PARAM_VALUE(_) => true,
            // The log's own origin is due at 0; answers to REQUEST_MESSAGE come later.
            MavMessage::GPS_GLOBAL_ORIGIN(_) => f.due_us != Some(0),
            _ => false,
        })
        .count() as u64
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_like_ardupilot_sitl_port_5760() {
    let clock = SystemClock::shared();
    let peer = SitlPeer::start(
        SimAutopilot::from_scenario(&Scenario::embedded("short").unwrap()).unwrap(),
        clock.clone(),
        PeerOptions::new(LinkUrl::parse("tcpin:127.0.0.1:0").unwrap()),
    )
    .await
    .unwrap();
    let port = peer.local_addr().unwrap().port();
    let link = MavLink::open(
        LinkOptions::new(LinkUrl::parse(&format!("tcpout:127.0.0.1:{port}")).unwrap()),
        clock.clone(),
    );
    let session = Session::spawn(
        link.clone(),
        clock.clone(),
        SessionConfig::from_settings(&settings(), None),
    );
    session.set_estimate_ready(true);
    let v = wait_view(&session, "target and origin over TCP", |v| {
        v.target.is_some() && v.origin.is_some() && v.gnss == GnssState::Good
    })
    .await;
    assert_eq!(v.target.unwrap().system, 1);
    assert_eq!(peer.stats().connections, 1);
    peer.stop().await.unwrap();
}
