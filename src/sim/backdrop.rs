//! The static world behind the drone: sky with clouds, ground, a tree line whose crowns sway,
//! and optional foreground occluders (posts) that can hide the drone.
//!
//! Everything is generated once per scene from a seed in "radiance" grey levels (before the
//! camera's exposure and noise, which [`super::render`] applies per frame). Per frame only the
//! trees are re-composited, with a horizontal sub-pixel sway that grows towards the crown top.

use nalgebra::{Vector2, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::raster::{rasterize, Shape};
use crate::camera::PinholeCamera;

/// What the background looks like.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BackdropSpec {
    /// Sky grey level at the top of the image and at the horizon.
    pub sky_top: f32,
    pub sky_horizon: f32,
    /// Cloud brightness amplitude (grey levels) and feature size (pixels).
    pub cloud_amplitude: f32,
    pub cloud_scale_px: f32,
    /// Ground grey level near the horizon and at the bottom of the image, texture amplitude.
    pub ground_far: f32,
    pub ground_near: f32,
    pub ground_texture: f32,
    /// Number of trees on the tree line.
    pub trees: usize,
    /// Distance of the tree line, metres (min, max).
    pub tree_distance_m: (f64, f64),
    /// Tree height, metres (min, max).
    pub tree_height_m: (f64, f64),
    /// Sway of a crown top, pixels (min, max amplitude) and frequency, Hz (min, max).
    pub sway_px: (f64, f64),
    pub sway_hz: (f64, f64),
    /// Foreground posts: (azimuth offset from the optical axis in radians, distance m,
    /// width m). They reach from the ground to the top of the image.
    pub posts: Vec<(f64, f64, f64)>,
}

impl Default for BackdropSpec {
    fn default() -> Self {
        BackdropSpec {
            sky_top: 170.0,
            sky_horizon: 215.0,
            cloud_amplitude: 9.0,
            cloud_scale_px: 260.0,
            ground_far: 120.0,
            ground_near: 85.0,
            ground_texture: 14.0,
            trees: 14,
            tree_distance_m: (140.0, 260.0),
            tree_height_m: (7.0, 16.0),
            sway_px: (0.4, 1.6),
            sway_hz: (0.2, 0.9),
            posts: Vec::new(),
        }
    }
}

/// One tree placed by hand (beside the drone's path, say).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TreePlacement {
    /// Azimuth from the camera, radians from north (towards east).
    pub az_rad: f64,
    /// Horizontal distance from the camera, metres.
    pub dist_m: f64,
    /// Height, metres.
    pub height_m: f64,
    /// Sway of the crown top, pixels (amplitude), and its frequency, Hz.
    pub sway_px: f64,
    pub sway_hz: f64,
}

/// A tree (or post) as a sprite: grey level and coverage over its bounding box.
#[derive(Debug, Clone)]
struct Sprite {
    x0: i32,
    y0: i32,
    w: usize,
    h: usize,
    value: Vec<f32>,
    alpha: Vec<f32>,
    /// Row of the sprite's base (sway is zero there), image rows.
    base_row: f64,
    sway_px: f64,
    sway_hz: f64,
    phase: f64,
}

/// The generated background of one scene.
#[derive(Debug, Clone)]
pub struct Backdrop {
    width: usize,
    height: usize,
    base: Vec<u8>,
    trees: Vec<Sprite>,
    posts: Vec<Sprite>,
    /// Image row of the horizon (may lie outside the image), pixels.
    pub horizon_v: f64,
    /// Highest image row reached by any tree crown (smallest v), pixels.
    pub tree_top_v: f64,
}

