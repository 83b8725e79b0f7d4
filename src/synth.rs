//! The paper's synthetic protocol: drone positions uniform in a 100 m × 100 m × 20 m box,
//! 10–30 m above the ground, filmed by a distortion-free 1440×1080 pinhole camera on the
//! ground 30 m off two edges of the box, aimed and zoomed so that the whole box fills the frame.
//!
//! Site NED: origin on the ground at the box's south-west corner; the box spans
//! n ∈ [0, 100], e ∈ [0, 100], d ∈ [−30, −10] m; the paper's camera stands at (−30, −30, 0),
//! so the closest camera–drone distance is √(30² + 30² + 10²) ≈ 43.6 m.

use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::camera::{Footprint, PinholeCamera};
use crate::features::{FeatureRow, FeatureTable};
use crate::regress::{Attitude, Observation};

/// Measurement noise applied to the exact projections.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Noise {
    /// Exact projections (the paper's protocol).
    None,
    /// Centroid, area and bounding box rounded to whole pixels.
    Pixel,
    /// Centroid σ 1 px; area σ 10 % (the bounding box scales with it); then rounded.
    Realistic,
}

/// Shape of the synthetic drone.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum DroneShape {
    /// A sphere of 0.45 m radius (the paper): its area depends on range only.
    Sphere,
    /// A flat disc-like spheroid (0.45 m radius, 0.12 m half-height): its area depends on the
    /// viewing elevation, deterministically.
    Flat,
    /// A flat, quadcopter-like ellipsoid (semi-axes 0.45 m × 0.35 m × 0.12 m) with a random
    /// yaw per sample: its area depends on the viewing angle and on the yaw, which the camera
    /// cannot see — a floor for range from area alone.
    Quad,
}

/// What to synthesise.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthSpec {
    /// Number of samples.
    pub n: usize,
    /// Random seed.
    pub seed: u64,
    /// Measurement noise.
    pub noise: Noise,
    /// Drone shape.
    pub shape: DroneShape,
    /// Camera centre, site NED metres (default: the paper's (−30, −30, 0)).
    pub camera_at: Vector3<f64>,
    /// The box the camera is aimed and zoomed at, site NED metres: (min corner, max corner).
    pub bounds: (Vector3<f64>, Vector3<f64>),
    /// Where positions are drawn from, if not `bounds` (e.g. a larger box to test
    /// extrapolation with the same camera). Samples outside the image are redrawn.
    pub sample_bounds: Option<(Vector3<f64>, Vector3<f64>)>,
    /// Frame rate used for the `t` column, Hz.
    pub rate_hz: f64,
    /// Also record the blob's bounding box (w, h), which the paper's protocol does not use.
    pub bbox: bool,
    /// Also record the drone's attitude with each sample (level, at the `Quad`'s yaw), as
    /// the vehicle's ATTITUDE stream gives it to a real bridge.
    pub attitude: bool,
}

/// The paper's box.
pub fn paper_bounds() -> (Vector3<f64>, Vector3<f64>) {
    (
        Vector3::new(0.0, 0.0, -30.0),
        Vector3::new(100.0, 100.0, -10.0),
    )
}

/// The paper's camera position.
pub fn paper_camera_position() -> Vector3<f64> {
    Vector3::new(-30.0, -30.0, 0.0)
}

impl SynthSpec {
    /// The paper's protocol with `n` samples.
    pub fn paper(n: usize, seed: u64, noise: Noise) -> SynthSpec {
        SynthSpec {
            n,
            seed,
            noise,
            shape: DroneShape::Sphere,
            camera_at: paper_camera_position(),
            bounds: paper_bounds(),
            sample_bounds: None,
            rate_hz: 25.0,
            bbox: false,
            attitude: false,
        }
    }
}

/// Sphere radius of the paper's drone, metres.
pub const DRONE_RADIUS_M: f64 = 0.45;
const QUAD_SEMI_AXES_M: [f64; 3] = [0.45, 0.35, 0.12];

/// The camera that frames the box of `bounds` from `at` (1440×1080, 2 % margin).
pub fn framing_camera(at: Vector3<f64>, bounds: (Vector3<f64>, Vector3<f64>)) -> PinholeCamera {
    let (lo, hi) = bounds;
    let mut corners = Vec::with_capacity(8);
    for n in [lo.x, hi.x] {
        for e in [lo.y, hi.y] {
            for d in [lo.z, hi.z] {
                corners.push(Vector3::new(n, e, d));
            }
        }
    }
    PinholeCamera::framing(at, &corners, 0.02, 1440, 1080)
}

