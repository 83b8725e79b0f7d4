//! A smooth, flyable multirotor trajectory from a scenario's flight segments, sampled at any
//! time (pure and deterministic).
//!
//! **Construction.** A planner turns the segments into a *reference* motion: straight legs
//! between waypoints with trapezoidal speed profiles (piecewise-constant acceleration of at most
//! half the acceleration limit), corners taken at a reduced speed (an instantaneous change of
//! velocity direction), yaw turns at a constant rate. The flown trajectory is that reference
//! convolved in time with a Hann window of width `smoothing_s`, which is what a position
//! controller's lag does to a waypoint plan: corners are rounded, acceleration and yaw rate
//! become continuous. Because the window is a positive unit-mass kernel, the flown position
//! is always a weighted average of reference positions (it never leaves their convex hull:
//! no overshoot, never below a pad it lands on) and speed and acceleration bounds carry over.
//!
//! The convolution is exact: with the reference written as acceleration steps `c_k` at `t_k`
//! and velocity impulses `Δv_i` at `t_i`, the flown motion is
//! `p(t) = p₀ + Σ c_k G₂(t − t_k) + Σ Δv_i G₁(t − t_i)` (and its derivatives), where `G₀..G₂`
//! are the window's cumulative integrals, in closed form.
//!
//! **Attitude.** A multirotor tilts its thrust vector: thrust/mass = a − g + drag·(v − wind),
//! the body z axis (down) points against it, and roll and pitch follow from that axis and the
//! yaw (ZYX Euler angles, body to NED, as MAVLink's ATTITUDE reports them).
//!
//! Frames and units: site NED metres, m/s, m/s², radians, seconds from the flight start.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::flight::FlightSection;

/// Standard gravity, m/s².
pub const GRAVITY: f64 = 9.806_65;

/// What a part of the flight is for in `groundcam sim`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    /// Collection flight: GNSS good, frames and telemetry become training data.
    Collect,
    /// The approach flown with the bridge (scored).
    Approach,
    /// Anything else (take-off, transit, hover).
    Transit,
}

/// The true state of the drone at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthState {
    /// Seconds from the flight start.
    pub t_s: f64,
    /// Position of the drone's centre, site NED metres.
    pub position_ned_m: Vector3<f64>,
    /// Velocity, NED m/s.
    pub velocity_ned_mps: Vector3<f64>,
    /// Acceleration, NED m/s².
    pub acceleration_ned_mps2: Vector3<f64>,
    /// Roll, pitch, yaw (ZYX Euler, body → NED), radians; yaw in (−π, π], 0 = north.
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
    /// Body angular rates (p, q, r) as ATTITUDE's rollspeed, pitchspeed, yawspeed, rad/s.
    pub body_rates_rps: Vector3<f64>,
    /// Standing on the ground (before take-off, after touchdown).
    pub on_ground: bool,
    /// Index of the segment being flown (clamped to the first/last outside the flight).
    pub segment: usize,
    pub phase: Phase,
}

/// Something that knows the truth at any time (the trajectory; tests inject others).
pub trait TruthSource: Send + Sync + 'static {
    /// The state at `t_s` seconds from the start (any time; constant outside the flight).
    fn truth(&self, t_s: f64) -> TruthState;
    /// Seconds until the flight has ended.
    fn duration_s(&self) -> f64;
}

/// Where a segment lies in time.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentSpan {
    pub index: usize,
    pub name: Option<String>,
    /// `goto`, `hover`, `survey`, `landing`.
    pub kind: &'static str,
    pub phase: Phase,
    /// Seconds from the flight start (reference plan; the flown motion leads and lags it by
    /// up to half the smoothing window).
    pub start_s: f64,
    pub end_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Event {
    t: f64,
    /// Step of the reference acceleration, m/s².
    accel_step: Vector3<f64>,
    /// Impulse of the reference velocity, m/s.
    velocity_step: Vector3<f64>,
}

/// The Hann window on [−h, h] and its cumulative integrals.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Kernel {
    h: f64,
}

