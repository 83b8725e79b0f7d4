//! Live sources: cameras and network streams through OpenCV.
//!
//! Frames are stamped with the capture clock on arrival. When a source stops delivering
//! (camera unplugged, stream dropped) it is closed and reopened with exponential backoff
//! inside [`FrameSource::next_frame`], so the pipeline resumes without a restart. The
//! reconnect logic runs over the [`Device`] trait, so tests drive it with a scripted device
//! and a [`crate::clock::ManualClock`].

use std::sync::Arc;

use opencv::core::{Mat, Vector};
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};

use super::capture::to_gray;
use super::frame::Frame;
use super::source::{FrameSource, SourceError, SourceInfo, SourceSpec, SourceStats};
use crate::clock::Clock;

/// A live device as [`LiveSource`] sees it; implemented over OpenCV by [`OpenCvDevice`] and
/// by scripted fakes in tests.
pub trait Device: Send {
    /// Name for messages.
    fn name(&self) -> String;
    /// (Re)open. `Err` carries the reason.
    fn open(&mut self) -> Result<(), String>;
    /// Read one frame into `out` (any channel count). `Ok(false)`: nothing arrived within
    /// the device's own timeout.
    fn read(&mut self, out: &mut Mat) -> Result<bool, String>;
    /// Close (before a reconnect).
    fn close(&mut self);
    /// Declared frame rate, frames/s.
    fn fps(&self) -> Option<f64>;
}

/// A camera or stream opened through OpenCV.
pub struct OpenCvDevice {
    spec: SourceSpec,
    cap: Option<VideoCapture>,
    timeout_ms: i32,
}

impl OpenCvDevice {
    /// Device for a live `spec`; network opens and reads time out after `timeout_ms`.
    pub fn new(spec: SourceSpec, timeout_ms: i32) -> Self {
        OpenCvDevice {
            spec,
            cap: None,
            timeout_ms,
        }
    }
}

impl Device for OpenCvDevice {
    fn name(&self) -> String {
        self.spec.to_string()
    }

    fn open(&mut self) -> Result<(), String> {
        self.close();
        let cap = match &self.spec {
            SourceSpec::DeviceIndex(i) => VideoCapture::new(*i, videoio::CAP_ANY),
            SourceSpec::DevicePath(p) => {
                VideoCapture::from_file(p.to_string_lossy().as_ref(), videoio::CAP_V4L2)
            }
            SourceSpec::Url(u) => {
                let params = Vector::<i32>::from_slice(&[
                    videoio::CAP_PROP_OPEN_TIMEOUT_MSEC,
                    self.timeout_ms,
                    videoio::CAP_PROP_READ_TIMEOUT_MSEC,
                    self.timeout_ms,
                ]);
                VideoCapture::from_file_with_params(u, videoio::CAP_FFMPEG, &params)
            }
            SourceSpec::File(p) => {
                return Err(format!("{} is a file, not a live source", p.display()))
            }
        }
        .map_err(|e| e.to_string())?;
        if !cap.is_opened().unwrap_or(false) {
            return Err(match &self.spec {
                SourceSpec::DeviceIndex(_) | SourceSpec::DevicePath(_) => {
                    "no such camera, or it is busy".into()
                }
                _ => "the stream did not answer".into(),
            });
        }
        self.cap = Some(cap);
        Ok(())
    }

    fn read(&mut self, out: &mut Mat) -> Result<bool, String> {
        let cap = self.cap.as_mut().ok_or("not open")?;
        cap.read(out)
            .map_err(|e| e.to_string())
            .map(|ok| ok && !out.empty())
    }

    fn close(&mut self) {
        if let Some(mut c) = self.cap.take() {
            let _ = c.release();
        }
    }

    fn fps(&self) -> Option<f64> {
        let f = self.cap.as_ref()?.get(videoio::CAP_PROP_FPS).ok()?;
        (f.is_finite() && f > 0.0).then_some(f)
    }
}

/// Timing of stall detection and reconnection, microseconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveOptions {
    /// No frame for this long means the source has stalled: close and reconnect.
    pub stall_us: i64,
    /// Pause between failed reads while waiting.
    pub poll_us: i64,
    /// First reconnect delay; doubles up to `backoff_max_us`.
    pub backoff_us: i64,
    pub backoff_max_us: i64,
    /// Give up (error) after this long without a frame; `None` retries forever.
    pub give_up_us: Option<i64>,
    /// The first frame must arrive within this long after opening.
    pub first_frame_us: i64,
}

impl Default for LiveOptions {
    fn default() -> Self {
        LiveOptions {
            stall_us: 2_000_000,
            poll_us: 10_000,
            backoff_us: 500_000,
            backoff_max_us: 8_000_000,
            give_up_us: None,
            first_frame_us: 5_000_000,
        }
    }
}

/// A live source with stall detection and reconnect.
pub struct LiveSource<D: Device> {
    dev: D,
    clock: Arc<dyn Clock>,
    opts: LiveOptions,
    info: SourceInfo,
    stats: SourceStats,
    connected: bool,
    /// Time of the last frame (the give-up budget counts from here).
    last_frame_us: i64,
    /// Start of the current stall window: the last frame or the last reconnect.
    stall_from_us: i64,
    attempts: u32,
    backoff_us: i64,
    index: u64,
    raw: Mat,
    pending: Option<Frame>,
}

