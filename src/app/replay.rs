//! `groundcam replay`: SITL against recorded telemetry. The tlog is replayed as the autopilot
//! (its own pace times `--speed`, GNSS outages injected in the `--gnss-outage` windows) on a
//! UDP loopback socket; the video is played on the log's time line as a live camera; the real
//! bridge runs against both. Every VISION_POSITION_ESTIMATE the replayed vehicle received is
//! scored against the log's own GNSS positions (GLOBAL_POSITION_INT, left untouched by the
//! outage rewriting) at the frame's capture time, in the vehicle's EKF-origin NED frame.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use serde::Serialize;

use crate::app::run::{estimator_for, site_point};
use crate::app::sitl_run::{fly_bridge, FlightSetup};
use crate::bridge::vision_thread::SourceFactory;
use crate::cli::ReplayArgs;
use crate::clock::SystemClock;
use crate::config::Settings;
use crate::error::{Error, Result};
use crate::geo::autopilot::{EkfFrame, NedConvention};
use crate::geo::Geodetic;
use crate::sitl::gnss::GnssOutage;
use crate::sitl::log_camera::LogTimed;
use crate::sitl::replay::{ReplayOptions, TlogReplay};
use crate::sitl::score::{score, RunScore, ScoreInput};
use crate::vision::capture::{quiet_opencv_logging, FileOptions, FileSource};
use crate::vision::FrameSource;

/// The `--json` object (DESIGN.md §4 fields at the top).
#[derive(Debug, Clone, Serialize)]
pub struct ReplayReport {
    pub tlog: PathBuf,
    pub video: PathBuf,
    #[serde(flatten)]
    pub score: RunScore,
    /// Outage windows, seconds from the log's first record.
    pub outages_s: Vec<(f64, f64)>,
    /// Video time 0, seconds after the log's first record.
    pub video_offset_s: f64,
    pub speed: f64,
    /// Camera frames delivered / with an estimate sent by the bridge.
    pub frames: u64,
    pub sent: u64,
}

/// What to replay (the CLI arguments, resolved).
pub struct ReplayJob {
    pub tlog: PathBuf,
    pub video: PathBuf,
    pub model: PathBuf,
    /// Video time 0 relative to the log's first record, µs (resolved from --video-start or
    /// --time-offset by [`ReplayJob::offset_from`]).
    pub video_start: VideoStart,
    pub outages: Vec<GnssOutage>,
    pub speed: f64,
    pub record: Option<PathBuf>,
    pub system: Option<u8>,
}

/// How the video is placed on the log's time line.
#[derive(Debug, Clone, Copy)]
pub enum VideoStart {
    /// UNIX seconds of the first frame.
    Unix(f64),
    /// Seconds after the log's first record.
    Offset(f64),
}

