//! Multi-target tracking on the image plane with one primary (UAV) track.
//!
//! The paper's regularity rules: a detection continues a track only inside a Mahalanobis gate
//! around the track's prediction and only if its area is plausible for the track; when
//! several blobs compete, tracks choose in priority order (primary, then confirmed, then new)
//! and each takes the blob closest to its prediction. Tracks are confirmed after N hits and
//! dropped after M consecutive misses. The primary track is sticky: once chosen it is kept
//! through short occlusions (coasting on its prediction) and only replaced when dropped, so a
//! crossing bird cannot take it over; a new primary must have a long, regular history (area
//! that does not flicker like beating wings).

use nalgebra::Vector2;

use super::kalman::Kalman2d;
use super::settings::TrackingSettings;
use crate::vision::blobs::{Blob, PixelRect};

/// One tracked object.
#[derive(Debug, Clone)]
pub struct Track {
    /// Identifier, unique within a run (1, 2, ...).
    pub id: u64,
    /// Filter on the image plane.
    pub kf: Kalman2d,
    /// Measurements so far.
    pub hits: u32,
    /// Consecutive frames without a measurement.
    pub misses: u32,
    /// Confirmed (hits ≥ confirm_hits).
    pub confirmed: bool,
    /// Smoothed blob area, pixels².
    pub area: f64,
    /// Mean frame-to-frame |ln(area ratio)|.
    pub area_jitter: f64,
    /// Sum of its detections' polarities (−1 darker, +1 brighter than the background),
    /// clamped to ±[`POLARITY_CAP`]: which side of the background the object is on.
    pub polarity: i32,
    /// Measurement of the current frame, if any.
    pub blob: Option<Blob>,
    /// Last measurement.
    pub last_blob: Blob,
    /// Smoothed bounding-box size (w, h), pixels.
    pub size: (f64, f64),
    /// Recent largest size and area, decaying by [`HOLD_DECAY`] per frame: what the object
    /// looks like when whole, while a post or a branch hides part of it.
    pub hold_size: (f64, f64),
    pub hold_area: f64,
    /// Where the track started, pixels.
    pub start: (f64, f64),
    /// Farthest distance from `start` so far, pixels.
    pub travel: f64,
    /// Motion over the current [`MOTION_WINDOW_US`] window: (window start µs, anchor u, v,
    /// farthest distance from the anchor, pixels).
    window: (i64, f64, f64, f64),
    /// Farthest distance from the anchor over the last complete window, pixels (`None`
    /// until one window has passed).
    pub recent_travel: Option<f64>,
    /// Set while re-acquiring after coasting (see [`Probation`]).
    probation: Option<Probation>,
    /// Time of the filter state, µs.
    t_us: i64,
    /// Last frame interval, seconds.
    last_dt: f64,
}

impl Track {
    /// Whether the track is re-acquiring after coasting (its measurements are held back).
    pub fn on_probation(&self) -> bool {
        self.probation.is_some()
    }

    /// Back to coasting from the state before the probation began.
    fn fail_probation(&mut self, t_us: i64) {
        let Some(p) = self.probation.take() else {
            return;
        };
        let frames = p.hits;
        self.kf = p.kf;
        self.kf.predict((t_us - p.t_us) as f64 * 1e-6);
        self.misses = p.misses + frames;
        self.area = p.area;
        self.size = p.size;
        (self.hold_size, self.hold_area) = p.hold;
        self.last_blob = p.last_blob;
        self.blob = None;
    }

    /// The box the object should occupy `dt` seconds after the filter's time, grown by
    /// `share` of its size plus the distance it moves in `dt` and `pad` pixels.
    fn predicted_box(&self, dt: f64, share: f64, pad: f64) -> PixelRect {
        let p = self.kf.position() + self.kf.velocity() * dt;
        let speed = self.kf.velocity().norm() * dt;
        let mx = (0.5 + share) * self.hold_size.0 + speed + pad;
        let my = (0.5 + share) * self.hold_size.1 + speed + pad;
        PixelRect {
            x: (p.x - mx).floor() as i32,
            y: (p.y - my).floor() as i32,
            w: (2.0 * mx).ceil() as i32 + 1,
            h: (2.0 * my).ceil() as i32 + 1,
        }
    }
}