impl Kernel {
    /// Density.
    fn g(&self, x: f64) -> f64 {
        let h = self.h;
        if x <= -h || x >= h {
            0.0
        } else {
            (1.0 + (std::f64::consts::PI * x / h).cos()) / (2.0 * h)
        }
    }
    /// ∫g: 0 → 1.
    fn g0(&self, x: f64) -> f64 {
        let h = self.h;
        if x <= -h {
            0.0
        } else if x >= h {
            1.0
        } else {
            (x + h) / (2.0 * h)
                + (std::f64::consts::PI * x / h).sin() / (2.0 * std::f64::consts::PI)
        }
    }
    /// ∫G₀: 0 → x (the window is symmetric).
    fn g1(&self, x: f64) -> f64 {
        let (h, pi) = (self.h, std::f64::consts::PI);
        if x <= -h {
            0.0
        } else if x >= h {
            x
        } else {
            (x + h).powi(2) / (4.0 * h) - h / (2.0 * pi * pi) * ((pi * x / h).cos() + 1.0)
        }
    }
    /// ∫G₁: 0 → x²/2 + σ²/2.
    fn g2(&self, x: f64) -> f64 {
        let (h, pi) = (self.h, std::f64::consts::PI);
        if x <= -h {
            0.0
        } else if x >= h {
            x * x / 2.0 + h * h * (1.0 / 6.0 - 1.0 / (pi * pi))
        } else {
            (x + h).powi(3) / (12.0 * h)
                - h / (2.0 * pi * pi) * (h / pi * (pi * x / h).sin() + x + h)
        }
    }
}

/// The planned, smoothed flight.
#[derive(Debug, Clone)]
pub struct Trajectory {
    start: Vector3<f64>,
    yaw0: f64,
    events: Vec<Event>,
    /// (time, yaw-rate step rad/s).
    yaw_events: Vec<(f64, f64)>,
    kernel: Kernel,
    spans: Vec<SegmentSpan>,
    ground: Vec<(f64, f64)>,
    duration_s: f64,
    drag_per_s: f64,
    wind: Vector3<f64>,
    limits: Limits,
}

/// Limits the flown trajectory respects.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    pub max_speed_mps: f64,
    pub max_accel_mps2: f64,
    pub max_climb_mps: f64,
    pub max_descent_mps: f64,
    pub max_yaw_rate_rps: f64,
}

impl Trajectory {
    /// Plan and smooth a flight (any values; [`crate::sitl::flight::validate_flight`] rejects
    /// senseless ones).
    pub fn plan(f: &FlightSection) -> Trajectory {
        let limits = Limits {
            max_speed_mps: f.max_speed_mps,
            max_accel_mps2: f.max_accel_mps2,
            max_climb_mps: f.max_climb_mps,
            max_descent_mps: f.max_descent_mps,
            max_yaw_rate_rps: f.max_yaw_rate_dps.to_radians(),
        };
        let kernel = Kernel {
            h: f.smoothing_s / 2.0,
        };
        // Corner speed budget: an impulse Δv adds up to |Δv|/h to the flown acceleration
        // (the window's peak density is 1/h) on top of the reference's a_max/2. Shrink it
        // until the flown acceleration, checked densely, stays within the limit (corners
        // closer together than the window add up).
        let mut dv_max = limits.max_accel_mps2 * (1.0 - REFERENCE_ACCEL_SHARE) * kernel.h * 2.0;
        for _ in 0..12 {
            let traj = plan_once(f, limits, kernel, dv_max);
            if traj.peak_acceleration(0.02) <= limits.max_accel_mps2 * 1.0005 {
                return traj;
            }
            dv_max *= 0.7;
        }
        plan_once(f, limits, kernel, 0.0)
    }

    /// The state at `t_s`.
    pub fn sample(&self, t_s: f64) -> TruthState {
        let (p, v, a) = self.kinematics(t_s);
        let yaw = self.yaw_unwrapped(t_s);
        let (roll, pitch) = self.tilt(&v, &a, yaw);
        // Body rates from the Euler angle rates (finite differences over ±5 ms).
        let dt = 0.005;
        let euler = |t: f64| {
            let (_, v, a) = self.kinematics(t);
            let y = self.yaw_unwrapped(t);
            let (r, p) = self.tilt(&v, &a, y);
            (r, p, y)
        };
        let (r0, p0, y0) = euler(t_s - dt);
        let (r1, p1, y1) = euler(t_s + dt);
        let (dphi, dtheta, dpsi) = (
            (r1 - r0) / (2.0 * dt),
            (p1 - p0) / (2.0 * dt),
            (y1 - y0) / (2.0 * dt),
        );
        let (sphi, cphi) = roll.sin_cos();
        let (sth, cth) = pitch.sin_cos();
        let rates = Vector3::new(
            dphi - dpsi * sth,
            dtheta * cphi + dpsi * cth * sphi,
            -dtheta * sphi + dpsi * cth * cphi,
        );
        let segment = self.segment_at(t_s);
        TruthState {
            t_s,
            position_ned_m: p,
            velocity_ned_mps: v,
            acceleration_ned_mps2: a,
            roll_rad: roll,
            pitch_rad: pitch,
            yaw_rad: wrap_pi(yaw),
            body_rates_rps: rates,
            on_ground: self.ground.iter().any(|&(a, b)| t_s >= a && t_s < b),
            segment,
            phase: self.spans[segment].phase,
        }
    }

