//! Randomized, seeded test scenes for the integrity bench: a ground camera, a landing pad
//! 20–120 m from it, an approach from any side, the collection flight planned by the rule
//! the README gives field crews (a survey at three heights over the pad and the approach,
//! plus one rehearsal of the approach beside its line), distractors near the drone
//! (birds, insects, foliage at the horizon, exposure steps) and one of three ways the
//! bridge meets the flight ([`Variant`]).
//!
//! Seeds are split once, here: [`TUNING_SEEDS`] may be looked at while choosing thresholds;
//! [`HELD_OUT_SEEDS`] stand for a user's site nobody tuned on and are only ever reported.
//!
//! Units: site NED metres about the camera's foot, seconds, degrees in the segments.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::flight::{Axis, Segment};
use super::scenario::Scenario;
use super::trajectory::Phase;
use crate::error::{Error, Result};

/// Seeds whose scenes may be looked at while tuning (the first `n/2` of a run).
pub const TUNING_SEEDS: std::ops::RangeInclusive<u64> = 1..=1000;
/// Seeds of scenes that are only reported, never tuned on.
pub const HELD_OUT_SEEDS: std::ops::RangeInclusive<u64> = 10_001..=11_000;

/// How the bridge meets the flight.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// Running since long before GNSS is lost on the approach (the normal case).
    Landing,
    /// Started a few seconds after GNSS was lost (a companion computer rebooted mid-flight).
    Restart,
    /// Started while the drone hovers at the approach start with GNSS good; GNSS is lost
    /// during the hover, then the drone lands.
    Hover,
}

impl Variant {
    /// Every variant.
    pub const ALL: [Variant; 3] = [Variant::Landing, Variant::Restart, Variant::Hover];

    pub fn name(self) -> &'static str {
        match self {
            Variant::Landing => "landing",
            Variant::Restart => "restart",
            Variant::Hover => "hover",
        }
    }
}

fn pick(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    rng.gen_range(lo..hi)
}

/// Where the landing is: pad and approach start (site NED), approach speed.
struct Layout {
    pad: [f64; 3],
    from: [f64; 3],
    speed: f64,
}

fn layout(rng: &mut ChaCha8Rng) -> Layout {
    // The range is drawn once and the rest is drawn again until the flight fits the view: a
    // near pad leaves fewer approach directions inside the lens, and redrawing the range with
    // them would leave the bench with almost no pads under 50 m.
    let range = pick(rng, MIN_PAD_RANGE_M, 120.0);
    for attempt in 0.. {
        let az = pick(rng, -30.0, 30.0).to_radians();
        let pad = [range * az.cos(), range * az.sin(), 0.0];
        // After many misses (a near pad), approach along the line of sight, where a short
        // approach always fits.
        let dir = if attempt < 2000 {
            az + pick(rng, 0.0, std::f64::consts::TAU)
        } else {
            az + pick(rng, -0.3, 0.3)
        };
        let len = pick(rng, 25.0, 40.0);
        let height = pick(rng, 8.0, 16.0);
        let from = [pad[0] + len * dir.cos(), pad[1] + len * dir.sin(), -height];
        // The approach stays in front of the camera and does not pass over it, and the
        // whole flight (the survey box around pad and approach) fits a real lens's field of
        // view about the pad's direction.
        let ok = |n: f64, e: f64| n > 6.0 && n.hypot(e) > 10.0;
        let mid = [(pad[0] + from[0]) / 2.0, (pad[1] + from[1]) / 2.0];
        let (n0, n1) = survey_span(pad[0], from[0]);
        let (e0, e1) = survey_span(pad[1], from[1]);
        let in_view = [(n0, e0), (n0, e1), (n1, e0), (n1, e1), (from[0], from[1])]
            .iter()
            .all(|&(n, e)| n > 0.0 && (e.atan2(n) - az).abs() <= MAX_OFF_AXIS_RAD);
        if ok(from[0], from[1]) && ok(mid[0], mid[1]) && in_view {
            return Layout {
                pad,
                from,
                speed: pick(rng, 3.0, 5.0),
            };
        }
    }
    unreachable!("the attempts are unbounded")
}

/// Nearest pad, metres: closer than about 18 m the survey around pad and approach (±8 m)
/// cannot fit a 75° lens from a camera on the ground.
const MIN_PAD_RANGE_M: f64 = 20.0;
/// Largest azimuth of any part of the flight off the pad's direction, radians (a 70–80°
/// lens frames it).
const MAX_OFF_AXIS_RAD: f64 = 0.65;
/// The survey covers pad and approach start with this much to spare, metres.
const SURVEY_SPARE_M: f64 = 8.0;

