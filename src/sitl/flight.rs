//! The `[flight]` section of a scenario: where the drone starts, its motion limits, and the
//! segments it flies (goto, hover, survey, landing), with the checks of their values.
//! [`super::trajectory::Trajectory::plan`] turns it into the flown motion.
//!
//! Units: site NED metres, m/s, m/s², degrees and degrees/s in the file, seconds.

use serde::{Deserialize, Serialize};

use super::trajectory::{Phase, Trajectory};
use crate::check::Check;
use crate::error::Result;

/// `[flight]`: where the drone starts, its limits, and the segments it flies in order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlightSection {
    /// Start position, site NED metres.
    pub start_ned_m: [f64; 3],
    /// The drone stands on the ground at the start (disarmed before, armed from t = 0).
    #[serde(default = "yes")]
    pub start_on_ground: bool,
    /// Initial heading, degrees from north.
    #[serde(default)]
    pub start_yaw_deg: f64,
    /// Horizontal speed limit, m/s.
    #[serde(default = "default_max_speed")]
    pub max_speed_mps: f64,
    /// Acceleration limit (any direction), m/s².
    #[serde(default = "default_max_accel")]
    pub max_accel_mps2: f64,
    /// Climb rate limit, m/s.
    #[serde(default = "default_max_climb")]
    pub max_climb_mps: f64,
    /// Descent rate limit, m/s.
    #[serde(default = "default_max_descent")]
    pub max_descent_mps: f64,
    /// Yaw rate limit, degrees/s.
    #[serde(default = "default_yaw_rate")]
    pub max_yaw_rate_dps: f64,
    /// Width of the smoothing kernel that rounds corners and turns the planned motion into a
    /// flyable one (the position controller's lag), seconds.
    #[serde(default = "default_smoothing")]
    pub smoothing_s: f64,
    /// Linear aerodynamic drag per unit air speed (tilt needed to fly at constant speed), 1/s.
    #[serde(default = "default_drag")]
    pub drag_per_s: f64,
    /// Steady wind, NED m/s (the drone leans into it).
    #[serde(default)]
    pub wind_ned_mps: [f64; 3],
    /// The segments, flown in order (`[[flight.segment]]`).
    #[serde(rename = "segment")]
    pub segments: Vec<Segment>,
}

fn yes() -> bool {
    true
}
fn default_max_speed() -> f64 {
    8.0
}
fn default_max_accel() -> f64 {
    4.0
}
fn default_max_climb() -> f64 {
    3.0
}
fn default_max_descent() -> f64 {
    2.0
}
fn default_yaw_rate() -> f64 {
    60.0
}
fn default_smoothing() -> f64 {
    1.6
}
fn default_drag() -> f64 {
    0.25
}

/// Horizontal axis along which survey lines run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    North,
    East,
}

/// One part of the flight. `name` labels it in reports and lets outages refer to it; `phase`
/// says what `sim` uses it for (default: survey → collect, landing → approach, else transit).
/// `yaw_deg` absent = heading along the track.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Segment {
    /// Fly straight to a point and stop.
    Goto {
        #[serde(default)]
        name: Option<String>,
        #[serde(default)]
        phase: Option<Phase>,
        /// Target, site NED metres.
        to_ned_m: [f64; 3],
        /// Cruise speed, m/s (default: the flight's limit).
        #[serde(default)]
        speed_mps: Option<f64>,
        #[serde(default)]
        yaw_deg: Option<f64>,
    },
    /// Fly through the points in order without stopping at the inner ones (corners flown at
    /// the speed the acceleration budget allows, as on a survey), and stop at the last.
    Route {
        #[serde(default)]
        name: Option<String>,
        #[serde(default)]
        phase: Option<Phase>,
        /// The points, site NED metres.
        points_ned_m: Vec<[f64; 3]>,
        /// Cruise speed, m/s (default: the flight's limit).
        #[serde(default)]
        speed_mps: Option<f64>,
        #[serde(default)]
        yaw_deg: Option<f64>,
    },
    /// Hold position.
    Hover {
        #[serde(default)]
        name: Option<String>,
        #[serde(default)]
        phase: Option<Phase>,
        /// Seconds.
        duration_s: f64,
        /// Turn to this heading while holding (degrees from north).
        #[serde(default)]
        yaw_deg: Option<f64>,
    },
    /// Lawnmower over a rectangle, one full pattern per height.
    Survey {
        #[serde(default)]
        name: Option<String>,
        #[serde(default)]
        phase: Option<Phase>,
        /// North extent [min, max], site metres.
        north_m: [f64; 2],
        /// East extent [min, max], site metres.
        east_m: [f64; 2],
        /// Heights above the ground, metres, one pattern each, in order.
        heights_m: Vec<f64>,
        /// Distance between lines, metres.
        spacing_m: f64,
        /// Lines run along this axis.
        #[serde(default = "default_axis")]
        lines_along: Axis,
        /// Swap the line axis from one height to the next (crossing patterns).
        #[serde(default)]
        alternate_axis: bool,
        /// Cruise speed, m/s.
        speed_mps: f64,
        #[serde(default)]
        yaw_deg: Option<f64>,
    },
    /// Approach a pad, descend onto it and stay on the ground.
    Landing {
        #[serde(default)]
        name: Option<String>,
        #[serde(default)]
        phase: Option<Phase>,
        /// Where the approach starts (flown to first), site NED metres; absent: from here.
        #[serde(default)]
        from_ned_m: Option<[f64; 3]>,
        /// The pad's surface, site NED metres.
        pad_ned_m: [f64; 3],
        /// Height above the pad where the straight approach ends and the vertical descent
        /// begins, metres.
        #[serde(default = "default_final_height")]
        final_height_m: f64,
        /// Speed along the approach, m/s.
        speed_mps: f64,
        /// Descent rate limit on the approach, m/s.
        descent_mps: f64,
        /// Descent rate of the final vertical descent, m/s.
        #[serde(default = "default_final_descent")]
        final_descent_mps: f64,
        /// Height of the drone's centre above the pad once landed, metres.
        #[serde(default = "default_touchdown_height")]
        touchdown_height_m: f64,
        /// Time on the pad after touchdown before the flight ends (disarm), seconds.
        #[serde(default = "default_ground_s")]
        ground_s: f64,
        #[serde(default)]
        yaw_deg: Option<f64>,
    },
}