impl Backdrop {
    /// Generate the backdrop seen by `cam`.
    pub fn generate(cam: &PinholeCamera, spec: &BackdropSpec, rng: &mut impl Rng) -> Backdrop {
        let (w, h) = (cam.width as usize, cam.height as usize);
        let seed: u32 = rng.gen();
        let horizon_v = horizon_row(cam);
        let mut base = vec![0u8; w * h];
        for y in 0..h {
            let vy = y as f64 + 0.5;
            for x in 0..w {
                let vx = x as f64 + 0.5;
                let val = if vy < horizon_v {
                    let s = (vy / horizon_v.max(1.0)).clamp(0.0, 1.0) as f32;
                    let g = spec.sky_top + (spec.sky_horizon - spec.sky_top) * s * s;
                    let c = fbm(vx as f32, vy as f32, spec.cloud_scale_px, 3, seed);
                    g + spec.cloud_amplitude * (c - 0.5) * 2.0
                } else {
                    let s = ((vy - horizon_v) / (h as f64 - horizon_v).max(1.0)).clamp(0.0, 1.0);
                    let g = spec.ground_far + (spec.ground_near - spec.ground_far) * s as f32;
                    let t = fbm(vx as f32, vy as f32 * 3.0, 18.0, 3, seed ^ 0x9e37_79b9);
                    g + spec.ground_texture * (t - 0.5) * 2.0
                };
                base[y * w + x] = val.round().clamp(0.0, 255.0) as u8;
            }
        }
        let mut trees = Vec::with_capacity(spec.trees);
        let half_fov = (cam.width as f64 / 2.0 / cam.fx()).atan();
        let axis = cam.axis();
        let az0 = axis.y.atan2(axis.x);
        let mut tree_top_v = f64::INFINITY;
        for i in 0..spec.trees {
            let az = az0
                + half_fov * 1.1 * (2.0 * (i as f64 + rng.gen::<f64>()) / spec.trees as f64 - 1.0);
            let dist = rng.gen_range(spec.tree_distance_m.0..=spec.tree_distance_m.1);
            let height = rng.gen_range(spec.tree_height_m.0..=spec.tree_height_m.1);
            if let Some(s) = tree_sprite(
                cam,
                az,
                dist,
                height,
                rng,
                seed.wrapping_add(i as u32 * 7919),
                spec,
            ) {
                tree_top_v = tree_top_v.min(s.y0 as f64);
                trees.push(s);
            }
        }
        let posts = spec
            .posts
            .iter()
            .filter_map(|&(daz, dist, width)| post_sprite(cam, az0 + daz, dist, width))
            .collect();
        Backdrop {
            width: w,
            height: h,
            base,
            trees,
            posts,
            horizon_v,
            tree_top_v,
        }
    }

    /// Add the tree `t` (textured like the tree line of `spec`).
    pub fn add_tree(
        &mut self,
        cam: &PinholeCamera,
        spec: &BackdropSpec,
        t: &TreePlacement,
        rng: &mut impl Rng,
    ) {
        let spec = BackdropSpec {
            sway_px: (t.sway_px, t.sway_px),
            sway_hz: (t.sway_hz, t.sway_hz),
            ..spec.clone()
        };
        let seed: u32 = rng.gen();
        if let Some(s) = tree_sprite(cam, t.az_rad, t.dist_m, t.height_m, rng, seed, &spec) {
            self.tree_top_v = self.tree_top_v.min(s.y0 as f64);
            self.trees.push(s);
        }
    }

    /// Write the background at time `t_s` (seconds) into `out` (radiance, `width*height`).
    pub fn compose(&self, t_s: f64, out: &mut [f32]) {
        for (o, &b) in out.iter_mut().zip(&self.base) {
            *o = b as f32;
        }
        for s in &self.trees {
            self.blit(s, t_s, out);
        }
    }

    /// Draw the foreground posts over `out` (radiance); [`Backdrop::foreground_alpha`] gives
    /// their coverage for the truth.
    pub fn compose_foreground(&self, out: &mut [f32]) {
        for s in &self.posts {
            self.blit(s, 0.0, out);
        }
    }

    /// Foreground coverage (0..1) at pixel (x, y).
    pub fn foreground_alpha(&self, x: i32, y: i32) -> f32 {
        let mut vis = 1.0;
        for s in &self.posts {
            let (dx, dy) = (x - s.x0, y - s.y0);
            if dx >= 0 && dy >= 0 && (dx as usize) < s.w && (dy as usize) < s.h {
                vis *= 1.0 - s.alpha[dy as usize * s.w + dx as usize];
            }
        }
        1.0 - vis
    }

    /// Whether the scene has foreground occluders.
    pub fn has_foreground(&self) -> bool {
        !self.posts.is_empty()
    }

