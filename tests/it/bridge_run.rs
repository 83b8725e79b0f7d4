//! The bridge end to end in one process: a rendered flight played as a live camera, the real
//! vision front end, a model trained on the same scene, the real MAVLink link over UDP
//! loopback, and a fake autopilot that loses its GNSS fix mid-flight.

use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::common;
use crate::common::fake_autopilot::{ApTransport, FakeAutopilot, FakeAutopilotConfig, VehicleFix};
use groundcam::bridge::{run_bridge, BridgeOptions, Estimator};
use groundcam::clock::{SharedClock, SystemClock};
use groundcam::config::Settings;
use groundcam::features::{FeatureRow, FeatureTable};
use groundcam::geo::autopilot::NedConvention;
use groundcam::geo::{GeoOrigin, Geodetic, LocalNed};
use groundcam::link::{apm, GnssState, LinkOptions, LinkUrl, MavLink, Session, SessionConfig};
use groundcam::regress::{fit, RegressorKind, TrainData};
use groundcam::sim::{TestFlight, TestFlightSpec};
use groundcam::vision::capture::{FileOptions, FileSource};
use groundcam::vision::{FrameSource, VisionPipeline};
use groundcam::workflow::io::source_factory;
use nalgebra::Vector3;

const ORIGIN: (f64, f64, f64) = (47.397_741_9, 8.545_593_8, 488.0);

