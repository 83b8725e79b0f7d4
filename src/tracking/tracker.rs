//! Multi-target tracking on the image plane with one primary (UAV) track.
//!
//! The paper's regularity rules: a detection continues a track only inside a Mahalanobis gate
//! around the track's prediction and only if its area is plausible for the track; when
//! several blobs compete, tracks choose in priority order (primary, then confirmed, then new)
//! and each takes the blob closest to its prediction. Tracks are confirmed after N hits and
//! dropped after M consecutive misses.
//!
//! The primary track is the one whose measurements become positions, so it must be earned:
//! a long, regular history (area that does not flicker like beating wings), the UAV's side of
//! the background, and — when the bridge knows where the drone should be ([`ImagePrior`]) —
//! the drone's expected place and size. With a prior, a track that sits still at the
//! expected place is the drone (a hover), a confirmed primary that stays there keeps it
//! against anything faster or nearer, and one that leaves it for [`PRIOR_MISFIT_FRAMES`]
//! gives way to a track that fits. Without a prior (detection and collection, where no
//! model exists yet) motion decides: a candidate must have moved, and a primary that sat
//! still gives way to one moving now.
//!
//! One frame runs in phases: [`Tracker::predict`], [`Tracker::associate`],
//! [`Tracker::apply`] (hits, misses, probation), [`Tracker::drop_lost`], [`Tracker::spawn`],
//! [`Tracker::choose_primary`], [`Tracker::observation`].

use super::prior::ImagePrior;
use super::settings::TrackingSettings;
use super::track::{centre_inside, Track, POLARITY_SETTLED};
use crate::blobs::{Blob, PixelRect};

pub use super::track::{merge_blobs, HOLD_DECAY};

/// How long the UAV's polarity is remembered after the last primary that showed it, µs.
const POLARITY_MEMORY_US: i64 = 5_000_000;
/// A primary whose last window's motion stayed below this fraction of its size is still.
const STILL_FRACTION: f64 = 0.25;
/// ... or below this many `primary_min_travel_px` (small ghosts jitter by a few pixels).
const STILL_TRAVELS: f64 = 1.0;
/// A candidate that moved this many times farther than the primary over the last motion
/// window takes over (no prior only).
const OUTPACE: f64 = 8.0;
/// A primary measured away from the drone's expected place and size this many frames in a
/// row gives way to a track that fits (two tenths of a second at 25 fps: long enough not to
/// follow one bad segmentation, short enough that a bird gets at most a handful of frames,
/// which the integrity gate refuses anyway).
pub const PRIOR_MISFIT_FRAMES: u32 = 5;
/// A prior is used for the frame it was predicted for, give or take this, µs.
const PRIOR_MAX_SKEW_US: i64 = 100_000;
/// Around a confirmed track's predicted box (grown by this share of its size and pad, px)
/// no rival track starts.
const HELD_BOX_SHARE: f64 = 0.1;
const HELD_BOX_PAD_PX: f64 = 2.0;
/// The background does not learn the primary's box grown by this share and pad (px).
const PROTECT_BOX_SHARE: f64 = 0.25;
const PROTECT_BOX_PAD_PX: f64 = 4.0;

/// The primary track's measurement in one frame: one features-CSV row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackObservation {
    /// Capture time, µs.
    pub t_us: i64,
    /// Frame index.
    pub frame: u64,
    /// Blob centroid, pixels.
    pub u: f64,
    pub v: f64,
    /// Blob silhouette area for ranging, pixels² (`Blob::silhouette`).
    pub area: f64,
    /// Blob bounding box, pixels.
    pub w: i32,
    pub h: i32,
    /// Share of the blob's surroundings where the background hides the drone
    /// (`Blob::unseen_share`), 0–1.
    pub unseen_share: f64,
    /// Track id.
    pub track: u64,
}

/// Counters over a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TrackerStats {
    /// Tracks started (tentative included).
    pub started: u64,
    /// Tracks confirmed.
    pub confirmed: u64,
    /// Times a (new) primary track was chosen.
    pub primaries: u64,
}

/// The tracker.
#[derive(Debug, Clone)]
pub struct Tracker {
    s: TrackingSettings,
    tracks: Vec<Track>,
    next_id: u64,
    primary: Option<u64>,
    /// Sign of the UAV's polarity (−1 darker, +1 brighter than the background) and when a
    /// primary last showed it, µs.
    uav_polarity: Option<(i32, i64)>,
    /// Consecutive frames the primary was measured away from the prior.
    prior_misfits: u32,
    stats: TrackerStats,
}

