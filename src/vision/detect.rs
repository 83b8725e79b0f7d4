//! The detector: candidates at processing scale, measurement at full resolution.
//!
//! Per frame: downscale (area averaging by repeated halving), difference against the
//! background reference (or MOG2), per-pixel threshold, ignore mask, dilation to merge a
//! drone's parts, connected components with statistics → candidate boxes; each box, grown
//! and merged with its neighbours, is measured at full resolution ([`super::measure`]). The
//! background then learns the frame except where the tracker holds objects.
//!
//! Pure: frames in, blobs out; no files, clocks or threads.

use std::time::Instant;

use opencv::core::{self, Mat, Point, Ptr, Scalar, Size, BORDER_CONSTANT, CV_32S};
use opencv::imgproc;
use opencv::prelude::*;
use opencv::video::{self, BackgroundSubtractorMOG2};

use super::background::{Background, BackgroundParams};
use super::candidates::{active_regions, downscale, small_size, TILE};
use super::frame::Frame;
use super::mask::{validate_polygon, IgnoreMask};
use super::measure::{measure_roi, MeasureParams, MeasureScratch, RoiMeasurement};
use super::settings::{DetectMethod, Polarity, VisionSettings};
use super::site_background::SiteBackground;
use crate::blobs::{merge_touching, Blob, PixelRect};
use crate::error::{Error, Result};

/// Time spent per phase, seconds, summed over frames.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PhaseTimes {
    /// Area downscale to the processing scale.
    pub downscale: f64,
    /// Difference, threshold, mask, dilation, connected components.
    pub candidates: f64,
    /// Full-resolution measurement.
    pub measure: f64,
    /// Background learning (both scales).
    pub learn: f64,
    /// Frames timed.
    pub frames: u64,
}

/// Per-frame detection counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DetectStats {
    /// Candidate components at processing scale (before the area gates).
    pub candidates: usize,
    /// Regions measured at full resolution.
    pub regions: usize,
    /// Background pixels healed (ghosts), full resolution.
    pub healed: usize,
}

/// Finds moving objects in frames of one size.
pub struct Detector {
    s: VisionSettings,
    width: i32,
    height: i32,
    div: i32,
    ignore: Option<IgnoreMask>,
    background: Option<Background>,
    mog2: Option<Ptr<BackgroundSubtractorMOG2>>,
    small: Mat,
    half: Mat,
    diff: Mat,
    fg: Mat,
    cand: Mat,
    grown: Mat,
    labels: Mat,
    stats: Mat,
    centroids: Mat,
    kernel: Mat,
    scratch: MeasureScratch,
    last: DetectStats,
    times: PhaseTimes,
}

fn cv(e: opencv::Error) -> Error {
    Error::Runtime(format!("opencv: {e}"))
}

impl Detector {
    /// A detector for `width`×`height` frames. Fails (naming the key) when an ignore
    /// polygon does not fit these frames.
    pub fn new(settings: &VisionSettings, width: u32, height: u32) -> Result<Detector> {
        let div = settings.scale_div().max(1);
        for (i, p) in settings.ignore.iter().enumerate() {
            validate_polygon(p, width, height).map_err(|m| Error::Config {
                path: "settings".into(),
                key: format!("vision.ignore[{i}]"),
                msg: m,
            })?;
        }
        let (sw, sh) = small_size(width as i32, height as i32, div);
        let ignore = IgnoreMask::build(&settings.ignore, width, height, div).map_err(cv)?;
        let ignore = match ignore {
            Some(mut m) => {
                // Use the exact processing size (repeated halving rounds down).
                let mut small = Mat::default();
                imgproc::resize(
                    &m.small,
                    &mut small,
                    Size::new(sw, sh),
                    0.0,
                    0.0,
                    imgproc::INTER_NEAREST,
                )
                .map_err(cv)?;
                m.small = small;
                Some(m)
            }
            None => None,
        };
        let mog2 = match settings.method {
            DetectMethod::Mog2 => Some(
                video::create_background_subtractor_mog2(
                    settings.mog2_history as i32,
                    settings.mog2_var_threshold,
                    false,
                )
                .map_err(cv)?,
            ),
            DetectMethod::Absdiff => None,
        };
        let kernel = imgproc::get_structuring_element(
            imgproc::MORPH_RECT,
            Size::new(3, 3),
            Point::new(-1, -1),
        )
        .map_err(cv)?;
        Ok(Detector {
            s: settings.clone(),
            width: width as i32,
            height: height as i32,
            div,
            ignore,
            background: None,
            mog2,
            small: Mat::default(),
            half: Mat::default(),
            diff: Mat::default(),
            fg: Mat::default(),
            cand: Mat::default(),
            grown: Mat::default(),
            labels: Mat::default(),
            stats: Mat::default(),
            centroids: Mat::default(),
            kernel,
            scratch: MeasureScratch::default(),
            last: DetectStats::default(),
            times: PhaseTimes::default(),
        })
    }