/// Per-frame decay of a track's held size and area.
pub const HOLD_DECAY: f64 = 0.02;

/// Process noise of a track: a multirotor's image acceleration scales with its image size.
fn accel_sigma(s: &TrackingSettings, size: (f64, f64)) -> f64 {
    s.accel_sigma_px_s2
        .max(s.accel_sigma_sizes_s2 * size.0.max(size.1))
}

fn inside(b: &Blob, r: &PixelRect) -> bool {
    b.x >= r.x && b.y >= r.y && b.x + b.w <= r.x + r.w && b.y + b.h <= r.y + r.h
}

fn centre_inside(b: &Blob, r: &PixelRect) -> bool {
    b.u >= r.x as f64 && b.v >= r.y as f64 && b.u <= (r.x + r.w) as f64 && b.v <= (r.y + r.h) as f64
}

/// Several blobs measured as one object: area-weighted centroid, summed area, joint box.
pub fn merge_blobs<'a>(blobs: impl Iterator<Item = &'a Blob>) -> Blob {
    let mut out: Option<Blob> = None;
    let (mut su, mut sv, mut sc) = (0.0, 0.0, 0.0);
    for b in blobs {
        su += b.u * b.area;
        sv += b.v * b.area;
        sc += b.contrast * b.area;
        out = Some(match out {
            None => *b,
            Some(o) => {
                let (x0, y0) = (o.x.min(b.x), o.y.min(b.y));
                let (x1, y1) = ((o.x + o.w).max(b.x + b.w), (o.y + o.h).max(b.y + b.h));
                Blob {
                    area: o.area + b.area,
                    silhouette: o.silhouette + b.silhouette,
                    pixels: o.pixels + b.pixels,
                    x: x0,
                    y: y0,
                    w: x1 - x0,
                    h: y1 - y0,
                    polarity: if o.polarity == b.polarity {
                        o.polarity
                    } else {
                        0
                    },
                    ..o
                }
            }
        });
    }
    let mut b = out.expect("at least one blob");
    if b.area > 0.0 {
        b.u = su / b.area;
        b.v = sv / b.area;
        b.contrast = sc / b.area;
    }
    b
}

/// A confirmed track that takes a measurement after coasting for a while is on probation:
/// its measurements are not reported until a few more agree with the way it was heading
/// (a bird passing the spot where the drone disappeared does not), and if they do not, the
/// track goes back to coasting from where it was.
#[derive(Debug, Clone)]
struct Probation {
    kf: Kalman2d,
    t_us: i64,
    misses: u32,
    area: f64,
    size: (f64, f64),
    hold: ((f64, f64), f64),
    last_blob: Blob,
    velocity: Vector2<f64>,
    coast_s: f64,
    hits: u32,
    jitter_sum: f64,
}

