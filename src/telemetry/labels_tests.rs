//! Label extraction on synthetic logs: fix drops, accuracy, vision periods, source switches,
//! gaps, timebase, origin.

use super::*;
use crate::geo::LocalNed;
use mavlink::dialects::ardupilotmega::{
    GpsFixType, MavParamType, COMMAND_ACK_DATA, COMMAND_LONG_DATA, GLOBAL_POSITION_INT_DATA,
    GPS_GLOBAL_ORIGIN_DATA, GPS_RAW_INT_DATA, PARAM_VALUE_DATA, VISION_POSITION_ESTIMATE_DATA,
};
use mavlink::{MavHeader, MavlinkVersion};

const T0: i64 = 1_700_000_000_000_000;
const LAT0: i32 = 473_977_419;
const LON0: i32 = 85_455_938;
const ALT0: i32 = 488_000;

fn rec(t_us: i64, system: u8, message: MavMessage) -> TlogRecord {
    TlogRecord {
        t_us: t_us as u64,
        offset: 0,
        len: 0,
        version: MavlinkVersion::V2,
        signed: false,
        header: MavHeader {
            system_id: system as u32,
            component_id: 1,
            sequence: 0,
        },
        message,
    }
}

/// Position `k` of a slow northward drift: 1e-7° of latitude (≈ 1.1 cm) per 100 ms.
fn gpi(k: i64) -> MavMessage {
    MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        time_boot_ms: (60_000 + k * 100) as u32,
        lat: LAT0 + k as i32,
        lon: LON0,
        alt: ALT0 + 10_000,
        ..Default::default()
    })
}

fn gps(fix: GpsFixType, h_acc: u32, v_acc: u32, k: i64) -> MavMessage {
    MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
        time_usec: 60_000_000 + k as u64 * 200_000,
        fix_type: fix,
        lat: LAT0 + 2 * k as i32,
        lon: LON0,
        alt: ALT0 + 10_000,
        h_acc,
        v_acc,
        ..Default::default()
    })
}

/// A 30 s flight: GLOBAL_POSITION_INT at 10 Hz, GPS_RAW_INT at 5 Hz (its fix from `fix_at`,
/// accuracies from `acc_at`, by second), GPS_GLOBAL_ORIGIN at the start. Receive time = own
/// time + 1 h + 20 ms.
fn flight(
    fix_at: impl Fn(f64) -> GpsFixType,
    acc_at: impl Fn(f64) -> (u32, u32),
) -> Vec<TlogRecord> {
    let mut out = vec![rec(
        T0,
        1,
        MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
            latitude: LAT0,
            longitude: LON0,
            altitude: ALT0,
            time_usec: 0,
        }),
    )];
    for k in 0..300 {
        let t = T0 + 20_000 + k * 100_000;
        if k % 2 == 0 {
            let s = k as f64 / 10.0;
            let (h, v) = acc_at(s);
            out.push(rec(t - 1000, 1, gps(fix_at(s), h, v, k / 2)));
        }
        out.push(rec(t, 1, gpi(k)));
    }
    out
}

fn rtk(_: f64) -> GpsFixType {
    GpsFixType::GPS_FIX_TYPE_RTK_FIXED
}

fn good_acc(_: f64) -> (u32, u32) {
    (14, 25)
}

fn extract(records: &[TlogRecord], settings: LabelSettings) -> Result<Labels> {
    let mut ex = LabelExtractor::new(settings, None);
    for r in records {
        ex.push(r);
    }
    let provisional = ex.provisional_accepted();
    let labels = ex.finish("test.tlog", None);
    if let Ok(l) = &labels {
        // The live estimate never promises fewer labels than the final rules give.
        assert!(
            provisional >= l.stats.accepted,
            "{provisional} < {}",
            l.stats
        );
    }
    labels
}

fn receive_settings() -> LabelSettings {
    LabelSettings {
        timebase: Timebase::Receive,
        ..LabelSettings::default()
    }
}

