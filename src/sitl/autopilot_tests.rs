use super::*;
use crate::link::apm::{EkfStatusFlags, GpsFixType, MavCmd, MavResult};
use crate::link::framing::FrameScanner;
use crate::sitl::ekf3_model::ResetCause;
use crate::sitl::gnss::OutageProfile;
use crate::sitl::trajectory::Phase;
use crate::sitl::vehicle::run_offline;
use mavlink::Message;

fn short() -> Scenario {
    Scenario::embedded("short").unwrap()
}

fn vehicle(edit: impl FnOnce(&mut Scenario)) -> SimAutopilot {
    let mut s = short();
    edit(&mut s);
    SimAutopilot::from_scenario(&s).expect("a valid scenario")
}

fn of(frames: &[Outgoing], id: u32) -> Vec<&Outgoing> {
    frames
        .iter()
        .filter(|o| o.message.message_id() == id)
        .collect()
}

fn bridge_frame(msg: &MavMessage) -> RawFrame {
    let raw = FrameEncoder::new().encode(1, 197, msg, false);
    RawFrame::from_v2_raw(&raw)
}

fn send(ap: &mut SimAutopilot, t_us: u64, msg: MavMessage) -> Vec<Outgoing> {
    let mut out = Vec::new();
    ap.receive(t_us, &bridge_frame(&msg), &msg, &mut out);
    out
}

fn command(cmd: MavCmd, p1: f32, p2: f32) -> MavMessage {
    MavMessage::COMMAND_LONG(apm::COMMAND_LONG_DATA {
        param1: p1,
        param2: p2,
        command: cmd,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    })
}

fn outage_window(ap: &SimAutopilot) -> (u64, u64) {
    let o = &ap.outages()[0];
    ((o.start_s * 1e6) as u64, (o.end_s * 1e6) as u64)
}

#[test]
fn streams_at_the_configured_rates_until_the_end() {
    let mut ap = vehicle(|_| {});
    let end = ap.end_us();
    let frames = run_offline(&mut ap, u64::MAX);
    let dur = end as f64 * 1e-6;
    for (id, hz) in [
        (HEARTBEAT, 1.0),
        (GPS_RAW_INT, 5.0),
        (GLOBAL_POSITION_INT, 10.0),
        (ATTITUDE, 20.0),
        (EKF_STATUS_REPORT, 2.0),
        (SYSTEM_TIME, 1.0),
    ] {
        let got = of(&frames, id);
        let want = (dur * hz).ceil() as usize;
        assert!(
            got.len() == want || got.len() + 1 == want,
            "id {id}: {} frames, want {want}",
            got.len()
        );
        // Exactly periodic in vehicle time.
        let period = (1e6 / hz) as u64;
        for w in got.windows(2) {
            assert_eq!(w[1].due_us - w[0].due_us, period, "id {id}");
        }
    }
    assert!(frames.iter().all(|f| f.due_us < end));
    assert!(frames.windows(2).all(|w| w[0].due_us <= w[1].due_us));
    assert!(ap.next_due_us().is_none());
    // Every frame is a valid MAVLink 2 frame from (1, 1) with running sequence numbers.
    let mut scanner = FrameScanner::new();
    for (i, f) in frames.iter().enumerate() {
        scanner.push(f.frame.as_bytes());
        let back = scanner.next_frame().expect("frame scans");
        assert_eq!(back.decode().unwrap(), f.message);
        assert_eq!(back.header().system_id, 1);
        assert_eq!(back.header().component_id, 1);
        assert_eq!(back.header().sequence, i as u8);
    }
    assert_eq!(scanner.counters().crc_errors, 0);
}

