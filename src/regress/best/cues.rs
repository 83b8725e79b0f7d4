//! Range cues of `best`: blob measurements whose size scales with range, each with a learned
//! view-dependent size factor, a noise model, and their fusion.
//!
//! For a sphere of radius r at range D, area = π r² √det(G) / D², width = 2 r √G₀₀ / D,
//! height = 2 r √G₁₁ / D with G = J Jᵀ the local image Jacobian at unit range along the ray.
//! A real drone is not a sphere: each cue gets a factor exp(β·φ(view)), linear in view terms φ
//! (below), and a noise model var(ln m) = s₀ + s₁/m² (relative noise + pixel quantisation).
//!
//! **Why attitude.** A quadcopter's silhouette depends on where the camera sits *in the
//! drone's body frame*: seen nose-on, the rear rotors hide behind the front ones and the
//! bounding box is ~40 % narrower than seen along an arm; seen from a few degrees above the
//! rotor plane, the discs are edge-on and the area is a fraction of what it is from 30°
//! below. A flight that approaches the camera head-on (the usual landing) shows views the
//! survey saw only at other elevations, and a factor on the NED view direction alone mixes
//! these up — the error it leaves is tens of per cent of the range. With the vehicle's
//! ATTITUDE (valid without GNSS: compass and IMU) the view is known in the body frame and
//! the factor becomes a property of the airframe, the same on the survey and the landing.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use super::view_support::ViewSupport;
use super::view_table::ViewTable;
use crate::camera::PinholeCamera;
use crate::regress::{Attitude, Observation};

/// A range cue: which blob measurement and how it scales with range.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CueKind {
    /// Blob area, ∝ 1/D².
    Area,
    /// Bounding-box width, ∝ 1/D.
    Width,
    /// Bounding-box height, ∝ 1/D.
    Height,
}

impl CueKind {
    pub(super) fn exponent(self) -> f64 {
        match self {
            CueKind::Area => 2.0,
            CueKind::Width | CueKind::Height => 1.0,
        }
    }

    pub(super) fn measure(self, o: &Observation) -> Option<f64> {
        let m = match self {
            CueKind::Area => Some(o.area),
            CueKind::Width => o.w,
            CueKind::Height => o.h,
        }?;
        (m > 0.0 && m.is_finite()).then_some(m)
    }

    /// 1 / the blob's linear size in pixels for measurement `m` (√area, width or height).
    pub(super) fn inverse_size(self, m: f64) -> f64 {
        match self {
            CueKind::Area => 1.0 / m.sqrt(),
            CueKind::Width | CueKind::Height => 1.0 / m,
        }
    }

    pub(super) fn slot(self) -> usize {
        self as usize
    }
}

/// View terms φ of the size factor. With w the unit vector from drone to camera (site NED)
/// and b = Rᵀw the same in the body frame (FRD), ψ = atan2(b_y, b_x) its azimuth about the
/// body's vertical and ρ² = 1 − b_z²:
///
/// - 0..=4, NED view: [1, w_d², w_d⁴, w_n² − w_e², 2·w_n·w_e] — a drone symmetric about the
///   vertical on average over its yaw (elevation terms) and a fixed-heading drone seen from
///   other azimuths;
/// - 5..=11, body view (zero without attitude): [ρ² cos 2ψ, ρ² sin 2ψ, ρ² cos 4ψ, ρ² sin 4ψ,
///   ρ² cos 8ψ, b_z², |b_z|] — an X-quad's four-fold symmetry (arms, rotor overlap), the
///   body's fore/aft elongation, and how far the camera is out of the rotor plane (discs
///   edge-on or open).
pub const PHI: usize = 12;

/// First body-view term.
const BODY: usize = 5;

/// Candidate bases (which φ terms a cue may use), simplest first. Each cue keeps the one with
/// the lowest error on held-out time: a basis that fits one flight's views in-sample but not
/// the next minute's is worse than none.
const BASES: [&[usize]; 4] = [&[0], &[0, 1], &[0, 1, 2], &[0, 1, 3, 4]];

/// Further bases when the training rows carry attitude.
const ATTITUDE_BASES: [&[usize]; 4] = [
    &[0, 7, 9],
    &[0, 7, 9, 10, 11],
    &[0, 5, 6, 7, 9, 10, 11],
    &[0, 1, 2, 5, 6, 7, 8, 9, 10, 11],
];

/// Contiguous time folds for the held-out choices.
pub(super) const FOLDS: usize = 5;

