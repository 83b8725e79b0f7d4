//! Anti-aliased coverage of 2D shapes on the pixel grid.
//!
//! Image coordinates are continuous pixels: pixel column `i` covers `[i, i+1)`, so its centre
//! is `i + 0.5` (the same convention as [`crate::camera::PinholeCamera::project`] with the
//! principal point at `width/2`). Coverage is exact up to the supersampling of boundary
//! pixels: pixels whose centre is farther than half a pixel diagonal from every boundary are
//! classified by a conservative distance bound, the rest are supersampled.

use nalgebra::{Matrix2, Vector2};

/// A filled 2D shape in image coordinates (pixels).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Ellipse {x : (x−c)ᵀ Q (x−c) ≤ 1}; `semi_minor` is its smallest semi-axis (px).
    Ellipse {
        c: Vector2<f64>,
        q: Matrix2<f64>,
        semi_minor: f64,
        half_extent: Vector2<f64>,
    },
    /// All points within `r` pixels of the segment `a`–`b`.
    Capsule {
        a: Vector2<f64>,
        b: Vector2<f64>,
        r: f64,
    },
}

/// Below this semi-axis (px) an ellipse is thickened: a projected disc seen exactly edge-on
/// must still cover something.
const MIN_SEMI_AXIS_PX: f64 = 0.05;

impl Shape {
    /// The ellipse {x : (x−c)ᵀ E⁻¹ (x−c) ≤ 1} for a symmetric positive semi-definite shape
    /// matrix `e` (px²), e.g. `J M Jᵀ` of a projected ellipsoid.
    pub fn ellipse(c: Vector2<f64>, e: Matrix2<f64>) -> Shape {
        let e = (e + e.transpose()) * 0.5 + Matrix2::identity() * MIN_SEMI_AXIS_PX.powi(2);
        let eig = e.symmetric_eigen();
        let lo = eig.eigenvalues.min().max(MIN_SEMI_AXIS_PX.powi(2));
        let q = e.try_inverse().unwrap_or_else(|| Matrix2::identity() / lo);
        Shape::Ellipse {
            c,
            q,
            semi_minor: lo.sqrt(),
            half_extent: Vector2::new(e[(0, 0)].max(0.0).sqrt(), e[(1, 1)].max(0.0).sqrt()),
        }
    }

    /// A disc of radius `r` px.
    pub fn disc(c: Vector2<f64>, r: f64) -> Shape {
        Shape::ellipse(c, Matrix2::identity() * r * r)
    }

    /// Axis-aligned bounds (u0, v0, u1, v1), pixels.
    pub fn bounds(&self) -> (f64, f64, f64, f64) {
        match *self {
            Shape::Ellipse { c, half_extent, .. } => (
                c.x - half_extent.x,
                c.y - half_extent.y,
                c.x + half_extent.x,
                c.y + half_extent.y,
            ),
            Shape::Capsule { a, b, r } => (
                a.x.min(b.x) - r,
                a.y.min(b.y) - r,
                a.x.max(b.x) + r,
                a.y.max(b.y) + r,
            ),
        }
    }

    /// Whether point (u, v) is inside.
    #[inline]
    pub fn contains(&self, u: f64, v: f64) -> bool {
        match *self {
            Shape::Ellipse { c, q, .. } => {
                let (x, y) = (u - c.x, v - c.y);
                q[(0, 0)] * x * x + 2.0 * q[(0, 1)] * x * y + q[(1, 1)] * y * y <= 1.0
            }
            Shape::Capsule { a, b, r } => segment_dist2(a, b, u, v) <= r * r,
        }
    }

    /// A signed distance from (u, v) to the boundary (negative inside) whose magnitude never
    /// exceeds the true distance: safe for deciding that a whole pixel is in or out.
    #[inline]
    pub fn distance_bound(&self, u: f64, v: f64) -> f64 {
        match *self {
            Shape::Ellipse {
                c, q, semi_minor, ..
            } => {
                let (x, y) = (u - c.x, v - c.y);
                let m = q[(0, 0)] * x * x + 2.0 * q[(0, 1)] * x * y + q[(1, 1)] * y * y;
                // In the ellipse's normalised frame the distance is sqrt(m) − 1; mapping back
                // shrinks distances by at most the smallest semi-axis.
                (m.sqrt() - 1.0) * semi_minor
            }
            Shape::Capsule { a, b, r } => segment_dist2(a, b, u, v).sqrt() - r,
        }
    }
}

