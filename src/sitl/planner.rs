//! The reference plan behind a [`Trajectory`]: legs with trapezoidal speed profiles, corner
//! speeds within the acceleration budget, yaw turns at the rate limit, as acceleration steps
//! and velocity impulses for the smoothing kernel (see the parent module).

use nalgebra::Vector3;

use super::{wrap_pi, Event, Kernel, Limits, SegmentSpan, Trajectory};
use crate::sitl::flight::{Axis, FlightSection, Segment};

/// Share of the acceleration limit the reference legs use; the rest is left for the corners.
pub(super) const REFERENCE_ACCEL_SHARE: f64 = 0.7;

/// Seconds a drone standing on the ground waits after arming before it lifts off.
const SPIN_UP_S: f64 = 1.0;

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

pub(super) fn plan_once(
    f: &FlightSection,
    limits: Limits,
    kernel: Kernel,
    dv_max: f64,
) -> Trajectory {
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
        if let Some(landed) = pl.segment(seg, kernel.h) {
            ground_from = Some(landed);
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
    /// Plan segment `seg` from where the plan stands. `h`: half the smoothing window, s.
    /// Returns when the vehicle is on the ground after a landing (reference time, s).
    fn segment(&mut self, seg: &Segment, h: f64) -> Option<f64> {
        match seg {
            Segment::Goto {
                to_ned_m,
                speed_mps,
                yaw_deg,
                ..
            } => {
                let cruise = speed_mps.unwrap_or(self.limits.max_speed_mps);
                self.run(&[Waypoint {
                    to: Vector3::from(*to_ned_m),
                    cruise,
                    yaw: yaw_mode(yaw_deg),
                }]);
            }
            Segment::Route {
                points_ned_m,
                speed_mps,
                yaw_deg,
                ..
            } => {
                let cruise = speed_mps.unwrap_or(self.limits.max_speed_mps);
                let wps: Vec<Waypoint> = points_ned_m
                    .iter()
                    .map(|p| Waypoint {
                        to: Vector3::from(*p),
                        cruise,
                        yaw: yaw_mode(yaw_deg),
                    })
                    .collect();
                self.run(&wps);
            }
            Segment::Hover {
                duration_s,
                yaw_deg,
                ..
            } => {
                let turn = match yaw_deg {
                    Some(y) => self.turn_to(y.to_radians()),
                    None => 0.0,
                };
                self.t += duration_s.max(turn);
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
                    self.pos,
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
                self.run(&wps);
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
                let last = wps.last().map(|w| w.to).unwrap_or(self.pos);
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
                self.run(&wps);
                let landed = self.t + h;
                self.t += ground_s;
                return Some(landed);
            }
        }
        None
    }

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
        let mut legs: Vec<Leg> = Vec::new();
        let mut from = self.pos;
        for w in wps {
            let d = w.to - from;
            let len = d.norm();
            if len < 1e-6 {
                continue;
            }
            let u = d / len;
            legs.push(Leg {
                to: w.to,
                u,
                len,
                cruise: self.leg_speed(&u, w.cruise),
                yaw: w.yaw,
            });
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
            let half_turn = ((legs[j].u - legs[j - 1].u).norm() / 2.0).clamp(0.0, 1.0);
            let corner = if half_turn < 1e-9 {
                f64::INFINITY
            } else {
                // The velocity turns by |Δv| = 2 v sin(θ/2) at once: keep it within budget.
                self.dv_max / (2.0 * half_turn)
            };
            v[j] = corner.min(legs[j - 1].cruise).min(legs[j].cruise);
        }
        for j in 1..=n {
            v[j] = v[j].min((v[j - 1] * v[j - 1] + 2.0 * a * legs[j - 1].len).sqrt());
        }
        for j in (0..n).rev() {
            v[j] = v[j].min((v[j + 1] * v[j + 1] + 2.0 * a * legs[j].len).sqrt());
        }
        // Face the first leg before setting off.
        let first_yaw = self.leg_yaw(legs[0].yaw, &legs[0].u);
        let wait = self.turn_to(first_yaw);
        self.t += wait;
        for (j, leg) in legs.iter().enumerate() {
            let (vin, vout) = (v[j], v[j + 1]);
            let peak = leg
                .cruise
                .min((a * leg.len + (vin * vin + vout * vout) / 2.0).sqrt())
                .max(vin.max(vout));
            let t_acc = (peak - vin) / a;
            let t_dec = (peak - vout) / a;
            let d_acc = (peak * peak - vin * vin) / (2.0 * a);
            let d_dec = (peak * peak - vout * vout) / (2.0 * a);
            let t_cruise = ((leg.len - d_acc - d_dec) / peak).max(0.0);
            let t0 = self.t;
            self.set_accel(t0, leg.u * a);
            self.set_accel(t0 + t_acc, Vector3::zeros());
            self.set_accel(t0 + t_acc + t_cruise, -leg.u * a);
            let t_end = t0 + t_acc + t_cruise + t_dec;
            self.set_accel(t_end, Vector3::zeros());
            self.t = t_end;
            self.pos = leg.to;
            if let Some(next) = legs.get(j + 1) {
                // The corner: the velocity turns from along u to along the next leg at vout.
                self.push(t_end, Vector3::zeros(), (next.u - leg.u) * vout);
                let next_yaw = self.leg_yaw(next.yaw, &next.u);
                self.turn_around(next_yaw, Some(t_end));
            }
        }
        // Let a turn still running finish before anything else starts.
        self.t = self.t.max(self.yaw_busy_until);
    }
}

/// A straight leg of a run.
struct Leg {
    to: Vector3<f64>,
    /// Unit direction.
    u: Vector3<f64>,
    /// Length, metres.
    len: f64,
    /// Speed limit along it, m/s.
    cruise: f64,
    yaw: YawMode,
}

/// Lawnmower waypoints over a rectangle: one pattern per height, lines `spacing` apart along
/// `axis` (swapped per height when `alternate`), each pattern starting from the corner nearest
/// to where the previous one ended.
pub(crate) fn survey_points(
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
