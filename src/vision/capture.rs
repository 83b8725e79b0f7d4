//! OpenCV capture of video files.
//!
//! Files are read through FFmpeg. For MJPG files the packets are taken raw and decoded with
//! libjpeg straight to grey (luma only), which skips the chroma planes and the BGR
//! conversion: about 1.5x faster than OpenCV's default decode and the reason `detect` can run
//! at the decode rate. Frames carry the file position as their time. A frame that cannot be
//! decoded is skipped and counted. Live sources are in [`super::live`].

use std::path::Path;
use std::sync::Arc;

use opencv::core::{self, Mat};
use opencv::imgcodecs;
use opencv::imgproc;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};

use super::frame::Frame;
use super::live::{LiveOptions, LiveSource, OpenCvDevice};
use super::source::{FrameSource, SourceError, SourceInfo, SourceSpec, SourceStats};
use crate::clock::Clock;

/// More consecutive undecodable frames than this end a file with an error.
const MAX_CONSECUTIVE_CORRUPT: u32 = 50;

/// Keep OpenCV's and FFmpeg's own logging to real errors, so a bad input produces our one
/// line rather than a page of codec chatter. Respects values the user has set.
pub fn quiet_opencv_logging() {
    if std::env::var_os("OPENCV_FFMPEG_LOGLEVEL").is_none() {
        // AV_LOG_QUIET: FFmpeg's messages about damaged packets; we report those ourselves.
        std::env::set_var("OPENCV_FFMPEG_LOGLEVEL", "-8");
    }
    if std::env::var_os("OPENCV_LOG_LEVEL").is_none() {
        let _ = core::set_log_level(core::LogLevel::LOG_LEVEL_ERROR);
    }
}

/// Convert a decoded image to CV_8UC1 grey into `out`.
pub(crate) fn to_gray(src: &Mat, out: &mut Mat) -> opencv::Result<()> {
    match src.channels() {
        1 => src.copy_to(out),
        3 => imgproc::cvt_color_def(src, out, imgproc::COLOR_BGR2GRAY),
        4 => imgproc::cvt_color_def(src, out, imgproc::COLOR_BGRA2GRAY),
        n => Err(opencv::Error::new(
            core::StsBadArg,
            format!("{n}-channel frame"),
        )),
    }
}

/// How to read a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FileOptions {
    /// Decode MJPG packets straight to grey with libjpeg (default). Off: OpenCV's decode.
    pub fast_mjpeg: bool,
}

impl Default for FileOptions {
    fn default() -> Self {
        FileOptions { fast_mjpeg: true }
    }
}

/// A video file.
pub struct FileSource {
    cap: VideoCapture,
    info: SourceInfo,
    raw_jpeg: bool,
    stats: SourceStats,
    packets: u64,
    last_t_us: Option<i64>,
    pending: Option<Frame>,
    buf: Mat,
}

