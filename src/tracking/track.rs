//! One tracked object on the image plane and what happens to it in a frame: prediction, the
//! blobs it may take (gate, area, polarity, fragments), the update on a hit (with the
//! re-acquisition probation) and the miss.

use nalgebra::Vector2;

use super::kalman::Kalman2d;
use super::settings::TrackingSettings;
use crate::blobs::{Blob, PixelRect};

/// Per-frame decay of a track's held size and area.
pub const HOLD_DECAY: f64 = 0.02;
/// Centroid wobble of a silhouette with attitude, per pixel of size (1 σ) ...
const CENTROID_WOBBLE: f64 = 0.02;
/// ... beyond this size, pixels (below it the wobble is under the measurement noise).
const WOBBLE_FROM_PX: f64 = 120.0;
/// Window over which a track's recent motion is measured, µs.
pub const MOTION_WINDOW_US: i64 = 2_000_000;
/// A track whose detections agree on this much polarity (sum of signs) takes no blob of
/// the other sign. A drone that really changes sides (a bright airframe passing from sky to
/// dark trees) loses its track and is picked up again as a new one: a gap in the estimates,
/// never a position from its ghost.
pub const POLARITY_SETTLED: i32 = 3;
/// Bound of a track's polarity sum.
const POLARITY_CAP: i32 = 6;
/// A blob whose box spans this share of the track's smoothed box in both directions is the
/// whole object, whatever its area.
const WHOLE_BOX_SHARE: f64 = 0.8;
/// Fragments inside the predicted box, grown by this share of the held size and pad (px),
/// are measured together.
const FRAGMENT_BOX_SHARE: f64 = 0.35;
const FRAGMENT_BOX_PAD_PX: f64 = 3.0;
/// Fragments taken together may span at most this factor of the held size, plus the pad.
const FRAGMENT_SPAN_FACTOR: f64 = 1.6;
const FRAGMENT_SPAN_PAD_PX: f64 = 4.0;
/// Weight of a new area jump in the flicker average never falls below this.
const JITTER_MIN_WEIGHT: f64 = 0.15;
/// A re-acquired track fails its probation when its velocity turned by more than this many
/// σ of the acceleration over the coast, plus this many of its sizes.
const PROBATION_TURN_SIGMAS: f64 = 4.0;
const PROBATION_TURN_SIZES: f64 = 2.0;
/// ... or when its area flickers more than this multiple of the primary limit.
const PROBATION_FLICKER_FACTOR: f64 = 2.0;
/// Frame interval assumed for a new track, seconds (25 fps).
const FIRST_DT_S: f64 = 0.04;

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
    pub(super) last_dt: f64,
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

/// Process noise of a track: a multirotor's image acceleration scales with its image size.
fn accel_sigma(s: &TrackingSettings, size: (f64, f64)) -> f64 {
    s.accel_sigma_px_s2
        .max(s.accel_sigma_sizes_s2 * size.0.max(size.1))
}

fn inside(b: &Blob, r: &PixelRect) -> bool {
    b.x >= r.x && b.y >= r.y && b.x + b.w <= r.x + r.w && b.y + b.h <= r.y + r.h
}

/// Whether the centre of `b` lies in `r`.
pub fn centre_inside(b: &Blob, r: &PixelRect) -> bool {
    b.u >= r.x as f64 && b.v >= r.y as f64 && b.u <= (r.x + r.w) as f64 && b.v <= (r.y + r.h) as f64
}

/// Several blobs measured as one object: area-weighted centroid, summed area, joint box.
pub fn merge_blobs<'a>(blobs: impl Iterator<Item = &'a Blob>) -> Option<Blob> {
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
                    unseen_share: o.unseen_share.max(b.unseen_share),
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
    let mut b = out?;
    if b.area > 0.0 {
        b.u = su / b.area;
        b.v = sv / b.area;
        b.contrast = sc / b.area;
    }
    Some(b)
}

/// A way a track can take this frame's blobs: which blobs, measured as one, and its
/// squared Mahalanobis distance from the prediction.
pub(super) struct Association {
    pub group: Vec<usize>,
    pub blob: Blob,
    pub d2: f64,
}

impl Track {
    /// A new tentative track on blob `b` seen at `t_us`.
    pub(super) fn start(id: u64, t_us: i64, b: &Blob, s: &TrackingSettings) -> Track {
        Track {
            id,
            kf: Kalman2d::new(
                b.u,
                b.v,
                s.meas_sigma_px,
                s.init_speed_sigma_px_s,
                s.accel_sigma_px_s2,
            ),
            hits: 1,
            misses: 0,
            confirmed: s.confirm_hits <= 1,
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
            last_dt: FIRST_DT_S,
        }
    }

