//! The PNG of `bench sites`: every estimate's horizontal error against its range from the
//! camera, over all sites, with the 50 % and 95 % curves per range bin.

use std::path::Path;

use plotters::prelude::*;

use super::bench_sites::SiteRow;
use super::plots::{ensure_font, plot_err};
use crate::error::Result;

/// Width of a range bin of the curves, metres, and the fewest estimates a bin needs.
const BIN_M: f64 = 10.0;
const MIN_BIN: usize = 20;

/// The q-quantile (0..1) of sorted values.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// (bin centre, p50, p95) of the errors per range bin with at least [`MIN_BIN`] estimates.
pub fn curves(points: &[(f64, f64)]) -> Vec<(f64, f64, f64)> {
    let top = points.iter().map(|p| p.0).fold(0.0, f64::max);
    (0..=(top / BIN_M) as usize)
        .filter_map(|b| {
            let (lo, hi) = (b as f64 * BIN_M, (b + 1) as f64 * BIN_M);
            let mut e: Vec<f64> = points
                .iter()
                .filter(|p| p.0 >= lo && p.0 < hi)
                .map(|p| p.1)
                .collect();
            if e.len() < MIN_BIN {
                return None;
            }
            e.sort_by(f64::total_cmp);
            Some((lo + BIN_M / 2.0, quantile(&e, 0.5), quantile(&e, 0.95)))
        })
        .collect()
}

/// Draw the plot to `path`.
pub fn error_vs_range(path: &Path, rows: &[SiteRow]) -> Result<()> {
    ensure_font()?;
    let points: Vec<(f64, f64)> = rows
        .iter()
        .flat_map(|r| r.errors_by_range.clone())
        .collect();
    let c = curves(&points);
    let x_max = points.iter().map(|p| p.0).fold(10.0, f64::max) * 1.05;
    let y_max = c.iter().map(|b| b.2).fold(1.0, f64::max) * 2.0;
    let root = BitMapBackend::new(path, (1100, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "bench sites: horizontal error vs range, {} estimates from {} sites",
                points.len(),
                rows.len()
            ),
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..x_max, 0.0..y_max)
        .map_err(|e| plot_err(path, e))?;
    chart
        .configure_mesh()
        .x_desc("range from the camera, m")
        .y_desc("horizontal error, m")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(|e| plot_err(path, e))?;
    chart
        .draw_series(
            points
                .iter()
                .filter(|p| p.1 <= y_max)
                .map(|&p| Circle::new(p, 1, BLUE.mix(0.25).filled())),
        )
        .map_err(|e| plot_err(path, e))?
        .label("estimate")
        .legend(|(x, y)| Circle::new((x + 10, y), 3, BLUE.filled()));
    for (name, pick, colour) in [("50 %", 1usize, BLACK), ("95 %", 2usize, RED)] {
        chart
            .draw_series(LineSeries::new(
                c.iter().map(|b| (b.0, if pick == 1 { b.1 } else { b.2 })),
                colour.stroke_width(3),
            ))
            .map_err(|e| plot_err(path, e))?
            .label(name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3))
            });
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 16))
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| plot_err(path, e))?;
    root.present().map_err(|e| plot_err(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curves_give_each_full_bin_its_median_and_95th_percentile() {
        // Bin 0–10 m: errors 0..100 (×0.01 m); bin 10–20 m: 5 points only (left out).
        let mut pts: Vec<(f64, f64)> = (0..=100).map(|i| (5.0, i as f64 * 0.01)).collect();
        pts.extend((0..5).map(|_| (15.0, 9.0)));
        let c = curves(&pts);
        assert_eq!(c.len(), 1);
        assert_eq!(c[0].0, 5.0);
        assert!(
            (c[0].1 - 0.5).abs() < 1e-9 && (c[0].2 - 0.95).abs() < 1e-9,
            "{c:?}"
        );
    }
}
