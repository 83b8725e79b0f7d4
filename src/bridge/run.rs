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
use std::sync::Arc;
use std::time::Duration;

use nalgebra::Vector3;
use serde::Serialize;

use super::estimator::Estimator;
use super::status::{status_line, Interval, LatencyMs};
use super::vision_thread::{self, SourceFactory, VisionEvent};
use crate::clock::SharedClock;
use crate::config::Settings;
use crate::error::{Error, Result};
use crate::link::vision_sender::SenderCounters;
use crate::link::{AutopilotLink, GnssState, LinkStats, PositionSample, Session, VisionSender};
use crate::regress::{Attitude, Observation};
use crate::vision::SourceStats;

/// Oldest ATTITUDE (receipt time vs the frame's capture time, µs) the regressor is given. At
/// the usual 10–50 Hz the latest sample is at most tens of ms old; one older than this means
/// the stream has stopped, and a stale heading would put the silhouette's size factor on the
/// wrong view — without attitude the model falls back to its NED-view range cues.
const ATTITUDE_MAX_AGE_US: i64 = 500_000;

/// Options of one bridge run.
pub struct BridgeOptions {
    /// Seconds between status lines (0: none).
    pub status_interval_s: f64,
    /// Stop after this many frames.
    pub max_frames: Option<u64>,
    /// Keep every sent estimate in the report (SITL scoring).
    pub keep_estimates: bool,
}

/// One estimate that was written to the link.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SentEstimate {
    /// Frame capture time, µs (monotonic).
    pub capture_us: u64,
    /// When the write returned, µs (monotonic).
    pub written_us: u64,
    /// Position sent (EKF-origin NED, m) and its σ (m).
    pub ned: [f64; 3],
    pub sigma: [f64; 3],
    /// The regressor's own position before smoothing, in the same frame (m).
    pub raw_ned: [f64; 3],
    pub track: u64,
    /// Index of the frame it came from.
    pub frame: u64,
}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct BridgeReport {
    pub frames: u64,
    pub tracked_frames: u64,
    pub sender: SenderCounters,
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
    mut estimator: Estimator,
    open_source: SourceFactory,
    link: L,
    session: &Session,
    clock: SharedClock,
    shutdown: impl Future<Output = ()>,
    opts: BridgeOptions,
) -> Result<BridgeReport> {
    let stop = Arc::new(AtomicBool::new(false));
    let (mut rx, camera) =
        vision_thread::spawn(settings, open_source, None, opts.max_frames, stop.clone());
    let mut sender = VisionSender::new(settings.sender.clone());
    let mut report = BridgeReport::default();
    let mut latency_all: Vec<u64> = Vec::new();
    let mut process_all: Vec<u64> = Vec::new();
    let mut iv = Interval::default();
    let mut current_track: Option<u64> = None;
    let mut missed = 0u32;
    let status_every =
        (opts.status_interval_s > 0.0).then(|| Duration::from_secs_f64(opts.status_interval_s));
    let mut ticker = tokio::time::interval(status_every.unwrap_or(Duration::from_secs(3600)));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    ticker.tick().await;
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            ev = rx.recv() => {
                let Some(ev) = ev else { break };
                match ev {
                    VisionEvent::Opened(info) => {
                        tracing::info!("camera {}: {}x{} at {:?} fps", info.name, info.width, info.height, info.fps);
                    }
                    VisionEvent::End { stats, error } => {
                        report.source = stats;
                        report.source_error = error;
                        break;
                    }
                    VisionEvent::Frame { obs, process_us, .. } => {
                        report.frames += 1;
                        iv.frames += 1;
                        iv.process_us.push(process_us as u64);
                        process_all.push(process_us as u64);
                        let Some(o) = obs else {
                            missed += 1;
                            // A track gone for half a second is lost: the next one starts
                            // the smoother afresh instead of blending into the old one.
                            if missed > 12 && current_track.take().is_some() {
                                estimator.reset();
                            }
                            continue;
                        };
                        missed = 0;
                        current_track = Some(o.track);
                        report.tracked_frames += 1;
                        iv.tracked += 1;
                        let view = session.view();
                        let observation = Observation {
                            u: o.u,
                            v: o.v,
                            area: o.area,
                            w: Some(o.w as f64),
                            h: Some(o.h as f64),
                            att: view
                                .attitude
                                .filter(|a| (a.t_us as i64 - o.t_us).abs() <= ATTITUDE_MAX_AGE_US)
                                .map(|a| {
                                    let (roll, pitch, yaw) = a.at(o.t_us);
                                    Attitude { roll, pitch, yaw }
                                }),
                        };
                        let est = estimator.process(o.t_us, o.track, &observation, view.origin);
                        let Some((ned, sigma)) = est.ekf else { continue };
                        let raw = est.raw_ekf.unwrap_or(ned);
                        let sample = PositionSample {
                            capture_t_us: o.t_us.max(0) as u64,
                            ned_m: [ned.x, ned.y, ned.z],
                            sigma_m: [sigma.x, sigma.y, sigma.z],
                            track_id: o.track,
                        };
                        let Ok(msg) = sender.decide_message(clock.monotonic_us(), &sample, &view) else { continue };
                        match link.send(&msg).await {
                            Ok(w) => {
                                let lat = w.t_us.saturating_sub(sample.capture_t_us);
                                latency_all.push(lat);
                                iv.latency_us.push(lat);
                                iv.sent += 1;
                                if opts.keep_estimates {
                                    report.estimates.push(SentEstimate {
                                        capture_us: sample.capture_t_us,
                                        written_us: w.t_us,
                                        ned: sample.ned_m,
                                        sigma: sample.sigma_m,
                                        raw_ned: to_array(raw),
                                        track: o.track,
                                        frame: o.frame,
                                    });
                                }
                            }
                            Err(_) => report.send_failures += 1,
                        }
                    }
                }
            }
            _ = ticker.tick(), if status_every.is_some() => {
                let view = session.view();
                eprintln!(
                    "{}",
                    status_line(opts.status_interval_s, &iv, current_track, view.gnss, sender.counters().sent, &link.stats())
                );
                iv = Interval::default();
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
    report.sender = sender.counters();
    report.latency = LatencyMs::from_us(&latency_all);
    report.processing = LatencyMs::from_us(&process_all);
    report.link = Some(link.stats());
    if matches!(session.view().gnss, GnssState::Unknown) && report.frames > 0 {
        tracing::warn!("no autopilot heard on the link during the run");
    }
    Ok(report)
}

fn to_array(v: Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}
