//! The bridge's run loop: camera events in, VISION_POSITION_ESTIMATE out.
//!
//! The camera thread ([`super::vision_thread`]) sends one event per frame. For a tracked
//! frame the loop runs the pure [`Estimator`], lets the [`VisionSender`] decide (GNSS state,
//! staleness, rate cap, reset_counter) against the [`Session`]'s latest view of the vehicle,
//! and writes the message. The link reconnects by itself and a failed send is only counted,
//! so a lost link never blocks the camera; when the track is lost or stale nothing is sent,
//! and a stale position is never repeated. A status line goes out once per interval.

use std::future::Future;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use super::core::{BridgeCore, SentEstimate};
use super::estimator::Estimator;
use super::status::{status_line, Interval, LatencyMs};
use super::vision_thread::{self, SourceFactory, VisionEvent};
use crate::clock::SharedClock;
use crate::config::Settings;
use crate::error::{Error, Result};
use crate::integrity::RefusalCounts;
use crate::link::operator::Notifier;
use crate::link::vision_sender::SenderCounters;
use crate::link::{AutopilotLink, GnssState, LinkStats, Session};
use crate::tracking::TrackObservation;
use crate::vision::SourceStats;

/// Options of one bridge run.
pub struct BridgeOptions {
    /// Seconds between status lines (0: none).
    pub status_interval_s: f64,
    /// Stop after this many frames.
    pub max_frames: Option<u64>,
    /// Keep every sent estimate in the report (SITL scoring).
    pub keep_estimates: bool,
}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct BridgeReport {
    pub frames: u64,
    pub tracked_frames: u64,
    pub sender: SenderCounters,
    /// Estimates the integrity gate refused, by reason.
    pub refusals: RefusalCounts,
    /// Sends that the link refused (down).
    pub send_failures: u64,
    /// Capture → written, over the whole run.
    pub latency: LatencyMs,
    /// Detection + tracking per frame.
    pub processing: LatencyMs,
    pub link: Option<LinkStats>,
    pub source: SourceStats,
    /// Why the source ended, if it failed.
    pub source_error: Option<String>,
    pub estimates: Vec<SentEstimate>,
}

/// Run the bridge until the source ends or `shutdown` completes.
#[allow(clippy::too_many_arguments)]
pub async fn run_bridge<L: AutopilotLink>(
    settings: &Settings,
    estimator: Estimator,
    open_source: SourceFactory,
    link: L,
    session: &Session,
    clock: SharedClock,
    shutdown: impl Future<Output = ()>,
    opts: BridgeOptions,
) -> Result<BridgeReport> {
    let stop = Arc::new(AtomicBool::new(false));
    let prior: vision_thread::SharedPrior = Arc::new(Mutex::new(None));
    let guide = vision_thread::Guide {
        prior: prior.clone(),
        site_background: estimator.site_background(),
    };
    let (mut rx, camera) = vision_thread::spawn_guided(
        settings,
        open_source,
        None,
        opts.max_frames,
        stop.clone(),
        Some(guide),
    );
    let mut run = Run {
        core: BridgeCore::new(settings, estimator),
        notifier: Notifier::default(),
        report: BridgeReport::default(),
        latency_all: Vec::new(),
        process_all: Vec::new(),
        iv: Interval::default(),
    };
    let status_every =
        (opts.status_interval_s > 0.0).then(|| Duration::from_secs_f64(opts.status_interval_s));
    let mut ticker = tokio::time::interval(status_every.unwrap_or(Duration::from_secs(3600)));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    ticker.tick().await;
    tokio::pin!(shutdown);
    let mut fatal: Option<Error> = None;
    loop {
        tokio::select! {
            ev = rx.recv() => {
                let Some(ev) = ev else { break };
                match ev {
                    VisionEvent::Opened(info) => {
                        tracing::info!("camera {}: {}x{} at {:?} fps", info.name, info.width, info.height, info.fps);
                        if let Err(e) = run.core.check_source(info.width, info.height) {
                            fatal = Some(e);
                            break;
                        }
                    }
                    VisionEvent::End { stats, error } => {
                        run.report.source = stats;
                        run.report.source_error = error;
                        break;
                    }
                    VisionEvent::Frame { t_us, obs, process_us, .. } => {
                        let frame = FrameIn { t_us, obs: obs.as_ref(), process_us: process_us as u64 };
                        run.on_frame(frame, &link, session, &clock, &prior, opts.keep_estimates).await;
                    }
                }
            }
            _ = ticker.tick(), if status_every.is_some() => {
                let view = session.view();
                let core = &run.core;
                eprintln!(
                    "{}",
                    status_line(opts.status_interval_s, &run.iv, core.current_track(), view.gnss, core.sender_counters().sent, &core.refusals(), &link.stats())
                );
                run.iv = Interval::default();
            }
            _ = &mut shutdown => break,
        }
    }
    stop.store(true, Ordering::Relaxed);
    // Drain so a camera thread blocked on a full queue can see `stop` and finish.
    rx.close();
    while rx.recv().await.is_some() {}
    camera
        .join()
        .map_err(|_| Error::Runtime("the camera thread panicked".into()))?;
    if let Some(e) = fatal {
        return Err(e);
    }
    Ok(run.finish(&link, session))
}