    fn blit(&self, s: &Sprite, t_s: f64, out: &mut [f32]) {
        let tau = std::f64::consts::TAU;
        let osc = (tau * s.sway_hz * t_s + s.phase).sin()
            + 0.35 * (tau * s.sway_hz * 2.7 * t_s + 1.7 * s.phase).sin();
        for r in 0..s.h {
            let y = s.y0 + r as i32;
            if y < 0 || y as usize >= self.height {
                continue;
            }
            let lift =
                ((s.base_row - y as f64) / (s.base_row - s.y0 as f64).max(1.0)).clamp(0.0, 1.0);
            let dx = s.sway_px * lift.powf(1.5) * osc;
            let shift = dx.floor();
            let frac = (dx - shift) as f32;
            let shift = shift as i32;
            let row = &s.value[r * s.w..(r + 1) * s.w];
            let arow = &s.alpha[r * s.w..(r + 1) * s.w];
            let orow = &mut out[y as usize * self.width..(y as usize + 1) * self.width];
            // Destination column x samples the sprite at x − dx (linear interpolation).
            for c in -1..=s.w as i32 {
                let x = s.x0 + c + shift;
                if x < 0 || x as usize >= self.width {
                    continue;
                }
                let (i1, i0) = (c, c - 1);
                let get = |i: i32, v: &[f32]| {
                    if i >= 0 && (i as usize) < s.w {
                        v[i as usize]
                    } else {
                        0.0
                    }
                };
                let a = get(i1, arow) * (1.0 - frac) + get(i0, arow) * frac;
                if a <= 0.0 {
                    continue;
                }
                let va = get(i1, row) * get(i1, arow) * (1.0 - frac)
                    + get(i0, row) * get(i0, arow) * frac;
                let o = &mut orow[x as usize];
                *o = *o * (1.0 - a) + va;
            }
        }
    }
}

/// Image row where the horizontal plane at infinity meets the image (no roll assumed).
pub fn horizon_row(cam: &PinholeCamera) -> f64 {
    let a = cam.axis();
    let flat = Vector3::new(a.x, a.y, 0.0);
    if flat.norm() < 1e-9 {
        return if a.z > 0.0 { -1e9 } else { 1e9 };
    }
    let far = cam.centre + flat.normalize() * 1e7;
    cam.project(&far).map(|p| p.v).unwrap_or(1e9)
}

fn tree_sprite(
    cam: &PinholeCamera,
    az: f64,
    dist: f64,
    height: f64,
    rng: &mut impl Rng,
    seed: u32,
    spec: &BackdropSpec,
) -> Option<Sprite> {
    let ground = Vector3::new(
        cam.centre.x + dist * az.cos(),
        cam.centre.y + dist * az.sin(),
        0.0,
    );
    let base = cam.project(&ground)?;
    let px_per_m = cam.fx() / base.depth;
    let h_px = height * px_per_m;
    let mut shapes = vec![Shape::Capsule {
        a: Vector2::new(base.u, base.v),
        b: Vector2::new(base.u, base.v - 0.6 * h_px),
        r: (0.25 * px_per_m).max(0.6),
    }];
    let crown_r = 0.28 * h_px;
    for _ in 0..rng.gen_range(5..9) {
        let cu = base.u + rng.gen_range(-0.5..0.5) * crown_r * 1.4;
        let cv = base.v - h_px + crown_r + rng.gen_range(0.0..1.2) * crown_r;
        shapes.push(Shape::disc(
            Vector2::new(cu, cv),
            crown_r * rng.gen_range(0.55..1.0),
        ));
    }
    let cov = rasterize(&shapes, cam.width, cam.height, 2);
    if cov.w == 0 || cov.h == 0 {
        return None;
    }
    let tone: f32 = rng.gen_range(55.0..85.0);
    let mut value = vec![0f32; cov.w * cov.h];
    for r in 0..cov.h {
        for c in 0..cov.w {
            let (x, y) = ((cov.x0 + c as i32) as f32, (cov.y0 + r as i32) as f32);
            let leaf = fbm(x, y, 3.5, 2, seed) - 0.5;
            let clump = fbm(x, y, 14.0, 2, seed ^ 0x5bd1_e995) - 0.5;
            value[r * cov.w + c] = (tone + 36.0 * leaf + 20.0 * clump).clamp(0.0, 255.0);
        }
    }
    Some(Sprite {
        x0: cov.x0,
        y0: cov.y0,
        w: cov.w,
        h: cov.h,
        value,
        alpha: cov.alpha,
        base_row: base.v,
        sway_px: rng.gen_range(spec.sway_px.0..=spec.sway_px.1),
        sway_hz: rng.gen_range(spec.sway_hz.0..=spec.sway_hz.1),
        phase: rng.gen_range(0.0..std::f64::consts::TAU),
    })
}