impl FileSource {
    /// Open `path`. Fails with one clear message when the file is missing, not a video, or
    /// has no decodable frame.
    pub fn open(path: &Path, opts: FileOptions) -> Result<FileSource, SourceError> {
        let name = path.display().to_string();
        let fail = |msg: String| SourceError::Open {
            source_name: name.clone(),
            msg,
        };
        match std::fs::metadata(path) {
            Err(e) => return Err(fail(format!("cannot open: {e}"))),
            Ok(m) if m.is_dir() => return Err(fail("is a directory, not a video file".into())),
            Ok(m) if m.len() == 0 => return Err(fail("empty file (0 bytes), not a video".into())),
            Ok(_) => {}
        }
        let cv = |e: opencv::Error| fail(format!("OpenCV: {e}"));
        let mut cap = VideoCapture::from_file(path.to_string_lossy().as_ref(), videoio::CAP_FFMPEG)
            .map_err(cv)?;
        if !cap.is_opened().map_err(cv)? {
            return Err(fail(
                "not a video FFmpeg can read (unknown or damaged container)".into(),
            ));
        }
        let fourcc = cap.get(videoio::CAP_PROP_FOURCC).map_err(cv)? as u32;
        let fourcc = String::from_utf8_lossy(&fourcc.to_le_bytes()).to_string();
        let fps = cap.get(videoio::CAP_PROP_FPS).map_err(cv)?;
        let count = cap.get(videoio::CAP_PROP_FRAME_COUNT).map_err(cv)?;
        let raw_jpeg = opts.fast_mjpeg
            && fourcc.eq_ignore_ascii_case("MJPG")
            && cap.set(videoio::CAP_PROP_FORMAT, -1.0).map_err(cv)?;
        let mut src = FileSource {
            cap,
            info: SourceInfo {
                name: name.clone(),
                width: 0,
                height: 0,
                fps: (fps.is_finite() && fps > 0.0).then_some(fps),
                frame_count: (count.is_finite() && count > 0.0).then_some(count as u64),
                live: false,
            },
            raw_jpeg,
            stats: SourceStats::default(),
            packets: 0,
            last_t_us: None,
            pending: None,
            buf: Mat::default(),
        };
        match src.read_next()? {
            Some(f) => {
                src.info.width = f.width();
                src.info.height = f.height();
                src.pending = Some(f);
                Ok(src)
            }
            None if src.stats.corrupt > 0 => Err(fail(format!(
                "no decodable frame ({} damaged)",
                src.stats.corrupt
            ))),
            None => Err(fail("the video has no frames".into())),
        }
    }

    /// Whether MJPG packets are decoded straight to grey.
    pub fn fast_path(&self) -> bool {
        self.raw_jpeg
    }

    fn frame_time_us(&mut self) -> i64 {
        let pos_ms = self.cap.get(videoio::CAP_PROP_POS_MSEC).unwrap_or(f64::NAN);
        let by_index = self
            .info
            .fps
            .map(|f| ((self.packets - 1) as f64 * 1e6 / f).round() as i64);
        let t = if pos_ms.is_finite() && pos_ms >= 0.0 && (self.packets == 1 || pos_ms > 0.0) {
            (pos_ms * 1000.0).round() as i64
        } else {
            by_index.unwrap_or(0)
        };
        // Never go backwards (broken timestamps): fall back on the frame index.
        match self.last_t_us {
            Some(last) if t <= last => by_index.filter(|&b| b > last).unwrap_or(last + 1),
            _ => t,
        }
    }

    fn read_next(&mut self) -> Result<Option<Frame>, SourceError> {
        let name = self.info.name.clone();
        let mut corrupt_run = 0;
        loop {
            let index = self.packets;
            let ok = self
                .cap
                .read(&mut self.buf)
                .map_err(|e| SourceError::Read {
                    source_name: name.clone(),
                    index,
                    msg: e.to_string(),
                })?;
            if !ok {
                return Ok(None);
            }
            self.packets += 1;
            // A fresh image per frame: it moves into the Frame without a copy (and
            // imdecode into a reused Mat would leave the previous picture there on failure).
            let mut gray = Mat::default();
            let decoded = if self.raw_jpeg {
                match imgcodecs::imdecode(&self.buf, imgcodecs::IMREAD_GRAYSCALE) {
                    Ok(m) => {
                        gray = m;
                        !gray.empty()
                    }
                    Err(_) => false,
                }
            } else {
                to_gray(&self.buf, &mut gray).is_ok() && !gray.empty()
            };
            let t_us = self.frame_time_us();
            if let (Some(fps), Some(last)) = (self.info.fps, self.last_t_us) {
                // FFmpeg's own decode silently skips packets it cannot decode: count the gap.
                let gap = ((t_us - last) as f64 * fps / 1e6).round() as i64 - 1;
                if !self.raw_jpeg && gap > 0 {
                    self.stats.corrupt += gap as u64;
                }
            }
            if !decoded {
                self.stats.corrupt += 1;
                corrupt_run += 1;
                tracing::warn!("{name}: frame {index} could not be decoded, skipped");
                if corrupt_run > MAX_CONSECUTIVE_CORRUPT {
                    return Err(SourceError::Read {
                        source_name: name,
                        index,
                        msg: format!("{corrupt_run} frames in a row could not be decoded"),
                    });
                }
                continue;
            }
            self.last_t_us = Some(t_us);
            let (w, h) = (gray.cols() as u32, gray.rows() as u32);
            if self.info.width != 0 && (w, h) != (self.info.width, self.info.height) {
                return Err(SourceError::SizeChanged {
                    source_name: name,
                    index,
                    w: self.info.width,
                    h: self.info.height,
                    got_w: w,
                    got_h: h,
                });
            }
            return Frame::new(t_us, index, gray)
                .map(Some)
                .map_err(|msg| SourceError::Read {
                    source_name: name,
                    index,
                    msg,
                });
        }
    }
}

