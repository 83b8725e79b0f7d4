//! One trial offset: label the track, fit one camera, and judge how well it explains the track.
//!
//! The judgement has three parts, none of them a pixel threshold of its own:
//! - **noise**: each frame's expected reprojection error, from the track's own frame-to-frame
//!   jitter and the labels' position accuracy seen through the fitted camera at that frame's
//!   depth; a frame is an inlier within [`INLIER_SIGMAS`] of it;
//! - **physics**: the verdict's camera has square pixels and no skew ([`super::physical`]),
//!   its principal point near the image and the flight in front of it; a general 3×4 matrix
//!   fits a wrongly labelled, self-similar trajectory surprisingly well by being none of these;
//! - **overlap**: fewer labelled frames make any camera fit better, so candidates are only
//!   compared when they label a comparable share of the track.

use nalgebra::{Vector2, Vector3};

use super::TrackPoint;
use crate::camera::PinholeCamera;
use crate::regress::geometric::calibrate_with;
// The training's stuck-row rule (`regress::geometric_inliers`), on pixels only.
use crate::regress::{STUCK_AFTER_S, STUCK_PIXEL_PX};

/// A frame is an inlier when its reprojection error is within this many of its expected σ
/// (radius of a 2-D Gaussian: 3.03 σ holds 99 %).
pub const INLIER_SIGMAS: f64 = 3.03;

/// Levenberg–Marquardt iterations of the general fit that starts the square-pixel one.
const LM_BEFORE_SQUARE: usize = 30;
/// The principal point may sit this far outside the image, as a share of its size
/// (cropped or decentred sensors; the DLT's scatter).
const PRINCIPAL_POINT_SLACK: f64 = 0.25;
/// Share of labelled positions that must lie in front of the fitted camera.
const MIN_IN_FRONT: f64 = 0.95;

/// A trial offset judged.
#[derive(Debug, Clone)]
pub struct Trial {
    /// Log time − video time, seconds.
    pub offset_s: f64,
    /// The fitted camera.
    pub camera: PinholeCamera,
    /// Labelled frames the fit used.
    pub n: usize,
    /// Robust (median-radius) reprojection σ, pixels.
    pub robust_px: f64,
    /// RMS reprojection error of every labelled frame, pixels.
    pub rms_px: f64,
    /// Mean of min(z², [`INLIER_SIGMAS`]²) over the labelled frames, z being a frame's
    /// reprojection error in its expected σ: a truncated quadratic, smooth near the minimum
    /// and blind to frames on a foliage blob, in which a near frame (large expected σ) and a
    /// far one weigh alike. About 2 when the noise is what it is expected to be.
    pub truncated_z2: f64,
    /// Share of labelled frames inside [`INLIER_SIGMAS`] of their expected σ.
    pub inlier_share: f64,
    /// Integrated autocorrelation time of the inlier frames' normalised residual vectors, in
    /// frames (1 + 2 Σ ρₖ, Sokal's window): label errors of a GNSS receiver wander over
    /// seconds, so neighbouring frames' errors are one error seen several times and the
    /// frames hold `n / tau` independent looks. At least 1.
    pub tau_frames: f64,
    /// `None` when the fitted matrix is a camera; otherwise why not.
    pub unphysical: Option<String>,
}

/// What a trial needs besides the offset.
#[derive(Clone, Copy)]
pub struct TrialInput<'a> {
    pub track: &'a [TrackPoint],
    pub labels: &'a dyn Fn(f64) -> Option<Vector3<f64>>,
    /// Image size, pixels, when known (the planar fit and the principal-point test need it).
    pub image: Option<(u32, u32)>,
    /// The track's own jitter, pixels (1σ per axis).
    pub track_noise_px: f64,
    /// The labels' position accuracy, metres (1σ per axis).
    pub label_sigma_m: f64,
}

