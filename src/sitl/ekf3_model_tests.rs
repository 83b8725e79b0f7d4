use super::*;

/// A vehicle flying north-east at constant velocity from the origin, perfect IMU and
/// barometer; GPS good (RTK) until `gps_lost_us`, then no fix (or a degraded 3D fix).
struct Line {
    gps_lost_us: u64,
    degraded_fix: bool,
}

const V: [f64; 3] = [2.0, 1.0, 0.0];

fn truth(t_us: u64) -> Vector3<f64> {
    Vector3::from(V) * (t_us as f64 * 1e-6) + Vector3::new(0.0, 0.0, -10.0)
}

impl Ekf3Inputs for Line {
    fn accel(&mut self, _t_us: u64) -> Vector3<f64> {
        Vector3::zeros()
    }
    fn gps(&mut self, t_us: u64) -> GpsReading {
        if t_us < self.gps_lost_us {
            GpsReading::Fix(GpsFix {
                position: truth(t_us),
                velocity: Vector3::from(V),
                h_acc_m: 0.02,
                v_acc_m: 0.03,
                speed_acc_mps: 0.05,
            })
        } else if self.degraded_fix {
            GpsReading::Fix(GpsFix {
                position: truth(t_us) + Vector3::new(3.0, 0.0, 0.0),
                velocity: Vector3::from(V),
                h_acc_m: 20.0,
                v_acc_m: 30.0,
                speed_acc_mps: 5.0,
            })
        } else {
            GpsReading::NoFix
        }
    }
    fn baro_down(&mut self, t_us: u64) -> f64 {
        truth(t_us).z
    }
}

/// ExtNav on source set 2, compass yaw (the README's set-up).
fn params() -> Ekf3Params {
    Ekf3Params {
        ek3_src2_posxy: source::EXTNAV,
        ek3_src2_yaw: 1,
        ..Ekf3Params::default()
    }
}

/// A VPE captured at `t_us` (received 4 ms later) at `position`.
fn vpe(t_us: u64, position: Vector3<f64>, reset_counter: u8) -> ExtNavInput {
    let mut covariance = [0.0f32; 21];
    covariance[0] = 0.04;
    covariance[6] = 0.04;
    covariance[11] = 0.09;
    ExtNavInput {
        arrival_us: t_us + 4_000,
        usec: 5_000_000_000 + t_us,
        position,
        attitude_rad: [f32::NAN; 3],
        covariance,
        reset_counter,
        yaw_error_rad: 0.0,
    }
}

struct Flight {
    ekf: Ekf3Model,
    inputs: Line,
    t_us: u64,
}

impl Flight {
    fn new(p: Ekf3Params, gps_lost_us: u64) -> Flight {
        Flight {
            ekf: Ekf3Model::new(p, 0, truth(0), Vector3::from(V)),
            inputs: Line {
                gps_lost_us,
                degraded_fix: false,
            },
            t_us: 0,
        }
    }

    /// Fly to `until_us`, a VPE every 40 ms from `send` (None: nothing sent then).
    fn fly(&mut self, until_us: u64, mut send: impl FnMut(u64) -> Option<ExtNavInput>) {
        while self.t_us < until_us {
            self.t_us += 40_000;
            if let Some(m) = send(self.t_us) {
                self.ekf.advance(m.arrival_us, &mut self.inputs);
                self.ekf.on_extnav(&m);
            }
            self.ekf.advance(self.t_us + 10_000, &mut self.inputs);
        }
    }

    /// The reported estimate's horizontal error now.
    fn error_m(&mut self) -> f64 {
        let (p, _) = self.ekf.output(self.t_us, &mut self.inputs);
        (p - truth(self.t_us)).xy().norm()
    }
}

/// GPS lost at 10 s, switched to ExtNav at 10.5 s, good samples until 14 s.
fn on_extnav(p: Ekf3Params) -> Flight {
    let mut f = Flight::new(p, 10_000_000);
    f.fly(10_500_000, |_| None);
    f.ekf.set_source_set(2);
    f.fly(14_000_000, |t| Some(vpe(t, truth(t), 0)));
    assert!(f.error_m() < 0.2, "{}", f.error_m());
    f
}