fn default_axis() -> Axis {
    Axis::East
}
fn default_final_height() -> f64 {
    2.5
}
fn default_final_descent() -> f64 {
    0.6
}
fn default_touchdown_height() -> f64 {
    0.2
}
fn default_ground_s() -> f64 {
    1.5
}

impl Segment {
    /// The segment's name, if it has one.
    pub fn name(&self) -> Option<&str> {
        match self {
            Segment::Goto { name, .. }
            | Segment::Route { name, .. }
            | Segment::Hover { name, .. }
            | Segment::Survey { name, .. }
            | Segment::Landing { name, .. } => name.as_deref(),
        }
    }

    /// The segment type as written in the file.
    pub fn kind(&self) -> &'static str {
        match self {
            Segment::Goto { .. } => "goto",
            Segment::Route { .. } => "route",
            Segment::Hover { .. } => "hover",
            Segment::Survey { .. } => "survey",
            Segment::Landing { .. } => "landing",
        }
    }

    /// What `sim` uses the segment for.
    pub fn phase(&self) -> Phase {
        let (explicit, default) = match self {
            Segment::Goto { phase, .. }
            | Segment::Route { phase, .. }
            | Segment::Hover { phase, .. } => (phase, Phase::Transit),
            Segment::Survey { phase, .. } => (phase, Phase::Collect),
            Segment::Landing { phase, .. } => (phase, Phase::Approach),
        };
        explicit.unwrap_or(default)
    }
}

/// Check a `[flight]` section's values and plan it; errors name the key.
pub fn validate_flight(f: &FlightSection, c: &Check) -> Result<Trajectory> {
    finite3(c, "flight.start_ned_m", &f.start_ned_m)?;
    c.range("flight.start_yaw_deg", f.start_yaw_deg, -360.0, 360.0)?;
    c.range("flight.max_speed_mps", f.max_speed_mps, 0.1, 50.0)?;
    c.range("flight.max_accel_mps2", f.max_accel_mps2, 0.1, 30.0)?;
    c.range("flight.max_climb_mps", f.max_climb_mps, 0.05, 20.0)?;
    c.range("flight.max_descent_mps", f.max_descent_mps, 0.05, 20.0)?;
    c.range("flight.max_yaw_rate_dps", f.max_yaw_rate_dps, 1.0, 720.0)?;
    c.range("flight.smoothing_s", f.smoothing_s, 0.05, 20.0)?;
    c.range("flight.drag_per_s", f.drag_per_s, 0.0, 5.0)?;
    finite3(c, "flight.wind_ned_mps", &f.wind_ned_mps)?;
    if f.segments.is_empty() {
        return Err(c.fail("flight.segment", "the flight needs at least one segment"));
    }
    let mut names = std::collections::HashSet::new();
    for (i, s) in f.segments.iter().enumerate() {
        if let Some(n) = s.name() {
            if !names.insert(n.to_string()) {
                let key = format!("flight.segment[{i}].name");
                return Err(c.fail(&key, format!("`{n}` names two segments")));
            }
        }
        check_segment(s, i, c)?;
    }
    Ok(Trajectory::plan(f))
}

/// `v` is finite metres (or m/s) within 100 km.
fn finite3(c: &Check, key: &str, v: &[f64; 3]) -> Result<()> {
    if v.iter().all(|x| x.is_finite() && x.abs() < 1.0e5) {
        Ok(())
    } else {
        Err(c.fail(key, format!("{v:?} must be finite metres within 100 km")))
    }
}

/// Check the values of segment `s`, the `i`-th; errors name `flight.segment[i].key`.
fn check_segment(s: &Segment, i: usize, c: &Check) -> Result<()> {
    let key = |k: &str| format!("flight.segment[{i}].{k}");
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
            finite3(c, &key("to_ned_m"), to_ned_m)?;
            if let Some(v) = speed_mps {
                speed("speed_mps", *v)?;
            }
            yaw(yaw_deg)?;
        }
        Segment::Route {
            points_ned_m,
            speed_mps,
            yaw_deg,
            ..
        } => {
            if points_ned_m.is_empty() {
                return Err(c.fail(&key("points_ned_m"), "needs at least one point"));
            }
            for (j, p) in points_ned_m.iter().enumerate() {
                finite3(c, &key(&format!("points_ned_m[{j}]")), p)?;
            }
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
                finite3(c, &key("from_ned_m"), p)?;
            }
            finite3(c, &key("pad_ned_m"), pad_ned_m)?;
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
    Ok(())
}
