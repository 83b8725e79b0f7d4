//! Detector + tracker: one frame in, the primary track's observation out.
//!
//! Pure like its parts; the detector is built on the first frame (its size fixes the
//! buffers) and the tracker tells it which region to keep out of the background.

use super::detect::Detector;
use super::frame::Frame;
use super::settings::VisionSettings;
use super::site_background::SiteBackground;
use crate::blobs::Blob;
use crate::error::Result;
use crate::tracking::{ImagePrior, TrackObservation, Tracker, TrackerStats, TrackingSettings};
use std::sync::Arc;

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
    /// The site without the drone, from the collection flight (the model's).
    site: Option<Arc<SiteBackground>>,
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
            site: None,
        }
    }

    /// Refill the reference from `site` (the collection flight's view of the site, same
    /// image size) where a still drone was taken into it.
    pub fn with_site_background(mut self, site: Option<Arc<SiteBackground>>) -> Self {
        self.site = site;
        self
    }

    /// How many times the reference was refilled where the drone was expected.
    pub fn reseeds(&self) -> u64 {
        self.reseeds
    }

    /// A drone that hovered still since the camera started is in the background reference
    /// (the start-up median saw it in every sample) and is never detected. When the bridge
    /// knows sharply where the drone is and no track has been there for a while, the
    /// reference under that place is refilled from its surroundings, so whatever is there
    /// shows again (from the site background where it matches, else interpolated from a
    /// smooth ring).
    fn reseed_if_absent(&mut self, t_us: i64, prior: Option<&ImagePrior>) -> Result<()> {
        let Some(p) = prior.filter(|p| p.sharp()) else {
            self.prior_empty_since = None;
            return Ok(());
        };
        // Only a track that can be the drone holds the place: swaying foliage beside it
        // keeps tracks there whose size the prior does not admit.
        let occupied = self.tracker.tracks().iter().any(|t| {
            let q = t.kf.position();
            p.admits(q.x, q.y, t.area, t.size_px())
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
            let done = match self.detector.as_mut() {
                Some(det) => det.reseed(p.region(), self.site.as_deref())?,
                None => None,
            };
            if done == Some(true) {
                self.reseeds += 1;
                tracing::debug!("background refilled where the drone is expected");
            }
            if done.is_some() {
                self.last_reseed_us = Some(t_us);
            }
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
        let vouched = self.tracker.vouched_regions(prior);
        self.blobs = det.detect_vouched(frame, &protect, &vouched)?;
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
    use crate::vision::Detector;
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

    /// A 480×360 frame of `background` (grey levels at pixel (x, y)) with a dark
    /// quadcopter-sized disc of radius 6 px and grey `drone` at (u, v), seeded noise σ 2.
    fn disc_frame(
        k: u64,
        (u, v): (f64, f64),
        drone: f32,
        background: impl Fn(i32, i32) -> f32,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Frame {
        let disc = (u, v, 6.0);
        crate::vision::test_frames::disc_frame(k, (480, 360), disc, (drone, 1.0), background, rng).0
    }

    /// A sky gradient (× `gain`) with the drone (grey 45) at (u, v).
    fn sky_frame(k: u64, u: f64, v: f64, gain: f32, rng: &mut rand_chacha::ChaCha8Rng) -> Frame {
        let sky = |_x: i32, y: i32| (170.0 + 40.0 * y as f32 / 360.0) * gain;
        disc_frame(k, (u, v), 45.0, sky, rng)
    }

    /// 120 frames of a drone hovering at (240.3, 150.7) from `frame`, through `pipe`, with
    /// (or without) a sharp prior on it: the first frame it is reported in (checked to be
    /// on it), and how many times the reference was refilled.
    fn hover_through(
        mut pipe: VisionPipeline,
        seed: u64,
        with_prior: bool,
        frame: impl Fn(u64, &mut rand_chacha::ChaCha8Rng) -> Frame,
    ) -> (Option<u64>, u64) {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut first = None;
        for k in 0..120u64 {
            let f = frame(k, &mut rng);
            let prior = ImagePrior {
                t_us: f.t_us,
                u: 240.0,
                v: 151.0,
                radius_px: 8.0,
                ln_area: Some(((std::f64::consts::PI * 36.0).ln(), 0.15)),
                span_px: 12.0,
            };
            let o = pipe.process_with(&f, with_prior.then_some(&prior)).unwrap();
            if let (Some(o), None) = (o, first) {
                assert!(
                    (o.u - 240.3).abs() < 1.0 && (o.v - 150.7).abs() < 1.0,
                    "{o:?}"
                );
                first = Some(k);
            }
        }
        (first, pipe.reseeds())
    }

    #[test]
    fn a_drone_hovering_since_start_up_is_found_where_the_prior_says() {
        let run = |with_prior: bool| {
            let pipe =
                VisionPipeline::new(&VisionSettings::default(), &TrackingSettings::default());
            hover_through(pipe, 5, with_prior, |k, rng| {
                sky_frame(k, 240.3, 150.7, 1.0, rng)
            })
        };
        let (first, reseeds) = run(true);
        assert!(reseeds >= 1);
        // Start-up median (18 frames), half a second empty, then 10 hits.
        assert!(first.is_some_and(|k| k < 70), "{first:?}");
        // Counter-check: without the prior the still drone stays in the background.
        assert_eq!(run(false), (None, 0));
    }

    /// A tree line's texture (tens of grey levels from pixel to pixel), grey levels.
    fn foliage(x: i32, y: i32) -> f32 {
        let h = (x as i64 * 7919 + y as i64 * 104_729).rem_euclid(61);
        (80 + h + (x / 5) as i64 % 3 * 25) as f32
    }

    /// Foliage with the drone (grey 20) at (u, v), and with `sway` a bright branch three
    /// times its width swaying beside it.
    fn foliage_frame(
        k: u64,
        u: f64,
        v: f64,
        sway: bool,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Frame {
        use crate::sim::raster::{rasterize, Shape};
        let bx = u + 27.0 + 3.0 * (k as f64 * std::f64::consts::TAU / 25.0).sin();
        let branch = rasterize(
            &[Shape::disc(nalgebra::Vector2::new(bx, v), 9.0)],
            480,
            360,
            8,
        );
        let scene = |x: i32, y: i32| {
            let b = if sway { branch.at(x, y) } else { 0.0 };
            foliage(x, y) * (1.0 - b) + 230.0 * b
        };
        disc_frame(k, (u, v), 20.0, scene, rng)
    }

    #[test]
    fn a_drone_hovering_in_front_of_trees_is_found_from_the_site_background() {
        // The collection flight's view, a little darker than today's.
        let site = |shift: i32| {
            let px = (0..360)
                .flat_map(|y| (0..480).map(move |x| (foliage(x + shift, y) * 0.95).round() as u8))
                .collect();
            Arc::new(SiteBackground::new(480, 360, px).unwrap())
        };
        let run = |site: Option<Arc<SiteBackground>>, sway: bool| {
            let pipe =
                VisionPipeline::new(&VisionSettings::default(), &TrackingSettings::default())
                    .with_site_background(site);
            hover_through(pipe, 6, true, |k, rng| {
                foliage_frame(k, 240.3, 150.7, sway, rng)
            })
        };
        let (first, reseeds) = run(Some(site(0)), false);
        assert_eq!(reseeds, 1);
        assert!(first.is_some_and(|k| k < 70), "{first:?}");
        // A branch swaying beside the drone keeps a track there, but not one of the drone's
        // size: the place still counts as empty, and the drone is found.
        let (first, reseeds) = run(Some(site(0)), true);
        assert!(reseeds >= 1 && first.is_some_and(|k| k < 80), "{first:?}");
        // Counter-checks: the smooth-ring fill refuses foliage, and a site background from
        // a camera that has since moved by 2 px is not used.
        assert_eq!(run(None, false), (None, 0));
        assert_eq!(run(Some(site(2)), false), (None, 0));
    }

    #[test]
    fn the_reference_follows_an_exposure_step_at_once() {
        use opencv::prelude::*;
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        let mut det = Detector::new(&VisionSettings::default(), 480, 360).unwrap();
        for k in 0..40u64 {
            let u = 100.0 + 3.0 * k as f64;
            det.detect(&sky_frame(k, u, 150.0, 1.0, &mut rng), &[])
                .unwrap();
        }
        // The camera re-exposes: −15 % on every pixel.
        let step = det
            .detect(&sky_frame(40, 220.0, 150.0, 0.85, &mut rng), &[])
            .unwrap();
        assert_eq!(step.len(), 1, "{step:?}");
        assert!((step[0].u - 220.0).abs() < 1.0);
        // The reference is at the new exposure already (sky at row 300: (170 + 33.3)·0.85),
        // not 30 grey levels behind it for the seconds a running mean needs.
        let bg = det.background().unwrap();
        let at = *bg.at_2d::<u8>(300, 400).unwrap() as f64;
        assert!((at - 203.3 * 0.85).abs() < 3.0, "{at}");
    }
}