impl FrameSource for FileSource {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let f = match self.pending.take() {
            Some(f) => Some(f),
            None => self.read_next()?,
        };
        if f.is_some() {
            self.stats.delivered += 1;
        }
        Ok(f)
    }

    fn stats(&self) -> SourceStats {
        self.stats
    }
}

/// Open what `spec` names: a file, or a live device with reconnect on `clock`.
pub fn open_source(
    spec: &SourceSpec,
    clock: Arc<dyn Clock>,
    live: LiveOptions,
) -> Result<Box<dyn FrameSource>, SourceError> {
    match spec {
        SourceSpec::File(p) => Ok(Box::new(FileSource::open(p, FileOptions::default())?)),
        _ => Ok(Box::new(LiveSource::open(
            OpenCvDevice::new(spec.clone(), 5000),
            clock,
            live,
        )?)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{TestFlight, TestFlightSpec};
    use opencv::core::CV_8UC1;
    use std::path::PathBuf;

    fn small_flight() -> TestFlight {
        TestFlight::generate(&TestFlightSpec {
            width: 320,
            height: 240,
            focal_px: 700.0,
            duration_s: 1.2,
            bird: false,
            ..Default::default()
        })
    }

    fn write_video(dir: &Path) -> PathBuf {
        let p = dir.join("f.avi");
        crate::sim::video::write_mjpg(&small_flight(), &p, None).unwrap();
        p
    }

    fn read_all(src: &mut dyn FrameSource) -> Vec<Frame> {
        let mut v = Vec::new();
        while let Some(f) = src.next_frame().unwrap() {
            v.push(f);
        }
        v
    }

    #[test]
    fn mjpg_fast_path_matches_opencv_decode_and_keeps_file_time() {
        let dir = tempfile::tempdir().unwrap();
        let p = write_video(dir.path());
        let mut fast = FileSource::open(&p, FileOptions::default()).unwrap();
        assert!(fast.fast_path());
        assert_eq!((fast.info().width, fast.info().height), (320, 240));
        assert_eq!(fast.info().fps, Some(25.0));
        let a = read_all(&mut fast);
        let mut slow = FileSource::open(&p, FileOptions { fast_mjpeg: false }).unwrap();
        assert!(!slow.fast_path());
        let b = read_all(&mut slow);
        assert_eq!(a.len(), 30);
        assert_eq!(b.len(), 30);
        for (k, (x, y)) in a.iter().zip(&b).enumerate() {
            assert_eq!(x.index, k as u64);
            assert_eq!(x.t_us, k as i64 * 40_000, "frame {k}");
            assert_eq!(y.t_us, x.t_us);
            // Luma-only decode vs decode + BGR + grey: the same picture up to rounding.
            let diff: u64 = x
                .pixels()
                .iter()
                .zip(y.pixels())
                .map(|(p, q)| p.abs_diff(*q) as u64)
                .sum();
            assert!(
                diff as f64 / x.pixels().len() as f64 <= 1.5,
                "frame {k}: mean diff {}",
                diff as f64 / 76800.0
            );
        }
        assert_eq!(fast.stats().corrupt, 0);
        assert_eq!(fast.stats().delivered, 30);
    }

    #[test]
    fn h264_and_mp4v_files_read_through_opencv_decode() {
        use opencv::core::Size;
        use opencv::videoio::{VideoWriter, CAP_FFMPEG};
        let dir = tempfile::tempdir().unwrap();
        let fl = small_flight();
        let mut r = fl.renderer();
        let mut buf = vec![0u8; 320 * 240];
        let mut any = false;
        for (name, cc) in [
            ("h264.mp4", ['a', 'v', 'c', '1']),
            ("mp4v.mp4", ['m', 'p', '4', 'v']),
        ] {
            let p = dir.path().join(name);
            let fourcc = VideoWriter::fourcc(cc[0], cc[1], cc[2], cc[3]).unwrap();
            let Ok(mut w) = VideoWriter::new_with_backend(
                p.to_str().unwrap(),
                CAP_FFMPEG,
                fourcc,
                25.0,
                Size::new(320, 240),
                false,
            ) else {
                continue;
            };
            if !w.is_opened().unwrap() {
                // This FFmpeg build has no such encoder; the other one still runs.
                continue;
            }
            for k in 0..20 {
                fl.render_frame(&mut r, k, &mut buf);
                let m = Mat::new_rows_cols_with_data(240, 320, &buf).unwrap();
                w.write(&m).unwrap();
            }
            w.release().unwrap();
            let mut src = FileSource::open(&p, FileOptions::default()).unwrap();
            assert!(!src.fast_path());
            let frames = read_all(&mut src);
            assert_eq!(frames.len(), 20, "{name}");
            assert_eq!(frames[19].t_us, 19 * 40_000, "{name}");
            assert!(frames.iter().all(|f| f.image.typ() == CV_8UC1));
            any = true;
        }
        assert!(any, "neither H.264 nor MPEG-4 could be written");
    }

    #[test]
    fn corrupt_frame_mid_file_is_skipped_and_counted() {
        let dir = tempfile::tempdir().unwrap();
        let p = write_video(dir.path());
        let mut bytes = std::fs::read(&p).unwrap();
        // Wipe the header of the 10th JPEG (its SOI marker and tables).
        let sois: Vec<usize> = bytes
            .windows(3)
            .enumerate()
            .filter(|(_, w)| w == &[0xff, 0xd8, 0xff])
            .map(|(i, _)| i)
            .collect();
        assert!(sois.len() >= 30);
        for b in &mut bytes[sois[10]..sois[10] + 200] {
            *b = 0;
        }
        std::fs::write(&p, &bytes).unwrap();
        let mut src = FileSource::open(&p, FileOptions::default()).unwrap();
        let frames = read_all(&mut src);
        assert_eq!(frames.len(), 29);
        assert_eq!(src.stats().corrupt, 1);
        assert!(frames.iter().all(|f| f.index != 10));
        assert!(frames.iter().any(|f| f.index == 11 && f.t_us == 440_000));
    }

    #[test]
    fn bad_files_fail_with_one_line_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("nope.avi");
        let empty = dir.path().join("empty.avi");
        std::fs::write(&empty, b"").unwrap();
        let junk = dir.path().join("junk.avi");
        std::fs::write(&junk, vec![0x42u8; 10_000]).unwrap();
        for p in [&missing, &empty, &junk, &dir.path().to_path_buf()] {
            let e = FileSource::open(p, FileOptions::default()).err().unwrap();
            let msg = e.to_string();
            assert!(msg.starts_with(&p.display().to_string()), "{msg}");
            assert!(!msg.contains('\n'), "{msg}");
            assert_eq!(crate::Error::from(e).exit_code(), 2);
        }
    }

    #[test]
    fn zero_frame_video_is_an_input_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("zero.avi");
        crate::sim::video::write_mjpg(&small_flight(), &p, Some(0)).unwrap();
        let e = FileSource::open(&p, FileOptions::default()).err().unwrap();
        assert!(e.to_string().starts_with(&p.display().to_string()), "{e}");
    }
}
