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

use super::scenario::{Axis, FlightSection, Segment};
use crate::config::Check;
use crate::error::Result;

/// Standard gravity, m/s².
pub const GRAVITY: f64 = 9.806_65;

/// Share of the acceleration limit the reference legs use; the rest is left for the corners.
const REFERENCE_ACCEL_SHARE: f64 = 0.7;

/// Seconds a drone standing on the ground waits after arming before it lifts off.
const SPIN_UP_S: f64 = 1.0;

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

/// Check a `[flight]` section's values and plan it; errors name the key.
pub fn validate_flight(f: &FlightSection, c: &Check) -> Result<Trajectory> {
    let finite3 = |key: &str, v: &[f64; 3]| {
        if v.iter().all(|x| x.is_finite() && x.abs() < 1.0e5) {
            Ok(())
        } else {
            Err(c.fail(key, format!("{v:?} must be finite metres within 100 km")))
        }
    };
    finite3("flight.start_ned_m", &f.start_ned_m)?;
    c.range("flight.start_yaw_deg", f.start_yaw_deg, -360.0, 360.0)?;
    c.range("flight.max_speed_mps", f.max_speed_mps, 0.1, 50.0)?;
    c.range("flight.max_accel_mps2", f.max_accel_mps2, 0.1, 30.0)?;
    c.range("flight.max_climb_mps", f.max_climb_mps, 0.05, 20.0)?;
    c.range("flight.max_descent_mps", f.max_descent_mps, 0.05, 20.0)?;
    c.range("flight.max_yaw_rate_dps", f.max_yaw_rate_dps, 1.0, 720.0)?;
    c.range("flight.smoothing_s", f.smoothing_s, 0.05, 20.0)?;
    c.range("flight.drag_per_s", f.drag_per_s, 0.0, 5.0)?;
    finite3("flight.wind_ned_mps", &f.wind_ned_mps)?;
    if f.segments.is_empty() {
        return Err(c.fail("flight.segment", "the flight needs at least one segment"));
    }
    let mut names = std::collections::HashSet::new();
    for (i, s) in f.segments.iter().enumerate() {
        let key = |k: &str| format!("flight.segment[{i}].{k}");
        if let Some(n) = s.name() {
            if !names.insert(n.to_string()) {
                return Err(c.fail(&key("name"), format!("`{n}` names two segments")));
            }
        }
        let speed = |k: &str, v: f64| c.range(&key(k), v, 0.05, 50.0);
        let yaw = |v: &Option<f64>| match v {
            Some(y) => c.range(&key("yaw_deg"), *y, -360.0, 360.0),
            None => Ok(()),
        };
        match s {
            Segment::Goto {
                to_ned_m,
                speed_mps,
                yaw_deg,
                ..
            } => {
                finite3(&key("to_ned_m"), to_ned_m)?;
                if let Some(v) = speed_mps {
                    speed("speed_mps", *v)?;
                }
                yaw(yaw_deg)?;
            }
            Segment::Hover {
                duration_s,
                yaw_deg,
                ..
            } => {
                c.range(&key("duration_s"), *duration_s, 0.0, 86_400.0)?;
                yaw(yaw_deg)?;
            }
            Segment::Survey {
                north_m,
                east_m,
                heights_m,
                spacing_m,
                speed_mps,
                yaw_deg,
                ..
            } => {
                for (k, r) in [("north_m", north_m), ("east_m", east_m)] {
                    if !(r[0].is_finite() && r[1].is_finite() && r[1] > r[0]) {
                        return Err(c.fail(&key(k), format!("{r:?} must be [min, max], min < max")));
                    }
                }
                if heights_m.is_empty() {
                    return Err(c.fail(&key("heights_m"), "needs at least one height"));
                }
                for h in heights_m {
                    c.range(&key("heights_m"), *h, 0.2, 5000.0)?;
                }
                c.range(&key("spacing_m"), *spacing_m, 0.5, 10_000.0)?;
                speed("speed_mps", *speed_mps)?;
                yaw(yaw_deg)?;
            }
            Segment::Landing {
                from_ned_m,
                pad_ned_m,
                final_height_m,
                speed_mps,
                descent_mps,
                final_descent_mps,
                touchdown_height_m,
                ground_s,
                yaw_deg,
                ..
            } => {
                if let Some(p) = from_ned_m {
                    finite3(&key("from_ned_m"), p)?;
                }
                finite3(&key("pad_ned_m"), pad_ned_m)?;
                c.range(&key("touchdown_height_m"), *touchdown_height_m, 0.0, 10.0)?;
                c.range(
                    &key("final_height_m"),
                    *final_height_m,
                    *touchdown_height_m,
                    1000.0,
                )?;
                speed("speed_mps", *speed_mps)?;
                speed("descent_mps", *descent_mps)?;
                speed("final_descent_mps", *final_descent_mps)?;
                c.range(&key("ground_s"), *ground_s, 0.0, 86_400.0)?;
                yaw(yaw_deg)?;
            }
        }
    }
    Ok(Trajectory::plan(f))
}

