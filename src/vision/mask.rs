//! Ignore masks: polygons (full-resolution pixels) where motion is not a drone — trees,
//! roads, flags. Detection skips them at every scale.

use opencv::core::{Mat, Point, Scalar, Vector, CV_8UC1};
use opencv::imgproc;
use opencv::prelude::*;

/// A polygon in full-resolution image pixels, vertices in order.
pub type Polygon = Vec<[f64; 2]>;

/// Check one polygon: at least 3 finite vertices inside (or on) a `width`×`height` image,
/// non-zero area, no two edges crossing. The message says what is wrong.
pub fn validate_polygon(poly: &Polygon, width: u32, height: u32) -> Result<(), String> {
    if poly.len() < 3 {
        return Err(format!(
            "a polygon needs at least 3 vertices, this one has {}",
            poly.len()
        ));
    }
    for (i, p) in poly.iter().enumerate() {
        if !p[0].is_finite() || !p[1].is_finite() {
            return Err(format!("vertex {i} is not a finite number"));
        }
        if p[0] < 0.0 || p[1] < 0.0 || p[0] > width as f64 || p[1] > height as f64 {
            return Err(format!(
                "vertex {i} ({}, {}) is outside the {width}x{height} image",
                p[0], p[1]
            ));
        }
    }
    let n = poly.len();
    for i in 0..n {
        for j in i + 1..n {
            // Adjacent edges share a vertex; skip them.
            if j == i + 1 || (i == 0 && j == n - 1) {
                continue;
            }
            if segments_cross(poly[i], poly[(i + 1) % n], poly[j], poly[(j + 1) % n]) {
                return Err(format!(
                    "edges {i} and {j} cross (self-intersecting polygon)"
                ));
            }
        }
    }
    let area2: f64 = (0..n)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum();
    if area2.abs() < 1e-9 {
        return Err("the polygon has zero area".into());
    }
    Ok(())
}

fn segments_cross(a: [f64; 2], b: [f64; 2], c: [f64; 2], d: [f64; 2]) -> bool {
    let orient = |p: [f64; 2], q: [f64; 2], r: [f64; 2]| {
        (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
    };
    let (d1, d2) = (orient(c, d, a), orient(c, d, b));
    let (d3, d4) = (orient(a, b, c), orient(a, b, d));
    ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
}

/// Rasterised "keep" masks: 255 where detection may look, 0 inside ignore polygons.
#[derive(Debug)]
pub struct IgnoreMask {
    /// Full resolution.
    pub full: Mat,
    /// Processing scale (1/`div` of the full size).
    pub small: Mat,
}

impl IgnoreMask {
    /// Rasterise `polygons` for a `width`×`height` image processed at 1/`div` scale.
    /// `None` when there are no polygons.
    pub fn build(
        polygons: &[Polygon],
        width: u32,
        height: u32,
        div: i32,
    ) -> opencv::Result<Option<IgnoreMask>> {
        if polygons.is_empty() {
            return Ok(None);
        }
        let fill = |w: i32, h: i32, s: f64| -> opencv::Result<Mat> {
            let mut m = Mat::new_rows_cols_with_default(h, w, CV_8UC1, Scalar::all(255.0))?;
            let mut pts = Vector::<Vector<Point>>::new();
            for poly in polygons {
                // Fixed-point vertices (4 fractional bits) keep sub-pixel polygon edges.
                let v: Vector<Point> = poly
                    .iter()
                    .map(|p| {
                        Point::new(
                            (p[0] * s * 16.0).round() as i32,
                            (p[1] * s * 16.0).round() as i32,
                        )
                    })
                    .collect();
                pts.push(v);
            }
            imgproc::fill_poly(
                &mut m,
                &pts,
                Scalar::all(0.0),
                imgproc::LINE_8,
                4,
                Point::new(0, 0),
            )?;
            Ok(m)
        };
        let sw = (width as i32 + div - 1) / div;
        let sh = (height as i32 + div - 1) / div;
        Ok(Some(IgnoreMask {
            full: fill(width as i32, height as i32, 1.0)?,
            small: fill(sw, sh, 1.0 / div as f64)?,
        }))
    }

    /// Whether full-resolution pixel (x, y) may be used.
    pub fn keeps(&self, x: i32, y: i32) -> bool {
        self.full
            .at_2d::<u8>(y, x)
            .map(|&v| v != 0)
            .unwrap_or(false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polygons_are_validated_with_reasons() {
        let ok = vec![[10.0, 10.0], [100.0, 10.0], [100.0, 50.0], [10.0, 50.0]];
        assert!(validate_polygon(&ok, 200, 100).is_ok());
        let e = validate_polygon(&vec![[0.0, 0.0], [1.0, 1.0]], 200, 100).unwrap_err();
        assert!(e.contains("at least 3"), "{e}");
        let e =
            validate_polygon(&vec![[0.0, 0.0], [300.0, 0.0], [0.0, 50.0]], 200, 100).unwrap_err();
        assert!(e.contains("outside"), "{e}");
        let e =
            validate_polygon(&vec![[0.0, 0.0], [10.0, 10.0], [20.0, 20.0]], 200, 100).unwrap_err();
        assert!(e.contains("zero area"), "{e}");
        let bow = vec![[0.0, 0.0], [50.0, 50.0], [50.0, 0.0], [0.0, 50.0]];
        let e = validate_polygon(&bow, 200, 100).unwrap_err();
        assert!(e.contains("cross"), "{e}");
        let nan = vec![[0.0, 0.0], [f64::NAN, 5.0], [5.0, 5.0]];
        assert!(validate_polygon(&nan, 200, 100)
            .unwrap_err()
            .contains("finite"));
    }

    #[test]
    fn mask_blanks_polygon_interior_at_both_scales() {
        let poly = vec![[40.0, 20.0], [120.0, 20.0], [120.0, 60.0], [40.0, 60.0]];
        let m = IgnoreMask::build(&[poly], 200, 100, 4).unwrap().unwrap();
        assert!(!m.keeps(80, 40));
        assert!(m.keeps(10, 10));
        assert!(m.keeps(130, 40));
        assert_eq!(*m.small.at_2d::<u8>(10, 20).unwrap(), 0);
        assert_eq!(*m.small.at_2d::<u8>(2, 2).unwrap(), 255);
        assert_eq!((m.small.cols(), m.small.rows()), (50, 25));
    }
}