    /// Counters of the last frame.
    pub fn last_stats(&self) -> DetectStats {
        self.last
    }

    /// Time per phase so far.
    pub fn phase_times(&self) -> PhaseTimes {
        self.times
    }

    /// The full-resolution background reference (after at least one frame).
    pub fn background(&self) -> Option<&Mat> {
        self.background.as_ref().map(|b| b.full())
    }

    /// Refill the background reference under `r` (a still drone taken into it at start-up),
    /// from the `site` background or the surroundings: `None` before the reference exists,
    /// `Some(false)` where it cannot be done soundly (see [`Background::reseed`]).
    pub fn reseed(&mut self, r: PixelRect, site: Option<&SiteBackground>) -> Result<Option<bool>> {
        match self.background.as_mut() {
            Some(bg) => bg.reseed(r, site).map_err(cv),
            None => Ok(None),
        }
    }

    /// Detect moving objects in `frame`. `protect` are full-resolution regions held by
    /// tracks: the background does not learn them (so a hovering drone is not absorbed).
    pub fn detect(&mut self, frame: &Frame, protect: &[PixelRect]) -> Result<Vec<Blob>> {
        self.detect_vouched(frame, protect, &[])
    }

    /// [`Self::detect`], with `vouched` the regions where the drone is known to be from
    /// outside the frame (the tracker's regions the bridge's prior agrees with,
    /// `Tracker::vouched_regions`): ghosts there are not healed.
    pub fn detect_vouched(
        &mut self,
        frame: &Frame,
        protect: &[PixelRect],
        vouched: &[PixelRect],
    ) -> Result<Vec<Blob>> {
        if frame.image.cols() != self.width || frame.image.rows() != self.height {
            return Err(Error::Runtime(format!(
                "frame {} is {}x{}, the detector was built for {}x{}",
                frame.index,
                frame.image.cols(),
                frame.image.rows(),
                self.width,
                self.height
            )));
        }
        self.detect_inner(&frame.image, protect, vouched)
            .map_err(cv)
    }

    fn detect_inner(
        &mut self,
        full: &Mat,
        protect: &[PixelRect],
        vouched: &[PixelRect],
    ) -> opencv::Result<Vec<Blob>> {
        let t0 = Instant::now();
        downscale(full, self.div, &mut self.half, &mut self.small)?;
        let t1 = Instant::now();
        if self.background.is_none() {
            self.start_background(full)?;
            self.last = DetectStats::default();
            return Ok(Vec::new());
        }
        self.candidate_mask()?;
        let (rects, total) = self.candidate_regions()?;
        let t2 = Instant::now();
        let RoiMeasurement { blobs, mut heal } = self.measure_regions(full, &rects)?;
        let t3 = Instant::now();
        self.learn(full, &mut heal, protect, vouched)?;
        let t4 = Instant::now();
        self.times.downscale += (t1 - t0).as_secs_f64();
        self.times.candidates += (t2 - t1).as_secs_f64();
        self.times.measure += (t3 - t2).as_secs_f64();
        self.times.learn += (t4 - t3).as_secs_f64();
        self.times.frames += 1;
        self.last = DetectStats {
            candidates: total,
            regions: rects.len(),
            healed: heal.len(),
        };
        Ok(blobs)
    }

