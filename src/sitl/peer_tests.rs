use super::*;
use crate::clock::ManualClock;
use crate::link::apm::{self, MavCmd};
use crate::link::framing::FrameEncoder;
use crate::link::framing::RawFrame;
use crate::sitl::autopilot::SimAutopilot;
use crate::sitl::scenario::Scenario;
use crate::sitl::vehicle::run_offline;
use crate::telemetry::TlogSlice;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpStream, UdpSocket};

fn vehicle() -> SimAutopilot {
    SimAutopilot::from_scenario(&Scenario::embedded("short").unwrap()).unwrap()
}

fn url(s: &str) -> LinkUrl {
    LinkUrl::parse(s).unwrap()
}

/// Receive datagrams until `n` frames have arrived (5 s at most).
async fn recv_frames(sock: &UdpSocket, n: usize) -> Vec<RawFrame> {
    let mut got = Vec::new();
    let mut buf = vec![0u8; 65_536];
    let mut scanner = FrameScanner::new();
    tokio::time::timeout(Duration::from_secs(5), async {
        while got.len() < n {
            let (len, _) = sock.recv_from(&mut buf).await.unwrap();
            scanner.push(&buf[..len]);
            got.extend(std::iter::from_fn(|| scanner.next_frame()));
            scanner.discard_partial();
        }
    })
    .await
    .unwrap_or_else(|_| panic!("timed out: {} of {n} frames", got.len()));
    got
}