#[test]
fn telemetry_matches_the_truth() {
    let mut ap = vehicle(|_| {});
    let frames = run_offline(&mut ap, u64::MAX);
    let site = LocalNed::new(short().site_origin());
    let (o_start, o_end) = outage_window(&ap);
    for f in &frames {
        let t_s = f.due_us as f64 * 1e-6;
        let truth = ap.truth(t_s);
        let in_outage = f.due_us >= o_start && f.due_us < o_end;
        match &f.message {
            MavMessage::HEARTBEAT(h) => {
                assert_eq!(h.mavtype, apm::MavType::MAV_TYPE_QUADROTOR);
                assert_eq!(h.autopilot, apm::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
                let armed = h
                    .base_mode
                    .contains(apm::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                assert_eq!(armed, t_s < ap.truth.duration_s(), "at {t_s}");
                let want = if truth.phase == Phase::Approach { 9 } else { 3 };
                assert_eq!(h.custom_mode, want, "at {t_s}");
            }
            MavMessage::GPS_RAW_INT(g) => {
                if in_outage {
                    assert_eq!(g.fix_type, GpsFixType::GPS_FIX_TYPE_NO_FIX);
                    assert_eq!(g.satellites_visible, 4);
                    assert!(g.h_acc >= 20_000);
                } else {
                    assert_eq!(g.fix_type, GpsFixType::GPS_FIX_TYPE_RTK_FIXED);
                    assert!((22..=26).contains(&g.satellites_visible));
                    assert_eq!((g.eph, g.epv, g.h_acc, g.v_acc), (70, 110, 14, 22));
                    let p = site.ned(&Geodetic::from_mavlink(g.lat, g.lon, g.alt));
                    let err = p - truth.position_ned_m;
                    assert!(err.xy().norm() < 0.05 && err.z.abs() < 0.06, "{err:?}");
                    assert_eq!(g.alt_ellipsoid - g.alt, 47_400);
                    assert_eq!(
                        g.time_usec,
                        f.due_us + 40_000_000,
                        "time since boot, booted 40 s before"
                    );
                }
            }
            MavMessage::GLOBAL_POSITION_INT(g) => {
                let p = site.ned(&Geodetic::from_mavlink(g.lat, g.lon, g.alt));
                let err = p - truth.position_ned_m;
                // EKF noise with GNSS; in the outage (nobody sends estimates) the EKF model
                // dead-reckons on its IMU: the bias (σ 0.05 m/s²) it could not learn and the
                // velocity error it had, growing with the square of the time.
                let since = (f.due_us as f64 - o_start as f64) * 1e-6;
                let allowed = if in_outage {
                    0.2 + 0.2 * since + 0.1 * since * since
                } else {
                    0.12
                };
                assert!(err.norm() < allowed, "{err:?} at {t_s}");
                assert_eq!(g.time_boot_ms as u64, (f.due_us + 40_000_000) / 1000);
                let v = truth.velocity_ned_mps;
                let vtol = if in_outage { 0.2 + 0.2 * since } else { 0.006 };
                assert!((g.vx as f64 / 100.0 - v.x).abs() <= vtol, "{g:?} at {t_s}");
                assert!((g.vz as f64 / 100.0 - v.z).abs() <= vtol, "{g:?} at {t_s}");
                let height = -truth.position_ned_m.z - 0.2;
                assert!(
                    (g.relative_alt as f64 / 1000.0 - height).abs() < allowed,
                    "{g:?}"
                );
            }
            MavMessage::ATTITUDE(a) => {
                assert!((a.roll as f64 - truth.roll_rad).abs() < 0.01);
                assert!((a.pitch as f64 - truth.pitch_rad).abs() < 0.01);
                let dyaw = crate::sitl::trajectory::wrap_pi(a.yaw as f64 - truth.yaw_rad);
                assert!(dyaw.abs() < 0.01);
            }
            MavMessage::EKF_STATUS_REPORT(e) => {
                // The fix is lost, not glitching: EKF3's checks stop with the fix and the
                // flag stays as it was (AP_NavEKF3_Measurements.cpp:569-574).
                assert!(!e.flags.contains(EkfStatusFlags::EKF_GPS_GLITCHING));
                assert!(e.flags.contains(EkfStatusFlags::EKF_ATTITUDE));
                // 7 s without a position: posTimeout (the horizon lags 0.22 s).
                let since = (f.due_us as f64 - o_start as f64) * 1e-6;
                if !(6.9..7.5).contains(&since) {
                    assert_eq!(
                        e.flags.contains(EkfStatusFlags::EKF_POS_HORIZ_ABS),
                        !in_outage || since < 7.0,
                        "at {t_s}"
                    );
                }
            }
            MavMessage::SYSTEM_TIME(s) => {
                assert_eq!(s.time_unix_usec, 1_749_988_800_000_000 + f.due_us);
            }
            MavMessage::GPS_GLOBAL_ORIGIN(o) => {
                // Sent once, at the start, where the drone stands.
                assert_eq!(f.due_us, 0);
                let p = site.ned(&Geodetic::from_mavlink(o.latitude, o.longitude, o.altitude));
                assert!((p - ap.truth(0.0).position_ned_m).norm() < 0.01);
            }
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(of(&frames, 49).len(), 1);
    assert_eq!(ap.origin_log().len(), 1);
}

#[test]
fn gnss_outage_holds_the_last_fix_and_the_ekf_drifts() {
    let mut ap = vehicle(|_| {});
    let frames = run_offline(&mut ap, u64::MAX);
    let (o_start, o_end) = outage_window(&ap);
    let raws: Vec<&apm::GPS_RAW_INT_DATA> = of(&frames, GPS_RAW_INT)
        .into_iter()
        .filter(|f| f.due_us >= o_start && f.due_us < o_end)
        .map(|f| match &f.message {
            MavMessage::GPS_RAW_INT(g) => g,
            _ => unreachable!(),
        })
        .collect();
    assert!(raws.len() >= 5);
    // Frozen at the last good fix (position and its time), accuracy growing.
    assert!(raws
        .windows(2)
        .all(|w| w[0].lat == w[1].lat && w[0].time_usec == w[1].time_usec));
    assert!(raws.windows(2).all(|w| w[1].h_acc > w[0].h_acc));
    assert!(raws[0].time_usec < o_start + 40_000_000);
}

#[test]
fn silent_receivers_and_missing_receivers() {
    let (start, end) = (3.0, 6.0);
    let mut ap = vehicle(|s| {
        let o = &mut s.gnss_outages[0];
        (o.segment, o.start_offset_s, o.start_s, o.end_s) = (None, 0.0, Some(start), Some(end));
        o.silent = true;
    });
    let frames = run_offline(&mut ap, u64::MAX);
    let inside = |f: &&Outgoing| f.due_us >= 3_000_000 && f.due_us < 6_000_000;
    assert_eq!(
        of(&frames, GPS_RAW_INT).into_iter().filter(inside).count(),
        0
    );
    assert!(of(&frames, ATTITUDE).into_iter().filter(inside).count() >= 59);

    let mut ap = vehicle(|s| {
        let o = &mut s.gnss_outages[0];
        (o.segment, o.start_offset_s, o.start_s, o.end_s) = (None, 0.0, Some(start), Some(end));
        o.fix_type = 0;
    });
    let frames = run_offline(&mut ap, u64::MAX);
    let n = of(&frames, GPS_RAW_INT).into_iter().filter(inside).count();
    assert_eq!(n, 3, "fix 0: GPS_RAW_INT at 1 Hz");
}

#[test]
fn message_interval_and_request_message() {
    let mut ap = vehicle(|_| {});
    let mut frames = run_offline(&mut ap, 1_000_000);
    // ATTITUDE to 50 Hz, GPS_RAW_INT off.
    let t0 = 1_000_500;
    let replies = send(
        &mut ap,
        t0,
        command(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 20_000.0),
    );
    let ack = replies.last().unwrap();
    assert!(matches!(&ack.message, MavMessage::COMMAND_ACK(a)
        if a.result == MavResult::MAV_RESULT_ACCEPTED && a.target_component == 197));
    send(
        &mut ap,
        t0,
        command(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, 24.0, -1.0),
    );
    frames.clear();
    let mut out = Vec::new();
    ap.poll(3_000_500, &mut out);
    assert_eq!(of(&out, ATTITUDE).len(), 100);
    assert_eq!(of(&out, GPS_RAW_INT).len(), 0);
    assert_eq!(of(&out, HEARTBEAT).len(), 2);

    // Default again.
    send(
        &mut ap,
        3_000_500,
        command(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 0.0),
    );
    out.clear();
    ap.poll(4_000_500, &mut out);
    assert_eq!(of(&out, ATTITUDE).len(), 20);

    // The origin on request: ACK first, then GPS_GLOBAL_ORIGIN.
    let replies = send(
        &mut ap,
        4_000_600,
        command(MavCmd::MAV_CMD_REQUEST_MESSAGE, 49.0, 0.0),
    );
    assert_eq!(replies.len(), 2, "{replies:?}");
    assert!(matches!(replies[0].message, MavMessage::COMMAND_ACK(_)));
    assert!(matches!(
        replies[1].message,
        MavMessage::GPS_GLOBAL_ORIGIN(_)
    ));
    // Not ours: no answer at all.
    let mut other = command(MavCmd::MAV_CMD_REQUEST_MESSAGE, 49.0, 0.0);
    if let MavMessage::COMMAND_LONG(c) = &mut other {
        c.target_system = 9;
    }
    assert!(send(&mut ap, 4_000_700, other).is_empty());
    // Everything the bridge sent is recorded, answered or not.
    assert_eq!(ap.record().heard.len(), 5);
}

#[test]
fn source_sets_and_vision_are_recorded_with_context() {
    let mut ap = vehicle(|_| {});
    let (o_start, _) = outage_window(&ap);
    run_offline(&mut ap, o_start + 100_000);
    let r = send(
        &mut ap,
        o_start + 100_000,
        command(MavCmd::MAV_CMD_SET_EKF_SOURCE_SET, 2.0, 0.0),
    );
    assert!(matches!(&r[0].message, MavMessage::COMMAND_ACK(a)
        if a.command == MavCmd::MAV_CMD_SET_EKF_SOURCE_SET && a.result == MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(ap.source_set(), 2);
    let vpe = |usec: u64, x: f32| {
        MavMessage::VISION_POSITION_ESTIMATE(apm::VISION_POSITION_ESTIMATE_DATA {
            usec,
            x,
            y: -2.0,
            z: -3.0,
            covariance: {
                let mut c = [0.0; 21];
                c[0] = 0.25;
                c[6] = 0.25;
                c[11] = 1.0;
                c
            },
            reset_counter: 1,
            ..Default::default()
        })
    };
    send(&mut ap, o_start + 200_000, vpe(123, 4.0));
    send(&mut ap, 500_000, vpe(5, 1.0)); // late-arriving, before the outage
    let v = &ap.record().vision;
    assert_eq!(v.len(), 2);
    assert!(v[0].in_outage && !v[1].in_outage);
    assert_eq!(v[0].source_set, 2);
    assert_eq!(v[0].usec, 123);
    assert_eq!(v[0].sender, (1, 197));
    assert_eq!(v[0].position_ned_m, Vector3::new(4.0, -2.0, -3.0));
    assert_eq!(v[0].sigma_m(), [0.5, 0.5, 1.0]);
    assert_eq!(v[0].origin, ap.origin());
    assert_eq!(ap.source_set_log(), &[(0, 1), (o_start + 100_000, 2)]);
}

#[test]
#[allow(deprecated)]
fn external_origin_mode_waits_for_set_gps_global_origin() {
    let mut ap = vehicle(|s| s.autopilot.ekf_origin = OriginMode::External);
    let frames = run_offline(&mut ap, 2_000_000);
    assert!(of(&frames, 49).is_empty());
    assert!(ap.origin().is_none());
    // The EKF reports no absolute position meanwhile.
    let e = of(&frames, EKF_STATUS_REPORT)[0];
    assert!(matches!(&e.message, MavMessage::EKF_STATUS_REPORT(e)
        if e.flags.contains(EkfStatusFlags::EKF_CONST_POS_MODE)));
    let set = MavMessage::SET_GPS_GLOBAL_ORIGIN(apm::SET_GPS_GLOBAL_ORIGIN_DATA {
        latitude: 473_977_000,
        longitude: 85_455_000,
        altitude: 490_000,
        target_system: 1,
        time_usec: 0,
    });
    let replies = send(&mut ap, 2_000_100, set.clone());
    assert_eq!(replies.len(), 1);
    match &replies[0].message {
        MavMessage::GPS_GLOBAL_ORIGIN(o) => {
            assert_eq!(
                (o.latitude, o.longitude, o.altitude),
                (473_977_000, 85_455_000, 490_000)
            )
        }
        other => panic!("{other:?}"),
    }
    // A second origin is refused (EKF3 keeps the first) but still reported.
    let mut again = set;
    if let MavMessage::SET_GPS_GLOBAL_ORIGIN(o) = &mut again {
        o.latitude += 1000;
    }
    let replies = send(&mut ap, 2_000_200, again);
    assert!(
        matches!(&replies[0].message, MavMessage::GPS_GLOBAL_ORIGIN(o) if o.latitude == 473_977_000)
    );
    // Truth in the EKF frame of that origin, ArduPilot's convention.
    let o = ap.origin().unwrap();
    let p = ap.truth_in_ekf(1.0, o);
    let site = LocalNed::new(short().site_origin());
    let direct = EkfFrame::new(o, NedConvention::ArduPilot)
        .ned(&site.geodetic(&ap.truth(1.0).position_ned_m));
    assert!((p - direct).norm() < 1e-6);
}

#[test]
fn reboot_restarts_boot_time_forgets_requests_and_resends_the_origin() {
    let mut ap = vehicle(|s| {
        s.autopilot.reboot_at_s = Some(3.0);
        s.autopilot.reboot_silence_s = 1.5;
    });
    run_offline(&mut ap, 1_000_000);
    send(
        &mut ap,
        1_000_100,
        command(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 10_000.0),
    );
    send(
        &mut ap,
        1_000_200,
        command(MavCmd::MAV_CMD_SET_EKF_SOURCE_SET, 2.0, 0.0),
    );
    let frames = run_offline(&mut ap, 7_000_000);
    // Silent from 3.0 to 4.5 s.
    assert!(frames
        .iter()
        .all(|f| f.due_us < 3_000_000 || f.due_us >= 4_500_000));
    let after: Vec<&Outgoing> = frames.iter().filter(|f| f.due_us >= 4_500_000).collect();
    let first_att = after
        .iter()
        .find_map(|f| match &f.message {
            MavMessage::ATTITUDE(a) => Some(a.time_boot_ms),
            _ => None,
        })
        .unwrap();
    assert_eq!(first_att, 0, "time_boot_ms restarts at 0");
    // 100 Hz forgotten: back to 20 Hz.
    let att_after = after
        .iter()
        .filter(|f| f.message.message_id() == ATTITUDE)
        .count();
    assert_eq!(att_after, 51, "4.5 s to 7.0 s inclusive at 20 Hz");
    let origins: Vec<u64> = frames
        .iter()
        .filter(|f| f.message.message_id() == apm::GPS_GLOBAL_ORIGIN_DATA::ID)
        .map(|f| f.due_us)
        .collect();
    assert_eq!(origins, vec![4_500_000], "origin re-sent after boot");
    assert_eq!(ap.source_set(), 1);
    assert_eq!(ap.reboots(), &[3_000_000]);
    // Commands during the reboot go unheard.
    let mut ap2 = vehicle(|s| s.autopilot.reboot_at_s = Some(1.0));
    run_offline(&mut ap2, 1_000_000);
    let r = send(
        &mut ap2,
        1_500_000,
        command(MavCmd::MAV_CMD_REQUEST_MESSAGE, 49.0, 0.0),
    );
    assert!(r.is_empty());
    assert!(ap2.record().heard.is_empty());
}

#[test]
fn runs_are_reproducible_given_the_seed() {
    let bytes = |seed: u64| -> Vec<Vec<u8>> {
        let mut ap = vehicle(|s| s.seed = seed);
        run_offline(&mut ap, u64::MAX)
            .iter()
            .map(|f| f.frame.as_bytes().to_vec())
            .collect()
    };
    assert_eq!(bytes(3), bytes(3));
    assert_ne!(bytes(3), bytes(4));
    // Polling late yields the same frames as polling on time.
    let mut a = vehicle(|_| {});
    let mut b = vehicle(|_| {});
    let on_time = run_offline(&mut a, 5_000_000);
    let mut late = Vec::new();
    b.poll(2_345_678, &mut late);
    b.poll(5_000_000, &mut late);
    assert_eq!(on_time.len(), late.len());
    for (x, y) in on_time.iter().zip(&late) {
        assert_eq!(x.frame.as_bytes(), y.frame.as_bytes());
        assert_eq!(x.due_us, y.due_us);
    }
}

#[test]
fn degraded_3d_fix_keeps_reporting_wandering_positions() {
    let mut ap = vehicle(|s| {
        let o = &mut s.gnss_outages[0];
        o.fix_type = 3;
        o.satellites = 7;
        o.hdop = 3.5;
        o.h_acc_m = 8.0;
        o.h_acc_growth_mps = 0.0;
    });
    let (o_start, o_end) = outage_window(&ap);
    let frames = run_offline(&mut ap, u64::MAX);
    let site = LocalNed::new(short().site_origin());
    let errs: Vec<f64> = of(&frames, GPS_RAW_INT)
        .into_iter()
        .filter(|f| f.due_us >= o_start && f.due_us < o_end)
        .map(|f| match &f.message {
            MavMessage::GPS_RAW_INT(g) => {
                assert_eq!(g.fix_type, GpsFixType::GPS_FIX_TYPE_3D_FIX);
                assert_eq!(g.eph, 350);
                let p = site.ned(&Geodetic::from_mavlink(g.lat, g.lon, g.alt));
                (p - ap.truth(f.due_us as f64 * 1e-6).position_ned_m)
                    .xy()
                    .norm()
            }
            _ => unreachable!(),
        })
        .collect();
    let worst = errs.iter().cloned().fold(0.0, f64::max);
    assert!(worst > 0.3 && worst < 30.0, "{errs:?}");
    let _ = OutageProfile::default();
}

#[test]
fn what_the_bridge_asks_for_does_not_change_later_telemetry() {
    let mut quiet = vehicle(|_| {});
    let mut asked = vehicle(|_| {});
    let a = run_offline(&mut quiet, 8_000_000);
    let mut b = run_offline(&mut asked, 1_000_000);
    // Extra GPS and position messages on request, ATTITUDE at 100 Hz for a while.
    b.extend(send(
        &mut asked,
        1_000_100,
        command(MavCmd::MAV_CMD_REQUEST_MESSAGE, 24.0, 0.0),
    ));
    b.extend(send(
        &mut asked,
        1_000_200,
        command(MavCmd::MAV_CMD_REQUEST_MESSAGE, 33.0, 0.0),
    ));
    b.extend(send(
        &mut asked,
        1_000_300,
        command(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 10_000.0),
    ));
    b.extend(run_offline(&mut asked, 3_000_000));
    b.extend(send(
        &mut asked,
        3_000_000,
        command(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 0.0),
    ));
    b.extend(run_offline(&mut asked, 8_000_000));
    // Every message the quiet vehicle sent, the asked one sent identically at the same time.
    let key = |o: &Outgoing| (o.due_us, o.message.message_id());
    let bmap: std::collections::HashMap<(u64, u32), &MavMessage> =
        b.iter().map(|o| (key(o), &o.message)).collect();
    let mut compared = 0;
    for o in a.iter().filter(|o| o.due_us > 1_000_000) {
        if let Some(m) = bmap.get(&key(o)) {
            assert_eq!(*m, &o.message, "at {} µs", o.due_us);
            compared += 1;
        }
    }
    assert!(compared > 200, "{compared}");
}

/// A VPE of the true position at `t_us` (EKF frame) plus `jump`, NaN attitude.
fn vpe_at(ap: &SimAutopilot, t_us: u64, jump: Vector3<f64>, reset_counter: u8) -> MavMessage {
    let p = ap.truth_in_ekf(t_us as f64 * 1e-6, ap.origin().unwrap()) + jump;
    let mut covariance = [0.0f32; 21];
    (covariance[0], covariance[6], covariance[11]) = (0.09, 0.09, 0.25);
    MavMessage::VISION_POSITION_ESTIMATE(apm::VISION_POSITION_ESTIMATE_DATA {
        usec: 7_000_000_000 + t_us,
        x: p.x as f32,
        y: p.y as f32,
        z: p.z as f32,
        roll: f32::NAN,
        pitch: f32::NAN,
        yaw: f32::NAN,
        covariance,
        reset_counter,
    })
}

/// The short flight to `o_start + 0.3 s`, switched to source set 2 then, estimates of the
/// truth at 25 Hz for 3 s, then `jump` with `counter` for 0.4 s. The reported position's error
/// (GLOBAL_POSITION_INT) at the end.
fn fly_with_estimates(jump: Vector3<f64>, counter: u8) -> (SimAutopilot, Vector3<f64>) {
    let mut ap = vehicle(|_| {});
    let (o_start, _) = outage_window(&ap);
    let mut t = o_start + 300_000;
    run_offline(&mut ap, t);
    send(
        &mut ap,
        t,
        command(MavCmd::MAV_CMD_SET_EKF_SOURCE_SET, 2.0, 0.0),
    );
    let mut last_position = None;
    for k in 0..85 {
        t += 40_000;
        let mut out = run_offline(&mut ap, t);
        let (j, c) = if k < 75 {
            (Vector3::zeros(), 0)
        } else {
            (jump, counter)
        };
        let m = vpe_at(&ap, t - 4_000, j, c);
        out.extend(send(&mut ap, t, m));
        if k == 84 {
            // Nothing more sent while the fusion horizon (216 ms behind) catches up.
            out.extend(run_offline(&mut ap, t + 400_000));
        }
        for o in out {
            if let MavMessage::GLOBAL_POSITION_INT(g) = &o.message {
                last_position = Some((o.due_us, g.clone()));
            }
        }
    }
    let (at, g) = last_position.expect("GLOBAL_POSITION_INT streams at 10 Hz");
    let site = LocalNed::new(short().site_origin());
    let p = site.ned(&Geodetic::from_mavlink(g.lat, g.lon, g.alt));
    let err = p - ap.truth(at as f64 * 1e-6).position_ned_m;
    (ap, err)
}

#[test]
fn the_vehicle_reports_its_ekf_estimate_fused_from_the_bridges_estimates() {
    let (ap, err) = fly_with_estimates(Vector3::zeros(), 0);
    assert!(err.xy().norm() < 0.3, "{err:?}");
    let log = ap.ekf().log();
    assert!(log.extnav_fused >= 84, "{}", log.extnav_fused);
    assert!(log.extnav_rejected_us.is_empty());
    // The switch reset the position to the first sample; NaN attitude: no yaw stored.
    assert_eq!(log.resets.len(), 1);
    assert_eq!(log.resets[0].cause, ResetCause::SourceToExtNav);
    assert_eq!(log.yaw_stored, 0);
}

#[test]
fn a_bird_jump_sent_with_a_reset_moves_the_vehicle_and_without_it_is_gated_out() {
    let bird = Vector3::new(8.0, 3.0, 0.0);
    let (ap, err) = fly_with_estimates(bird, 1);
    assert!((err.xy() - bird.xy()).norm() < 0.5, "{err:?}");
    let causes: Vec<ResetCause> = ap.ekf().log().resets.iter().map(|r| r.cause).collect();
    assert_eq!(
        causes,
        vec![ResetCause::SourceToExtNav, ResetCause::ResetCounter]
    );
    // No counter step: every bird sample is rejected by EK3_POS_I_GATE and the vehicle stays
    // on the drone.
    let (ap, err) = fly_with_estimates(bird, 0);
    assert!(err.xy().norm() < 0.3, "{err:?}");
    assert_eq!(ap.ekf().log().extnav_rejected_us.len(), 10);
    assert_eq!(ap.ekf().log().resets.len(), 1);
}

fn glitch_flags(switch: bool) -> Vec<(u64, bool)> {
    // A degraded 3D fix (speed accuracy 5 m/s) instead of a lost one.
    let mut ap = vehicle(|s| s.gnss_outages[0].fix_type = 3);
    let (o_start, _) = outage_window(&ap);
    let mut frames = run_offline(&mut ap, o_start + 3_000_000);
    let mut t = o_start + 3_000_000;
    if switch {
        frames.extend(send(
            &mut ap,
            t,
            command(MavCmd::MAV_CMD_SET_EKF_SOURCE_SET, 2.0, 0.0),
        ));
    }
    for _ in 0..75 {
        t += 40_000;
        frames.extend(run_offline(&mut ap, t));
        if switch {
            let m = vpe_at(&ap, t - 4_000, Vector3::zeros(), 0);
            frames.extend(send(&mut ap, t, m));
        }
    }
    of(&frames, EKF_STATUS_REPORT)
        .into_iter()
        .filter(|o| o.due_us >= o_start)
        .map(|o| match &o.message {
            MavMessage::EKF_STATUS_REPORT(e) => (
                o.due_us - o_start,
                e.flags.contains(EkfStatusFlags::EKF_GPS_GLITCHING),
            ),
            _ => unreachable!(),
        })
        .collect()
}

#[test]
fn the_glitch_flag_clears_after_the_switch_to_extnav() {
    let with = glitch_flags(true);
    let without = glitch_flags(false);
    // Raised within the first 3 s of the bad fix, on GPS, in both.
    assert!(with.iter().any(|&(t, g)| t < 3_000_000 && g), "{with:?}");
    // After the switch (3 s): cleared in the next report; without it, still raised.
    assert!(
        with.iter()
            .filter(|(t, _)| *t >= 3_300_000)
            .all(|(_, g)| !g),
        "{with:?}"
    );
    assert!(
        without
            .iter()
            .filter(|(t, _)| *t >= 3_300_000)
            .all(|(_, g)| *g),
        "{without:?}"
    );
}
