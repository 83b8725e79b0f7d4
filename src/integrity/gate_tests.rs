//! Tests of the integrity gate: each check refuses what it must, and its counter-check
//! shows the same input passing when the check has nothing to hold it against (or the
//! physical limit behind it is lifted), so the test bites.

use super::*;
use nalgebra::Vector3;

use super::super::reference::{Reference, ReferenceKind};

const MS: i64 = 1_000;

fn settings() -> IntegritySettings {
    IntegritySettings::default()
}

/// An estimate of `track` at `t_us` at `p` (site NED) with σ 0.5 m per axis.
fn est(t_us: i64, track: u64, p: [f64; 3]) -> GateInput {
    GateInput {
        t_us,
        track,
        position: Vector3::from(p),
        sigma_m: Vector3::repeat(0.5),
        size: None,
        outside_volume_m: None,
    }
}

/// The vehicle's last good GNSS position at `t_us`, at `p`, still.
fn gnss_at(t_us: i64, p: [f64; 3]) -> GateContext {
    GateContext {
        height: Some(HeightFix { t_us, down_m: p[2] }),
        gnss: Some(Reference {
            t_us,
            position: Vector3::from(p),
            velocity: Vector3::zeros(),
            sigma_m: Vector3::repeat(0.2),
            velocity_sigma_mps: Vector3::repeat(0.5),
            kind: ReferenceKind::Gnss,
        }),
        vehicle: None,
    }
}

/// Prove track `track` at `p` against `ctx` from `t0`; returns the time after the proof.
fn prove(gate: &mut IntegrityGate, ctx: &GateContext, t0: i64, track: u64, p: [f64; 3]) -> i64 {
    let n = gate.settings().prove_frames as i64;
    for k in 0..n {
        let v = gate.check(&est(t0 + 40 * MS * k, track, p), ctx);
        if k + 1 < n {
            assert_eq!(v, Verdict::Refuse(Refusal::Proving), "frame {k}");
        } else {
            assert!(matches!(v, Verdict::Accept { .. }), "{v:?}");
        }
    }
    t0 + 40 * MS * n
}

fn commit(gate: &mut IntegrityGate, t_us: i64, track: u64, p: [f64; 3]) {
    gate.commit(
        track,
        Reference {
            t_us,
            position: Vector3::from(p),
            velocity: Vector3::zeros(),
            sigma_m: Vector3::repeat(0.2),
            velocity_sigma_mps: Vector3::repeat(0.5),
            kind: ReferenceKind::Track(track),
        },
    );
}

#[test]
fn a_new_track_proves_itself_before_anything_is_sent_and_starts_with_inflated_sigma() {
    let s = settings();
    let mut gate = IntegrityGate::new(&s);
    let p = [40.0, 10.0, -10.0];
    let ctx = gnss_at(0, p);
    let t = prove(&mut gate, &ctx, 0, 7, p);
    assert_eq!(gate.trusted_track(), Some(7));
    commit(&mut gate, t - 40 * MS, 7, p);
    // Just proven: σ inflated; prove_s later: back to 1.
    let Verdict::Accept { sigma_scale } = gate.check(&est(t, 7, p), &ctx) else {
        panic!("continuing estimate refused");
    };
    assert!(sigma_scale.min() > 1.5, "{sigma_scale}");
    commit(&mut gate, t, 7, p);
    let later = t + (s.prove_s * 1e6) as i64;
    let ctx = gnss_at(later, p);
    commit(&mut gate, later - 40 * MS, 7, p);
    let Verdict::Accept { sigma_scale } = gate.check(&est(later, 7, p), &ctx) else {
        panic!("continuing estimate refused");
    };
    assert!((sigma_scale.max() - 1.0).abs() < 0.05, "{sigma_scale}");
    // Nothing known of where the drone is: nothing is accepted, however long it agrees.
    let mut blind = IntegrityGate::new(&s);
    for k in 0..20 {
        assert_eq!(
            blind.check(&est(40 * MS * k, 1, p), &GateContext::default()),
            Verdict::Refuse(Refusal::NoReference)
        );
    }
}