/// One fitted range cue.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RangeCue {
    pub kind: CueKind,
    /// ln of the size factor, linear in φ(view) (see [`PHI`]); unused terms are zero.
    pub beta: [f64; PHI],
    /// Segmentation bias: ln(measured / true size) = `size_bias` / s, with s the blob's
    /// linear size in pixels (√area, width or height); zero when the cue did not earn it.
    pub size_bias: f64,
    /// Noise model of ln(measurement): variance = noise[0] + noise[1] / m².
    pub noise: [f64; 2],
    /// What the factor misses at the body views the training saw (attitude cues only; None
    /// when it did not lower the error on held-out time).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub view_table: Option<ViewTable>,
}

impl RangeCue {
    /// Whether the factor uses the body-frame (attitude) terms.
    pub fn uses_attitude(&self) -> bool {
        self.beta[BODY..].iter().any(|b| *b != 0.0)
    }
}

/// Cues fitted together, with the correlation of their ln-range errors, 3×3 row-major over
/// (area, width, height): a segmentation error scales them all together.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CueSet {
    pub cues: Vec<RangeCue>,
    pub corr: [f64; 9],
    /// Where the training saw the drone from and what a view it did not see costs in ln
    /// range (body-view sets only; None in files written before it, or when held-out time
    /// showed no such cost).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub view_support: Option<ViewSupport>,
}

impl CueSet {
    /// Variance added to the fused ln range (ln(m)²) on ray `r` for a body view the training
    /// saw rarely or never: a common error of all the size cues.
    pub(super) fn view_var(&self, r: &Ray) -> f64 {
        match (&self.view_support, &r.body) {
            (Some(s), Some(b)) => s.var_at(b),
            _ => 0.0,
        }
    }
}

/// A pixel's viewing ray and the cue values of a unit sphere at unit range along it.
pub(super) struct Ray {
    pub dir: Vector3<f64>,
    /// Area, width, height of a unit sphere at unit range.
    pub base: [f64; 3],
    pub phi: [f64; PHI],
    /// Unit vector from the drone to the camera in the drone's body frame (FRD), when the
    /// attitude is known.
    pub body: Option<Vector3<f64>>,
}

/// The ray through pixel (u, v) of `camera` (`kinv` = K⁻¹), with the view terms of a drone at
/// attitude `att`.
pub(super) fn ray(
    camera: &PinholeCamera,
    kinv: &Matrix3<f64>,
    u: f64,
    v: f64,
    att: Option<&Attitude>,
) -> Ray {
    let d = kinv * Vector3::new(u, v, 1.0);
    let dir = (camera.r.inverse() * d).normalize();
    let body = att.map(|a| a.rotation().inverse() * -dir);
    let j = camera.jacobian(&(camera.centre + dir));
    let g = j * j.transpose();
    Ray {
        dir,
        base: [
            std::f64::consts::PI * g.determinant().max(1e-300).sqrt(),
            2.0 * g[(0, 0)].max(1e-300).sqrt(),
            2.0 * g[(1, 1)].max(1e-300).sqrt(),
        ],
        phi: phi(&dir, body.as_ref()),
        body,
    }
}

/// View terms for the ray `dir` and `body`, the view in the body frame (see [`Ray::body`]).
fn phi(dir: &Vector3<f64>, body: Option<&Vector3<f64>>) -> [f64; PHI] {
    let w = -dir;
    let d2 = w.z * w.z;
    let mut out = [0.0; PHI];
    out[..BODY].copy_from_slice(&[1.0, d2, d2 * d2, w.x * w.x - w.y * w.y, 2.0 * w.x * w.y]);
    if let Some(b) = body {
        let rho2 = (b.x * b.x + b.y * b.y).max(0.0);
        let psi = b.y.atan2(b.x);
        out[BODY..].copy_from_slice(&[
            rho2 * (2.0 * psi).cos(),
            rho2 * (2.0 * psi).sin(),
            rho2 * (4.0 * psi).cos(),
            rho2 * (4.0 * psi).sin(),
            rho2 * (8.0 * psi).cos(),
            b.z * b.z,
            b.z.abs(),
        ]);
    }
    out
}