impl<D: Device> LiveSource<D> {
    /// Open `dev` and wait for its first frame (to learn the frame size).
    pub fn open(mut dev: D, clock: Arc<dyn Clock>, opts: LiveOptions) -> Result<Self, SourceError> {
        let name = dev.name();
        dev.open().map_err(|msg| SourceError::Open {
            source_name: name.clone(),
            msg,
        })?;
        let info = SourceInfo {
            name: name.clone(),
            width: 0,
            height: 0,
            fps: dev.fps(),
            frame_count: None,
            live: true,
        };
        let now = clock.now_us();
        let mut src = LiveSource {
            dev,
            clock,
            opts,
            info,
            stats: SourceStats::default(),
            connected: true,
            last_frame_us: now,
            stall_from_us: now,
            attempts: 0,
            backoff_us: opts.backoff_us,
            index: 0,
            raw: Mat::default(),
            pending: None,
        };
        let deadline = now + opts.first_frame_us;
        loop {
            if let Some(f) = src.try_read()? {
                src.info.width = f.width();
                src.info.height = f.height();
                src.pending = Some(f);
                return Ok(src);
            }
            if src.clock.now_us() >= deadline {
                return Err(SourceError::Open {
                    source_name: name,
                    msg: format!(
                        "opened, but no frame arrived within {:.1} s",
                        opts.first_frame_us as f64 / 1e6
                    ),
                });
            }
            src.clock.sleep_us(opts.poll_us);
        }
    }

    /// One read attempt.
    fn try_read(&mut self) -> Result<Option<Frame>, SourceError> {
        let ok = self.dev.read(&mut self.raw).unwrap_or(false);
        if !ok {
            return Ok(None);
        }
        let t_us = self.clock.now_us();
        let mut gray = Mat::default();
        if to_gray(&self.raw, &mut gray).is_err() || gray.empty() {
            self.stats.corrupt += 1;
            return Ok(None);
        }
        let (w, h) = (gray.cols() as u32, gray.rows() as u32);
        if self.info.width != 0 && (w, h) != (self.info.width, self.info.height) {
            return Err(SourceError::SizeChanged {
                source_name: self.info.name.clone(),
                index: self.index,
                w: self.info.width,
                h: self.info.height,
                got_w: w,
                got_h: h,
            });
        }
        let index = self.index;
        self.index += 1;
        self.last_frame_us = t_us;
        self.stall_from_us = t_us;
        Frame::new(t_us, index, gray)
            .map(Some)
            .map_err(|msg| SourceError::Read {
                source_name: self.info.name.clone(),
                index,
                msg,
            })
    }
}

