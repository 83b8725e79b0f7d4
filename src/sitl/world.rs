//! The simulated world seen by the ground camera: a scenario's trajectory rendered through its
//! camera with the `crate::sim` renderer (quadcopter whose silhouette turns with yaw and
//! attitude, backdrop with swaying trees, exposure drift, sensor noise, an optional bird), and
//! a [`FrameSource`] over it that either runs as fast as it can (collection, video files) or
//! releases each frame at its exposure time on a clock (a live camera for the bridge).

use std::sync::{Arc, Mutex};

use opencv::core::{Mat, Scalar, CV_8UC1};
use opencv::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::distractors::DistractorSpec;
use super::scenario::Scenario;
use super::trajectory::{Phase, Trajectory};
use crate::camera::PinholeCamera;
use crate::clock::SharedClock;
use crate::error::{Error, Result};
use crate::sim::backdrop::{Backdrop, BackdropSpec};
use crate::sim::bird::BirdPass;
use crate::sim::drone::{DronePose, QuadModel};
use crate::sim::render::{RenderTruth, Renderer, SensorSpec};
use crate::vision::frame::Frame;
use crate::vision::source::{FrameSource, SourceError, SourceInfo, SourceStats};

/// A scenario's scene: camera, trajectory, drone, backdrop and distractors.
#[derive(Clone)]
pub struct World {
    pub scenario: Scenario,
    pub trajectory: Trajectory,
    /// The ground camera (site NED).
    pub camera: PinholeCamera,
    model: QuadModel,
    sensor: SensorSpec,
    backdrop: Backdrop,
    /// Birds and insects.
    birds: Vec<BirdPass>,
}

fn table<T: serde::de::DeserializeOwned>(
    s: &Scenario,
    section: &str,
    t: &toml::Table,
) -> Result<T> {
    toml::Value::Table(t.clone())
        .try_into()
        .map_err(|e: toml::de::Error| Error::Config {
            path: format!("<scenario {}>", s.name),
            key: section.into(),
            msg: e.message().trim().to_string(),
        })
}

impl World {
    /// Build the scene of `scenario` (deterministic in its seed). Errors: a `[drone]`,
    /// `[sensor]` or `[renderer.backdrop]` table the renderer cannot read.
    pub fn new(scenario: &Scenario) -> Result<World> {
        let trajectory = scenario.trajectory();
        let camera = scenario.camera_model(&trajectory);
        let model: QuadModel = table(scenario, "drone", &scenario.drone)?;
        let sensor: SensorSpec = table(scenario, "sensor", &scenario.sensor)?;
        let bspec: BackdropSpec = match scenario.renderer.get("backdrop") {
            Some(toml::Value::Table(t)) => table(scenario, "renderer.backdrop", t)?,
            Some(_) => {
                return Err(Error::Config {
                    path: format!("<scenario {}>", scenario.name),
                    key: "renderer.backdrop".into(),
                    msg: "expected a table".into(),
                })
            }
            None => BackdropSpec::default(),
        };
        let mut rng = ChaCha8Rng::seed_from_u64(scenario.seed ^ 0x005e_ed0f_b4c6);
        let backdrop = Backdrop::generate(&camera, &bspec, &mut rng);
        let distractors: Option<DistractorSpec> = match scenario.renderer.get("distractors") {
            Some(toml::Value::Table(t)) => Some(table(scenario, "renderer.distractors", t)?),
            Some(_) => {
                return Err(Error::Config {
                    path: format!("<scenario {}>", scenario.name),
                    key: "renderer.distractors".into(),
                    msg: "expected a table".into(),
                })
            }
            None => None,
        };
        let wants_bird = scenario
            .renderer
            .get("bird")
            .and_then(|b| b.as_bool())
            .unwrap_or(false);
        let mut world = World {
            scenario: scenario.clone(),
            trajectory,
            camera,
            model,
            sensor,
            backdrop,
            birds: Vec::new(),
        };
        if wants_bird {
            world.birds.extend(world.bird_pass(&mut rng));
        }
        if let Some(spec) = distractors {
            // A stream of its own, so adding distractors leaves the rest of the scene as it was.
            let mut rng = ChaCha8Rng::seed_from_u64(scenario.seed ^ 0xd157_7ac7_0a5e);
            let windows = world
                .scenario
                .phase_windows(&world.trajectory, Phase::Approach);
            let seen = |t: f64| world.seen(t);
            let planned = spec.plan(&world.trajectory, &windows, &world.camera, &seen, &mut rng);
            world.birds.extend(planned.birds);
            for tree in &planned.trees {
                world
                    .backdrop
                    .add_tree(&world.camera, &bspec, tree, &mut rng);
            }
        }
        Ok(world)
    }