pub(super) fn dot(a: &[f64; PHI], b: &[f64; PHI]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Fit one cue set on rows `use_row` of the training data: per cue, β with the basis that
/// predicts held-out time best (`attitude`: the body-view bases are candidates too), its
/// noise model, and the cues' error correlation. `ln_d` is ln of the true range, `folds`
/// each row's contiguous time fold. None if no cue has enough rows.
pub(super) fn fit_cue_set(
    kinds: &[CueKind],
    obs: &[Observation],
    rays: &[Ray],
    ln_d: &[f64],
    folds: &[usize],
    attitude: bool,
) -> Option<CueSet> {
    let mut cues = Vec::new();
    // Standardised ln-range errors of each cue, per row (NaN where absent).
    let mut z = vec![[f64::NAN; 3]; obs.len()];
    // Each cue's held-out ln-range error and its σ, per row (for the view support).
    let mut held_err = vec![[0.0; 3]; obs.len()];
    let mut held_sd = vec![[1e6; 3]; obs.len()];
    let mut held = vec![[false; 3]; obs.len()];
    let bases: Vec<&[usize]> = if attitude {
        BASES.iter().chain(&ATTITUDE_BASES).copied().collect()
    } else {
        BASES.to_vec()
    };
    for &kind in kinds {
        let p = kind.exponent();
        let (mut rows, mut y, mut ms, mut idx) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut inv_size = Vec::new();
        let mut views = Vec::new();
        for (i, (o, r)) in obs.iter().zip(rays).enumerate() {
            if attitude && o.att.is_none() {
                continue;
            }
            if let Some(m) = kind.measure(o) {
                rows.push(r.phi);
                inv_size.push(kind.inverse_size(m));
                y.push(m.ln() - r.base[kind.slot()].ln() + p * ln_d[i]);
                ms.push(m);
                idx.push(i);
                views.push(r.body);
            }
        }
        if rows.len() < 12 {
            continue;
        }
        let fold: Vec<usize> = idx.iter().map(|&i| folds[i]).collect();
        // The NED-view set serves frames without attitude: no body view to table. Width and
        // height are box extents in whole pixels, their held-out error mostly quantisation
        // and threshold noise, and a table on them chases it: with tables on all three
        // cues the northwest landing read 1.31 m horizontal p95, with the area's alone 1.12.
        let views: Option<Vec<Vector3<f64>>> = (attitude && kind == CueKind::Area)
            .then(|| views.into_iter().collect())
            .flatten();
        let (beta, size_bias, view_table, e) =
            fit_cue_beta(&rows, &inv_size, views.as_deref(), &y, &fold, &bases);
        // Squared residuals clipped at 2.5 robust σ: the fusion's weights must describe the
        // bulk of a cue's errors, not the few frames where the tracker's box also held a
        // shadow, a ghost or the bird (a width cue with such tails would otherwise be
        // weighted as if all its frames were that bad).
        let mut e2: Vec<f64> = e.iter().map(|x| x * x).collect();
        let cap = 6.25 * 2.198 * super::super::metrics::percentile(&e2, 0.5);
        e2.iter_mut().for_each(|x| *x = x.min(cap));
        let noise = noise_model(&e2, &ms);
        for ((&i, &ei), &m) in idx.iter().zip(&e).zip(&ms) {
            let sd = (noise[0] + noise[1] / (m * m)).sqrt();
            z[i][kind.slot()] = ei / sd;
            // est − truth = −e / p (see `cue_estimates`).
            held_err[i][kind.slot()] = -ei / p;
            held_sd[i][kind.slot()] = sd / p;
            held[i][kind.slot()] = true;
        }
        cues.push(RangeCue {
            kind,
            beta,
            size_bias,
            noise,
            view_table,
        });
    }
    if cues.is_empty() {
        return None;
    }
    let mut corr = [0.0; 9];
    for a in 0..3 {
        for b in 0..3 {
            if a == b {
                corr[a * 3 + b] = 1.0;
                continue;
            }
            let pairs: Vec<(f64, f64)> = z
                .iter()
                .filter(|r| r[a].is_finite() && r[b].is_finite())
                .map(|r| (r[a], r[b]))
                .collect();
            if pairs.len() < 12 {
                continue;
            }
            let saa: f64 = pairs.iter().map(|p| p.0 * p.0).sum();
            let sbb: f64 = pairs.iter().map(|p| p.1 * p.1).sum();
            let sab: f64 = pairs.iter().map(|p| p.0 * p.1).sum();
            // Shrunk towards independence so the fusion never inverts a singular matrix.
            corr[a * 3 + b] = 0.98 * sab / (saa * sbb).sqrt().max(1e-300);
        }
    }
    let view_support = if attitude {
        let (mut views, mut err, mut var, mut fold) = (vec![], vec![], vec![], vec![]);
        for (i, r) in rays.iter().enumerate() {
            let Some(b) = r.body.filter(|_| held[i].iter().any(|&p| p)) else {
                continue;
            };
            let f = fuse_detail(&held_err[i], &held_sd[i], &held[i], &corr);
            views.push(b);
            err.push(f.t);
            var.push(f.plain_var);
            fold.push(folds[i]);
        }
        ViewSupport::fit(&views, &err, &var, &fold, FOLDS)
    } else {
        None
    };
    Some(CueSet {
        cues,
        corr,
        view_support,
    })
}

/// Fit a cue's β with the basis among `bases` that predicts held-out time best, then the
/// segmentation-bias term (on `inv_size`, 1 / the blob's linear size in pixels) if it lowers
/// the held-out error too, then the body-view table ([`ViewTable`], when `views` are known)
/// with the kernel width that lowers it most, if any does. Returns β, the bias coefficient,
/// the table and the out-of-fold residuals (what the noise model and the cue correlations
/// are fitted to).
///
/// Why a size term: thresholding and merging give a blob a rim of roughly constant width, so
/// small blobs measure too big — on the rendered default flight the area is +5 % at 40–90 px
/// and +1 % above 300 px. Without the term the constant averages over the training's blob
/// sizes, and a landing that starts far away (small blobs) reads its range a few per cent
/// short.
fn fit_cue_beta(
    rows: &[[f64; PHI]],
    inv_size: &[f64],
    views: Option<&[Vector3<f64>]>,
    y: &[f64],
    fold: &[usize],
    bases: &[&[usize]],
) -> ([f64; PHI], f64, Option<ViewTable>, Vec<f64>) {
    const P: usize = PHI + 1;
    let design = |i: usize, basis: &[usize], with_size: bool| -> [f64; P] {
        let mut x = [0.0; P];
        for &k in basis {
            x[k] = rows[i][k];
        }
        if with_size {
            x[PHI] = inv_size[i];
        }
        x
    };
    let fit_on = |basis: &[usize], with_size: bool, keep: &dyn Fn(usize) -> bool| -> [f64; P] {
        let (mut xs, mut ys) = (Vec::new(), Vec::new());
        for i in (0..rows.len()).filter(|&i| keep(i)) {
            xs.push(design(i, basis, with_size));
            ys.push(y[i]);
        }
        least_squares::<P>(&xs, &ys, 1e-9)
    };
    // Row i's residual under coefficients b.
    let resid = |i: usize, basis: &[usize], with_size: bool, b: &[f64; P]| -> f64 {
        let x = design(i, basis, with_size);
        y[i] - x.iter().zip(b).map(|(a, c)| a * c).sum::<f64>()
    };
    let held_out = |basis: &[usize], with_size: bool| -> (f64, Vec<f64>) {
        let mut oof = vec![0.0; rows.len()];
        for f in 0..FOLDS {
            let b = fit_on(basis, with_size, &|i| fold[i] != f);
            for i in (0..rows.len()).filter(|&i| fold[i] == f) {
                oof[i] = resid(i, basis, with_size, &b);
            }
        }
        let mse = oof.iter().map(|e| e * e).sum::<f64>() / oof.len().max(1) as f64;
        (mse, oof)
    };
    let mut best: Option<(f64, &[usize], Vec<f64>)> = None;
    for &basis in bases {
        let (mse, oof) = held_out(basis, false);
        // A richer basis must earn its terms: at least 2 % lower held-out error.
        if best.as_ref().is_none_or(|(b, _, _)| mse < 0.98 * b) {
            best = Some((mse, basis, oof));
        }
    }
    let (mse, basis, oof) = best.expect("at least one basis");
    // So must the size term, on top of the chosen basis.
    let (mse_sized, oof_sized) = held_out(basis, true);
    let (with_size, oof) = if mse_sized < 0.98 * mse {
        (true, oof_sized)
    } else {
        (false, oof)
    };
    let b = fit_on(basis, with_size, &|_| true);
    // Tables are built from at most VIEW_TABLE_ROWS rows (an even stride): a flight has a
    // few thousand, and a synthetic set of 100 000 random attitudes would otherwise make
    // every fit and every prediction pay for 100 000 cells.
    let stride = rows.len().div_ceil(VIEW_TABLE_ROWS).max(1);
    let mut view_table = None;
    let mut oof = oof;
    if let Some(views) = views {
        // The views and residuals under b of the rows `keep` selects.
        let residuals =
            |b: &[f64; P], keep: &dyn Fn(usize) -> bool| -> (Vec<Vector3<f64>>, Vec<f64>) {
                (0..rows.len())
                    .filter(|&i| keep(i))
                    .map(|i| (views[i], resid(i, basis, with_size, b)))
                    .unzip()
            };
        // Per fold: the residuals of a fit without it, on the rows a table is built from.
        let parts: Vec<(Vec<Vector3<f64>>, Vec<f64>)> = (0..FOLDS)
            .map(|f| {
                let bf = fit_on(basis, with_size, &|i| fold[i] != f);
                residuals(&bf, &|i| fold[i] != f && i % stride == 0)
            })
            .collect();
        // Held-out error on the same stride of rows, with and without a table of width h.
        let scored: Vec<usize> = (0..rows.len()).filter(|&i| i % stride == 0).collect();
        let mse_of = |tables: Option<&[ViewTable]>| -> f64 {
            let e2: f64 = scored
                .iter()
                .map(|&i| {
                    let c = tables.map_or(0.0, |t| t[fold[i]].correction(&views[i]));
                    (oof[i] - c).powi(2)
                })
                .sum();
            e2 / scored.len().max(1) as f64
        };
        let mut best = 0.98 * mse_of(None);
        let mut chosen = None;
        for deg in VIEW_BANDWIDTHS_DEG {
            let h = deg.to_radians();
            let tables: Vec<ViewTable> =
                parts.iter().map(|(v, r)| ViewTable::new(v, r, h)).collect();
            let m = mse_of(Some(&tables));
            if m < best {
                (best, chosen) = (m, Some((h, tables)));
            }
        }
        if let Some((h, tables)) = chosen {
            for (i, e) in oof.iter_mut().enumerate() {
                *e -= tables[fold[i]].correction(&views[i]);
            }
            let (v, r) = residuals(&b, &|i| i % stride == 0);
            view_table = Some(ViewTable::new(&v, &r, h));
        }
    }
    let mut beta = [0.0; PHI];
    for &k in basis {
        beta[k] = b[k];
    }
    (beta, if with_size { b[PHI] } else { 0.0 }, view_table, oof)
}

/// Most rows a body-view table is built from.
const VIEW_TABLE_ROWS: usize = 8000;

/// Kernel widths tried for the body-view table, degrees.
const VIEW_BANDWIDTHS_DEG: [f64; 3] = [1.5, 3.0, 6.0];

/// Per-cue ln-range estimates (ln m), their standard deviations, and which cues measured.
pub(super) fn cue_estimates(
    set: &CueSet,
    r: &Ray,
    o: &Observation,
) -> ([f64; 3], [f64; 3], [bool; 3]) {
    let mut est = [0.0; 3];
    let mut sd = [1e6; 3];
    let mut present = [false; 3];
    for cue in &set.cues {
        if let Some(m) = cue.kind.measure(o) {
            let p = cue.kind.exponent();
            let k = cue.kind.slot();
            let bias = cue.size_bias * cue.kind.inverse_size(m);
            let table = match (&cue.view_table, &r.body) {
                (Some(t), Some(b)) => t.correction(b),
                _ => 0.0,
            };
            est[k] = (r.base[k].ln() + dot(&cue.beta, &r.phi) + bias + table - m.ln()) / p;
            sd[k] = (cue.noise[0] + cue.noise[1] / (m * m)).sqrt() / p;
            present[k] = true;
        }
    }
    (est, sd, present)
}

/// What cue `kind` of `set` expects to measure on ray `r` for a drone at ln range `ln_d`:
/// ln of the measurement and its σ (the cue's own noise model); `None` if the set has no
/// such cue.
pub(super) fn expected_ln_measure(
    set: &CueSet,
    r: &Ray,
    kind: CueKind,
    ln_d: f64,
) -> Option<(f64, f64)> {
    let cue = set.cues.iter().find(|c| c.kind == kind)?;
    let k = kind.slot();
    let table = match (&cue.view_table, &r.body) {
        (Some(t), Some(b)) => t.correction(b),
        _ => 0.0,
    };
    let unbiased = r.base[k].ln() + dot(&cue.beta, &r.phi) + table - kind.exponent() * ln_d;
    // The segmentation bias depends on the measurement itself: one fixed-point step from
    // the unbiased size is exact to well below the noise.
    let ln_m = unbiased + cue.size_bias * kind.inverse_size(unbiased.exp());
    let m = ln_m.exp();
    // An unseen view's range error is a size error of p times it in ln measurement.
    let view = kind.exponent().powi(2) * set.view_var(r);
    Some((
        ln_m,
        (cue.noise[0] + cue.noise[1] / (m * m) + view)
            .max(0.0)
            .sqrt(),
    ))
}

/// Ridge-regularised least squares y ≈ X β for small dense problems.
pub(super) fn least_squares<const P: usize>(rows: &[[f64; P]], y: &[f64], ridge: f64) -> [f64; P] {
    let mut a = nalgebra::SMatrix::<f64, P, P>::zeros();
    let mut b = nalgebra::SVector::<f64, P>::zeros();
    for (r, &t) in rows.iter().zip(y) {
        let x = nalgebra::SVector::<f64, P>::from_column_slice(r);
        a += x * x.transpose();
        b += x * t;
    }
    let scale = (0..P).map(|i| a[(i, i)]).fold(0.0, f64::max).max(1e-300);
    for i in 0..P {
        a[(i, i)] += ridge * scale;
    }
    let sol = a
        .cholesky()
        .map(|c| c.solve(&b))
        .unwrap_or_else(nalgebra::SVector::<f64, P>::zeros);
    let mut out = [0.0; P];
    out.copy_from_slice(sol.as_slice());
    out
}

/// χ² of three cues about their fused range (2 degrees of freedom, 99 %) above which one of
/// them is left out.
const INCONSISTENT_CHI2_3: f64 = 9.21;

/// Fusion of the cues' ln-range estimates with correlation `corr` (3×3 row-major): returns
/// (ln range, its variance).
///
/// Generalised least squares, made robust to one bad cue: when three cues disagree beyond
/// their noise (χ² over [`INCONSISTENT_CHI2_3`]) one of them did not see the drone's true
/// size — typically the area, when part of a dark drone merges into the tree line behind it
/// or a shadow joins the blob, while the box still spans the whole drone — and the one whose
/// removal leaves the other two most consistent is dropped. With two cues there is no telling
/// which is wrong. In every case the variance grows by the χ² per degree of freedom of the
/// cues kept (when above 1), so the autopilot and the smoother see the disagreement.
pub(super) fn fuse(
    est: &[f64; 3],
    sd: &[f64; 3],
    present: &[bool; 3],
    corr: &[f64; 9],
) -> (f64, f64) {
    let f = fuse_detail(est, sd, present, corr);
    (f.t, f.var)
}

/// A fusion of the range cues and how well they agreed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Fusion {
    /// Fused ln range and its variance, widened by the disagreement (what [`fuse`] gives).
    pub t: f64,
    pub var: f64,
    /// The variance from the cues' calibrated noise alone: how well a drone-shaped blob
    /// gives its range.
    pub plain_var: f64,
    /// χ² of the cues kept about `t`, and its degrees of freedom (cues kept − 1; 0 with one
    /// cue).
    pub chi2: f64,
    pub dof: usize,
}