/// The survey's extent along one axis around the pad's and the approach start's coordinate.
fn survey_span(a: f64, b: f64) -> (f64, f64) {
    (a.min(b) - SURVEY_SPARE_M, a.max(b) + SURVEY_SPARE_M)
}

/// The scene of `seed` met as `variant`.
pub fn scene(seed: u64, variant: Variant) -> Result<Scenario> {
    let mut s = Scenario::embedded("default").expect("the default scenario is embedded");
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ 0x5ce7e);
    s.name = format!("scene{seed}-{}", variant.name());
    s.description = format!("randomized integrity scene {seed}, {}", variant.name());
    // TOML integers are signed 64-bit.
    s.seed = rng.gen::<u64>() >> 1;
    s.camera.position_ned_m = [0.0, 0.0, -pick(&mut rng, 1.2, 5.0)];
    let l = layout(&mut rng);
    plan_flight(&mut s, &l, variant, &mut rng);
    dress(&mut s, &l, &mut rng)?;
    let traj = s.trajectory();
    let outage = &mut s.gnss_outages[0];
    match variant {
        Variant::Landing | Variant::Restart => {
            outage.segment = Some("landing".into());
            outage.start_offset_s = 1.5;
            outage.end_offset_s = 0.0;
        }
        Variant::Hover => {
            let hold = traj.span_named("hold").expect("planned above");
            outage.segment = None;
            outage.start_offset_s = 0.0;
            outage.end_offset_s = 0.0;
            outage.start_s = Some(hold.start_s + HOVER_GNSS_LOST_AFTER_S);
            outage.end_s = Some(traj.duration_s());
        }
    }
    s.run.lead_s = match variant {
        Variant::Landing => 12.0,
        Variant::Restart => -pick(&mut rng, 2.0, 5.0),
        Variant::Hover => HOVER_GNSS_LOST_AFTER_S - HOVER_BRIDGE_START_S,
    };
    // Exposure steps during the landing, when GNSS is lost.
    let landing = traj.span_named("landing").expect("planned above");
    let steps: Vec<toml::Value> = (0..rng.gen_range(0..=2))
        .map(|_| {
            let t = pick(&mut rng, landing.start_s, landing.end_s);
            let f = if rng.gen_bool(0.5) {
                pick(&mut rng, 1.05, 1.15)
            } else {
                pick(&mut rng, 0.87, 0.95)
            };
            toml::Value::Array(vec![t.into(), f.into()])
        })
        .collect();
    s.sensor
        .insert("exposure_steps".into(), toml::Value::Array(steps));
    s.check()
        .map_err(|e| Error::Runtime(format!("generated scene {seed}: {e}")))?;
    Ok(s)
}

/// Hover variant: GNSS is lost this long after the hover begins, and the bridge starts
/// this long after it begins (the drone already still), seconds.
const HOVER_GNSS_LOST_AFTER_S: f64 = 12.0;
const HOVER_BRIDGE_START_S: f64 = 4.0;

fn plan_flight(s: &mut Scenario, l: &Layout, variant: Variant, rng: &mut ChaCha8Rng) {
    let (pad, from) = (l.pad, l.from);
    let f = &mut s.flight;
    let start = [
        pad[0] - pick(rng, 3.0, 6.0),
        pad[1] + pick(rng, -4.0, 4.0),
        -0.2,
    ];
    f.start_ned_m = start;
    f.start_on_ground = true;
    f.start_yaw_deg = pick(rng, -180.0, 180.0);
    f.wind_ned_mps = [pick(rng, -2.0, 2.0), pick(rng, -2.0, 2.0), 0.0];
    let (n0, n1) = survey_span(pad[0], from[0]);
    let (e0, e1) = survey_span(pad[1], from[1]);
    let top = -from[2] + 3.0;
    // The rehearsal flies the approach a few metres beside its line and turns away before
    // the pad (a go-around).
    let (dn, de) = (from[0] - pad[0], from[1] - pad[1]);
    let len = dn.hypot(de).max(1e-9);
    let side = pick(rng, 4.0, 6.0) * if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
    let (pn, pe) = (-de / len * side, dn / len * side);
    let mut segments = vec![
        Segment::Goto {
            name: Some("takeoff".into()),
            phase: None,
            to_ned_m: [start[0], start[1], -3.0],
            speed_mps: Some(3.0),
            yaw_deg: None,
        },
        Segment::Survey {
            name: Some("survey".into()),
            phase: None,
            north_m: [n0.max(6.0), n1.max(n0.max(6.0) + 10.0)],
            east_m: [e0, e1],
            heights_m: vec![2.5, (2.5 + top) / 2.0, top],
            spacing_m: (e1 - e0).max(n1 - n0).max(10.0),
            lines_along: Axis::East,
            alternate_axis: true,
            speed_mps: 8.0,
            yaw_deg: None,
        },
        Segment::Route {
            name: Some("rehearsal".into()),
            phase: Some(Phase::Collect),
            points_ned_m: vec![
                [from[0] + pn, from[1] + pe, from[2] - 1.0],
                [pad[0] + pn, pad[1] + pe, -3.5],
                [pad[0] + 0.4 * dn - pn, pad[1] + 0.4 * de - pe, -7.0],
            ],
            speed_mps: Some(l.speed),
            yaw_deg: None,
        },
    ];
    if variant == Variant::Hover {
        segments.push(Segment::Goto {
            name: Some("to_hold".into()),
            phase: None,
            to_ned_m: from,
            speed_mps: Some(l.speed),
            yaw_deg: None,
        });
        segments.push(Segment::Hover {
            name: Some("hold".into()),
            phase: Some(Phase::Approach),
            duration_s: 20.0,
            yaw_deg: None,
        });
    }
    segments.push(Segment::Landing {
        name: Some("landing".into()),
        phase: None,
        from_ned_m: Some(from),
        pad_ned_m: pad,
        final_height_m: 2.5,
        speed_mps: l.speed,
        descent_mps: 1.5,
        final_descent_mps: 0.6,
        touchdown_height_m: 0.2,
        ground_s: 1.5,
        yaw_deg: None,
    });
    f.segments = segments;
}

