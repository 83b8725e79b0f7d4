//! The airframe's own size table: what a cue's smooth view factor misses, as a function of
//! the view in the drone's body frame, learned from the training rows.
//!
//! The view terms of [`super::cues::PHI`] are a handful of global harmonics; the true
//! silhouette of a quadcopter has sharp features they cannot follow — seen from within a few
//! degrees of the rotor plane the discs are edge-on and the area changes by tens of per cent
//! per degree of elevation, and nose-on the rear rotors hide behind the front ones. On the
//! northwest scenario the fitted factor read the area 6 % high over a nose-on, 3°-elevation
//! approach, and the survey's rows seen from the same body views showed the same residual
//! (+0.021 in ln range, against +0.03 on the landing). Those residuals are a property of the
//! airframe, the same on the survey and the landing, so a kernel average of them over nearby
//! body views, shrunk towards zero where few rows saw that view, corrects the factor where the
//! training has seen the view and leaves it alone where it has not.

use std::collections::BTreeMap;
use std::sync::OnceLock;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Rows' worth of evidence a correction needs to reach half its kernel mean: with fewer
/// nearby rows it is shrunk towards zero.
pub const PRIOR_ROWS: f64 = 5.0;

/// One cell of the table: the mean body view of the rows in it and their residuals.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewCell {
    /// Unit vector from the drone to the camera in the body frame (FRD).
    pub view: [f64; 3],
    /// Sum of the rows' residuals, ln of the measurement.
    pub sum: f64,
    /// Number of rows.
    pub rows: f64,
}

/// Kernel-smoothed residual of ln(measurement) over body views.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ViewTable {
    /// Kernel width, radians of angle between body views.
    pub bandwidth_rad: f64,
    pub cells: Vec<ViewCell>,
    /// The cells by bucket (built on first use): a query reads the buckets around it, not
    /// every cell.
    #[serde(skip)]
    index: OnceLock<Index>,
}

impl PartialEq for ViewTable {
    fn eq(&self, other: &Self) -> bool {
        self.bandwidth_rad == other.bandwidth_rad && self.cells == other.cells
    }
}

/// Kernel weights beyond this many bandwidths of angle are ignored (below 3e-4).
const REACH: f64 = 4.0;

/// A dense grid of buckets of side [`REACH`] bandwidths over the cube [-1, 1]³, with the
/// cells in bucket order (x, then y, then z), so the three z-neighbours of a bucket are one
/// contiguous run.
#[derive(Debug, Clone)]
struct Index {
    side: f64,
    /// Buckets per axis.
    g: usize,
    /// Start of each bucket's run in `cells` (g³ + 1 entries).
    starts: Vec<u32>,
    /// View x, y, z, residual sum, rows of each cell, in bucket order.
    cells: Vec<[f64; 5]>,
}

impl Index {
    fn new(cells: &[ViewCell], bandwidth_rad: f64) -> Index {
        let side = (REACH * bandwidth_rad).max(2.0 / 60.0);
        let g = (2.0 / side).ceil() as usize + 1;
        let mut keyed: Vec<(usize, [f64; 5])> = cells
            .iter()
            .map(|c| {
                let [x, y, z] = Index::coords(&c.view, side, g);
                (
                    (x * g + y) * g + z,
                    [c.view[0], c.view[1], c.view[2], c.sum, c.rows],
                )
            })
            .collect();
        keyed.sort_by_key(|k| k.0);
        let mut starts = vec![0u32; g * g * g + 1];
        for (b, _) in &keyed {
            starts[b + 1] += 1;
        }
        for i in 0..g * g * g {
            starts[i + 1] += starts[i];
        }
        Index {
            side,
            g,
            starts,
            cells: keyed.into_iter().map(|k| k.1).collect(),
        }
    }

    fn coords(v: &[f64; 3], side: f64, g: usize) -> [usize; 3] {
        v.map(|x| (((x + 1.0) / side).floor().max(0.0) as usize).min(g - 1))
    }
}

impl ViewTable {
    /// The table of `residuals` (ln measurement) at body `views` (unit vectors), cells
    /// a third of the bandwidth wide.
    pub fn new(views: &[Vector3<f64>], residuals: &[f64], bandwidth_rad: f64) -> ViewTable {
        let cell = bandwidth_rad / 3.0;
        let mut cells: BTreeMap<[i64; 3], (Vector3<f64>, f64, f64)> = BTreeMap::new();
        for (v, &r) in views.iter().zip(residuals) {
            let key = [0, 1, 2].map(|k| (v[k] / cell).round() as i64);
            let e = cells.entry(key).or_insert((Vector3::zeros(), 0.0, 0.0));
            e.0 += v;
            e.1 += r;
            e.2 += 1.0;
        }
        ViewTable {
            bandwidth_rad,
            cells: cells
                .into_values()
                .map(|(v, sum, rows)| ViewCell {
                    view: (v / rows).normalize().into(),
                    sum,
                    rows,
                })
                .collect(),
            index: OnceLock::new(),
        }
    }

    /// Scale every cell's rows and residual sum by `k` (a table built from every k-th row
    /// counts the rows it stands for).
    pub fn scale_rows(&mut self, k: f64) {
        for c in &mut self.cells {
            c.rows *= k;
            c.sum *= k;
        }
        self.index = OnceLock::new();
    }