/// [`fuse`], with the plain variance and the cues' agreement kept apart.
pub(super) fn fuse_detail(
    est: &[f64; 3],
    sd: &[f64; 3],
    present: &[bool; 3],
    corr: &[f64; 9],
) -> Fusion {
    let first = present.iter().position(|&p| p).unwrap_or(0);
    let Some((mut t, mut var, mut chi2)) = gls(est, sd, present, corr) else {
        let var = sd[first] * sd[first];
        return Fusion {
            t: est[first],
            var,
            plain_var: var,
            chi2: 0.0,
            dof: 0,
        };
    };
    let mut kept = present.iter().filter(|&&p| p).count();
    if kept == 3 && chi2 > INCONSISTENT_CHI2_3 {
        let without = (0..3).filter_map(|k| {
            let mut keep = *present;
            keep[k] = false;
            gls(est, sd, &keep, corr)
        });
        if let Some(best) = without.min_by(|a, b| a.2.total_cmp(&b.2)) {
            (t, var, chi2) = best;
            kept = 2;
        }
    }
    let plain_var = var;
    let dof = kept - 1;
    if dof > 0 {
        var *= (chi2 / dof as f64).max(1.0);
    }
    Fusion {
        t,
        var,
        plain_var,
        chi2,
        dof,
    }
}