/// How the camera of a trial is fitted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CameraKind<'a> {
    /// The general projection matrix with `lm` Levenberg–Marquardt iterations (the scan).
    General { lm: usize },
    /// That matrix refined to square pixels and no skew (the verdict).
    SquarePixels,
    /// A square-pixel camera refined from this one (a neighbouring offset's: the camera does
    /// not depend on the clock, so it is a close start and the fit converges in a few steps).
    SquareFrom(&'a PinholeCamera),
}

/// Fit one camera at `offset_s`; `None` when fewer than `min_frames` frames get a label or no
/// camera can be fitted.
pub fn trial(
    input: &TrialInput,
    offset_s: f64,
    kind: CameraKind<'_>,
    min_frames: usize,
) -> Option<Trial> {
    let mut uv = Vec::with_capacity(input.track.len());
    let mut xyz = Vec::with_capacity(input.track.len());
    for p in input.track {
        if let Some(x) = (input.labels)(p.t_s + offset_s) {
            uv.push(p.uv);
            xyz.push(x);
        }
    }
    if uv.len() < min_frames {
        return None;
    }
    let (w, h) = input.image.unwrap_or((0, 0));
    let square_from = |start: &PinholeCamera| {
        let keep = agreeing(start, &uv, &xyz, TRIM_SIGMAS);
        let (kuv, kxyz): (Vec<_>, Vec<_>) = keep.iter().map(|&i| (uv[i], xyz[i])).unzip();
        super::physical::fit_square_pixels(start, &kuv, &kxyz)
    };
    let cam = match kind {
        CameraKind::General { lm } => trimmed_fit(&uv, &xyz, (w, h), lm, min_frames)?,
        CameraKind::SquarePixels => square_from(&trimmed_fit(
            &uv,
            &xyz,
            (w, h),
            LM_BEFORE_SQUARE,
            min_frames,
        )?),
        CameraKind::SquareFrom(start) => square_from(start),
    };
    Some(judge(input, cam, &uv, &xyz, offset_s))
}

/// The general camera refitted on the frames within [`TRIM_SIGMAS`] robust σ of the last
/// fit, [`TRIM_ROUNDS`] times: the least-squares DLT is pulled by a third of the frames on a
/// bird or a crown, the median of its errors is not, and the refit on the agreeing frames
/// lets go of them.
fn trimmed_fit(
    uv: &[Vector2<f64>],
    xyz: &[Vector3<f64>],
    (w, h): (u32, u32),
    lm: usize,
    min_frames: usize,
) -> Option<PinholeCamera> {
    let mut cam = calibrate_with(uv, xyz, w, h, lm).ok()?.camera;
    for _ in 0..TRIM_ROUNDS {
        let keep = agreeing(&cam, uv, xyz, TRIM_SIGMAS);
        // A Gaussian spreads 1 % of frames beyond 3 σ; a refit for so few changes nothing.
        if keep.len() < min_frames || keep.len() as f64 >= TRIM_KEEP_ALL * uv.len() as f64 {
            break;
        }
        let (kuv, kxyz): (Vec<_>, Vec<_>) = keep.iter().map(|&i| (uv[i], xyz[i])).unzip();
        match calibrate_with(&kuv, &kxyz, w, h, lm) {
            Ok(fit) => cam = fit.camera,
            Err(_) => break,
        }
    }
    Some(cam)
}

/// Indices of the frames whose reprojection error under `cam` is within `sigmas` robust
/// (median-radius) σ.
fn agreeing(
    cam: &PinholeCamera,
    uv: &[Vector2<f64>],
    xyz: &[Vector3<f64>],
    sigmas: f64,
) -> Vec<usize> {
    let e: Vec<f64> = uv
        .iter()
        .zip(xyz)
        .map(|(p, x)| match cam.project(x) {
            Some(q) => (q.u - p.x).hypot(q.v - p.y),
            None => f64::INFINITY,
        })
        .collect();
    let mut sorted = e.clone();
    sorted.sort_by(f64::total_cmp);
    let limit = sigmas * sorted[sorted.len() / 2] / 1.1774;
    (0..e.len()).filter(|&i| e[i] <= limit).collect()
}

