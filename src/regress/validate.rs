//! Load-time checks of a fitted model: everything a model file feeds into arithmetic.
//!
//! A model file is input like any other: a hand-edited or corrupt one must be refused with a
//! one-line message naming the field, never panic, loop or allocate without bound when it is
//! used. What is checked:
//!
//! - **structure**: feature lists (1–5 distinct names), vector lengths that must agree (kernel
//!   frequencies and coefficients, SVR weights), tree nodes (a non-empty tree; every branch's
//!   children after it and inside the tree — so a walk from the root always ends at a leaf —
//!   and its feature inside the row it reads);
//! - **ranges**: every number finite; σ scales, cue noise, kernel widths and standard
//!   deviations not negative (positive where they divide); correlations within ±1;
//! - **geometry**: a camera whose intrinsics are upper triangular with positive focal lengths
//!   and whose rotation is a rotation; a flight-volume prior box with lo ≤ hi;
//! - **behaviour**: a probe of predictions over the image (pixels across the frame, blob sizes
//!   from 4 px² to a tenth of the image, with and without attitude) must be finite, which
//!   catches parameters that are each finite but overflow together.
//!
//! Errors are `field \`PATH\`: what is wrong`, PATH in the JSON's terms (`model.point.axes[0]
//! .trees[3].nodes[7].left`).

use nalgebra::{Matrix3, Vector3};

use super::best::{BestModel, CueSet, VolumePrior};
use super::gbdt::{Gbdt, Tree};
use super::kernel::KernelModel;
use super::lsboost::LsBoostModel;
use super::sigma::SigmaModel;
use super::svr::SvrModel;
use super::{Attitude, FeatureName, Model, Observation, PointModel};
use crate::camera::PinholeCamera;

/// A validation failure: the field and what is wrong with it.
pub type Invalid = String;

fn bad(at: &str, msg: impl std::fmt::Display) -> Invalid {
    format!("field `{at}`: {msg}")
}

fn finite(at: &str, x: f64) -> Result<(), Invalid> {
    if x.is_finite() {
        Ok(())
    } else {
        Err(bad(at, format!("{x} is not a finite number")))
    }
}

fn non_negative(at: &str, x: f64) -> Result<(), Invalid> {
    finite(at, x)?;
    if x < 0.0 {
        return Err(bad(at, format!("{x} is negative")));
    }
    Ok(())
}

fn positive(at: &str, x: f64) -> Result<(), Invalid> {
    finite(at, x)?;
    if x <= 0.0 {
        return Err(bad(at, format!("{x} must be positive")));
    }
    Ok(())
}

fn all_finite(at: &str, xs: &[f64]) -> Result<(), Invalid> {
    for (i, &x) in xs.iter().enumerate() {
        finite(&format!("{at}[{i}]"), x)?;
    }
    Ok(())
}

fn length(at: &str, len: usize, want: usize) -> Result<(), Invalid> {
    if len != want {
        return Err(bad(at, format!("holds {len} values, expected {want}")));
    }
    Ok(())
}

/// A feature list a row of at most five values is built from: 1–5 distinct names.
pub fn check_features(at: &str, f: &[FeatureName]) -> Result<(), Invalid> {
    if f.is_empty() || f.len() > 5 {
        return Err(bad(
            at,
            format!("{} features; a model reads 1 to 5", f.len()),
        ));
    }
    for (i, x) in f.iter().enumerate() {
        if f[..i].contains(x) {
            return Err(bad(&format!("{at}[{i}]"), format!("{x:?} is listed twice")));
        }
    }
    Ok(())
}