impl Tracker {
    /// A tracker with `settings`.
    pub fn new(settings: &TrackingSettings) -> Self {
        Tracker {
            s: settings.clone(),
            tracks: Vec::new(),
            next_id: 1,
            primary: None,
            uav_polarity: None,
            prior_misfits: 0,
            stats: TrackerStats::default(),
        }
    }

    /// Live tracks.
    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// The primary track, if any.
    pub fn primary(&self) -> Option<&Track> {
        self.primary
            .and_then(|id| self.tracks.iter().find(|t| t.id == id))
    }

    /// Counters so far.
    pub fn stats(&self) -> TrackerStats {
        self.stats
    }

    /// Regions the background must not learn in the next frame, full-resolution pixels: the
    /// primary track's predicted box, grown, and — when the prior is sharp and no primary
    /// is where it says — the drone's expected region, so a drone that holds still there is
    /// not taken into the background.
    pub fn protect_regions(&self, prior: Option<&ImagePrior>) -> Vec<PixelRect> {
        let mut out: Vec<PixelRect> = self
            .primary()
            .map(|t| t.predicted_box(t.last_dt, PROTECT_BOX_SHARE, PROTECT_BOX_PAD_PX))
            .into_iter()
            .collect();
        if let Some(p) = prior.filter(|p| p.sharp()) {
            let held = self.primary().is_some_and(|t| {
                let b = &t.last_blob;
                p.admits(b.u, b.v, b.silhouette, b.w.max(b.h) as f64)
            });
            if !held {
                out.push(p.region());
            }
        }
        out
    }

    /// Of [`Self::protect_regions`], those the bridge's own knowledge vouches for: the
    /// primary's box when `prior` admits its last blob, and the prior's region when it is
    /// sharp and no primary holds it. Ghosts there are not healed: the drone may look like
    /// its surroundings there (a dark drone in front of dark trees). Without a prior (a
    /// collection, offline detection) there are none, so a primary on a ghost (a drone that
    /// sat in the first frames and took off) cannot keep it from healing.
    pub fn vouched_regions(&self, prior: Option<&ImagePrior>) -> Vec<PixelRect> {
        let Some(p) = prior else {
            return Vec::new();
        };
        let admitted = self.primary().filter(|t| {
            let b = &t.last_blob;
            p.admits(b.u, b.v, b.silhouette, b.w.max(b.h) as f64)
        });
        match admitted {
            Some(t) => vec![t.predicted_box(t.last_dt, PROTECT_BOX_SHARE, PROTECT_BOX_PAD_PX)],
            None if p.sharp() => vec![p.region()],
            None => Vec::new(),
        }
    }

    /// Process the blobs of the frame captured at `t_us` without a prior; returns the
    /// primary track's measurement when it has one in this frame.
    pub fn update(&mut self, t_us: i64, frame: u64, blobs: &[Blob]) -> Option<TrackObservation> {
        self.update_with(t_us, frame, blobs, None)
    }

    /// Process the blobs of the frame captured at `t_us`, knowing where the drone should be
    /// (`prior`, when the bridge can say); returns the primary track's measurement when it
    /// has one in this frame.
    pub fn update_with(
        &mut self,
        t_us: i64,
        frame: u64,
        blobs: &[Blob],
        prior: Option<&ImagePrior>,
    ) -> Option<TrackObservation> {
        self.predict(t_us);
        let (assigned, taken) = self.associate(blobs);
        self.apply(t_us, assigned);
        self.drop_lost();
        self.spawn(t_us, blobs, &taken);
        let prior = prior.filter(|p| (p.t_us - t_us).abs() <= PRIOR_MAX_SKEW_US);
        self.choose_primary(t_us, prior);
        let obs = self.observation(t_us, frame)?;
        // A sharp prior knows where the drone is better than one frame's association: a
        // primary measured elsewhere (it took a blob beside the drone when the drone's own
        // went missing) reports nothing until it is back, or gives way.
        let elsewhere = prior
            .filter(|p| p.sharp())
            .is_some_and(|p| !p.admits(obs.u, obs.v, obs.area, obs.w.max(obs.h) as f64));
        (!elsewhere).then_some(obs)
    }

    /// Phase 1: every track's filter to `t_us`.
    fn predict(&mut self, t_us: i64) {
        for t in &mut self.tracks {
            t.predict(t_us, &self.s);
        }
    }

