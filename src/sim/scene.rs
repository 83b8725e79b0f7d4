//! Test flights: a seeded description (camera, backdrop, drone, sensor, what happens) turned
//! into a scene and a flight plan that [`super::render::Renderer`] draws frame by frame.
//!
//! The camera stands on a tripod (1.5 m) and looks slightly up so the horizon sits low in the
//! image; the drone flies 45–100 m away in the sky above the tree line, where a ground camera
//! sees it against a bright background (DESIGN.md §6: the paper's set-up).

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::backdrop::{horizon_row, Backdrop, BackdropSpec};
use super::bird::BirdPass;
use super::drone::{DronePose, QuadModel};
use super::flight::{FlightPath, FlightPlan, Wave};
use super::render::{RenderTruth, Renderer, SensorSpec};
use crate::camera::PinholeCamera;

/// What a test flight contains. Everything is drawn from `seed`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TestFlightSpec {
    pub seed: u64,
    /// Image size, pixels.
    pub width: u32,
    pub height: u32,
    /// Focal length, pixels (1700 → drone 22–50 px wide at 100–45 m; 4900 → 63–140 px).
    pub focal_px: f64,
    /// Frame rate, frames/s, and length, seconds.
    pub fps: f64,
    pub duration_s: f64,
    /// Distance of the drone from the camera, metres (min, max).
    pub range_m: (f64, f64),
    /// A bird crosses close to the drone.
    pub bird: bool,
    /// A post in the foreground hides the drone for a moment.
    pub post: bool,
    /// The path runs past the image edges, so the drone leaves and re-enters the frame.
    pub leave_frame: bool,
    pub sensor: SensorSpec,
    pub backdrop: BackdropSpec,
    pub drone: QuadModel,
}

impl Default for TestFlightSpec {
    fn default() -> Self {
        TestFlightSpec {
            seed: 1,
            width: 1440,
            height: 1080,
            focal_px: 2800.0,
            fps: 25.0,
            duration_s: 20.0,
            range_m: (45.0, 100.0),
            bird: true,
            post: false,
            leave_frame: false,
            sensor: SensorSpec::default(),
            backdrop: BackdropSpec::default(),
            drone: QuadModel::default(),
        }
    }
}

/// A generated test flight: the scene and the plan, ready to render.
#[derive(Debug, Clone)]
pub struct TestFlight {
    pub spec: TestFlightSpec,
    pub camera: PinholeCamera,
    pub backdrop: Backdrop,
    pub plan: FlightPlan,
}

/// Fastest the generated paths fly, m/s.
const MAX_SPEED_MS: f64 = 8.0;

impl TestFlight {
    /// Build the flight described by `spec`.
    pub fn generate(spec: &TestFlightSpec) -> TestFlight {
        let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
        let (w, h, f) = (spec.width, spec.height, spec.focal_px);
        let centre = Vector3::new(0.0, 0.0, -1.5);
        let az0: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
        // Horizon at 80 % of the image height.
        let pitch = ((0.8 * h as f64 - h as f64 / 2.0) / f).atan();
        let dir = Vector3::new(
            az0.cos() * pitch.cos(),
            az0.sin() * pitch.cos(),
            -pitch.sin(),
        );
        let camera = PinholeCamera::look_at(centre, centre + dir, f, w, h);

        // Keep the tree line in the lower part of the sky whatever the zoom.
        let horizon = horizon_row(&camera);
        let sky_elev = (horizon / f).atan();
        let mut bspec = spec.backdrop.clone();
        let max_tree = bspec.tree_distance_m.0 * (0.35 * sky_elev).tan();
        bspec.tree_height_m = (
            bspec.tree_height_m.0.min(0.5 * max_tree),
            bspec.tree_height_m.1.min(max_tree),
        );
        let span_near = f * spec.drone.span_m() / spec.range_m.0;
        let wave_u = Wave::random(&mut rng, 3, (16.0, 45.0));
        let wave_v = Wave::random(&mut rng, 2, (12.0, 30.0));
        let wave_r = Wave::random(&mut rng, 2, (18.0, 50.0));
        let yaw0 = rng.gen_range(0.0..std::f64::consts::TAU);
        let yaw_rate = rng.gen_range(-0.3..0.3);
        let yaw_wobble = (rng.gen_range(0.2..0.8), rng.gen_range(8.0..20.0));

        // Posts go in before the trees are drawn so the backdrop contains them.
        let mut path = FlightPath {
            u: if spec.leave_frame {
                (-0.15 * w as f64, 1.15 * w as f64)
            } else {
                (
                    0.06 * w as f64 + span_near / 2.0,
                    0.94 * w as f64 - span_near / 2.0,
                )
            },
            v: (0.0, 0.0),
            range_m: spec.range_m,
            wave_u,
            wave_v,
            wave_r,
            yaw0,
            yaw_rate,
            yaw_wobble,
        };
        let mut backdrop_rng = ChaCha8Rng::seed_from_u64(spec.seed ^ 0xbac_d20f);
        let provisional = Backdrop::generate(&camera, &bspec, &mut backdrop_rng.clone());
        let top = 0.05 * h as f64 + span_near * 0.4;
        let bottom = provisional.tree_top_v.min(horizon) - span_near * 0.5 - 0.03 * h as f64;
        path.v = (top, bottom.max(top + 0.1 * h as f64));
        slow_down(&mut path, &camera, spec.duration_s.max(30.0));

        if spec.post {
            // Where the drone moves fastest across the image, so it passes behind the post
            // instead of lingering there.
            let img_speed = |t: f64| {
                let a = camera
                    .project(&path.position(&camera, t - 0.05))
                    .map(|p| p.u)
                    .unwrap_or(0.0);
                let b = camera
                    .project(&path.position(&camera, t + 0.05))
                    .map(|p| p.u)
                    .unwrap_or(0.0);
                (b - a).abs()
            };
            let t_p = (30..=70)
                .map(|i| i as f64 / 100.0 * spec.duration_s)
                .max_by(|a, b| img_speed(*a).total_cmp(&img_speed(*b)))
                .unwrap_or(0.5 * spec.duration_s);
            let p = path.position(&camera, t_p);
            let az = (p.y - centre.y).atan2(p.x - centre.x);
            let axis = camera.axis();
            let daz = az - axis.y.atan2(axis.x);
            bspec.posts.push((daz, 25.0, 0.12));
        }
        let backdrop = Backdrop::generate(&camera, &bspec, &mut backdrop_rng);

        let bird = spec.bird.then(|| {
            let t_ref = rng.gen_range(0.35..0.7) * spec.duration_s;
            let p = camera
                .project(&path.position(&camera, t_ref))
                .expect("drone in front");
            let span_here = f * spec.drone.span_m() / p.depth;
            let heading: f64 = rng.gen_range(-0.5..0.5)
                + if rng.gen_bool(0.5) {
                    0.0
                } else {
                    std::f64::consts::PI
                };
            let speed = rng.gen_range(250.0..700.0);
            let side = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
            let off = side * rng.gen_range(0.4..1.1) * span_here;
            BirdPass {
                t_ref_s: t_ref,
                at: (p.u - heading.sin() * off, p.v + heading.cos() * off),
                velocity: (speed * heading.cos(), speed * heading.sin()),
                span_px: (rng.gen_range(0.5..1.0) * span_here).max(16.0),
                flap_hz: rng.gen_range(4.0..7.0),
                depth_m: if rng.gen_bool(0.5) {
                    rng.gen_range(20.0..40.0)
                } else {
                    150.0
                },
                radiance: 60.0,
                zigzag_px: 0.0,
                zigzag_hz: 0.8,
                blur_px: 0.0,
            }
        });
        TestFlight {
            spec: spec.clone(),
            camera,
            backdrop,
            plan: FlightPlan {
                duration_s: spec.duration_s,
                fps: spec.fps,
                drone: path,
                bird,
            },
        }
    }

