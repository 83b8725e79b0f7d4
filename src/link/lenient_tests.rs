//! The stand-ins for unknown enum values, and the field offsets they patch, checked against
//! the crate's own serialisation.

use mavlink::{MavlinkVersion, Message};

use super::super::apm::{self, MavMessage};
use super::*;

fn payload(msg: &MavMessage, version: MavlinkVersion) -> Vec<u8> {
    let mut buf = [0u8; 255];
    let n = msg.ser(version, &mut buf);
    buf[..n].to_vec()
}

fn gps(fix: apm::GpsFixType) -> MavMessage {
    MavMessage::GPS_RAW_INT(apm::GPS_RAW_INT_DATA {
        fix_type: fix,
        lat: 473_977_420,
        lon: 85_455_940,
        eph: 80,
        satellites_visible: 17,
        h_acc: 450,
        v_acc: 700,
        ..Default::default()
    })
}

#[test]
fn every_offset_in_the_table_is_where_the_crate_writes_the_field() {
    // Each field set to a distinctive known value, serialised as MAVLink 1 (no trailing
    // zeros trimmed), must show that value at the table's offset.
    let cases: Vec<(MavMessage, &str, u16)> = vec![
        (
            gps(apm::GpsFixType::GPS_FIX_TYPE_RTK_FLOAT),
            "GPS_RAW_INT.fix_type",
            5,
        ),
        (
            MavMessage::GPS2_RAW(apm::GPS2_RAW_DATA {
                fix_type: apm::GpsFixType::GPS_FIX_TYPE_DGPS,
                ..Default::default()
            }),
            "GPS2_RAW.fix_type",
            4,
        ),
        (
            MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
                mavtype: apm::MavType::MAV_TYPE_HELICOPTER,
                autopilot: apm::MavAutopilot::MAV_AUTOPILOT_PX4,
                system_status: apm::MavState::MAV_STATE_ACTIVE,
                ..Default::default()
            }),
            "HEARTBEAT.type",
            4,
        ),
        (
            MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
                autopilot: apm::MavAutopilot::MAV_AUTOPILOT_PX4,
                ..Default::default()
            }),
            "HEARTBEAT.autopilot",
            12,
        ),
        (
            MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
                system_status: apm::MavState::MAV_STATE_ACTIVE,
                ..Default::default()
            }),
            "HEARTBEAT.system_status",
            4,
        ),
        (
            MavMessage::COMMAND_ACK(apm::COMMAND_ACK_DATA {
                command: apm::MavCmd::MAV_CMD_SET_EKF_SOURCE_SET,
                result: apm::MavResult::MAV_RESULT_IN_PROGRESS,
                ..Default::default()
            }),
            "COMMAND_ACK.command",
            42007,
        ),
        (
            MavMessage::COMMAND_ACK(apm::COMMAND_ACK_DATA {
                result: apm::MavResult::MAV_RESULT_IN_PROGRESS,
                ..Default::default()
            }),
            "COMMAND_ACK.result",
            5,
        ),
        (
            MavMessage::COMMAND_LONG(apm::COMMAND_LONG_DATA {
                command: apm::MavCmd::MAV_CMD_SET_EKF_SOURCE_SET,
                ..Default::default()
            }),
            "COMMAND_LONG.command",
            42007,
        ),
        (
            MavMessage::COMMAND_INT(apm::COMMAND_INT_DATA {
                command: apm::MavCmd::MAV_CMD_DO_SET_MODE,
                ..Default::default()
            }),
            "COMMAND_INT.command",
            176,
        ),
        (
            MavMessage::STATUSTEXT(apm::STATUSTEXT_DATA {
                severity: apm::MavSeverity::MAV_SEVERITY_WARNING,
                ..Default::default()
            }),
            "STATUSTEXT.severity",
            4,
        ),
    ];
    assert_eq!(cases.len(), FIELDS.len(), "one case per table row");
    for (msg, field, value) in cases {
        let f = FIELDS.iter().find(|f| f.field == field).unwrap();
        assert_eq!(f.msg_id, msg.message_id(), "{field}");
        let p = payload(&msg, MavlinkVersion::V1);
        let at = &p[f.offset..f.offset + f.width];
        let got = if f.width == 1 {
            at[0] as u16
        } else {
            u16::from_le_bytes([at[0], at[1]])
        };
        assert_eq!(got, value, "{field} at offset {}", f.offset);
        // And every stand-in is a value the crate accepts there.
        let mut q = p.clone();
        q[f.offset..f.offset + f.width].copy_from_slice(&f.stand_in.to_le_bytes()[..f.width]);
        assert!(
            MavMessage::parse(MavlinkVersion::V1, f.msg_id, &q).is_ok(),
            "{field}"
        );
    }
}