    /// Whether the track is re-acquiring after coasting (its measurements are held back).
    pub fn on_probation(&self) -> bool {
        self.probation.is_some()
    }

    /// Its largest smoothed box side, pixels (at least 1).
    pub fn size_px(&self) -> f64 {
        self.size.0.max(self.size.1).max(1.0)
    }

    /// Carry the filter to `t_us`.
    pub(super) fn predict(&mut self, t_us: i64, s: &TrackingSettings) {
        let dt = (t_us - self.t_us) as f64 * 1e-6;
        self.kf.set_accel_sigma(accel_sigma(s, self.size));
        // The centroid of a large silhouette shifts with attitude and yaw (arms, gear,
        // rotors turning into view) by a small fraction of its size: measurement noise
        // grows with size, or a close drone falls out of its own gate.
        self.kf.set_meas_sigma(
            s.meas_sigma_px
                .max(CENTROID_WOBBLE * (self.size.0.max(self.size.1) - WOBBLE_FROM_PX).max(0.0)),
        );
        if dt > 0.0 {
            self.hold_size.0 *= 1.0 - HOLD_DECAY;
            self.hold_size.1 *= 1.0 - HOLD_DECAY;
            self.hold_area *= 1.0 - HOLD_DECAY;
        }
        self.kf.predict(dt);
        if dt > 0.0 {
            self.last_dt = dt;
        }
        self.t_us = t_us;
        self.blob = None;
    }

    /// Not much larger than the smoothed or the last area (a drone closing in at 10 m grows
    /// faster than the smoothing follows), not much smaller than the held one (a fragment
    /// shrinking behind a post fails this; the fragments together pass). A blob as wide and
    /// as tall as the track's box is the whole drone even when its area fell fast: a
    /// quadcopter sinking through the camera's height turns its rotor discs edge-on and loses
    /// a third of its area in a quarter second; a fragment behind a post is narrower than the
    /// drone. (Single blobs only: a merged group's box can span the drone and whatever sits
    /// next to it.)
    fn plausible(&self, b: &Blob, single: bool, s: &TrackingSettings) -> bool {
        let not_grown = b.area <= s.area_ratio_max * self.area.max(self.last_blob.area);
        let not_shrunk = b.area * s.area_ratio_max >= self.hold_area.max(self.area);
        let whole = b.w as f64 >= WHOLE_BOX_SHARE * self.size.0
            && b.h as f64 >= WHOLE_BOX_SHARE * self.size.1;
        not_grown && (not_shrunk || single && whole)
    }

    /// A drone does not change sides of the background from one frame to the next; its
    /// ghost does. Where the background reference took in the drone (a hover, a turn the
    /// prediction overshot, a drone that matched its surroundings and was healed), the old
    /// place shows up as an object of the opposite sign right where the track expects its
    /// drone — taking it let a ghost hold the primary track for seconds while the drone flew on.
    fn same_side(&self, b: &Blob) -> bool {
        self.polarity.abs() < POLARITY_SETTLED
            || b.polarity == 0
            || (b.polarity as i32).signum() == self.polarity.signum()
    }

    /// Squared Mahalanobis distance of `b` from the prediction, if inside the gate.
    fn gate(&self, b: &Blob, s: &TrackingSettings) -> Option<f64> {
        if !self.same_side(b) {
            return None;
        }
        let z = Vector2::new(b.u, b.v);
        let d2 = self.kf.mahalanobis2(z);
        let near = (z - self.kf.position()).norm() <= s.min_gate_px;
        (d2 <= s.gate_chi2 || near).then_some(d2)
    }

    /// The blobs this track takes in this frame (not `taken` by a track before it): the
    /// nearest plausible of the single blobs and of the groups of blobs lying wholly inside
    /// its predicted box (fragments of one object: a drone cut in two by a post or a branch;
    /// their joint box may exceed the object by the width of what hides it).
    pub(super) fn choose(
        &self,
        blobs: &[Blob],
        taken: &[bool],
        s: &TrackingSettings,
    ) -> Option<(Vec<usize>, Blob)> {
        let mut options: Vec<Association> = Vec::new();
        for (j, b) in blobs.iter().enumerate() {
            if let (false, Some(d2)) = (taken[j], self.gate(b, s)) {
                options.push(Association {
                    group: vec![j],
                    blob: *b,
                    d2,
                });
            }
        }
        let frame_box = self.predicted_box(0.0, FRAGMENT_BOX_SHARE, FRAGMENT_BOX_PAD_PX);
        for pol in [-1i8, 0, 1] {
            let group: Vec<usize> = (0..blobs.len())
                .filter(|&k| !taken[k] && blobs[k].polarity == pol && inside(&blobs[k], &frame_box))
                .collect();
            if group.len() < 2 {
                continue;
            }
            let Some(merged) = merge_blobs(group.iter().map(|&k| &blobs[k])) else {
                continue;
            };
            let fits = merged.w as f64
                <= FRAGMENT_SPAN_FACTOR * self.hold_size.0 + FRAGMENT_SPAN_PAD_PX
                && merged.h as f64
                    <= FRAGMENT_SPAN_FACTOR * self.hold_size.1 + FRAGMENT_SPAN_PAD_PX;
            if let (true, Some(d2)) = (fits, self.gate(&merged, s)) {
                options.push(Association {
                    group,
                    blob: merged,
                    d2,
                });
            }
        }
        options.sort_by(|a, b| a.d2.total_cmp(&b.d2));
        options
            .into_iter()
            .find(|o| self.plausible(&o.blob, o.group.len() == 1, s))
            .map(|o| (o.group, o.blob))
    }

