//! `groundcam run`: the bridge on a real camera (or a video played as one) and a real link.

use std::path::PathBuf;
use std::sync::Arc;

use crate::bridge::{run_bridge, BridgeOptions, BridgeReport};
use crate::cli::RunArgs;
use crate::clock::{SharedClock, SystemClock};
use crate::config::Settings;
use crate::error::Error;
use crate::link::LinkUrl;
use crate::vision::capture::quiet_opencv_logging;
use crate::workflow::io::{check_video, connect, source_factory};
use crate::workflow::model::{estimator_for, site_point};

/// Print a run's totals.
pub fn print_report(r: &BridgeReport) {
    println!(
        "frames {} ({} tracked) | estimates sent {} (skipped: {} GNSS good, {} stale, {} rate cap) | send failures {}",
        r.frames,
        r.tracked_frames,
        r.sender.sent,
        r.sender.gnss_not_degraded,
        r.sender.stale,
        r.sender.rate_limited,
        r.send_failures
    );
    println!(
        "capture → written: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms over {} estimates; detection + tracking p50 {:.2} ms",
        r.latency.p50, r.latency.p99, r.latency.max, r.latency.samples, r.processing.p50
    );
    if let Some(l) = &r.link {
        println!(
            "link: {} frames in, {} out, {} garbage bytes, {} CRC errors, {} reconnects",
            l.frames_rx, l.frames_tx, l.garbage_bytes, l.crc_errors, l.reconnects
        );
    }
}

/// Run `groundcam run`.
pub fn run(args: &RunArgs, settings: &Settings) -> anyhow::Result<()> {
    quiet_opencv_logging();
    opencv::core::set_num_threads(1).map_err(|e| Error::Runtime(e.to_string()))?;
    let model_path = args
        .model
        .clone()
        .or_else(|| {
            (!settings.bridge.model.is_empty()).then(|| PathBuf::from(&settings.bridge.model))
        })
        .ok_or_else(|| {
            Error::Usage("no model: give --model M.json (or set bridge.model)".into())
        })?;
    let (estimator, file) = estimator_for(&model_path, settings)?;
    let url_text = args
        .mavlink
        .clone()
        .unwrap_or_else(|| settings.link.url.clone());
    let url = LinkUrl::parse(&url_text).map_err(Error::from)?;
    let clock: SharedClock = Arc::new(SystemClock::new());
    let camera = args
        .camera
        .clone()
        .or_else(|| (!settings.bridge.camera.is_empty()).then(|| settings.bridge.camera.clone()));
    // A video that cannot be read is bad input (exit 2), found before the link is opened;
    // a camera that does not open is a runtime failure (exit 1), reported when it happens.
    if let Some(v) = &args.video {
        check_video(v)?;
    }
    let factory = source_factory(args.video.clone(), camera, args.speed, clock.clone())?;
    let site = site_point(&file);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| Error::Runtime(format!("tokio runtime: {e}")))?;
    let report = rt.block_on(async {
        let (link, session) = connect(url, settings, clock.clone(), site)?;
        eprintln!(
            "groundcam run: model {} ({}), link {url_text}; Ctrl-C stops",
            model_path.display(),
            file.regressor.name()
        );
        // SIGINT and SIGTERM end a bridge run cleanly: a stop on request is its normal end.
        let shutdown = async {
            crate::app::signals::stopped().await;
        };
        run_bridge(
            settings,
            estimator,
            factory,
            link,
            &session,
            clock.clone(),
            shutdown,
            BridgeOptions {
                status_interval_s: settings.bridge.status_interval_s,
                max_frames: args.max_frames,
                keep_estimates: false,
            },
        )
        .await
    })?;
    // The bridge returns as soon as the source ends or fails: the totals go to stdout and
    // the reason of a failure to stderr (exit 1) at once.
    print_report(&report);
    run_outcome(&report, crate::app::signals::requested().is_some()).map_err(Into::into)
}

/// Whether a bridge run did its job: the source played to its end or the run was stopped
/// on request (`stopped`: SIGINT/SIGTERM). A source that failed — never opened, or broke
/// mid-run — or delivered no frame at all is a runtime failure (exit 1), so a supervisor
/// (`Restart=on-failure`) restarts it.
pub fn run_outcome(report: &BridgeReport, stopped: bool) -> crate::Result<()> {
    if let Some(e) = &report.source_error {
        return Err(Error::Runtime(if report.frames == 0 {
            format!("the camera never delivered a frame: {e}")
        } else {
            format!("the camera stopped after {} frames: {e}", report.frames)
        }));
    }
    if report.frames == 0 && !stopped {
        return Err(Error::Runtime(
            "the source ended without delivering a frame".into(),
        ));
    }
    Ok(())
}