    /// A renderer for this flight (noise seeded from the flight's seed).
    pub fn renderer(&self) -> Renderer {
        Renderer::new(
            self.camera.clone(),
            self.backdrop.clone(),
            self.spec.drone.clone(),
            self.spec.sensor.clone(),
            self.spec.seed.wrapping_mul(0x9e37_79b9_7f4a_7c15),
        )
    }

    /// The drone's pose at frame `k`.
    pub fn drone_pose(&self, k: u64) -> DronePose {
        self.plan.drone.pose(&self.camera, self.plan.time_of(k))
    }

    /// Render frame `k` into `out` (width×height grey bytes).
    pub fn render_frame(&self, renderer: &mut Renderer, k: u64, out: &mut [u8]) -> RenderTruth {
        let t = self.plan.time_of(k);
        let pose = self.drone_pose(k);
        let bird = self
            .plan
            .bird
            .as_ref()
            .and_then(|b| b.state(t, self.spec.width, self.spec.height));
        let birds: Vec<_> = bird.into_iter().collect();
        renderer.render(t, Some(&pose), &birds, out)
    }
}

/// Stretch the path's periods until it never flies faster than [`MAX_SPEED_MS`].
fn slow_down(path: &mut FlightPath, cam: &PinholeCamera, horizon_s: f64) {
    for _ in 0..8 {
        let steps = (horizon_s * 10.0) as usize;
        let vmax = (0..steps)
            .map(|i| path.speed(cam, i as f64 * 0.1))
            .fold(0.0, f64::max);
        if vmax <= MAX_SPEED_MS {
            return;
        }
        let k = MAX_SPEED_MS / vmax;
        for w in [&mut path.wave_u, &mut path.wave_v, &mut path.wave_r] {
            w.terms.iter_mut().for_each(|t| t.1 *= k);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_flight_stays_in_view_in_range_and_in_the_sky() {
        for (seed, f) in [(1, 1700.0), (2, 3000.0), (3, 4900.0)] {
            let spec = TestFlightSpec {
                seed,
                focal_px: f,
                duration_s: 60.0,
                ..Default::default()
            };
            let fl = TestFlight::generate(&spec);
            for k in (0..fl.plan.frames()).step_by(10) {
                let p = fl.drone_pose(k);
                let d = (p.position - fl.camera.centre).norm();
                assert!((44.0..=101.0).contains(&d), "seed {seed} frame {k}: {d} m");
                let pr = fl.camera.project(&p.position).unwrap();
                assert!(fl.camera.in_image(pr.u, pr.v), "seed {seed} frame {k}");
                assert!(pr.v < fl.backdrop.tree_top_v, "above the trees");
                assert!(-p.position.z > 2.0, "above the ground");
                let speed = fl.plan.drone.speed(&fl.camera, fl.plan.time_of(k));
                assert!(speed <= MAX_SPEED_MS + 0.5, "{speed} m/s");
            }
        }
    }

    #[test]
    fn same_seed_same_flight() {
        let spec = TestFlightSpec::default();
        let a = TestFlight::generate(&spec);
        let b = TestFlight::generate(&spec);
        assert_eq!(a.plan, b.plan);
        assert_eq!(a.camera, b.camera);
    }
}
