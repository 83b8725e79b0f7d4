//! The mission a scenario describes, as waypoints an external vehicle is told to fly.
//!
//! The scenario's flight segments are read with the same rules the trajectory planner uses
//! (a survey expands into the same lawnmower points: [`crate::sitl::trajectory`]), but instead
//! of a simulated trajectory they become *legs*: waypoint lists with a cruise speed that the
//! [`super::machine::Mission`] flies with position targets. The landing segment becomes the
//! approach (from its `from_ned_m` to the point `final_height_m` above the pad) and the pad.
//!
//! Frame: site NED metres (north, east, down) about the scenario's site origin, the ground at
//! d = 0; speeds m/s; times seconds.

use nalgebra::Vector3;

use crate::sitl::flight::Segment;
use crate::sitl::scenario::Scenario;
use crate::sitl::trajectory::{survey_points, Phase};

/// Why a scenario cannot be flown as a mission.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("scenario {0}: the flight must end with a `landing` segment (the approach and pad)")]
    NoLanding(String),
    #[error("scenario {0}: the flight must start on the ground (start_on_ground = true)")]
    NotOnGround(String),
    #[error("scenario {0}: the first segment must climb (a `goto` with a height above ground)")]
    NoTakeoff(String),
}

/// One leg: fly through `points` in order at `speed_mps`.
#[derive(Debug, Clone, PartialEq)]
pub struct Leg {
    /// The segment's name (or its type).
    pub name: String,
    /// What the leg is for: `Collect` legs are recorded for training.
    pub phase: Phase,
    /// Waypoints, site NED metres.
    pub points: Vec<Vector3<f64>>,
    /// Cruise speed along the legs, m/s.
    pub speed_mps: f64,
    /// Hold at the last point this long, seconds (a `hover` segment).
    pub hold_s: f64,
}

/// The whole mission in site NED.
#[derive(Debug, Clone, PartialEq)]
pub struct MissionPlan {
    /// Where the vehicle stands before take-off (SITL's home), site NED, on the ground (d = 0).
    pub home: Vector3<f64>,
    /// Take-off height above home, metres (the first leg's first point).
    pub takeoff_height_m: f64,
    /// Yaw held throughout, radians from north (the scenario's start yaw).
    pub yaw_rad: f64,
    /// The legs before the approach (take-off climb excluded), in order.
    pub legs: Vec<Leg>,
    /// Start of the approach, site NED.
    pub approach_start: Vector3<f64>,
    /// End of the approach: above the pad at the landing's final height, site NED.
    pub approach_end: Vector3<f64>,
    /// The pad, site NED (on the ground).
    pub pad: Vector3<f64>,
    /// Approach speed, m/s.
    pub approach_speed_mps: f64,
}

