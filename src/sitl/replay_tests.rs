use super::*;
use crate::clock::{Clock, ManualClock};
use crate::link::apm::{EkfStatusFlags, GpsFixType, MavCmd, MavResult};
use crate::link::signing::{Signer, SigningKey};
use crate::sitl::autopilot::SimAutopilot;
use crate::sitl::scenario::Scenario;
use crate::sitl::vehicle::run_offline;
use crate::telemetry::{FlushPolicy, TlogWriter};

const T0: u64 = 1_700_000_000_000_000;

/// A tlog of the short scenario's telemetry, as the simulated autopilot streams it.
fn sim_log() -> Vec<u8> {
    let mut ap = SimAutopilot::from_scenario(&Scenario::embedded("short").unwrap()).unwrap();
    let frames = run_offline(&mut ap, 10_000_000);
    let mut w = TlogWriter::new(Vec::new(), "mem", FlushPolicy::EveryRecord);
    for f in &frames {
        w.write_frame(T0 + f.due_us, f.frame.as_bytes()).unwrap();
    }
    w.into_inner().unwrap()
}

fn hb(mavtype: MavType, autopilot: MavAutopilot) -> MavMessage {
    MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
        mavtype,
        autopilot,
        base_mode: apm::MavModeFlag::empty(),
        ..Default::default()
    })
}

fn header(sys: u8, comp: u8, seq: u8) -> MavHeader {
    MavHeader {
        system_id: sys as u32,
        component_id: comp,
        sequence: seq,
    }
}

fn gps(fix: GpsFixType, lat: i32) -> MavMessage {
    MavMessage::GPS_RAW_INT(apm::GPS_RAW_INT_DATA {
        time_usec: lat as u64,
        lat,
        lon: 85_000_000,
        alt: 500_000,
        fix_type: fix,
        satellites_visible: 22,
        eph: 70,
        h_acc: 14,
        ..Default::default()
    })
}

fn gpi(t_ms: u32, lat: i32) -> MavMessage {
    MavMessage::GLOBAL_POSITION_INT(apm::GLOBAL_POSITION_INT_DATA {
        time_boot_ms: t_ms,
        lat,
        lon: 85_000_000,
        alt: 500_000,
        ..Default::default()
    })
}

fn replay(data: &[u8], opts: ReplayOptions) -> TlogReplay {
    TlogReplay::from_bytes(data, "test.tlog", opts).unwrap()
}

fn drain(r: &mut TlogReplay) -> Vec<Outgoing> {
    let mut out = Vec::new();
    r.poll(u64::MAX, &mut out);
    out
}

#[test]
fn replays_every_frame_of_the_autopilot_byte_for_byte_at_its_pace() {
    let data = sim_log();
    let records: Vec<_> = TlogSlice::new(&data).collect();
    let mut r = replay(&data, ReplayOptions::default());
    assert_eq!(r.identity(), (1, 1));
    assert_eq!(r.first_unix_us(), T0);
    let out = drain(&mut r);
    assert_eq!(out.len(), records.len());
    for (o, rec) in out.iter().zip(&records) {
        assert_eq!(o.frame.as_bytes(), &data[rec.frame_range()]);
        assert_eq!(o.due_us, rec.t_us - T0);
        assert_eq!(o.message, rec.message);
    }
    assert!(r.next_due_us().is_none());
    assert_eq!(r.stats().emitted, records.len() as u64);
    assert_eq!(r.stats().rewritten, 0);
}