#[inline]
fn segment_dist2(a: Vector2<f64>, b: Vector2<f64>, u: f64, v: f64) -> f64 {
    let ab = b - a;
    let (px, py) = (u - a.x, v - a.y);
    let len2 = ab.norm_squared();
    let t = if len2 > 0.0 {
        ((px * ab.x + py * ab.y) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (dx, dy) = (px - t * ab.x, py - t * ab.y);
    dx * dx + dy * dy
}

/// Per-pixel coverage (0..1) of a union of shapes over a rectangle of the image.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Coverage {
    /// Left column of the rectangle, pixels.
    pub x0: i32,
    /// Top row of the rectangle, pixels.
    pub y0: i32,
    /// Width, pixels.
    pub w: usize,
    /// Height, pixels.
    pub h: usize,
    /// Row-major coverage, `w * h` values in 0..=1.
    pub alpha: Vec<f32>,
}

impl Coverage {
    /// Coverage at image pixel (x, y) (0 outside the rectangle).
    pub fn at(&self, x: i32, y: i32) -> f32 {
        let (dx, dy) = (x - self.x0, y - self.y0);
        if dx < 0 || dy < 0 || dx as usize >= self.w || dy as usize >= self.h {
            return 0.0;
        }
        self.alpha[dy as usize * self.w + dx as usize]
    }

    /// Σ coverage: the silhouette area, pixels².
    pub fn area(&self) -> f64 {
        self.alpha.iter().map(|&a| a as f64).sum()
    }

    /// Coverage-weighted centroid (u, v) of pixel centres, pixels; `None` when empty.
    pub fn centroid(&self) -> Option<(f64, f64)> {
        let (mut s, mut su, mut sv) = (0.0, 0.0, 0.0);
        for r in 0..self.h {
            for c in 0..self.w {
                let a = self.alpha[r * self.w + c] as f64;
                if a > 0.0 {
                    s += a;
                    su += a * (self.x0 as f64 + c as f64 + 0.5);
                    sv += a * (self.y0 as f64 + r as f64 + 0.5);
                }
            }
        }
        (s > 0.0).then(|| (su / s, sv / s))
    }

    /// Bounding box (x0, y0, w, h) of pixels with coverage ≥ `min_alpha`, pixels.
    pub fn bbox(&self, min_alpha: f32) -> Option<(i32, i32, i32, i32)> {
        let (mut x0, mut y0, mut x1, mut y1) = (i32::MAX, i32::MAX, i32::MIN, i32::MIN);
        for r in 0..self.h {
            for c in 0..self.w {
                if self.alpha[r * self.w + c] >= min_alpha {
                    let (x, y) = (self.x0 + c as i32, self.y0 + r as i32);
                    x0 = x0.min(x);
                    y0 = y0.min(y);
                    x1 = x1.max(x);
                    y1 = y1.max(y);
                }
            }
        }
        (x0 <= x1).then(|| (x0, y0, x1 - x0 + 1, y1 - y0 + 1))
    }
}

/// Rasterise the union of `shapes` clipped to a `width`×`height` image with `ss`×`ss`
/// supersampling of boundary pixels.
pub fn rasterize(shapes: &[Shape], width: u32, height: u32, ss: usize) -> Coverage {
    if shapes.is_empty() {
        return Coverage::default();
    }
    let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for s in shapes {
        let (a, b, c, d) = s.bounds();
        u0 = u0.min(a);
        v0 = v0.min(b);
        u1 = u1.max(c);
        v1 = v1.max(d);
    }
    let x0 = (u0.floor() as i64 - 1).clamp(0, width as i64) as i32;
    let y0 = (v0.floor() as i64 - 1).clamp(0, height as i64) as i32;
    let x1 = (u1.ceil() as i64 + 1).clamp(0, width as i64) as i32;
    let y1 = (v1.ceil() as i64 + 1).clamp(0, height as i64) as i32;
    let (w, h) = ((x1 - x0).max(0) as usize, (y1 - y0).max(0) as usize);
    let mut alpha = vec![0f32; w * h];
    let bounds: Vec<_> = shapes.iter().map(|s| s.bounds()).collect();
    let ss = ss.max(1);
    let step = 1.0 / ss as f64;
    let inv = 1.0 / (ss * ss) as f32;
    const HALF_DIAG: f64 = std::f64::consts::FRAC_1_SQRT_2 + 1e-9;
    let mut near: Vec<&Shape> = Vec::with_capacity(shapes.len());
    for r in 0..h {
        let y = y0 as f64 + r as f64;
        for c in 0..w {
            let x = x0 as f64 + c as f64;
            let (cu, cv) = (x + 0.5, y + 0.5);
            near.clear();
            let mut full = false;
            for (s, b) in shapes.iter().zip(&bounds) {
                if cu < b.0 - 1.0 || cu > b.2 + 1.0 || cv < b.1 - 1.0 || cv > b.3 + 1.0 {
                    continue;
                }
                let d = s.distance_bound(cu, cv);
                if d <= -HALF_DIAG {
                    full = true;
                    break;
                }
                if d < HALF_DIAG {
                    near.push(s);
                }
            }
            let a = if full {
                1.0
            } else if near.is_empty() {
                0.0
            } else {
                let mut n = 0u32;
                for sy in 0..ss {
                    let pv = y + (sy as f64 + 0.5) * step;
                    for sx in 0..ss {
                        let pu = x + (sx as f64 + 0.5) * step;
                        if near.iter().any(|s| s.contains(pu, pv)) {
                            n += 1;
                        }
                    }
                }
                n as f32 * inv
            };
            alpha[r * w + c] = a;
        }
    }
    Coverage {
        x0,
        y0,
        w,
        h,
        alpha,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disc_area_and_centroid_are_exact_to_supersampling() {
        let c = Vector2::new(100.3, 50.8);
        let cov = rasterize(&[Shape::disc(c, 6.0)], 200, 100, 8);
        let area = std::f64::consts::PI * 36.0;
        assert!((cov.area() / area - 1.0).abs() < 0.005, "{}", cov.area());
        let (u, v) = cov.centroid().unwrap();
        assert!((u - c.x).abs() < 0.01 && (v - c.y).abs() < 0.01, "{u} {v}");
    }

    #[test]
    fn thin_rotated_ellipse_matches_brute_force_supersampling() {
        // A rotor disc seen nearly edge-on: semi-axes 9 and 0.4 px, rotated 30 degrees.
        let (ca, sa) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
        let rot = Matrix2::new(ca, -sa, sa, ca);
        let e = rot * Matrix2::new(81.0, 0.0, 0.0, 0.16) * rot.transpose();
        let s = Shape::ellipse(Vector2::new(40.2, 30.7), e);
        let fast = rasterize(&[s], 80, 60, 8);
        let mut brute = 0.0;
        for y in 0..60 {
            for x in 0..80 {
                for sy in 0..8 {
                    for sx in 0..8 {
                        let (u, v) = (
                            x as f64 + (sx as f64 + 0.5) / 8.0,
                            y as f64 + (sy as f64 + 0.5) / 8.0,
                        );
                        if s.contains(u, v) {
                            brute += 1.0 / 64.0;
                        }
                    }
                }
            }
        }
        assert!(
            (fast.area() - brute).abs() < 1e-6,
            "{} vs {brute}",
            fast.area()
        );
    }

    #[test]
    fn capsule_union_and_clipping() {
        let a = Shape::Capsule {
            a: Vector2::new(-5.0, 10.0),
            b: Vector2::new(20.0, 10.0),
            r: 1.0,
        };
        let cov = rasterize(&[a], 30, 30, 8);
        assert_eq!(cov.x0, 0);
        // Clipped at u = 0: 20 px of length × 2 px thickness + a half-disc cap on the right.
        let expect = 20.0 * 2.0 + std::f64::consts::PI / 2.0;
        assert!((cov.area() - expect).abs() < 0.1, "{}", cov.area());
        assert_eq!(cov.bbox(0.5), Some((0, 9, 21, 2)));
    }
}