/// Generalised least squares over the cues in `present`: (ln range, variance, χ² of the
/// cues about it), None when their covariance is singular.
fn gls(
    est: &[f64; 3],
    sd: &[f64; 3],
    present: &[bool; 3],
    corr: &[f64; 9],
) -> Option<(f64, f64, f64)> {
    let mut cov = Matrix3::zeros();
    for a in 0..3 {
        for b in 0..3 {
            let rho = if present[a] && present[b] {
                corr[a * 3 + b]
            } else if a == b {
                1.0
            } else {
                0.0
            };
            cov[(a, b)] = rho * sd[a] * sd[b];
        }
    }
    let inv = cov.try_inverse()?;
    // Absent cues carry no weight: zero their rows and columns of the information matrix.
    let mask = Vector3::from_fn(|k, _| if present[k] { 1.0 } else { 0.0 });
    let info = inv.component_mul(&(mask * mask.transpose()));
    let w = info * Vector3::repeat(1.0);
    let total = w.sum();
    if !(total > 0.0 && total.is_finite()) {
        return None;
    }
    let e = Vector3::from_fn(|k, _| if present[k] { est[k] } else { 0.0 });
    let t = w.dot(&e) / total;
    let r = (e - Vector3::repeat(t)).component_mul(&mask);
    let chi2 = (r.transpose() * info * r)[(0, 0)].max(0.0);
    Some((t, 1.0 / total, chi2))
}