    /// One bird crossing close to the drone, in the middle of the approach (the phase the
    /// bridge is scored on, where a take-over would hurt most).
    fn bird_pass(&self, rng: &mut ChaCha8Rng) -> Option<BirdPass> {
        let (a, b) = self
            .scenario
            .phase_windows(&self.trajectory, Phase::Approach)
            .first()
            .copied()
            .unwrap_or((0.0, self.trajectory.duration_s()));
        let t_ref = a + rng.gen_range(0.35..0.65) * (b - a);
        let p = self.camera.project(&self.pose(t_ref).position)?;
        let span = self.camera.fx() * self.model.span_m() / p.depth;
        let heading: f64 = rng.gen_range(-0.5..0.5)
            + if rng.gen_bool(0.5) {
                0.0
            } else {
                std::f64::consts::PI
            };
        let off = rng.gen_range(0.6..1.2) * span * if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
        Some(BirdPass {
            t_ref_s: t_ref,
            at: (p.u - heading.sin() * off, p.v + heading.cos() * off),
            velocity: (
                rng.gen_range(250.0..600.0) * heading.cos(),
                rng.gen_range(250.0..600.0) * heading.sin(),
            ),
            span_px: (rng.gen_range(0.5..1.0) * span).max(16.0),
            flap_hz: rng.gen_range(4.0..7.0),
            depth_m: 150.0,
            radiance: 60.0,
            zigzag_px: 0.0,
            zigzag_hz: 0.8,
            blur_px: 0.0,
        })
    }

    /// The birds and insects of the scene.
    pub fn birds(&self) -> &[BirdPass] {
        &self.birds
    }

    /// Where the drone is seen at `t_s`: image position (px), distance (m) and span (px);
    /// `None` when it is behind the camera or outside the image.
    pub fn seen(&self, t_s: f64) -> Option<(f64, f64, f64, f64)> {
        let p = self.camera.project(&self.pose(t_s).position)?;
        self.camera.in_image(p.u, p.v).then(|| {
            (
                p.u,
                p.v,
                p.depth,
                self.camera.fx() * self.model.span_m() / p.depth,
            )
        })
    }

    /// The drone's pose at `t_s` seconds from the flight start (site NED).
    pub fn pose(&self, t_s: f64) -> DronePose {
        let s = self.trajectory.sample(t_s);
        DronePose {
            position: s.position_ned_m,
            roll: s.roll_rad,
            pitch: s.pitch_rad,
            yaw: s.yaw_rad,
        }
    }

    /// Frame rate of the camera, Hz.
    pub fn fps(&self) -> f64 {
        self.scenario.camera.fps
    }

    /// A renderer for this world (noise seeded from the scenario).
    pub fn renderer(&self) -> Renderer {
        Renderer::new(
            self.camera.clone(),
            self.backdrop.clone(),
            self.model.clone(),
            self.sensor.clone(),
            self.scenario.seed.wrapping_mul(0x9e37_79b9_7f4a_7c15),
        )
    }

    /// Render the scene at `t_s` into `out` (width×height grey bytes).
    pub fn render(&self, renderer: &mut Renderer, t_s: f64, out: &mut [u8]) -> RenderTruth {
        let pose = self.pose(t_s);
        self.render_pose(renderer, t_s, Some(&pose), out)
    }

    /// Render the scene at `t_s` (backdrop, exposure, birds) with the drone at `pose` (site
    /// NED) instead of the trajectory's: the live world's drone comes from the autopilot.
    pub fn render_pose(
        &self,
        renderer: &mut Renderer,
        t_s: f64,
        pose: Option<&DronePose>,
        out: &mut [u8],
    ) -> RenderTruth {
        let birds: Vec<_> = self
            .birds
            .iter()
            .filter_map(|b| b.state(t_s, self.camera.width, self.camera.height))
            .collect();
        renderer.render(t_s, pose, &birds, out)
    }

    /// The sensor's noise σ, grey levels (what [`DroneTruth::detectable`] is judged against).
    ///
    /// [`DroneTruth::detectable`]: crate::sim::render::DroneTruth::detectable
    pub fn noise_sigma(&self) -> f64 {
        self.sensor.noise_sigma as f64
    }
}

/// What the camera saw in one frame, for scoring.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTruth {
    /// The frame's capture stamp as the bridge sees it (µs, the source's time base).
    pub t_us: i64,
    /// Seconds from the flight start.
    pub t_s: f64,
    /// The drone was visible: enough of it in the image and unoccluded, standing out from
    /// what it hides by more than the sensor noise ([`crate::sim::render::DroneTruth::detectable`]).
    pub visible: bool,
    /// The drone's true centroid, pixels, when rendered.
    pub drone_px: Option<(f64, f64)>,
    /// The bird or insect nearest to the drone, pixels.
    pub nearest_bird_px: Option<(f64, f64)>,
}

/// How a [`WorldSource`] times its frames.
#[derive(Clone)]
pub enum Timing {
    /// As fast as rendering allows; frame `t_s` is stamped `base_us + t_s·10⁶`.
    Free { base_us: i64 },
    /// A live camera: frame `t_s` is exposed at monotonic `base_us + t_s·10⁶` on `clock`,
    /// released no earlier than that and stamped with it (rendering late shows up as
    /// latency, never as a wrong stamp).
    Live { clock: SharedClock, base_us: i64 },
}