    /// The first frame: the background reference starts from it.
    fn start_background(&mut self, full: &Mat) -> opencv::Result<()> {
        let p = BackgroundParams {
            learning_rate: self.s.learning_rate,
            bootstrap_frames: self.s.bootstrap_frames,
            full_res_update_every: self.s.full_res_update_every,
            deviation_rate: self.s.deviation_rate,
            threshold_min: self.s.threshold_min,
            threshold_k: self.s.threshold_k,
        };
        self.background = Some(Background::new(p, self.div, full, &self.small)?);
        if let Some(m) = self.mog2.as_mut() {
            video::BackgroundSubtractorMOG2Trait::apply(m, &self.small, &mut self.fg, 1.0)?;
        }
        Ok(())
    }

    /// Foreground of either sign against the background (`fg`, what the background learns
    /// around) and the candidates (`cand`, restricted to one sign or MOG2's), processing scale.
    fn candidate_mask(&mut self) -> opencv::Result<()> {
        let Some(bg) = self.background.as_mut() else {
            return Ok(());
        };
        bg.follow_exposure_step(&self.small)?;
        // The background learns around foreground of either sign; candidates may be
        // restricted to one sign.
        core::absdiff(&self.small, bg.small(), &mut self.diff)?;
        core::compare(&self.diff, bg.threshold(), &mut self.fg, core::CMP_GT)?;
        match self.mog2.as_mut() {
            Some(m) => {
                let lr = if bg.frames_learned() < self.s.bootstrap_frames as u64 {
                    -1.0
                } else {
                    self.s.learning_rate
                };
                video::BackgroundSubtractorMOG2Trait::apply(m, &self.small, &mut self.cand, lr)?;
            }
            None => match self.s.polarity {
                Polarity::Any => self.fg.copy_to(&mut self.cand)?,
                Polarity::Dark | Polarity::Bright => {
                    let (a, b) = if self.s.polarity == Polarity::Dark {
                        (bg.small(), &self.small)
                    } else {
                        (&self.small, bg.small())
                    };
                    let mut signed = Mat::default();
                    core::subtract(a, b, &mut signed, &core::no_array(), -1)?;
                    core::compare(&signed, bg.threshold(), &mut self.cand, core::CMP_GT)?;
                }
            },
        }
        if let Some(ig) = &self.ignore {
            let mut masked = Mat::default();
            core::bitwise_and(&self.cand, &ig.small, &mut masked, &core::no_array())?;
            self.cand = masked;
        }
        Ok(())
    }

    /// The largest candidates' regions at full resolution (grown by the merge distance and
    /// merged where they touch), and how many candidates there were.
    fn candidate_regions(&mut self) -> opencv::Result<(Vec<PixelRect>, usize)> {
        // Connected components only where there is foreground: OpenCV 4.6 needs ~1 ms for
        // components with statistics on a whole 360x270 image, ~20 µs on a few tiles.
        let (cw, ch) = (self.cand.cols() as usize, self.cand.rows() as usize);
        let groups = active_regions(self.cand.data_bytes()?, cw, ch, TILE);
        let mut cands: Vec<(i32, PixelRect)> = Vec::new();
        for g in groups {
            let roi = Mat::roi(&self.cand, core::Rect::new(g.x, g.y, g.w, g.h))?;
            imgproc::dilate(
                &roi,
                &mut self.grown,
                &self.kernel,
                Point::new(-1, -1),
                1,
                BORDER_CONSTANT,
                Scalar::all(0.0),
            )?;
            let n = imgproc::connected_components_with_stats_with_algorithm(
                &self.grown,
                &mut self.labels,
                &mut self.stats,
                &mut self.centroids,
                8,
                CV_32S,
                imgproc::CCL_GRANA,
            )?;
            for l in 1..n {
                let st = |k| self.stats.at_2d::<i32>(l, k).copied();
                let r = PixelRect {
                    x: g.x + st(imgproc::CC_STAT_LEFT)?,
                    y: g.y + st(imgproc::CC_STAT_TOP)?,
                    w: st(imgproc::CC_STAT_WIDTH)?,
                    h: st(imgproc::CC_STAT_HEIGHT)?,
                };
                cands.push((st(imgproc::CC_STAT_AREA)?, r));
            }
        }
        cands.sort_unstable_by_key(|c| std::cmp::Reverse(c.0));
        let total = cands.len();
        cands.truncate(self.s.max_candidates);
        // To full resolution, grown by two processing pixels and the merge distance.
        let pad = 2 * self.div + self.s.merge_px as i32 + 3;
        let rects: Vec<PixelRect> = cands
            .iter()
            .map(|(_, r)| {
                PixelRect {
                    x: r.x * self.div,
                    y: r.y * self.div,
                    w: r.w * self.div,
                    h: r.h * self.div,
                }
                .grown_clipped(pad, self.width, self.height)
            })
            .collect();
        Ok((merge_touching(rects), total))
    }

