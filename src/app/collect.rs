//! `groundcam collect`: the field data-collection session (DESIGN.md §4).
//!
//! Records, on one clock (UNIX time at start + monotonic time since, so nothing jumps when
//! NTP steps the system clock): every MAVLink message received (telemetry.tlog, one record
//! per message, written through at once), the per-frame features of the tracked drone
//! (features.csv, flushed every second), optionally the video (video.avi, MJPG),
//! session.json, and the site without the drone (background.png, rewritten every few
//! samples once the flight is long enough). Like the bridge it sends its own HEARTBEAT and
//! asks for the streams it needs. A killed process leaves everything up to the last second readable; a failed write (full
//! disk, unwritable folder) stops the session with an error naming the file and keeps what
//! was written; Ctrl-C closes cleanly.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use opencv::prelude::*;

use crate::bridge::vision_thread::{self, FrameTapFactory, VisionEvent};
use crate::cli::CollectArgs;
use crate::clock::{SharedClock, SystemClock};
use crate::config::Settings;
use crate::error::{Error, Result};
use crate::features::{FeatureRow, FeatureWriter};
use crate::link::{
    apm, AutopilotLink, LinkOptions, LinkUrl, MavLink, Received, Session, SessionConfig,
};
use crate::session::{SessionInfo, SessionPaths};
use crate::telemetry::labels::LabelExtractor;
use crate::telemetry::{TlogRecord, TlogWriter};
use crate::vision::capture::quiet_opencv_logging;
use crate::vision::site_background;
use crate::workflow::io::source_factory;
use crate::workflow::site_recording::{background_writer, session_tap};

/// Totals of a session.
#[derive(Debug, Default)]
struct Counts {
    frames: u64,
    tracked: u64,
    messages: u64,
    fix_type: Option<u8>,
    track: Option<u64>,
}

impl Counts {
    /// The status line's first part: frames, track, fix, messages.
    fn status(&self) -> String {
        format!(
            "frames {} ({} tracked) | {} | fix {} | {} telemetry messages",
            self.frames,
            self.tracked,
            self.track
                .map(|t| format!("track {t}"))
                .unwrap_or_else(|| "no track".into()),
            self.fix_type
                .map(|f| f.to_string())
                .unwrap_or_else(|| "-".into()),
            self.messages,
        )
    }
}

fn video_tap(path: &Path) -> FrameTapFactory {
    let path = path.to_path_buf();
    Box::new(move |info| {
        let mut writer = crate::sim::video::mjpg_writer(
            &path,
            info.fps.unwrap_or(25.0),
            info.width,
            info.height,
        )?;
        Ok(Box::new(move |frame: &crate::vision::Frame| {
            writer
                .write(&frame.image)
                .map_err(|e| Error::bad_input(&path, format!("writing frame {}: {e}", frame.index)))
        }))
    })
}

/// A write that failed mid-session (full disk, vanished folder) is a runtime failure: the
/// session stops, and what was written stays.
fn stopped(e: Error) -> Error {
    Error::Runtime(format!("collection stopped: {e}"))
}

fn prepare(dir: &Path) -> Result<SessionPaths> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, "create", e))?;
    let paths = SessionPaths::new(dir);
    if paths.info().exists() {
        return Err(Error::Usage(format!(
            "{} already holds a session (session.json); choose a new folder",
            dir.display()
        )));
    }
    Ok(paths)
}

/// Remove the files a session that never started created (and its folder, if this run
/// created it and nothing else is in it).
fn discard(paths: &SessionPaths, created_dir: bool) {
    for p in [
        paths.features(),
        paths.telemetry(),
        paths.video(),
        paths.info(),
        paths.background(),
    ] {
        let _ = std::fs::remove_file(p);
    }
    if created_dir {
        let _ = std::fs::remove_dir(&paths.dir);
    }
}

/// Keep one received message: into the tlog (written through), the provisional labels
/// (the status line's count) and the counters.
fn record_message(
    m: Received,
    tlog: &mut TlogWriter<std::fs::File>,
    labels: &mut LabelExtractor,
    c: &mut Counts,
) -> Result<()> {
    c.messages += 1;
    tlog.write_frame(m.t_us, m.frame.as_bytes())?;
    if let apm::MavMessage::GPS_RAW_INT(g) = &m.message {
        c.fix_type = Some(g.fix_type as u8);
    }
    labels.push(&TlogRecord {
        t_us: m.t_us,
        offset: 0,
        len: m.frame.as_bytes().len() as u16 + 8,
        version: m.version,
        signed: false,
        header: m.header,
        message: m.message,
    });
    Ok(())
}

/// The closing line's part about the site background.
fn background_summary(background: Result<usize>, paths: &SessionPaths) -> String {
    match background {
        Ok(0) => format!(
            "; no site background (the flight was shorter than {} samples {} s apart)",
            site_background::MIN_SAMPLES,
            site_background::SAMPLE_INTERVAL_US / 1_000_000
        ),
        Ok(n) => format!(
            "; site background of {n} samples in {}",
            paths.background().display()
        ),
        // The session itself is whole; only the background (which train can do without) is not.
        Err(e) => {
            tracing::warn!("site background not written: {e}");
            format!("; site background not written: {e}")
        }
    }
}

