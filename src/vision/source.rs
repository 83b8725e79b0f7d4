//! Frame sources: the trait the pipeline reads frames through, what a source is named by on
//! the command line, and paced playback.
//!
//! Implementations: [`super::capture::FileSource`] (video files through OpenCV/FFmpeg),
//! [`super::live::LiveSource`] (cameras and network streams, with reconnect) and
//! [`crate::sim::SimSource`] (rendered test flights).

use std::path::PathBuf;
use std::sync::Arc;

use super::frame::Frame;
use crate::clock::Clock;

/// What `--video FILE` / `--camera SRC` name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SourceSpec {
    /// A video file (MJPG .avi, MP4/H.264, ... as Debian's OpenCV/FFmpeg read them).
    File(PathBuf),
    /// A camera by index (`--camera 0`).
    DeviceIndex(i32),
    /// A camera device node (`--camera /dev/video2`).
    DevicePath(PathBuf),
    /// A network stream (`rtsp://`, `rtsps://`, `http://`, `https://`, `udp://`, `tcp://`).
    Url(String),
}

impl SourceSpec {
    /// Parse a `--camera` argument: an index, a `/dev/videoN` path or a stream URL.
    pub fn parse_camera(s: &str) -> Result<SourceSpec, String> {
        let s = s.trim();
        if let Ok(i) = s.parse::<i32>() {
            if i < 0 {
                return Err(format!("camera index {i} is negative"));
            }
            return Ok(SourceSpec::DeviceIndex(i));
        }
        if s.starts_with("/dev/") {
            return Ok(SourceSpec::DevicePath(PathBuf::from(s)));
        }
        const SCHEMES: [&str; 6] = [
            "rtsp://", "rtsps://", "http://", "https://", "udp://", "tcp://",
        ];
        if SCHEMES
            .iter()
            .any(|p| s.to_ascii_lowercase().starts_with(p))
        {
            return Ok(SourceSpec::Url(s.to_string()));
        }
        Err(format!(
            "camera `{s}`: expected an index (0), a device (/dev/video0) or a stream URL \
             (rtsp://, http://, ...)"
        ))
    }

    /// Whether the source is live (timestamps from the capture clock, reconnects).
    pub fn is_live(&self) -> bool {
        !matches!(self, SourceSpec::File(_))
    }
}

impl std::fmt::Display for SourceSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SourceSpec::File(p) => write!(f, "{}", p.display()),
            SourceSpec::DeviceIndex(i) => write!(f, "camera {i}"),
            SourceSpec::DevicePath(p) => write!(f, "{}", p.display()),
            SourceSpec::Url(u) => write!(f, "{u}"),
        }
    }
}

/// Static facts about an opened source.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceInfo {
    /// Name used in messages (file path, camera, URL).
    pub name: String,
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Nominal frame rate, frames/s, when the source declares one.
    pub fps: Option<f64>,
    /// Number of frames, when known (files).
    pub frame_count: Option<u64>,
    /// Live source (camera, stream) rather than a file.
    pub live: bool,
}

/// Running counters of a source.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SourceStats {
    /// Frames delivered.
    pub delivered: u64,
    /// Frames that could not be decoded and were skipped.
    pub corrupt: u64,
    /// Successful reconnections of a live source.
    pub reconnects: u64,
}

/// Why a source could not deliver.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SourceError {
    /// The source could not be opened: missing or unreadable file, not a video, no frames,
    /// camera that does not exist, stream that does not answer.
    #[error("{source_name}: {msg}")]
    Open { source_name: String, msg: String },
    /// A frame arrived with a size different from the first frame's.
    #[error("{source_name}: frame {index} is {got_w}x{got_h}, but the source started at {w}x{h}")]
    SizeChanged {
        source_name: String,
        index: u64,
        w: u32,
        h: u32,
        got_w: u32,
        got_h: u32,
    },
    /// A live source stopped delivering and did not come back within the retry budget.
    #[error("{source_name}: no frame for {waited_s:.1} s after {attempts} reconnect attempts")]
    Stalled {
        source_name: String,
        waited_s: f64,
        attempts: u32,
    },
    /// Reading failed for good (e.g. too many corrupt frames in a row).
    #[error("{source_name}: frame {index}: {msg}")]
    Read {
        source_name: String,
        index: u64,
        msg: String,
    },
}

impl From<SourceError> for crate::Error {
    fn from(e: SourceError) -> Self {
        match e {
            SourceError::Stalled { .. } => crate::Error::Runtime(e.to_string()),
            SourceError::Open { source_name, msg } => crate::Error::BadInput {
                place: source_name,
                msg,
            },
            SourceError::SizeChanged {
                ref source_name, ..
            }
            | SourceError::Read {
                ref source_name, ..
            } => {
                let place = source_name.clone();
                let full = e.to_string();
                let msg = full
                    .strip_prefix(&format!("{place}: "))
                    .unwrap_or(&full)
                    .to_string();
                crate::Error::BadInput { place, msg }
            }
        }
    }
}

/// Something that delivers timestamped grey frames.
pub trait FrameSource {
    /// Facts about the source (size, rate, length).
    fn info(&self) -> &SourceInfo;

    /// The next frame, `Ok(None)` at the end of a file. Corrupt frames are skipped and
    /// counted in [`FrameSource::stats`]; a live source that stalls reconnects inside this
    /// call and only returns an error when it gives up.
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError>;

    /// Counters so far.
    fn stats(&self) -> SourceStats;
}

impl<S: FrameSource + ?Sized> FrameSource for Box<S> {
    fn info(&self) -> &SourceInfo {
        (**self).info()
    }
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        (**self).next_frame()
    }
    fn stats(&self) -> SourceStats {
        (**self).stats()
    }
}

