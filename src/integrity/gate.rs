//! The integrity gate: may this estimate go to the EKF? Pure; time comes with the inputs.
//!
//! Every estimate of the regressor passes here before the smoother and the sender. The gate
//! asks questions that do not depend on the scene:
//!
//! - **Volume**: is it inside the volume the model was trained on? Beyond it σ grows; far
//!   beyond it the estimate is refused.
//! - **Shape**: do the blob's size cues (area, box width, height) agree on one range, as the
//!   drone's do within their calibrated noise?
//! - **Size**: does the blob's size fit the range the estimate puts it at? The regressor's
//!   prior on the training volume pulls a far, small blob (a bird behind the drone) onto the
//!   volume's wall; its size then says it is farther than the estimate. And does it fit the
//!   range where the drone can be (the reference below, carried forward)?
//! - **Height**: does its height agree with the vehicle's own (barometric, valid without
//!   GNSS)?
//! - **Motion**: for the trusted track, can the vehicle have flown there from where the
//!   track was? For any other track, or after a gap: is it where the drone can be (the
//!   trusted track carried forward, the last good GNSS position, the vehicle's own estimate)?
//!   A new track must agree `prove_frames` times in a row before anything is sent, and then
//!   its σ starts inflated.
//!
//! A refused estimate sends nothing and does not move the reference: a bird that took the
//! primary track is measured against where the drone was going, not against itself.

use nalgebra::Vector3;
use serde::Serialize;

use super::reference::{tightest, Kinematics, Prediction, Reference, ReferenceKind};
use super::settings::IntegritySettings;
use crate::regress::metrics::normal_two_sided_tail;

/// Why an estimate was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Refusal {
    /// Outside the trained volume by more than `volume_margin_m`.
    Volume,
    /// Its size cues disagree as the drone's never do: not the drone's shape (a crown, a
    /// bird's spread wings), or the drone merged with something.
    Shape,
    /// The blob's size puts it at another range than the estimate, or than where the drone
    /// can be.
    Size,
    /// Its height disagrees with the vehicle's own.
    Height,
    /// The trusted track jumped further than the vehicle can fly.
    Motion,
    /// A new track (or one back from a gap) is not where the drone can be.
    Prior,
    /// A new track agrees, but not yet `prove_frames` times.
    Proving,
    /// Nothing known about where the drone is: no trusted track, no GNSS position, no
    /// vehicle estimate.
    NoReference,
}

impl Refusal {
    /// Every reason, in the order the status line lists them.
    pub const ALL: [Refusal; 8] = [
        Refusal::Volume,
        Refusal::Shape,
        Refusal::Size,
        Refusal::Height,
        Refusal::Motion,
        Refusal::Prior,
        Refusal::Proving,
        Refusal::NoReference,
    ];

    /// Short name.
    pub fn name(self) -> &'static str {
        match self {
            Refusal::Volume => "volume",
            Refusal::Shape => "shape",
            Refusal::Size => "size",
            Refusal::Height => "height",
            Refusal::Motion => "motion",
            Refusal::Prior => "prior",
            Refusal::Proving => "proving",
            Refusal::NoReference => "no-reference",
        }
    }
}

/// Refusals so far, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct RefusalCounts {
    pub volume: u64,
    pub shape: u64,
    pub size: u64,
    pub height: u64,
    pub motion: u64,
    pub prior: u64,
    pub proving: u64,
    pub no_reference: u64,
}

impl RefusalCounts {
    /// The count of `r`.
    pub fn get(&self, r: Refusal) -> u64 {
        match r {
            Refusal::Volume => self.volume,
            Refusal::Shape => self.shape,
            Refusal::Size => self.size,
            Refusal::Height => self.height,
            Refusal::Motion => self.motion,
            Refusal::Prior => self.prior,
            Refusal::Proving => self.proving,
            Refusal::NoReference => self.no_reference,
        }
    }

    fn add(&mut self, r: Refusal) {
        let c = match r {
            Refusal::Volume => &mut self.volume,
            Refusal::Shape => &mut self.shape,
            Refusal::Size => &mut self.size,
            Refusal::Height => &mut self.height,
            Refusal::Motion => &mut self.motion,
            Refusal::Prior => &mut self.prior,
            Refusal::Proving => &mut self.proving,
            Refusal::NoReference => &mut self.no_reference,
        };
        *c += 1;
    }

    /// All refusals.
    pub fn total(&self) -> u64 {
        Refusal::ALL.iter().map(|&r| self.get(r)).sum()
    }