/// A tree reading rows of `n_features` values.
pub fn check_tree(at: &str, t: &Tree, n_features: usize) -> Result<(), Invalid> {
    let n = t.nodes.len();
    if n == 0 {
        return Err(bad(
            &format!("{at}.nodes"),
            "a tree needs at least one node",
        ));
    }
    for (i, node) in t.nodes.iter().enumerate() {
        let here = format!("{at}.nodes[{i}]");
        finite(&format!("{here}.value"), node.value)?;
        if node.left == 0 {
            continue;
        }
        let left = node.left as usize;
        // Children after their parent: every step of a walk goes deeper, so it ends.
        if left <= i || left + 1 >= n {
            return Err(bad(
                &format!("{here}.left"),
                format!(
                    "child index {left} (and {}) must lie after node {i} and inside the tree's {n} nodes",
                    left + 1
                ),
            ));
        }
        if node.feature as usize >= n_features {
            return Err(bad(
                &format!("{here}.feature"),
                format!(
                    "feature index {} is outside the {n_features} inputs the tree reads",
                    node.feature
                ),
            ));
        }
    }
    Ok(())
}

/// An ensemble reading rows of `n_features` values.
pub fn check_gbdt(at: &str, g: &Gbdt, n_features: usize) -> Result<(), Invalid> {
    finite(&format!("{at}.base"), g.base)?;
    for (i, t) in g.trees.iter().enumerate() {
        check_tree(&format!("{at}.trees[{i}]"), t, n_features)?;
    }
    Ok(())
}

/// A camera that can turn every pixel into a ray: K upper triangular with K₂₂ = 1 and
/// positive focal lengths of a sane ratio, R orthonormal with determinant +1, finite centre.
pub fn check_camera(at: &str, c: &PinholeCamera) -> Result<(), Invalid> {
    let k = &c.k;
    all_finite(&format!("{at}.k"), k.as_slice())?;
    let (fx, fy) = (k[(0, 0)], k[(1, 1)]);
    let degenerate = |why: String| {
        Err(bad(
            &format!("{at}.k"),
            format!("degenerate intrinsics: {why}"),
        ))
    };
    if !(fx > 0.0 && fy > 0.0) {
        return degenerate(format!(
            "focal lengths fx {fx}, fy {fy} px must be positive"
        ));
    }
    if !(1e-3..=1e3).contains(&(fx / fy)) {
        return degenerate(format!(
            "focal lengths fx {fx}, fy {fy} px are not of one scale"
        ));
    }
    let tol = 1e-9 * fx.max(fy).max(1.0);
    if k[(1, 0)].abs() > tol || k[(2, 0)].abs() > tol || k[(2, 1)].abs() > tol {
        return degenerate("not upper triangular".into());
    }
    if (k[(2, 2)] - 1.0).abs() > 1e-9 {
        return degenerate(format!("K[2][2] is {}, not 1", k[(2, 2)]));
    }
    let r = c.r.matrix();
    all_finite(&format!("{at}.r"), r.as_slice())?;
    let off = (r.transpose() * r - Matrix3::identity()).abs().max();
    if off > 1e-6 || r.determinant() <= 0.0 {
        return Err(bad(
            &format!("{at}.r"),
            "not a rotation matrix (orthonormal with determinant +1)",
        ));
    }
    all_finite(&format!("{at}.centre"), c.centre.as_slice())?;
    if c.width == 0 || c.height == 0 {
        return Err(bad(at, format!("image size {}x{} px", c.width, c.height)));
    }
    Ok(())
}

fn check_prior(at: &str, p: &VolumePrior) -> Result<(), Invalid> {
    for k in 0..3 {
        finite(&format!("{at}.lo[{k}]"), p.lo[k])?;
        finite(&format!("{at}.hi[{k}]"), p.hi[k])?;
        positive(&format!("{at}.tau[{k}]"), p.tau[k])?;
        if p.lo[k] > p.hi[k] {
            return Err(bad(
                &format!("{at}.lo[{k}]"),
                format!("{} is above hi {}", p.lo[k], p.hi[k]),
            ));
        }
    }
    finite(&format!("{at}.log_inside"), p.log_inside)?;
    finite(&format!("{at}.log_outside"), p.log_outside)
}