#[test]
fn clean_rtk_flight_gives_every_sample_in_site_ned() {
    let labels = extract(&flight(rtk, good_acc), receive_settings()).unwrap();
    let st = &labels.stats;
    assert_eq!(
        (st.messages, st.accepted, st.duplicates),
        (300, 300, 0),
        "{st}"
    );
    assert_eq!(st.origin_source, OriginSource::GpsGlobalOrigin);
    let track = &labels.track;
    assert_eq!(track.origin(), Geodetic::from_mavlink(LAT0, LON0, ALT0));
    // Sample k: k × 1e-7° north, 10 m up.
    let frame = LocalNed::new(track.origin());
    let first = track.labels()[0];
    assert_eq!(first.t_us, T0 + 20_000);
    let want = frame.ned(&Geodetic::from_mavlink(LAT0 + 299, LON0, ALT0 + 10_000));
    let last = track.labels()[299];
    assert!((last.ned - want).norm() < 1e-9);
    assert!((last.ned.x - 3.3245).abs() < 1e-3, "{:?}", last.ned); // 299e-7° ≈ 3.32 m
    assert!((last.ned.z + 10.0).abs() < 1e-3);
}

#[test]
fn the_vehicles_attitude_comes_with_its_labels_and_no_other_systems() {
    let att = |t: i64, sys: u8, yaw: f32| {
        rec(
            t,
            sys,
            MavMessage::ATTITUDE(mavlink::dialects::ardupilotmega::ATTITUDE_DATA {
                time_boot_ms: 0,
                roll: 0.1,
                pitch: -0.2,
                yaw,
                rollspeed: 0.0,
                pitchspeed: 0.0,
                yawspeed: 0.0,
            }),
        )
    };
    let mut records = flight(rtk, good_acc);
    records.extend([
        att(T0 + 1_000_000, 1, 0.5),
        att(T0 + 1_100_000, 1, 0.7),
        att(T0 + 1_050_000, 2, 3.0),
    ]);
    let labels = extract(&records, receive_settings()).unwrap();
    assert_eq!(labels.attitude.len(), 2);
    let mid = labels.attitude.at(T0 + 1_050_000).unwrap();
    assert!((mid.yaw - 0.6).abs() < 1e-6, "{mid:?}");
}

#[test]
fn provisional_count_follows_the_gnss_gate_live() {
    let fix = |s: f64| {
        if s < 10.0 {
            GpsFixType::GPS_FIX_TYPE_RTK_FIXED
        } else {
            GpsFixType::GPS_FIX_TYPE_3D_FIX
        }
    };
    let mut ex = LabelExtractor::new(receive_settings(), None);
    let recs = flight(fix, good_acc);
    for r in &recs {
        ex.push(r);
    }
    // Samples before the first bad report (received at 10.019 s) count: k = 0 ..= 99.
    assert_eq!(ex.provisional_accepted(), 100);
    assert_eq!(ex.finish("t", None).unwrap().stats.accepted, 80); // k < 80: the 2 s margin
}

#[test]
fn fix_drop_rejects_its_period_plus_margins() {
    // RTK float from 10.0 s to 12.0 s (reports at 10.0 .. 11.8 fail).
    let fix = |s: f64| {
        if (10.0..12.0).contains(&s) {
            GpsFixType::GPS_FIX_TYPE_RTK_FLOAT
        } else {
            GpsFixType::GPS_FIX_TYPE_RTK_FIXED
        }
    };
    let labels = extract(&flight(fix, good_acc), receive_settings()).unwrap();
    let st = labels.stats;
    // Failing reports received at 10.019 ..= 11.819 s; samples at k/10 + 0.02 s are rejected
    // when within 2 s of one: 8.019 ..= 13.819 s, i.e. k = 80 ..= 137.
    assert_eq!(st.rejected_fix, 58, "{st}");
    assert_eq!(st.accepted, 300 - 58);
    assert!(labels.track.at(T0 + 20_000 + 79 * 100_000).is_some());
    assert!(labels.track.at(T0 + 20_000 + 80 * 100_000).is_none());
    assert!(labels.track.at(T0 + 20_000 + 137 * 100_000).is_none());
    assert!(labels.track.at(T0 + 20_000 + 138 * 100_000).is_some());
    // Default 500 ms gap limit: nothing is interpolated across the hole.
    assert!(labels.track.at(T0 + 20_000 + 110 * 100_000).is_none());

    let lax = LabelSettings {
        required_fix: 5,
        ..receive_settings()
    };
    assert_eq!(
        extract(&flight(fix, good_acc), lax).unwrap().stats.accepted,
        300
    );
}