impl Trajectory {
    /// Plan and smooth a flight (any values; [`validate_flight`] rejects senseless ones).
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

#[derive(Clone, Copy)]
enum YawMode {
    AlongTrack,
    Fixed(f64),
}

fn yaw_mode(y: &Option<f64>) -> YawMode {
    match y {
        Some(d) => YawMode::Fixed(d.to_radians()),
        None => YawMode::AlongTrack,
    }
}

/// A waypoint of a run: where to, at what cruise speed (m/s), with what yaw rule.
struct Waypoint {
    to: Vector3<f64>,
    cruise: f64,
    yaw: YawMode,
}

struct Planner {
    limits: Limits,
    dv_max: f64,
    /// Reference time cursor, seconds.
    t: f64,
    pos: Vector3<f64>,
    accel: Vector3<f64>,
    /// Reference yaw (unwrapped) once all planned turns are done.
    yaw: f64,
    /// End time of the last planned yaw turn.
    yaw_busy_until: f64,
    events: Vec<Event>,
    yaw_events: Vec<(f64, f64)>,
}

fn plan_once(f: &FlightSection, limits: Limits, kernel: Kernel, dv_max: f64) -> Trajectory {
    let mut pl = Planner {
        limits,
        dv_max,
        // The reference starts half a window late so the flown motion starts at t = 0.
        t: kernel.h + if f.start_on_ground { SPIN_UP_S } else { 0.0 },
        pos: Vector3::from(f.start_ned_m),
        accel: Vector3::zeros(),
        yaw: f.start_yaw_deg.to_radians(),
        yaw_busy_until: 0.0,
        events: Vec::new(),
        yaw_events: Vec::new(),
    };
    let mut spans = Vec::with_capacity(f.segments.len());
    let mut ground = Vec::new();
    let mut ground_from = f.start_on_ground.then_some(0.0);
    for (index, seg) in f.segments.iter().enumerate() {
        let start_s = pl.t;
        let moves_before = pl.events.len();
        let open_ground = ground_from.take();
        match seg {
            Segment::Goto {
                to_ned_m,
                speed_mps,
                yaw_deg,
                ..
            } => {
                let cruise = speed_mps.unwrap_or(limits.max_speed_mps);
                pl.run(&[Waypoint {
                    to: Vector3::from(*to_ned_m),
                    cruise,
                    yaw: yaw_mode(yaw_deg),
                }]);
            }
            Segment::Hover {
                duration_s,
                yaw_deg,
                ..
            } => {
                let turn = match yaw_deg {
                    Some(y) => pl.turn_to(y.to_radians()),
                    None => 0.0,
                };
                pl.t += duration_s.max(turn);
            }
            Segment::Survey {
                north_m,
                east_m,
                heights_m,
                spacing_m,
                lines_along,
                alternate_axis,
                speed_mps,
                yaw_deg,
                ..
            } => {
                let pts = survey_points(
                    pl.pos,
                    *north_m,
                    *east_m,
                    heights_m,
                    *spacing_m,
                    *lines_along,
                    *alternate_axis,
                );
                let wps: Vec<Waypoint> = pts
                    .into_iter()
                    .map(|to| Waypoint {
                        to,
                        cruise: *speed_mps,
                        yaw: yaw_mode(yaw_deg),
                    })
                    .collect();
                pl.run(&wps);
            }
            Segment::Landing {
                from_ned_m,
                pad_ned_m,
                final_height_m,
                speed_mps,
                descent_mps,
                final_descent_mps,
                touchdown_height_m,
                ground_s,
                yaw_deg,
                ..
            } => {
                let pad = Vector3::from(*pad_ned_m);
                let mut wps = Vec::new();
                if let Some(from) = from_ned_m {
                    wps.push(Waypoint {
                        to: Vector3::from(*from),
                        cruise: *speed_mps,
                        yaw: yaw_mode(yaw_deg),
                    });
                }
                let above = pad - Vector3::new(0.0, 0.0, *final_height_m);
                let last = wps.last().map(|w| w.to).unwrap_or(pl.pos);
                let glide_down = (above - last).normalize().z.max(1e-6);
                wps.push(Waypoint {
                    to: above,
                    cruise: speed_mps.min(descent_mps / glide_down),
                    yaw: yaw_mode(yaw_deg),
                });
                wps.push(Waypoint {
                    to: pad - Vector3::new(0.0, 0.0, *touchdown_height_m),
                    cruise: *final_descent_mps,
                    yaw: yaw_mode(yaw_deg),
                });
                pl.run(&wps);
                ground_from = Some(pl.t + kernel.h);
                pl.t += ground_s;
            }
        }
        if pl.events.len() > moves_before {
            if let Some(g) = open_ground {
                // The flown motion leaves the ground half a window before the reference.
                let first = pl.events[moves_before].t - kernel.h;
                if first > g {
                    ground.push((g, first));
                }
            }
        } else if ground_from.is_none() {
            ground_from = open_ground;
        }
        spans.push(SegmentSpan {
            index,
            name: seg.name().map(str::to_string),
            kind: seg.kind(),
            phase: seg.phase(),
            start_s,
            end_s: pl.t,
        });
    }
    let last_event = pl
        .events
        .last()
        .map(|e| e.t)
        .into_iter()
        .chain(pl.yaw_events.last().map(|e| e.0))
        .fold(0.0, f64::max);
    let duration_s = pl.t.max(last_event + kernel.h);
    if let Some(g) = ground_from {
        ground.push((g, f64::INFINITY));
    }
    if let Some(first) = spans.first_mut() {
        first.start_s = 0.0;
    }
    if let Some(last) = spans.last_mut() {
        last.end_s = duration_s;
    }
    Trajectory {
        start: Vector3::from(f.start_ned_m),
        yaw0: f.start_yaw_deg.to_radians(),
        events: pl.events,
        yaw_events: pl.yaw_events,
        kernel,
        spans,
        ground,
        duration_s,
        drag_per_s: f.drag_per_s,
        wind: Vector3::from(f.wind_ned_mps),
        limits,
    }
}

impl Planner {
    fn a_ref(&self) -> f64 {
        self.limits.max_accel_mps2 * REFERENCE_ACCEL_SHARE
    }

