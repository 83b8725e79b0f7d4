//! End to end in software: `sim` on the short scenario (collection → train → landing with the
//! bridge over UDP loopback, scored from what crossed the socket), then `replay` of a tlog
//! and a video generated here from the same scenario, twice, with an injected outage.
//!
//! The bounds asserted are the short scenario's (a landing 10 m in front of the camera, down
//! to the ground, from 30 s of collection); the default scenario's figures are printed by
//! `groundcam sim` and quoted in the README.

use std::sync::{Arc, Mutex, OnceLock};

use groundcam::app::replay::{replay, ReplayJob, VideoStart};
use groundcam::app::sim::{simulate, LandingClock};
use groundcam::config::Settings;
use groundcam::sim::video::write_source_mjpg;
use groundcam::sitl::autopilot::SimAutopilot;
use groundcam::sitl::ekf3_model::ResetCause;
use groundcam::sitl::gnss::GnssOutage;
use groundcam::sitl::scenario::Scenario;
use groundcam::sitl::vehicle::{run_offline, write_tlog};
use groundcam::sitl::world::{Timing, World, WorldSource};
use groundcam::telemetry::tlog::{read_file, TlogSlice};
use groundcam::vision::site_background::SiteBackground;
use groundcam::workflow::model::estimator_for;

/// How long the replayed log runs before the video starts, s: time for the bridge to see the
/// vehicle's heartbeat and a good fix, and to read the EKF origin, before the first frame.
const LOG_LEAD_S: f64 = 3.0;

fn records(path: &std::path::Path) -> usize {
    let data = read_file(path).unwrap();
    let mut it = TlogSlice::new(&data);
    let n = it.by_ref().count();
    assert!(
        it.report().is_clean(),
        "{}: {}",
        path.display(),
        it.report()
    );
    n
}