/// Rounds and width (robust σ) of the trimmed refit, and the share of agreeing frames at
/// which it stops.
const TRIM_ROUNDS: usize = 2;
const TRIM_SIGMAS: f64 = 3.0;
const TRIM_KEEP_ALL: f64 = 0.97;

fn judge(
    input: &TrialInput,
    camera: PinholeCamera,
    uv: &[Vector2<f64>],
    xyz: &[Vector3<f64>],
    offset_s: f64,
) -> Trial {
    let cam = &camera;
    let n = uv.len();
    let f = 0.5 * (cam.fx() + cam.fy());
    let mut radii = Vec::with_capacity(n);
    let mut zs: Vec<Vector2<f64>> = Vec::with_capacity(n);
    let (mut sq, mut trunc, mut inliers, mut in_front) = (0.0, 0.0, 0usize, 0usize);
    for (p, x) in uv.iter().zip(xyz) {
        let c = cam.to_camera(x);
        if c.z > 0.0 {
            in_front += 1;
        }
        let e = match cam.project(x) {
            Some(q) => (q.u - p.x).hypot(q.v - p.y),
            None => f64::INFINITY,
        };
        let label_px = if c.z > 0.0 {
            f * input.label_sigma_m / c.z
        } else {
            f64::INFINITY
        };
        let sd = input.track_noise_px.hypot(label_px);
        let z = e / sd;
        if z <= INLIER_SIGMAS {
            inliers += 1;
            trunc += z * z;
            if let Some(q) = cam.project(x) {
                zs.push(Vector2::new(q.u - p.x, q.v - p.y) / sd);
            }
        } else {
            trunc += INLIER_SIGMAS * INLIER_SIGMAS;
        }
        if e.is_finite() {
            sq += e * e;
        }
        radii.push(e);
    }
    radii.sort_by(f64::total_cmp);
    let tau_frames = autocorrelation_time(&zs);
    let unphysical = physical(cam, input.image, in_front as f64 / n as f64).err();
    Trial {
        offset_s,
        camera,
        n,
        // For a 2-D Gaussian the median radius is 1.1774 σ.
        robust_px: radii[n / 2] / 1.1774,
        rms_px: (sq / n as f64).sqrt(),
        truncated_z2: trunc / n as f64,
        inlier_share: inliers as f64 / n as f64,
        tau_frames,
        unphysical,
    }
}

/// Integrated autocorrelation time of a vector series, in samples: 1 + 2 Σₖ ρₖ summed up to
/// the first lag k ≥ 5·τ (Sokal's window) or the first ρₖ ≤ 0; at most n/4 lags.
fn autocorrelation_time(z: &[Vector2<f64>]) -> f64 {
    let n = z.len();
    let power: f64 = z.iter().map(|v| v.norm_squared()).sum();
    if n < 8 || power <= 0.0 {
        return 1.0;
    }
    let mut tau = 1.0;
    for k in 1..n / 4 {
        let rho = z[k..].iter().zip(z).map(|(a, b)| a.dot(b)).sum::<f64>() / power;
        if rho <= 0.0 {
            break;
        }
        tau += 2.0 * rho;
        if k as f64 >= 5.0 * tau {
            break;
        }
    }
    tau
}