    fn set_accel(&mut self, t: f64, a: Vector3<f64>) {
        let step = a - self.accel;
        if step.norm() > 0.0 {
            self.push(t, step, Vector3::zeros());
        }
        self.accel = a;
    }

    fn push(&mut self, t: f64, accel_step: Vector3<f64>, velocity_step: Vector3<f64>) {
        debug_assert!(self.events.last().is_none_or(|e| e.t <= t + 1e-9));
        self.events.push(Event {
            t,
            accel_step,
            velocity_step,
        });
    }

    /// Plan a yaw turn to `target` (rad) starting now or when the last turn ends, centred on
    /// `centre` if given; returns the seconds from now until it is done.
    fn turn_around(&mut self, target: f64, centre: Option<f64>) -> f64 {
        let delta = wrap_pi(target - self.yaw);
        if delta.abs() < 1e-6 {
            return 0.0;
        }
        let rate = self.limits.max_yaw_rate_rps * delta.signum();
        let dur = delta.abs() / self.limits.max_yaw_rate_rps;
        let start = centre
            .map(|c| c - dur / 2.0)
            .unwrap_or(self.t)
            .max(self.yaw_busy_until);
        self.push_yaw(start, rate);
        self.push_yaw(start + dur, -rate);
        self.yaw += delta;
        self.yaw_busy_until = start + dur;
        (start + dur - self.t).max(0.0)
    }