#[test]
fn a_bird_that_takes_the_primary_is_refused_and_does_not_move_the_reference() {
    let mut gate = IntegrityGate::new(&settings());
    let drone = [40.0, 10.0, -10.0];
    let t = prove(&mut gate, &gnss_at(0, drone), 0, 1, drone);
    commit(&mut gate, t, 1, drone);
    // GNSS lost from now on (no context): a bird's track 30 m away for a second.
    let none = GateContext::default();
    for k in 1..=25 {
        let v = gate.check(&est(t + 40 * MS * k, 2, [70.0, 5.0, -12.0]), &none);
        assert_eq!(v, Verdict::Refuse(Refusal::Prior), "frame {k}");
    }
    // The drone's own track is back where it was going: it is accepted again (after proving
    // itself, being back from a gap), its σ inflated.
    let back = t + 40 * MS * 26;
    let p = prove(&mut gate, &none, back, 1, drone);
    assert!(p > back);
    // Counter-check: a gate that trusts nothing yet takes the bird as soon as something says
    // it can be there — the refusal above came from the reference, not from the bird.
    let mut fresh = IntegrityGate::new(&settings());
    prove(
        &mut fresh,
        &gnss_at(0, [70.0, 5.0, -12.0]),
        0,
        2,
        [70.0, 5.0, -12.0],
    );
}

#[test]
fn a_jump_the_vehicle_cannot_fly_is_refused() {
    let s = settings();
    let drone = [40.0, 10.0, -10.0];
    let jump = [46.0, 10.0, -10.0];
    let run = |s: &IntegritySettings| {
        let mut gate = IntegrityGate::new(s);
        let t = prove(&mut gate, &gnss_at(0, drone), 0, 1, drone);
        commit(&mut gate, t, 1, drone);
        gate.check(&est(t + 40 * MS, 1, jump), &GateContext::default())
    };
    // 6 m in 40 ms (150 m/s) with σ 0.5 m on both sides.
    assert_eq!(run(&s), Verdict::Refuse(Refusal::Motion));
    // Counter-check: with σ large enough to cover it the same jump passes.
    let loose = IntegritySettings {
        gate_sigmas: 20.0,
        ..s
    };
    assert!(matches!(run(&loose), Verdict::Accept { .. }));
}

#[test]
fn the_height_check_uses_the_vehicles_own_height() {
    let drone = [40.0, 10.0, -10.0];
    let low = [40.0, 10.0, -3.0];
    let mut gate = IntegrityGate::new(&settings());
    let ctx = gnss_at(0, drone);
    // GNSS reference loose enough to admit the low estimate: only the height disagrees.
    let loose = GateContext {
        gnss: ctx.gnss.map(|r| Reference {
            sigma_m: Vector3::repeat(10.0),
            ..r
        }),
        ..ctx
    };
    assert_eq!(
        gate.check(&est(0, 1, low), &loose),
        Verdict::Refuse(Refusal::Height)
    );
    // Counter-check: without the vehicle's height the same estimate goes on to proving.
    let no_height = GateContext {
        height: None,
        ..loose
    };
    assert_eq!(
        gate.check(&est(40 * MS, 1, low), &no_height),
        Verdict::Refuse(Refusal::Proving)
    );
}

#[test]
fn a_blob_whose_size_says_another_range_is_refused() {
    let p = [40.0, 10.0, -10.0];
    let ctx = gnss_at(0, p);
    let mut gate = IntegrityGate::new(&settings());
    let far = GateInput {
        size: Some(SizeFit {
            ln_range_size: 100f64.ln(),
            sigma_ln: 0.05,
            sigma_ln_drone: 0.05,
            cue_chi2: 0.0,
            cue_dof: 0,
            ln_range_estimate: 41f64.ln(),
            camera_m: Vector3::zeros(),
        }),
        ..est(0, 1, p)
    };
    assert_eq!(gate.check(&far, &ctx), Verdict::Refuse(Refusal::Size));
    let fits = GateInput {
        size: Some(SizeFit {
            ln_range_size: 42f64.ln(),
            sigma_ln: 0.05,
            sigma_ln_drone: 0.05,
            cue_chi2: 0.0,
            cue_dof: 0,
            ln_range_estimate: 41f64.ln(),
            camera_m: Vector3::zeros(),
        }),
        ..est(40 * MS, 1, p)
    };
    assert_eq!(gate.check(&fits, &ctx), Verdict::Refuse(Refusal::Proving));
}