/// Run `groundcam collect`.
pub fn run(args: &CollectArgs, settings: &Settings) -> anyhow::Result<()> {
    quiet_opencv_logging();
    opencv::core::set_num_threads(1).map_err(|e| Error::Runtime(e.to_string()))?;
    let url = LinkUrl::parse(&args.mavlink).map_err(Error::from)?;
    // An unreadable video is bad input, refused before any file is created.
    if let Some(v) = &args.video {
        crate::workflow::io::check_video(v)?;
    }
    let created = !args.out.exists();
    let paths = prepare(&args.out)?;
    let clock: SharedClock = Arc::new(SystemClock::new());
    let camera = args
        .camera
        .clone()
        .or_else(|| (!settings.bridge.camera.is_empty()).then(|| settings.bridge.camera.clone()));
    let factory = source_factory(args.video.clone(), camera.clone(), 1.0, clock.clone())?;
    let source_name = match (&args.video, &camera) {
        (Some(v), _) => v.display().to_string(),
        (None, Some(c)) => c.clone(),
        _ => String::new(),
    };
    let mut features = FeatureWriter::create(&paths.features(), true, false)?;
    features.set_flush_every(25);
    let mut tlog = TlogWriter::create(&paths.telemetry())?;
    let (background, background_thread) = background_writer(paths.background());
    let tap = Some(session_tap(
        args.save_video.then(|| video_tap(&paths.video())),
        background,
    ));
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| Error::Runtime(format!("tokio runtime: {e}")))?;
    let started_unix_s = clock.now_us() as f64 * 1e-6;
    let result: std::result::Result<Counts, (Error, bool)> = rt.block_on(async {
        let link = MavLink::open(
            LinkOptions::from_settings(url, &settings.link).map_err(|e| (e, false))?,
            clock.clone(),
        );
        let mut inbox = link.subscribe();
        let session = Session::spawn(
            link.clone(),
            clock.clone(),
            SessionConfig::from_settings(settings, None),
        );
        let stop = Arc::new(AtomicBool::new(false));
        let (mut rx, camera_thread) =
            vision_thread::spawn(settings, factory, tap, args.max_frames, stop.clone());
        let mut labels = LabelExtractor::new(settings.labels.clone(), None);
        let mut c = Counts::default();
        let mut ticker = tokio::time::interval(Duration::from_secs(1));
        ticker.tick().await;
        // SIGINT and SIGTERM alike end the session cleanly (the video gets its index).
        let ctrl_c = crate::app::signals::stopped();
        tokio::pin!(ctrl_c);
        eprintln!(
            "groundcam collect: {} + {} → {}; Ctrl-C stops",
            source_name,
            args.mavlink,
            paths.dir.display()
        );
        let mut opened = false;
        let outcome: Result<()> = loop {
            tokio::select! {
                ev = rx.recv() => match ev {
                    None => break Ok(()),
                    Some(VisionEvent::Opened(info)) => {
                        opened = true;
                        let s = SessionInfo::of_source(
                            None,
                            &info,
                            started_unix_s,
                            args.mavlink.clone(),
                            args.save_video,
                            serde_json::to_value(settings).unwrap_or_default(),
                        );
                        if let Err(e) = s.save(&paths.info()) {
                            break Err(e);
                        }
                    }
                    Some(VisionEvent::End { error, .. }) => {
                        break match error {
                            Some(e) => Err(Error::Runtime(format!("camera stopped: {e}"))),
                            None => Ok(()),
                        };
                    }
                    Some(VisionEvent::Frame { obs, .. }) => {
                        c.frames += 1;
                        c.track = obs.map(|o| o.track);
                        if let Some(o) = obs {
                            c.tracked += 1;
                            if let Err(e) = features.write(&FeatureRow::from_track(&o)) {
                                break Err(stopped(e));
                            }
                        }
                    }
                },
                msg = inbox.recv() => {
                    let Some(m) = msg else { break Ok(()) };
                    if let Err(e) = record_message(m, &mut tlog, &mut labels, &mut c) {
                        break Err(stopped(e));
                    }
                }
                _ = ticker.tick() => {
                    if let Err(e) = features.flush() {
                        break Err(stopped(e));
                    }
                    eprintln!(
                        "{} | labels usable so far ~{} | GNSS {:?} | link {:?}",
                        c.status(),
                        labels.provisional_accepted(),
                        session.view().gnss,
                        link.state(),
                    );
                }
                _ = &mut ctrl_c => break Ok(()),
            }
        };
        stop.store(true, Ordering::Relaxed);
        rx.close();
        while rx.recv().await.is_some() {}
        let _ = camera_thread.join();
        outcome.map(|()| c).map_err(|e| (e, opened))
    });
    // Whatever happened, push what is buffered to disk before reporting.
    let flushed = features.flush().and(tlog.flush());
    // The camera thread has ended, so the tap's sender is gone and the writer finishes.
    let background = background_thread.join().unwrap_or_else(|_| {
        Err(Error::Runtime(
            "the site background's writer panicked".into(),
        ))
    });
    let c = match result {
        Ok(c) => c,
        Err((e, opened)) => {
            if !opened {
                // The camera never opened: no session was recorded, so none is left behind
                // (a folder without session.json would look like a broken session).
                drop((features, tlog));
                discard(&paths, created);
            }
            return Err(e.into());
        }
    };
    flushed?;
    let background = background_summary(background, &paths);
    println!(
        "session {}: {} frames ({} with the drone tracked), {} telemetry messages{}{background}",
        paths.dir.display(),
        c.frames,
        c.tracked,
        c.messages,
        if args.save_video { ", video.avi" } else { "" }
    );
    Ok(())
}
