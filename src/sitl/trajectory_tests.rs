use super::*;
use crate::sitl::scenario::{Axis, FlightSection, Segment};

fn flight(segments: Vec<Segment>) -> FlightSection {
    FlightSection {
        start_ned_m: [0.0, 0.0, -0.2],
        start_on_ground: true,
        start_yaw_deg: 0.0,
        max_speed_mps: 8.0,
        max_accel_mps2: 4.0,
        max_climb_mps: 3.0,
        max_descent_mps: 2.0,
        max_yaw_rate_dps: 60.0,
        smoothing_s: 1.6,
        drag_per_s: 0.0,
        wind_ned_mps: [0.0; 3],
        segments,
    }
}

fn goto(to: [f64; 3], speed: Option<f64>) -> Segment {
    Segment::Goto {
        name: None,
        phase: None,
        to_ned_m: to,
        speed_mps: speed,
        yaw_deg: None,
    }
}

fn survey() -> Segment {
    Segment::Survey {
        name: Some("survey".into()),
        phase: None,
        north_m: [20.0, 50.0],
        east_m: [-15.0, 15.0],
        heights_m: vec![4.0, 12.0],
        spacing_m: 15.0,
        lines_along: Axis::East,
        alternate_axis: true,
        speed_mps: 7.0,
        yaw_deg: None,
    }
}

fn landing() -> Segment {
    Segment::Landing {
        name: Some("landing".into()),
        phase: None,
        from_ned_m: Some([40.0, 10.0, -12.0]),
        pad_ned_m: [12.0, 3.0, 0.0],
        final_height_m: 2.5,
        speed_mps: 4.0,
        descent_mps: 1.5,
        final_descent_mps: 0.6,
        touchdown_height_m: 0.2,
        ground_s: 1.5,
        yaw_deg: None,
    }
}

fn mission() -> Trajectory {
    Trajectory::plan(&flight(vec![
        goto([0.0, 0.0, -6.0], None),
        survey(),
        Segment::Hover {
            name: None,
            phase: None,
            duration_s: 2.0,
            yaw_deg: Some(180.0),
        },
        landing(),
    ]))
}

/// Sample the whole flight (and a little beyond) every `step` seconds.
fn samples(t: &Trajectory, step: f64) -> Vec<TruthState> {
    let n = ((t.duration_s() + 2.0) / step) as usize;
    (0..=n).map(|i| t.sample(i as f64 * step - 1.0)).collect()
}

#[test]
fn kernel_integrals_are_consistent_and_continuous() {
    let k = Kernel { h: 0.8 };
    let d = 1e-6;
    for i in 0..=400 {
        let x = -1.0 + i as f64 * 0.005;
        let deriv = |f: &dyn Fn(f64) -> f64| (f(x + d) - f(x - d)) / (2.0 * d);
        assert!((deriv(&|x| k.g0(x)) - k.g(x)).abs() < 1e-5, "g0' at {x}");
        assert!((deriv(&|x| k.g1(x)) - k.g0(x)).abs() < 1e-6, "g1' at {x}");
        assert!((deriv(&|x| k.g2(x)) - k.g1(x)).abs() < 1e-6, "g2' at {x}");
    }
    for f in [Kernel::g0, Kernel::g1, Kernel::g2] {
        for edge in [-0.8, 0.8] {
            assert!((f(&k, edge - 1e-12) - f(&k, edge + 1e-12)).abs() < 1e-9);
        }
    }
    // Unit mass, and the variance term: G2(x) - x²/2 past the window = σ²/2.
    assert!((k.g0(10.0) - 1.0).abs() < 1e-15);
    let sigma2: f64 = {
        let n = 20_000;
        (0..n)
            .map(|i| {
                let x = -0.8 + (i as f64 + 0.5) * 1.6 / n as f64;
                x * x * k.g(x) * 1.6 / n as f64
            })
            .sum()
    };
    assert!((k.g2(3.0) - 4.5 - sigma2 / 2.0).abs() < 1e-7);
}

