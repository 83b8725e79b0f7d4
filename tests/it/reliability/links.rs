//! The links' edge cases of the sweep: a stray or junk TCP client on `tcpin`, a ground
//! station on the same `udpin` port, and a GPS fix type the dialect lacks, sent by pymavlink.

use std::collections::BTreeSet;
use std::time::Duration;

use groundcam::clock::SystemClock;
use groundcam::config::Settings;
use groundcam::link::apm::{self, MavMessage};
use groundcam::link::{
    AutopilotLink, GnssState, LinkOptions, LinkState, LinkUrl, MavLink, PositionSample, Session,
    SessionConfig, SessionEvent, VisionSender,
};
use mavlink::MavHeader;
use rand::{Rng, SeedableRng};
use tokio::io::AsyncWriteExt;

use crate::common::fake_autopilot::*;
use crate::common::{wait_state, wait_stats, within};

const VPE: u32 = 102;

fn estimate(i: u32) -> MavMessage {
    MavMessage::VISION_POSITION_ESTIMATE(apm::VISION_POSITION_ESTIMATE_DATA {
        usec: 1_000 + i as u64,
        x: i as f32,
        ..Default::default()
    })
}

/// The estimates (by their x) the fake autopilot has heard.
fn estimates_heard(h: &[Heard]) -> BTreeSet<u32> {
    of_kind(h, VPE)
        .filter_map(|m| match &m.msg {
            MavMessage::VISION_POSITION_ESTIMATE(v) => Some(v.x as u32),
            _ => None,
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_port_scan_and_a_junk_client_on_tcpin_cost_the_autopilot_no_estimate() {
    let link = MavLink::open(
        LinkOptions::new(LinkUrl::parse("tcpin:127.0.0.1:0").unwrap()),
        SystemClock::shared(),
    );
    wait_state(&link, 5.0, |s| s == LinkState::Listening).await;
    let addr = link.local_addr().unwrap();
    let ap = FakeAutopilot::start(
        ApTransport::TcpClient(addr),
        FakeAutopilotConfig {
            heartbeat_period: Duration::from_millis(200),
            ..Default::default()
        },
    )
    .await;
    within(10.0, "the autopilot identified by its heartbeat", async {
        while link.autopilot_peer().is_none() {
            let _ = tokio::time::timeout(Duration::from_millis(20), link.subscribe().recv()).await;
        }
    })
    .await;

    // A junk client connects and streams 1 MB of random bytes while staying connected.
    let mut junk = tokio::net::TcpStream::connect(addr).await.unwrap();
    wait_stats(&link, 10.0, "the junk client accepted", |s| {
        s.tcp_clients == 2
    })
    .await;
    let mut bytes = vec![0u8; 1 << 20];
    rand_chacha::ChaCha8Rng::seed_from_u64(15).fill(&mut bytes[..]);
    let junk_task = tokio::spawn(async move {
        junk.write_all(&bytes).await.unwrap();
        junk
    });
    for i in 0..50 {
        link.send(&estimate(i))
            .await
            .expect("sent while the junk flows");
    }
    // A port scan: connect, then close at once.
    let scan = tokio::net::TcpStream::connect(addr).await.unwrap();
    wait_stats(&link, 10.0, "the scan accepted", |s| s.tcp_clients == 3).await;
    drop(scan);
    wait_stats(&link, 10.0, "the scan gone", |s| s.tcp_clients == 2).await;
    for i in 50..100 {
        link.send(&estimate(i)).await.expect("sent after the scan");
    }
    let _junk = junk_task.await.unwrap();
    wait_stats(&link, 30.0, "the junk scanned", |s| {
        s.garbage_bytes >= (1 << 20) - 4096
    })
    .await;

    let got = ap
        .wait_heard(Duration::from_secs(20), "every estimate", |h| {
            let got = estimates_heard(h);
            (got.len() == 100).then_some(got)
        })
        .await;
    assert_eq!(got, (0..100).collect::<BTreeSet<u32>>());
    let st = link.stats();
    assert_eq!(st.state, LinkState::Up, "{st:?}");
    assert_eq!(st.reconnects, 0, "the autopilot was never replaced: {st:?}");
    assert_eq!(ap.connections(), 1);

    // The autopilot goes away while the junk client stays: nothing is sent to the junk, the
    // link waits, and the autopilot's return gets our frames again.
    ap.drop_link(Duration::from_millis(500));
    wait_state(&link, 10.0, |s| s == LinkState::Listening).await;
    assert_eq!(link.stats().tcp_clients, 1);
    wait_stats(&link, 20.0, "the autopilot back", |s| {
        s.state == LinkState::Up && s.reconnects == 1 && s.tcp_clients == 2
    })
    .await;
    link.send(&estimate(100)).await.unwrap();
    ap.wait_heard(
        Duration::from_secs(10),
        "the estimate after the return",
        |h| estimates_heard(h).contains(&100).then_some(()),
    )
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ground_station_on_udpin_does_not_take_the_replies() {
    let link = MavLink::open(
        LinkOptions::new(LinkUrl::parse("udpin:127.0.0.1:0").unwrap()),
        SystemClock::shared(),
    );
    wait_state(&link, 5.0, |s| s == LinkState::Listening).await;
    let addr = link.local_addr().unwrap();
    let ap = FakeAutopilot::start(
        ApTransport::UdpOut(addr),
        FakeAutopilotConfig {
            heartbeat_period: Duration::from_millis(200),
            ..Default::default()
        },
    )
    .await;
    let mut inbox = link.subscribe();
    within(10.0, "the autopilot identified", async {
        while link.autopilot_peer().is_none() {
            let _ = tokio::time::timeout(Duration::from_millis(20), inbox.recv()).await;
        }
    })
    .await;
    let ap_addr = link.udp_peer().expect("replying to the autopilot");

    // A ground station's heartbeats from another port, then one more frame of it: once that
    // second one is delivered, the first datagram has been handled in full.
    let gcs = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let frame = |seq: u8| {
        let mut raw = mavlink::MAVLinkV2MessageRaw::new();
        raw.serialize_message(
            MavHeader {
                system_id: 255,
                component_id: 190,
                sequence: seq,
            },
            &groundcam::link::heartbeat::gcs_heartbeat(),
        );
        raw.raw_bytes().to_vec()
    };
    for seq in [1u8, 2] {
        gcs.send_to(&frame(seq), addr).await.unwrap();
    }
    within(10.0, "both ground-station heartbeats delivered", async {
        let mut n = 0;
        while n < 2 {
            let r = inbox.recv().await.unwrap();
            n += (r.header.system_id == 255) as u32;
        }
    })
    .await;
    assert_eq!(link.udp_peer(), Some(ap_addr), "the GCS took the replies");
    for i in 0..20 {
        link.send(&estimate(i)).await.unwrap();
    }
    let got = ap
        .wait_heard(Duration::from_secs(10), "every estimate", |h| {
            let got = estimates_heard(h);
            (got.len() == 20).then_some(got)
        })
        .await;
    assert_eq!(got.len(), 20);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_gps_fix_type_the_dialect_lacks_does_not_degrade_gnss() {
    let root = env!("CARGO_MANIFEST_DIR");
    let python = crate::common::mavpeer::python();
    let clock = SystemClock::shared();
    let link = MavLink::open(
        LinkOptions::new(LinkUrl::parse("udpin:127.0.0.1:0").unwrap()),
        clock.clone(),
    );
    wait_state(&link, 5.0, |s| s == LinkState::Listening).await;
    let port = link.local_addr().unwrap().port();
    let settings = Settings::default();
    let session = Session::spawn(
        link.clone(),
        clock.clone(),
        SessionConfig::from_settings(&settings, None),
    );
    let mut events = session.events();
    let mut inbox = link.subscribe();
    let mut child = tokio::process::Command::new(&python)
        .arg(format!("{root}/tests/interop/unknown_fix.py"))
        .args(["--port", &port.to_string(), "--fix", "9", "--seconds", "5"])
        .kill_on_drop(true)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("start pymavlink");

    // Fifteen reports (3 s at 5 Hz: three times the GPS silence timeout), each kept.
    let fixes = within(30.0, "15 GPS_RAW_INT from pymavlink", async {
        let mut fixes = Vec::new();
        while fixes.len() < 15 {
            let r = inbox.recv().await.unwrap();
            if let MavMessage::GPS_RAW_INT(g) = &r.message {
                fixes.push((g.fix_type, g.h_acc, g.satellites_visible));
            }
        }
        fixes
    })
    .await;
    // Read as a 3D fix (the stand-in), every other field as sent.
    assert!(fixes
        .iter()
        .all(|f| *f == (apm::GpsFixType::GPS_FIX_TYPE_3D_FIX, 400, 17)));
    let v = session.view();
    assert_eq!(v.gnss, GnssState::Good, "{v:?}");
    // So no estimate goes out: GNSS is fine.
    let mut sender = VisionSender::new(settings.sender.clone());
    let sample = PositionSample {
        capture_t_us: clock.monotonic_us(),
        ned_m: [1.0, 2.0, -10.0],
        sigma_m: [0.5, 0.5, 1.0],
        track_id: 1,
    };
    assert!(sender
        .decide_message(clock.monotonic_us(), &sample, &v)
        .is_err());
    let st = link.stats();
    assert!(st.substituted >= 15 && st.decode_errors == 0, "{st:?}");
    // Never degraded while the reports came (checked before the peer stops: its silence
    // afterwards would rightly degrade GNSS).
    while let Ok(ev) = events.try_recv() {
        if let SessionEvent::Gnss(t) = ev {
            assert_ne!(t.to, GnssState::Degraded, "{t:?}");
        }
    }
    let out = within(30.0, "pymavlink to finish", child.wait())
        .await
        .unwrap();
    assert!(out.success());
}
