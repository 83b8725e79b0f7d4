//! Time alignment of a separately recorded video with a telemetry log (`--align auto`).
//!
//! A static pinhole camera maps every true position to its image point through one projection
//! matrix. Label the tracked image points with the telemetry positions at a trial clock offset
//! and fit that matrix: at the true offset a single camera explains every pair and the
//! reprojection error drops to the noise of track and labels; at a wrong one the positions
//! slide along the trajectory and no camera fits.
//!
//! A flight pattern repeats itself (survey legs, climbs at three heights), so the residual
//! has several deep minima over a wide search, and a general 3×4 matrix fits a wrongly
//! labelled leg by not being a camera at all. The search therefore
//! 1. scans the whole window and keeps every local minimum among offsets that label a
//!    comparable share of the track ([`fit`] explains why the share matters);
//! 2. refines each minimum with the full robust fit;
//! 3. fits each a camera with square pixels and no skew, and accepts the best only if that
//!    camera is plausible, most frames fit it within the noise the track and the labels
//!    carry, and no other minimum comes close — otherwise it refuses;
//! 4. places the best with the square-pixel camera and reads its σ from that residual's
//!    curvature, inflated for the correlation of neighbouring frames' errors (they share
//!    their label errors, so the curvature alone claims milliseconds where the data hold
//!    tens of them).
//!
//! Pure: the caller supplies the track and a label lookup.

mod fit;
mod physical;
#[cfg(test)]
mod tests;

use nalgebra::{Vector2, Vector3};

pub use fit::INLIER_SIGMAS;
use fit::{trial, CameraKind, Trial, TrialInput};

/// Result of an alignment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Alignment {
    /// Add this to a video time (s) to get the log time (s).
    pub offset_s: f64,
    /// Standard deviation of `offset_s`, seconds (residual curvature with the frames' error
    /// correlation).
    pub sigma_s: f64,
    /// RMS reprojection error at the offset over every labelled frame, pixels.
    pub rms_px: f64,
    /// Robust (median-radius) reprojection σ at the offset, pixels.
    pub robust_px: f64,
    /// The track's own frame-to-frame jitter, pixels (1σ per axis).
    pub track_noise_px: f64,
    /// Share of labelled frames within [`INLIER_SIGMAS`] of their expected error.
    pub inlier_share: f64,
    /// Frames with a label at the offset that the fit used.
    pub frames: usize,
    /// Independent looks those frames hold: frames over their errors' autocorrelation time.
    pub looks: f64,
    /// The next best minimum of the search: its offset (s) and inlier share (it fails the
    /// quality test, or its errors are more than twice the offset's).
    pub runner_up: Option<(f64, f64)>,
}

/// Why no offset could be found, or why the one found is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AlignError {
    #[error("only {0} tracked frames: need at least 50 to align video and telemetry")]
    TooFewFrames(usize),
    #[error(
        "only {moving} of {frames} tracked frames move in the image (the rest sit on one spot, \
         where the tracker held something still or the drone hovered): need at least 50 to \
         align video and telemetry"
    )]
    TooStill { moving: usize, frames: usize },
    #[error(
        "no offset in {0:.1} .. {1:.1} s gives at least 50 labelled frames: do the video and the log overlap?"
    )]
    NoOverlap(f64, f64),
    #[error(
        "the offset is pinned only to ±{0:.3} s (1σ; at most ±0.020 s is used): the drone moved \
         too little or too smoothly for its image track to time it; fly the survey with its \
         turns in view, or give --video-start or --time-offset"
    )]
    Unobservable(f64),
    #[error(
        "no offset in the search makes one camera explain the track: the best, {offset_s:.2} s, \
         fits {inliers:.0} % of {frames} frames within the track's and the labels' noise \
         ({noise_px:.1} px jitter; reprojection {robust_px:.1} px){why}; is the video of this \
         flight and the tracker on the drone? give --video-start or --time-offset"
    )]
    PoorFit {
        offset_s: f64,
        inliers: f64,
        frames: usize,
        noise_px: f64,
        robust_px: f64,
        why: String,
    },
    #[error(
        "the {frames} frames that fit the best offset hold only {looks:.0} independent looks \
         (their errors wander together; a camera and a clock need at least 10, one per \
         unknown): track the drone through more of the survey, or give --video-start"
    )]
    TooFewLooks { looks: f64, frames: usize },
    #[error(
        "two offsets explain the track almost equally well, {best_s:.2} s ({best:.0} % inliers) \
         and {other_s:.2} s ({other:.0} %): the flight repeats itself; narrow --align-window \
         around a --video-start you trust to better than {half_gap:.0} s"
    )]
    Ambiguous {
        best_s: f64,
        best: f64,
        other_s: f64,
        other: f64,
        half_gap: f64,
    },
}