    /// "motion 3, prior 12" (reasons with a count only; "none" when empty).
    pub fn summary(&self) -> String {
        let parts: Vec<String> = Refusal::ALL
            .iter()
            .filter(|&&r| self.get(r) > 0)
            .map(|&r| format!("{} {}", r.name(), self.get(r)))
            .collect();
        if parts.is_empty() {
            "none".into()
        } else {
            parts.join(", ")
        }
    }
}

/// The vehicle's own height, site NED down (m), and when it was reported (µs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeightFix {
    pub t_us: i64,
    pub down_m: f64,
}

/// What the gate knows besides the estimate.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct GateContext {
    pub height: Option<HeightFix>,
    /// The vehicle's last position while GNSS was good.
    pub gnss: Option<Reference>,
    /// The vehicle's own current estimate.
    pub vehicle: Option<Reference>,
}

/// One estimate to judge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateInput {
    /// Capture time, µs.
    pub t_us: i64,
    pub track: u64,
    /// The regressor's estimate, site NED (m), and its σ.
    pub position: Vector3<f64>,
    pub sigma_m: Vector3<f64>,
    /// ln range from the blob's size alone and its σ, and ln of the estimate's range.
    pub size: Option<SizeFit>,
    /// Distance outside the trained volume, metres (0 inside).
    pub outside_volume_m: Option<f64>,
}

/// The blob's size against the estimate's range, and against where the drone can be.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SizeFit {
    /// ln of the range (m) the blob's size alone gives, and its σ (ln units) widened by
    /// the size cues' disagreement.
    pub ln_range_size: f64,
    pub sigma_ln: f64,
    /// σ of `ln_range_size` from the size model's calibrated noise alone: how well a blob
    /// of the drone's shape gives its range (ln units).
    pub sigma_ln_drone: f64,
    /// χ² of the size cues (area, width, height) about their fused range, and its degrees
    /// of freedom (0: one cue, nothing to compare).
    pub cue_chi2: f64,
    pub cue_dof: usize,
    /// ln of the estimate's range, metres.
    pub ln_range_estimate: f64,
    /// The camera's centre, site NED (m): ranges are measured from it.
    pub camera_m: Vector3<f64>,
}

impl SizeFit {
    /// Whether the size cues agree with each other as the drone's would, at `gate` σ: the
    /// drone's area and its box's width say the same range within their calibrated noise
    /// whatever the range; a tree crown as tall as it is wide, where the drone is flat,
    /// or the drone merged with the crown, does not.
    pub fn shaped_like_the_drone(&self, gate: f64) -> bool {
        self.cue_dof == 0 || self.cue_chi2 <= chi2_threshold(gate, self.cue_dof)
    }

    /// Whether the size-only range can be the range of `p` (the drone carried forward):
    /// within `gate` σ of the prediction along the line of sight plus the reach, widened by
    /// `gate` σ of the drone's own size noise.
    ///
    /// The regressor reads range mostly from the blob's size, so an estimate's range always
    /// agrees with its own blob; only a range known without the frame at hand can tell that
    /// the blob has the wrong size to be the drone. A crown twice the drone's area that the
    /// track slid onto while the drone was hidden reads as a drone at 0.7× the range, and
    /// each such estimate, admitted by its own wide radial σ, drags the smoothed track a
    /// little further off.
    pub fn fits(&self, p: &Prediction, gate: f64) -> bool {
        let los = p.position - self.camera_m;
        let range = los.norm();
        if range.is_nan() || range <= 0.0 {
            return true;
        }
        let sigma_along = (los / range).component_mul(&p.sigma_m).norm();
        let slack = gate * sigma_along + p.reach_m;
        let hi = (range + slack).ln() + gate * self.sigma_ln_drone;
        let lo = if range > slack {
            (range - slack).ln() - gate * self.sigma_ln_drone
        } else {
            f64::NEG_INFINITY
        };
        (lo..=hi).contains(&self.ln_range_size)
    }
}

/// The χ² (with `dof` degrees of freedom, 1 or 2) exceeded as rarely as a normal variable
/// exceeds ±`gate` σ.
fn chi2_threshold(gate: f64, dof: usize) -> f64 {
    match dof {
        1 => gate * gate,
        // χ²₂ survival is exp(−x/2).
        _ => -2.0 * normal_two_sided_tail(gate).ln(),
    }
}

/// The gate's verdict.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Send it, with σ multiplied by `sigma_scale` (≥ 1, per axis).
    Accept {
        sigma_scale: Vector3<f64>,
    },
    Refuse(Refusal),
}

#[derive(Debug, Clone, Copy)]
struct Trusted {
    track: u64,
    reference: Reference,
    last_accepted_us: i64,
    proven_us: i64,
    /// Recent mean squared innovation of each axis in units of its σ (1 when σ means what
    /// it says), and when it was last updated, µs.
    nis: Vector3<f64>,
    nis_us: i64,
}

