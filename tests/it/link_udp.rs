//! The MAVLink link over real UDP loopback sockets against the fake autopilot.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::common::fake_autopilot::*;
use crate::common::{wait_state, wait_stats, within};
use groundcam::clock::{SharedClock, SystemClock};
use groundcam::config::Settings;
use groundcam::link::apm::{self, MavCmd, MavMessage};
use groundcam::link::connection::SigningOptions;
use groundcam::link::signing::SigningKey;
use groundcam::link::vision_sender::Decision;
use groundcam::link::{
    AutopilotLink, GnssState, LinkOptions, LinkState, LinkUrl, MavLink, PositionSample, Session,
    SessionConfig, SessionEvent, VehicleView, VisionSender,
};
use mavlink::Message;

fn udpin_link(clock: &SharedClock) -> MavLink {
    MavLink::open(
        LinkOptions::new(LinkUrl::parse("udpin:127.0.0.1:0").unwrap()),
        clock.clone(),
    )
}

async fn bound_udpin(clock: &SharedClock) -> (MavLink, std::net::SocketAddr) {
    let link = udpin_link(clock);
    wait_state(&link, 5.0, |s| s == LinkState::Listening).await;
    let addr = link.local_addr().expect("bound");
    (link, addr)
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

fn fast_config(system_id: u8) -> FakeAutopilotConfig {
    FakeAutopilotConfig {
        system_id,
        heartbeat_period: Duration::from_millis(250),
        rates_hz: BTreeMap::from([(GPS_RAW_INT, 5.0), (ATTITUDE, 25.0)]),
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn udpin_session_learns_the_vehicle_and_requests_what_is_missing() {
    let clock = SystemClock::shared();
    let (link, addr) = bound_udpin(&clock).await;
    let ap = FakeAutopilot::start(ApTransport::UdpOut(addr), fast_config(7)).await;
    let session = Session::spawn(
        link.clone(),
        clock.clone(),
        SessionConfig::from_settings(&Settings::default(), None),
    );
    session.set_estimate_ready(true);
    let mut inbox = link.subscribe();

    let v = wait_view(&session, "target, origin and good GNSS", |v| {
        v.target.is_some() && v.origin.is_some() && v.gnss == GnssState::Good
    })
    .await;
    assert_eq!(v.target.unwrap().system, 7);
    assert!((v.origin.unwrap().lat_deg - 47.3977419).abs() < 1e-7);
    assert_eq!(
        link.udp_peer().map(|p| p.ip().to_string()).as_deref(),
        Some("127.0.0.1")
    );

    // Our heartbeat: an unarmed onboard controller with the vehicle's system id.
    let hb = ap
        .wait_heard(Duration::from_secs(5), "our heartbeat as system 7", |h| {
            of_kind(h, 0).find(|m| m.header.system_id == 7).cloned()
        })
        .await;
    assert_eq!(hb.header.component_id, 197);
    let MavMessage::HEARTBEAT(d) = &hb.msg else {
        unreachable!()
    };
    assert_eq!(d.mavtype, apm::MavType::MAV_TYPE_ONBOARD_CONTROLLER);
    assert_eq!(d.autopilot, apm::MavAutopilot::MAV_AUTOPILOT_INVALID);
    assert!(d.base_mode.is_empty());

    // GLOBAL_POSITION_INT and EKF_STATUS_REPORT are not streamed: asked for at their rates.
    let wanted = ap
        .wait_heard(
            Duration::from_secs(10),
            "SET_MESSAGE_INTERVAL for 33 and 193",
            |h| {
                let ids: Vec<(u32, f32)> = h
                    .iter()
                    .filter_map(|m| match &m.msg {
                        MavMessage::COMMAND_LONG(c)
                            if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL =>
                        {
                            assert_eq!((c.target_system, c.target_component), (7, 1));
                            Some((c.param1 as u32, c.param2))
                        }
                        _ => None,
                    })
                    .collect();
                (ids.contains(&(33, 100_000.0)) && ids.contains(&(193, 500_000.0))).then_some(ids)
            },
        )
        .await;
    // Every stream is asked for once at once; GPS_RAW_INT (5 Hz) and ATTITUDE (25 Hz) arrive
    // fast enough and are not asked for again.
    for id in [24, 30] {
        assert_eq!(
            wanted.iter().filter(|(i, _)| *i == id).count(),
            1,
            "{wanted:?}"
        );
    }
    // The fake honours the request: GLOBAL_POSITION_INT now reaches us.
    within(5.0, "GLOBAL_POSITION_INT after the request", async {
        while let Some(r) = inbox.recv().await {
            if r.message.message_id() == GLOBAL_POSITION_INT {
                assert_eq!(r.header.system_id, 7);
                return;
            }
        }
    })
    .await;
    let st = link.stats();
    assert_eq!(st.state, LinkState::Up);
    assert!(st.frames_rx > 10 && st.frames_tx > 3, "{st:?}");
    assert_eq!((st.crc_errors, st.decode_errors), (0, 0));
}

/// The camera side as the bridge will run it: one sample per 40 ms frame, decided against the
/// session's view and written to the link.
struct FakeCamera {
    sent: Vec<(apm::VISION_POSITION_ESTIMATE_DATA, GnssState)>,
    latencies_us: Vec<u64>,
}

async fn camera_frames(
    link: &MavLink,
    clock: &SharedClock,
    session: &Session,
    sender: &mut VisionSender,
    cam: &mut FakeCamera,
    until: impl Fn(&VehicleView, &FakeCamera) -> bool,
) {
    let mut frame = tokio::time::interval(Duration::from_millis(40));
    let mut k = 0u64;
    within(30.0, "the camera loop's goal", async {
        loop {
            frame.tick().await;
            let capture = clock.monotonic_us();
            k += 1;
            let sample = PositionSample {
                capture_t_us: capture,
                ned_m: [10.0 + k as f64 * 0.01, -4.0, -15.0],
                sigma_m: [0.4, 0.6, 1.5],
                track_id: 1,
            };
            let view = session.view();
            if let Decision::Send(d) = sender.decide(clock.monotonic_us(), &sample, &view) {
                if let Ok(w) = link
                    .send(&MavMessage::VISION_POSITION_ESTIMATE(d.clone()))
                    .await
                {
                    cam.latencies_us.push(w.t_us - capture);
                    cam.sent.push((d, view.gnss));
                }
            }
            if until(&view, cam) {
                return;
            }
        }
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn estimates_flow_only_while_gnss_is_degraded_and_sources_switch() {
    let clock = SystemClock::shared();
    let (link, addr) = bound_udpin(&clock).await;
    let ap = FakeAutopilot::start(ApTransport::UdpOut(addr), fast_config(1)).await;
    let mut settings = Settings::default();
    settings.sender.switch_source_set = true;
    settings.gnss.recover_after_s = 1.0;
    let session = Session::spawn(
        link.clone(),
        clock.clone(),
        SessionConfig::from_settings(&settings, None),
    );
    session.set_estimate_ready(true);
    let mut events = session.events();
    let mut sender = VisionSender::new(settings.sender.clone());
    let mut cam = FakeCamera {
        sent: vec![],
        latencies_us: vec![],
    };

    // GNSS good: frames are processed, nothing is sent.
    camera_frames(&link, &clock, &session, &mut sender, &mut cam, |v, _| {
        v.gnss == GnssState::Good
    })
    .await;
    for _ in 0..10 {
        camera_frames(&link, &clock, &session, &mut sender, &mut cam, |_, _| true).await;
    }
    assert!(cam.sent.is_empty());
    let fix_lost = Instant::now();
    ap.set_fix(apm::GpsFixType::GPS_FIX_TYPE_NO_FIX);

    camera_frames(&link, &clock, &session, &mut sender, &mut cam, |_, c| {
        c.sent.len() >= 25
    })
    .await;
    let switch = ap
        .wait_heard(Duration::from_secs(5), "SET_EKF_SOURCE_SET 2", |h| {
            h.iter().find_map(|m| match &m.msg {
                MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_SET_EKF_SOURCE_SET => {
                    Some(c.clone())
                }
                _ => None,
            })
        })
        .await;
    assert_eq!(
        (switch.param1, switch.target_system, switch.target_component),
        (2.0, 1, 1)
    );

    // What the autopilot got is what the sender built, in order, with honest fields.
    let heard: Vec<apm::VISION_POSITION_ESTIMATE_DATA> = ap
        .wait_heard(Duration::from_secs(5), "25 estimates", |h| {
            let v: Vec<_> = h
                .iter()
                .filter_map(|m| match &m.msg {
                    MavMessage::VISION_POSITION_ESTIMATE(d) => Some(d.clone()),
                    _ => None,
                })
                .collect();
            (v.len() >= 25).then_some(v)
        })
        .await;
    assert!(ap
        .heard()
        .iter()
        .filter(|m| m.msg.message_id() == 102)
        .all(|m| m.at > fix_lost));
    for (got, (sent, gnss)) in heard.iter().zip(&cam.sent) {
        // Debug form: the NaN angles compare equal there.
        assert_eq!(format!("{got:?}"), format!("{sent:?}"));
        assert_eq!(*gnss, GnssState::Degraded);
    }
    for w in heard.windows(2) {
        assert!(w[1].usec > w[0].usec);
    }
    let d = &heard[0];
    assert!((d.covariance[0] - 0.16).abs() < 1e-6 && (d.covariance[6] - 0.36).abs() < 1e-6);
    assert!((d.covariance[11] - 2.25).abs() < 1e-6);
    assert!(
        d.roll.is_nan() && d.pitch.is_nan() && d.yaw.is_nan(),
        "no attitude: a ground camera measures none"
    );
    assert_eq!(cam.latencies_us.len(), cam.sent.len());

    let accepted = within(5.0, "the switch outcome", async {
        loop {
            if let SessionEvent::SourceSwitch(o) = events.recv().await.unwrap() {
                return o;
            }
        }
    })
    .await;
    assert_eq!(
        accepted,
        groundcam::link::commands::SwitchOutcome::Accepted {
            set: 2,
            attempts: 1
        }
    );

    // Recovery (1 s of good fixes here): back to the GNSS set, and the estimates stop once
    // the autopilot has acknowledged it.
    ap.set_fix(apm::GpsFixType::GPS_FIX_TYPE_RTK_FIXED);
    camera_frames(&link, &clock, &session, &mut sender, &mut cam, |v, _| {
        v.gnss == GnssState::Good
    })
    .await;
    ap.wait_heard(Duration::from_secs(5), "SET_EKF_SOURCE_SET 1", |h| {
        h.iter()
            .any(|m| matches!(&m.msg, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_SET_EKF_SOURCE_SET && c.param1 == 1.0))
            .then_some(())
    })
    .await;
    camera_frames(&link, &clock, &session, &mut sender, &mut cam, |v, _| {
        !v.ekf_may_use_vision
    })
    .await;
    let n = cam.sent.len();
    camera_frames(&link, &clock, &session, &mut sender, &mut cam, |_, _| true).await;
    for _ in 0..25 {
        camera_frames(&link, &clock, &session, &mut sender, &mut cam, |_, _| true).await;
    }
    assert_eq!(cam.sent.len(), n, "nothing sent once GNSS is good again");
    assert_eq!(sender.counters().sent as usize, n);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn random_bytes_are_counted_and_the_link_carries_on() {
    let clock = SystemClock::shared();
    let (link, addr) = bound_udpin(&clock).await;
    let ap = FakeAutopilot::start(ApTransport::UdpOut(addr), fast_config(1)).await;
    let session = Session::spawn(
        link.clone(),
        clock.clone(),
        SessionConfig::from_settings(&Settings::default(), None),
    );
    session.set_estimate_ready(true);
    wait_view(&session, "target", |v| v.target.is_some()).await;
    ap.inject_garbage(7, 1 << 20);
    let st = wait_stats(&link, 20.0, "garbage counted", |s| {
        s.garbage_bytes > 100_000
    })
    .await;
    assert!(st.crc_errors > 0 || st.garbage_bytes > 0);
    // Frames after the noise still decode: the GPS stream keeps GNSS good.
    let mut inbox = link.subscribe();
    within(5.0, "a heartbeat after the garbage", async {
        while let Some(r) = inbox.recv().await {
            if r.message.message_id() == 0 && r.header.system_id == 1 {
                return;
            }
        }
    })
    .await;
    assert_eq!(session.view().gnss, GnssState::Good);
    assert_eq!(session.view().target.unwrap().system, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn udpout_reaches_a_listening_autopilot() {
    let clock = SystemClock::shared();
    let ap = FakeAutopilot::start(
        ApTransport::UdpIn("127.0.0.1:0".parse().unwrap()),
        fast_config(4),
    )
    .await;
    let url = LinkUrl::parse(&format!("udpout:{}", ap.local_addr())).unwrap();
    let link = MavLink::open(LinkOptions::new(url), clock.clone());
    // Our heartbeat makes the autopilot learn our address; then it talks back.
    let session = Session::spawn(
        link.clone(),
        clock.clone(),
        SessionConfig::from_settings(&Settings::default(), None),
    );
    session.set_estimate_ready(true);
    let v = wait_view(&session, "target over udpout", |v| v.target.is_some()).await;
    assert_eq!(v.target.unwrap().system, 4);
    assert_eq!(link.stats().state, LinkState::Up);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mavlink1_autopilots_are_understood() {
    let clock = SystemClock::shared();
    let (link, addr) = bound_udpin(&clock).await;
    let cfg = FakeAutopilotConfig {
        version: mavlink::MavlinkVersion::V1,
        ..fast_config(2)
    };
    let _ap = FakeAutopilot::start(ApTransport::UdpOut(addr), cfg).await;
    let session = Session::spawn(
        link.clone(),
        clock.clone(),
        SessionConfig::from_settings(&Settings::default(), None),
    );
    session.set_estimate_ready(true);
    let v = wait_view(&session, "target and GNSS from v1 frames", |v| {
        v.target.is_some() && v.gnss == GnssState::Good && v.attitude.is_some()
    })
    .await;
    assert_eq!(v.target.unwrap().system, 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reboot_is_detected_and_the_origin_read_again() {
    let clock = SystemClock::shared();
    let (link, addr) = bound_udpin(&clock).await;
    let ap = FakeAutopilot::start(ApTransport::UdpOut(addr), fast_config(1)).await;
    let session = Session::spawn(
        link.clone(),
        clock.clone(),
        SessionConfig::from_settings(&Settings::default(), None),
    );
    session.set_estimate_ready(true);
    let mut events = session.events();
    let before = wait_view(&session, "origin", |v| v.origin.is_some()).await;
    // Let the vehicle be up for 2 s, so that its boot time clearly goes back on reboot.
    let mut inbox = link.subscribe();
    within(10.0, "time_boot_ms >= 2000", async {
        while let Some(r) = inbox.recv().await {
            if matches!(&r.message, MavMessage::ATTITUDE(a) if a.time_boot_ms >= 2000) {
                return;
            }
        }
    })
    .await;
    ap.reboot(Duration::from_millis(1500));
    let cause = within(15.0, "the reboot event", async {
        loop {
            if let SessionEvent::Rebooted(c) = events.recv().await.unwrap() {
                return c;
            }
        }
    })
    .await;
    assert!(
        matches!(
            cause,
            groundcam::link::autopilot::RebootCause::BootTimeWentBack { .. }
        ),
        "{cause:?}"
    );
    let after = wait_view(&session, "origin read again", |v| {
        v.origin.is_some() && v.reboots == 1
    })
    .await;
    assert_eq!(after.reset_epoch, before.reset_epoch + 1);
    // The origin request went out again after the reboot.
    let requests = ap
        .heard()
        .iter()
        .filter(|m| matches!(&m.msg, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_REQUEST_MESSAGE))
        .count();
    assert!(requests >= 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn signed_link_talks_to_a_signing_autopilot_and_refuses_unsigned_frames() {
    let key = [0x5au8; 32];
    let clock: SharedClock = Arc::new(SystemClock::new());
    let mut opts = LinkOptions::new(LinkUrl::parse("udpin:127.0.0.1:0").unwrap());
    opts.signing = Some(SigningOptions {
        key: SigningKey::new(key),
        link_id: 2,
        accept_unsigned: false,
    });
    let link = MavLink::open(opts, clock.clone());
    wait_state(&link, 5.0, |s| s == LinkState::Listening).await;
    let addr = link.local_addr().unwrap();
    // An unsigned autopilot speaks first; it must not become the target.
    let _intruder = FakeAutopilot::start(ApTransport::UdpOut(addr), fast_config(9)).await;
    wait_stats(&link, 5.0, "unsigned frames refused", |s| {
        s.signature_rejects > 3
    })
    .await;
    let signed = FakeAutopilot::start(
        ApTransport::UdpOut(addr),
        FakeAutopilotConfig {
            signing_key: Some(key),
            ..fast_config(1)
        },
    )
    .await;
    let session = Session::spawn(
        link.clone(),
        clock.clone(),
        SessionConfig::from_settings(&Settings::default(), None),
    );
    session.set_estimate_ready(true);
    let v = wait_view(&session, "the signed autopilot as target", |v| {
        v.target.is_some()
    })
    .await;
    assert_eq!(v.target.unwrap().system, 1);
    // The fake verifies with the mavlink crate's own signing code: hearing us proves our
    // signatures are valid.
    signed
        .wait_heard(
            Duration::from_secs(5),
            "a verified heartbeat from us",
            |h| of_kind(h, 0).next().cloned(),
        )
        .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[allow(deprecated)]
async fn a_vehicle_without_origin_gets_the_site_origin_when_gnss_is_lost() {
    let clock = SystemClock::shared();
    let (link, addr) = bound_udpin(&clock).await;
    let ap = FakeAutopilot::start(
        ApTransport::UdpOut(addr),
        FakeAutopilotConfig {
            origin: None,
            ..fast_config(1)
        },
    )
    .await;
    ap.set_fix(apm::GpsFixType::GPS_FIX_TYPE_NO_GPS);
    let mut settings = Settings::default();
    settings.sender.set_origin_if_missing = true;
    settings.sender.origin_retry_s = 0.5;
    let site = groundcam::link::GeoPoint {
        lat_deg: 46.5,
        lon_deg: 6.6,
        alt_msl_m: 410.25,
    };
    let session = Session::spawn(
        link.clone(),
        clock.clone(),
        SessionConfig::from_settings(&settings, Some(site)),
    );
    session.set_estimate_ready(true);
    let v = wait_view(&session, "the site origin adopted", |v| v.origin.is_some()).await;
    assert_eq!(v.gnss, GnssState::Degraded);
    let o = v.origin.unwrap();
    assert!((o.lat_deg - 46.5).abs() < 1e-7 && (o.lon_deg - 6.6).abs() < 1e-7);
    assert!((o.alt_msl_m - 410.25).abs() < 1e-3);
    let sets = ap
        .heard()
        .iter()
        .filter(|m| matches!(&m.msg, MavMessage::SET_GPS_GLOBAL_ORIGIN(d) if d.target_system == 1))
        .count();
    assert_eq!(
        sets, 1,
        "set once; the vehicle's GPS_GLOBAL_ORIGIN confirmed it"
    );
}