#[test]
fn pacing_follows_an_injected_clock_at_any_speed() {
    let data = sim_log();
    let log_times: Vec<u64> = TlogSlice::new(&data).map(|r| r.t_us - T0).collect();
    for speed in [0.5, 1.0, 4.0] {
        let mut r = replay(
            &data,
            ReplayOptions {
                speed,
                ..Default::default()
            },
        );
        let clock = ManualClock::new(5_000_000, 0);
        let start = clock.monotonic_us();
        let mut emitted = 0usize;
        // 40 ms steps of the clock: each step emits exactly the records whose log time,
        // divided by the speed, has come.
        for _ in 0..200 {
            clock.advance_us(40_000);
            let now = clock.monotonic_us() - start;
            let mut out = Vec::new();
            r.poll(now, &mut out);
            emitted += out.len();
            let want = log_times
                .iter()
                .filter(|&&t| (t as f64 / speed).round() as u64 <= now)
                .count();
            assert_eq!(emitted, want, "speed {speed} at {now} µs");
            assert!(out.iter().all(|o| o.due_us <= now));
        }
        assert_eq!(r.log_us_of(1_000_000), (1_000_000.0 * speed) as u64);
    }
}

#[test]
fn outage_windows_rewrite_gnss_with_valid_checksums() {
    let data = sim_log();
    let opts = ReplayOptions {
        outages: vec![GnssOutage::parse_window("3:6").unwrap()],
        ..Default::default()
    };
    let records: Vec<_> = TlogSlice::new(&data).collect();
    let mut r = replay(&data, opts);
    let out = drain(&mut r);
    assert_eq!(out.len(), records.len());
    let mut scanner = FrameScanner::new();
    let mut rewritten = 0;
    let mut held = None;
    for (o, rec) in out.iter().zip(&records) {
        scanner.push(o.frame.as_bytes());
        let back = scanner.next_frame().expect("a valid frame");
        assert_eq!(
            back.decode().unwrap(),
            o.message,
            "decodes to what we meant"
        );
        assert_eq!(back.header(), rec.header, "same ids and sequence");
        let inside = (3_000_000..6_000_000).contains(&(rec.t_us - T0));
        match (&o.message, inside) {
            (MavMessage::GPS_RAW_INT(g), true) => {
                rewritten += 1;
                assert_eq!(g.fix_type, GpsFixType::GPS_FIX_TYPE_NO_FIX);
                assert_eq!(g.satellites_visible, 4);
                assert_eq!(g.eph, 9999);
                assert!(g.h_acc >= 20_000);
                // Held at the last good fix before the window.
                assert_eq!(Some((g.lat, g.lon, g.time_usec)), held);
            }
            (MavMessage::GPS_RAW_INT(g), false) => {
                assert_eq!(g.fix_type, GpsFixType::GPS_FIX_TYPE_RTK_FIXED);
                if rec.t_us - T0 < 3_000_000 {
                    held = Some((g.lat, g.lon, g.time_usec));
                }
            }
            (MavMessage::EKF_STATUS_REPORT(e), inside) => {
                assert_eq!(e.flags.contains(EkfStatusFlags::EKF_GPS_GLITCHING), inside);
                if inside {
                    rewritten += 1;
                }
            }
            _ => assert_eq!(o.frame.as_bytes(), &data[rec.frame_range()]),
        }
    }
    assert_eq!(scanner.counters().crc_errors, 0);
    assert_eq!(r.stats().rewritten, rewritten);
    assert!(rewritten >= 15 + 6, "{rewritten}");
    // The truth is untouched and marked.
    let truth = r.gnss_truth().points();
    assert!(truth.iter().any(|g| g.in_outage) && truth.iter().any(|g| !g.in_outage));
    assert!(truth
        .iter()
        .all(|g| g.recorded_fix == 6 || g.recorded_fix == 255));
}