/// One tracked frame: video time (s) and image position (px).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackPoint {
    pub t_s: f64,
    pub uv: Vector2<f64>,
}

/// What the search needs besides the track and the labels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignParams {
    /// Offsets searched, seconds (log time − video time).
    pub search: (f64, f64),
    /// Scan step, seconds: a fraction of the time in which the drone moves a few metres.
    pub coarse_step_s: f64,
    /// Image size, pixels, when known.
    pub image: Option<(u32, u32)>,
    /// Position accuracy of the labels, metres (1σ per axis): the training gate's
    /// accuracy bound plus what separates the blob's centroid from the logged position.
    pub label_sigma_m: f64,
}

const MIN_FRAMES: usize = 50;
const MAX_FRAMES: usize = 1500;
/// Frames of the scan.
const SCAN_FRAMES: usize = 500;
/// A candidate offset must label at least this share of the frames the best-overlapping
/// offset labels.
const MIN_OVERLAP_SHARE: f64 = 0.5;
/// Local minima refined per search.
const MAX_CANDIDATES: usize = 6;
/// Levenberg–Marquardt iterations of the general fit in the scan and the refinement.
const LM_SCAN: usize = 3;
const LM_REFINE: usize = 10;
/// At least this share of the labelled frames must fit within the noise at the offset.
const MIN_INLIER_SHARE: f64 = 0.5;
/// Another minimum that would itself pass the quality test and whose truncated mean square
/// is within this factor of the best's (errors within 2× of the best's) leaves the offset
/// ambiguous.
const AMBIGUITY_COST_RATIO: f64 = 4.0;
/// Used when the track has too few close frame triples to measure its jitter, pixels.
const FALLBACK_TRACK_NOISE_PX: f64 = 1.0;
/// Floor of the measured jitter, pixels (a centroid is never sharper than this is reliable).
const MIN_TRACK_NOISE_PX: f64 = 0.3;

/// Find the offset in `params.search` at which the track and the labels agree on one camera,
/// or say why there is none to trust.
pub fn estimate_offset(
    track: &[TrackPoint],
    labels: &dyn Fn(f64) -> Option<Vector3<f64>>,
    params: AlignParams,
) -> Result<Alignment, AlignError> {
    let (thin, noise) = usable_track(track)?;
    let input = TrialInput {
        track: &thin,
        labels,
        image: params.image,
        track_noise_px: noise,
        label_sigma_m: params.label_sigma_m,
    };
    let (lo, hi) = (
        params.search.0.min(params.search.1),
        params.search.0.max(params.search.1),
    );
    let step = params.coarse_step_s;
    // The scan only has to find the basins: a third of the frames do.
    let sparse: Vec<TrackPoint> = thin
        .iter()
        .step_by(thin.len().div_ceil(SCAN_FRAMES))
        .copied()
        .collect();
    let scan_input = TrialInput {
        track: &sparse,
        ..input
    };
    let candidates = scan(&scan_input, lo, hi, step).ok_or(AlignError::NoOverlap(lo, hi))?;
    let refined = refine_minima(&input, &candidates, step);
    let first = refined.first().ok_or(AlignError::NoOverlap(lo, hi))?;
    let best = walk_downhill(&input, first.clone(), step);
    let runner_up = refined
        .iter()
        .skip(1)
        .find(|t| (t.offset_s - best.offset_s).abs() > step)
        .cloned();
    let looks = check_best(&best, &refined, noise, step)?;
    let sigma_s = offset_sigma(&input, &best, step);
    if !sigma_s.is_finite() || sigma_s > MAX_SIGMA_S {
        return Err(AlignError::Unobservable(sigma_s));
    }
    Ok(Alignment {
        offset_s: best.offset_s,
        sigma_s,
        rms_px: best.rms_px,
        robust_px: best.robust_px,
        track_noise_px: noise,
        inlier_share: best.inlier_share,
        frames: best.n,
        looks,
        runner_up: runner_up.map(|r| (r.offset_s, r.inlier_share)),
    })
}

