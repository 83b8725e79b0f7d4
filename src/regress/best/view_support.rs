//! How far the training's body views reach: a range read from a body view the training did
//! not see is less certain than the cues' noise models say.
//!
//! A quadcopter's silhouette depends on its attitude relative to the camera: seen within a
//! few degrees of the rotor plane the discs are edge-on, nose-on the rear arms hide behind the
//! front ones, and in a turn the blob's area and box change by tens of per cent at one range.
//! The size cues' view factors and the body-view table learn this where the training flew;
//! elsewhere they extrapolate, and every size cue (area, box width, box height) is wrong
//! *together*, so fusing them cannot average the error away. On a randomized tuning scene
//! the drone turning over a landing at 97 m read its range 11 % short with area and width in
//! agreement, nine estimates beyond 4σ of the truth.
//!
//! The size of that error is measured, not set: on held-out time, the fused ln-range errors of
//! rows whose body view the other time folds saw rarely are compared with those of rows seen
//! often. The fit is ε² ≈ a·v + τ²·P/(P + n), with v the fusion's own variance, n the kernel
//! count of other-fold rows near the row's view and P = [`PRIOR_ROWS`] (the rows' worth of
//! evidence at which the view table trusts a view by half; the same Bayesian reading: a view
//! seen by n rows keeps P/(P + n) of the prior variance τ²). τ² is then the variance of the
//! ln range at a view nobody saw, and the range σ of an estimate (the shape the σ model
//! calibrates) grows at its view by a ln-range variance τ²·P/(P + n). Adding it to the
//! calibrated σ instead was measured too: on the integrity bench's tuning half it left 9 of
//! 11 estimates beyond 4σ (against 6 in the shape), since the calibration's scale was set on
//! held-out time that mixes seen and unseen views.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::cues::least_squares;
use super::view_table::{ViewTable, PRIOR_ROWS};

/// Kernel widths tried for the view density, degrees (those of the body-view table).
const BANDWIDTHS_DEG: [f64; 3] = [1.5, 3.0, 6.0];

/// Most rows the density is built from (an even stride over the rest).
const MAX_ROWS: usize = 8000;

/// Held-out squared errors are clipped at this many robust σ² of their bulk: a row where the
/// tracker held a shadow or a bird is not the airframe's view.
const CLIP_SIGMAS: f64 = 4.0;

/// Where the training saw the drone from, and what an unseen view costs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewSupport {
    /// Density of the training's body views (a table of zero residuals; only its row
    /// counts are read).
    pub table: ViewTable,
    /// Variance of the fused ln range at a body view no training row saw, ln(m)².
    pub unseen_var: f64,
}

impl ViewSupport {
    /// Extra variance of the fused ln range (ln(m)²) at body view `b` (unit vector from the
    /// drone to the camera, body FRD): `unseen_var` kept in the share P/(P + n) for the n
    /// training rows seen from near it.
    pub fn var_at(&self, b: &Vector3<f64>) -> f64 {
        self.unseen_var * PRIOR_ROWS / (PRIOR_ROWS + self.table.support(b))
    }

    /// Fit from held-out rows: their body `views`, fused ln-range errors `err` (ln m), the
    /// fusion's own variances `var` (ln(m)²) and contiguous time `fold`s. `None` when the
    /// held-out errors do not grow where views are rare (τ² fits to zero) or there are too few
    /// rows.
    pub fn fit(
        views: &[Vector3<f64>],
        err: &[f64],
        var: &[f64],
        fold: &[usize],
        folds: usize,
    ) -> Option<ViewSupport> {
        let n = views.len();
        if n < 50 || folds < 2 {
            return None;
        }
        let mut e2: Vec<f64> = err.iter().map(|e| e * e).collect();
        // 2.198 × median of squared normal errors is their variance.
        let cap = CLIP_SIGMAS.powi(2) * 2.198 * crate::regress::metrics::percentile(&e2, 0.5);
        e2.iter_mut().for_each(|x| *x = x.min(cap));
        let stride = n.div_ceil(MAX_ROWS).max(1);
        let density = |keep: &dyn Fn(usize) -> bool, h: f64| {
            let rows: Vec<Vector3<f64>> = (0..n)
                .filter(|&i| keep(i) && i % stride == 0)
                .map(|i| views[i])
                .collect();
            // The table's counts are per row of the stride: scale them back to rows.
            let zeros = vec![0.0; rows.len()];
            let mut t = ViewTable::new(&rows, &zeros, h);
            t.scale_rows(stride as f64);
            t
        };
        let mut best: Option<(f64, f64, f64)> = None;
        for deg in BANDWIDTHS_DEG {
            let h = deg.to_radians();
            let tables: Vec<ViewTable> =
                (0..folds).map(|f| density(&|i| fold[i] != f, h)).collect();
            let unseen: Vec<f64> = (0..n)
                .map(|i| PRIOR_ROWS / (PRIOR_ROWS + tables[fold[i]].support(&views[i])))
                .collect();
            let Some((tau2, sse)) = fit_unseen_share(&e2, var, &unseen) else {
                continue;
            };
            if best.is_none_or(|(_, _, s)| sse < s) {
                best = Some((h, tau2, sse));
            }
        }
        let (h, tau2, _) = best?;
        Some(ViewSupport {
            table: density(&|_| true, h),
            unseen_var: tau2,
        })
    }
}