    /// Correction of ln(measurement) at body view `b` (unit vector): the kernel mean of the
    /// residuals seen from nearby views, shrunk by [`PRIOR_ROWS`].
    pub fn correction(&self, b: &Vector3<f64>) -> f64 {
        let (num, den) = self.kernel_sums(b);
        num / (PRIOR_ROWS + den)
    }

    /// Training rows seen from near body view `b` (unit vector), kernel-weighted: about the
    /// number of rows within one bandwidth of it.
    pub fn support(&self, b: &Vector3<f64>) -> f64 {
        self.kernel_sums(b).1
    }

    /// Kernel-weighted sums of the residuals and of the rows around body view `b`.
    fn kernel_sums(&self, b: &Vector3<f64>) -> (f64, f64) {
        let h = self.bandwidth_rad;
        let inv_h2 = 1.0 / (h * h);
        // exp((cos θ − 1)/h²) ≈ exp(−θ²/2h²), cut at θ = REACH·h: the chord is shorter than
        // a bucket's side, so the 27 buckets around b hold every cell within the cut.
        let cut = 1.0 - 0.5 * (REACH * h).powi(2);
        let ix = self.index.get_or_init(|| Index::new(&self.cells, h));
        let (g, c) = (ix.g, Index::coords(&[b.x, b.y, b.z], ix.side, ix.g));
        let span = |k: usize| k.saturating_sub(1)..=(k + 1).min(g - 1);
        let (mut num, mut den) = (0.0, 0.0);
        for x in span(c[0]) {
            for y in span(c[1]) {
                let row = (x * g + y) * g;
                let (z0, z1) = (c[2].saturating_sub(1), (c[2] + 1).min(g - 1));
                let run = ix.starts[row + z0] as usize..ix.starts[row + z1 + 1] as usize;
                for cell in &ix.cells[run] {
                    let cos = b.x * cell[0] + b.y * cell[1] + b.z * cell[2];
                    if cos < cut {
                        continue;
                    }
                    let k = ((cos - 1.0) * inv_h2).exp();
                    num += k * cell[3];
                    den += k * cell[4];
                }
            }
        }
        (num, den)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(az_deg: f64, el_deg: f64) -> Vector3<f64> {
        let (a, e) = (az_deg.to_radians(), el_deg.to_radians());
        Vector3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin())
    }

    #[test]
    fn corrects_where_the_views_were_seen_and_not_elsewhere() {
        // Rows along the nose-on, 3° view read +0.05; rows from the side read 0.
        let mut views = Vec::new();
        let mut res = Vec::new();
        for i in 0..200 {
            let el = 1.0 + 4.0 * i as f64 / 200.0;
            views.push(view(0.0, el));
            res.push(0.05);
            views.push(view(90.0, el));
            res.push(0.0);
        }
        let t = ViewTable::new(&views, &res, 2f64.to_radians());
        let c = t.correction(&view(0.5, 3.0));
        assert!((c - 0.05).abs() < 0.005, "{c}");
        assert!(t.correction(&view(90.0, 3.0)).abs() < 1e-9);
        // Never seen (from above): no correction.
        assert!(t.correction(&view(0.0, 60.0)).abs() < 1e-9);
        // A single row is shrunk hard.
        let one = ViewTable::new(&[view(0.0, 3.0)], &[0.05], 2f64.to_radians());
        let c1 = one.correction(&view(0.0, 3.0));
        assert!(c1 > 0.0 && c1 < 0.01, "{c1}");
        assert!(
            t.cells.len() < 200,
            "cells are aggregated: {}",
            t.cells.len()
        );
    }

    #[test]
    fn bucketed_lookup_matches_every_cell_and_survives_a_file_round_trip() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let views: Vec<Vector3<f64>> = (0..5000)
            .map(|_| view(rng.gen_range(-180.0..180.0), rng.gen_range(-89.0..89.0)))
            .collect();
        let res: Vec<f64> = views.iter().map(|v| 0.1 * v.x * v.z).collect();
        for bw in [1.5f64, 6.0] {
            let t = ViewTable::new(&views, &res, bw.to_radians());
            let brute = |b: &Vector3<f64>| {
                let inv_h2 = 1.0 / t.bandwidth_rad.powi(2);
                let (mut num, mut den) = (0.0, 0.0);
                for c in &t.cells {
                    let cos = b.dot(&Vector3::from(c.view));
                    let k = ((cos - 1.0) * inv_h2).exp();
                    num += k * c.sum;
                    den += k * c.rows;
                }
                num / (PRIOR_ROWS + den)
            };
            let back: ViewTable =
                serde_json::from_str(&serde_json::to_string(&t).unwrap()).unwrap();
            assert_eq!(back, t);
            for _ in 0..200 {
                let b = view(rng.gen_range(-180.0..180.0), rng.gen_range(-89.0..89.0));
                let (fast, slow) = (t.correction(&b), brute(&b));
                assert!(
                    (fast - slow).abs() < 1e-4 * (1.0 + slow.abs()),
                    "{fast} vs {slow}"
                );
                assert_eq!(back.correction(&b), fast);
            }
        }
    }
}
