//! Randomized, seeded sites for `bench sites`: an integrity scene met as a normal landing
//! ([`super::scenes`], which draws the layout, the camera's height, the collection flight
//! planned by the README's rule, the backdrop and the distractors) with, drawn from a
//! separate stream of the same seed, the camera's image size (1280×720, 1440×1080 or
//! 1920×1080; the focal length frames the flight, so it follows from the size and the
//! layout) and the airframe (an X-quad of 0.35–1.2 m span, with or without landing gear).
//!
//! The seeds' halves are the scenes': [`super::scenes::TUNING_SEEDS`] may be looked at
//! while tuning, [`super::scenes::HELD_OUT_SEEDS`] are only reported.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::scenario::Scenario;
use super::scenes::{scene, Variant};
use crate::error::{Error, Result};

/// Image sizes a site's camera may have, pixels.
pub const IMAGE_SIZES: [(u32, u32); 3] = [(1280, 720), (1440, 1080), (1920, 1080)];
/// Airframe spans, rotor tip to rotor tip, metres.
pub const SPAN_M: std::ops::Range<f64> = 0.35..1.2;
/// The renderer's default airframe (a Matrice 210 class quad) spans 1.29 m; a site's
/// airframe is that one scaled.
const DEFAULT_SPAN_M: f64 = 1.29;

/// The site of `seed`.
pub fn site(seed: u64) -> Result<Scenario> {
    let mut s = scene(seed, Variant::Landing)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0xd1b5_4a32_d192_ed03) ^ 0x5175);
    s.name = format!("site{seed}");
    s.description = format!("randomized site {seed}");
    let (w, h) = IMAGE_SIZES[rng.gen_range(0..IMAGE_SIZES.len())];
    s.camera.width = w;
    s.camera.height = h;
    let span = rng.gen_range(SPAN_M);
    let k = span / DEFAULT_SPAN_M;
    let d = &mut s.drone;
    let set = |d: &mut toml::Table, key: &str, v: toml::Value| {
        d.insert(key.into(), v);
    };
    set(d, "wheelbase_m", (0.89 * k).into());
    set(
        d,
        "body_semi_axes_m",
        toml::Value::Array(vec![
            (0.20 * k).into(),
            (0.13 * k).into(),
            (0.08 * k).into(),
        ]),
    );
    set(d, "arm_radius_m", (0.022 * k).into());
    set(d, "rotor_radius_m", (0.20 * k).into());
    set(d, "rotor_height_m", (0.05 * k).into());
    set(d, "landing_gear", rng.gen_bool(0.5).into());
    s.check()
        .map_err(|e| Error::Runtime(format!("generated site {seed}: {e}")))?;
    Ok(s)
}

/// The airframe's span of a site, metres.
pub fn span_m(s: &Scenario) -> f64 {
    let wheelbase = s
        .drone
        .get("wheelbase_m")
        .and_then(|v| v.as_float())
        .unwrap_or(0.89);
    wheelbase / 0.89 * DEFAULT_SPAN_M
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sites_are_reproducible_and_vary_camera_and_airframe() {
        assert_eq!(site(3).unwrap(), site(3).unwrap());
        let sites: Vec<Scenario> = (1..=12).map(|s| site(s).unwrap()).collect();
        let sizes: std::collections::BTreeSet<(u32, u32)> = sites
            .iter()
            .map(|s| (s.camera.width, s.camera.height))
            .collect();
        assert!(sizes.len() >= 2, "{sizes:?}");
        let spans: Vec<f64> = sites.iter().map(span_m).collect();
        assert!(spans.iter().all(|s| SPAN_M.contains(s)), "{spans:?}");
        assert!(
            spans.iter().cloned().fold(0.0, f64::max) - spans.iter().cloned().fold(9.0, f64::min)
                > 0.3
        );
        // The landing of the scene of the same seed.
        assert_eq!(
            site(5).unwrap().flight,
            scene(5, Variant::Landing).unwrap().flight
        );
    }
}
