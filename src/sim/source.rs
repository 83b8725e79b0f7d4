//! A [`FrameSource`] that renders a test flight on demand (the synthetic source for tests
//! and, later, the simulator's camera).

use opencv::core::{Mat, Scalar, CV_8UC1};
use opencv::prelude::*;

use super::render::{RenderTruth, Renderer};
use super::scene::TestFlight;
use crate::vision::frame::Frame;
use crate::vision::source::{FrameSource, SourceError, SourceInfo, SourceStats};

/// Renders frame after frame of a [`TestFlight`]; the truth of the last frame is kept.
pub struct SimSource {
    flight: TestFlight,
    renderer: Renderer,
    info: SourceInfo,
    next: u64,
    end: u64,
    stats: SourceStats,
    last_truth: Option<RenderTruth>,
}

impl SimSource {
    /// A source over the whole flight.
    pub fn new(flight: TestFlight) -> Self {
        let renderer = flight.renderer();
        let info = SourceInfo {
            name: format!("sim:seed={}", flight.spec.seed),
            width: flight.spec.width,
            height: flight.spec.height,
            fps: Some(flight.plan.fps),
            frame_count: Some(flight.plan.frames()),
            live: false,
        };
        let end = flight.plan.frames();
        SimSource {
            flight,
            renderer,
            info,
            next: 0,
            end,
            stats: SourceStats::default(),
            last_truth: None,
        }
    }

    /// Truth of the frame returned last.
    pub fn last_truth(&self) -> Option<&RenderTruth> {
        self.last_truth.as_ref()
    }

    /// The flight being rendered.
    pub fn flight(&self) -> &TestFlight {
        &self.flight
    }
}

impl FrameSource for SimSource {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        if self.next >= self.end {
            return Ok(None);
        }
        let k = self.next;
        self.next += 1;
        let err = |e: opencv::Error| SourceError::Read {
            source_name: self.info.name.clone(),
            index: k,
            msg: e.to_string(),
        };
        let mut m = Mat::new_rows_cols_with_default(
            self.info.height as i32,
            self.info.width as i32,
            CV_8UC1,
            Scalar::all(0.0),
        )
        .map_err(err)?;
        let buf = m.data_bytes_mut().map_err(err)?;
        let truth = self.flight.render_frame(&mut self.renderer, k, buf);
        self.last_truth = Some(truth);
        self.stats.delivered += 1;
        let t_us = (self.flight.plan.time_of(k) * 1e6).round() as i64;
        Frame::new(t_us, k, m)
            .map(Some)
            .map_err(|msg| SourceError::Read {
                source_name: self.info.name.clone(),
                index: k,
                msg,
            })
    }

    fn stats(&self) -> SourceStats {
        self.stats
    }
}