    /// Seconds until the flight has ended (the last segment finished and the motion settled).
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// Every segment's time span, in order.
    pub fn spans(&self) -> &[SegmentSpan] {
        &self.spans
    }

    /// The span of the segment named `name`.
    pub fn span_named(&self, name: &str) -> Option<&SegmentSpan> {
        self.spans.iter().find(|s| s.name.as_deref() == Some(name))
    }

    /// Intervals (seconds) in which the drone stands on the ground.
    pub fn ground_intervals(&self) -> &[(f64, f64)] {
        &self.ground
    }

    /// The limits the flight was planned with.
    pub fn limits(&self) -> Limits {
        self.limits
    }

    fn segment_at(&self, t: f64) -> usize {
        self.spans.iter().rposition(|s| t >= s.start_s).unwrap_or(0)
    }

    /// Position, velocity, acceleration.
    fn kinematics(&self, t: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let k = self.kernel;
        // Nothing moves after the end; clamping also keeps rounding from accumulating there.
        let t = t.min(self.duration_s);
        let mut p = self.start;
        let mut v = Vector3::zeros();
        let mut a = Vector3::zeros();
        let end = self.events.partition_point(|e| e.t < t + k.h);
        for e in &self.events[..end] {
            let x = t - e.t;
            p += e.accel_step * k.g2(x) + e.velocity_step * k.g1(x);
            v += e.accel_step * k.g1(x) + e.velocity_step * k.g0(x);
            a += e.accel_step * k.g0(x) + e.velocity_step * k.g(x);
        }
        (p, v, a)
    }

    fn yaw_unwrapped(&self, t: f64) -> f64 {
        let k = self.kernel;
        let t = t.min(self.duration_s);
        self.yaw0
            + self
                .yaw_events
                .iter()
                .take_while(|(te, _)| *te < t + k.h)
                .map(|(te, r)| r * k.g1(t - te))
                .sum::<f64>()
    }

    /// Yaw rate, rad/s.
    pub fn yaw_rate(&self, t: f64) -> f64 {
        let k = self.kernel;
        self.yaw_events
            .iter()
            .take_while(|(te, _)| *te < t + k.h)
            .map(|(te, r)| r * k.g0(t - te))
            .sum()
    }

    /// Roll and pitch of a multirotor flying with velocity `v` and acceleration `a` at yaw.
    fn tilt(&self, v: &Vector3<f64>, a: &Vector3<f64>, yaw: f64) -> (f64, f64) {
        let thrust = a - Vector3::new(0.0, 0.0, GRAVITY) + (v - self.wind) * self.drag_per_s;
        let z_body = -thrust / thrust.norm().max(1e-9);
        let (s, c) = yaw.sin_cos();
        let zx = c * z_body.x + s * z_body.y;
        let zy = -s * z_body.x + c * z_body.y;
        let zz = z_body.z;
        let roll = (-zy).atan2((zx * zx + zz * zz).sqrt());
        let pitch = zx.atan2(zz);
        (roll, pitch)
    }

    /// Largest flown acceleration norm over the flight, sampled every `step_s`.
    pub fn peak_acceleration(&self, step_s: f64) -> f64 {
        let n = (self.duration_s / step_s).ceil() as usize;
        (0..=n)
            .map(|i| self.kinematics(i as f64 * step_s).2.norm())
            .fold(0.0, f64::max)
    }
}

impl TruthSource for Trajectory {
    fn truth(&self, t_s: f64) -> TruthState {
        self.sample(t_s)
    }
    fn duration_s(&self) -> f64 {
        self.duration_s
    }
}

/// An angle wrapped to (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    let w = (a + std::f64::consts::PI).rem_euclid(tau) - std::f64::consts::PI;
    if w <= -std::f64::consts::PI {
        w + tau
    } else {
        w
    }
}

#[path = "planner.rs"]
mod planner;
pub(crate) use planner::survey_points;
use planner::{plan_once, REFERENCE_ACCEL_SHARE};

#[cfg(test)]
#[path = "trajectory_tests.rs"]
mod tests;
