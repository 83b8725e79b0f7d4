//! The camera side of the bridge on its own thread: frame source → detector → tracker.
//!
//! OpenCV work is blocking and CPU-bound, so it runs on a plain thread and hands one small
//! event per frame to the async side over a bounded channel. The source is opened inside the
//! thread (OpenCV captures need not be `Send`), from a factory the caller provides.

use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use tokio::sync::mpsc;

use crate::config::Settings;
use crate::error::Error;
use crate::tracking::{ImagePrior, TrackObservation};
use crate::vision::site_background::SiteBackground;
use crate::vision::{FrameSource, SourceInfo, SourceStats, VisionPipeline};

/// What the camera side reports, one per frame plus the end.
#[derive(Debug, Clone)]
pub enum VisionEvent {
    /// The source is open.
    Opened(SourceInfo),
    /// A frame was processed.
    Frame {
        /// Capture time, µs (the source's clock).
        t_us: i64,
        index: u64,
        /// The primary track's measurement, if the drone is tracked.
        obs: Option<TrackObservation>,
        /// Detection + tracking time, µs.
        process_us: u32,
    },
    /// The source ended (end of file) or gave up; `error` says why when it failed.
    End {
        stats: SourceStats,
        error: Option<String>,
    },
}

/// Opens the frame source inside the camera thread.
pub type SourceFactory = Box<dyn FnOnce() -> crate::Result<Box<dyn FrameSource>> + Send>;

/// Sees every frame on the camera thread before detection (e.g. to record the video); an
/// error stops the camera side with that error. Created on the thread from the source's info.
pub type FrameTapFactory = Box<
    dyn FnOnce(
            &SourceInfo,
        ) -> crate::Result<Box<dyn FnMut(&crate::vision::Frame) -> crate::Result<()>>>
        + Send,
>;

/// Where the drone should be in the next frame, as the bridge's async side last said (read
/// by the camera thread once per frame).
pub type SharedPrior = Arc<Mutex<Option<ImagePrior>>>;

/// Start the camera thread. Events arrive on the returned receiver; it closes after `End`.
/// `stop` ends the thread at the next frame when set.
pub fn spawn(
    settings: &Settings,
    open: SourceFactory,
    tap: Option<FrameTapFactory>,
    max_frames: Option<u64>,
    stop: Arc<std::sync::atomic::AtomicBool>,
) -> (mpsc::Receiver<VisionEvent>, JoinHandle<()>) {
    spawn_guided(settings, open, tap, max_frames, stop, None)
}

/// What the bridge's async side gives the camera thread.
pub struct Guide {
    /// Where the drone should be in the next frame.
    pub prior: SharedPrior,
    /// The site without the drone (the model's), to refill the reference where a still
    /// drone was taken in.
    pub site_background: Option<Arc<SiteBackground>>,
}

/// [`spawn`], with the tracker and background told where the drone should be and what the
/// site looks like without it (`guide`).
pub fn spawn_guided(
    settings: &Settings,
    open: SourceFactory,
    tap: Option<FrameTapFactory>,
    max_frames: Option<u64>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    guide: Option<Guide>,
) -> (mpsc::Receiver<VisionEvent>, JoinHandle<()>) {
    // A few frames of slack: the async side takes microseconds per frame, so the queue only
    // fills if it is starved; then the camera thread waits rather than drop frames.
    let (tx, rx) = mpsc::channel(8);
    let vision = settings.vision.clone();
    let tracking = settings.tracking.clone();
    let handle = std::thread::Builder::new()
        .name("groundcam-camera".into())
        .spawn(move || {
            let mut source = match open() {
                Ok(s) => s,
                Err(e) => {
                    let _ = tx.blocking_send(VisionEvent::End {
                        stats: SourceStats::default(),
                        error: Some(e.to_string()),
                    });
                    return;
                }
            };
            let mut tap = match tap.map(|t| t(source.info())).transpose() {
                Ok(t) => t,
                Err(e) => {
                    let _ = tx.blocking_send(VisionEvent::End {
                        stats: SourceStats::default(),
                        error: Some(e.to_string()),
                    });
                    return;
                }
            };
            if tx
                .blocking_send(VisionEvent::Opened(source.info().clone()))
                .is_err()
            {
                return;
            }
            let (prior, site) = match guide {
                Some(g) => (Some(g.prior), g.site_background),
                None => (None, None),
            };
            let mut pipeline = VisionPipeline::new(&vision, &tracking).with_site_background(site);
            let mut frames = 0u64;
            let error = loop {
                if stop.load(std::sync::atomic::Ordering::Relaxed)
                    || max_frames.is_some_and(|m| frames >= m)
                {
                    break None;
                }
                let frame = match source.next_frame() {
                    Ok(Some(f)) => f,
                    Ok(None) => break None,
                    Err(e) => break Some(Error::from(e).to_string()),
                };
                frames += 1;
                if let Some(tap) = tap.as_mut() {
                    if let Err(e) = tap(&frame) {
                        break Some(e.to_string());
                    }
                }
                let t0 = Instant::now();
                let expected = prior.as_ref().and_then(|p| *p.lock().expect("prior lock"));
                let obs = match pipeline.process_with(&frame, expected.as_ref()) {
                    Ok(o) => o,
                    Err(e) => break Some(e.to_string()),
                };
                let ev = VisionEvent::Frame {
                    t_us: frame.t_us,
                    index: frame.index,
                    obs,
                    process_us: t0.elapsed().as_micros().min(u32::MAX as u128) as u32,
                };
                if tx.blocking_send(ev).is_err() {
                    break None;
                }
            };
            let _ = tx.blocking_send(VisionEvent::End {
                stats: source.stats(),
                error,
            });
        })
        .expect("spawning the camera thread");
    (rx, handle)
}