impl<D: Device> FrameSource for LiveSource<D> {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        if let Some(f) = self.pending.take() {
            self.stats.delivered += 1;
            return Ok(Some(f));
        }
        loop {
            let now = self.clock.now_us();
            if let Some(limit) = self.opts.give_up_us {
                if now - self.last_frame_us >= limit {
                    return Err(SourceError::Stalled {
                        source_name: self.info.name.clone(),
                        waited_s: (now - self.last_frame_us) as f64 / 1e6,
                        attempts: self.attempts,
                    });
                }
            }
            if self.connected {
                if let Some(f) = self.try_read()? {
                    if self.attempts > 0 {
                        tracing::info!(
                            "{}: frames again after {} reconnect attempts",
                            self.info.name,
                            self.attempts
                        );
                    }
                    self.attempts = 0;
                    self.backoff_us = self.opts.backoff_us;
                    self.stats.delivered += 1;
                    return Ok(Some(f));
                }
                if now - self.stall_from_us >= self.opts.stall_us {
                    tracing::warn!(
                        "{}: no frame for {:.1} s, reconnecting",
                        self.info.name,
                        (now - self.last_frame_us) as f64 / 1e6
                    );
                    self.dev.close();
                    self.connected = false;
                } else {
                    self.clock.sleep_us(self.opts.poll_us);
                }
            } else {
                self.attempts += 1;
                match self.dev.open() {
                    Ok(()) => {
                        self.connected = true;
                        self.stats.reconnects += 1;
                        // Give the reopened source a full stall period to deliver.
                        self.stall_from_us = self.clock.now_us();
                    }
                    Err(e) => {
                        tracing::warn!(
                            "{}: reconnect attempt {} failed: {e}",
                            self.info.name,
                            self.attempts
                        );
                        self.clock.sleep_us(self.backoff_us);
                        self.backoff_us = (self.backoff_us * 2).min(self.opts.backoff_max_us);
                    }
                }
            }
        }
    }

    fn stats(&self) -> SourceStats {
        self.stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::ManualClock;
    use crate::vision::capture::{open_source, quiet_opencv_logging};
    use opencv::core::{Scalar, CV_8UC1, CV_8UC3};
    use std::collections::VecDeque;

    /// Scripted device: each step is "frame of WxH", "nothing" or "fail"; opens follow
    /// their own script.
    struct Script {
        reads: VecDeque<Option<(i32, i32)>>,
        opens: VecDeque<bool>,
        open_calls: u32,
    }

    impl Device for Script {
        fn name(&self) -> String {
            "camera 9".into()
        }
        fn open(&mut self) -> Result<(), String> {
            self.open_calls += 1;
            if self.opens.pop_front().unwrap_or(true) {
                Ok(())
            } else {
                Err("no such camera".into())
            }
        }
        fn read(&mut self, out: &mut Mat) -> Result<bool, String> {
            match self.reads.pop_front() {
                Some(Some((w, h))) => {
                    *out =
                        Mat::new_rows_cols_with_default(h, w, CV_8UC3, Scalar::all(90.0)).unwrap();
                    Ok(true)
                }
                _ => Ok(false),
            }
        }
        fn close(&mut self) {}
        fn fps(&self) -> Option<f64> {
            Some(25.0)
        }
    }

    fn script(reads: Vec<Option<(i32, i32)>>, opens: Vec<bool>) -> Script {
        Script {
            reads: reads.into(),
            opens: opens.into(),
            open_calls: 0,
        }
    }

    #[test]
    fn live_source_stamps_with_the_clock_and_reconnects_after_a_stall() {
        let clock = ManualClock::starting_at(1_000_000);
        let opts = LiveOptions::default();
        // 3 frames, then silence (the camera was unplugged) until the read script runs dry;
        // two reopen attempts fail, the third works and frames flow again.
        let mut reads: Vec<Option<(i32, i32)>> = vec![Some((64, 48)); 3];
        let silent = (opts.stall_us / opts.poll_us) as usize + 5;
        reads.extend(std::iter::repeat_n(None, silent));
        reads.extend(vec![Some((64, 48)); 2]);
        let dev = script(reads, vec![true, false, false, true]);
        let mut src = LiveSource::open(dev, Arc::new(clock.clone()), opts).unwrap();
        let mut times = Vec::new();
        for _ in 0..5 {
            let f = src.next_frame().unwrap().unwrap();
            assert_eq!(f.image.typ(), CV_8UC1);
            times.push(f.t_us);
        }
        assert_eq!(src.stats().reconnects, 1);
        assert_eq!(src.stats().delivered, 5);
        assert_eq!(src.dev.open_calls, 4);
        // Frames before the outage carry the clock as it was; after it, the stall time plus
        // the backoff delays (0.5 s, then 1 s) have passed.
        assert_eq!(&times[..3], &[1_000_000, 1_000_000, 1_000_000]);
        assert!(
            times[3] >= 1_000_000 + opts.stall_us + 1_500_000,
            "{times:?}"
        );
    }

    #[test]
    fn live_source_gives_up_after_the_budget() {
        let clock = ManualClock::starting_at(0);
        let opts = LiveOptions {
            give_up_us: Some(10_000_000),
            ..Default::default()
        };
        let dev = script(vec![Some((64, 48))], vec![true]);
        let mut src = LiveSource::open(dev, Arc::new(clock.clone()), opts).unwrap();
        src.next_frame().unwrap().unwrap();
        let e = src.next_frame().unwrap_err();
        assert!(matches!(e, SourceError::Stalled { .. }), "{e}");
        assert!(
            e.to_string().starts_with("camera 9: no frame for 10."),
            "{e}"
        );
        assert_eq!(crate::Error::from(e).exit_code(), 1);
        assert!(clock.now_us() >= 10_000_000 && clock.now_us() < 20_000_000);
    }

    #[test]
    fn live_source_reports_size_change_and_missing_camera() {
        let clock = Arc::new(ManualClock::starting_at(0));
        let dev = script(vec![Some((64, 48)), Some((32, 24))], vec![true]);
        let mut src = LiveSource::open(dev, clock.clone(), LiveOptions::default()).unwrap();
        src.next_frame().unwrap().unwrap();
        let e = src.next_frame().unwrap_err();
        assert_eq!(
            e.to_string(),
            "camera 9: frame 1 is 32x24, but the source started at 64x48"
        );
        let e = LiveSource::open(
            script(vec![], vec![false]),
            clock.clone(),
            LiveOptions::default(),
        )
        .err()
        .unwrap();
        assert_eq!(e.to_string(), "camera 9: no such camera");
        let e = LiveSource::open(script(vec![], vec![true]), clock, LiveOptions::default())
            .err()
            .unwrap();
        assert!(
            e.to_string().contains("no frame arrived within 5.0 s"),
            "{e}"
        );
    }

    #[test]
    fn nonexistent_camera_index_fails_to_open() {
        let clock = Arc::new(ManualClock::starting_at(0));
        quiet_opencv_logging();
        let e = open_source(&SourceSpec::DeviceIndex(97), clock, LiveOptions::default())
            .err()
            .unwrap();
        assert!(e.to_string().starts_with("camera 97: "), "{e}");
        assert_eq!(crate::Error::from(e).exit_code(), 2);
    }
}
