//! The serial path: a pty pair made in-process, and a socat pty pair that disappears and
//! comes back (a USB serial adapter unplugged and plugged in again).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use crate::common::fake_autopilot::*;
use crate::common::{wait_state, wait_stats, within};
use groundcam::clock::SystemClock;
use groundcam::config::Settings;
use groundcam::link::{
    AutopilotLink, LinkOptions, LinkState, LinkUrl, MavLink, Session, SessionConfig,
};
use mavlink::Message;

fn serial_url(path: &str) -> LinkUrl {
    LinkUrl::parse(&format!("serial:{path}:115200")).unwrap()
}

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
async fn pty_pair_carries_mavlink_both_ways() {
    let (master, slave) = tokio_serial::SerialStream::pair().expect("pty pair");
    let name = tokio_serial::SerialPort::name(&slave).expect("pty name");
    let clock = SystemClock::shared();
    let link = MavLink::open(LinkOptions::new(serial_url(&name)), clock.clone());
    wait_state(&link, 5.0, |s| s == LinkState::Up).await;
    let ap = FakeAutopilot::start(ApTransport::Pty(master), FakeAutopilotConfig::default()).await;
    let session = Session::spawn(
        link.clone(),
        clock.clone(),
        SessionConfig::from_settings(&Settings::default(), None),
    );
    let mut w = session.watch();
    within(
        10.0,
        "target over the pty",
        w.wait_for(|v| v.target.is_some() && v.origin.is_some()),
    )
    .await
    .unwrap();
    ap.wait_heard(Duration::from_secs(5), "our heartbeat over the pty", |h| {
        of_kind(h, 0).next().cloned()
    })
    .await;
    ap.inject_garbage(3, 64 * 1024);
    wait_stats(&link, 20.0, "garbage counted", |s| {
        s.garbage_bytes >= 60_000
    })
    .await;
    next_heartbeat_from(&link, 1).await;
    drop(slave);
}

fn start_socat(a: &Path, b: &Path) -> Child {
    Command::new("socat")
        .arg(format!("pty,raw,echo=0,link={}", a.display()))
        .arg(format!("pty,raw,echo=0,link={}", b.display()))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("socat (installed by scripts/setup.sh)")
}

async fn wait_exists(paths: &[&PathBuf]) {
    within(10.0, "socat's pty links", async {
        let mut tick = tokio::time::interval(Duration::from_millis(10));
        loop {
            tick.tick().await;
            if paths.iter().all(|p| p.exists()) {
                return;
            }
        }
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_vanished_serial_device_is_reopened_when_it_returns() {
    let dir = tempfile::tempdir().unwrap();
    let (ap_end, our_end) = (dir.path().join("ttyAP"), dir.path().join("ttyGC"));
    let mut socat = start_socat(&ap_end, &our_end);
    wait_exists(&[&ap_end, &our_end]).await;
    let link = MavLink::open(
        LinkOptions::new(serial_url(our_end.to_str().unwrap())),
        SystemClock::shared(),
    );
    let _ap = FakeAutopilot::start(
        ApTransport::SerialPath(ap_end.to_str().unwrap().to_string()),
        FakeAutopilotConfig {
            heartbeat_period: Duration::from_millis(200),
            ..Default::default()
        },
    )
    .await;
    wait_state(&link, 10.0, |s| s == LinkState::Up).await;
    next_heartbeat_from(&link, 1).await;

    // Unplugged: the device disappears.
    socat.kill().unwrap();
    socat.wait().unwrap();
    wait_state(&link, 10.0, |s| s == LinkState::Down).await;
    wait_stats(&link, 10.0, "failed reopen attempts", |s| {
        s.connect_failures >= 2
    })
    .await;

    // Plugged back in.
    let mut socat = start_socat(&ap_end, &our_end);
    wait_exists(&[&ap_end, &our_end]).await;
    wait_state(&link, 15.0, |s| s == LinkState::Up).await;
    next_heartbeat_from(&link, 1).await;
    assert_eq!(link.stats().reconnects, 1);
    socat.kill().unwrap();
    socat.wait().unwrap();
}
