//! A recorded video played on a replayed log's time line: frame `p` µs into the video was
//! captured `offset_us + p` µs after the log's first record; with the log replayed at
//! `speed`, it is due at vehicle µs `(offset_us + p) / speed`. Each frame is held until the
//! clock reaches that instant and stamped with it, as a live camera beside the vehicle would
//! deliver it. Frames from before the log started are skipped.

use std::sync::{Arc, Mutex};

use super::world::FrameTruth;
use crate::clock::SharedClock;
use crate::vision::frame::Frame;
use crate::vision::source::{FrameSource, SourceError, SourceInfo, SourceStats};

/// See the module docs.
pub struct LogTimed<S> {
    inner: S,
    clock: SharedClock,
    /// Monotonic µs of vehicle time 0.
    base_us: i64,
    offset_us: i64,
    speed: f64,
    truth: Arc<Mutex<Vec<FrameTruth>>>,
    skipped: u64,
}

impl<S: FrameSource> LogTimed<S> {
    /// Play `inner` with video time 0 at log µs `offset_us`; every frame delivered is also
    /// appended to `truth` (vehicle seconds; `visible` is unknown in a recording and set).
    pub fn new(
        inner: S,
        clock: SharedClock,
        base_us: i64,
        offset_us: i64,
        speed: f64,
        truth: Arc<Mutex<Vec<FrameTruth>>>,
    ) -> Self {
        LogTimed {
            inner,
            clock,
            base_us,
            offset_us,
            speed: if speed.is_finite() && speed > 0.0 {
                speed
            } else {
                1.0
            },
            truth,
            skipped: 0,
        }
    }

    /// Frames skipped because they were captured before the log's first record.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }
}

impl<S: FrameSource> FrameSource for LogTimed<S> {
    fn info(&self) -> &SourceInfo {
        self.inner.info()
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        loop {
            let Some(mut frame) = self.inner.next_frame()? else {
                return Ok(None);
            };
            let log_us = self.offset_us + frame.t_us;
            if log_us < 0 {
                self.skipped += 1;
                continue;
            }
            let vehicle_us = (log_us as f64 / self.speed).round() as i64;
            let due = self.base_us + vehicle_us;
            self.clock.sleep_until_monotonic_us(due.max(0) as u64);
            frame.t_us = due;
            self.truth.lock().unwrap().push(FrameTruth {
                t_us: due,
                t_s: vehicle_us as f64 * 1e-6,
                visible: true,
                drone_px: None,
                nearest_bird_px: None,
            });
            return Ok(Some(frame));
        }
    }

    fn stats(&self) -> SourceStats {
        self.inner.stats()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::{Clock, ManualClock};
    use opencv::core::{Mat, Scalar, CV_8UC1};

    struct Fixed(Vec<i64>, usize, SourceInfo);
    impl FrameSource for Fixed {
        fn info(&self) -> &SourceInfo {
            &self.2
        }
        fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
            let Some(&t) = self.0.get(self.1) else {
                return Ok(None);
            };
            self.1 += 1;
            let m = Mat::new_rows_cols_with_default(2, 2, CV_8UC1, Scalar::all(0.0)).unwrap();
            Ok(Some(Frame::new(t, self.1 as u64, m).unwrap()))
        }
        fn stats(&self) -> SourceStats {
            SourceStats::default()
        }
    }

    #[test]
    fn frames_land_on_the_log_time_line_and_early_ones_are_skipped() {
        let info = SourceInfo {
            name: "fixed".into(),
            width: 2,
            height: 2,
            fps: Some(25.0),
            frame_count: Some(3),
            live: false,
        };
        let clock = Arc::new(ManualClock::new(5_000_000, 0));
        let shared: SharedClock = clock.clone();
        let truth = Arc::new(Mutex::new(Vec::new()));
        // Video starts 1 s before the log (its first frame is skipped); played at 2×.
        let mut s = LogTimed::new(
            Fixed(vec![0, 1_000_000, 3_000_000], 0, info),
            shared,
            5_000_000,
            -1_000_000,
            2.0,
            truth.clone(),
        );
        let f = s.next_frame().unwrap().unwrap();
        assert_eq!(f.t_us, 5_000_000, "video t 1 s = log t 0 → vehicle t 0");
        let f = s.next_frame().unwrap().unwrap();
        assert_eq!(
            f.t_us, 6_000_000,
            "video t 3 s = log t 2 s at 2× → vehicle t 1 s"
        );
        assert!(clock.monotonic_us() >= 6_000_000);
        assert_eq!(s.skipped(), 1);
        assert_eq!(truth.lock().unwrap()[1].t_s, 1.0);
    }
}