#[test]
fn a_sample_far_from_the_prediction_is_rejected_and_passes_a_wider_gate() {
    let jump = Vector3::new(2.5, 0.0, 0.0);
    let mut f = on_extnav(params());
    let rejected = f.ekf.log().extnav_rejected_us.len();
    // One sample off, then nothing while the horizon (216 ms behind) reaches it.
    f.fly(14_040_000, |t| Some(vpe(t, truth(t) + jump, 0)));
    f.fly(14_400_000, |_| None);
    assert_eq!(f.ekf.log().extnav_rejected_us.len(), rejected + 1);
    assert!(
        f.error_m() < 0.05,
        "a rejected sample does not move the estimate"
    );
    // The same sample through EK3_POS_I_GATE = 1000 (10 σ) is fused and pulls the estimate.
    let mut wide = on_extnav(Ekf3Params {
        ek3_pos_i_gate: 1000.0,
        ..params()
    });
    let rejected = wide.ekf.log().extnav_rejected_us.len();
    wide.fly(14_040_000, |t| Some(vpe(t, truth(t) + jump, 0)));
    wide.fly(14_400_000, |_| None);
    assert_eq!(wide.ekf.log().extnav_rejected_us.len(), rejected);
    assert!(wide.error_m() > 0.1, "{}", wide.error_m());
}

#[test]
fn a_reset_counter_step_resets_the_position_without_the_gate() {
    // A bird 8 m away, sent with a reset: the EKF jumps there.
    let bird = Vector3::new(8.0, 0.0, 0.0);
    let mut f = on_extnav(params());
    let resets = f.ekf.log().resets.len();
    f.fly(14_400_000, |t| Some(vpe(t, truth(t) + bird, 1)));
    f.fly(14_800_000, |_| None);
    let r = f.ekf.log().resets[resets..].to_vec();
    assert_eq!(r.len(), 1, "{r:?}");
    assert_eq!(r[0].cause, ResetCause::ResetCounter);
    assert!((r[0].moved_m - 8.0).abs() < 0.2, "{r:?}");
    assert!((f.error_m() - 8.0).abs() < 0.3, "{}", f.error_m());
    // The same jump without the counter step is gated out: the EKF stays on the drone.
    let mut g = on_extnav(params());
    let resets = g.ekf.log().resets.len();
    g.fly(14_400_000, |t| Some(vpe(t, truth(t) + bird, 0)));
    g.fly(14_800_000, |_| None);
    assert_eq!(g.ekf.log().resets.len(), resets);
    assert!(g.ekf.log().extnav_rejected_us.len() >= 9);
    assert!(g.error_m() < 0.2, "{}", g.error_m());
}

#[test]
fn a_first_nonzero_counter_counts_as_a_reset() {
    let mut f = Flight::new(params(), 10_000_000);
    f.fly(10_500_000, |_| None);
    f.ekf.set_source_set(2);
    f.fly(11_000_000, |t| Some(vpe(t, truth(t), 7)));
    let causes: Vec<ResetCause> = f.ekf.log().resets.iter().map(|r| r.cause).collect();
    // The switch's reset takes the first sample; its counter flag is spent by the same reset.
    assert_eq!(causes, vec![ResetCause::SourceToExtNav]);
    f.fly(12_000_000, |t| {
        Some(vpe(t, truth(t) + Vector3::new(4.0, 0.0, 0.0), 8))
    });
    let last = *f.ekf.log().resets.last().unwrap();
    assert_eq!(last.cause, ResetCause::ResetCounter);
}