#[test]
fn sim_short_then_replay_of_a_generated_log() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = Scenario::embedded("short").unwrap();
    let settings = Settings::default();

    // --- sim ---
    let out = dir.path().join("sim");
    let report = simulate(
        &scenario,
        &settings,
        &out,
        LandingClock::RealTime,
        &mut std::io::sink(),
    )
    .unwrap();
    let s = &report.score;
    eprintln!(
        "sim short: h p95 {:.2} m, v p95 {:.2} m, first {:?} s, coverage {:.3}, rate {:.1} Hz, good {}, latency p50 {:.2} ms p99 {:.2} ms; unsmoothed h p95 {:.2} m",
        s.metrics.horizontal_p95,
        s.metrics.axes.d.p95,
        s.first_estimate_s,
        s.coverage,
        s.rate_hz,
        s.sent_while_good,
        s.latency_ms.p50,
        s.latency_ms.p99,
        report.metrics_unsmoothed.horizontal_p95
    );
    assert_eq!(s.sent_while_good, 0, "estimates while GNSS was good");
    let first = s.first_estimate_s.expect("an estimate during the outage");
    assert!(first <= 1.0, "first estimate {first} s after the outage");
    assert!(s.coverage >= 0.8, "coverage {}", s.coverage);
    assert!(s.rate_hz > 20.0 && s.rate_hz < 26.0, "rate {}", s.rate_hz);
    assert!(
        s.metrics.horizontal_p95 <= 8.0,
        "horizontal p95 {}",
        s.metrics.horizontal_p95
    );
    assert!(
        s.metrics.axes.d.p95 <= 1.0,
        "vertical p95 {}",
        s.metrics.axes.d.p95
    );
    // The outputs a user looks at.
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    for key in [
        "metrics",
        "first_estimate_s",
        "coverage",
        "sent_while_good",
        "rate_hz",
        "latency_ms",
    ] {
        assert!(json.get(key).is_some(), "metrics.json lacks {key}");
    }
    assert_eq!(report.plots.len(), 3);
    for p in &report.plots {
        assert!(
            std::fs::metadata(p).unwrap().len() > 1000,
            "{}",
            p.display()
        );
    }
    let landing = records(&out.join("landing.tlog"));
    assert!(landing > 100, "{landing} records");
    assert!(out.join("collect/telemetry.tlog").exists());
    // The collection left the site without the drone, and training kept it beside the model;
    // one of another size than the model's images (another camera) is refused at load.
    let bg = SiteBackground::load(&out.join("collect/background.png")).unwrap();
    assert_eq!(
        SiteBackground::load(&out.join("model.background.png")).unwrap(),
        bg
    );
    let model = dir.path().join("other.json");
    std::fs::copy(out.join("model.json"), &model).unwrap();
    SiteBackground::new(64, 48, vec![128; 64 * 48])
        .unwrap()
        .save(&dir.path().join("other.background.png"))
        .unwrap();
    let e = estimator_for(&model, &settings).err().unwrap().to_string();
    assert!(
        e.contains("other.background.png") && e.contains("64x48") && !e.contains('\n'),
        "{e}"
    );

    // --- replay: the flight's telemetry as a tlog, the landing's video as a file ---
    // The log is what a ground station recorded from a few seconds before the video on: it
    // starts in mid-flight (armed, fix good, no boot-time messages), as a field recording
    // often does, and the replay is paced over that span, not over the whole flight. It holds
    // no GPS_GLOBAL_ORIGIN (sent once, at the first fix), so the replayed vehicle reports the
    // model's site origin (`ReplayOptions::origin`); a log-held origin is read in
    // `sitl::replay`'s unit tests.
    let world = Arc::new(World::new(&scenario).unwrap());
    let mut vehicle = SimAutopilot::from_scenario(&scenario).unwrap();
    let end_s = world.trajectory.duration_s();
    let outage = scenario.outages(&world.trajectory).unwrap()[0].clone();
    let begin_s = outage.start_s - 8.0;
    let log_from_us = ((begin_s - LOG_LEAD_S).max(0.0) * 1e6) as u64;
    let frames: Vec<_> = run_offline(&mut vehicle, (end_s * 1e6) as u64)
        .into_iter()
        .filter(|f| f.due_us >= log_from_us)
        .collect();
    let log_start_s = frames[0].due_us as f64 * 1e-6;
    let tlog = dir.path().join("flight.tlog");
    write_tlog(&tlog, &frames, (scenario.start_unix_s * 1e6) as u64).unwrap();
    let video = dir.path().join("landing.avi");
    let mut source = WorldSource::new(
        world.clone(),
        &[(begin_s, end_s)],
        Timing::Free { base_us: 0 },
        Arc::new(Mutex::new(Vec::new())),
    );
    write_source_mjpg(&mut source, &video, world.fps()).unwrap();
    let job = ReplayJob {
        tlog: tlog.clone(),
        video: video.clone(),
        model: out.join("model.json"),
        // The video's first frame is at begin_s of the flight (frames on the 25 Hz grid); the
        // job's times count from the log's first record.
        video_start: VideoStart::Offset((begin_s * 25.0).ceil() / 25.0 - log_start_s),
        outages: vec![GnssOutage::parse_window(&format!(
            "{}:{}",
            outage.start_s - log_start_s,
            end_s + 5.0 - log_start_s
        ))
        .unwrap()],
        speed: 1.0,
        record: Some(dir.path().join("replay-a.tlog")),
        system: None,
    };
    // The two replays run side by side: each is paced by the log (at speed 1) and idles most of the time; each has its own sockets and its own recording.
    let job_b = ReplayJob {
        tlog: job.tlog.clone(),
        video: job.video.clone(),
        model: job.model.clone(),
        outages: job.outages.clone(),
        record: Some(dir.path().join("replay-b.tlog")),
        ..job
    };
    let (a, b) = std::thread::scope(|s| {
        let a = s.spawn(|| replay(&job, &settings).unwrap());
        let b = s.spawn(|| replay(&job_b, &settings).unwrap());
        (a.join().unwrap(), b.join().unwrap())
    });
    for r in [&a, &b] {
        let s = &r.score;
        eprintln!(
            "replay: h p95 {:.2} m, v p95 {:.2} m, first {:?} s, coverage {:.3}, {} estimates, good {}",
            s.metrics.horizontal_p95,
            s.metrics.axes.d.p95,
            s.first_estimate_s,
            s.coverage,
            s.metrics.samples,
            s.sent_while_good
        );
        assert_eq!(s.sent_while_good, 0);
        assert!(s.first_estimate_s.is_some_and(|t| t <= 1.0), "{s:?}");
        assert!(s.coverage >= 0.75, "coverage {}", s.coverage);
        assert!(
            s.metrics.horizontal_p95 <= 8.0,
            "{}",
            s.metrics.horizontal_p95
        );
        // Scored from messages that crossed the socket: the vehicle heard what was sent.
        assert!(
            s.received as f64 >= 0.99 * r.sent as f64,
            "{} of {}",
            s.received,
            r.sent
        );
    }
    // Run after run: the same frames produce the same positions; only which frame is the
    // first after the GNSS monitor trips may differ by a frame or two.
    let (ma, mb) = (&a.score.metrics, &b.score.metrics);
    assert!(
        ma.samples.abs_diff(mb.samples) <= 3,
        "{} vs {}",
        ma.samples,
        mb.samples
    );
    assert!(
        (ma.horizontal_p95 - mb.horizontal_p95).abs() <= 0.05 * ma.horizontal_p95.max(0.1),
        "{} vs {}",
        ma.horizontal_p95,
        mb.horizontal_p95
    );
    assert!(records(&dir.path().join("replay-a.tlog")) > 100);
    assert!(records(&dir.path().join("replay-b.tlog")) > 100);
}

