//! Human-readable tables of metrics (the paper's "mean / MAD" form plus RMSE and p95).

use crate::regress::metrics::Metrics;

/// Header line matching [`metrics_row`].
pub fn metrics_header(first: &str) -> String {
    format!(
        "{first:<26} {:>7}  {:>15} {:>15} {:>15}  {:>17}  {:>7}  {:>14}",
        "rows",
        "n mean / MAD",
        "e mean / MAD",
        "d mean / MAD",
        "RMSE n/e/d",
        "hp95",
        "±1.96σ n/e/d"
    )
}

/// One table row: mean / MAD per axis, RMSE per axis, horizontal p95, σ coverage.
pub fn metrics_row(label: &str, m: &Metrics) -> String {
    let a = m.axes.to_array();
    let cover = m
        .sigma_coverage
        .map(|c| format!("{:.0}/{:.0}/{:.0} %", 100.0 * c.n, 100.0 * c.e, 100.0 * c.d))
        .unwrap_or_else(|| "-".into());
    format!(
        "{label:<26} {:>7}  {:>6.2} / {:<6.3} {:>6.2} / {:<6.3} {:>6.2} / {:<6.3}  {:>5.2}/{:>5.2}/{:>5.2}  {:>6.2}m  {:>14}",
        m.samples,
        a[0].mean,
        a[0].mad,
        a[1].mean,
        a[1].mad,
        a[2].mean,
        a[2].mad,
        a[0].rmse,
        a[1].rmse,
        a[2].rmse,
        m.horizontal_p95,
        cover
    )
}