/// Whether the fitted matrix is a real camera.
fn physical(cam: &PinholeCamera, image: Option<(u32, u32)>, in_front: f64) -> Result<(), String> {
    let (fx, fy) = (cam.fx(), cam.fy());
    if !(fx > 0.0 && fy > 0.0) {
        return Err("non-positive focal length".into());
    }
    if let Some((w, h)) = image {
        let (cx, cy) = (cam.k[(0, 2)], cam.k[(1, 2)]);
        let inside = |c: f64, size: u32| {
            let s = size as f64;
            (-PRINCIPAL_POINT_SLACK * s..=(1.0 + PRINCIPAL_POINT_SLACK) * s).contains(&c)
        };
        if !(inside(cx, w) && inside(cy, h)) {
            return Err(format!(
                "principal point ({cx:.0}, {cy:.0}) px outside the {w}x{h} image"
            ));
        }
    }
    if in_front < MIN_IN_FRONT {
        return Err(format!(
            "{:.0} % of the positions behind it",
            100.0 * (1.0 - in_front)
        ));
    }
    Ok(())
}

/// The track's frame-to-frame jitter, pixels (1σ per axis): the robust spread of each frame's
/// departure from the line through its neighbours. Over a frame interval a drone's image
/// motion is straight to a small fraction of a pixel, so what remains is the tracker's noise.
/// `None` with fewer than 20 usable triples.
pub fn track_noise_px(track: &[TrackPoint]) -> Option<f64> {
    let mut dev = Vec::new();
    for w in track.windows(3) {
        let (a, b, c) = (w[0], w[1], w[2]);
        let (d1, d2) = (b.t_s - a.t_s, c.t_s - b.t_s);
        // Neighbours close in time only (a gap lets the motion bend between them).
        if !(d1 > 0.0 && d2 > 0.0 && d1 + d2 <= MAX_TRIPLE_SPAN_S) {
            continue;
        }
        let k = d1 / (d1 + d2);
        let line = a.uv + (c.uv - a.uv) * k;
        // Var of b − line for i.i.d. noise σ per axis: σ²(1 + k² + (1 − k)²).
        let scale = (1.0 + k * k + (1.0 - k) * (1.0 - k)).sqrt();
        dev.push(((b.uv - line) / scale).x.abs());
        dev.push(((b.uv - line) / scale).y.abs());
    }
    if dev.len() < 40 {
        return None;
    }
    dev.sort_by(f64::total_cmp);
    Some(1.4826 * dev[dev.len() / 2])
}

/// Longest span of a frame triple used for the jitter, seconds (a decimated track, as the
/// simulator's fast collection writes, keeps frames 0.32 s apart; a turn at 2 m/s² bends the
/// motion by 5 cm over such a triple, and the median ignores the turns).
const MAX_TRIPLE_SPAN_S: f64 = 0.7;

/// The rows of `track` whose pixel moves: a row is left out when every frame about
/// [`STUCK_AFTER_S`] before and after it (those that exist) sits within [`STUCK_PIXEL_PX`] of
/// it. A blob that stays put — a crown at the tree line the tracker held while the drone was
/// elsewhere, a ghost — fits any camera at any offset once its labels are the drone's
/// (it pulls the camera towards itself), and a drone holding still says nothing about the
/// clock: neither carries timing. `track` is in time order.
pub fn moving(track: &[TrackPoint]) -> Vec<TrackPoint> {
    let times: Vec<f64> = track.iter().map(|p| p.t_s).collect();
    let partner = |i: usize, dt: f64| -> Option<usize> {
        let want = times[i] + dt;
        let k = times.partition_point(|&t| t < want);
        let j = [k.checked_sub(1), Some(k)]
            .into_iter()
            .flatten()
            .filter(|&j| j < times.len())
            .min_by(|&a, &b| (times[a] - want).abs().total_cmp(&(times[b] - want).abs()))?;
        ((times[j] - want).abs() <= 0.5 * STUCK_AFTER_S).then_some(j)
    };
    (0..track.len())
        .filter(|&i| {
            let partners: Vec<usize> = [STUCK_AFTER_S, -STUCK_AFTER_S]
                .iter()
                .filter_map(|&dt| partner(i, dt))
                .collect();
            partners.is_empty()
                || partners
                    .iter()
                    .any(|&j| (track[j].uv - track[i].uv).norm() >= STUCK_PIXEL_PX)
        })
        .map(|i| track[i])
        .collect()
}