/// Fit var = s₀ + s₁/m² to squared residuals `e2` by non-negative least squares.
pub(super) fn noise_model(e2: &[f64], m: &[f64]) -> [f64; 2] {
    let rows: Vec<[f64; 2]> = m.iter().map(|&m| [1.0, 1.0 / (m * m)]).collect();
    let mut c = least_squares::<2>(&rows, e2, 1e-12);
    if c[0] < 0.0 || c[1] < 0.0 {
        // One term only: keep whichever fits better.
        let mean = e2.iter().sum::<f64>() / e2.len() as f64;
        let x: Vec<f64> = rows.iter().map(|r| r[1]).collect();
        let s1 = e2.iter().zip(&x).map(|(a, b)| a * b).sum::<f64>()
            / x.iter().map(|b| b * b).sum::<f64>().max(1e-300);
        let sse0: f64 = e2.iter().map(|a| (a - mean).powi(2)).sum();
        let sse1: f64 = e2.iter().zip(&x).map(|(a, b)| (a - s1 * b).powi(2)).sum();
        c = if sse0 <= sse1 {
            [mean, 0.0]
        } else {
            [0.0, s1.max(0.0)]
        };
    }
    [c[0].max(1e-14), c[1].max(0.0)]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Area, width, height with σ 0.03, 0.06, 0.2 in ln range and mild correlation.
    const SD: [f64; 3] = [0.03, 0.06, 0.2];
    const CORR: [f64; 9] = [1.0, 0.3, 0.1, 0.3, 1.0, 0.1, 0.1, 0.1, 1.0];

    #[test]
    fn a_cue_set_written_before_the_view_support_loads_without_it() {
        let json = r#"{"cues": [], "corr": [1, 0, 0, 0, 1, 0, 0, 0, 1]}"#;
        let set: CueSet = serde_json::from_str(json).unwrap();
        assert!(set.view_support.is_none());
        let r = Ray {
            dir: Vector3::x(),
            base: [1.0; 3],
            phi: [0.0; PHI],
            body: Some(Vector3::x()),
        };
        assert_eq!(set.view_var(&r), 0.0);
    }

    #[test]
    fn consistent_cues_are_fused_by_their_weights() {
        let est = [3.00, 3.02, 2.95];
        let (t, var) = fuse(&est, &SD, &[true; 3], &CORR);
        assert!((t - 3.0).abs() < 0.01, "{t}");
        // Tighter than the best cue alone, not inflated.
        assert!(var < SD[0] * SD[0], "{var}");
        let (plain, plain_var, chi2) = gls(&est, &SD, &[true; 3], &CORR).unwrap();
        assert!(chi2 < INCONSISTENT_CHI2_3);
        assert_eq!((t, var), (plain, plain_var));
    }

    #[test]
    fn an_area_that_lost_part_of_the_drone_is_outvoted() {
        // Width and height agree on ln D = 3.0; the area says 20 % farther (a quarter of
        // the silhouette merged into the background), 6σ of its own noise.
        let est = [3.18, 3.0, 3.02];
        let (t, var) = fuse(&est, &SD, &[true; 3], &CORR);
        assert!(
            (t - 3.0).abs() < 0.03,
            "fused {t}, the area was not dropped"
        );
        let (with_area, _, _) = gls(&est, &SD, &[true; 3], &CORR).unwrap();
        assert!(with_area > 3.1, "plain GLS follows the area: {with_area}");
        assert!(var.sqrt() < 0.1, "{var}");
    }

    #[test]
    fn two_cues_in_conflict_widen_the_variance() {
        let present = [true, true, false];
        let (_, tight) = fuse(&[3.0, 3.01, 0.0], &SD, &present, &CORR);
        let (t, wide) = fuse(&[3.18, 3.0, 0.0], &SD, &present, &CORR);
        assert!(t > 3.1, "no telling which is wrong: the weights stay: {t}");
        assert!(wide > 4.0 * tight, "{wide} vs {tight}");
    }

    /// Rows of a constant-view cue whose blobs of linear size s px measure `rim` / s too big
    /// in ln, with ±0.02 of deterministic scatter.
    fn sized_rows(rim: f64) -> (Vec<[f64; PHI]>, Vec<f64>, Vec<f64>, Vec<usize>) {
        let n = 400;
        let mut phi = [0.0; PHI];
        phi[0] = 1.0;
        let inv: Vec<f64> = (0..n)
            .map(|i| 1.0 / (5.0 + (i * 37 % 100) as f64))
            .collect();
        let y: Vec<f64> = (0..n)
            .map(|i| 0.3 + rim * inv[i] + 0.02 * ((i * 7919 % 101) as f64 / 50.0 - 1.0))
            .collect();
        let folds = (0..n).map(|i| i * FOLDS / n).collect();
        (vec![phi; n], inv, y, folds)
    }

    #[test]
    fn small_blobs_measuring_big_earn_a_size_term() {
        let (rows, inv, y, folds) = sized_rows(0.5);
        let (beta, size_bias, _, _) = fit_cue_beta(&rows, &inv, None, &y, &folds, &BASES);
        assert!((size_bias - 0.5).abs() < 0.05, "{size_bias}");
        assert!((beta[0] - 0.3).abs() < 0.01, "{beta:?}");
        // Without a rim the term does not pay for itself on held-out time.
        let (rows, inv, y, folds) = sized_rows(0.0);
        let (_, size_bias, _, _) = fit_cue_beta(&rows, &inv, None, &y, &folds, &BASES);
        assert_eq!(size_bias, 0.0);
    }

    /// Rows whose views sweep elevation 0–20° over and over (every time fold sees them all),
    /// with a `step` in ln size below 3° elevation — sharper than any basis term — and
    /// ±0.01 of deterministic scatter.
    type ViewRows = (Vec<[f64; PHI]>, Vec<Vector3<f64>>, Vec<f64>, Vec<usize>);

    fn edge_on_rows(step: f64) -> ViewRows {
        let n = 1000;
        let mut rows = Vec::new();
        let mut views = Vec::new();
        let mut y = Vec::new();
        for i in 0..n {
            let el = (20.0 * ((i * 37) % 200) as f64 / 200.0).to_radians();
            let b = Vector3::new(el.cos(), 0.0, el.sin());
            let mut phi = [0.0; PHI];
            phi[0] = 1.0;
            phi[BODY + 5] = b.z * b.z;
            phi[BODY + 6] = b.z.abs();
            rows.push(phi);
            views.push(b);
            let edge = if el.to_degrees() < 3.0 { step } else { 0.0 };
            y.push(0.3 + edge + 0.01 * ((i * 7919 % 101) as f64 / 50.0 - 1.0));
        }
        let folds = (0..n).map(|i| i * FOLDS / n).collect();
        (rows, views, y, folds)
    }

    #[test]
    fn a_sharp_view_feature_earns_a_view_table() {
        let (rows, views, y, folds) = edge_on_rows(0.15);
        let inv = vec![0.0; rows.len()];
        let (beta, _, table, oof) =
            fit_cue_beta(&rows, &inv, Some(&views), &y, &folds, &ATTITUDE_BASES);
        let table = table.expect("the step is seen in every fold");
        let (plain_beta, _, _, plain) =
            fit_cue_beta(&rows, &inv, None, &y, &folds, &ATTITUDE_BASES);
        let mse = |e: &[f64]| e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64;
        assert!(
            mse(&oof) < 0.7 * mse(&plain),
            "{} vs {}",
            mse(&oof),
            mse(&plain)
        );
        // Smooth terms + table predict the size edge-on and from 12° above the rotor plane;
        // the smooth terms alone miss the edge-on view.
        for (el, truth) in [(1.0f64, 0.45), (12.0, 0.3)] {
            let b = Vector3::new(el.to_radians().cos(), 0.0, el.to_radians().sin());
            let mut phi = [0.0; PHI];
            phi[0] = 1.0;
            phi[BODY + 5] = b.z * b.z;
            phi[BODY + 6] = b.z.abs();
            let with = dot(&beta, &phi) + table.correction(&b);
            assert!((with - truth).abs() < 0.01, "{el}°: {with} vs {truth}");
            if el < 3.0 {
                let without = dot(&plain_beta, &phi);
                assert!((without - truth).abs() > 0.02, "{el}°: {without}");
            }
        }
        // Without the step the smooth terms fit it all: no table.
        let (rows, views, y, folds) = edge_on_rows(0.0);
        let (_, _, table, _) = fit_cue_beta(&rows, &inv, Some(&views), &y, &folds, &ATTITUDE_BASES);
        assert!(table.is_none());
    }

    #[test]
    fn a_single_cue_is_its_own_estimate() {
        let present = [false, true, false];
        let (t, var) = fuse(&[0.0, 2.5, 0.0], &SD, &present, &CORR);
        assert!((t - 2.5).abs() < 1e-12);
        assert!((var - SD[1] * SD[1]).abs() < 1e-12);
    }
}
