//! Error metrics (DESIGN.md §4 "Metrics JSON").
//!
//! Per axis of site NED: `mean` signed error, `mad` the MEAN absolute deviation
//! mean(|e − mean(e)|) (what MATLAB's `mad()` and the paper report), `medad` the median absolute
//! deviation median(|e − median(e)|), `rmse`, `p95` the 95th percentile of |e| (linear
//! interpolation between order statistics, as numpy's default). `horizontal_p95` is the 95th
//! percentile of √(e_n² + e_e²). Errors are prediction − truth, metres.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Metrics of one axis, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisMetrics {
    pub mean: f64,
    pub mad: f64,
    pub medad: f64,
    pub rmse: f64,
    pub p95: f64,
}

/// Per-axis metrics keyed n, e, d.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Axes<T> {
    pub n: T,
    pub e: T,
    pub d: T,
}

impl<T: Copy> Axes<T> {
    /// The three values in n, e, d order.
    pub fn to_array(&self) -> [T; 3] {
        [self.n, self.e, self.d]
    }

    /// From n, e, d values.
    pub fn from_array(a: [T; 3]) -> Self {
        Axes {
            n: a[0],
            e: a[1],
            d: a[2],
        }
    }
}

/// The Metrics JSON object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    pub samples: usize,
    pub axes: Axes<AxisMetrics>,
    pub horizontal_p95: f64,
    /// Share of errors within ±1.96σ of the predicted σ, per axis (present when σ is known).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_coverage: Option<Axes<f64>>,
}

/// Metrics of errors `pred − truth`; with `sigma`, also the ±1.96σ coverage.
pub fn metrics(
    pred: &[Vector3<f64>],
    truth: &[Vector3<f64>],
    sigma: Option<&[Vector3<f64>]>,
) -> Metrics {
    assert_eq!(pred.len(), truth.len());
    let err: Vec<Vector3<f64>> = pred.iter().zip(truth).map(|(p, t)| p - t).collect();
    let axis = |k: usize| axis_metrics(&err.iter().map(|e| e[k]).collect::<Vec<_>>());
    let horiz: Vec<f64> = err.iter().map(|e| e.x.hypot(e.y)).collect();
    let sigma_coverage = sigma.map(|s| {
        assert_eq!(s.len(), err.len());
        let cov = |k: usize| {
            let inside = err
                .iter()
                .zip(s)
                .filter(|(e, s)| e[k].abs() <= 1.96 * s[k])
                .count();
            inside as f64 / err.len().max(1) as f64
        };
        Axes::from_array([cov(0), cov(1), cov(2)])
    });
    Metrics {
        samples: err.len(),
        axes: Axes::from_array([axis(0), axis(1), axis(2)]),
        horizontal_p95: percentile(&horiz, 0.95),
        sigma_coverage,
    }
}

/// Metrics of one axis of signed errors.
pub fn axis_metrics(e: &[f64]) -> AxisMetrics {
    if e.is_empty() {
        return AxisMetrics {
            mean: f64::NAN,
            mad: f64::NAN,
            medad: f64::NAN,
            rmse: f64::NAN,
            p95: f64::NAN,
        };
    }
    let n = e.len() as f64;
    let mean = e.iter().sum::<f64>() / n;
    let mad = e.iter().map(|x| (x - mean).abs()).sum::<f64>() / n;
    let med = percentile(e, 0.5);
    let dev: Vec<f64> = e.iter().map(|x| (x - med).abs()).collect();
    let medad = percentile(&dev, 0.5);
    let rmse = (e.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
    let abs: Vec<f64> = e.iter().map(|x| x.abs()).collect();
    AxisMetrics {
        mean,
        mad,
        medad,
        rmse,
        p95: percentile(&abs, 0.95),
    }
}

/// The q-quantile (0..1) with linear interpolation between order statistics (numpy default).
pub fn percentile(values: &[f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let pos = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

/// P(|Z| > z) of a standard normal variable (Abramowitz & Stegun 7.1.26, absolute error
/// below 1.5e-7).
pub fn normal_two_sided_tail(z: f64) -> f64 {
    let x = z.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.327_591_1 * x);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    (poly * (-x * x).exp()).max(f64::MIN_POSITIVE)
}

/// The z for which ±z σ holds a share `coverage` of a normal variable (1.96 for 0.95).
pub fn two_sided_z(coverage: f64) -> f64 {
    let tail = (1.0 - coverage).clamp(1e-12, 1.0);
    let (mut lo, mut hi) = (0.0f64, 10.0f64);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if normal_two_sided_tail(mid) > tail {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {

    #[test]
    fn normal_tails_and_quantiles_are_the_tables() {
        assert!((two_sided_z(0.95) - 1.959_964).abs() < 1e-5);
        assert!((two_sided_z(0.99) - 2.575_829).abs() < 1e-5);
        assert!((normal_two_sided_tail(4.0) - 6.334e-5).abs() < 1e-7);
        assert!((normal_two_sided_tail(0.0) - 1.0).abs() < 1e-6);
    }

    use super::*;

    #[test]
    fn hand_computed_axis() {
        // e = [1, 2, 3, 10]: mean 4; |e−4| = 3,2,1,6 → mad 3; median 2.5, |e−2.5| = 1.5, 0.5,
        // 0.5, 7.5 → medad 1.0; rmse √(114/4); p95 of |e|: pos 2.85 → 3 + 0.85·7 = 8.95.
        let m = axis_metrics(&[1.0, 2.0, 3.0, 10.0]);
        assert!((m.mean - 4.0).abs() < 1e-12);
        assert!((m.mad - 3.0).abs() < 1e-12);
        assert!((m.medad - 1.0).abs() < 1e-12);
        assert!((m.rmse - (114.0f64 / 4.0).sqrt()).abs() < 1e-12);
        assert!((m.p95 - 8.95).abs() < 1e-12);
    }

    #[test]
    fn mad_is_the_mean_not_the_median_deviation() {
        // Skewed errors separate the two definitions.
        let m = axis_metrics(&[0.0, 0.0, 0.0, 0.0, 5.0]);
        assert!((m.mad - 1.6).abs() < 1e-12);
        assert_eq!(m.medad, 0.0);
    }

    #[test]
    fn horizontal_and_coverage() {
        let truth = vec![Vector3::zeros(); 4];
        let pred = vec![
            Vector3::new(3.0, 4.0, 0.0),
            Vector3::new(0.0, 0.0, 1.0),
            Vector3::new(0.0, 0.0, -1.0),
            Vector3::new(0.0, 0.0, 3.0),
        ];
        let sigma = vec![Vector3::repeat(1.0); 4];
        let m = metrics(&pred, &truth, Some(&sigma));
        assert_eq!(m.samples, 4);
        // horizontal errors 5, 0, 0, 0: p95 pos 2.85 between 0 and 5 → 4.25.
        assert!((m.horizontal_p95 - 4.25).abs() < 1e-12);
        let c = m.sigma_coverage.unwrap();
        assert_eq!(c.d, 0.75);
        assert_eq!(c.n, 0.75);
        let json = serde_json::to_value(&m).unwrap();
        assert!(json["axes"]["e"]["mad"].is_number());
    }
}
