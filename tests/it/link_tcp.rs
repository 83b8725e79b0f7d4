//! The MAVLink link over real TCP loopback sockets: reconnection, both directions, and
//! exact accounting of 1 MB of random bytes.

use std::time::{Duration, Instant};

use crate::common::fake_autopilot::*;
use crate::common::{wait_state, wait_stats, within};
use groundcam::clock::SystemClock;
use groundcam::link::heartbeat::companion_heartbeat;
use groundcam::link::{AutopilotLink, LinkError, LinkOptions, LinkState, LinkUrl, MavLink};
use mavlink::Message;

async fn next_heartbeat_from(link: &MavLink, system: u32) {
    let mut inbox = link.subscribe();
    within(10.0, "an autopilot heartbeat", async {
        while let Some(r) = inbox.recv().await {
            if r.message.message_id() == 0 && r.header.system_id == system {
                return;
            }
        }
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcpout_survives_a_five_second_outage() {
    let ap = FakeAutopilot::start(
        ApTransport::TcpServer("127.0.0.1:0".parse().unwrap()),
        FakeAutopilotConfig {
            heartbeat_period: Duration::from_millis(200),
            ..Default::default()
        },
    )
    .await;
    let url = LinkUrl::parse(&format!("tcpout:{}", ap.local_addr())).unwrap();
    let link = MavLink::open(LinkOptions::new(url), SystemClock::shared());
    wait_state(&link, 10.0, |s| s == LinkState::Up).await;
    next_heartbeat_from(&link, 1).await;
    link.send(&companion_heartbeat())
        .await
        .expect("sent while up");

    let dropped = Instant::now();
    ap.drop_link(Duration::from_secs(5));
    wait_state(&link, 10.0, |s| s == LinkState::Down).await;
    // While down, sends fail at once instead of waiting for the reconnection.
    assert_eq!(
        link.send(&companion_heartbeat()).await,
        Err(LinkError::Down)
    );
    wait_state(&link, 20.0, |s| s == LinkState::Up).await;
    assert!(
        dropped.elapsed() >= Duration::from_secs(5),
        "back only after the outage"
    );
    next_heartbeat_from(&link, 1).await;
    link.send(&companion_heartbeat())
        .await
        .expect("sent after reconnecting");
    let st = link.stats();
    assert_eq!(st.reconnects, 1, "{st:?}");
    assert!(
        st.connect_failures >= 1,
        "refused while the autopilot was away: {st:?}"
    );
    assert!(st.send_errors >= 1);
    assert!(
        st.last_error
            .as_deref()
            .unwrap_or("")
            .contains("cannot connect"),
        "{st:?}"
    );
    assert_eq!(ap.connections(), 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcpin_accepts_a_returning_client() {
    let link = MavLink::open(
        LinkOptions::new(LinkUrl::parse("tcpin:127.0.0.1:0").unwrap()),
        SystemClock::shared(),
    );
    wait_state(&link, 5.0, |s| s == LinkState::Listening).await;
    let ap = FakeAutopilot::start(
        ApTransport::TcpClient(link.local_addr().unwrap()),
        FakeAutopilotConfig::default(),
    )
    .await;
    wait_state(&link, 5.0, |s| s == LinkState::Up).await;
    next_heartbeat_from(&link, 1).await;
    ap.drop_link(Duration::from_millis(300));
    wait_stats(&link, 10.0, "the client back", |s| {
        s.reconnects == 1 && s.state == LinkState::Up
    })
    .await;
    next_heartbeat_from(&link, 1).await;
    // Our frames reach the client.
    link.send(&companion_heartbeat()).await.unwrap();
    ap.wait_heard(Duration::from_secs(5), "our heartbeat", |h| {
        of_kind(h, 0).next().cloned()
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_megabyte_of_random_bytes_is_counted_exactly() {
    let ap = FakeAutopilot::start(
        ApTransport::TcpServer("127.0.0.1:0".parse().unwrap()),
        FakeAutopilotConfig::default(),
    )
    .await;
    let url = LinkUrl::parse(&format!("tcpout:{}", ap.local_addr())).unwrap();
    let link = MavLink::open(LinkOptions::new(url), SystemClock::shared());
    next_heartbeat_from(&link, 1).await;
    let before = link.stats();
    assert_eq!(before.garbage_bytes, 0);
    const N: u64 = 1 << 20;
    ap.inject_garbage(2024, N as usize);
    let st = wait_stats(&link, 30.0, "1 MB scanned", |s| {
        s.garbage_bytes >= N - 2_000
    })
    .await;
    // Every injected byte is garbage, except any that happened to form a valid frame.
    assert!(st.garbage_bytes <= N, "{st:?}");
    assert!(
        st.crc_errors > 100,
        "false start markers fail their checksum: {st:?}"
    );
    next_heartbeat_from(&link, 1).await;
    let after = link.stats();
    assert_eq!(after.reconnects, 0);
    assert!(after.frames_rx > before.frames_rx);
}