#[test]
fn a_source_switch_resets_to_the_first_extnav_sample_and_back_to_gps() {
    // The first ExtNav sample after the switch (3.2 m off the estimate, like a camera's bias) is
    // taken as is, without the gate.
    let mut f = Flight::new(params(), 10_000_000);
    f.fly(10_500_000, |_| None);
    f.ekf.set_source_set(2);
    let offset = Vector3::new(3.0, -1.0, 0.0);
    let mut first = None;
    f.fly(12_000_000, |t| {
        first.get_or_insert(t);
        Some(vpe(t, truth(t) + offset, 0))
    });
    let r = f.ekf.log().resets.clone();
    assert_eq!(r.len(), 1, "{r:?}");
    assert_eq!(r[0].cause, ResetCause::SourceToExtNav);
    // At the first sample's time at the horizon (received 4 ms after capture, minus
    // VISO_DELAY_MS 10 ms and half a step, on the 12 ms grid).
    let first = first.unwrap();
    assert!(
        r[0].t_us >= first - 12_000 && r[0].t_us <= first + 12_000,
        "{r:?} {first}"
    );
    assert!((r[0].moved_m - offset.xy().norm()).abs() < 0.1, "{r:?}");
    assert!((f.error_m() - offset.xy().norm()).abs() < 0.1);
    // Back to set 1 with GPS good again: reset to GPS at its next report.
    f.inputs = Line {
        gps_lost_us: u64::MAX,
        degraded_fix: false,
    };
    f.ekf.set_source_set(1);
    f.fly(13_000_000, |_| None);
    let last = *f.ekf.log().resets.last().unwrap();
    assert_eq!(last.cause, ResetCause::SourceToGps);
    assert!(f.error_m() < 0.1, "{}", f.error_m());
}

fn silence(gap_us: u64) -> Flight {
    let mut f = on_extnav(params());
    f.fly(14_000_000 + gap_us, |_| None);
    f.fly(14_000_000 + gap_us + 2_000_000, |t| {
        Some(vpe(t, truth(t), 0))
    });
    f
}

#[test]
fn extnav_silence_of_7_s_times_out_and_raises_the_failsafe_6_s_does_not() {
    let short = silence(6_000_000);
    assert!(short.ekf.log().pos_timeouts_us.is_empty());
    assert!(short.ekf.log().failsafes_us.is_empty());
    let long = silence(8_500_000);
    let log = long.ekf.log();
    assert_eq!(log.pos_timeouts_us.len(), 1, "{log:?}");
    let timeout = log.pos_timeouts_us[0];
    // 7 s after the last fused sample (the horizon lags 216 ms).
    assert!(
        (timeout as f64 * 1e-6 - (14.0 + 7.0)).abs() < 0.3,
        "{timeout}"
    );
    assert_eq!(log.failsafes_us.len(), 1);
    let after = (log.failsafes_us[0] - timeout) as f64 * 1e-6;
    assert!((0.8..=1.2).contains(&after), "{after}");
    // The next sample is accepted with a reset, and the failsafe clears.
    assert_eq!(log.resets.last().unwrap().cause, ResetCause::Timeout);
    assert!(!long.ekf.status().failsafe);
    assert!(long.ekf.status().horiz_pos_abs);
}

fn yaw_run(yaw_source: u8, attitude: [f32; 3]) -> Ekf3Log {
    let mut f = Flight::new(
        Ekf3Params {
            ek3_src2_yaw: yaw_source,
            ..params()
        },
        10_000_000,
    );
    f.fly(10_500_000, |_| None);
    f.ekf.set_source_set(2);
    f.fly(12_000_000, |t| {
        Some(ExtNavInput {
            attitude_rad: attitude,
            yaw_error_rad: 0.4,
            ..vpe(t, truth(t), 0)
        })
    });
    f.ekf.log().clone()
}

