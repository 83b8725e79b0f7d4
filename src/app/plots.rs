//! PNG plots of estimates against the truth (the paper's Figures 1, 4 and 5): a top view of
//! the true and estimated tracks with the camera, the error along time, and per-axis error
//! histograms. Text is drawn with DejaVu Sans (Debian's fonts-dejavu-core, installed by
//! scripts/setup.sh).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use nalgebra::Vector3;
use plotters::prelude::*;

use crate::error::{Error, Result};

/// What to plot: matched estimates and truth, site or EKF NED metres.
pub struct PlotData<'a> {
    /// Title prefix (the run's name).
    pub title: &'a str,
    /// Sample times, seconds.
    pub t_s: &'a [f64],
    pub truth: &'a [Vector3<f64>],
    pub estimate: &'a [Vector3<f64>],
    /// Camera position (same frame), drawn on the top view.
    pub camera: Option<Vector3<f64>>,
}

const FONT_PATHS: [&str; 2] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

pub(crate) fn ensure_font() -> Result<()> {
    static FONT: OnceLock<std::result::Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let bytes = FONT_PATHS
            .iter()
            .find_map(|p| std::fs::read(p).ok())
            .ok_or_else(|| {
                format!(
                    "no DejaVu Sans font at {} (install fonts-dejavu-core)",
                    FONT_PATHS[0]
                )
            })?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| "DejaVu Sans could not be parsed".to_string())
    })
    .clone()
    .map_err(Error::Runtime)
}

pub(crate) fn plot_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::bad_input(path, format!("plot: {e}"))
}

fn bounds(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(0.5);
    (lo - pad, hi + pad)
}

/// Write the three plots into `dir`; returns their paths.
pub fn write_plots(dir: &Path, data: &PlotData) -> Result<Vec<PathBuf>> {
    ensure_font()?;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, "create", e))?;
    let paths = vec![
        dir.join("top_view.png"),
        dir.join("error_time.png"),
        dir.join("error_histograms.png"),
    ];
    top_view(&paths[0], data)?;
    error_time(&paths[1], data)?;
    histograms(&paths[2], data)?;
    Ok(paths)
}

