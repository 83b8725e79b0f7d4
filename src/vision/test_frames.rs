//! Synthetic grey frames for the vision tests: one disc (the drone) composited over a
//! background function with seeded sensor noise.

use nalgebra::Vector2;
use opencv::core::{Mat, Scalar, CV_8UC1};
use opencv::prelude::*;
use rand_distr::{Distribution, Normal};

use super::Frame;
use crate::sim::raster::{rasterize, Shape};

/// Frame `k` (captured at k × 40 ms) of `w`×`h` px: a disc of radius `r` at (u, v) px and grey
/// `drone`, drawn with `cover` × its exact coverage (0 draws none), over `background` (grey at
/// pixel (x, y)), plus Gaussian noise σ 2 grey levels from `rng`. Also the disc's area, px².
pub fn disc_frame(
    k: u64,
    (w, h): (u32, u32),
    (u, v, r): (f64, f64, f64),
    (drone, cover): (f32, f32),
    background: impl Fn(i32, i32) -> f32,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> (Frame, f64) {
    let cov = rasterize(&[Shape::disc(Vector2::new(u, v), r)], w, h, 8);
    let noise = Normal::new(0.0f32, 2.0).unwrap();
    let mut m =
        Mat::new_rows_cols_with_default(h as i32, w as i32, CV_8UC1, Scalar::all(0.0)).unwrap();
    let buf = m.data_bytes_mut().unwrap();
    for y in 0..h as i32 {
        for x in 0..w as i32 {
            let a = cover * cov.at(x, y);
            let val = background(x, y) * (1.0 - a) + drone * a + noise.sample(rng);
            buf[(y as u32 * w + x as u32) as usize] = val.round().clamp(0.0, 255.0) as u8;
        }
    }
    (Frame::new(k as i64 * 40_000, k, m).unwrap(), cov.area())
}