    fn push_yaw(&mut self, t: f64, step: f64) {
        let at = self.yaw_events.partition_point(|e| e.0 <= t);
        self.yaw_events.insert(at, (t, step));
    }

    /// Turn to `target` now; returns the turn's duration (the caller holds meanwhile).
    fn turn_to(&mut self, target: f64) -> f64 {
        self.turn_around(target, None)
    }

    fn leg_yaw(&self, mode: YawMode, dir: &Vector3<f64>) -> f64 {
        match mode {
            YawMode::Fixed(y) => y,
            YawMode::AlongTrack => {
                let horiz = dir.xy().norm();
                if horiz > 0.2 {
                    dir.y.atan2(dir.x)
                } else {
                    self.yaw
                }
            }
        }
    }

    /// Speed limit along direction `u` (unit) for a segment cruise speed.
    fn leg_speed(&self, u: &Vector3<f64>, cruise: f64) -> f64 {
        let l = &self.limits;
        let mut v = cruise.min(l.max_speed_mps / u.xy().norm().max(1e-9));
        if u.z < -1e-9 {
            v = v.min(l.max_climb_mps / -u.z);
        } else if u.z > 1e-9 {
            v = v.min(l.max_descent_mps / u.z);
        }
        v
    }

    /// Fly through `wps` without stopping at the intermediate ones, from rest to rest.
    fn run(&mut self, wps: &[Waypoint]) {
        // Legs of non-zero length.
        let mut legs: Vec<(Vector3<f64>, Vector3<f64>, f64, f64, YawMode)> = Vec::new();
        let mut from = self.pos;
        for w in wps {
            let d = w.to - from;
            let len = d.norm();
            if len < 1e-6 {
                continue;
            }
            let u = d / len;
            legs.push((w.to, u, len, self.leg_speed(&u, w.cruise), w.yaw));
            from = w.to;
        }
        if legs.is_empty() {
            return;
        }
        let a = self.a_ref();
        // Corner speeds: v[0] = v[n] = 0; v[j] between leg j-1 and leg j.
        let n = legs.len();
        let mut v = vec![0.0; n + 1];
        for j in 1..n {
            let (u0, u1) = (legs[j - 1].1, legs[j].1);
            let half_turn = ((u1 - u0).norm() / 2.0).clamp(0.0, 1.0);
            let corner = if half_turn < 1e-9 {
                f64::INFINITY
            } else {
                self.dv_max / (2.0 * half_turn)
            };
            v[j] = corner.min(legs[j - 1].3).min(legs[j].3);
        }
        for j in 1..=n {
            v[j] = v[j].min((v[j - 1] * v[j - 1] + 2.0 * a * legs[j - 1].2).sqrt());
        }
        for j in (0..n).rev() {
            v[j] = v[j].min((v[j + 1] * v[j + 1] + 2.0 * a * legs[j].2).sqrt());
        }
        // Face the first leg before setting off.
        let first_yaw = self.leg_yaw(legs[0].4, &legs[0].1);
        let wait = self.turn_to(first_yaw);
        self.t += wait;
        for (j, &(to, u, len, cruise, mode)) in legs.iter().enumerate() {
            let (vin, vout) = (v[j], v[j + 1]);
            let peak = cruise
                .min((a * len + (vin * vin + vout * vout) / 2.0).sqrt())
                .max(vin.max(vout));
            let t_acc = (peak - vin) / a;
            let t_dec = (peak - vout) / a;
            let d_acc = (peak * peak - vin * vin) / (2.0 * a);
            let d_dec = (peak * peak - vout * vout) / (2.0 * a);
            let t_cruise = ((len - d_acc - d_dec) / peak).max(0.0);
            let t0 = self.t;
            self.set_accel(t0, u * a);
            self.set_accel(t0 + t_acc, Vector3::zeros());
            self.set_accel(t0 + t_acc + t_cruise, -u * a);
            let t_end = t0 + t_acc + t_cruise + t_dec;
            self.set_accel(t_end, Vector3::zeros());
            self.t = t_end;
            self.pos = to;
            if j + 1 < n {
                let u_next = legs[j + 1].1;
                // The corner: the velocity turns from along u to along u_next at speed vout.
                self.push(t_end, Vector3::zeros(), (u_next - u) * vout);
                let next_yaw = self.leg_yaw(legs[j + 1].4, &u_next);
                self.turn_around(next_yaw, Some(t_end));
            }
            let _ = mode;
        }
        // Let a turn still running finish before anything else starts.
        self.t = self.t.max(self.yaw_busy_until);
    }
}

/// Lawnmower waypoints over a rectangle: one pattern per height, lines `spacing` apart along
/// `axis` (swapped per height when `alternate`), each pattern starting from the corner nearest
/// to where the previous one ended.
fn survey_points(
    from: Vector3<f64>,
    north: [f64; 2],
    east: [f64; 2],
    heights: &[f64],
    spacing: f64,
    axis: Axis,
    alternate: bool,
) -> Vec<Vector3<f64>> {
    let mut out = Vec::new();
    let mut here = from;
    for (k, &h) in heights.iter().enumerate() {
        let along = if alternate && k % 2 == 1 {
            match axis {
                Axis::North => Axis::East,
                Axis::East => Axis::North,
            }
        } else {
            axis
        };
        // (along range, across range) in (north, east) terms.
        let (along_r, across_r) = match along {
            Axis::North => (north, east),
            Axis::East => (east, north),
        };
        let n_lines = ((across_r[1] - across_r[0]) / spacing).round().max(1.0) as usize + 1;
        // Start from the nearest corner.
        let point = |a: f64, c: f64| match along {
            Axis::North => Vector3::new(a, c, -h),
            Axis::East => Vector3::new(c, a, -h),
        };
        let mut best = (f64::INFINITY, false, false);
        for flip_a in [false, true] {
            for flip_c in [false, true] {
                let a = if flip_a { along_r[1] } else { along_r[0] };
                let c = if flip_c { across_r[1] } else { across_r[0] };
                let d = (point(a, c) - here).norm();
                if d < best.0 {
                    best = (d, flip_a, flip_c);
                }
            }
        }
        let (_, mut flip_a, flip_c) = best;
        for i in 0..n_lines {
            let frac = i as f64 / (n_lines - 1) as f64;
            let frac = if flip_c { 1.0 - frac } else { frac };
            let c = across_r[0] + frac * (across_r[1] - across_r[0]);
            let (a0, a1) = if flip_a {
                (along_r[1], along_r[0])
            } else {
                (along_r[0], along_r[1])
            };
            out.push(point(a0, c));
            out.push(point(a1, c));
            flip_a = !flip_a;
        }
        here = *out.last().expect("at least two lines");
    }
    out
}

#[cfg(test)]
#[path = "trajectory_tests.rs"]
mod tests;