#[test]
fn accuracy_limits_apply_only_where_reported() {
    // 0 = not reported (MAVLink 1, truncated v2): accepted. 30 cm h_acc from 20 s: rejected.
    let acc = |s: f64| {
        if s < 10.0 {
            (0, 0)
        } else if s < 20.0 {
            (20, 40)
        } else {
            (300, 40)
        }
    };
    let st = extract(&flight(rtk, acc), receive_settings())
        .unwrap()
        .stats;
    // Failing from the report at 20.0 s (received 20.019): samples from 18.02 s on.
    assert_eq!(st.rejected_accuracy, 300 - 180, "{st}");
    assert_eq!(st.accepted, 180);
}

#[test]
fn samples_without_recent_gps_status_are_rejected() {
    let mut recs = flight(rtk, good_acc);
    // GPS_RAW_INT stops after 15 s.
    recs.retain(|r| {
        !(matches!(r.message, MavMessage::GPS_RAW_INT(_)) && r.t_us as i64 > T0 + 15_000_000)
    });
    let st = extract(&recs, receive_settings()).unwrap().stats;
    // Last report at 14.819 s; timeout 1.5 s: samples after 16.319 s fail (k ≥ 164).
    assert_eq!(st.rejected_no_gps, 300 - 163, "{st}");
}

fn vpe(t: i64) -> TlogRecord {
    rec(
        t,
        255,
        MavMessage::VISION_POSITION_ESTIMATE(VISION_POSITION_ESTIMATE_DATA::default()),
    )
}

#[test]
fn vision_messages_exclude_their_period_with_margin() {
    let mut recs = flight(rtk, good_acc);
    recs.extend((0..9).map(|i| vpe(T0 + 10_000_000 + i * 250_000))); // 10.0 .. 12.0 s
    let labels = extract(&recs, receive_settings()).unwrap();
    let st = &labels.stats;
    // Excluded: 5.0 ..= 17.0 s → samples 5.02 .. 16.92 (k = 50 ..= 169).
    assert_eq!(st.rejected_vision, 120, "{st}");
    assert_eq!(st.vision_periods, vec![(T0 + 5_000_000, T0 + 17_000_000)]);

    // The source-switch rule ignores the messages; the raw GNSS source ignores vision.
    let trusting = LabelSettings {
        vision_rule: VisionRule::SourceSwitch,
        ..receive_settings()
    };
    assert_eq!(extract(&recs, trusting).unwrap().stats.rejected_vision, 0);
    let raw = LabelSettings {
        source: LabelSource::GpsRawInt,
        ..receive_settings()
    };
    let raw = extract(&recs, raw).unwrap();
    assert_eq!((raw.stats.messages, raw.stats.accepted), (150, 150));
}

fn set_cmd(t: i64, set: f32) -> TlogRecord {
    rec(
        t,
        255,
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_SET_EKF_SOURCE_SET,
            param1: set,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }),
    )
}

fn set_ack(t: i64, result: MavResult) -> TlogRecord {
    rec(
        t,
        1,
        MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_SET_EKF_SOURCE_SET,
            result,
            ..Default::default()
        }),
    )
}

fn param(t: i64, name: &str, value: f32) -> TlogRecord {
    rec(
        t,
        1,
        MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_id: name.into(),
            param_value: value,
            param_type: MavParamType::MAV_PARAM_TYPE_INT8,
            ..Default::default()
        }),
    )
}

#[test]
fn ekf_source_switch_to_vision_is_excluded() {
    let switch = |recs: &mut Vec<TlogRecord>| {
        recs.push(set_cmd(T0 + 8_000_000, 2.0));
        recs.push(set_ack(T0 + 8_100_000, MavResult::MAV_RESULT_ACCEPTED));
        recs.push(set_cmd(T0 + 12_000_000, 1.0));
        recs.push(set_ack(T0 + 12_100_000, MavResult::MAV_RESULT_ACCEPTED));
    };
    let mut recs = flight(rtk, good_acc);
    switch(&mut recs);
    let st = extract(&recs, receive_settings()).unwrap().stats;
    // Vision from the command at 8.0 s to the ack at 12.1 s, ± 5 s: 3.0 ..= 17.1 s.
    assert_eq!(
        st.vision_periods,
        vec![(T0 + 3_000_000, T0 + 17_100_000)],
        "{st}"
    );
    assert_eq!(st.rejected_vision, 141); // samples 3.02 .. 17.02 s

    // The log's parameters say set 2 is GPS (POSXY 3): no vision period.
    let mut recs = flight(rtk, good_acc);
    switch(&mut recs);
    recs.push(param(T0 + 1000, "EK3_SRC2_POSXY", 3.0));
    recs.push(param(T0 + 2000, "EK3_SRC2_POSZ", 1.0));
    assert_eq!(
        extract(&recs, receive_settings())
            .unwrap()
            .stats
            .rejected_vision,
        0
    );

    // A rejected switch changes nothing.
    let mut recs = flight(rtk, good_acc);
    recs.push(set_cmd(T0 + 8_000_000, 2.0));
    recs.push(set_ack(T0 + 8_100_000, MavResult::MAV_RESULT_FAILED));
    assert_eq!(
        extract(&recs, receive_settings())
            .unwrap()
            .stats
            .rejected_vision,
        0
    );

    // Set 1 itself on ExternalNav: the whole log is vision-fed.
    let mut recs = flight(rtk, good_acc);
    recs.push(param(T0 + 1000, "EK3_SRC1_POSXY", 6.0));
    let e = extract(&recs, receive_settings()).unwrap_err().to_string();
    assert!(e.contains("300 in vision periods"), "{e}");
}

