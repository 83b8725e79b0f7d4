//! Flight paths for rendered test flights.
//!
//! A [`FlightPath`] is a smooth, bounded path defined in the camera's view: image position
//! (u, v) and range r are each a sum of slow sinusoids, and the world position is the point at
//! range r on the viewing ray through (u, v). This keeps the drone where the test wants it
//! (inside the frame or crossing its edge, above the tree line, 45–100 m away) with realistic
//! speeds; attitude follows from the acceleration as a multirotor's does. The simulator's
//! autopilot (issue 6) will replace this with a flown trajectory through the same [`DronePose`].

use nalgebra::Vector3;
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::bird::BirdPass;
use super::drone::DronePose;
use crate::camera::PinholeCamera;

/// A sum of sinusoids in −1..1 around 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Wave {
    /// (amplitude, frequency Hz, phase rad) per term; amplitudes sum to ≤ 1.
    pub terms: Vec<(f64, f64, f64)>,
}

impl Wave {
    /// Random wave with `n` terms of periods in `period_s`.
    pub fn random(rng: &mut impl Rng, n: usize, period_s: (f64, f64)) -> Wave {
        let mut amps: Vec<f64> = (0..n).map(|_| rng.gen_range(0.3..1.0)).collect();
        let sum: f64 = amps.iter().sum();
        amps.iter_mut().for_each(|a| *a /= sum);
        Wave {
            terms: amps
                .into_iter()
                .map(|a| {
                    (
                        a,
                        1.0 / rng.gen_range(period_s.0..period_s.1),
                        rng.gen_range(0.0..std::f64::consts::TAU),
                    )
                })
                .collect(),
        }
    }

    /// Value at `t_s`.
    pub fn at(&self, t_s: f64) -> f64 {
        self.terms
            .iter()
            .map(|&(a, f, p)| a * (std::f64::consts::TAU * f * t_s + p).sin())
            .sum()
    }
}

/// A drone path in the camera's view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlightPath {
    /// Image column range the path sweeps, pixels (centre ± half-width).
    pub u: (f64, f64),
    /// Image row range, pixels.
    pub v: (f64, f64),
    /// Range from the camera, metres (min, max).
    pub range_m: (f64, f64),
    pub wave_u: Wave,
    pub wave_v: Wave,
    pub wave_r: Wave,
    /// Yaw at t = 0 (rad), steady yaw rate (rad/s), yaw wobble amplitude (rad) and period (s).
    pub yaw0: f64,
    pub yaw_rate: f64,
    pub yaw_wobble: (f64, f64),
}

impl FlightPath {
    /// Image position and range at `t_s`.
    fn view(&self, t_s: f64) -> (f64, f64, f64) {
        let mid = |r: (f64, f64), w: f64| 0.5 * (r.0 + r.1) + 0.5 * (r.1 - r.0) * w;
        (
            mid(self.u, self.wave_u.at(t_s)),
            mid(self.v, self.wave_v.at(t_s)),
            mid(self.range_m, self.wave_r.at(t_s)),
        )
    }

    /// World position (site NED, metres) at `t_s`.
    pub fn position(&self, cam: &PinholeCamera, t_s: f64) -> Vector3<f64> {
        let (u, v, r) = self.view(t_s);
        cam.centre + cam.ray(u, v) * r
    }

    /// Full pose at `t_s`: tilt from the acceleration (a multirotor leans into it).
    pub fn pose(&self, cam: &PinholeCamera, t_s: f64) -> DronePose {
        let dt = 0.05;
        let p = self.position(cam, t_s);
        let acc =
            (self.position(cam, t_s + dt) - 2.0 * p + self.position(cam, t_s - dt)) / (dt * dt);
        let yaw = self.yaw0
            + self.yaw_rate * t_s
            + self.yaw_wobble.0 * (std::f64::consts::TAU * t_s / self.yaw_wobble.1.max(0.1)).sin();
        let (s, c) = yaw.sin_cos();
        let fwd = c * acc.x + s * acc.y;
        let right = -s * acc.x + c * acc.y;
        const G: f64 = 9.81;
        DronePose {
            position: p,
            roll: (right / G).atan(),
            pitch: -(fwd / G).atan(),
            yaw,
        }
    }

    /// Speed (m/s) at `t_s`.
    pub fn speed(&self, cam: &PinholeCamera, t_s: f64) -> f64 {
        let dt = 0.02;
        (self.position(cam, t_s + dt) - self.position(cam, t_s - dt)).norm() / (2.0 * dt)
    }
}

/// Everything that moves in a test flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlightPlan {
    /// Length of the flight, seconds.
    pub duration_s: f64,
    /// Frame rate, frames/s.
    pub fps: f64,
    pub drone: FlightPath,
    pub bird: Option<BirdPass>,
}

impl FlightPlan {
    /// Number of frames.
    pub fn frames(&self) -> u64 {
        (self.duration_s * self.fps).round() as u64
    }

    /// Capture time of frame `k`, seconds.
    pub fn time_of(&self, k: u64) -> f64 {
        k as f64 / self.fps
    }
}