#[test]
fn far_outside_the_trained_volume_is_refused_near_it_sigma_grows() {
    let s = settings();
    let p = [40.0, 10.0, -10.0];
    let ctx = gnss_at(0, p);
    let mut gate = IntegrityGate::new(&s);
    let out = |m: f64, t: i64| GateInput {
        outside_volume_m: Some(m),
        ..est(t, 1, p)
    };
    assert_eq!(
        gate.check(&out(s.volume_margin_m + 1.0, 0), &ctx),
        Verdict::Refuse(Refusal::Volume)
    );
    let mut last = Verdict::Refuse(Refusal::Proving);
    for k in 1..=s.prove_frames as i64 {
        last = gate.check(&out(0.5 * s.volume_margin_m, 40 * MS * k), &ctx);
    }
    let Verdict::Accept { sigma_scale } = last else {
        panic!("{last:?}");
    };
    // Acquisition inflation × half a margin out (1.5).
    assert!(
        (sigma_scale.x - 1.5 * s.acquire_sigma_scale).abs() < 1e-9,
        "{sigma_scale}"
    );
}

#[test]
fn scattered_estimates_inflate_sigma_consistent_ones_do_not() {
    let s = IntegritySettings {
        acquire_sigma_scale: 1.0,
        ..settings()
    };
    let drone = [40.0, 10.0, -10.0];
    let run = |scatter: f64| {
        let mut gate = IntegrityGate::new(&s);
        let t = prove(&mut gate, &gnss_at(0, drone), 0, 1, drone);
        commit(&mut gate, t, 1, drone);
        let mut scale = Vector3::repeat(1.0);
        for k in 1..50 {
            let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
            let x = [40.0 + sign * scatter, 10.0, -10.0];
            if let Verdict::Accept { sigma_scale } =
                gate.check(&est(t + 40 * MS * k, 1, x), &GateContext::default())
            {
                scale = sigma_scale;
            }
            commit(&mut gate, t + 40 * MS * k, 1, drone);
        }
        scale
    };
    // ±1.5 m north about the track with σ 0.5 m (and ~0.2 m for the track): ~2.8 σ every
    // frame, on that axis only.
    let scattered = run(1.5);
    assert!(scattered.x > 2.0, "{scattered}");
    assert!((scattered.y - 1.0).abs() < 1e-9 && (scattered.z - 1.0).abs() < 1e-9);
    assert_eq!(run(0.0), Vector3::repeat(1.0));
}

/// A size fit for a blob whose size says `size_range_m` (σ `sd` from the cues' disagreement,
/// 0.02 the size model's own), the estimate at `estimate_range_m`, the camera at the origin.
fn size_says(size_range_m: f64, sd: f64, estimate_range_m: f64) -> SizeFit {
    SizeFit {
        ln_range_size: size_range_m.ln(),
        sigma_ln: sd,
        sigma_ln_drone: 0.02,
        cue_chi2: 0.0,
        cue_dof: 1,
        ln_range_estimate: estimate_range_m.ln(),
        camera_m: Vector3::zeros(),
    }
}

#[test]
fn a_blob_whose_size_cues_disagree_is_not_shaped_like_the_drone() {
    let p = [40.0, 10.0, -10.0];
    let range = Vector3::from(p).norm();
    let ctx = gnss_at(0, p);
    let mut gate = IntegrityGate::new(&settings());
    // Area and box width 5σ apart (χ² 25 with one degree of freedom): a crown as tall as it
    // is wide where the drone is flat.
    let crown = GateInput {
        size: Some(SizeFit {
            cue_chi2: 25.0,
            ..size_says(range, 0.1, range)
        }),
        ..est(0, 1, p)
    };
    assert_eq!(gate.check(&crown, &ctx), Verdict::Refuse(Refusal::Shape));
    // Counter-check: the same blob with cues 3σ apart is taken (it starts proving itself).
    let drone = GateInput {
        size: Some(SizeFit {
            cue_chi2: 9.0,
            ..size_says(range, 0.1, range)
        }),
        ..est(40 * MS, 1, p)
    };
    assert_eq!(gate.check(&drone, &ctx), Verdict::Refuse(Refusal::Proving));
    // Two degrees of freedom: the bar is χ²₂ at the same tail (≈ 19.3 for 4σ), not 16.
    let three_cues = |chi2: f64| SizeFit {
        cue_chi2: chi2,
        cue_dof: 2,
        ..size_says(range, 0.1, range)
    };
    assert!(three_cues(18.0).shaped_like_the_drone(4.0));
    assert!(!three_cues(20.0).shaped_like_the_drone(4.0));
}