#[test]
fn an_ack_without_its_command_counts_as_vision_until_a_known_switch_back() {
    let mut recs = flight(rtk, good_acc);
    recs.push(set_ack(T0 + 20_000_000, MavResult::MAV_RESULT_ACCEPTED));
    let st = extract(&recs, receive_settings()).unwrap().stats;
    // From 20 s − 5 s to the end of the log.
    assert_eq!(st.rejected_vision, 300 - 150, "{st}");
    assert_eq!(st.vision_periods[0].0, T0 + 15_000_000);
}

#[test]
fn system_choice_and_duplicates() {
    let mut recs = flight(rtk, good_acc);
    let other: Vec<TlogRecord> = flight(rtk, good_acc)
        .into_iter()
        .map(|mut r| {
            r.header.system_id = 2;
            r
        })
        .collect();
    recs.extend(other);
    let e = extract(&recs, receive_settings()).unwrap_err().to_string();
    assert!(
        e.starts_with("test.tlog: systems 1, 2 all send GLOBAL_POSITION_INT"),
        "{e}"
    );
    let mut ex = LabelExtractor::new(receive_settings(), Some(2));
    recs.iter().for_each(|r| ex.push(r));
    assert_eq!(ex.finish("t", None).unwrap().stats.system_id, 2);
    let mut ex = LabelExtractor::new(receive_settings(), Some(7));
    recs.iter().for_each(|r| ex.push(r));
    let e = ex.finish("t", None).unwrap_err().to_string();
    assert!(
        e.contains("no GLOBAL_POSITION_INT from system 7; systems sending it: 1, 2"),
        "{e}"
    );

    // A log recorded over two links holds every message twice.
    let mut recs = flight(rtk, good_acc);
    let copies: Vec<TlogRecord> = recs
        .iter()
        .filter(|r| matches!(r.message, MavMessage::GLOBAL_POSITION_INT(_)))
        .map(|r| TlogRecord {
            t_us: r.t_us + 3000,
            ..r.clone()
        })
        .collect();
    recs.extend(copies);
    let st = extract(&recs, receive_settings()).unwrap().stats;
    assert_eq!(
        (st.messages, st.duplicates, st.accepted),
        (600, 300, 300),
        "{st}"
    );
}

#[test]
fn origin_falls_back_to_the_first_label_or_is_given() {
    let mut recs = flight(rtk, good_acc);
    recs.retain(|r| !matches!(r.message, MavMessage::GPS_GLOBAL_ORIGIN(_)));
    let labels = extract(&recs, receive_settings()).unwrap();
    assert_eq!(labels.stats.origin_source, OriginSource::FirstLabel);
    assert_eq!(labels.track.labels()[0].ned, nalgebra::Vector3::zeros());

    let given = Geodetic::new(47.39, 8.54, 400.0);
    let mut ex = LabelExtractor::new(receive_settings(), None);
    recs.iter().for_each(|r| ex.push(r));
    let labels = ex.finish("t", Some(given)).unwrap();
    assert_eq!(labels.stats.origin_source, OriginSource::Given);
    assert_eq!(labels.track.origin(), given);
    assert!(labels.track.labels()[0].ned.norm() > 500.0);
}

