//! Filling a patch of the background reference from its surroundings, where the reference
//! has taken in something that is not background: a drone that hovered still from the
//! moment the camera started (the start-up median saw it in every frame).
//!
//! The patch is a transfinite (Coons) interpolation of the one-pixel ring around it: exact on
//! the ring, linear along rows and columns, so a sky gradient and the broad light of clouds
//! come out right. Where the ring is textured (trees, buildings) an interpolation is a guess,
//! and a guess in the reference is a ghost in the difference; such a patch is left alone.

/// Largest robust spread of the ring's values about a plane fitted to them, grey levels,
/// for a patch to be filled (sensor noise is about 2; foliage tens).
pub const MAX_RING_SPREAD: f64 = 4.0;

/// A rectangle of a `width`×`height` grey plane, inside it with a one-pixel ring to spare.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Patch {
    pub x: usize,
    pub y: usize,
    pub w: usize,
    pub h: usize,
}

impl Patch {
    /// The patch of `(x, y, w, h)` (pixels) clipped so that its ring lies inside a
    /// `width`×`height` plane; `None` when nothing is left.
    pub fn clipped(x: i32, y: i32, w: i32, h: i32, width: usize, height: usize) -> Option<Patch> {
        let x0 = x.max(1) as usize;
        let y0 = y.max(1) as usize;
        let x1 = ((x + w) as usize).min(width.saturating_sub(1));
        let y1 = ((y + h) as usize).min(height.saturating_sub(1));
        (x1 > x0 + 1 && y1 > y0 + 1).then_some(Patch {
            x: x0,
            y: y0,
            w: x1 - x0,
            h: y1 - y0,
        })
    }

    /// The ring's pixels (x, y) in order: top row, bottom row, left column, right column.
    fn ring(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        let (x0, y0, x1, y1) = (self.x - 1, self.y - 1, self.x + self.w, self.y + self.h);
        (x0..=x1)
            .map(move |x| (x, y0))
            .chain((x0..=x1).map(move |x| (x, y1)))
            .chain((self.y..y1).map(move |y| (x0, y)))
            .chain((self.y..y1).map(move |y| (x1, y)))
    }
}

/// Robust spread (1.4826 × median absolute residual) of the ring's values of `plane`
/// (row-major, `width` wide) about the least-squares plane through them.
pub fn ring_spread(plane: &[f64], width: usize, p: &Patch) -> f64 {
    let pts: Vec<(f64, f64, f64)> = p
        .ring()
        .map(|(x, y)| (x as f64, y as f64, plane[y * width + x]))
        .collect();
    let n = pts.len() as f64;
    let (mx, my, mz) = pts.iter().fold((0.0, 0.0, 0.0), |a, q| {
        (a.0 + q.0 / n, a.1 + q.1 / n, a.2 + q.2 / n)
    });
    let (mut sxx, mut sxy, mut syy, mut sxz, mut syz) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for &(x, y, z) in &pts {
        let (dx, dy, dz) = (x - mx, y - my, z - mz);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
        sxz += dx * dz;
        syz += dy * dz;
    }
    let det = sxx * syy - sxy * sxy;
    let (a, b) = if det.abs() > 1e-9 {
        ((sxz * syy - syz * sxy) / det, (syz * sxx - sxz * sxy) / det)
    } else {
        (0.0, 0.0)
    };
    let mut res: Vec<f64> = pts
        .iter()
        .map(|&(x, y, z)| (z - mz - a * (x - mx) - b * (y - my)).abs())
        .collect();
    let mid = res.len() / 2;
    1.4826 * *res.select_nth_unstable_by(mid, |p, q| p.total_cmp(q)).1
}

/// Fill `p` of `plane` (row-major, `width` wide) by the Coons interpolation of its ring.
pub fn fill(plane: &mut [f64], width: usize, p: &Patch) {
    let at = |plane: &[f64], x: usize, y: usize| plane[y * width + x];
    let (x0, y0, x1, y1) = (p.x - 1, p.y - 1, p.x + p.w, p.y + p.h);
    let (tl, tr, bl, br) = (
        at(plane, x0, y0),
        at(plane, x1, y0),
        at(plane, x0, y1),
        at(plane, x1, y1),
    );
    let top: Vec<f64> = (p.x..x1).map(|x| at(plane, x, y0)).collect();
    let bottom: Vec<f64> = (p.x..x1).map(|x| at(plane, x, y1)).collect();
    let left: Vec<f64> = (p.y..y1).map(|y| at(plane, x0, y)).collect();
    let right: Vec<f64> = (p.y..y1).map(|y| at(plane, x1, y)).collect();
    let (sw, sh) = ((p.w + 1) as f64, (p.h + 1) as f64);
    for j in 0..p.h {
        let t = (j + 1) as f64 / sh;
        for i in 0..p.w {
            let s = (i + 1) as f64 / sw;
            let v = (1.0 - t) * top[i] + t * bottom[i] + (1.0 - s) * left[j] + s * right[j]
                - ((1.0 - s) * (1.0 - t) * tl
                    + s * (1.0 - t) * tr
                    + (1.0 - s) * t * bl
                    + s * t * br);
            plane[(p.y + j) * width + p.x + i] = v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_gradient_is_filled_exactly_and_a_texture_is_refused() {
        let (w, h) = (60usize, 40usize);
        let sky = |x: usize, y: usize| 150.0 + 0.5 * x as f64 + 0.8 * y as f64;
        let mut plane: Vec<f64> = (0..w * h).map(|i| sky(i % w, i / w)).collect();
        let p = Patch::clipped(20, 10, 15, 12, w, h).unwrap();
        // A dark drone taken into the reference.
        for y in p.y..p.y + p.h {
            for x in p.x..p.x + p.w {
                plane[y * w + x] = 40.0;
            }
        }
        assert!(ring_spread(&plane, w, &p) < 1e-6);
        fill(&mut plane, w, &p);
        for y in p.y..p.y + p.h {
            for x in p.x..p.x + p.w {
                assert!((plane[y * w + x] - sky(x, y)).abs() < 1e-9, "({x}, {y})");
            }
        }
        // Foliage around the patch: alternating ±20 grey levels.
        let textured: Vec<f64> = (0..w * h)
            .map(|i| {
                sky(i % w, i / w)
                    + if (i % w + i / w) % 2 == 0 {
                        20.0
                    } else {
                        -20.0
                    }
            })
            .collect();
        assert!(ring_spread(&textured, w, &p) > MAX_RING_SPREAD);
    }

    #[test]
    fn clipping_keeps_the_ring_inside() {
        let p = Patch::clipped(-5, -5, 20, 20, 30, 30).unwrap();
        assert_eq!((p.x, p.y), (1, 1));
        assert!(Patch::clipped(28, 28, 10, 10, 30, 30).is_none());
    }
}