    /// Take measurement `b` at `t_us`; returns whether the track became confirmed.
    pub(super) fn hit(&mut self, t_us: i64, b: Blob, s: &TrackingSettings) -> bool {
        if self.confirmed && self.probation.is_none() && self.misses >= s.probation_after_misses {
            self.probation = Some(Probation {
                kf: self.kf.clone(),
                t_us,
                misses: self.misses,
                area: self.area,
                size: self.size,
                hold: (self.hold_size, self.hold_area),
                last_blob: self.last_blob,
                velocity: self.kf.velocity(),
                coast_s: self.misses as f64 * self.last_dt,
                hits: 0,
                jitter_sum: 0.0,
            });
        }
        let prev_area = self.last_blob.area;
        self.kf.update(Vector2::new(b.u, b.v));
        self.polarity = (self.polarity + b.polarity as i32).clamp(-POLARITY_CAP, POLARITY_CAP);
        self.hits += 1;
        self.misses = 0;
        let jump = (b.area / self.last_blob.area.max(1e-9)).ln().abs();
        let w = (1.0 / self.hits as f64).max(JITTER_MIN_WEIGHT);
        self.area_jitter += w * (jump - self.area_jitter);
        self.area += s.area_smoothing * (b.area - self.area);
        self.size.0 += s.area_smoothing * (b.w as f64 - self.size.0);
        self.size.1 += s.area_smoothing * (b.h as f64 - self.size.1);
        self.hold_size = (
            self.hold_size.0.max(self.size.0),
            self.hold_size.1.max(self.size.1),
        );
        self.hold_area = self.hold_area.max(self.area);
        self.travel = self
            .travel
            .max((b.u - self.start.0).hypot(b.v - self.start.1));
        self.window.3 = self
            .window
            .3
            .max((b.u - self.window.1).hypot(b.v - self.window.2));
        if t_us - self.window.0 >= MOTION_WINDOW_US {
            self.recent_travel = Some(self.window.3);
            self.window = (t_us, b.u, b.v, 0.0);
        }
        self.blob = Some(b);
        self.last_blob = b;
        let confirmed_now = !self.confirmed && self.hits >= s.confirm_hits;
        if confirmed_now {
            self.confirmed = true;
        }
        self.judge_probation(t_us, prev_area, &b, s);
        confirmed_now
    }

    /// A re-acquired track that turned or flickers goes back to coasting; one that kept its
    /// course for `probation_hits` measurements is reported again.
    fn judge_probation(&mut self, t_us: i64, prev_area: f64, b: &Blob, s: &TrackingSettings) {
        let Some(p) = self.probation.as_mut() else {
            return;
        };
        p.hits += 1;
        if p.hits > 1 {
            p.jitter_sum += (b.area / prev_area.max(1e-9)).ln().abs();
        }
        let elapsed = p.coast_s + (t_us - p.t_us) as f64 * 1e-6;
        let tol = PROBATION_TURN_SIGMAS * accel_sigma(s, p.size) * elapsed
            + PROBATION_TURN_SIZES * p.size.0.max(p.size.1);
        let turned = (self.kf.velocity() - p.velocity).norm() > tol;
        let flickers = p.hits > 1
            && p.jitter_sum / (p.hits - 1) as f64
                > PROBATION_FLICKER_FACTOR * s.primary_max_area_jitter;
        if turned || flickers {
            self.fail_probation(t_us);
        } else if p.hits >= s.probation_hits {
            self.probation = None;
        }
    }

    /// No measurement this frame.
    pub(super) fn miss(&mut self, t_us: i64) {
        if self.probation.is_some() {
            self.fail_probation(t_us);
        }
        self.misses += 1;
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
    pub(super) fn predicted_box(&self, dt: f64, share: f64, pad: f64) -> PixelRect {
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