impl MissionPlan {
    /// The mission of `scenario`'s flight.
    pub fn from_scenario(scenario: &Scenario) -> Result<MissionPlan, PlanError> {
        let f = &scenario.flight;
        let name = scenario.name.clone();
        if !f.start_on_ground {
            return Err(PlanError::NotOnGround(name));
        }
        let start = Vector3::from(f.start_ned_m);
        let home = Vector3::new(start.x, start.y, 0.0);
        let Some(Segment::Goto { to_ned_m, .. }) = f.segments.first() else {
            return Err(PlanError::NoTakeoff(name));
        };
        let takeoff_height_m = -to_ned_m[2];
        if takeoff_height_m <= 0.5 {
            return Err(PlanError::NoTakeoff(name));
        }
        let Some(Segment::Landing {
            from_ned_m,
            pad_ned_m,
            final_height_m,
            speed_mps,
            ..
        }) = f.segments.last()
        else {
            return Err(PlanError::NoLanding(name));
        };
        let mut legs = Vec::new();
        let mut here = home - Vector3::new(0.0, 0.0, takeoff_height_m);
        for seg in &f.segments[..f.segments.len() - 1] {
            let phase = seg.phase();
            let label = seg.name().unwrap_or(seg.kind()).to_string();
            let leg = |points: Vec<Vector3<f64>>, speed: Option<f64>, hold_s: f64| Leg {
                name: label.clone(),
                phase,
                points,
                speed_mps: speed.unwrap_or(f.max_speed_mps),
                hold_s,
            };
            let l = match seg {
                Segment::Goto {
                    to_ned_m,
                    speed_mps,
                    ..
                } => leg(vec![Vector3::from(*to_ned_m)], *speed_mps, 0.0),
                Segment::Route {
                    points_ned_m,
                    speed_mps,
                    ..
                } => leg(
                    points_ned_m.iter().map(|p| Vector3::from(*p)).collect(),
                    *speed_mps,
                    0.0,
                ),
                Segment::Hover { duration_s, .. } => leg(vec![here], Some(1.0), *duration_s),
                Segment::Survey {
                    north_m,
                    east_m,
                    heights_m,
                    spacing_m,
                    lines_along,
                    alternate_axis,
                    speed_mps,
                    ..
                } => leg(
                    survey_points(
                        here,
                        *north_m,
                        *east_m,
                        heights_m,
                        *spacing_m,
                        *lines_along,
                        *alternate_axis,
                    ),
                    Some(*speed_mps),
                    0.0,
                ),
                // Only the last segment may land; an earlier one is flown to its pad height.
                Segment::Landing {
                    pad_ned_m,
                    final_height_m,
                    speed_mps,
                    ..
                } => leg(
                    vec![Vector3::from(*pad_ned_m) - Vector3::new(0.0, 0.0, *final_height_m)],
                    Some(*speed_mps),
                    0.0,
                ),
            };
            if let Some(p) = l.points.last() {
                here = *p;
            }
            legs.push(l);
        }
        let pad = Vector3::from(*pad_ned_m);
        Ok(MissionPlan {
            home,
            takeoff_height_m,
            yaw_rad: f.start_yaw_deg.to_radians(),
            legs,
            approach_start: from_ned_m.map(Vector3::from).unwrap_or(here),
            approach_end: pad - Vector3::new(0.0, 0.0, *final_height_m),
            pad,
            approach_speed_mps: *speed_mps,
        })
    }

    /// Length of the approach, metres (3D).
    pub fn approach_length_m(&self) -> f64 {
        (self.approach_end - self.approach_start).norm()
    }

    /// Horizontal distance from `camera` (site NED) to the pad, metres.
    pub fn pad_distance_m(&self, camera: &Vector3<f64>) -> f64 {
        (self.pad - camera).xy().norm()
    }

    /// Whether any leg is recorded for training.
    pub fn has_collection(&self) -> bool {
        self.legs.iter().any(|l| l.phase == Phase::Collect)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_scenario_becomes_takeoff_survey_rehearsal_and_a_30_m_approach() {
        let s = Scenario::embedded("default").expect("embedded");
        let p = MissionPlan::from_scenario(&s).expect("plan");
        assert_eq!(p.home, Vector3::new(8.0, -6.0, 0.0));
        assert_eq!(p.takeoff_height_m, 3.0);
        let names: Vec<&str> = p.legs.iter().map(|l| l.name.as_str()).collect();
        assert_eq!(names, ["takeoff", "survey", "rehearsal"]);
        assert_eq!(p.legs[1].phase, Phase::Collect);
        assert_eq!(p.legs[0].phase, Phase::Transit);
        // Three heights, two lines each (26 m across at 26 m spacing): 12 survey points.
        assert_eq!(p.legs[1].points.len(), 12);
        assert!(p.legs[1].points.iter().all(|q| q.x >= 14.0 && q.x <= 40.0));
        assert_eq!(p.approach_start, Vector3::new(40.0, 10.0, -10.0));
        assert_eq!(p.approach_end, Vector3::new(12.0, 4.0, -2.5));
        let len = p.approach_length_m();
        assert!((29.0..31.0).contains(&len), "{len}");
        assert!(p.pad_distance_m(&Vector3::zeros()) <= 40.0);
    }

    #[test]
    fn a_flight_that_does_not_land_is_refused() {
        let mut s = Scenario::embedded("default").expect("embedded");
        s.flight.segments.pop();
        assert!(matches!(
            MissionPlan::from_scenario(&s),
            Err(PlanError::NoLanding(_))
        ));
    }
}