    /// Phase 2: tracks choose in priority order (primary, confirmed by hits, tentative by
    /// hits), each the nearest plausible blob or fragment group not taken before it.
    /// Returns what each track (by index) took, and which blobs were taken.
    fn associate(&self, blobs: &[Blob]) -> (Vec<Option<Blob>>, Vec<bool>) {
        let primary = self.primary;
        let mut order: Vec<usize> = (0..self.tracks.len()).collect();
        order.sort_by_key(|&i| {
            let t = &self.tracks[i];
            (
                Some(t.id) != primary,
                !t.confirmed,
                std::cmp::Reverse(t.hits),
                t.id,
            )
        });
        let mut taken = vec![false; blobs.len()];
        let mut assigned = vec![None; self.tracks.len()];
        for &i in &order {
            if let Some((group, b)) = self.tracks[i].choose(blobs, &taken, &self.s) {
                for k in group {
                    taken[k] = true;
                }
                assigned[i] = Some(b);
            }
        }
        (assigned, taken)
    }

    /// Phase 3: hits and misses (with the re-acquisition probation inside each track).
    fn apply(&mut self, t_us: i64, assigned: Vec<Option<Blob>>) {
        for (t, a) in self.tracks.iter_mut().zip(assigned) {
            match a {
                Some(b) => {
                    if t.hit(t_us, b, &self.s) {
                        self.stats.confirmed += 1;
                    }
                }
                None => t.miss(t_us),
            }
        }
    }

    /// Phase 4: tracks missed too long are dropped (the primary with them).
    fn drop_lost(&mut self) {
        let s = &self.s;
        self.tracks.retain(|t| {
            let limit = if t.confirmed {
                s.max_misses
            } else {
                s.tentative_max_misses
            };
            t.misses <= limit
        });
        if self.primary.is_some() && self.primary().is_none() {
            self.primary = None;
        }
    }

    /// Phase 5: blobs no track took start tentative tracks — except on a confirmed track's
    /// object (rejected by its area rule, say): two tracks on one drone would take turns
    /// with its measurements.
    fn spawn(&mut self, t_us: i64, blobs: &[Blob], taken: &[bool]) {
        let held: Vec<PixelRect> = self
            .tracks
            .iter()
            .filter(|t| t.confirmed)
            .map(|t| t.predicted_box(0.0, HELD_BOX_SHARE, HELD_BOX_PAD_PX))
            .collect();
        for (j, b) in blobs.iter().enumerate() {
            if taken[j]
                || self.tracks.len() >= self.s.max_tracks
                || held.iter().any(|r| centre_inside(b, r))
            {
                continue;
            }
            self.tracks
                .push(Track::start(self.next_id, t_us, b, &self.s));
            self.next_id += 1;
            self.stats.started += 1;
            if self.s.confirm_hits <= 1 {
                self.stats.confirmed += 1;
            }
        }
    }

    /// The evidence every primary needs: confirmed, a long regular history, measured in this
    /// frame, and on the UAV's side of the background while the memory of it lasts (a
    /// candidate on the other side is the UAV's ghost — the trail it leaves where the
    /// reference took it in looks like motion).
    fn qualifies(&self, t: &Track, t_us: i64) -> bool {
        let uav_sign = self
            .uav_polarity
            .filter(|&(_, seen)| t_us - seen <= POLARITY_MEMORY_US)
            .map(|(sign, _)| sign);
        uav_sign
            .is_none_or(|sign| t.polarity.abs() >= POLARITY_SETTLED && t.polarity.signum() == sign)
            && self.regular(t)
    }

    /// Confirmed, a long history, area that does not flicker, measured in this frame.
    fn regular(&self, t: &Track) -> bool {
        t.confirmed
            && t.hits >= self.s.primary_min_hits
            && t.area_jitter <= self.s.primary_max_area_jitter
            && t.blob.is_some()
    }

    /// Phase 6: which track is the drone.
    fn choose_primary(&mut self, t_us: i64, prior: Option<&ImagePrior>) {
        match prior {
            Some(p) => self.choose_with_prior(t_us, p),
            None => self.choose_by_motion(t_us),
        }
        if let Some(p) = self.primary() {
            if p.polarity.abs() >= POLARITY_SETTLED && p.blob.is_some() {
                self.uav_polarity = Some((p.polarity.signum(), t_us));
            }
        }
    }

    fn set_primary(&mut self, id: u64) {
        self.primary = Some(id);
        self.prior_misfits = 0;
        self.stats.primaries += 1;
    }