fn post_sprite(cam: &PinholeCamera, az: f64, dist: f64, width: f64) -> Option<Sprite> {
    let ground = Vector3::new(
        cam.centre.x + dist * az.cos(),
        cam.centre.y + dist * az.sin(),
        0.0,
    );
    let base = cam.project(&ground)?;
    let half = 0.5 * width * cam.fx() / base.depth;
    let shape = Shape::Capsule {
        a: Vector2::new(base.u, base.v),
        b: Vector2::new(base.u, -10.0 * half - 10.0),
        r: half,
    };
    let cov = rasterize(&[shape], cam.width, cam.height, 4);
    if cov.w == 0 || cov.h == 0 {
        return None;
    }
    Some(Sprite {
        x0: cov.x0,
        y0: cov.y0,
        w: cov.w,
        h: cov.h,
        value: vec![70.0; cov.w * cov.h],
        alpha: cov.alpha,
        base_row: base.v,
        sway_px: 0.0,
        sway_hz: 0.0,
        phase: 0.0,
    })
}

/// Fractal value noise in 0..1 with feature size `scale` pixels.
fn fbm(x: f32, y: f32, scale: f32, octaves: u32, seed: u32) -> f32 {
    let (mut sum, mut amp, mut norm, mut s) = (0.0, 1.0, 0.0, scale.max(0.5));
    for o in 0..octaves {
        sum += amp * value_noise(x / s, y / s, seed.wrapping_add(o * 1013));
        norm += amp;
        amp *= 0.5;
        s *= 0.5;
    }
    sum / norm
}

fn value_noise(x: f32, y: f32, seed: u32) -> f32 {
    let (xf, yf) = (x.floor(), y.floor());
    let (ix, iy) = (xf as i32, yf as i32);
    let (fx, fy) = (x - xf, y - yf);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let h = |i: i32, j: i32| hash(i, j, seed);
    let a = h(ix, iy) + (h(ix + 1, iy) - h(ix, iy)) * sx;
    let b = h(ix, iy + 1) + (h(ix + 1, iy + 1) - h(ix, iy + 1)) * sx;
    a + (b - a) * sy
}

fn hash(i: i32, j: i32, seed: u32) -> f32 {
    let mut h = (i as u32).wrapping_mul(0x8da6_b343)
        ^ (j as u32).wrapping_mul(0xd816_3841)
        ^ seed.wrapping_mul(0xcb1a_b31f);
    h ^= h >> 13;
    h = h.wrapping_mul(0x5bd1_e995);
    h ^= h >> 15;
    (h & 0x00ff_ffff) as f32 / 16_777_216.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn sky_above_horizon_ground_below_trees_sway() {
        let cam = PinholeCamera::look_at(
            Vector3::new(0.0, 0.0, -1.5),
            Vector3::new(100.0, 0.0, -5.0),
            1500.0,
            320,
            240,
        );
        let spec = BackdropSpec::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let b = Backdrop::generate(&cam, &spec, &mut rng);
        assert!(
            b.horizon_v > 120.0 && b.horizon_v < 240.0,
            "{}",
            b.horizon_v
        );
        let mut a = vec![0f32; 320 * 240];
        let mut c = vec![0f32; 320 * 240];
        b.compose(0.0, &mut a);
        b.compose(0.7, &mut c);
        assert!(a[10 * 320 + 160] > 150.0, "sky is bright");
        assert!(a[239 * 320 + 160] < 130.0, "ground is darker");
        let moved = a
            .iter()
            .zip(&c)
            .filter(|(x, y)| (*x - *y).abs() > 4.0)
            .count();
        assert!(moved > 20, "swaying crowns change pixels: {moved}");
        let sky_changed = a[..(b.tree_top_v.max(1.0) as usize - 1) * 320]
            .iter()
            .zip(&c)
            .any(|(x, y)| x != y);
        assert!(!sky_changed, "the sky above the trees is static");
    }
}