#[test]
fn an_unknown_fix_type_is_kept_with_every_other_field_as_sent() {
    for version in [MavlinkVersion::V1, MavlinkVersion::V2] {
        let mut p = payload(&gps(apm::GpsFixType::GPS_FIX_TYPE_RTK_FIXED), version);
        p[28] = 9;
        // The crate alone refuses the whole message.
        assert!(MavMessage::parse(version, 24, &p).is_err());
        let (m, sub) = parse(version, 24, &p).unwrap();
        let MavMessage::GPS_RAW_INT(g) = m else {
            panic!("{m:?}")
        };
        assert_eq!(g.fix_type, apm::GpsFixType::GPS_FIX_TYPE_3D_FIX);
        assert_eq!((g.lat, g.satellites_visible, g.eph), (473_977_420, 17, 80));
        if version == MavlinkVersion::V2 {
            assert_eq!((g.h_acc, g.v_acc), (450, 700));
        }
        let sub = sub.unwrap();
        assert_eq!(
            (sub.field, sub.raw, sub.stand_in),
            ("GPS_RAW_INT.fix_type", 9, 3)
        );
        assert!(sub.to_string().contains("= 9 is not in this dialect"));
    }
}

#[test]
fn an_ack_of_a_message_id_and_a_heartbeat_of_a_new_vehicle_type_decode() {
    // ArduPlane 3.10 acknowledges SET_MODE with command = 11.
    let mut p = payload(
        &MavMessage::COMMAND_ACK(apm::COMMAND_ACK_DATA::default()),
        MavlinkVersion::V1,
    );
    p[0..2].copy_from_slice(&11u16.to_le_bytes());
    let (m, sub) = parse(MavlinkVersion::V1, 77, &p).unwrap();
    let MavMessage::COMMAND_ACK(a) = m else {
        panic!()
    };
    assert_eq!(a.command, apm::MavCmd::MAV_CMD_USER_5);
    assert_eq!(a.result, apm::MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(sub.unwrap().raw, 11);

    // Two unknown fields at once, in a MAVLink 2 payload trimmed of trailing zeros.
    let hb = MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
        custom_mode: 4,
        mavtype: apm::MavType::MAV_TYPE_QUADROTOR,
        autopilot: apm::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode: apm::MavModeFlag::empty(),
        system_status: apm::MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    });
    let mut p = payload(&hb, MavlinkVersion::V2);
    p[4] = 50;
    p[5] = 77;
    let (m, _) = parse(MavlinkVersion::V2, 0, &p).unwrap();
    let MavMessage::HEARTBEAT(h) = m else {
        panic!()
    };
    assert_eq!(h.mavtype, apm::MavType::MAV_TYPE_GENERIC);
    assert_eq!(h.autopilot, apm::MavAutopilot::MAV_AUTOPILOT_GENERIC);
    assert_eq!((h.custom_mode, h.mavlink_version), (4, 3));
    assert_eq!(h.system_status, apm::MavState::MAV_STATE_ACTIVE);
}

#[test]
fn other_messages_with_unknown_enums_and_other_errors_are_still_refused() {
    // EXTENDED_SYS_STATE is not in the table.
    assert!(parse(MavlinkVersion::V1, 245, &[9, 9]).is_err());
    assert!(matches!(
        parse(MavlinkVersion::V2, 9_999_999, &[]),
        Err(ParserError::UnknownMessage { .. })
    ));
}