#[test]
fn a_goto_starts_and_ends_at_rest_exactly_where_planned() {
    let t = Trajectory::plan(&flight(vec![goto([30.0, 40.0, -10.0], Some(6.0))]));
    let s0 = t.sample(0.0);
    assert!((s0.position_ned_m - Vector3::new(0.0, 0.0, -0.2)).norm() < 1e-9);
    assert!(s0.velocity_ned_mps.norm() < 1e-9);
    let end = t.sample(t.duration_s());
    assert!(
        (end.position_ned_m - Vector3::new(30.0, 40.0, -10.0)).norm() < 1e-6,
        "{:?}",
        end.position_ned_m
    );
    assert!(end.velocity_ned_mps.norm() < 1e-9);
    assert!(end.acceleration_ned_mps2.norm() < 1e-9);
    // Beyond the end nothing moves.
    assert_eq!(
        t.sample(t.duration_s() + 5.0).position_ned_m,
        t.sample(t.duration_s() + 50.0).position_ned_m
    );
    // The climb rate limit makes the leg slower than 6 m/s would: 10 m up at ≤ 3 m/s.
    let peak_climb = samples(&t, 0.01)
        .iter()
        .map(|s| -s.velocity_ned_mps.z)
        .fold(0.0, f64::max);
    assert!(peak_climb <= 3.0 + 1e-9 && peak_climb > 1.0, "{peak_climb}");
}

#[test]
fn the_flown_motion_respects_speed_acceleration_and_yaw_rate_limits() {
    let t = mission();
    let lim = t.limits();
    let all = samples(&t, 0.005);
    let mut peak_a: f64 = 0.0;
    for s in &all {
        let v = s.velocity_ned_mps;
        assert!(
            v.xy().norm() <= lim.max_speed_mps + 1e-9,
            "speed {v:?} at {}",
            s.t_s
        );
        assert!(-v.z <= lim.max_climb_mps + 1e-9, "climb {v:?} at {}", s.t_s);
        assert!(
            v.z <= lim.max_descent_mps + 1e-9,
            "descent {v:?} at {}",
            s.t_s
        );
        peak_a = peak_a.max(s.acceleration_ned_mps2.norm());
        assert!(t.yaw_rate(s.t_s).abs() <= lim.max_yaw_rate_rps + 1e-9);
    }
    assert!(peak_a <= lim.max_accel_mps2 * 1.001, "{peak_a}");
    // It does use most of its acceleration: the limit is not met by standing still.
    assert!(peak_a > 0.4 * lim.max_accel_mps2, "{peak_a}");
}

#[test]
fn motion_and_attitude_are_continuous() {
    let t = mission();
    let all = samples(&t, 0.002);
    for w in all.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        assert!((b.position_ned_m - a.position_ned_m).norm() < 0.02);
        assert!((b.velocity_ned_mps - a.velocity_ned_mps).norm() < 0.02);
        // Jerk stays bounded: ≤ 0.02 m/s² per 2 ms = 10 m/s³.
        let da = (b.acceleration_ned_mps2 - a.acceleration_ned_mps2).norm();
        assert!(da < 0.02, "acceleration jumps by {da} at {}", a.t_s);
        assert!((b.roll_rad - a.roll_rad).abs() < 0.005, "roll at {}", a.t_s);
        assert!(
            (b.pitch_rad - a.pitch_rad).abs() < 0.005,
            "pitch at {}",
            a.t_s
        );
        assert!(
            wrap_pi(b.yaw_rad - a.yaw_rad).abs() < 0.005,
            "yaw at {}",
            a.t_s
        );
    }
}