/// A scenario flown on simulated time with `settings`; the tracking score and the report.
fn fly_fast(name: &str, settings: &Settings) -> groundcam::app::sim::SimReport {
    let dir = tempfile::tempdir().unwrap();
    let scenario = Scenario::embedded(name).unwrap();
    simulate(
        &scenario,
        settings,
        dir.path(),
        LandingClock::Simulated,
        &mut std::io::sink(),
    )
    .unwrap()
}

/// `short-birds` with the default settings, flown once for the two tests that score it
/// (simulated time is exactly reproducible: a second flight would be the same flight).
fn short_birds() -> &'static groundcam::app::sim::SimReport {
    static R: OnceLock<groundcam::app::sim::SimReport> = OnceLock::new();
    R.get_or_init(|| fly_fast("short-birds", &Settings::default()))
}

#[test]
fn birds_crossing_next_to_the_drone_never_reach_the_autopilot() {
    let r = short_birds();
    let t = r.tracking.expect("simulated time keeps the frame log");
    eprintln!(
        "short-birds: {:?}, integrity {:?}, coverage {:.3}",
        t, r.score.integrity, r.score.coverage
    );
    // The threat was there: a bird within 50 px of the drone while GNSS was lost.
    assert!(t.closest_bird_px.is_some_and(|d| d < 50.0), "{t:?}");
    assert_eq!(t.bird_frames, 0, "a bird held the primary track");
    assert_eq!(t.sent_off_drone, 0, "an estimate off the drone was sent");
    assert_eq!(r.score.integrity.violations, 0, "{:?}", r.score.integrity);
    assert!(r.score.coverage >= 0.85, "coverage {}", r.score.coverage);
}

#[test]
fn started_with_gnss_lost_beside_swaying_foliage_nothing_off_the_drone_is_sent() {
    let r = fly_fast("short-foliage-restart", &Settings::default());
    let t = r.tracking.expect("simulated time keeps the frame log");
    eprintln!(
        "short-foliage-restart: {t:?}, integrity {:?}",
        r.score.integrity
    );
    assert_eq!(t.sent_off_drone, 0, "an estimate off the drone was sent");
    assert_eq!(r.score.integrity.violations, 0, "{:?}", r.score.integrity);
    assert!(
        t.first_after_visible_s.is_some_and(|s| s <= 3.0),
        "first estimate {:?} s after the drone was visible",
        t.first_after_visible_s
    );
    // Counter-check: with the integrity gate opened wide (any σ, any motion, no proving)
    // the same start-up sends the swaying crown's positions, tens of metres off.
    let mut loose = Settings::default();
    loose.integrity.gate_sigmas = 100.0;
    loose.integrity.height_sigma_m = 100.0;
    loose.integrity.prove_frames = 1;
    loose.integrity.max_speed_mps = 200.0;
    loose.integrity.max_accel_mps2 = 100.0;
    loose.integrity.volume_margin_m = 1000.0;
    let r = fly_fast("short-foliage-restart", &loose);
    let t = r.tracking.unwrap();
    assert!(t.sent_off_drone > 0, "{t:?}");
}

/// What EKF3 does with the estimates, not only what it receives: with birds crossing beside
/// the drone, the simulated vehicle's EKF3 model is switched to the camera once, fuses it
/// without a gate rejection, resets its position only at that switch (never on a
/// re-acquisition), takes no yaw from the messages, and neither times out nor fails over.
#[test]
fn the_vehicles_ekf_follows_the_camera_through_birds_without_resets_or_timeouts() {
    let r = short_birds();
    let v = &r.vehicle_estimate;
    eprintln!("short-birds vehicle: {v:?}");
    assert!(v.extnav_fused > 50, "{v:?}");
    assert_eq!(v.gate_rejections, 0, "{v:?}");
    let causes: Vec<ResetCause> = v.resets.iter().map(|x| x.cause).collect();
    assert_eq!(causes, vec![ResetCause::SourceToExtNav], "{v:?}");
    assert_eq!((v.pos_timeouts, v.failsafes), (0, 0), "{v:?}");
    assert_eq!((v.yaw_stored, v.internal_errors), (0, 0), "{v:?}");
    assert!(v.horizontal_p95_m < 3.0, "{v:?}");
    // Counter-check: without the source switch EKF3 never takes a single estimate.
    let mut no_switch = Settings::default();
    no_switch.sender.switch_source_set = false;
    let r = fly_fast("short-birds", &no_switch);
    assert_eq!(
        r.vehicle_estimate.extnav_fused, 0,
        "{:?}",
        r.vehicle_estimate
    );
}