#[test]
fn autopilot_timebase_removes_link_jitter() {
    // Same flight, but every third message arrives 180 ms late.
    let recs: Vec<TlogRecord> = flight(rtk, good_acc)
        .into_iter()
        .enumerate()
        .map(|(i, mut r)| {
            if i % 3 == 0 {
                r.t_us += 180_000;
            }
            r
        })
        .collect();
    let jittery = extract(&recs, receive_settings()).unwrap();
    let smooth = extract(&recs, LabelSettings::default()).unwrap();
    assert_eq!(smooth.stats.timebase_segments, 1);
    // Own clock 100 ms steps ⇒ mapped times are exactly 100 ms apart, offset by the smallest
    // latency (20 ms after the own time + 1 h, as the flight was built).
    let times: Vec<i64> = smooth.track.labels().iter().map(|l| l.t_us).collect();
    assert!(
        times.windows(2).all(|w| w[1] - w[0] == 100_000),
        "{times:?}"
    );
    assert_eq!(times[0], T0 + 20_000);
    let jt: Vec<i64> = jittery.track.labels().iter().map(|l| l.t_us).collect();
    assert!(jt.windows(2).any(|w| w[1] - w[0] != 100_000));
}

#[test]
fn labels_interpolate_to_frame_times() {
    let labels = extract(&flight(rtk, good_acc), receive_settings()).unwrap();
    // 25 Hz frames over 32 s: the first and last frames lie outside the labels.
    let frames: Vec<i64> = (0..800).map(|i| T0 + i * 40_000).collect();
    let (pos, stats) = labels.track.label_frames(&frames);
    assert_eq!(stats.frames, 800);
    // Labels span 0.02 ..= 29.92 s: frames at 0.04 ..= 29.92 s are labelled.
    assert_eq!(stats.labelled, 748, "{stats:?}");
    assert_eq!(stats.unlabelled, 52);
    // Half-way between samples 0 and 1 (0.07 s): half of the 1e-7° step north.
    let mid = labels.track.at(T0 + 70_000).unwrap();
    let step = labels.track.labels()[1].ned.x;
    assert!((mid.x - step / 2.0).abs() < 1e-9);
    assert!(pos[1].is_some() && pos[0].is_none());
}

#[test]
fn settings_validate_and_name_keys() {
    let c = Check::new("s.toml");
    assert!(LabelSettings::default().validate(&c).is_ok());
    let bad = LabelSettings {
        vision_source_sets: vec![4],
        ..LabelSettings::default()
    };
    let e = bad.validate(&c).unwrap_err().to_string();
    assert!(e.contains("labels.vision_source_sets"), "{e}");
    let bad = LabelSettings {
        max_h_acc_m: 0.0,
        ..LabelSettings::default()
    };
    assert!(bad
        .validate(&c)
        .unwrap_err()
        .to_string()
        .contains("labels.max_h_acc_m"));
}

#[test]
fn ekf_source_parameter_names() {
    assert_eq!(rules::ekf_source_param("EK3_SRC2_POSXY"), Some(2));
    assert_eq!(rules::ekf_source_param("EK3_SRC3_POSZ"), Some(3));
    assert_eq!(rules::ekf_source_param("EK3_SRC1_VELXY"), None);
    assert_eq!(rules::ekf_source_param("EK3_SRC4_POSXY"), None);
    assert_eq!(rules::ekf_source_param("EK3_SRC"), None);
}

#[test]
fn labels_from_a_tlog_file_match_the_in_memory_path() {
    let recs = flight(rtk, good_acc);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flight.tlog");
    let mut w = crate::telemetry::TlogWriter::create(&path).unwrap();
    for (i, r) in recs.iter().enumerate() {
        // GPS_RAW_INT as MAVLink 1 (no accuracy fields), the rest as MAVLink 2.
        let v = if matches!(r.message, MavMessage::GPS_RAW_INT(_)) {
            MavlinkVersion::V1
        } else {
            MavlinkVersion::V2
        };
        let h = MavHeader {
            sequence: i as u8,
            ..r.header
        };
        w.write_message(r.t_us, h, v, &r.message).unwrap();
    }
    drop(w);
    let (from_file, report) =
        labels_from_tlog(&path, &LabelSettings::default(), None, None).unwrap();
    assert!(report.is_clean(), "{report}");
    let in_memory = extract(&recs, LabelSettings::default()).unwrap();
    assert_eq!(from_file.stats, in_memory.stats);
    assert_eq!(from_file.track, in_memory.track);
    let e = labels_from_tlog(
        &dir.path().join("nope.tlog"),
        &LabelSettings::default(),
        None,
        None,
    )
    .unwrap_err();
    assert!(e.to_string().contains("nope.tlog: read"), "{e}");
}