fn check_cues(at: &str, s: &CueSet) -> Result<(), Invalid> {
    if s.cues.is_empty() {
        return Err(bad(&format!("{at}.cues"), "no range cue"));
    }
    for (i, c) in s.cues.iter().enumerate() {
        let here = format!("{at}.cues[{i}]");
        if s.cues[..i].iter().any(|o| o.kind == c.kind) {
            return Err(bad(
                &format!("{here}.kind"),
                format!("{:?} is listed twice", c.kind),
            ));
        }
        all_finite(&format!("{here}.beta"), &c.beta)?;
        finite(&format!("{here}.size_bias"), c.size_bias)?;
        non_negative(&format!("{here}.noise[0]"), c.noise[0])?;
        non_negative(&format!("{here}.noise[1]"), c.noise[1])?;
        if let Some(t) = &c.view_table {
            let h = t.bandwidth_rad;
            positive(&format!("{here}.view_table.bandwidth_rad"), h)?;
            if h > std::f64::consts::PI {
                return Err(bad(
                    &format!("{here}.view_table.bandwidth_rad"),
                    format!("{h} rad is wider than a half turn"),
                ));
            }
            for (j, cell) in t.cells.iter().enumerate() {
                let cat = format!("{here}.view_table.cells[{j}]");
                all_finite(&format!("{cat}.view"), &cell.view)?;
                finite(&format!("{cat}.sum"), cell.sum)?;
                positive(&format!("{cat}.rows"), cell.rows)?;
            }
        }
    }
    for (i, &r) in s.corr.iter().enumerate() {
        let here = format!("{at}.corr[{i}]");
        finite(&here, r)?;
        let diagonal = i % 4 == 0;
        if (diagonal && r != 1.0) || r.abs() > 1.0 {
            return Err(bad(&here, format!("{r} is no correlation here")));
        }
    }
    Ok(())
}

fn check_best(at: &str, b: &BestModel) -> Result<(), Invalid> {
    check_features(&format!("{at}.features"), &b.features)?;
    check_camera(&format!("{at}.camera"), &b.camera)?;
    non_negative(&format!("{at}.bearing_sigma_rad"), b.bearing_sigma_rad)?;
    check_cues(&format!("{at}.cues"), &b.cues)?;
    if let Some(s) = &b.attitude_cues {
        check_cues(&format!("{at}.attitude_cues"), s)?;
    }
    if let Some(p) = &b.prior {
        check_prior(&format!("{at}.prior"), p)?;
    }
    if let Some(r) = &b.residual {
        check_gbdt(
            &format!("{at}.residual"),
            r,
            BestModel::residual_inputs(&b.features),
        )?;
    }
    Ok(())
}

fn check_lsboost(at: &str, m: &LsBoostModel) -> Result<(), Invalid> {
    check_features(&format!("{at}.features"), &m.features)?;
    for (k, g) in m.axes.iter().enumerate() {
        check_gbdt(&format!("{at}.axes[{k}]"), g, m.features.len())?;
    }
    Ok(())
}

fn check_kernel(at: &str, m: &KernelModel) -> Result<(), Invalid> {
    check_features(&format!("{at}.features"), &m.features)?;
    let p = m.features.len();
    length(&format!("{at}.mean"), m.mean.len(), p)?;
    length(&format!("{at}.std"), m.std.len(), p)?;
    all_finite(&format!("{at}.mean"), &m.mean)?;
    for (j, &s) in m.std.iter().enumerate() {
        positive(&format!("{at}.std[{j}]"), s)?;
    }
    positive(&format!("{at}.scale"), m.scale)?;
    let d = m.phase.len();
    if d == 0 {
        return Err(bad(&format!("{at}.phase"), "no random feature"));
    }
    all_finite(&format!("{at}.phase"), &m.phase)?;
    length(&format!("{at}.freq"), m.freq.len(), d * p)?;
    all_finite(&format!("{at}.freq"), &m.freq)?;
    for k in 0..3 {
        length(&format!("{at}.beta[{k}]"), m.beta[k].len(), d)?;
        all_finite(&format!("{at}.beta[{k}]"), &m.beta[k])?;
        finite(&format!("{at}.intercept[{k}]"), m.intercept[k])?;
    }
    Ok(())
}