/// Run a replay and score it.
pub fn replay(job: &ReplayJob, settings: &Settings) -> Result<ReplayReport> {
    if !(job.speed.is_finite() && job.speed > 0.0 && job.speed <= 20.0) {
        return Err(Error::Usage(format!(
            "--speed {}: must be in (0, 20]",
            job.speed
        )));
    }
    let (estimator, file) = estimator_for(&job.model, settings)?;
    let model_origin = file
        .origin
        .map(|o| Geodetic::new(o.lat_deg, o.lon_deg, o.alt_m));
    let vehicle = TlogReplay::open(
        &job.tlog,
        ReplayOptions {
            speed: job.speed,
            outages: job.outages.clone(),
            system_id: job.system,
            origin: model_origin,
        },
    )?;
    let offset_s = match job.video_start {
        VideoStart::Offset(s) => s,
        VideoStart::Unix(u) => u - vehicle.first_unix_us() as f64 * 1e-6,
    };
    let offset_us = (offset_s * 1e6).round() as i64;
    // Check the video opens before the replay starts.
    drop(FileSource::open(&job.video, FileOptions::default()).map_err(Error::from)?);
    let truth = Arc::new(Mutex::new(Vec::new()));
    let (video, t, speed) = (job.video.clone(), truth.clone(), job.speed);
    let flight = fly_bridge(
        vehicle,
        settings,
        estimator,
        SystemClock::shared(),
        FlightSetup {
            begin_us: 0,
            tlog: job.record.clone(),
            site: site_point(&file),
        },
        move |clock, start_us| -> SourceFactory {
            Box::new(move || {
                let file = FileSource::open(&video, FileOptions::default()).map_err(Error::from)?;
                Ok(Box::new(LogTimed::new(
                    file,
                    clock,
                    start_us as i64,
                    offset_us,
                    speed,
                    t,
                )) as Box<dyn FrameSource>)
            })
        },
    )?;
    let vehicle = &flight.vehicle;
    let frames = truth.lock().unwrap().clone();
    // Outages are given in log seconds; everything scored is on vehicle time.
    let outages: Vec<(f64, f64)> = job
        .outages
        .iter()
        .map(|o| (o.start_s / job.speed, o.end_s / job.speed))
        .collect();
    let run = score(
        &ScoreInput {
            vision: &flight.vision,
            start_monotonic_us: flight.start_us,
            outages: &outages,
            recover_after_s: settings.gnss.recover_after_s / job.speed,
            frames: &frames,
        },
        |t_s, origin| {
            let log_us = vehicle.log_us_of((t_s.max(0.0) * 1e6).round() as u64);
            let g = vehicle.gnss_truth().at(log_us, 1_000_000)?;
            // The replayed vehicle is ArduPilot-like: its EKF frame is ArduPilot's.
            Some(EkfFrame::new(origin, NedConvention::ArduPilot).ned(&g))
        },
    );
    Ok(ReplayReport {
        tlog: job.tlog.clone(),
        video: job.video.clone(),
        score: run,
        outages_s: job.outages.iter().map(|o| (o.start_s, o.end_s)).collect(),
        video_offset_s: offset_s,
        speed: job.speed,
        frames: frames.len() as u64,
        sent: flight.bridge.sender.sent,
    })
}

/// Print the short human report.
pub fn print_report(r: &ReplayReport) {
    let s = &r.score;
    println!(
        "replay {} + {} at {}× (video at {:+.3} s of the log), outages {:?}",
        r.tlog.display(),
        r.video.display(),
        r.speed,
        r.video_offset_s,
        r.outages_s
    );
    println!(
        "  estimates: {} received of {} sent, first {} after the outage began, {:.1} % of outage frames covered, {:.1} Hz, {} while GNSS was good",
        s.received,
        r.sent,
        s.first_estimate_s
            .map_or("never".to_string(), |t| format!("{t:.2} s")),
        100.0 * s.coverage,
        s.rate_hz,
        s.sent_while_good
    );
    let m = &s.metrics;
    println!(
        "  error vs the log's GNSS: horizontal p95 {:.2} m, vertical p95 {:.2} m | MAD n {:.2} e {:.2} d {:.2} m over {} estimates",
        m.horizontal_p95, m.axes.d.p95, m.axes.n.mad, m.axes.e.mad, m.axes.d.mad, m.samples
    );
    println!(
        "  latency capture → vehicle: p50 {:.2} ms, p99 {:.2} ms",
        s.latency_ms.p50, s.latency_ms.p99
    );
}

/// `groundcam replay`.
pub fn run(args: &ReplayArgs, settings: &Settings) -> anyhow::Result<()> {
    quiet_opencv_logging();
    opencv::core::set_num_threads(1).map_err(|e| Error::Runtime(e.to_string()))?;
    let outages = args
        .gnss_outage
        .iter()
        .map(|w| {
            GnssOutage::parse_window(w).map_err(|e| Error::Usage(format!("--gnss-outage {w}: {e}")))
        })
        .collect::<Result<Vec<_>>>()?;
    let job = ReplayJob {
        tlog: args.tlog.clone(),
        video: args.video.clone(),
        model: args.model.clone(),
        video_start: match (args.video_start, args.time_offset) {
            (Some(u), _) => VideoStart::Unix(u),
            (None, o) => VideoStart::Offset(o.unwrap_or(0.0)),
        },
        outages,
        speed: args.speed,
        record: args.record.clone(),
        system: args.system,
    };
    let report = replay(&job, settings)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_report(&report);
    }
    Ok(())
}