/// Plays a recorded source at its own frame timing (times `speed`) to stand in for a live
/// camera: each frame is held back until the clock reaches its due time. With
/// `restamp`, frames carry the clock's time at release (as a live capture would) instead of
/// their file position.
pub struct Paced<S> {
    inner: S,
    clock: Arc<dyn Clock>,
    speed: f64,
    restamp: bool,
    start: Option<(i64, i64)>,
}

impl<S: FrameSource> Paced<S> {
    /// Pace `inner` on `clock`; `speed` 1.0 is real time, 2.0 twice as fast.
    pub fn new(inner: S, clock: Arc<dyn Clock>, speed: f64, restamp: bool) -> Self {
        Paced {
            inner,
            clock,
            speed: if speed.is_finite() && speed > 0.0 {
                speed
            } else {
                1.0
            },
            restamp,
            start: None,
        }
    }

    /// The wrapped source.
    pub fn into_inner(self) -> S {
        self.inner
    }
}

impl<S: FrameSource> FrameSource for Paced<S> {
    fn info(&self) -> &SourceInfo {
        self.inner.info()
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let Some(mut frame) = self.inner.next_frame()? else {
            return Ok(None);
        };
        let (t0_frame, t0_clock) = *self.start.get_or_insert((frame.t_us, self.clock.now_us()));
        let due = t0_clock + ((frame.t_us - t0_frame) as f64 / self.speed).round() as i64;
        self.clock.sleep_until_us(due);
        if self.restamp {
            frame.t_us = self.clock.now_us();
        }
        Ok(Some(frame))
    }

    fn stats(&self) -> SourceStats {
        self.inner.stats()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::ManualClock;
    use opencv::core::{Mat, Scalar, CV_8UC1};

    struct Fixed {
        info: SourceInfo,
        times: Vec<i64>,
        k: usize,
    }

    impl FrameSource for Fixed {
        fn info(&self) -> &SourceInfo {
            &self.info
        }
        fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
            let Some(&t) = self.times.get(self.k) else {
                return Ok(None);
            };
            self.k += 1;
            let m = Mat::new_rows_cols_with_default(4, 4, CV_8UC1, Scalar::all(0.0)).unwrap();
            Ok(Some(Frame::new(t, self.k as u64 - 1, m).unwrap()))
        }
        fn stats(&self) -> SourceStats {
            SourceStats::default()
        }
    }

    fn fixed(times: Vec<i64>) -> Fixed {
        Fixed {
            info: SourceInfo {
                name: "fixed".into(),
                width: 4,
                height: 4,
                fps: Some(25.0),
                frame_count: Some(times.len() as u64),
                live: false,
            },
            times,
            k: 0,
        }
    }

    #[test]
    fn camera_specs_parse() {
        assert_eq!(
            SourceSpec::parse_camera("0"),
            Ok(SourceSpec::DeviceIndex(0))
        );
        assert_eq!(
            SourceSpec::parse_camera("/dev/video2"),
            Ok(SourceSpec::DevicePath("/dev/video2".into()))
        );
        assert!(matches!(
            SourceSpec::parse_camera("rtsp://10.0.0.2/stream"),
            Ok(SourceSpec::Url(_))
        ));
        assert!(SourceSpec::parse_camera("-1").is_err());
        let e = SourceSpec::parse_camera("webcam").unwrap_err();
        assert!(e.contains("webcam"), "{e}");
    }

    #[test]
    fn paced_playback_waits_for_each_frame_on_the_clock() {
        let clock = ManualClock::starting_at(1_000_000);
        let mut p = Paced::new(
            fixed(vec![0, 40_000, 80_000, 200_000]),
            Arc::new(clock.clone()),
            2.0,
            true,
        );
        let mut stamps = Vec::new();
        while let Some(f) = p.next_frame().unwrap() {
            stamps.push(f.t_us);
        }
        // Half the file's spacing at speed 2, restamped on the clock.
        assert_eq!(stamps, vec![1_000_000, 1_020_000, 1_040_000, 1_100_000]);
    }

    #[test]
    fn paced_playback_does_not_wait_when_the_consumer_is_late() {
        let clock = ManualClock::starting_at(0);
        let mut p = Paced::new(
            fixed(vec![0, 40_000, 80_000]),
            Arc::new(clock.clone()),
            1.0,
            false,
        );
        p.next_frame().unwrap();
        clock.advance_us(100_000); // the consumer took longer than two frame periods
        let f = p.next_frame().unwrap().unwrap();
        assert_eq!(f.t_us, 40_000, "file position kept without restamp");
        assert_eq!(
            clock.now_us(),
            100_000,
            "no extra wait for an overdue frame"
        );
    }

    #[test]
    fn source_errors_map_to_exit_codes() {
        let open: crate::Error = SourceError::Open {
            source_name: "a.avi".into(),
            msg: "no frames".into(),
        }
        .into();
        assert_eq!(open.exit_code(), 2);
        assert_eq!(open.to_string(), "a.avi: no frames");
        let stalled: crate::Error = SourceError::Stalled {
            source_name: "camera 0".into(),
            waited_s: 12.0,
            attempts: 5,
        }
        .into();
        assert_eq!(stalled.exit_code(), 1);
        let size: crate::Error = SourceError::SizeChanged {
            source_name: "a.avi".into(),
            index: 7,
            w: 640,
            h: 480,
            got_w: 320,
            got_h: 240,
        }
        .into();
        assert_eq!(
            size.to_string(),
            "a.avi: frame 7 is 320x240, but the source started at 640x480"
        );
    }
}