#[test]
fn v1_and_signed_frames_are_rewritten_in_kind() {
    let key = SigningKey::new([7; 32]);
    let mut signer = Signer::new(key, 1, false);
    let mut w = TlogWriter::new(Vec::new(), "mem", FlushPolicy::EveryRecord);
    let ap = hb(
        MavType::MAV_TYPE_QUADROTOR,
        MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
    );
    w.write_message(T0, header(1, 1, 0), MavlinkVersion::V1, &ap)
        .unwrap();
    w.write_message(
        T0 + 100_000,
        header(1, 1, 1),
        MavlinkVersion::V1,
        &gps(GpsFixType::GPS_FIX_TYPE_RTK_FIXED, 1),
    )
    .unwrap();
    let mut raw =
        FrameEncoder::new().encode(1, 1, &gps(GpsFixType::GPS_FIX_TYPE_RTK_FIXED, 2), true);
    signer.sign(&mut raw, T0);
    w.write_frame(T0 + 1_500_000, raw.raw_bytes()).unwrap();
    w.write_message(
        T0 + 1_600_000,
        header(1, 1, 3),
        MavlinkVersion::V1,
        &gps(GpsFixType::GPS_FIX_TYPE_RTK_FIXED, 3),
    )
    .unwrap();
    let data = w.into_inner().unwrap();
    let mut r = replay(
        &data,
        ReplayOptions {
            outages: vec![GnssOutage::parse_window("1:2").unwrap()],
            ..Default::default()
        },
    );
    let out = drain(&mut r);
    assert_eq!(out.len(), 4);
    assert_eq!(out[1].frame.version(), MavlinkVersion::V1);
    let signed_out = &out[2].frame;
    assert_eq!(signed_out.version(), MavlinkVersion::V2);
    assert!(!signed_out.is_signed());
    assert_eq!(out[3].frame.version(), MavlinkVersion::V1);
    assert_eq!(out[3].frame.header().sequence, 3);
    match &out[3].message {
        MavMessage::GPS_RAW_INT(g) => {
            assert_eq!(g.fix_type, GpsFixType::GPS_FIX_TYPE_NO_FIX);
            assert_eq!(g.lat, 1, "held at the last good fix");
        }
        other => panic!("{other:?}"),
    }
    let s = r.stats();
    assert_eq!((s.rewritten, s.signatures_dropped), (2, 1));
}