/// One camera frame as the run loop handles it.
struct FrameIn<'a> {
    /// Capture time, µs (the source's clock).
    t_us: i64,
    /// The primary track's measurement, if the drone is tracked.
    obs: Option<&'a TrackObservation>,
    /// Detection and tracking time of the frame, µs.
    process_us: u64,
}

/// The run loop's state: the pure core and what the report and status lines count.
struct Run {
    core: BridgeCore,
    notifier: Notifier,
    report: BridgeReport,
    latency_all: Vec<u64>,
    process_all: Vec<u64>,
    /// Counts since the last status line.
    iv: Interval,
}

impl Run {
    /// Count the frame, let the core decide, and write what it decided: operator messages
    /// (STATUSTEXT, the lost-track ODOMETRY) first, then the estimate.
    async fn on_frame<L: AutopilotLink>(
        &mut self,
        frame: FrameIn<'_>,
        link: &L,
        session: &Session,
        clock: &SharedClock,
        prior: &vision_thread::SharedPrior,
        keep_estimates: bool,
    ) {
        self.report.frames += 1;
        self.iv.frames += 1;
        self.iv.process_us.push(frame.process_us);
        self.process_all.push(frame.process_us);
        if frame.obs.is_some() {
            self.report.tracked_frames += 1;
            self.iv.tracked += 1;
        }
        let view = session.view();
        let decided = self
            .core
            .on_frame(clock.monotonic_us(), frame.t_us, frame.obs, &view);
        session.set_estimate_ready(self.core.estimate_ready());
        let now = clock.monotonic_us();
        let mut extra: Vec<_> = self
            .core
            .take_events()
            .iter()
            .filter_map(|e| self.notifier.message(now, e))
            .collect();
        extra.extend(self.core.take_messages());
        for m in extra {
            // A failed write is only counted, like an estimate's.
            if link.send(&m).await.is_err() {
                self.report.send_failures += 1;
            }
        }
        *prior.lock().expect("prior lock") = self.core.image_prior();
        let Some(out) = decided else { return };
        match link.send(&out.message).await {
            Ok(w) => {
                let lat = w.t_us.saturating_sub(out.estimate.capture_us);
                self.latency_all.push(lat);
                self.iv.latency_us.push(lat);
                self.iv.sent += 1;
                if keep_estimates {
                    self.report.estimates.push(SentEstimate {
                        written_us: w.t_us,
                        ..out.estimate
                    });
                }
            }
            Err(_) => self.report.send_failures += 1,
        }
    }

    /// The report, with the core's and the link's totals.
    fn finish<L: AutopilotLink>(self, link: &L, session: &Session) -> BridgeReport {
        let mut report = self.report;
        report.sender = self.core.sender_counters();
        report.refusals = self.core.refusals();
        report.latency = LatencyMs::from_us(&self.latency_all);
        report.processing = LatencyMs::from_us(&self.process_all);
        report.link = Some(link.stats());
        if matches!(session.view().gnss, GnssState::Unknown) && report.frames > 0 {
            tracing::warn!("no autopilot heard on the link during the run");
        }
        report
    }
}