#[test]
fn yaw_is_fused_only_from_an_extnav_yaw_source_and_a_finite_attitude() {
    let finite = [0.01, -0.02, 1.2];
    let fused = yaw_run(source::EXTNAV, finite);
    assert!(fused.yaw_fused > 30, "{}", fused.yaw_fused);
    assert!((fused.yaw_fused_max_error_rad - 0.4).abs() < 1e-9);
    // Compass yaw: stored, never fused.
    let compass = yaw_run(1, finite);
    assert!(compass.yaw_stored > 30);
    assert_eq!(compass.yaw_fused, 0);
    // NaN attitude (the bridge's "unknown"): not even stored, whatever the yaw source.
    let nan = yaw_run(source::EXTNAV, [f32::NAN; 3]);
    assert_eq!((nan.yaw_stored, nan.yaw_fused), (0, 0));
    assert_eq!(nan.internal_errors, 0);
    // A yaw alone NaN is enough (from_euler gives a NaN quaternion).
    let one = yaw_run(source::EXTNAV, [0.0, 0.0, f32::NAN]);
    assert_eq!(one.yaw_fused, 0);
}

#[test]
fn covariance_sets_one_horizontal_noise_and_nan_position_drops_the_sample() {
    let mut f = on_extnav(params());
    let before = f.ekf.log().extnav_received;
    let mut m = vpe(14_040_000, Vector3::new(f64::NAN, 0.0, 0.0), 0);
    f.ekf.on_extnav(&m);
    assert_eq!(f.ekf.log().extnav_dropped_nan, 1);
    assert_eq!(f.ekf.log().extnav_received, before + 1);
    // A NaN range variance with a finite covariance[0]: constrain_float's midpoint and an
    // internal error (AP_Math.cpp:297-306).
    m.position = truth(14_080_000);
    m.arrival_us = 14_084_000;
    m.usec += 40_000;
    m.covariance[11] = f32::NAN;
    f.ekf.on_extnav(&m);
    assert_eq!(f.ekf.log().internal_errors, 1);
    // Two samples 10 ms apart: the second is dropped (extNavIntervalMin_ms = 20).
    let a = vpe(14_200_000, truth(14_200_000), 0);
    let b = vpe(14_210_000, truth(14_210_000), 0);
    f.ekf.on_extnav(&a);
    f.ekf.on_extnav(&b);
    assert_eq!(f.ekf.log().extnav_dropped_fast, 1);
}

#[test]
fn the_glitch_flag_shows_only_while_gps_is_the_position_source_and_freezes_without_a_fix() {
    // A degraded 3D fix (speed accuracy 5 m/s): glitching while on GPS.
    let mut f = Flight::new(params(), 10_000_000);
    f.inputs.degraded_fix = true;
    f.fly(13_000_000, |_| None);
    assert!(f.ekf.status().gps_glitching);
    // Switched to ExtNav: the flag clears at once, whatever GPS does.
    f.ekf.set_source_set(2);
    f.fly(13_040_000, |t| Some(vpe(t, truth(t), 0)));
    assert!(!f.ekf.status().gps_glitching);
    // Back on GPS with the same receiver: it returns.
    f.ekf.set_source_set(1);
    f.fly(13_500_000, |_| None);
    assert!(f.ekf.status().gps_glitching);
    // A lost fix (no 3D fix) never raises it: the checks are not run.
    let mut lost = Flight::new(params(), 10_000_000);
    lost.fly(20_000_000, |_| None);
    assert!(!lost.ekf.status().gps_glitching);
    assert!(
        !lost.ekf.status().horiz_pos_abs,
        "7 s without a position: timed out"
    );
}

#[test]
fn fuse_all_velocities_is_read_as_the_source_library_does() {
    let p = Ekf3Params {
        ek3_src_options: 1,
        ..params()
    };
    assert!(p.use_vel_xy_source(source::GPS, 2));
    assert!(!params().use_vel_xy_source(source::GPS, 2));
    assert!(params().use_vel_xy_source(source::GPS, 1));
}

#[test]
fn the_horizon_lags_by_the_largest_delay_and_samples_wait_for_it() {
    assert_eq!(params().lag_us(), 216_000);
    let p = Ekf3Params {
        viso_delay_ms: 400.0,
        gps_lag_ms: 100.0,
        ..params()
    };
    assert_eq!(p.lag_us(), 240_000, "VISO_DELAY_MS is clipped at 250 ms");
}