#[test]
fn picks_the_autopilot_among_other_systems() {
    let mut w = TlogWriter::new(Vec::new(), "mem", FlushPolicy::EveryRecord);
    let gcs = hb(MavType::MAV_TYPE_GCS, MavAutopilot::MAV_AUTOPILOT_INVALID);
    let ap = hb(
        MavType::MAV_TYPE_QUADROTOR,
        MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
    );
    w.write_message(T0, header(255, 190, 0), MavlinkVersion::V2, &gcs)
        .unwrap();
    w.write_message(T0 + 10, header(3, 1, 0), MavlinkVersion::V2, &ap)
        .unwrap();
    w.write_message(T0 + 20, header(3, 154, 0), MavlinkVersion::V2, &gpi(1, 10))
        .unwrap();
    w.write_message(T0 + 30, header(255, 190, 1), MavlinkVersion::V2, &gcs)
        .unwrap();
    let data = w.into_inner().unwrap();
    let mut r = replay(&data, ReplayOptions::default());
    assert_eq!(r.identity(), (3, 1));
    let out = drain(&mut r);
    assert_eq!(out.len(), 2, "both components of system 3");
    assert_eq!(out[1].frame.header().component_id, 154);
    assert_eq!(r.stats().other_systems, 2);
    assert_eq!(r.first_unix_us(), T0 + 10);

    let only_gcs = {
        let mut w = TlogWriter::new(Vec::new(), "mem", FlushPolicy::EveryRecord);
        w.write_message(T0, header(255, 190, 0), MavlinkVersion::V2, &gcs)
            .unwrap();
        w.into_inner().unwrap()
    };
    let e = TlogReplay::from_bytes(&only_gcs, "gcs.tlog", ReplayOptions::default()).unwrap_err();
    assert!(e.to_string().starts_with("gcs.tlog"), "{e}");
    assert!(e.to_string().contains("no autopilot HEARTBEAT"), "{e}");
    assert_eq!(e.exit_code(), 2);
    let e = TlogReplay::from_bytes(&[1, 2, 3], "junk.tlog", ReplayOptions::default()).unwrap_err();
    assert!(e.to_string().contains("junk.tlog") && e.to_string().contains("no valid MAVLink"));
    let e = TlogReplay::from_bytes(
        &data,
        "x",
        ReplayOptions {
            speed: 0.0,
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("speed"), "{e}");
}

#[test]
fn timestamps_stepping_back_do_not_reorder() {
    let mut w = TlogWriter::new(Vec::new(), "mem", FlushPolicy::EveryRecord);
    let ap = hb(
        MavType::MAV_TYPE_QUADROTOR,
        MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
    );
    for (i, dt) in [0u64, 100_000, 50_000, 300_000].iter().enumerate() {
        w.write_message(T0 + dt, header(1, 1, i as u8), MavlinkVersion::V2, &ap)
            .unwrap();
    }
    let data = w.into_inner().unwrap();
    let out = drain(&mut replay(&data, ReplayOptions::default()));
    let due: Vec<u64> = out.iter().map(|o| o.due_us).collect();
    assert_eq!(due, vec![0, 100_000, 100_000, 300_000]);
    let seq: Vec<u8> = out.iter().map(|o| o.frame.header().sequence).collect();
    assert_eq!(seq, vec![0, 1, 2, 3]);
}

#[test]
fn truth_comes_from_global_position_int_and_interpolates() {
    let mut w = TlogWriter::new(Vec::new(), "mem", FlushPolicy::EveryRecord);
    let ap = hb(
        MavType::MAV_TYPE_QUADROTOR,
        MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
    );
    w.write_message(T0, header(1, 1, 0), MavlinkVersion::V2, &ap)
        .unwrap();
    w.write_message(
        T0 + 100_000,
        header(1, 1, 1),
        MavlinkVersion::V2,
        &gpi(100, 473_000_000),
    )
    .unwrap();
    w.write_message(
        T0 + 200_000,
        header(1, 1, 2),
        MavlinkVersion::V2,
        &gpi(200, 473_000_100),
    )
    .unwrap();
    w.write_message(
        T0 + 5_000_000,
        header(1, 1, 3),
        MavlinkVersion::V2,
        &gpi(5000, 473_000_200),
    )
    .unwrap();
    let data = w.into_inner().unwrap();
    let r = replay(
        &data,
        ReplayOptions {
            speed: 2.0,
            ..Default::default()
        },
    );
    let t = r.gnss_truth().points();
    assert_eq!(t.len(), 3);
    assert_eq!(
        (t[0].log_us, t[0].due_us, t[0].unix_us),
        (100_000, 50_000, T0 + 100_000)
    );
    let mid = r.gnss_truth().at(150_000, 1_000_000).unwrap();
    assert!((mid.lat_deg - 47.300005).abs() < 1e-9, "{mid:?}");
    assert!(
        r.gnss_truth().at(1_000_000, 1_000_000).is_none(),
        "gap too long"
    );
    assert!(
        r.gnss_truth().at(50_000, 1_000_000).is_none(),
        "before the first"
    );
    assert!(r.gnss_truth().at(5_000_000, 1_000_000).is_some());
}

fn bridge_send(r: &mut TlogReplay, t_us: u64, msg: MavMessage) -> Vec<Outgoing> {
    let raw = FrameEncoder::new().encode(1, 197, &msg, false);
    let mut out = Vec::new();
    r.receive(t_us, &RawFrame::from_v2_raw(&raw), &msg, &mut out);
    out
}

fn cmd(command: MavCmd, p1: f32) -> MavMessage {
    MavMessage::COMMAND_LONG(apm::COMMAND_LONG_DATA {
        param1: p1,
        command,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    })
}

#[test]
#[allow(deprecated)]
fn answers_commands_and_records_the_bridge() {
    let data = sim_log();
    let mut r = replay(
        &data,
        ReplayOptions {
            speed: 2.0,
            outages: vec![GnssOutage::parse_window("4:8").unwrap()],
            ..Default::default()
        },
    );
    // The log's origin (the simulated autopilot sent one at t = 0).
    let out = bridge_send(&mut r, 100_000, cmd(MavCmd::MAV_CMD_REQUEST_MESSAGE, 49.0));
    let replies: Vec<&MavMessage> = out
        .iter()
        .filter(|o| o.due_us == 100_000)
        .map(|o| &o.message)
        .collect();
    assert!(
        matches!(replies[replies.len() - 2], MavMessage::COMMAND_ACK(a) if a.result == MavResult::MAV_RESULT_ACCEPTED)
    );
    assert!(matches!(
        replies[replies.len() - 1],
        MavMessage::GPS_GLOBAL_ORIGIN(_)
    ));
    assert!(r.origin().is_some());
    // Re-sent latest frame of a message on request; unknown ones fail.
    let out = bridge_send(
        &mut r,
        1_000_000,
        cmd(MavCmd::MAV_CMD_REQUEST_MESSAGE, 30.0),
    );
    assert!(matches!(
        out.last().unwrap().message,
        MavMessage::ATTITUDE(_)
    ));
    let out = bridge_send(
        &mut r,
        1_000_000,
        cmd(MavCmd::MAV_CMD_REQUEST_MESSAGE, 245.0),
    );
    assert!(
        matches!(&out[0].message, MavMessage::COMMAND_ACK(a) if a.result == MavResult::MAV_RESULT_FAILED)
    );
    // Source set.
    bridge_send(
        &mut r,
        2_500_000,
        cmd(MavCmd::MAV_CMD_SET_EKF_SOURCE_SET, 2.0),
    );
    assert_eq!(r.source_set(), 2);
    // Vision, judged in log time: vehicle 2.5 s = log 5 s, inside 4..8.
    let vpe = MavMessage::VISION_POSITION_ESTIMATE(apm::VISION_POSITION_ESTIMATE_DATA {
        usec: 42,
        x: 1.0,
        ..Default::default()
    });
    bridge_send(&mut r, 2_500_000, vpe.clone());
    bridge_send(&mut r, 1_500_000, vpe);
    let v = &r.record().vision;
    assert_eq!(v.len(), 2);
    assert!(v[0].in_outage && !v[1].in_outage);
    assert_eq!(v[0].source_set, 2);
    assert_eq!(r.record().heard.len(), 6);

    // A log without an origin takes one from SET_GPS_GLOBAL_ORIGIN.
    let mut w = TlogWriter::new(Vec::new(), "mem", FlushPolicy::EveryRecord);
    let ap = hb(
        MavType::MAV_TYPE_QUADROTOR,
        MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
    );
    w.write_message(T0, header(1, 1, 0), MavlinkVersion::V2, &ap)
        .unwrap();
    let data = w.into_inner().unwrap();
    let mut r = replay(&data, ReplayOptions::default());
    assert!(r.origin().is_none());
    let out = bridge_send(&mut r, 10, cmd(MavCmd::MAV_CMD_REQUEST_MESSAGE, 49.0));
    assert_eq!(out.len(), 2, "the heartbeat and the ACK, no origin");
    let set = MavMessage::SET_GPS_GLOBAL_ORIGIN(apm::SET_GPS_GLOBAL_ORIGIN_DATA {
        latitude: 10,
        longitude: 20,
        altitude: 30,
        target_system: 1,
        time_usec: 0,
    });
    let out = bridge_send(&mut r, 20, set);
    assert!(matches!(&out[0].message, MavMessage::GPS_GLOBAL_ORIGIN(o) if o.latitude == 10));
    assert_eq!(r.origin(), Some(Geodetic::from_mavlink(10, 20, 30)));
}