/// Frames of a [`World`] between two flight times, at the camera's frame rate.
pub struct WorldSource {
    world: Arc<World>,
    renderer: Renderer,
    info: SourceInfo,
    timing: Timing,
    times: Vec<f64>,
    next: usize,
    stats: SourceStats,
    truth: Arc<Mutex<Vec<FrameTruth>>>,
}

impl WorldSource {
    /// Frames of `world` at every camera period in each of `windows` (seconds from the
    /// flight start); per-frame truth is appended to `truth`.
    pub fn new(
        world: Arc<World>,
        windows: &[(f64, f64)],
        timing: Timing,
        truth: Arc<Mutex<Vec<FrameTruth>>>,
    ) -> WorldSource {
        let period = 1.0 / world.fps();
        let mut times = Vec::new();
        for &(a, b) in windows {
            // Frames on the camera's own grid (k / fps), so windows share one frame clock.
            let mut k = (a / period).ceil() as i64;
            while (k as f64) * period < b {
                times.push(k as f64 * period);
                k += 1;
            }
        }
        let info = SourceInfo {
            name: format!("sim:{}", world.scenario.name),
            width: world.camera.width,
            height: world.camera.height,
            fps: Some(world.fps()),
            frame_count: Some(times.len() as u64),
            live: matches!(timing, Timing::Live { .. }),
        };
        WorldSource {
            renderer: world.renderer(),
            world,
            info,
            timing,
            times,
            next: 0,
            stats: SourceStats::default(),
            truth,
        }
    }
}

impl FrameSource for WorldSource {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn next_frame(&mut self) -> std::result::Result<Option<Frame>, SourceError> {
        let Some(&t_s) = self.times.get(self.next) else {
            return Ok(None);
        };
        let k = self.next as u64;
        self.next += 1;
        let err = |e: String| SourceError::Read {
            source_name: self.info.name.clone(),
            index: k,
            msg: e,
        };
        let mut m = Mat::new_rows_cols_with_default(
            self.info.height as i32,
            self.info.width as i32,
            CV_8UC1,
            Scalar::all(0.0),
        )
        .map_err(|e| err(e.to_string()))?;
        let buf = m.data_bytes_mut().map_err(|e| err(e.to_string()))?;
        let truth = self.world.render(&mut self.renderer, t_s, buf);
        let offset_us = (t_s * 1e6).round() as i64;
        let t_us = match &self.timing {
            Timing::Free { base_us } => base_us + offset_us,
            Timing::Live { clock, base_us } => {
                let due = base_us + offset_us;
                clock.sleep_until_monotonic_us(due.max(0) as u64);
                due
            }
        };
        let drone_px = truth.drone.as_ref().map(|d| (d.u, d.v));
        let nearest_bird_px = drone_px.and_then(|(u, v)| {
            truth.birds.iter().map(|b| (b.u, b.v)).min_by(|a, b| {
                (a.0 - u)
                    .hypot(a.1 - v)
                    .total_cmp(&(b.0 - u).hypot(b.1 - v))
            })
        });
        self.truth.lock().unwrap().push(FrameTruth {
            t_us,
            t_s,
            visible: truth
                .drone
                .as_ref()
                .is_some_and(|d| d.detectable(self.world.sensor.noise_sigma as f64)),
            drone_px,
            nearest_bird_px,
        });
        self.stats.delivered += 1;
        Frame::new(t_us, k, m).map(Some).map_err(err)
    }

    fn stats(&self) -> SourceStats {
        self.stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_follow_the_camera_grid_and_see_the_drone() {
        let s = Scenario::embedded("short").unwrap();
        let world = Arc::new(World::new(&s).unwrap());
        let truth = Arc::new(Mutex::new(Vec::new()));
        let mut src = WorldSource::new(
            world.clone(),
            &[(1.0, 1.2)],
            Timing::Free { base_us: 1_000 },
            truth.clone(),
        );
        let mut stamps = Vec::new();
        while let Some(f) = src.next_frame().unwrap() {
            assert_eq!(f.image.cols() as u32, s.camera.width);
            stamps.push(f.t_us);
        }
        // 25 fps: 1.00, 1.04, ..., 1.16 s.
        assert_eq!(stamps.len(), 5);
        assert_eq!(stamps[0], 1_000 + 1_000_000);
        assert_eq!(stamps[1] - stamps[0], 40_000);
        assert!(truth.lock().unwrap().iter().all(|t| t.visible));
    }

    #[test]
    fn a_bad_drone_table_is_a_config_error_naming_the_section() {
        let mut s = Scenario::embedded("short").unwrap();
        s.drone
            .insert("wheelbase_m".into(), toml::Value::String("big".into()));
        let e = World::new(&s).err().expect("rejected").to_string();
        assert!(e.contains("drone"), "{e}");
    }
}