/// Synthesise a labelled dataset; also returns the camera used.
pub fn synthesise(spec: &SynthSpec) -> (FeatureTable, PinholeCamera) {
    let cam = framing_camera(spec.camera_at, spec.bounds);
    // Positions and noise draw from separate streams: the same seed gives the same flight
    // positions at every noise level.
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    let mut noise_rng = ChaCha8Rng::seed_from_u64(spec.seed ^ 0x006e_6f69_7365);
    let unit = Normal::new(0.0, 1.0).expect("valid normal");
    let (lo, hi) = spec.sample_bounds.unwrap_or(spec.bounds);
    let mut rows = Vec::with_capacity(spec.n);
    while rows.len() < spec.n {
        let p = Vector3::new(
            rng.gen_range(lo.x..=hi.x),
            rng.gen_range(lo.y..=hi.y),
            rng.gen_range(lo.z..=hi.z),
        );
        let mut yaw = 0.0;
        let fp = match spec.shape {
            DroneShape::Sphere => cam.sphere_footprint(&p, DRONE_RADIUS_M),
            DroneShape::Flat => {
                let [a, _, c] = QUAD_SEMI_AXES_M;
                let m = Matrix3::from_diagonal(&Vector3::new(a * a, a * a, c * c));
                cam.ellipsoid_footprint(&p, &m)
            }
            DroneShape::Quad => {
                yaw = rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI);
                let rot = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
                let [a, b, c] = QUAD_SEMI_AXES_M;
                let m = rot.matrix()
                    * Matrix3::from_diagonal(&Vector3::new(a * a, b * b, c * c))
                    * rot.matrix().transpose();
                cam.ellipsoid_footprint(&p, &m)
            }
        };
        let Some(fp) = fp else { continue };
        if !cam.in_image(fp.u, fp.v) {
            continue;
        }
        let fp = apply_noise(fp, spec.noise, &mut noise_rng, &unit);
        let i = rows.len();
        rows.push(FeatureRow {
            t: i as f64 / spec.rate_hz,
            frame: i as u64,
            obs: Observation {
                u: fp.u,
                v: fp.v,
                area: fp.area,
                w: spec.bbox.then_some(fp.width),
                h: spec.bbox.then_some(fp.height),
                att: spec.attitude.then_some(Attitude {
                    roll: 0.0,
                    pitch: 0.0,
                    yaw,
                }),
            },
            track: None,
            ned: Some(p),
        });
    }
    (
        FeatureTable {
            rows,
            has_bbox: spec.bbox,
            labelled: true,
        },
        cam,
    )
}

fn apply_noise(fp: Footprint, noise: Noise, rng: &mut ChaCha8Rng, unit: &Normal<f64>) -> Footprint {
    match noise {
        Noise::None => fp,
        Noise::Pixel => round(fp),
        Noise::Realistic => {
            // Segmentation errors scale the whole blob: the bounding box follows the area.
            let scale = (1.0 + 0.1 * unit.sample(rng)).max(0.2);
            round(Footprint {
                u: fp.u + unit.sample(rng),
                v: fp.v + unit.sample(rng),
                area: fp.area * scale,
                width: fp.width * scale.sqrt(),
                height: fp.height * scale.sqrt(),
            })
        }
    }
}

fn round(fp: Footprint) -> Footprint {
    Footprint {
        u: fp.u.round(),
        v: fp.v.round(),
        area: fp.area.round().max(1.0),
        width: fp.width.round().max(1.0),
        height: fp.height.round().max(1.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_geometry_holds() {
        let (table, cam) = synthesise(&SynthSpec::paper(2000, 3, Noise::None));
        assert_eq!(table.rows.len(), 2000);
        let min_dist = table
            .rows
            .iter()
            .map(|r| (r.ned.unwrap() - cam.centre).norm())
            .fold(f64::INFINITY, f64::min);
        // The closest possible distance is 43.6 m; 2000 uniform samples come close to it.
        assert!((43.5..50.0).contains(&min_dist), "{min_dist}");
        for r in &table.rows {
            let p = r.ned.unwrap();
            assert!((0.0..=100.0).contains(&p.x) && (-30.0..=-10.0).contains(&p.z));
            assert!(cam.in_image(r.obs.u, r.obs.v));
        }
        // The box fills the frame: samples reach near every image edge.
        let umax = table.rows.iter().map(|r| r.obs.u).fold(0.0, f64::max);
        let umin = table.rows.iter().map(|r| r.obs.u).fold(2000.0, f64::min);
        assert!(umin < 150.0 && umax > 1290.0, "{umin} {umax}");
    }

    #[test]
    fn same_seed_same_data_and_noise_levels_differ() {
        let a = synthesise(&SynthSpec::paper(100, 9, Noise::Pixel)).0;
        let b = synthesise(&SynthSpec::paper(100, 9, Noise::Pixel)).0;
        assert_eq!(a.rows, b.rows);
        assert!(a
            .rows
            .iter()
            .all(|r| r.obs.area.fract() == 0.0 && r.obs.u.fract() == 0.0));
        let exact = synthesise(&SynthSpec::paper(100, 9, Noise::None)).0;
        let real = synthesise(&SynthSpec::paper(100, 9, Noise::Realistic)).0;
        let rel: Vec<f64> = exact
            .rows
            .iter()
            .zip(&real.rows)
            .map(|(x, y)| (y.obs.area / x.obs.area - 1.0).abs())
            .collect();
        let mean = rel.iter().sum::<f64>() / rel.len() as f64;
        // E|N(0, 0.1)| = 0.08.
        assert!((0.05..0.11).contains(&mean), "{mean}");
    }

    #[test]
    fn quad_area_depends_on_view() {
        let spec = SynthSpec {
            shape: DroneShape::Quad,
            ..SynthSpec::paper(3000, 4, Noise::None)
        };
        let (quad, cam) = synthesise(&spec);
        // Area × range² would be constant for a sphere; for the flat quad it varies.
        let k: Vec<f64> = quad
            .rows
            .iter()
            .map(|r| r.obs.area * (r.ned.unwrap() - cam.centre).norm_squared())
            .collect();
        let lo = k.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = k.iter().cloned().fold(0.0, f64::max);
        assert!(hi / lo > 1.5, "{lo} {hi}");
    }
}