/// Time constant of the innovation average that scales σ, seconds: a segmentation burst
/// (the drone merging with a tree crown, a bird across it) lasts a fraction of a second to
/// seconds.
const INNOVATION_WINDOW_S: f64 = 1.0;
/// One frame's squared innovation counts at most this much (one wild frame is refused, not
/// allowed to blow σ up for a second).
const INNOVATION_CAP: f64 = 16.0;

#[derive(Debug, Clone, Copy)]
struct Probation {
    track: u64,
    hits: u32,
}

/// The integrity gate's state.
#[derive(Debug, Clone)]
pub struct IntegrityGate {
    s: IntegritySettings,
    kin: Kinematics,
    trusted: Option<Trusted>,
    probation: Option<Probation>,
    counts: RefusalCounts,
}

impl IntegrityGate {
    /// A gate that trusts nothing yet.
    pub fn new(s: &IntegritySettings) -> IntegrityGate {
        IntegrityGate {
            kin: Kinematics {
                max_speed_mps: s.max_speed_mps,
                max_accel_mps2: s.max_accel_mps2,
            },
            s: s.clone(),
            trusted: None,
            probation: None,
            counts: RefusalCounts::default(),
        }
    }

    /// The settings it judges with.
    pub fn settings(&self) -> &IntegritySettings {
        &self.s
    }

    /// Refusals so far.
    pub fn counts(&self) -> RefusalCounts {
        self.counts
    }

    /// The track whose estimates are trusted, if any.
    pub fn trusted_track(&self) -> Option<u64> {
        self.trusted.map(|t| t.track)
    }

    /// Where the drone is expected at `t_us`: the tightest of the trusted track carried
    /// forward and the references in `ctx`.
    pub fn expected(&self, t_us: i64, ctx: &GateContext) -> Option<Prediction> {
        let own = self.trusted.map(|t| t.reference);
        tightest(
            own.into_iter().chain(ctx.gnss).chain(ctx.vehicle),
            t_us,
            &self.kin,
            self.s.gate_sigmas,
        )
    }

    /// Whether EKF3 may be handed `position` (site NED, m, captured at `t_us`) to reset to:
    /// horizontally within `gate_sigmas` of the vehicle's own estimate's σ (plus how far it
    /// can have flown off its prediction), whatever the estimate's own σ. True when the
    /// vehicle's estimate is unknown.
    ///
    /// The reset after a source switch (or a position timeout) has no gate: the vehicle's
    /// position becomes the sample's. A sample far from a vehicle that was on GNSS seconds
    /// ago is the likelier one to be wrong, and an honest wide σ does not make the jump
    /// smaller (seen: a first estimate 12 m off with σ 9.6 m moved the vehicle's estimate
    /// 13 m). The vehicle's σ grows by `ekf_drift_mps` while it dead-reckons, so the bound
    /// opens as its own position ages.
    pub fn fits_reset(&self, t_us: i64, position: &Vector3<f64>, ctx: &GateContext) -> bool {
        let Some(v) = ctx.vehicle else {
            return true;
        };
        let p = v.predict(t_us, &self.kin);
        let off = (position - p.position).xy().norm();
        off <= self.s.gate_sigmas * p.sigma_m.x.max(p.sigma_m.y) + p.reach_m
    }

    /// Judge `x`.
    pub fn check(&mut self, x: &GateInput, ctx: &GateContext) -> Verdict {
        let v = self.judge(x, ctx);
        if let Verdict::Refuse(r) = v {
            self.counts.add(r);
        }
        v
    }

