//! Detector + tracker: one frame in, the primary track's observation out.
//!
//! Pure like its parts; the detector is built on the first frame (its size fixes the
//! buffers) and the tracker tells it which region to keep out of the background.

use super::blobs::Blob;
use super::detect::Detector;
use super::frame::Frame;
use super::settings::VisionSettings;
use crate::error::Result;
use crate::tracking::{ImagePrior, TrackObservation, Tracker, TrackerStats, TrackingSettings};

/// The expected place must stay empty of tracks this long before its reference is refilled,
/// µs (a drone there moves into a track within a few frames).
const RESEED_AFTER_US: i64 = 500_000;
/// At most one refill per this time, µs.
const RESEED_INTERVAL_US: i64 = 3_000_000;

/// The vision front end for one stream of frames.
pub struct VisionPipeline {
    vision: VisionSettings,
    detector: Option<Detector>,
    tracker: Tracker,
    blobs: Vec<Blob>,
    /// Since when the sharp prior's region has had no track, µs.
    prior_empty_since: Option<i64>,
    last_reseed_us: Option<i64>,
    reseeds: u64,
}

impl VisionPipeline {
    /// A pipeline with these settings.
    pub fn new(vision: &VisionSettings, tracking: &TrackingSettings) -> Self {
        VisionPipeline {
            vision: vision.clone(),
            detector: None,
            tracker: Tracker::new(tracking),
            blobs: Vec::new(),
            prior_empty_since: None,
            last_reseed_us: None,
            reseeds: 0,
        }
    }

    /// How many times the reference was refilled where the drone was expected.
    pub fn reseeds(&self) -> u64 {
        self.reseeds
    }

    /// A drone that hovered still since the camera started is in the background reference
    /// (the start-up median saw it in every sample) and is never detected. When the bridge
    /// knows sharply where the drone is and no track has been there for a while, the
    /// reference under that place is refilled from its surroundings, so whatever is there
    /// shows again.
    fn reseed_if_absent(&mut self, t_us: i64, prior: Option<&ImagePrior>) -> Result<()> {
        let Some(p) = prior.filter(|p| p.sharp()) else {
            self.prior_empty_since = None;
            return Ok(());
        };
        let occupied = self.tracker.tracks().iter().any(|t| {
            let q = t.kf.position();
            p.distance(q.x, q.y) * p.radius_px.max(1.0) <= p.radius_px + t.size_px()
        });
        if occupied {
            self.prior_empty_since = None;
            return Ok(());
        }
        let since = *self.prior_empty_since.get_or_insert(t_us);
        let due = self
            .last_reseed_us
            .is_none_or(|l| t_us - l >= RESEED_INTERVAL_US);
        if t_us - since >= RESEED_AFTER_US && due {
            if let Some(det) = self.detector.as_mut() {
                if det.reseed(p.region())? {
                    self.reseeds += 1;
                    tracing::debug!("background refilled where the drone is expected");
                }
            }
            self.last_reseed_us = Some(t_us);
        }
        Ok(())
    }

    /// Detect and track in `frame`; the primary track's measurement when it has one.
    pub fn process(&mut self, frame: &Frame) -> Result<Option<TrackObservation>> {
        self.process_with(frame, None)
    }

    /// Detect and track in `frame`, knowing where the drone should be (`prior`, from the
    /// bridge); the primary track's measurement when it has one.
    pub fn process_with(
        &mut self,
        frame: &Frame,
        prior: Option<&ImagePrior>,
    ) -> Result<Option<TrackObservation>> {
        let det = match self.detector.as_mut() {
            Some(d) => d,
            None => {
                self.detector
                    .insert(Detector::new(&self.vision, frame.width(), frame.height())?)
            }
        };
        let protect = self.tracker.protect_regions(prior);
        self.blobs = det.detect(frame, &protect)?;
        let obs = self
            .tracker
            .update_with(frame.t_us, frame.index, &self.blobs, prior);
        self.reseed_if_absent(frame.t_us, prior)?;
        Ok(obs)
    }

    /// Blobs of the last frame.
    pub fn blobs(&self) -> &[Blob] {
        &self.blobs
    }

    /// The tracker.
    pub fn tracker(&self) -> &Tracker {
        &self.tracker
    }

    /// The detector (after the first frame).
    pub fn detector(&self) -> Option<&Detector> {
        self.detector.as_ref()
    }

    /// Tracker counters.
    pub fn tracker_stats(&self) -> TrackerStats {
        self.tracker.stats()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::score::{Detection, VisionScore};
    use crate::sim::{SensorSpec, SimSource, TestFlight, TestFlightSpec};
    use crate::vision::FrameSource;

    #[test]
    fn synthetic_source_with_jpeg_artefacts_is_tracked_accurately() {
        let flight = TestFlight::generate(&TestFlightSpec {
            seed: 4,
            width: 720,
            height: 540,
            focal_px: 1600.0,
            duration_s: 3.0,
            bird: true,
            sensor: SensorSpec {
                jpeg_quality: Some(80),
                ..Default::default()
            },
            ..Default::default()
        });
        let mut src = SimSource::new(flight);
        assert_eq!(src.info().frame_count, Some(75));
        let mut pipe =
            VisionPipeline::new(&VisionSettings::default(), &TrackingSettings::default());
        let (mut truths, mut dets) = (Vec::new(), Vec::new());
        while let Some(frame) = src.next_frame().unwrap() {
            if let Some(o) = pipe.process(&frame).unwrap() {
                assert_eq!(o.t_us, frame.t_us);
                dets.push(Detection {
                    frame: o.frame,
                    u: o.u,
                    v: o.v,
                    area: o.area,
                });
            }
            truths.push(src.last_truth().unwrap().clone());
        }
        let s = VisionScore::score(&truths, &dets, 25.0, 1.0);
        assert!(s.visible_frames >= 45, "{s:?}");
        assert!(s.coverage >= 0.95 && s.off_drone == 0, "{s:?}");
        assert!(s.centroid_median_px < 0.3 && s.area_median < 0.1, "{s:?}");
        assert_eq!(pipe.tracker_stats().primaries, 1);
    }
}