/// Centroid wobble of a silhouette with attitude, per pixel of size (1 σ) ...
const CENTROID_WOBBLE: f64 = 0.02;
/// ... beyond this size, pixels (below it the wobble is under the measurement noise).
const WOBBLE_FROM_PX: f64 = 120.0;
/// Window over which a track's recent motion is measured, µs.
const MOTION_WINDOW_US: i64 = 2_000_000;
/// A track whose detections agree on this much polarity (sum of signs) takes no blob of
/// the other sign. A drone that really changes sides (a bright airframe passing from sky to
/// dark trees) loses its track and is picked up again as a new one: a gap in the estimates,
/// never a position from its ghost.
const POLARITY_SETTLED: i32 = 3;
/// A blob whose box spans this share of the track's smoothed box in both directions is the
/// whole object, whatever its area.
const WHOLE_BOX_SHARE: f64 = 0.8;
/// Bound of a track's polarity sum.
const POLARITY_CAP: i32 = 6;
/// How long the UAV's polarity is remembered after the last primary that showed it, µs.
const POLARITY_MEMORY_US: i64 = 5_000_000;
/// A primary whose last window's motion stayed below this fraction of its size is still.
const STILL_FRACTION: f64 = 0.25;
/// ... or below this many `primary_min_travel_px` (small ghosts jitter by a few pixels).
const STILL_TRAVELS: f64 = 1.0;
/// A candidate that moved this many times farther than the primary over the last motion
/// window takes over.
const OUTPACE: f64 = 8.0;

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

    /// Regions the background must not learn in the next frame (the primary track's
    /// predicted box, grown), full-resolution pixels.
    pub fn protect_regions(&self) -> Vec<PixelRect> {
        self.primary()
            .map(|t| vec![t.predicted_box(t.last_dt, 0.25, 4.0)])
            .unwrap_or_default()
    }

    /// Process the blobs of the frame captured at `t_us`; returns the primary track's
    /// measurement when it has one in this frame.
    pub fn update(&mut self, t_us: i64, frame: u64, blobs: &[Blob]) -> Option<TrackObservation> {
        for t in &mut self.tracks {
            let dt = (t_us - t.t_us) as f64 * 1e-6;
            t.kf.set_accel_sigma(accel_sigma(&self.s, t.size));
            // The centroid of a large silhouette shifts with attitude and yaw (arms, gear,
            // rotors turning into view) by a small fraction of its size: measurement noise
            // grows with size, or a close drone falls out of its own gate.
            t.kf.set_meas_sigma(
                self.s
                    .meas_sigma_px
                    .max(CENTROID_WOBBLE * (t.size.0.max(t.size.1) - WOBBLE_FROM_PX).max(0.0)),
            );
            if dt > 0.0 {
                t.hold_size.0 *= 1.0 - HOLD_DECAY;
                t.hold_size.1 *= 1.0 - HOLD_DECAY;
                t.hold_area *= 1.0 - HOLD_DECAY;
            }
            t.kf.predict(dt);
            if dt > 0.0 {
                t.last_dt = dt;
            }
            t.t_us = t_us;
            t.blob = None;
        }
        // Priority: primary, confirmed by hits, tentative by hits.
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
        for &i in &order {
            let t = &self.tracks[i];
            // Not much larger than the smoothed or the last area (a drone closing in at 10 m
            // grows faster than the smoothing follows), not much smaller than the held one (a
            // fragment shrinking behind a post fails this; the fragments together pass).
            // A blob as wide and as tall as the track's box is the whole drone even when its
            // area fell fast: a quadcopter sinking through the camera's height turns its rotor
            // discs edge-on and loses a third of its area in a quarter second; a fragment
            // behind a post is narrower than the drone. (Single blobs only: a merged group's
            // box can span the drone and whatever sits next to it.)
            let plausible = |b: &Blob, single: bool| {
                let not_grown = b.area <= self.s.area_ratio_max * t.area.max(t.last_blob.area);
                let not_shrunk = b.area * self.s.area_ratio_max >= t.hold_area.max(t.area);
                let whole = b.w as f64 >= WHOLE_BOX_SHARE * t.size.0
                    && b.h as f64 >= WHOLE_BOX_SHARE * t.size.1;
                not_grown && (not_shrunk || single && whole)
            };
            // A drone does not change sides of the background from one frame to the next;
            // its ghost does. Where the background reference took in the drone (a hover,
            // a turn the prediction overshot, a drone that matched its surroundings and was
            // healed), the old place shows up as an object of the opposite sign right where
            // the track expects its drone — taking it let a ghost hold the primary track for
            // seconds while the drone flew on.
            let same_side = |b: &Blob| {
                t.polarity.abs() < POLARITY_SETTLED
                    || b.polarity == 0
                    || (b.polarity as i32).signum() == t.polarity.signum()
            };
            let gate = |b: &Blob| {
                if !same_side(b) {
                    return None;
                }
                let z = Vector2::new(b.u, b.v);
                let d2 = t.kf.mahalanobis2(z);
                let near = (z - t.kf.position()).norm() <= self.s.min_gate_px;
                (d2 <= self.s.gate_chi2 || near).then_some(d2)
            };
            // Options: single blobs, and the blobs lying wholly inside the predicted box taken
            // together (fragments of one object: a drone cut in two by a post or a branch; their
            // joint box may exceed the object by the width of what hides it). The one nearest
            // the prediction whose area is plausible wins.
            let mut options: Vec<(Vec<usize>, Blob, f64)> = Vec::new();
            for (j, b) in blobs.iter().enumerate() {
                if let (false, Some(d2)) = (taken[j], gate(b)) {
                    options.push((vec![j], *b, d2));
                }
            }
            let frame_box = t.predicted_box(0.0, 0.35, 3.0);
            for pol in [-1i8, 0, 1] {
                let group: Vec<usize> = (0..blobs.len())
                    .filter(|&k| {
                        !taken[k] && blobs[k].polarity == pol && inside(&blobs[k], &frame_box)
                    })
                    .collect();
                if group.len() < 2 {
                    continue;
                }
                let merged = merge_blobs(group.iter().map(|&k| &blobs[k]));
                let fits = merged.w as f64 <= 1.6 * t.hold_size.0 + 4.0
                    && merged.h as f64 <= 1.6 * t.hold_size.1 + 4.0;
                if let (true, Some(d2)) = (fits, gate(&merged)) {
                    options.push((group, merged, d2));
                }
            }
            options.sort_by(|a, b| a.2.total_cmp(&b.2));
            let chosen = options
                .into_iter()
                .find(|o| plausible(&o.1, o.0.len() == 1))
                .map(|(g, b, _)| (g, b));
            if let Some((group, b)) = chosen {
                for k in group {
                    taken[k] = true;
                }
                let t = &mut self.tracks[i];
                if t.confirmed && t.probation.is_none() && t.misses >= self.s.probation_after_misses
                {
                    t.probation = Some(Probation {
                        kf: t.kf.clone(),
                        t_us,
                        misses: t.misses,
                        area: t.area,
                        size: t.size,
                        hold: (t.hold_size, t.hold_area),
                        last_blob: t.last_blob,
                        velocity: t.kf.velocity(),
                        coast_s: t.misses as f64 * t.last_dt,
                        hits: 0,
                        jitter_sum: 0.0,
                    });
                }
                let prev_area = t.last_blob.area;
                t.kf.update(Vector2::new(b.u, b.v));
                t.polarity = (t.polarity + b.polarity as i32).clamp(-POLARITY_CAP, POLARITY_CAP);
                t.hits += 1;
                t.misses = 0;
                let jump = (b.area / t.last_blob.area.max(1e-9)).ln().abs();
                let w = (1.0 / t.hits as f64).max(0.15);
                t.area_jitter += w * (jump - t.area_jitter);
                t.area += self.s.area_smoothing * (b.area - t.area);
                t.size.0 += self.s.area_smoothing * (b.w as f64 - t.size.0);
                t.size.1 += self.s.area_smoothing * (b.h as f64 - t.size.1);
                t.hold_size = (t.hold_size.0.max(t.size.0), t.hold_size.1.max(t.size.1));
                t.hold_area = t.hold_area.max(t.area);
                t.travel = t.travel.max((b.u - t.start.0).hypot(b.v - t.start.1));
                t.window.3 = t.window.3.max((b.u - t.window.1).hypot(b.v - t.window.2));
                if t_us - t.window.0 >= MOTION_WINDOW_US {
                    t.recent_travel = Some(t.window.3);
                    t.window = (t_us, b.u, b.v, 0.0);
                }
                t.blob = Some(b);
                t.last_blob = b;
                if !t.confirmed && t.hits >= self.s.confirm_hits {
                    t.confirmed = true;
                    self.stats.confirmed += 1;
                }
                if let Some(p) = t.probation.as_mut() {
                    p.hits += 1;
                    if p.hits > 1 {
                        p.jitter_sum += (b.area / prev_area.max(1e-9)).ln().abs();
                    }
                    let elapsed = p.coast_s + (t_us - p.t_us) as f64 * 1e-6;
                    let tol =
                        4.0 * accel_sigma(&self.s, p.size) * elapsed + 2.0 * p.size.0.max(p.size.1);
                    let turned = (t.kf.velocity() - p.velocity).norm() > tol;
                    let flickers = p.hits > 1
                        && p.jitter_sum / (p.hits - 1) as f64
                            > 2.0 * self.s.primary_max_area_jitter;
                    if turned || flickers {
                        t.fail_probation(t_us);
                    } else if p.hits >= self.s.probation_hits {
                        t.probation = None;
                    }
                }
            } else {
                let t = &mut self.tracks[i];
                if t.probation.is_some() {
                    t.fail_probation(t_us);
                }
                t.misses += 1;
            }
        }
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
        // Blobs on a confirmed track's object (rejected by its area rule, say) do not start
        // a rival track: two tracks on one drone would take turns with its measurements.
        let held: Vec<PixelRect> = self
            .tracks
            .iter()
            .filter(|t| t.confirmed)
            .map(|t| t.predicted_box(0.0, 0.1, 2.0))
            .collect();
        for (j, b) in blobs.iter().enumerate() {
            if taken[j]
                || self.tracks.len() >= self.s.max_tracks
                || held.iter().any(|r| centre_inside(b, r))
            {
                continue;
            }
            self.tracks.push(Track {
                id: self.next_id,
                kf: Kalman2d::new(
                    b.u,
                    b.v,
                    self.s.meas_sigma_px,
                    self.s.init_speed_sigma_px_s,
                    self.s.accel_sigma_px_s2,
                ),
                hits: 1,
                misses: 0,
                confirmed: self.s.confirm_hits <= 1,
                area: b.area,
                area_jitter: 0.0,
                polarity: b.polarity as i32,
                blob: Some(*b),
                last_blob: *b,
                probation: None,
                size: (b.w as f64, b.h as f64),
                hold_size: (b.w as f64, b.h as f64),
                hold_area: b.area,
                start: (b.u, b.v),
                travel: 0.0,
                window: (t_us, b.u, b.v, 0.0),
                recent_travel: None,
                t_us,
                last_dt: 0.04,
            });
            self.next_id += 1;
            self.stats.started += 1;
            if self.s.confirm_hits <= 1 {
                self.stats.confirmed += 1;
            }
        }
        // A primary candidate has a long, regular history and has moved; among candidates
        // the one that moved farthest wins (foliage and ghosts wobble in place, a flying
        // drone crosses the image).
        let size_of = |t: &Track| t.size.0.max(t.size.1).max(1.0);
        // The UAV seen a moment ago was on one side of the background; a candidate on the
        // other side is its ghost (the trail it leaves where the reference took it in looks
        // like motion), until the memory fades and a drone that really changed sides may be
        // taken again.
        let uav_sign = self
            .uav_polarity
            .filter(|&(_, seen)| t_us - seen <= POLARITY_MEMORY_US)
            .map(|(sign, _)| sign);
        let candidate = |t: &Track| {
            uav_sign.is_none_or(|sign| {
                t.polarity.abs() >= POLARITY_SETTLED && t.polarity.signum() == sign
            }) && t.confirmed
                && t.hits >= s.primary_min_hits
                && t.area_jitter <= s.primary_max_area_jitter
                && t.travel >= s.primary_min_travel_px
                && t.blob.is_some()
        };
        let best = self
            .tracks
            .iter()
            .filter(|t| candidate(t) && Some(t.id) != self.primary)
            .max_by(|a, b| a.travel.total_cmp(&b.travel))
            .map(|t| t.id);
        // The primary is sticky, except that a primary which has sat still for a whole
        // motion window (a ghost it kept out of the background, a tree) gives way to a
        // candidate that is moving now.
        let stale_primary = self.primary().is_some_and(|p| {
            p.recent_travel.is_some_and(|r| {
                r < (STILL_FRACTION * size_of(p)).max(STILL_TRAVELS * s.primary_min_travel_px)
            })
        });
        let primary_recent = self.primary().and_then(|p| p.recent_travel);
        let recent = |id: u64| {
            self.tracks
                .iter()
                .find(|t| t.id == id)
                .and_then(|t| t.recent_travel.map(|r| (r, size_of(t))))
        };
        let moving_now = |id: u64| recent(id).is_some_and(|(r, size)| r >= size);
        // ... and so does one whose candidate crossed many times more image lately (a
        // flickering edge of foliage that took the primary before the drone took off).
        let outpaced = |id: u64| {
            primary_recent
                .is_some_and(|p| recent(id).is_some_and(|(r, size)| r >= size && r >= OUTPACE * p))
        };
        if let Some(id) = best {
            if self.primary.is_none() || (stale_primary && moving_now(id)) || outpaced(id) {
                self.primary = Some(id);
                self.stats.primaries += 1;
            }
        }
        if let Some(p) = self.primary() {
            if p.polarity.abs() >= POLARITY_SETTLED && p.blob.is_some() {
                self.uav_polarity = Some((p.polarity.signum(), t_us));
            }
        }
        let t = self.primary()?;
        if t.probation.is_some() {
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
            track: t.id,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(u: f64, v: f64, area: f64) -> Blob {
        let side = area.sqrt().ceil() as i32;
        Blob {
            u,
            v,
            area,
            pixels: area as u32,
            x: (u - side as f64 / 2.0) as i32,
            y: (v - side as f64 / 2.0) as i32,
            w: side,
            h: side,
            contrast: 100.0,
            polarity: -1,
            silhouette: area,
        }
    }

    const DT: i64 = 40_000;

    /// Drone moving right at 100 px/s from (200, 300), area 400.
    fn drone_at(k: i64) -> Blob {
        blob(200.0 + 4.0 * k as f64, 300.0, 400.0)
    }

    #[test]
    fn confirms_then_becomes_primary_after_enough_hits() {
        let s = TrackingSettings::default();
        let mut tr = Tracker::new(&s);
        let mut first_obs = None;
        for k in 0..30 {
            let obs = tr.update(k * DT, k as u64, &[drone_at(k)]);
            if obs.is_some() && first_obs.is_none() {
                first_obs = Some(k);
            }
        }
        assert_eq!(first_obs, Some(s.primary_min_hits as i64 - 1));
        assert_eq!(tr.stats().started, 1);
        assert_eq!(tr.stats().confirmed, 1);
        let p = tr.primary().unwrap();
        assert!((p.kf.velocity().x - 100.0).abs() < 5.0);
    }

    #[test]
    fn a_ghost_that_took_the_primary_gives_way_to_the_drone() {
        let s = TrackingSettings::default();
        let mut tr = Tracker::new(&s);
        // A flickering patch of foliage: wobbles by a few pixels, steady area.
        let ghost = |k: i64| blob(1000.0 + 6.0 * ((k as f64) * 0.7).sin(), 500.0, 64.0);
        for k in 0..40 {
            tr.update(k * DT, k as u64, &[ghost(k)]);
        }
        let ghost_id = tr.primary().expect("the ghost became primary").id;
        // The drone takes off at k = 40 and crosses the image at 100 px/s.
        let mut last = None;
        for k in 40..200 {
            last = tr.update(k * DT, k as u64, &[ghost(k), drone_at(k - 40)]);
        }
        let p = tr.primary().unwrap();
        assert_ne!(p.id, ghost_id, "the ghost kept the primary");
        let obs = last.expect("the drone is reported");
        assert!((obs.v - 300.0).abs() < 1.0, "{obs:?}");
        assert_eq!(tr.stats().primaries, 2);
    }

    #[test]
    fn the_drones_ghost_neither_continues_its_track_nor_becomes_primary() {
        // A dark drone flies right, stops at k = 30, and the background takes it in there: a
        // bright ghost appears at its place while the drone itself, on dark trees, goes
        // unseen. Then a trail of ghosts "moves" right along where the drone went.
        let s = TrackingSettings::default();
        let run = |ghost_polarity: i8| {
            let mut tr = Tracker::new(&s);
            for k in 0..30 {
                tr.update(k * DT, k as u64, &[drone_at(k)]);
            }
            let drone_id = tr.primary().expect("drone is primary").id;
            let mut ghost_rows = 0;
            for k in 30..120 {
                let mut g = drone_at(30 + (k - 30) / 3);
                g.polarity = ghost_polarity;
                if let Some(o) = tr.update(k * DT, k as u64, &[g]) {
                    assert!(o.track == drone_id || ghost_polarity < 0);
                    ghost_rows += 1;
                }
            }
            ghost_rows
        };
        assert_eq!(run(1), 0, "a bright ghost of a dark drone was reported");
        // The same trail with the drone's own polarity is followed: the rule is what bites.
        assert!(run(-1) > 60);
    }

    #[test]
    fn a_drone_whose_area_drops_fast_but_keeps_its_box_is_kept() {
        // Sinking through the camera's height: the rotor discs turn edge-on and the area
        // falls by 45 % in six frames while the blob stays as wide and tall.
        let s = TrackingSettings::default();
        let mut tr = Tracker::new(&s);
        let with = |k: i64, area: f64| Blob {
            area,
            pixels: area as u32,
            ..drone_at(k)
        };
        for k in 0..40 {
            tr.update(k * DT, k as u64, &[with(k, 400.0)]);
        }
        let id = tr.primary().unwrap().id;
        for k in 40..60 {
            let area = 400.0 * (1.0 - 0.075 * (k - 39).min(6) as f64);
            let o = tr.update(k * DT, k as u64, &[with(k, area)]);
            assert_eq!(o.map(|o| o.track), Some(id), "frame {k}, area {area}");
        }
    }

    #[test]
    fn gate_rejects_a_jump_and_area_rule_rejects_a_misfit() {
        let s = TrackingSettings::default();
        let mut tr = Tracker::new(&s);
        for k in 0..20 {
            tr.update(k * DT, k as u64, &[drone_at(k)]);
        }
        let id = tr.primary().unwrap().id;
        // 40 px off the prediction: outside the gate, a new track starts instead.
        let obs = tr.update(20 * DT, 20, &[blob(200.0 + 80.0 + 40.0, 300.0, 400.0)]);
        assert!(obs.is_none());
        assert_eq!(tr.primary().unwrap().id, id);
        assert_eq!(tr.primary().unwrap().misses, 1);
        // At the prediction but three times the area: not this track.
        let obs = tr.update(21 * DT, 21, &[blob(284.0, 300.0, 1200.0)]);
        assert!(obs.is_none());
        // Back to normal: the primary resumes.
        let obs = tr.update(22 * DT, 22, &[drone_at(22)]).unwrap();
        assert_eq!(obs.track, id);
    }

    #[test]
    fn nearest_blob_to_the_prediction_wins() {
        let s = TrackingSettings::default();
        let mut tr = Tracker::new(&s);
        for k in 0..20 {
            tr.update(k * DT, k as u64, &[drone_at(k)]);
        }
        let d = drone_at(20);
        let decoy = blob(d.u + 2.5, d.v - 1.5, 380.0);
        let obs = tr.update(20 * DT, 20, &[decoy, d]).unwrap();
        assert_eq!((obs.u, obs.v), (d.u, d.v));
    }

    #[test]
    fn crossing_bird_does_not_take_over() {
        let s = TrackingSettings::default();
        let mut tr = Tracker::new(&s);
        for k in 0..30 {
            tr.update(k * DT, k as u64, &[drone_at(k)]);
        }
        let id = tr.primary().unwrap().id;
        // A bird flies down through the drone's path at 600 px/s with beating wings; at
        // frames 40–42 it is on top of the drone and the detector sees one merged blob.
        for k in 30..60 {
            let d = drone_at(k);
            let bu = d.u;
            let bv = 300.0 - 24.0 * (41 - k) as f64;
            let wing = 150.0 * (1.0 + 0.8 * (k as f64 * 1.3).sin());
            let blobs = if (40..=42).contains(&k) {
                vec![blob(
                    (d.u * 400.0 + bu * wing) / (400.0 + wing),
                    (d.v * 400.0 + bv * wing) / (400.0 + wing),
                    400.0 + wing,
                )]
            } else {
                vec![d, blob(bu, bv, wing)]
            };
            let obs = tr.update(k * DT, k as u64, &blobs);
            if let Some(o) = obs {
                assert_eq!(o.track, id, "frame {k}");
                if !(40..=42).contains(&k) {
                    assert!(
                        (o.u - d.u).abs() < 1e-9 && (o.v - d.v).abs() < 1e-9,
                        "frame {k}: followed the bird"
                    );
                }
            } else {
                assert!((39..=43).contains(&k), "frame {k}: lost the drone");
            }
        }
        assert_eq!(tr.primary().unwrap().id, id);
    }

    #[test]
    fn short_occlusion_keeps_the_track_long_one_drops_it() {
        let s = TrackingSettings::default();
        let mut tr = Tracker::new(&s);
        for k in 0..30 {
            tr.update(k * DT, k as u64, &[drone_at(k)]);
        }
        let id = tr.primary().unwrap().id;
        for k in 30..30 + s.max_misses as i64 {
            assert!(tr.update(k * DT, k as u64, &[]).is_none());
        }
        // Re-acquired by the same track after coasting; rows resume after the probation.
        let k = 30 + s.max_misses as i64;
        for j in 0..s.probation_hits as i64 - 1 {
            assert!(tr
                .update((k + j) * DT, (k + j) as u64, &[drone_at(k + j)])
                .is_none());
            assert_eq!(tr.primary().unwrap().id, id);
        }
        let k = k + s.probation_hits as i64 - 1;
        let obs = tr.update(k * DT, k as u64, &[drone_at(k)]).unwrap();
        assert_eq!(obs.track, id);
        for j in 1..=s.max_misses as i64 + 1 {
            tr.update((k + j) * DT, (k + j) as u64, &[]);
        }
        assert!(tr.primary().is_none());
    }

    #[test]
    fn fragments_inside_the_predicted_box_are_one_measurement() {
        let s = TrackingSettings::default();
        let mut tr = Tracker::new(&s);
        for k in 0..20 {
            tr.update(k * DT, k as u64, &[drone_at(k)]);
        }
        // A post hides the middle of the drone: two halves, each too small alone.
        let d = drone_at(20);
        let mut left = blob(d.u - 6.0, d.v, 170.0);
        let mut right = blob(d.u + 6.0, d.v, 170.0);
        left.x = d.x;
        left.w = d.w / 2 - 1;
        right.x = d.x + d.w / 2 + 1;
        right.w = d.w / 2 - 1;
        let obs = tr.update(20 * DT, 20, &[left, right]).unwrap();
        assert!(
            (obs.u - d.u).abs() < 1e-9 && (obs.area - 340.0).abs() < 1e-9,
            "{obs:?}"
        );
        assert_eq!(obs.w, right.x + right.w - left.x);
    }

    /// Drone hidden behind a post for frames 30..46; a bird of the same size crosses 5 px
    /// from the drone's predicted spot at frame 37 at 500 px/s. Returns the rows on the bird.
    fn rows_on_bird(s: &TrackingSettings) -> usize {
        let mut tr = Tracker::new(s);
        for k in 0..30 {
            tr.update(k * DT, k as u64, &[drone_at(k)]);
        }
        let id = tr.primary().unwrap().id;
        let mut on_bird = 0;
        for k in 30..70 {
            let bird = blob(208.0 + 20.0 * (k - 30) as f64, 305.0, 400.0);
            let mut blobs = vec![bird];
            if k >= 46 {
                blobs.push(drone_at(k));
            }
            if let Some(o) = tr.update(k * DT, k as u64, &blobs) {
                assert_eq!(o.track, id);
                if (o.v - drone_at(k).v).abs() > 1e-9 {
                    on_bird += 1;
                }
            }
        }
        on_bird
    }

    #[test]
    fn bird_passing_where_the_drone_vanished_is_not_taken_for_it() {
        assert_eq!(rows_on_bird(&TrackingSettings::default()), 0);
        // Without the probation the same scene does follow the bird: the test bites.
        let no_probation = TrackingSettings {
            probation_after_misses: 1000,
            ..Default::default()
        };
        assert!(rows_on_bird(&no_probation) > 0);
    }

    #[test]
    fn flickering_blob_never_becomes_primary() {
        let s = TrackingSettings::default();
        let mut tr = Tracker::new(&s);
        for k in 0..100 {
            let area = if k % 2 == 0 { 100.0 } else { 150.0 };
            assert!(tr
                .update(k * DT, k as u64, &[blob(500.0, 500.0, area)])
                .is_none());
        }
        assert!(tr.tracks()[0].confirmed);
        assert!(tr.primary().is_none());
    }

    #[test]
    fn protect_region_covers_the_next_position() {
        let s = TrackingSettings::default();
        let mut tr = Tracker::new(&s);
        for k in 0..20 {
            tr.update(k * DT, k as u64, &[drone_at(k)]);
        }
        let r = tr.protect_regions()[0];
        let next = drone_at(20);
        assert!(
            r.x as f64 <= next.x as f64 && (r.x + r.w) as f64 >= (next.x + next.w) as f64,
            "{r:?} {next:?}"
        );
        assert!(r.y as f64 <= next.y as f64 && (r.y + r.h) as f64 >= (next.y + next.h) as f64);
    }
}