#[test]
fn survey_covers_every_height_and_lines_across_the_area() {
    let t = mission();
    let span = t.span_named("survey").unwrap().clone();
    assert_eq!(span.phase, Phase::Collect);
    let inside: Vec<TruthState> = samples(&t, 0.05)
        .into_iter()
        .filter(|s| s.t_s >= span.start_s && s.t_s < span.end_s)
        .collect();
    for h in [4.0, 12.0] {
        let near = inside
            .iter()
            .filter(|s| (-s.position_ned_m.z - h).abs() < 0.05)
            .count();
        assert!(near > 100, "height {h}: {near} samples");
    }
    // The lines reach both ends of the area in both axes (corners are cut by < 2 m).
    let (mut nmin, mut nmax, mut emin, mut emax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let on_pattern = inside.iter().filter(|s| {
        [4.0, 12.0]
            .iter()
            .any(|h| (-s.position_ned_m.z - h).abs() < 0.05)
    });
    for s in on_pattern {
        let p = s.position_ned_m;
        nmin = nmin.min(p.x);
        nmax = nmax.max(p.x);
        emin = emin.min(p.y);
        emax = emax.max(p.y);
    }
    assert!(nmin < 21.0 && nmax > 49.0 && emin < -14.0 && emax > 14.0);
    // Never outside the area but on the way in (the transit from take-off).
    assert!(nmax < 50.0 + 1e-6 && emin > -15.0 - 1e-6 && emax < 15.0 + 1e-6);
}

#[test]
fn landing_touches_down_on_the_pad_and_never_below_it() {
    let t = mission();
    let span = t.span_named("landing").unwrap().clone();
    assert_eq!(span.phase, Phase::Approach);
    let all = samples(&t, 0.01);
    for s in &all {
        assert!(
            s.position_ned_m.z <= -0.2 + 1e-9,
            "below the pad at {}",
            s.t_s
        );
    }
    let end = t.sample(t.duration_s());
    assert!((end.position_ned_m - Vector3::new(12.0, 3.0, -0.2)).norm() < 1e-6);
    assert!(end.on_ground);
    // Descent rate: ≤ 1.5 m/s on the glide, ≤ 0.6 m/s in the last 2 m.
    for s in all.iter().filter(|s| s.t_s >= span.start_s) {
        let h = -s.position_ned_m.z;
        assert!(s.velocity_ned_mps.z <= 1.5 + 1e-9);
        if h < 2.0 {
            assert!(
                s.velocity_ned_mps.z <= 0.6 + 1e-9,
                "{} m/s at {h} m",
                s.velocity_ned_mps.z
            );
        }
    }
    // On the ground at the start and after touchdown only.
    assert!(t.sample(0.0).on_ground);
    assert!(!t.sample(span.start_s).on_ground);
    let g = t.ground_intervals();
    assert_eq!(g.len(), 2, "{g:?}");
    assert!(g[1].1.is_infinite() && g[1].0 < t.duration_s());
}

#[test]
fn attitude_follows_the_thrust_vector() {
    let mut f = flight(vec![goto([60.0, 0.0, -0.2], Some(8.0))]);
    f.start_on_ground = false;
    let t = Trajectory::plan(&f);
    // Peak acceleration north: pitch nose-down by atan(a/g), no roll.
    let s = (0..2000)
        .map(|i| t.sample(i as f64 * 0.005))
        .max_by(|a, b| {
            a.acceleration_ned_mps2
                .x
                .partial_cmp(&b.acceleration_ned_mps2.x)
                .unwrap()
        })
        .unwrap();
    let expect = -(s.acceleration_ned_mps2.x / GRAVITY).atan();
    assert!(
        s.pitch_rad < -0.1 && (s.pitch_rad - expect).abs() < 1e-6,
        "{s:?}"
    );
    assert!(s.roll_rad.abs() < 1e-9);
    assert!(s.yaw_rad.abs() < 1e-9);

    // Hovering in an east wind: the drone leans into it (east side down = positive roll when
    // facing north), by atan(k·w/g).
    f.segments = vec![Segment::Hover {
        name: None,
        phase: None,
        duration_s: 3.0,
        yaw_deg: None,
    }];
    f.drag_per_s = 0.3;
    f.wind_ned_mps = [0.0, -5.0, 0.0]; // air moving west: blowing from the east
    let t = Trajectory::plan(&f);
    let s = t.sample(1.0);
    let expect = (0.3 * 5.0 / GRAVITY).atan();
    assert!(
        (s.roll_rad - expect).abs() < 1e-9,
        "{} vs {expect}",
        s.roll_rad
    );
}

#[test]
fn yaw_follows_the_track_and_turns_at_the_rate_limit() {
    let mut f = flight(vec![
        goto([0.0, 40.0, -0.2], Some(5.0)),
        Segment::Hover {
            name: None,
            phase: None,
            duration_s: 1.0,
            yaw_deg: Some(-90.0),
        },
    ]);
    f.start_on_ground = false;
    let t = Trajectory::plan(&f);
    // Cruising east: yaw 90°.
    let mid = (0..4000)
        .map(|i| t.sample(i as f64 * 0.01))
        .find(|s| s.position_ned_m.y > 20.0)
        .unwrap();
    assert!(
        (mid.yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-9,
        "{mid:?}"
    );
    // The body yaw rate while turning level equals the yaw rate.
    let turning = (0..8000)
        .map(|i| t.sample(i as f64 * 0.005))
        .max_by(|a, b| {
            t.yaw_rate(a.t_s)
                .abs()
                .partial_cmp(&t.yaw_rate(b.t_s).abs())
                .unwrap()
        })
        .unwrap();
    let rate = t.yaw_rate(turning.t_s);
    assert!((rate.abs() - 60f64.to_radians()).abs() < 0.02, "{rate}");
    assert!(
        (turning.body_rates_rps.z - rate).abs() < 0.01,
        "{turning:?}"
    );
    let end = t.sample(t.duration_s());
    assert!(wrap_pi(end.yaw_rad + std::f64::consts::FRAC_PI_2).abs() < 1e-9);
}

#[test]
fn planning_is_deterministic() {
    let a = mission();
    let b = mission();
    for i in 0..200 {
        let t = i as f64 * 0.37;
        assert_eq!(a.sample(t), b.sample(t));
    }
    assert_eq!(a.spans(), b.spans());
}

#[test]
fn wrap_pi_range() {
    for a in [
        -10.0,
        -std::f64::consts::PI,
        0.0,
        3.0,
        std::f64::consts::PI,
        7.0,
    ] {
        let w = wrap_pi(a);
        assert!(
            w > -std::f64::consts::PI && w <= std::f64::consts::PI,
            "{a} -> {w}"
        );
        let turns = (w - a) / std::f64::consts::TAU;
        assert!((turns - turns.round()).abs() < 1e-9, "{a} -> {w}");
    }
}

#[test]
fn a_route_passes_its_inner_points_without_stopping_and_stops_at_the_last() {
    let points = vec![[20.0, 0.0, -6.0], [20.0, 20.0, -6.0], [0.0, 20.0, -3.0]];
    let route = Segment::Route {
        name: Some("rehearsal".into()),
        phase: None,
        points_ned_m: points.clone(),
        speed_mps: Some(5.0),
        yaw_deg: None,
    };
    let t = Trajectory::plan(&flight(vec![goto([0.0, 0.0, -6.0], None), route]));
    let span = t.span_named("rehearsal").unwrap();
    let s = samples(&t, 0.01);
    let in_route: Vec<&TruthState> = s
        .iter()
        .filter(|x| x.t_s > span.start_s + 0.5 && x.t_s < span.end_s)
        .collect();
    // Near each inner point the drone is still moving (the corner is flown, not stopped at).
    for p in &points[..2] {
        let p = Vector3::from(*p);
        let nearest = in_route
            .iter()
            .min_by(|a, b| {
                let da = (a.position_ned_m - p).norm();
                let db = (b.position_ned_m - p).norm();
                da.total_cmp(&db)
            })
            .unwrap();
        assert!(
            (nearest.position_ned_m - p).norm() < 3.0,
            "{p:?} not passed"
        );
        assert!(nearest.velocity_ned_mps.norm() > 1.0, "stopped at {p:?}");
    }
    let peak = in_route
        .iter()
        .map(|x| x.velocity_ned_mps.xy().norm())
        .fold(0.0, f64::max);
    assert!(peak <= 5.0 + 1e-6 && peak > 4.0, "cruise {peak}");
    let end = t.sample(t.duration_s());
    assert!((end.position_ned_m - Vector3::from(points[2])).norm() < 1e-6);
    assert!(end.velocity_ned_mps.norm() < 1e-9);
}
