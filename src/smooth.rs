//! 3D smoother between the regressor and the sender: a constant-velocity Kalman filter per
//! NED axis with a joint outlier gate — the paper's proposed next step.
//!
//! The regressor's per-frame errors are dominated by range noise from the blob area, which is
//! largely independent from frame to frame at 25 Hz, while the drone's motion is smooth: a
//! constant-velocity model with a modest acceleration noise averages that down. Measurements
//! whose innovation is implausible under the filter's own covariance (Mahalanobis distance in
//! 3D) are rejected, so one bad segmentation does not kick the estimate; a run of rejections
//! means the filter, not the measurement, is wrong, and it restarts on the measurement.
//! Pure: timestamps come with the inputs.

use nalgebra::{Matrix2, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::check::Check;
use crate::error::Result;

/// `[smoother]` settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SmootherSettings {
    /// Run the smoother (false: estimates go out as the regressor gives them).
    pub enabled: bool,
    /// White-acceleration noise density of the constant-velocity model, m/s² per √Hz
    /// (a multirotor on an approach manoeuvres at about 1–3 m/s²).
    pub accel_noise: f64,
    /// Reject a measurement whose squared Mahalanobis innovation exceeds this (3 degrees of
    /// freedom; 16.3 is the 99.9 % point of χ²₃).
    pub gate_chi2: f64,
    /// Restart on the measurement after this many consecutive rejections.
    pub max_rejections: u32,
    /// Restart when measurements are further apart than this, seconds.
    pub max_gap_s: f64,
    /// Initial velocity standard deviation at a (re)start, m/s.
    pub initial_speed_sigma: f64,
}

impl Default for SmootherSettings {
    fn default() -> Self {
        SmootherSettings {
            enabled: true,
            accel_noise: 8.0,
            gate_chi2: 16.3,
            max_rejections: 5,
            max_gap_s: 1.0,
            initial_speed_sigma: 5.0,
        }
    }
}

impl SmootherSettings {
    pub(crate) fn validate(&self, c: &Check) -> Result<()> {
        c.positive("smoother.accel_noise", self.accel_noise)?;
        c.range("smoother.gate_chi2", self.gate_chi2, 1.0, 1e6)?;
        c.range("smoother.max_gap_s", self.max_gap_s, 0.01, 60.0)?;
        c.positive("smoother.initial_speed_sigma", self.initial_speed_sigma)
    }
}

/// A smoothed position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Smoothed {
    /// Time of the estimate, µs (that of the measurement it absorbed).
    pub t_us: i64,
    /// Position, site NED metres.
    pub ned: Vector3<f64>,
    /// Velocity, m/s.
    pub velocity: Vector3<f64>,
    /// Per-axis position σ, metres.
    pub sigma: Vector3<f64>,
    /// Per-axis velocity σ, m/s (the start's `initial_speed_sigma` after a restart; infinite
    /// when the smoother is off and knows no velocity).
    pub velocity_sigma: Vector3<f64>,
    /// Whether this measurement was rejected by the gate (the output is then the prediction).
    pub rejected: bool,
    /// Whether the filter restarted on this measurement.
    pub restarted: bool,
}

#[derive(Debug, Clone, Copy)]
struct Axis {
    x: Vector2<f64>,
    p: Matrix2<f64>,
}

/// The smoother state.
#[derive(Debug, Clone)]
pub struct Smoother {
    s: SmootherSettings,
    axes: Option<[Axis; 3]>,
    last_t_us: i64,
    rejections: u32,
}

impl Smoother {
    /// A smoother with no state yet.
    pub fn new(s: SmootherSettings) -> Smoother {
        Smoother {
            s,
            axes: None,
            last_t_us: 0,
            rejections: 0,
        }
    }

    /// Forget the state (track lost, origin changed).
    pub fn reset(&mut self) {
        self.axes = None;
        self.rejections = 0;
    }

    fn start(&mut self, t_us: i64, z: &Vector3<f64>, sigma: &Vector3<f64>) -> Smoothed {
        let v0 = self.s.initial_speed_sigma.powi(2);
        self.axes = Some([0, 1, 2].map(|k| Axis {
            x: Vector2::new(z[k], 0.0),
            p: Matrix2::new(sigma[k] * sigma[k], 0.0, 0.0, v0),
        }));
        self.last_t_us = t_us;
        self.rejections = 0;
        Smoothed {
            t_us,
            ned: *z,
            velocity: Vector3::zeros(),
            sigma: *sigma,
            velocity_sigma: Vector3::repeat(self.s.initial_speed_sigma),
            rejected: false,
            restarted: true,
        }
    }