/// Backdrop, drone, sensor and distractors.
fn dress(s: &mut Scenario, l: &Layout, rng: &mut ChaCha8Rng) -> Result<()> {
    let range = l.pad[0].hypot(l.pad[1]);
    let mut backdrop = match s.renderer.get("backdrop") {
        Some(toml::Value::Table(t)) => t.clone(),
        _ => toml::Table::new(),
    };
    let near = (range + 40.0).max(100.0);
    let set = |t: &mut toml::Table, k: &str, v: toml::Value| {
        t.insert(k.into(), v);
    };
    set(&mut backdrop, "trees", (rng.gen_range(6..20) as i64).into());
    set(
        &mut backdrop,
        "tree_distance_m",
        toml::Value::Array(vec![near.into(), (near + 120.0).into()]),
    );
    set(
        &mut backdrop,
        "sway_px",
        toml::Value::Array(vec![0.4.into(), pick(rng, 1.0, 3.0).into()]),
    );
    set(
        &mut backdrop,
        "cloud_amplitude",
        pick(rng, 4.0, 14.0).into(),
    );
    s.renderer
        .insert("backdrop".into(), toml::Value::Table(backdrop));
    s.renderer.insert("bird".into(), false.into());
    let mut d = toml::Table::new();
    set(&mut d, "birds", (rng.gen_range(2..=5) as i64).into());
    set(&mut d, "insects", (rng.gen_range(0..=1) as i64).into());
    set(&mut d, "foliage_near_path", rng.gen_bool(0.6).into());
    s.renderer
        .insert("distractors".into(), toml::Value::Table(d));
    s.drone
        .insert("radiance".into(), pick(rng, 30.0, 70.0).into());
    s.sensor
        .insert("noise_sigma".into(), pick(rng, 1.5, 3.0).into());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_are_valid_reproducible_and_differ() {
        let a = scene(3, Variant::Landing).unwrap();
        let b = scene(3, Variant::Landing).unwrap();
        assert_eq!(a, b);
        let c = scene(4, Variant::Landing).unwrap();
        assert_ne!(a.flight, c.flight);
        for v in Variant::ALL {
            let s = scene(10_001, v).unwrap();
            let traj = s.trajectory();
            let o = s.outages(&traj).unwrap();
            assert_eq!(o.len(), 1, "{v:?}");
            match v {
                Variant::Restart => assert!(s.run.lead_s < 0.0),
                _ => assert!(s.run.lead_s > 0.0),
            }
        }
        assert!(!TUNING_SEEDS.contains(HELD_OUT_SEEDS.start()));
    }
}

#[cfg(test)]
mod range_tests {
    use super::*;

    /// Pads spread over the whole range: rejecting near layouts by redrawing the range skewed
    /// the bench to pads beyond 60 m (none of the first 20 seeds came nearer).
    #[test]
    fn pad_ranges_cover_near_and_far_sites() {
        let ranges: Vec<f64> = (1..=60u64)
            .map(|seed| {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let l = layout(&mut rng);
                l.pad[0].hypot(l.pad[1])
            })
            .collect();
        let near = ranges.iter().filter(|&&r| r < 50.0).count();
        assert!(ranges
            .iter()
            .all(|&r| (MIN_PAD_RANGE_M..=120.0).contains(&r)));
        assert!(near >= 9, "{near} of 60 pads nearer than 50 m: {ranges:?}");
    }
}