/// Non-negative least squares of `e2` ≈ a·`var` + τ²·`unseen`: (τ², sum of squared
/// residuals), `None` when τ² is not positive.
fn fit_unseen_share(e2: &[f64], var: &[f64], unseen: &[f64]) -> Option<(f64, f64)> {
    let rows: Vec<[f64; 2]> = var.iter().zip(unseen).map(|(&v, &u)| [v, u]).collect();
    let [a, tau2] = least_squares::<2>(&rows, e2, 1e-12);
    if !(tau2 > 0.0 && tau2.is_finite()) {
        return None;
    }
    // With a negative `a` the unseen share alone explains the errors.
    let (a, tau2) = if a >= 0.0 {
        (a, tau2)
    } else {
        let su: f64 = unseen.iter().map(|u| u * u).sum();
        let t = e2.iter().zip(unseen).map(|(e, u)| e * u).sum::<f64>() / su.max(1e-300);
        (0.0, t)
    };
    let sse = e2
        .iter()
        .zip(&rows)
        .map(|(e, r)| (e - a * r[0] - tau2 * r[1]).powi(2))
        .sum();
    (tau2 > 0.0).then_some((tau2, sse))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    fn view(az_deg: f64, el_deg: f64) -> Vector3<f64> {
        let (a, e) = (az_deg.to_radians(), el_deg.to_radians());
        Vector3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin())
    }

    /// Five time folds; folds 0–3 fly azimuths −30…30°, fold 4 turns to 60…120°, where the
    /// silhouette reads the range `view_err` off (plus noise σ 0.02 everywhere).
    fn turning_flight(view_err: f64) -> (Vec<Vector3<f64>>, Vec<f64>, Vec<f64>, Vec<usize>) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let noise = Normal::new(0.0, 0.02).unwrap();
        let (mut v, mut e, mut var, mut fold) = (vec![], vec![], vec![], vec![]);
        for f in 0..5 {
            for _ in 0..400 {
                let el = rng.gen_range(2.0..8.0);
                let (az, bias) = if f < 4 {
                    (rng.gen_range(-30.0..30.0), 0.0)
                } else {
                    (
                        rng.gen_range(60.0..120.0),
                        view_err * rng.gen_range(-1.0..1.0),
                    )
                };
                v.push(view(az, el));
                e.push(bias + noise.sample(&mut rng));
                var.push(0.02f64.powi(2));
                fold.push(f);
            }
        }
        (v, e, var, fold)
    }

    #[test]
    fn a_view_the_training_did_not_see_carries_the_error_such_views_showed_on_held_out_time() {
        let (v, e, var, fold) = turning_flight(0.12);
        let s = ViewSupport::fit(&v, &e, &var, &fold, 5).expect("unseen views cost");
        // Uniform ±0.12 has variance 0.0048; the fit sees it through the clip and the share.
        assert!(
            s.unseen_var > 0.002 && s.unseen_var < 0.01,
            "{}",
            s.unseen_var
        );
        // Seen views (now in the table: all folds) add nearly nothing; views never flown the
        // whole τ².
        let seen = s.var_at(&view(0.0, 5.0));
        let never = s.var_at(&view(-150.0, 40.0));
        assert!(seen < 0.02 * s.unseen_var, "{seen}");
        assert!(
            (never - s.unseen_var).abs() < 1e-9 * s.unseen_var,
            "{never}"
        );
        // Counter-check: where a held-out turn reads as well as the rest, there is no term.
        let (v, e, var, fold) = turning_flight(0.0);
        assert!(ViewSupport::fit(&v, &e, &var, &fold, 5).is_none_or(|s| s.unseen_var < 2e-4));
    }

    #[test]
    fn too_few_rows_fit_nothing() {
        let v = vec![view(0.0, 5.0); 10];
        assert!(ViewSupport::fit(&v, &[0.1; 10], &[1e-4; 10], &[0; 10], 5).is_none());
    }
}
