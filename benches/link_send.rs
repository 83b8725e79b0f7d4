//! The MAVLink send path: what frame capture → VISION_POSITION_ESTIMATE on the socket costs
//! inside the link layer (issue 4: p50 ≤ 5 ms, p99 ≤ 20 ms end to end).
//!
//! Run: `cargo bench --bench link_send`. Prints
//! 1. criterion timings of the pure parts (decide + build, MAVLink 2 encoding), against the
//!    cost of copying the 21-float covariance as a floor;
//! 2. the latency distribution (p50/p99/max) of capture → `Written::t_us` through a running
//!    `MavLink` + `Session` on UDP loopback while a fake autopilot streams telemetry, against a
//!    bare tokio `send_to` of the same bytes measured in the same run.

#[path = "../tests/it/common/fake_autopilot.rs"]
#[allow(dead_code)]
mod fake_autopilot;

use std::collections::BTreeMap;
use std::hint::black_box;
use std::time::Duration;

use criterion::Criterion;
use fake_autopilot::{ApTransport, FakeAutopilot, FakeAutopilotConfig, ATTITUDE, GPS_RAW_INT};
use groundcam::clock::{SharedClock, SystemClock};
use groundcam::config::Settings;
use groundcam::link::apm::{self, MavMessage};
use groundcam::link::framing::FrameEncoder;
use groundcam::link::settings::{SendMode, SenderSettings};
use groundcam::link::vehicle::Attitude;
use groundcam::link::{
    AutopilotLink, GnssState, LinkOptions, LinkState, LinkUrl, MavLink, PositionSample, Session,
    SessionConfig, VehicleView, VisionSender,
};

fn sample(t: u64) -> PositionSample {
    PositionSample {
        capture_t_us: t,
        ned_m: [12.0, -3.0, -20.0],
        sigma_m: [0.5, 0.8, 2.0],
        track_id: 1,
    }
}

fn view() -> VehicleView {
    VehicleView {
        gnss: GnssState::Degraded,
        attitude: Some(Attitude {
            t_us: 0,
            roll: 0.0,
            pitch: 0.0,
            yaw: 1.0,
            rates: [0.0; 3],
        }),
        ..Default::default()
    }
}

fn pure(c: &mut Criterion) {
    let v = view();
    let mut sender = VisionSender::new(SenderSettings {
        max_rate_hz: 200.0,
        ..Default::default()
    });
    let mut t = 1_000_000u64;
    c.bench_function("baseline: copy a 21-float covariance", |b| {
        let src = [1.0f32; 21];
        b.iter(|| black_box(black_box(src)))
    });
    c.bench_function("VisionSender::decide (policy + message)", |b| {
        b.iter(|| {
            t += 10_000;
            black_box(sender.decide(t, &sample(t), &v))
        })
    });
    let msg = MavMessage::VISION_POSITION_ESTIMATE(apm::VISION_POSITION_ESTIMATE_DATA {
        covariance: [0.25; 21],
        ..Default::default()
    });
    let mut enc = FrameEncoder::new();
    c.bench_function("FrameEncoder::encode (MAVLink 2 frame)", |b| {
        b.iter(|| black_box(enc.encode(1, 197, black_box(&msg), false)))
    });
}

fn percentiles(mut v: Vec<u64>) -> (u64, u64, u64) {
    v.sort_unstable();
    let p = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    (p(0.5), p(0.99), *v.last().unwrap())
}

async fn latency(n: usize) -> (Vec<u64>, Vec<u64>) {
    let clock: SharedClock = SystemClock::shared();
    let link = MavLink::open(
        LinkOptions::new(LinkUrl::parse("udpin:127.0.0.1:0").unwrap()),
        clock.clone(),
    );
    let mut w = link.watch_state();
    w.wait_for(|s| *s == LinkState::Listening).await.unwrap();
    let addr = link.local_addr().unwrap();
    // Telemetry at ArduPilot-like rates keeps the reader and the session busy meanwhile.
    let _ap = FakeAutopilot::start(
        ApTransport::UdpOut(addr),
        FakeAutopilotConfig {
            rates_hz: BTreeMap::from([
                (GPS_RAW_INT, 5.0),
                (ATTITUDE, 50.0),
                (33, 10.0),
                (193, 2.0),
            ]),
            ..Default::default()
        },
    )
    .await;
    let settings = Settings {
        sender: SenderSettings {
            send: SendMode::Always,
            max_rate_hz: 1000.0,
            ..Default::default()
        },
        ..Default::default()
    };
    let session = Session::spawn(
        link.clone(),
        clock.clone(),
        SessionConfig::from_settings(&settings, None),
    );
    let mut s = session.watch();
    s.wait_for(|v| v.target.is_some()).await.unwrap();
    let mut sender = VisionSender::new(settings.sender.clone());

    // A 500 Hz frame clock: 20× the paper's camera, so the run stays short.
    let mut tick = tokio::time::interval(Duration::from_millis(2));
    let mut ours = Vec::with_capacity(n);
    while ours.len() < n {
        tick.tick().await;
        let capture = clock.monotonic_us();
        if let Ok(m) =
            sender.decide_message(clock.monotonic_us(), &sample(capture), &session.view())
        {
            if let Ok(w) = link.send(&m).await {
                ours.push(w.t_us - capture);
            }
        }
    }
    // Baseline: the same bytes with a bare tokio socket (no policy, encoding or lock).
    let raw = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let peer = link.udp_peer().unwrap();
    let bytes = FrameEncoder::new()
        .encode(
            1,
            197,
            &sender
                .decide_message(u64::MAX / 2, &sample(u64::MAX / 2), &view())
                .unwrap(),
            false,
        )
        .raw_bytes()
        .to_vec();
    let mut bare = Vec::with_capacity(n);
    while bare.len() < n {
        tick.tick().await;
        let t0 = clock.monotonic_us();
        raw.send_to(&bytes, peer).await.unwrap();
        bare.push(clock.monotonic_us() - t0);
    }
    (ours, bare)
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    pure(&mut c);
    c.final_summary();

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let n = 5000;
    let (ours, bare) = rt.block_on(latency(n));
    let (p50, p99, max) = percentiles(ours);
    let (b50, b99, bmax) = percentiles(bare);
    println!("capture -> VISION_POSITION_ESTIMATE written (link layer, UDP loopback, {n} frames, telemetry streaming):");
    println!("  groundcam send path : p50 {p50} us, p99 {p99} us, max {max} us");
    println!("  bare tokio send_to  : p50 {b50} us, p99 {b99} us, max {bmax} us");
    println!(
        "  ratio (ours / bare) : p50 {:.2}x, p99 {:.2}x",
        p50 as f64 / b50.max(1) as f64,
        p99 as f64 / b99.max(1) as f64
    );
}