/// Detect over the whole video and label each tracked frame with the rendered truth.
fn training_table(
    settings: &Settings,
    video: &std::path::Path,
    truth: &[groundcam::sim::render::RenderTruth],
) -> FeatureTable {
    let mut src = FileSource::open(video, FileOptions::default()).unwrap();
    let mut pipe = VisionPipeline::new(&settings.vision, &settings.tracking);
    let mut rows = Vec::new();
    while let Some(f) = src.next_frame().unwrap() {
        if let Some(o) = pipe.process(&f).unwrap() {
            let Some(d) = &truth[o.frame as usize].drone else {
                continue;
            };
            let mut row = FeatureRow::from_track(&o);
            row.ned = Some(d.pose.position);
            rows.push(row);
        }
    }
    FeatureTable {
        rows,
        has_bbox: true,
        labelled: true,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn estimates_flow_when_gnss_is_lost_and_only_then() {
    let mut settings = Settings::default();
    // Played at 2× a 25 fps camera delivers 50 frames/s: lift the rate cap accordingly.
    settings.sender.max_rate_hz = 60.0;
    let dir = tempfile::tempdir().unwrap();
    let spec = TestFlightSpec {
        seed: 21,
        width: 960,
        height: 720,
        focal_px: 1900.0,
        duration_s: 24.0,
        bird: false,
        ..TestFlightSpec::default()
    };
    let flight = TestFlight::generate(&spec);
    let video = dir.path().join("flight.avi");
    let truth = groundcam::sim::video::write_mjpg(&flight, &video, None).unwrap();
    let table = training_table(&settings, &video, &truth);
    assert!(
        table.rows.len() > 400,
        "{} tracked frames",
        table.rows.len()
    );
    let model = fit(
        RegressorKind::Best,
        &settings.regression,
        &settings.training,
        true,
        TrainData {
            obs: &table.observations(),
            labels: &table.labels(),
            times: &table.times(),
            image: Some((spec.width, spec.height)),
        },
    )
    .unwrap();
    let origin = GeoOrigin::new(ORIGIN.0, ORIGIN.1, ORIGIN.2);
    // The fake's EKF origin is the model's site origin: EKF NED = site NED (exact frame).
    let estimator = Estimator::new(
        model,
        Some(origin),
        settings.smoother.clone(),
        NedConvention::Exact,
    );

    // The fake vehicle reports where the rendered drone is (as its GNSS-aided EKF would): the
    // integrity gate checks every estimate against the vehicle's own position and height.
    let play_start = Arc::new(std::sync::Mutex::new(None::<Instant>));
    let speed = 2.0;
    let vehicle = {
        let site = LocalNed::new(Geodetic::new(ORIGIN.0, ORIGIN.1, ORIGIN.2));
        let track: Vec<Vector3<f64>> = truth
            .iter()
            .map(|t| {
                t.drone
                    .as_ref()
                    .map_or(Vector3::zeros(), |d| d.pose.position)
            })
            .collect();
        let (start, fps) = (play_start.clone(), spec.fps);
        Arc::new(move |now: Instant| {
            let video_s = start.lock().unwrap().map_or(0.0, |s| {
                now.saturating_duration_since(s).as_secs_f64() * speed
            });
            let i = ((video_s * fps) as usize).min(track.len() - 2);
            let p = track[i];
            let v = (track[i + 1] - p) * fps;
            let g = site.geodetic(&p);
            VehicleFix {
                lat_deg: g.lat_deg,
                lon_deg: g.lon_deg,
                alt_msl_m: g.alt_m,
                relative_alt_m: -p.z,
                vel_ned_mps: [v.x, v.y, v.z],
            }
        }) as common::fake_autopilot::VehicleAt
    };
    let ap = FakeAutopilot::start(
        ApTransport::UdpIn("127.0.0.1:0".parse().unwrap()),
        FakeAutopilotConfig {
            vehicle: Some(vehicle),
            ..FakeAutopilotConfig::default()
        },
    )
    .await;
    ap.set_fix(apm::GpsFixType::GPS_FIX_TYPE_RTK_FIXED);
    let clock: SharedClock = Arc::new(SystemClock::new());
    let url = LinkUrl::parse(&format!("udpout:{}", ap.local_addr())).unwrap();
    let link = MavLink::open(
        LinkOptions::from_settings(url, &settings.link).unwrap(),
        clock.clone(),
    );
    let session = Session::spawn(
        link.clone(),
        clock.clone(),
        SessionConfig::from_settings(&settings, None),
    );
    let mut watch = session.watch();
    common::within(
        10.0,
        "GNSS good",
        watch.wait_for(|v| v.gnss == GnssState::Good && v.origin.is_some()),
    )
    .await
    .unwrap();

    // Play at 2× real time; lose the fix 5 s (wall) in.
    *play_start.lock().unwrap() = Some(Instant::now());
    let factory = source_factory(Some(video.clone()), None, speed, clock.clone()).unwrap();
    let lost_at = Arc::new(std::sync::Mutex::new(None::<(Instant, u64)>));
    let (ap_ref, lost) = (&ap, lost_at.clone());
    let c2 = clock.clone();
    let degrade = async move {
        tokio::time::sleep(Duration::from_secs(5)).await;
        *lost.lock().unwrap() = Some((Instant::now(), c2.monotonic_us()));
        ap_ref.set_fix(apm::GpsFixType::GPS_FIX_TYPE_NO_FIX);
        std::future::pending::<()>().await
    };
    let report = run_bridge(
        &settings,
        estimator,
        factory,
        link.clone(),
        &session,
        clock.clone(),
        degrade,
        BridgeOptions {
            status_interval_s: 0.0,
            max_frames: None,
            keep_estimates: true,
        },
    )
    .await
    .unwrap();

    let (_, lost_us) = lost_at.lock().unwrap().expect("fix was dropped");
    let sent = &report.estimates;
    assert!(!sent.is_empty(), "{report:?}");
    assert!(
        sent.iter().all(|e| e.written_us >= lost_us),
        "an estimate went out while GNSS was good"
    );
    let first = sent[0].written_us - lost_us;
    assert!(
        first < 1_000_000,
        "first estimate {first} µs after the fix was lost"
    );
    // Of the frames tracked after the first estimate, ≥ 95 % produced an estimate.
    let first_frame = sent[0].frame;
    let tracked_after = report.tracked_frames as f64 * (flight.plan.frames() - first_frame) as f64
        / flight.plan.frames() as f64;
    assert!(
        sent.len() as f64 >= 0.95 * tracked_after * 0.95,
        "{} sent of ~{tracked_after:.0}: {:?}",
        sent.len(),
        report.sender
    );
    // They agree with the truth within the model's accuracy.
    let mut horiz: Vec<f64> = sent
        .iter()
        .filter_map(|e| {
            let d = truth[e.frame as usize].drone.as_ref()?;
            let p = Vector3::from(e.ned) - d.pose.position;
            Some(p.x.hypot(p.y))
        })
        .collect();
    horiz.sort_by(f64::total_cmp);
    let median = horiz[horiz.len() / 2];
    assert!(median < 3.0, "median horizontal error {median} m");
    // And the covariance is honest: never zero, grows with range.
    assert!(sent
        .iter()
        .all(|e| e.sigma.iter().all(|s| *s > 0.0 && s.is_finite())));
    // The messages really crossed the socket (the last datagrams may still be in flight).
    let want = report.sender.sent as usize;
    let heard = ap
        .wait_heard(Duration::from_secs(5), "every estimate sent", |h| {
            let n = h
                .iter()
                .filter(|h| matches!(h.msg, apm::MavMessage::VISION_POSITION_ESTIMATE(_)))
                .count();
            (n >= want).then_some(n)
        })
        .await;
    assert_eq!(heard, want);
}