    /// Absorb a measurement at `t_us` (µs, increasing) of position `z` (site NED, m) with
    /// per-axis σ `sigma` (m).
    pub fn update(&mut self, t_us: i64, z: Vector3<f64>, sigma: Vector3<f64>) -> Smoothed {
        let sigma = sigma.map(|s| s.max(1e-3));
        if !self.s.enabled {
            return Smoothed {
                t_us,
                ned: z,
                velocity: Vector3::zeros(),
                sigma,
                velocity_sigma: Vector3::repeat(f64::INFINITY),
                rejected: false,
                restarted: false,
            };
        }
        let dt = (t_us - self.last_t_us) as f64 * 1e-6;
        let Some(axes) = self.axes.as_mut() else {
            return self.start(t_us, &z, &sigma);
        };
        if !(0.0..=self.s.max_gap_s).contains(&dt) {
            return self.start(t_us, &z, &sigma);
        }
        // Predict: x = F x, P = F P Fᵀ + Q (white acceleration, density q).
        let f = Matrix2::new(1.0, dt, 0.0, 1.0);
        let q = self.s.accel_noise.powi(2);
        let qm = Matrix2::new(
            q * dt.powi(3) / 3.0,
            q * dt * dt / 2.0,
            q * dt * dt / 2.0,
            q * dt,
        );
        let mut pred = *axes;
        let mut d2 = 0.0;
        for k in 0..3 {
            pred[k].x = f * axes[k].x;
            pred[k].p = f * axes[k].p * f.transpose() + qm;
            let s = pred[k].p[(0, 0)] + sigma[k] * sigma[k];
            let innov = z[k] - pred[k].x[0];
            d2 += innov * innov / s;
        }
        if d2 > self.s.gate_chi2 {
            self.rejections += 1;
            if self.rejections > self.s.max_rejections {
                return self.start(t_us, &z, &sigma);
            }
            // Keep the prediction as the state so time keeps moving on.
            *axes = pred;
            self.last_t_us = t_us;
            return self.output(t_us, true);
        }
        self.rejections = 0;
        for k in 0..3 {
            let a = &mut pred[k];
            let s = a.p[(0, 0)] + sigma[k] * sigma[k];
            let gain = Vector2::new(a.p[(0, 0)], a.p[(1, 0)]) / s;
            let innov = z[k] - a.x[0];
            a.x += gain * innov;
            // Joseph-free form is fine for a 2-state filter with scalar measurements.
            let kh = Matrix2::new(gain[0], 0.0, gain[1], 0.0);
            a.p = (Matrix2::identity() - kh) * a.p;
            a.p = 0.5 * (a.p + a.p.transpose());
        }
        *axes = pred;
        self.last_t_us = t_us;
        self.output(t_us, false)
    }

    fn output(&self, t_us: i64, rejected: bool) -> Smoothed {
        let axes = self.axes.as_ref().expect("state exists");
        Smoothed {
            t_us,
            ned: Vector3::new(axes[0].x[0], axes[1].x[0], axes[2].x[0]),
            velocity: Vector3::new(axes[0].x[1], axes[1].x[1], axes[2].x[1]),
            sigma: Vector3::new(
                axes[0].p[(0, 0)].sqrt(),
                axes[1].p[(0, 0)].sqrt(),
                axes[2].p[(0, 0)].sqrt(),
            ),
            velocity_sigma: Vector3::new(
                axes[0].p[(1, 1)].sqrt(),
                axes[1].p[(1, 1)].sqrt(),
                axes[2].p[(1, 1)].sqrt(),
            ),
            rejected,
            restarted: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    fn track(n: usize) -> Vec<(i64, Vector3<f64>)> {
        (0..n)
            .map(|i| {
                let t = i as f64 * 0.04;
                (
                    (t * 1e6) as i64,
                    Vector3::new(3.0 * t, 20.0 + 2.0 * (0.3 * t).sin(), -15.0 + 0.2 * t),
                )
            })
            .collect()
    }

    #[test]
    fn averages_frame_noise_down() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let noise = Normal::new(0.0, 2.0).unwrap();
        let mut sm = Smoother::new(SmootherSettings::default());
        let sigma = Vector3::repeat(2.0);
        let (mut raw, mut smooth) = (0.0, 0.0);
        for (i, (t, p)) in track(1500).into_iter().enumerate() {
            let z = p + Vector3::from_fn(|_, _| noise.sample(&mut rng));
            let out = sm.update(t, z, sigma);
            if i > 100 {
                raw += (z - p).norm();
                smooth += (out.ned - p).norm();
            }
        }
        assert!(smooth < 0.5 * raw, "smoothed {smooth} vs raw {raw}");
    }

    #[test]
    fn an_outlier_is_rejected_and_a_jump_restarts() {
        let mut sm = Smoother::new(SmootherSettings::default());
        let sigma = Vector3::repeat(0.5);
        let pts = track(200);
        for (t, p) in &pts[..100] {
            sm.update(*t, *p, sigma);
        }
        let (t, p) = pts[100];
        let out = sm.update(t, p + Vector3::new(30.0, 0.0, 0.0), sigma);
        assert!(out.rejected);
        assert!((out.ned - p).norm() < 0.5);
        // The drone really is elsewhere now (a new track): after a few rejections, restart.
        let mut restarted = false;
        for (t, p) in &pts[101..110] {
            restarted |= sm
                .update(*t, p + Vector3::new(30.0, 0.0, 0.0), sigma)
                .restarted;
        }
        assert!(restarted);
        // A gap restarts as well.
        let out = sm.update(pts[110].0 + 5_000_000, pts[110].1, sigma);
        assert!(out.restarted);
    }

    #[test]
    fn disabled_passes_through() {
        let s = SmootherSettings {
            enabled: false,
            ..SmootherSettings::default()
        };
        let mut sm = Smoother::new(s);
        let z = Vector3::new(1.0, 2.0, 3.0);
        assert_eq!(sm.update(0, z, Vector3::repeat(1.0)).ned, z);
    }
}
