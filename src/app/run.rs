//! `groundcam run`: the bridge on a real camera (or a video played as one) and a real link.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::bridge::{run_bridge, BridgeOptions, BridgeReport, Estimator, SourceFactory};
use crate::cli::RunArgs;
use crate::clock::{SharedClock, SystemClock};
use crate::config::Settings;
use crate::error::Error;
use crate::geo::autopilot::NedConvention;
use crate::link::{GeoPoint, LinkOptions, LinkUrl, MavLink, Session, SessionConfig};
use crate::regress::model_file::ModelFile;
use crate::vision::capture::{open_source, quiet_opencv_logging, FileOptions, FileSource};
use crate::vision::live::LiveOptions;
use crate::vision::site_background::{self, SiteBackground};
use crate::vision::{FrameSource, Paced, SourceSpec};

/// Load the model and make the estimator; refuses a model that cannot be placed on the earth.
pub fn estimator_for(path: &Path, settings: &Settings) -> crate::Result<(Estimator, ModelFile)> {
    let file = ModelFile::load(path)?;
    let Some(origin) = file.origin else {
        return Err(Error::bad_input(
            path,
            "field `origin`: the model has no geodetic site origin, so its positions cannot be \
             sent relative to the autopilot's EKF origin (train from telemetry, or with --origin)",
        ));
    };
    let est = Estimator::new(
        file.model.clone(),
        Some(origin),
        settings.smoother.clone(),
        settings
            .bridge
            .ned_convention
            .fixed()
            .unwrap_or(NedConvention::ArduPilot),
    )
    .with_image(file.image.width, file.image.height);
    let est = if settings.bridge.ned_convention.fixed().is_none() {
        est.following_autopilot()
    } else {
        est
    };
    let est = est.with_site_background(site_background_for(path, &file)?);
    Ok((est, file))
}

/// The site background kept beside the model (`M.background.png`), if there is one; one of
/// another size than the model's image is refused (it is of another camera or site).
pub fn site_background_for(
    model: &Path,
    file: &ModelFile,
) -> crate::Result<Option<SiteBackground>> {
    let path = site_background::beside_model(model);
    if !path.exists() {
        return Ok(None);
    }
    let bg = SiteBackground::load(&path)?;
    if (bg.width() as u32, bg.height() as u32) != (file.image.width, file.image.height) {
        return Err(Error::bad_input(
            &path,
            format!(
                "the site background is {}x{} but the model {} was trained on {}x{} images: \
                 it is of another camera (train again, or remove it)",
                bg.width(),
                bg.height(),
                model.display(),
                file.image.width,
                file.image.height
            ),
        ));
    }
    tracing::info!("site background: {}", path.display());
    Ok(Some(bg))
}

/// Open the MAVLink link at `url` and start the vehicle session on it (inside a runtime).
pub fn connect(
    url: LinkUrl,
    settings: &Settings,
    clock: SharedClock,
    site: Option<GeoPoint>,
) -> crate::Result<(MavLink, Session)> {
    let link = MavLink::open(
        LinkOptions::from_settings(url, &settings.link)?,
        clock.clone(),
    );
    let session = Session::spawn(
        link.clone(),
        clock,
        SessionConfig::from_settings(settings, site),
    );
    Ok((link, session))
}

/// The model's site origin as the link's origin-setting wants it (altitude AMSL).
pub fn site_point(file: &ModelFile) -> Option<GeoPoint> {
    file.origin.map(|o| GeoPoint {
        lat_deg: o.lat_deg,
        lon_deg: o.lon_deg,
        alt_msl_m: o.alt_m,
    })
}

/// The source factory for `--video` (paced at its frame rate × `speed`, restamped with the
/// capture clock as a live camera would be) or a camera.
pub fn source_factory(
    video: Option<PathBuf>,
    camera: Option<String>,
    speed: f64,
    clock: SharedClock,
) -> crate::Result<SourceFactory> {
    Ok(match (video, camera) {
        (Some(v), _) => Box::new(move || {
            let file = FileSource::open(&v, FileOptions::default()).map_err(Error::from)?;
            Ok(Box::new(Paced::new(file, clock, speed, true)) as Box<dyn FrameSource>)
        }),
        (None, Some(c)) => {
            let spec = SourceSpec::parse_camera(&c).map_err(Error::Usage)?;
            Box::new(move || open_source(&spec, clock, LiveOptions::default()).map_err(Error::from))
        }
        (None, None) => {
            return Err(Error::Usage(
                "no camera: give --camera SRC or --video FILE (or set bridge.camera in the config)"
                    .into(),
            ))
        }
    })
}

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

/// Open and close a video file once: an unreadable one is bad input (exit 2), said before
/// anything else starts.
pub fn check_video(path: &Path) -> crate::Result<()> {
    drop(FileSource::open(path, FileOptions::default()).map_err(Error::from)?);
    Ok(())
}