    /// Measure the objects in `rects` at full resolution: the blobs within the area limits,
    /// and the ghost pixels to heal.
    fn measure_regions(
        &mut self,
        full: &Mat,
        rects: &[PixelRect],
    ) -> opencv::Result<RoiMeasurement> {
        let Some(bg) = self.background.as_ref() else {
            return Ok(RoiMeasurement::default());
        };
        let params = MeasureParams {
            threshold_min: self.s.refine_threshold_min,
            threshold_k: self.s.refine_threshold_k,
            noise_sigma: bg.noise_sigma(),
            merge_px: self.s.merge_px,
            polarity: self.s.polarity,
        };
        let mut blobs = Vec::new();
        let mut heal = Vec::new();
        for r in rects {
            let m = measure_roi(
                full,
                bg.full(),
                *r,
                &params,
                self.ignore.as_ref(),
                &mut self.scratch,
            )?;
            blobs.extend(
                m.blobs
                    .into_iter()
                    .filter(|b| b.area >= self.s.min_area && b.area <= self.s.max_area),
            );
            heal.extend(m.heal);
        }
        Ok(RoiMeasurement { blobs, heal })
    }

    /// Heal the ghost pixels in `heal` outside the `vouched` regions (the others are dropped
    /// from `heal`), then let the background learn this frame outside `protect`.
    fn learn(
        &mut self,
        full: &Mat,
        heal: &mut Vec<(i32, i32)>,
        protect: &[PixelRect],
        vouched: &[PixelRect],
    ) -> opencv::Result<()> {
        let Some(bg) = self.background.as_mut() else {
            return Ok(());
        };
        // Where the drone is known to be, a ghost is not healed: a dark drone in front of
        // dark trees looks like its surroundings in the frame, as a ghost does, and healed
        // it would enter the reference frame by frame, vanish from the detections, and
        // leave a bright trail where it had been. Only where the bridge's prior vouches for
        // the place: a primary on a true ghost (a drone that sat in the first frames, then
        // took off) held its own ghost unhealed for a whole collection flight. (Healing
        // only ghosts whose centre lies outside the regions, instead of no pixel inside
        // them, lost the dark drone again on the tuning scenes; reporting such "ghosts" as
        // objects let a primary stall on a tree-line blob.)
        heal.retain(|&(x, y)| !vouched.iter().any(|r| r.contains(x, y)));
        bg.heal(heal, full, &self.small)?;
        // With a fixed polarity, differences of the other sign are not objects (they are
        // ghosts or lighting): the background learns them at the full rate.
        let fg_learn = match (self.s.polarity, &self.mog2) {
            (Polarity::Any, _) | (_, Some(_)) => &self.fg,
            _ => &self.cand,
        };
        bg.learn(&self.small, full, &self.diff, fg_learn, protect)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    const W: u32 = 320;
    const H: u32 = 240;

    fn composite(
        k: u64,
        disc: (f64, f64, f64),
        drone: f32,
        cover: f32,
        background: impl Fn(i32, i32) -> f32,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> (Frame, f64) {
        crate::vision::test_frames::disc_frame(k, (W, H), disc, (drone, cover), background, rng)
    }

    /// A dark disc of radius `r` at (u, v) over a bright gradient, with noise.
    fn frame(k: u64, u: f64, v: f64, r: f64, rng: &mut rand_chacha::ChaCha8Rng) -> (Frame, f64) {
        let sky = |_x: i32, y: i32| 170.0 + 20.0 * y as f32 / H as f32;
        composite(k, (u, v, r), 50.0, 1.0, sky, rng)
    }

    fn run(
        settings: &VisionSettings,
        steps: u64,
        path: impl Fn(u64) -> (f64, f64),
    ) -> Vec<(Vec<Blob>, (f64, f64), f64)> {
        let mut det = Detector::new(settings, W, H).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        (0..steps)
            .map(|k| {
                let (u, v) = path(k);
                let (f, area) = frame(k, u, v, 5.0, &mut rng);
                (det.detect(&f, &[]).unwrap(), (u, v), area)
            })
            .collect()
    }

    #[test]
    fn moving_blob_is_measured_where_it_is_now() {
        // 3 px per frame: a two-frame difference would put the centroid 1.5 px behind.
        let path = |k: u64| (40.0 + 3.0 * k as f64, 120.3 + 0.5 * k as f64);
        let out = run(&VisionSettings::default(), 60, path);
        let mut worst = 0.0f64;
        let mut worst_area = 0.0f64;
        for (blobs, (u, v), area) in out.iter().skip(30) {
            assert_eq!(blobs.len(), 1, "{blobs:?}");
            let b = blobs[0];
            worst = worst.max(((b.u - u).powi(2) + (b.v - v).powi(2)).sqrt());
            worst_area = worst_area.max((b.area / area - 1.0).abs());
            assert_eq!(b.polarity, -1);
        }
        assert!(worst < 0.2, "centroid error {worst} px");
        assert!(worst_area < 0.06, "area error {worst_area}");
    }

    #[test]
    fn a_two_frame_difference_would_be_biased() {
        // The reference the test above guards against: the union blob of two frames.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (a, _) = frame(0, 100.0, 100.0, 5.0, &mut rng);
        let (b, _) = frame(1, 103.0, 100.0, 5.0, &mut rng);
        let (fa, fb) = (a.pixels(), b.pixels());
        let (mut s, mut su) = (0.0, 0.0);
        for y in 0..H as usize {
            for x in 0..W as usize {
                let d = (fa[y * W as usize + x] as f64 - fb[y * W as usize + x] as f64).abs();
                if d > 20.0 {
                    s += 1.0;
                    su += x as f64 + 0.5;
                }
            }
        }
        assert!(
            (su / s - 103.0).abs() > 1.0,
            "two-frame centroid {}",
            su / s
        );
    }

    #[test]
    fn processing_scales_agree_at_full_resolution() {
        let path = |k: u64| (60.0 + 2.0 * k as f64, 80.0 + 1.0 * k as f64);
        let full = run(
            &VisionSettings {
                processing_scale: 1.0,
                ..Default::default()
            },
            40,
            path,
        );
        let quarter = run(&VisionSettings::default(), 40, path);
        for k in 30..40 {
            let (a, b) = (full[k].0[0], quarter[k].0[0]);
            assert!(
                (a.u - b.u).abs() < 0.02 && (a.v - b.v).abs() < 0.02,
                "frame {k}: {a:?} {b:?}"
            );
            assert!(
                (a.area / b.area - 1.0).abs() < 0.01,
                "frame {k}: {a:?} {b:?}"
            );
        }
    }

    #[test]
    fn ignore_polygon_hides_motion_inside_it() {
        let s = VisionSettings {
            ignore: vec![vec![[0.0, 0.0], [160.0, 0.0], [160.0, 240.0], [0.0, 240.0]]],
            ..Default::default()
        };
        let path = |k: u64| (20.0 + 3.0 * k as f64, 120.0);
        let out = run(&s, 70, path);
        for (blobs, (u, _), _) in out.iter().skip(30) {
            if *u < 150.0 {
                assert!(blobs.is_empty(), "at u = {u}: {blobs:?}");
            } else if *u > 170.0 {
                assert_eq!(blobs.len(), 1, "at u = {u}");
            }
        }
    }

    #[test]
    fn mog2_finds_the_same_object() {
        let s = VisionSettings {
            method: DetectMethod::Mog2,
            ..Default::default()
        };
        let path = |k: u64| (40.0 + 3.0 * k as f64, 100.0);
        let out = run(&s, 60, path);
        let (blobs, (u, v), _) = &out[50];
        assert_eq!(blobs.len(), 1, "{blobs:?}");
        assert!((blobs[0].u - u).abs() < 0.3 && (blobs[0].v - v).abs() < 0.3);
    }

    #[test]
    fn wrong_polarity_and_area_gates_drop_blobs() {
        let path = |k: u64| (40.0 + 3.0 * k as f64, 100.0);
        let bright = run(
            &VisionSettings {
                polarity: Polarity::Bright,
                ..Default::default()
            },
            40,
            path,
        );
        assert!(bright[35].0.is_empty(), "{:?}", bright[35].0);
        let small = run(
            &VisionSettings {
                max_area: 50.0,
                ..Default::default()
            },
            40,
            path,
        );
        assert!(small[35].0.is_empty());
    }

    /// Frame `k` of a dark tree line (grey 45) with a lighter gap (grey 120, 24 px square)
    /// at the image centre, and from frame `arrive` on a still dark drone (grey 40, radius 6)
    /// in the gap.
    fn tree_gap_frame(k: u64, arrive: u64, rng: &mut rand_chacha::ChaCha8Rng) -> Frame {
        let (cu, cv) = (W as f64 / 2.0, H as f64 / 2.0);
        let trees = |x: i32, y: i32| {
            let gap = (x as f64 + 0.5 - cu).abs() < 12.0 && (y as f64 + 0.5 - cv).abs() < 12.0;
            if gap {
                120.0
            } else {
                45.0
            }
        };
        let cover = if k >= arrive { 1.0 } else { 0.0 };
        composite(k, (cu, cv, 6.0), 40.0, cover, trees, rng).0
    }

    #[test]
    fn a_dark_drone_the_bridge_vouches_for_is_not_healed_into_the_background() {
        // The drone differs from the reference only where it covers the gap, and looks like
        // the trees around it in the frame: the ghost rule takes it for a ghost. Healed, it
        // would enter the reference (and leave a bright trail when it moves on); where the
        // bridge vouches for the drone it is never healed.
        let (cu, cv) = (W as usize / 2, H as usize / 2);
        let reference_under_the_drone = |held: bool| {
            let mut det = Detector::new(&VisionSettings::default(), W, H).unwrap();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
            let protect = [PixelRect {
                x: cu as i32 - 20,
                y: cv as i32 - 20,
                w: 40,
                h: 40,
            }];
            for k in 0..70 {
                let f = tree_gap_frame(k, 40, &mut rng);
                let vouched: &[PixelRect] = if held { &protect } else { &[] };
                det.detect_vouched(&f, &protect, vouched).unwrap();
            }
            let bg = det.background().unwrap();
            bg.data_bytes().unwrap()[cv * W as usize + cu]
        };
        let held = reference_under_the_drone(true);
        assert!((110..=130).contains(&held), "reference {held}");
        // Counter-check: held by a track alone, the same drone is healed into the reference.
        let healed = reference_under_the_drone(false);
        assert!(healed < 60, "reference {healed}");
    }

    #[test]
    fn polygon_outside_the_frames_is_a_config_error() {
        let s = VisionSettings {
            ignore: vec![vec![[0.0, 0.0], [500.0, 0.0], [0.0, 100.0]]],
            ..Default::default()
        };
        let e = Detector::new(&s, W, H).err().unwrap();
        assert!(e.to_string().contains("vision.ignore[0]"), "{e}");
        assert_eq!(e.exit_code(), 2);
    }
}