    /// With a prior: the candidate at the drone's expected place and size, nearest to it.
    /// Where the prior is sharp (the place is known within a few drone spans), a still
    /// candidate qualifies (a hovering drone), and so does one on the other side of the
    /// background than the drone was (a dark drone that sank from the sky in front of the
    /// ground: its ghost is where the drone was, not where it is expected). Where it is
    /// vague (the drone unseen for seconds), a candidate needs the usual evidence: the
    /// UAV's side of the background and motion by at least its own size — a swaying crown
    /// at the tree line sits still wherever the prior lets it. The primary keeps its place while it fits (or has
    /// no measurement this frame).
    fn choose_with_prior(&mut self, t_us: i64, p: &ImagePrior) {
        let fits = |t: &Track| {
            t.blob
                .is_some_and(|b| p.admits(b.u, b.v, b.silhouette, b.w.max(b.h) as f64))
        };
        // Vague: it must have crossed at least its own size since it started (foliage and
        // cloud edges sway in place by a few pixels; a flying drone translates).
        let evidence = |t: &Track| {
            if p.sharp() {
                self.regular(t)
            } else {
                self.qualifies(t, t_us) && t.travel >= self.s.primary_min_travel_px.max(t.size_px())
            }
        };
        let best = self
            .tracks
            .iter()
            .filter(|t| evidence(t) && fits(t) && Some(t.id) != self.primary)
            .min_by(|a, b| {
                let (ba, bb) = (a.blob.expect("qualifies"), b.blob.expect("qualifies"));
                p.distance(ba.u, ba.v).total_cmp(&p.distance(bb.u, bb.v))
            })
            .map(|t| t.id);
        let primary = self
            .primary()
            .map(|t| (t.blob.is_some(), fits(t), t.misses));
        match primary {
            Some((true, false, _)) => self.prior_misfits += 1,
            Some((_, true, _)) => self.prior_misfits = 0,
            _ => {}
        }
        let replace = match primary {
            None => true,
            // Coasting: the drone is not detectable where the primary predicts it. A
            // candidate with the evidence, at the expected place and size, takes over after
            // as many frames as a misfit needs (a drone lost in merged clutter reappears
            // beside a prediction that drifted with the clutter's motion).
            Some((false, _, misses)) => misses >= PRIOR_MISFIT_FRAMES,
            Some(_) => self.prior_misfits >= PRIOR_MISFIT_FRAMES,
        };
        match (replace, best) {
            (true, Some(id)) => self.set_primary(id),
            // A sharp prior says the drone is not where the measured primary is: it stops
            // being the drone, whether or not another track can take over (when the prior
            // later goes vague, a track must earn the primary again).
            (true, None) if matches!(primary, Some((true, ..))) && p.sharp() => {
                self.primary = None;
                self.prior_misfits = 0;
            }
            _ => {}
        }
    }

    /// Without a prior: a candidate must have moved (foliage and ghosts wobble in place, a
    /// flying drone crosses the image), and among candidates the one that moved farthest
    /// wins. The primary is sticky, except that one which has sat still for a whole motion
    /// window (a ghost it kept out of the background, a tree) gives way to a candidate that
    /// is moving now, and so does one whose candidate crossed many times more image lately
    /// (a flickering edge of foliage that took the primary before the drone took off).
    fn choose_by_motion(&mut self, t_us: i64) {
        let s = &self.s;
        let best = self
            .tracks
            .iter()
            .filter(|t| {
                self.qualifies(t, t_us)
                    && t.travel >= s.primary_min_travel_px
                    && Some(t.id) != self.primary
            })
            .max_by(|a, b| a.travel.total_cmp(&b.travel))
            .map(|t| t.id);
        let Some(id) = best else { return };
        let stale_primary = self.primary().is_some_and(|p| {
            p.recent_travel.is_some_and(|r| {
                r < (STILL_FRACTION * p.size_px()).max(STILL_TRAVELS * s.primary_min_travel_px)
            })
        });
        let primary_recent = self.primary().and_then(|p| p.recent_travel);
        let recent = self
            .tracks
            .iter()
            .find(|t| t.id == id)
            .and_then(|t| t.recent_travel.map(|r| (r, t.size_px())));
        let moving_now = recent.is_some_and(|(r, size)| r >= size);
        let outpaced = primary_recent
            .is_some_and(|p| recent.is_some_and(|(r, size)| r >= size && r >= OUTPACE * p));
        if self.primary.is_none() || (stale_primary && moving_now) || outpaced {
            self.set_primary(id);
        }
    }

    /// Phase 7: the primary's measurement of this frame, unless it is re-acquiring.
    fn observation(&self, t_us: i64, frame: u64) -> Option<TrackObservation> {
        let t = self.primary()?;
        if t.on_probation() {
            return None;
        }
        let b = t.blob?;
        Some(TrackObservation {
            t_us,
            frame,
            u: b.u,
            v: b.v,
            area: b.silhouette,
            w: b.w,
            h: b.h,
            unseen_share: b.unseen_share,
            track: t.id,
        })
    }
}

#[cfg(test)]
#[path = "tracker_tests.rs"]
mod tests;