fn command(cmd: MavCmd, p1: f32) -> Vec<u8> {
    let msg = MavMessage::COMMAND_LONG(apm::COMMAND_LONG_DATA {
        param1: p1,
        command: cmd,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    FrameEncoder::new()
        .encode(1, 197, &msg, false)
        .raw_bytes()
        .to_vec()
}

#[tokio::test]
async fn a_manual_clock_paces_the_vehicle_frame_for_frame() {
    let bridge = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let addr = bridge.local_addr().unwrap();
    let clock = ManualClock::new(1_000, 1_700_000_000_000_000);
    let peer = SitlPeer::start(
        vehicle(),
        Arc::new(clock.clone()),
        PeerOptions::new(url(&format!("udpout:{addr}"))),
    )
    .await
    .unwrap();
    let mut twin = vehicle();
    let mut expected = run_offline(&mut twin, 0);
    let first = recv_frames(&bridge, expected.len()).await;
    for step in 1..=10u64 {
        clock.advance_us(250_000);
        peer.wake();
        peer.wait_until(step * 250_000).await;
        let before = expected.len();
        let mut more = Vec::new();
        twin.poll(step * 250_000, &mut more);
        expected.extend(more);
        let got = recv_frames(&bridge, expected.len() - before).await;
        for (g, e) in got.iter().zip(&expected[before..]) {
            assert_eq!(g.as_bytes(), e.frame.as_bytes(), "step {step}");
        }
    }
    assert_eq!(first.len(), 7, "six streams and the origin at t = 0");
    let s = peer.stats();
    assert_eq!(s.frames_sent, expected.len() as u64);
    // Nothing more arrives while the clock stands still.
    let mut buf = [0u8; 512];
    assert!(
        tokio::time::timeout(Duration::from_millis(100), bridge.recv_from(&mut buf))
            .await
            .is_err()
    );
    let report = peer.stop().await.unwrap();
    assert_eq!(report.frames.len(), expected.len());
    assert!(report.frames.iter().all(|f| f.direction == Direction::Sent));
    assert_eq!(report.start_monotonic_us, 1_000);
}

#[tokio::test]
async fn commands_are_answered_and_everything_is_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let tlog = dir.path().join("peer.tlog");
    let clock = ManualClock::new(0, 1_700_000_000_000_000);
    let mut opts = PeerOptions::new(url("udpin:127.0.0.1:0"));
    opts.tlog = Some(tlog.clone());
    let peer = SitlPeer::start(vehicle(), Arc::new(clock.clone()), opts)
        .await
        .unwrap();
    let addr = peer.local_addr().unwrap();
    // Nobody has spoken yet: the frames due at t = 0 had nowhere to go.
    peer.wait_until(0).await;
    assert_eq!(peer.stats().frames_sent, 0);
    assert_eq!(peer.stats().unsent_no_peer, 7);

    let bridge = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    // Garbage first, then a request for the origin.
    bridge
        .send_to(&[0xFD, 9, 9, 9, 1, 2, 3], addr)
        .await
        .unwrap();
    bridge
        .send_to(&command(MavCmd::MAV_CMD_REQUEST_MESSAGE, 49.0), addr)
        .await
        .unwrap();
    let got = recv_frames(&bridge, 2).await;
    let msgs: Vec<MavMessage> = got.iter().map(|f| f.decode().unwrap()).collect();
    assert!(
        matches!(&msgs[0], MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_REQUEST_MESSAGE)
    );
    assert!(matches!(&msgs[1], MavMessage::GPS_GLOBAL_ORIGIN(_)));
    let s = peer.stats();
    assert_eq!(s.frames_received, 1);
    assert_eq!(s.garbage_bytes, 7);

    // Stream on: the peer now talks to us.
    clock.advance_us(100_000);
    peer.wake();
    recv_frames(&bridge, 2).await; // ATTITUDE at 50 and 100 ms
    let report = peer.stop().await.unwrap();
    assert_eq!(report.vehicle.record().heard.len(), 1);
    // The tlog holds what crossed the socket, both ways, in order.
    let data = std::fs::read(&tlog).unwrap();
    let recs: Vec<_> = TlogSlice::new(&data).collect();
    assert_eq!(recs.len(), report.frames.len());
    assert_eq!(recs[0].header.component_id, 197, "the request comes first");
    assert!(matches!(recs[1].message, MavMessage::COMMAND_ACK(_)));
    assert_eq!(recs[0].t_us, 1_700_000_000_000_000);
    assert_eq!(recs.last().unwrap().t_us, 1_700_000_000_100_000);
}

#[tokio::test]
async fn tcp_in_serves_the_newest_client() {
    let clock = ManualClock::new(0, 0);
    let peer = SitlPeer::start(
        vehicle(),
        Arc::new(clock.clone()),
        PeerOptions::new(url("tcpin:127.0.0.1:0")),
    )
    .await
    .unwrap();
    let addr = peer.local_addr().unwrap();
    let mut client = TcpStream::connect(addr).await.unwrap();
    let mut scanner = FrameScanner::new();
    let mut buf = vec![0u8; 4096];
    // Wait for the accept, then move time so frames are due.
    tokio::time::timeout(Duration::from_secs(5), async {
        while peer.stats().connections == 0 {
            peer.wake();
            tokio::task::yield_now().await;
        }
    })
    .await
    .unwrap();
    clock.advance_us(1_000_000);
    peer.wake();
    let mut frames = Vec::new();
    tokio::time::timeout(Duration::from_secs(5), async {
        while frames.len() < 20 {
            let n = client.read(&mut buf).await.unwrap();
            scanner.push(&buf[..n]);
            frames.extend(std::iter::from_fn(|| scanner.next_frame()));
        }
    })
    .await
    .unwrap();
    assert!(frames.iter().all(|f| f.header().system_id == 1));
    client
        .write_all(&command(MavCmd::MAV_CMD_SET_EKF_SOURCE_SET, 3.0))
        .await
        .unwrap();
    tokio::time::timeout(Duration::from_secs(5), async {
        while peer.vehicle().source_set() != 3 {
            tokio::task::yield_now().await;
        }
    })
    .await
    .unwrap();
    // A second client (a bridge that restarted) takes over.
    let mut second = TcpStream::connect(addr).await.unwrap();
    tokio::time::timeout(Duration::from_secs(5), async {
        while peer.stats().connections < 2 {
            tokio::task::yield_now().await;
        }
    })
    .await
    .unwrap();
    clock.advance_us(500_000);
    peer.wake();
    let mut scanner = FrameScanner::new();
    let mut n = 0;
    tokio::time::timeout(Duration::from_secs(5), async {
        while n < 5 {
            let len = second.read(&mut buf).await.unwrap();
            scanner.push(&buf[..len]);
            n += std::iter::from_fn(|| scanner.next_frame()).count();
        }
    })
    .await
    .unwrap();
    peer.stop().await.unwrap();
}

#[tokio::test]
async fn serial_is_refused_with_a_clear_message() {
    let e = SitlPeer::start(
        vehicle(),
        Arc::new(ManualClock::default()),
        PeerOptions::new(url("serial:/dev/null:57600")),
    )
    .await
    .err()
    .unwrap();
    assert!(
        e.to_string().contains("udpin, udpout, tcpin or tcpout"),
        "{e}"
    );
}