fn top_view(path: &Path, d: &PlotData) -> Result<()> {
    let root = BitMapBackend::new(path, (1000, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let pts = d.truth.iter().chain(d.estimate).chain(d.camera.iter());
    let (n0, n1) = bounds(pts.clone().map(|p| p.x));
    let (e0, e1) = bounds(pts.map(|p| p.y));
    // Square metres: give both axes the same span.
    let span = (n1 - n0).max(e1 - e0);
    let (nc, ec) = ((n0 + n1) / 2.0, (e0 + e1) / 2.0);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{}: top view (north up)", d.title),
            ("sans-serif", 24),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(
            ec - span / 2.0..ec + span / 2.0,
            nc - span / 2.0..nc + span / 2.0,
        )
        .map_err(|e| plot_err(path, e))?;
    chart
        .configure_mesh()
        .x_desc("east, m")
        .y_desc("north, m")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(|e| plot_err(path, e))?;
    chart
        .draw_series(LineSeries::new(
            d.truth.iter().map(|p| (p.y, p.x)),
            BLACK.stroke_width(2),
        ))
        .map_err(|e| plot_err(path, e))?
        .label("truth (GNSS)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    chart
        .draw_series(
            d.estimate
                .iter()
                .map(|p| Circle::new((p.y, p.x), 2, RED.mix(0.5).filled())),
        )
        .map_err(|e| plot_err(path, e))?
        .label("camera estimate")
        .legend(|(x, y)| Circle::new((x + 10, y), 3, RED.filled()));
    if let Some(c) = d.camera {
        chart
            .draw_series(std::iter::once(TriangleMarker::new(
                (c.y, c.x),
                10,
                BLUE.filled(),
            )))
            .map_err(|e| plot_err(path, e))?
            .label("camera")
            .legend(|(x, y)| TriangleMarker::new((x + 10, y), 6, BLUE.filled()));
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 16))
        .border_style(BLACK)
        .background_style(WHITE.mix(0.85))
        .draw()
        .map_err(|e| plot_err(path, e))?;
    root.present().map_err(|e| plot_err(path, e))
}

fn errors(d: &PlotData) -> Vec<Vector3<f64>> {
    d.estimate.iter().zip(d.truth).map(|(e, t)| e - t).collect()
}

fn error_time(path: &Path, d: &PlotData) -> Result<()> {
    let err = errors(d);
    let root = BitMapBackend::new(path, (1200, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let (t0, t1) = bounds(d.t_s.iter().copied());
    let (y0, y1) = bounds(err.iter().flat_map(|e| [e.x, e.y, e.z]));
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{}: error along time", d.title), ("sans-serif", 24))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(t0..t1, y0..y1)
        .map_err(|e| plot_err(path, e))?;
    chart
        .configure_mesh()
        .x_desc("time, s")
        .y_desc("estimate − truth, m")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(|e| plot_err(path, e))?;
    for (k, (name, color)) in [("north", RED), ("east", GREEN), ("down", BLUE)]
        .into_iter()
        .enumerate()
    {
        chart
            .draw_series(LineSeries::new(
                d.t_s.iter().zip(&err).map(|(t, e)| (*t, e[k])),
                color.stroke_width(1),
            ))
            .map_err(|e| plot_err(path, e))?
            .label(name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 16))
        .border_style(BLACK)
        .background_style(WHITE.mix(0.85))
        .draw()
        .map_err(|e| plot_err(path, e))?;
    root.present().map_err(|e| plot_err(path, e))
}

fn histograms(path: &Path, d: &PlotData) -> Result<()> {
    let err = errors(d);
    let root = BitMapBackend::new(path, (1500, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let panels = root.split_evenly((1, 3));
    for (k, (panel, name)) in panels.iter().zip(["north", "east", "down"]).enumerate() {
        let vals: Vec<f64> = err.iter().map(|e| e[k]).collect();
        let (lo, hi) = bounds(vals.iter().copied());
        let bins = 40usize;
        let width = (hi - lo) / bins as f64;
        let mut counts = vec![0u32; bins];
        for v in &vals {
            let b = (((v - lo) / width) as usize).min(bins - 1);
            counts[b] += 1;
        }
        let top = counts.iter().copied().max().unwrap_or(1).max(1);
        let mut chart = ChartBuilder::on(panel)
            .caption(format!("{} error", name), ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(35)
            .y_label_area_size(50)
            .build_cartesian_2d(lo..hi, 0u32..top + top / 10 + 1)
            .map_err(|e| plot_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc("m")
            .y_desc("frames")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| plot_err(path, e))?;
        chart
            .draw_series(counts.iter().enumerate().map(|(b, &c)| {
                let x0 = lo + width * b as f64;
                Rectangle::new([(x0, 0), (x0 + width, c)], BLUE.mix(0.6).filled())
            }))
            .map_err(|e| plot_err(path, e))?;
    }
    root.present().map_err(|e| plot_err(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_three_pngs() {
        let t: Vec<f64> = (0..200).map(|i| i as f64 * 0.04).collect();
        let truth: Vec<Vector3<f64>> = t
            .iter()
            .map(|&t| Vector3::new(10.0 * t, 5.0 * t, -20.0))
            .collect();
        let est: Vec<Vector3<f64>> = truth
            .iter()
            .enumerate()
            .map(|(i, p)| p + Vector3::new((i as f64).sin(), (i as f64).cos(), 0.1))
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let keep = std::env::var_os("GROUNDCAM_KEEP_PLOTS").map(PathBuf::from);
        let out = keep.as_deref().unwrap_or(dir.path());
        let data = PlotData {
            title: "test",
            t_s: &t,
            truth: &truth,
            estimate: &est,
            camera: Some(Vector3::new(-30.0, -30.0, 0.0)),
        };
        let paths = write_plots(out, &data).unwrap();
        for p in paths {
            let bytes = std::fs::read(&p).unwrap();
            assert!(
                bytes.len() > 5000 && bytes.starts_with(b"\x89PNG"),
                "{}",
                p.display()
            );
        }
    }
}