fn check_svr(at: &str, m: &SvrModel) -> Result<(), Invalid> {
    check_features(&format!("{at}.features"), &m.features)?;
    let p = m.features.len();
    length(&format!("{at}.mean"), m.mean.len(), p)?;
    length(&format!("{at}.std"), m.std.len(), p)?;
    all_finite(&format!("{at}.mean"), &m.mean)?;
    for (j, &s) in m.std.iter().enumerate() {
        positive(&format!("{at}.std[{j}]"), s)?;
    }
    for k in 0..3 {
        length(&format!("{at}.weights[{k}]"), m.weights[k].len(), p + 1)?;
        all_finite(&format!("{at}.weights[{k}]"), &m.weights[k])?;
    }
    Ok(())
}

fn check_sigma(at: &str, s: &SigmaModel) -> Result<(), Invalid> {
    let (scale, tail) = match s {
        SigmaModel::Scaled { scale, tail } => (scale, tail),
        SigmaModel::Learned {
            features,
            shape,
            scale,
            tail,
        } => {
            check_features(&format!("{at}.features"), features)?;
            for (k, g) in shape.iter().enumerate() {
                check_gbdt(&format!("{at}.shape[{k}]"), g, features.len())?;
            }
            (scale, tail)
        }
    };
    for (k, &x) in scale.iter().enumerate() {
        non_negative(&format!("{at}.scale[{k}]"), x)?;
    }
    for (k, &x) in tail.iter().enumerate() {
        finite(&format!("{at}.tail[{k}]"), x)?;
        if x < 1.0 {
            return Err(bad(
                &format!("{at}.tail[{k}]"),
                format!("{x} is below 1 (it only ever widens σ)"),
            ));
        }
    }
    Ok(())
}

/// Check a whole fitted model (`at` is its field path, e.g. `model`).
pub fn check_model(at: &str, m: &Model, image: (u32, u32)) -> Result<(), Invalid> {
    check_features(&format!("{at}.features"), &m.features)?;
    let point = format!("{at}.point");
    match &m.point {
        PointModel::Lsboost(p) => check_lsboost(&point, p)?,
        PointModel::Kernel(p) => check_kernel(&point, p)?,
        PointModel::Svr(p) => check_svr(&point, p)?,
        PointModel::Best(p) => check_best(&point, p)?,
    }
    check_sigma(&format!("{at}.sigma"), &m.sigma)?;
    probe(at, m, image)
}

/// Predictions over the image must be finite: pixels on a 5×5 grid over the frame, blob
/// areas from 4 px² to a tenth of the frame, with and without an attitude.
fn probe(at: &str, m: &Model, (w, h): (u32, u32)) -> Result<(), Invalid> {
    let (w, h) = (w.max(16) as f64, h.max(16) as f64);
    let att = Attitude {
        roll: 0.1,
        pitch: -0.05,
        yaw: 1.0,
    };
    for i in 0..5 {
        for j in 0..5 {
            for area in [4.0, 400.0, 0.1 * w * h] {
                for with_att in [false, true] {
                    let side = area.sqrt();
                    let o = Observation {
                        u: w * (0.05 + 0.225 * i as f64),
                        v: h * (0.05 + 0.225 * j as f64),
                        area,
                        w: Some(side),
                        h: Some(side),
                        att: with_att.then_some(att),
                    };
                    let e = m.predict(&o);
                    let ok = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
                    if !(ok(&e.ned) && ok(&e.sigma)) {
                        return Err(bad(
                            at,
                            format!(
                                "the fitted parameters predict a non-finite position or σ at pixel ({:.0}, {:.0}), area {area:.0} px² (corrupt or hand-edited values)",
                                o.u, o.v
                            ),
                        ));
                    }
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
#[path = "validate_tests.rs"]
mod tests;
