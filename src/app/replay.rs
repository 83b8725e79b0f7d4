//! `groundcam replay`: SITL against recorded telemetry. The tlog is replayed as the autopilot
//! (its own pace times `--speed`, GNSS outages injected in the `--gnss-outage` windows) on a
//! UDP loopback socket; the video is played on the log's time line as a live camera; the real
//! bridge runs against both. Every VISION_POSITION_ESTIMATE the replayed vehicle received is
//! scored against the log's own GNSS positions (GLOBAL_POSITION_INT, left untouched by the
//! outage rewriting) at the frame's capture time, in the vehicle's EKF-origin NED frame.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use serde::Serialize;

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
use crate::workflow::model::{estimator_for, site_point};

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
    /// SIGINT/SIGTERM stopped the replay before the video ended: the scores cover only part
    /// of the flight.
    pub interrupted: bool,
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
    // Check the video opens, and that the log can score it, before the replay starts.
    let info = FileSource::open(&job.video, FileOptions::default())
        .map_err(Error::from)?
        .info()
        .clone();
    check_scoreable(job, &vehicle, offset_s, &info)?;
    let offset_us = (offset_s * 1e6).round() as i64;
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
    if run.metrics.samples == 0 && !flight.interrupted {
        return Err(Error::bad_input(
            &job.tlog,
            format!(
                "nothing to score: the bridge sent {} estimates over {} video frames and none falls within 1 s of the log's GLOBAL_POSITION_INT{}",
                flight.bridge.sender.sent,
                frames.len(),
                if flight.bridge.sender.sent == 0 {
                    " (no estimate at all: is the drone tracked, and is GNSS degraded in an --gnss-outage window?)"
                } else {
                    ""
                }
            ),
        ));
    }
    Ok(ReplayReport {
        tlog: job.tlog.clone(),
        video: job.video.clone(),
        score: run,
        outages_s: job.outages.iter().map(|o| (o.start_s, o.end_s)).collect(),
        video_offset_s: offset_s,
        speed: job.speed,
        frames: frames.len() as u64,
        sent: flight.bridge.sender.sent,
        interrupted: flight.interrupted,
    })
}

/// Refuse, before anything runs, a replay whose estimates could not be scored: a log
/// without GLOBAL_POSITION_INT from the replayed vehicle (the truth), a log whose timestamps
/// are broken (jumps of days, or no advance), a video placed entirely before or after the
/// log. Each is bad input (exit 2) with the reason; the replay would otherwise run and
/// report NaN metrics, or wait for a time that never comes.
fn check_scoreable(
    job: &ReplayJob,
    vehicle: &TlogReplay,
    offset_s: f64,
    video: &crate::vision::SourceInfo,
) -> Result<()> {
    let (sys, _) = vehicle.identity();
    if vehicle.gnss_truth().points().is_empty() {
        return Err(Error::bad_input(
            &job.tlog,
            format!("no GLOBAL_POSITION_INT from system {sys}: nothing to score the estimates against (is --system the vehicle's id?)"),
        ));
    }
    let report = vehicle.report();
    if report.time_jumps > 0 {
        return Err(Error::bad_input(
            &job.tlog,
            format!(
                "the timestamps jump by more than 3 days {} times: the log has no usable time line",
                report.time_jumps
            ),
        ));
    }
    let log_s = vehicle.end_us() as f64 * 1e-6 * job.speed;
    if log_s < 1.0 {
        return Err(Error::bad_input(
            &job.tlog,
            format!("the records of system {sys} span {log_s:.3} s: the timestamps do not advance (broken or reversed?)"),
        ));
    }
    if !offset_s.is_finite() || offset_s >= log_s {
        return Err(Error::Usage(format!(
            "the video starts {offset_s} s after the log's first record, but the log ends at {log_s:.1} s: check --time-offset/--video-start"
        )));
    }
    let video_s = match (video.frame_count, video.fps) {
        (Some(n), Some(fps)) if fps > 0.0 => Some(n as f64 / fps),
        _ => None,
    };
    if let Some(len) = video_s.filter(|&len| offset_s + len <= 0.0) {
        return Err(Error::Usage(format!(
            "the video ({len:.1} s) ends {:.1} s before the log's first record: check --time-offset/--video-start",
            -(offset_s + len)
        )));
    }
    Ok(())
}

/// Print the short human report.
pub fn print_report(r: &ReplayReport) {
    let s = &r.score;
    println!(
        "replay {} + {} at {}× (video at {:+.3} s of the log), outages {:?}{}",
        r.tlog.display(),
        r.video.display(),
        r.speed,
        r.video_offset_s,
        r.outages_s,
        if r.interrupted {
            " — INTERRUPTED, partial"
        } else {
            ""
        }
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
    eprintln!(
        "groundcam replay: {} + {} at {}×; Ctrl-C stops",
        job.tlog.display(),
        job.video.display(),
        job.speed
    );
    let report = replay(&job, settings)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_report(&report);
    }
    if report.interrupted {
        return Err(Error::Interrupted(format!(
            "replay interrupted after {} of the video's frames: the metrics cover only that part (\"interrupted\": true)",
            report.frames
        ))
        .into());
    }
    Ok(())
}
