//! The distractors of a scenario's scene, `[renderer.distractors]`: birds crossing near the
//! drone, insects near the lens, a swaying tree beside the drone's path at the horizon.
//! (Exposure steps are a camera property: `[sensor] exposure_steps`.)
//!
//! Everything is placed relative to where the drone is *in the image* when it happens — a
//! bird 40 px from the drone is what fools a tracker, wherever that is on the site — and is
//! drawn from the scenario's seed, so a scene is reproducible.
//!
//! Units: pixels and pixels/s in the image, metres and seconds in the world.

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::trajectory::Trajectory;
use crate::camera::PinholeCamera;
use crate::sim::backdrop::TreePlacement;
use crate::sim::bird::BirdPass;

/// When the distractors cross the drone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CrossingWindow {
    /// During the landing approach (the phase scored with GNSS lost).
    Approach,
    /// At any time of the flight.
    Flight,
}

/// `[renderer.distractors]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DistractorSpec {
    /// Birds that cross close to the drone.
    pub birds: usize,
    /// Closest distance of a bird's path to the drone's image position, pixels (range).
    pub bird_miss_px: (f64, f64),
    /// Share of the birds that pass in front of the drone (nearer the camera).
    pub bird_front_share: f64,
    /// Wing span, pixels (range).
    pub bird_span_px: (f64, f64),
    /// Image speed, pixels/s (range; 500 px/s is 20 px per frame at 25 fps).
    pub bird_speed_px_s: (f64, f64),
    /// Sideways zigzag of a bird's path, pixels (range): birds do not fly straight.
    pub bird_zigzag_px: (f64, f64),
    /// Grey level of a bird before exposure (range).
    pub bird_radiance: (f64, f64),
    /// Insects flying through the image close to the lens: large, blurred, fast.
    pub insects: usize,
    pub insect_span_px: (f64, f64),
    pub insect_speed_px_s: (f64, f64),
    pub insect_blur_px: (f64, f64),
    /// When birds and insects cross.
    pub window: CrossingWindow,
    /// A tree whose crown sways right beside the drone's image path where the approach
    /// crosses the tree line.
    pub foliage_near_path: bool,
    /// Sway of that crown's top, pixels (range; wind moves real foliage by several pixels).
    pub foliage_sway_px: (f64, f64),
}

impl Default for DistractorSpec {
    fn default() -> Self {
        DistractorSpec {
            birds: 0,
            bird_miss_px: (10.0, 50.0),
            bird_front_share: 0.5,
            bird_span_px: (10.0, 80.0),
            bird_speed_px_s: (100.0, 500.0),
            bird_zigzag_px: (0.0, 40.0),
            bird_radiance: (30.0, 90.0),
            insects: 0,
            insect_span_px: (120.0, 400.0),
            insect_speed_px_s: (800.0, 2500.0),
            insect_blur_px: (10.0, 40.0),
            window: CrossingWindow::Approach,
            foliage_near_path: false,
            foliage_sway_px: (2.0, 6.0),
        }
    }
}

fn draw(rng: &mut impl Rng, (a, b): (f64, f64)) -> f64 {
    if b > a {
        rng.gen_range(a..b)
    } else {
        a
    }
}

/// Where the scene's drone is seen at flight time `t_s`: (u, v, depth m, span px).
type Seen<'a> = dyn Fn(f64) -> Option<(f64, f64, f64, f64)> + 'a;

/// The planned distractors of one scene.
#[derive(Debug, Clone, Default)]
pub struct Distractors {
    pub birds: Vec<BirdPass>,
    pub trees: Vec<TreePlacement>,
}