/// The moving frames of `track`, evenly thinned to at most [`MAX_FRAMES`] (each fit stays
/// cheap and the scan affordable), and the track's measured jitter, pixels.
fn usable_track(track: &[TrackPoint]) -> Result<(Vec<TrackPoint>, f64), AlignError> {
    if track.len() < MIN_FRAMES {
        return Err(AlignError::TooFewFrames(track.len()));
    }
    let all = track.len();
    let track = &fit::moving(track)[..];
    if track.len() < MIN_FRAMES {
        return Err(AlignError::TooStill {
            moving: track.len(),
            frames: all,
        });
    }
    let noise = fit::track_noise_px(track)
        .unwrap_or(FALLBACK_TRACK_NOISE_PX)
        .max(MIN_TRACK_NOISE_PX);
    let stride = track.len().div_ceil(MAX_FRAMES);
    Ok((track.iter().step_by(stride).copied().collect(), noise))
}

/// Each scan minimum refined under the general camera and judged under the square-pixel one:
/// real cameras first, then the smallest truncated residual.
fn refine_minima(input: &TrialInput, candidates: &[f64], step: f64) -> Vec<Trial> {
    let mut refined: Vec<Trial> = candidates
        .iter()
        .filter_map(|&c| {
            // To 5 ms: the square-pixel walk places the winner finer.
            let off = refine(input, GENERAL, c - step, c + step, 5e-3);
            trial(input, off, CameraKind::SquarePixels, MIN_FRAMES)
        })
        .collect();
    refined.sort_by(|a, b| {
        (a.unphysical.is_some(), a.truncated_z2)
            .partial_cmp(&(b.unphysical.is_some(), b.truncated_z2))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    refined
}

/// The general matrix leaves the minimum loose (it absorbs part of any slide); the
/// square-pixel camera, which does not, places it. It may lie beyond the bracket: walk
/// downhill from `best` until the minimum is inside it.
fn walk_downhill(input: &TrialInput, mut best: Trial, step: f64) -> Trial {
    for _ in 0..MAX_WALKS {
        let start = best.camera.clone();
        let from = CameraKind::SquareFrom(&start);
        let off = refine(
            input,
            from,
            best.offset_s - step,
            best.offset_s + step,
            2e-3,
        );
        match trial(input, off, from, MIN_FRAMES) {
            Some(t) if t.truncated_z2 < best.truncated_z2 => {
                let at_edge = (t.offset_s - best.offset_s).abs() > 0.9 * step;
                best = t;
                if !at_edge {
                    break;
                }
            }
            _ => break,
        }
    }
    best
}

/// The refusals that look at the winner and its rivals: a poor or unphysical fit, another
/// minimum as good, too few independent looks. Returns the number of looks.
fn check_best(best: &Trial, refined: &[Trial], noise: f64, step: f64) -> Result<f64, AlignError> {
    if best.unphysical.is_some() || best.inlier_share < MIN_INLIER_SHARE {
        return Err(AlignError::PoorFit {
            offset_s: best.offset_s,
            inliers: 100.0 * best.inlier_share,
            frames: best.n,
            noise_px: noise,
            robust_px: best.robust_px,
            why: best
                .unphysical
                .as_ref()
                .map(|w| format!("; its camera is not a real one: {w}"))
                .unwrap_or_default(),
        });
    }
    // Every other minimum, not only the next best: one that fails the test may hide one
    // behind it that passes.
    let rival = refined.iter().find(|r| {
        (r.offset_s - best.offset_s).abs() > step
            && r.unphysical.is_none()
            && r.inlier_share >= MIN_INLIER_SHARE
            && r.truncated_z2 < AMBIGUITY_COST_RATIO * best.truncated_z2
    });
    if let Some(r) = rival {
        return Err(AlignError::Ambiguous {
            best_s: best.offset_s,
            best: 100.0 * best.inlier_share,
            other_s: r.offset_s,
            other: 100.0 * r.inlier_share,
            half_gap: (0.5 * (r.offset_s - best.offset_s).abs()).max(step),
        });
    }
    let looks = best.n as f64 / best.tau_frames;
    if looks < MIN_LOOKS {
        return Err(AlignError::TooFewLooks {
            looks,
            frames: best.n,
        });
    }
    Ok(looks)
}

/// The scan: every local minimum of the truncated residual over the window, best first,
/// among offsets labelling a comparable share of the track. `None` when no offset labels
/// enough frames.
fn scan(input: &TrialInput, lo: f64, hi: f64, step: f64) -> Option<Vec<f64>> {
    let steps = (((hi - lo) / step).ceil() as usize).max(1);
    let grid: Vec<(f64, Option<Trial>)> = (0..=steps)
        .map(|i| {
            let off = lo + (hi - lo) * i as f64 / steps as f64;
            (
                off,
                trial(input, off, CameraKind::General { lm: LM_SCAN }, MIN_FRAMES),
            )
        })
        .collect();
    let n_max = grid
        .iter()
        .filter_map(|(_, t)| t.as_ref().map(|t| t.n))
        .max()?;
    let min_n = ((MIN_OVERLAP_SHARE * n_max as f64).ceil() as usize).max(MIN_FRAMES);
    let cost: Vec<f64> = grid
        .iter()
        .map(|(_, t)| match t {
            Some(t) if t.n >= min_n => t.truncated_z2,
            _ => f64::INFINITY,
        })
        .collect();
    let mut minima: Vec<(f64, f64)> = (0..cost.len())
        .filter(|&i| {
            cost[i].is_finite()
                && (i == 0 || cost[i] <= cost[i - 1])
                && (i + 1 == cost.len() || cost[i] <= cost[i + 1])
        })
        .map(|i| (cost[i], grid[i].0))
        .collect();
    minima.sort_by(|a, b| a.0.total_cmp(&b.0));
    // A flat stretch yields neighbouring minima: keep one per stretch.
    let mut kept: Vec<f64> = Vec::new();
    for (_, off) in minima {
        if kept.iter().all(|k| (k - off).abs() > 1.5 * step) {
            kept.push(off);
        }
        if kept.len() == MAX_CANDIDATES {
            break;
        }
    }
    (!kept.is_empty()).then_some(kept)
}

/// Golden-section search of the truncated residual under cameras of `kind` in [a, b], to
/// `tol_s`.
fn refine(input: &TrialInput, kind: CameraKind<'_>, mut a: f64, mut b: f64, tol_s: f64) -> f64 {
    let f = |off: f64| {
        trial(input, off, kind, MIN_FRAMES)
            .map(|t| t.truncated_z2)
            .unwrap_or(f64::INFINITY)
    };
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let mut x1 = b - g * (b - a);
    let mut x2 = a + g * (b - a);
    let (mut f1, mut f2) = (f(x1), f(x2));
    while b - a > tol_s {
        if f1 <= f2 {
            b = x2;
            x2 = x1;
            f2 = f1;
            x1 = b - g * (b - a);
            f1 = f(x1);
        } else {
            a = x1;
            x1 = x2;
            f1 = f2;
            x2 = a + g * (b - a);
            f2 = f(x2);
        }
    }
    0.5 * (a + b)
}

/// σ of the offset, seconds: the curvature of the square-pixel residual Σz² at the minimum
/// (var = 2 s² / S'', s² the residual variance per degree of freedom), times the frames'
/// integrated autocorrelation time: GNSS labels carry their errors for seconds, and without
/// it the curvature claims milliseconds from what are a few independent looks. Infinite
/// when the curvature is not positive.
fn offset_sigma(input: &TrialInput, best: &Trial, step: f64) -> f64 {
    let h = (step / 4.0).max(0.01);
    let sum = |t: &Trial| t.truncated_z2 * t.n as f64;
    let at = |off: f64| trial(input, off, CameraKind::SquareFrom(&best.camera), MIN_FRAMES);
    let (Some(m), Some(p)) = (at(best.offset_s - h), at(best.offset_s + h)) else {
        return f64::INFINITY;
    };
    // Put the three sums on the best's frame count.
    let scale = |t: &Trial| sum(t) * best.n as f64 / t.n as f64;
    let curv = (scale(&m) + scale(&p) - 2.0 * sum(best)) / (h * h);
    if curv <= 0.0 {
        return f64::INFINITY;
    }
    let dof = (2 * best.n).saturating_sub(SQUARE_CAMERA_DOF).max(1) as f64;
    let s2 = sum(best) / dof;
    (2.0 * s2 / curv * best.tau_frames).sqrt()
}

/// Fewest independent looks an accepted offset rests on: one per unknown (the camera's nine
/// and the offset), the least that determines them. Fewer, and a camera fits a short or
/// slowly wandering stretch of track at several offsets equally well.
const MIN_LOOKS: f64 = (SQUARE_CAMERA_DOF + 1) as f64;
/// Degrees of freedom of the square-pixel camera: focal length, principal point, rotation,
/// centre.
const SQUARE_CAMERA_DOF: usize = 9;
/// Largest σ of an offset that is reported, seconds: at survey speed (8 m/s) 20 ms moves a
/// label by 0.16 m, about the labels' own accuracy; a looser offset would label the training
/// worse than the GNSS gate allows, so it is refused instead (2σ = the 40 ms a site must meet).
const MAX_SIGMA_S: f64 = 0.020;
/// Bracket moves of the square-pixel refinement (each one step).
const MAX_WALKS: usize = 12;
const GENERAL: CameraKind = CameraKind::General { lm: LM_REFINE };