#[test]
fn a_trusted_track_that_slid_onto_a_larger_blob_is_refused_by_the_range_its_size_gives() {
    let drone = [50.0, 0.0, -5.0];
    let range = Vector3::from(drone).norm();
    // The track slid onto a crown twice the drone's area: its size says 0.7× the range,
    // the estimate follows it, and the regressor's σ along the line of sight is wide enough
    // (15 m) for the motion check to pass it.
    let crown_at = [35.0, 0.0, -3.5];
    let crown = |t: i64, size: Option<SizeFit>| GateInput {
        sigma_m: Vector3::new(15.0, 0.5, 0.5),
        size,
        ..est(t, 1, crown_at)
    };
    let run = |size: Option<SizeFit>| {
        let mut gate = IntegrityGate::new(&settings());
        let t = prove(&mut gate, &gnss_at(0, drone), 0, 1, drone);
        commit(&mut gate, t, 1, drone);
        gate.check(&crown(t + 40 * MS, size), &GateContext::default())
    };
    let fit = size_says(0.7 * range, 0.13, 0.7 * range);
    assert_eq!(run(Some(fit)), Verdict::Refuse(Refusal::Size));
    // Counter-check: without the size fact the motion check alone lets it through.
    assert!(matches!(run(None), Verdict::Accept { .. }));
    // The drone itself, its size saying its range, continues.
    let mut gate = IntegrityGate::new(&settings());
    let t = prove(&mut gate, &gnss_at(0, drone), 0, 1, drone);
    commit(&mut gate, t, 1, drone);
    let own = GateInput {
        size: Some(size_says(range * 1.01, 0.02, range)),
        ..est(t + 40 * MS, 1, drone)
    };
    assert!(matches!(
        gate.check(&own, &GateContext::default()),
        Verdict::Accept { .. }
    ));
}

#[test]
fn a_track_back_from_a_gap_must_have_the_size_of_the_drone_where_it_can_be() {
    let drone = [50.0, 0.0, -5.0];
    let range = Vector3::from(drone).norm();
    let run = |size: Option<SizeFit>| {
        let mut gate = IntegrityGate::new(&settings());
        let t = prove(&mut gate, &gnss_at(0, drone), 0, 1, drone);
        commit(&mut gate, t, 1, drone);
        // A new track 1 s later, where the drone can be, with a wide radial σ.
        let x = GateInput {
            sigma_m: Vector3::new(15.0, 0.5, 0.5),
            size,
            ..est(t + 1_000 * MS, 9, [38.0, 0.0, -4.0])
        };
        gate.check(&x, &GateContext::default())
    };
    assert_eq!(
        run(Some(size_says(0.6 * range, 0.13, 0.76 * range))),
        Verdict::Refuse(Refusal::Size)
    );
    // Counter-check: without the size fact it starts proving itself.
    assert_eq!(run(None), Verdict::Refuse(Refusal::Proving));
}

/// The vehicle's own estimate at `t_us`, at `p`, still, with horizontal σ `sigma_m`.
fn vehicle_at(t_us: i64, p: [f64; 3], sigma_m: f64) -> GateContext {
    GateContext {
        vehicle: Some(Reference {
            t_us,
            position: Vector3::from(p),
            velocity: Vector3::zeros(),
            sigma_m: Vector3::new(sigma_m, sigma_m, 1.0),
            velocity_sigma_mps: Vector3::repeat(1.0),
            kind: ReferenceKind::Vehicle,
        }),
        ..Default::default()
    }
}

#[test]
fn ekf3_is_reset_only_to_a_sample_its_own_estimate_allows() {
    // Seconds after the loss the vehicle knows where it is to 1 m. A first estimate 12 m off
    // with an honest σ of 9.6 m is admitted by the prior (within 4σ), but resetting to it
    // would move the vehicle 12 m.
    let gate = IntegrityGate::new(&settings());
    let ctx = vehicle_at(0, [40.0, 0.0, -10.0], 1.0);
    let far = GateInput {
        sigma_m: Vector3::new(9.6, 9.6, 2.0),
        ..est(40 * MS, 1, [52.0, 0.0, -10.0])
    };
    let p = gate.expected(far.t_us, &ctx).unwrap();
    assert!(p.admits(&far.position, &far.sigma_m, gate.settings().gate_sigmas));
    assert!(!gate.fits_reset(far.t_us, &far.position, &ctx));
    assert!(gate.fits_reset(far.t_us, &Vector3::new(42.0, 1.0, -10.0), &ctx));
    // Counter-checks: once the vehicle's own σ has grown (dead reckoning) the same sample
    // may reset it, and with no vehicle estimate there is nothing to hold it against.
    assert!(gate.fits_reset(
        far.t_us,
        &far.position,
        &vehicle_at(0, [40.0, 0.0, -10.0], 3.5)
    ));
    assert!(gate.fits_reset(far.t_us, &far.position, &GateContext::default()));
}