impl DistractorSpec {
    /// Plan the distractors over `traj` seen by `camera`; `seen(t)` says where the drone is
    /// in the image then.
    pub fn plan(
        &self,
        traj: &Trajectory,
        windows: &[(f64, f64)],
        camera: &PinholeCamera,
        seen: &Seen<'_>,
        rng: &mut impl Rng,
    ) -> Distractors {
        let window = match self.window {
            CrossingWindow::Approach => {
                windows.first().copied().unwrap_or((0.0, traj.duration_s()))
            }
            CrossingWindow::Flight => (0.0, traj.duration_s()),
        };
        let mut out = Distractors::default();
        let tau = std::f64::consts::TAU;
        let mut tries = 0;
        while out.birds.len() < self.birds && tries < 50 * self.birds.max(1) {
            tries += 1;
            let t = draw(rng, window);
            let Some((u, v, depth, _)) = seen(t) else {
                continue;
            };
            let in_front = rng.gen_bool(self.bird_front_share.clamp(0.0, 1.0));
            let miss = draw(rng, self.bird_miss_px);
            // A mostly level path passing `miss` pixels from the drone: just above it, or
            // either side when it flies in front (then it may hide the drone).
            let heading: f64 = rng.gen_range(-0.6..0.6)
                + if rng.gen_bool(0.5) {
                    0.0
                } else {
                    std::f64::consts::PI
                };
            let mut normal = (-heading.sin(), heading.cos());
            if (!in_front || rng.gen_bool(0.5)) && normal.1 > 0.0 {
                normal = (-normal.0, -normal.1);
            }
            let speed = draw(rng, self.bird_speed_px_s);
            out.birds.push(BirdPass {
                t_ref_s: t,
                at: (u + normal.0 * miss, v + normal.1 * miss),
                velocity: (speed * heading.cos(), speed * heading.sin()),
                span_px: draw(rng, self.bird_span_px),
                flap_hz: rng.gen_range(3.0..8.0),
                depth_m: if in_front {
                    depth * rng.gen_range(0.2..0.7)
                } else {
                    (depth * rng.gen_range(1.5..3.0)).max(depth + 10.0)
                },
                radiance: draw(rng, self.bird_radiance) as f32,
                zigzag_px: draw(rng, self.bird_zigzag_px),
                zigzag_hz: rng.gen_range(0.4..1.5),
                blur_px: 0.0,
            });
        }
        for _ in 0..self.insects {
            let t = draw(rng, window);
            let (w, h) = (camera.width as f64, camera.height as f64);
            let a: f64 = rng.gen_range(0.0..tau);
            let speed = draw(rng, self.insect_speed_px_s);
            out.birds.push(BirdPass {
                t_ref_s: t,
                at: (rng.gen_range(0.2..0.8) * w, rng.gen_range(0.2..0.8) * h),
                velocity: (speed * a.cos(), speed * a.sin()),
                span_px: draw(rng, self.insect_span_px),
                flap_hz: rng.gen_range(15.0..40.0),
                depth_m: 0.3,
                radiance: rng.gen_range(20.0..60.0),
                zigzag_px: rng.gen_range(0.0..60.0),
                zigzag_hz: rng.gen_range(1.0..4.0),
                blur_px: draw(rng, self.insect_blur_px),
            });
        }
        if self.foliage_near_path {
            out.trees
                .extend(foliage_beside_path(self, traj, window, camera, seen, rng));
        }
        out
    }
}

/// A tree whose crown stands beside the drone's image path at the moment the path is lowest
/// in elevation (where a landing crosses the tree line), swaying by several pixels.
fn foliage_beside_path(
    spec: &DistractorSpec,
    traj: &Trajectory,
    (a, b): (f64, f64),
    camera: &PinholeCamera,
    seen: &Seen<'_>,
    rng: &mut impl Rng,
) -> Option<TreePlacement> {
    let c = camera.centre;
    // The sample of the window where the drone is seen lowest above the horizontal.
    let mut best: Option<(f64, f64, f64, f64)> = None;
    let steps = ((b - a) / 0.2).ceil().max(1.0) as usize;
    for k in 0..=steps {
        let t = a + (b - a) * k as f64 / steps as f64;
        if seen(t).is_none() {
            continue;
        }
        let p = traj.sample(t).position_ned_m;
        let d = p - c;
        let horiz = d.x.hypot(d.y);
        let elev = (-d.z).atan2(horiz);
        if elev > 0.005 && best.is_none_or(|bst| elev < bst.0) {
            best = Some((elev, d.y.atan2(d.x), horiz, t));
        }
    }
    let (elev, az, horiz, t) = best?;
    let span_px = seen(t).map_or(20.0, |s| s.3);
    let dist = rng.gen_range(140.0..220.0_f64).max(horiz + 40.0);
    // Tall enough for the crown to reach the drone's elevation; beside it by about a crown
    // radius plus the drone's span.
    let height = dist * elev.tan() - c.z + rng.gen_range(0.0..2.0);
    let crown_px = 0.28 * height * camera.fx() / dist;
    let gap_px = crown_px + span_px * rng.gen_range(0.6..1.5);
    let side = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
    Some(TreePlacement {
        az_rad: az + side * gap_px / camera.fx(),
        dist_m: dist,
        height_m: height.max(3.0),
        sway_px: draw(rng, spec.foliage_sway_px),
        sway_hz: rng.gen_range(0.3..1.2),
    })
}