    fn judge(&mut self, x: &GateInput, ctx: &GateContext) -> Verdict {
        let g = self.s.gate_sigmas;
        let mut scale = 1.0;
        if let Some(out) = x.outside_volume_m {
            if out > self.s.volume_margin_m {
                return Verdict::Refuse(Refusal::Volume);
            }
            scale *= 1.0 + out / self.s.volume_margin_m;
        }
        if let Some(f) = x.size {
            if !f.shaped_like_the_drone(g) {
                return Verdict::Refuse(Refusal::Shape);
            }
            if (f.ln_range_size - f.ln_range_estimate).abs() > g * f.sigma_ln {
                return Verdict::Refuse(Refusal::Size);
            }
        }
        let max_age_us = (self.s.height_max_age_s * 1e6) as i64;
        if let Some(h) = ctx.height.filter(|h| (x.t_us - h.t_us).abs() <= max_age_us) {
            let sd = x.sigma_m.z.hypot(self.s.height_sigma_m);
            if (x.position.z - h.down_m).abs() > g * sd {
                return Verdict::Refuse(Refusal::Height);
            }
        }
        let timeout_us = (self.s.trust_timeout_s * 1e6) as i64;
        let continuing = self
            .trusted
            .filter(|t| t.track == x.track && x.t_us - t.last_accepted_us <= timeout_us);
        if let Some(t) = continuing {
            let p = t.reference.predict(x.t_us, &self.kin);
            let nis = self.note_innovation(&p, x);
            if !p.admits(&x.position, &x.sigma_m, g) {
                return Verdict::Refuse(Refusal::Motion);
            }
            if x.size.is_some_and(|f| !f.fits(&p, g)) {
                return Verdict::Refuse(Refusal::Size);
            }
            // While GNSS is good its position is independent of the camera: a track that
            // drifted onto something else is refused however smoothly it moved there.
            let fresh_gnss = ctx
                .gnss
                .filter(|r| x.t_us - r.t_us <= max_age_us)
                .map(|r| r.predict(x.t_us, &self.kin));
            if fresh_gnss.is_some_and(|r| !r.admits(&x.position, &x.sigma_m, g)) {
                return Verdict::Refuse(Refusal::Prior);
            }
            // σ means what it says: when the track's recent estimates scatter about it more
            // than their σ claims (a burst of bad segmentations), σ grows to match.
            return Verdict::Accept {
                sigma_scale: nis.map(f64::sqrt)
                    * (scale * self.acquisition_scale(t.proven_us, x.t_us)),
            };
        }
        // A new track, or the trusted one back from a gap: it must be where the drone can be.
        let Some(expected) = self.expected(x.t_us, ctx) else {
            self.probation = None;
            return Verdict::Refuse(Refusal::NoReference);
        };
        if !expected.admits(&x.position, &x.sigma_m, g) {
            self.probation = None;
            return Verdict::Refuse(Refusal::Prior);
        }
        if x.size.is_some_and(|f| !f.fits(&expected, g)) {
            self.probation = None;
            return Verdict::Refuse(Refusal::Size);
        }
        let hits = match self.probation {
            Some(p) if p.track == x.track => p.hits + 1,
            _ => 1,
        };
        self.probation = Some(Probation {
            track: x.track,
            hits,
        });
        if hits < self.s.prove_frames {
            return Verdict::Refuse(Refusal::Proving);
        }
        self.probation = None;
        self.trusted = Some(Trusted {
            track: x.track,
            reference: Reference {
                t_us: x.t_us,
                position: x.position,
                velocity: Vector3::zeros(),
                sigma_m: x.sigma_m,
                velocity_sigma_mps: Vector3::repeat(self.s.max_speed_mps),
                kind: ReferenceKind::Track(x.track),
            },
            last_accepted_us: x.t_us,
            proven_us: x.t_us,
            nis: Vector3::repeat(1.0),
            nis_us: x.t_us,
        });
        Verdict::Accept {
            sigma_scale: Vector3::repeat(scale * self.s.acquire_sigma_scale),
        }
    }

    /// Fold `x`'s innovation against `p` into the trusted track's per-axis average;
    /// returns the average (each axis at least 1).
    fn note_innovation(&mut self, p: &Prediction, x: &GateInput) -> Vector3<f64> {
        let Some(t) = self.trusted.as_mut() else {
            return Vector3::repeat(1.0);
        };
        let z2 = Vector3::from_fn(|k, _| {
            let d = x.position[k] - p.position[k];
            (d * d / (x.sigma_m[k].powi(2) + p.sigma_m[k].powi(2)).max(1e-12)).min(INNOVATION_CAP)
        });
        let dt = ((x.t_us - t.nis_us) as f64 * 1e-6).max(0.0);
        let w = 1.0 - (-dt / INNOVATION_WINDOW_S).exp();
        t.nis += (z2 - t.nis) * w;
        t.nis_us = x.t_us;
        t.nis.map(|v| v.max(1.0))
    }

    fn acquisition_scale(&self, proven_us: i64, t_us: i64) -> f64 {
        let age = (t_us - proven_us) as f64 * 1e-6;
        let left = if self.s.prove_s > 0.0 {
            (1.0 - age / self.s.prove_s).clamp(0.0, 1.0)
        } else {
            0.0
        };
        1.0 + (self.s.acquire_sigma_scale - 1.0) * left
    }

    /// An accepted estimate of `track` was smoothed to `state`: the trusted track continues
    /// from there.
    pub fn commit(&mut self, track: u64, state: Reference) {
        if let Some(t) = self.trusted.as_mut().filter(|t| t.track == track) {
            t.reference = state;
            t.last_accepted_us = state.t_us;
        }
    }
}

#[cfg(test)]
#[path = "gate_tests.rs"]
mod tests;
