//! How an ArduPilot vehicle answers what a companion sends it: COMMAND_LONG / COMMAND_INT with
//! COMMAND_ACK, and SET_GPS_GLOBAL_ORIGIN. Shared by the simulated autopilot and the tlog
//! replay. Pure: a message in, replies and effects out; the vehicle applies the effects.
//!
//! ArduPilot behaviour modelled (GCS_Common, AP_AHRS, NavEKF3):
//! - commands are for us when `target_system` is ours or 0 and `target_component` ours or 0;
//!   others are ignored without an ACK;
//! - MAV_CMD_SET_MESSAGE_INTERVAL (511): param1 message id, param2 interval µs (−1 off, 0 the
//!   default rate); a message it cannot stream is FAILED;
//! - MAV_CMD_GET_MESSAGE_INTERVAL (510): ACK, then MESSAGE_INTERVAL;
//! - MAV_CMD_REQUEST_MESSAGE (512): ACK, then the message once (FAILED if it has none such);
//! - MAV_CMD_SET_EKF_SOURCE_SET (42007): param1 = 1..3, else DENIED;
//! - SET_GPS_GLOBAL_ORIGIN (48) and MAV_CMD_DO_SET_GLOBAL_ORIGIN (611): EKF3 takes an external
//!   origin only while it has none (`setOrigin` refuses once `validOrigin`); either way the
//!   vehicle then reports its origin with GPS_GLOBAL_ORIGIN, as the message spec asks
//!   ("irrespective of whether the origin is changed"). 611 is handled only as COMMAND_INT
//!   (`handle_command_int_packet`); as COMMAND_LONG it is UNSUPPORTED;
//! - PARAM_REQUEST_READ (by name; index −1): PARAM_VALUE with the value
//!   ([`CommandTarget::param`]), nothing for an unknown name (ArduPilot's
//!   `handle_param_request_read` sends nothing then either);
//! - any other command: UNSUPPORTED.

use mavlink::{MavHeader, MessageData};

use crate::geo::Geodetic;
use crate::link::apm::{self, MavCmd, MavMessage, MavResult};

/// GPS_GLOBAL_ORIGIN's message id.
pub const GPS_GLOBAL_ORIGIN_ID: u32 = apm::GPS_GLOBAL_ORIGIN_DATA::ID;

/// A requested stream interval.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interval {
    /// The vehicle's default rate.
    Default,
    /// Off.
    Disabled,
    /// Every this many µs.
    Every(u64),
}

/// What a received message asks the vehicle to do (besides the replies).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Effect {
    SetInterval {
        msg_id: u32,
        interval: Interval,
    },
    /// Send this message once, now (after the replies).
    Emit(u32),
    /// Switch the EKF source set (1..3).
    SetSourceSet(u8),
    /// Adopt this EKF origin (AMSL altitude).
    SetOrigin(Geodetic),
}

/// Replies (due now, in order) and effects.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Response {
    pub replies: Vec<MavMessage>,
    pub effects: Vec<Effect>,
}

/// What the responder needs to know about the vehicle.
pub trait CommandTarget {
    /// Our (system id, component id).
    fn identity(&self) -> (u8, u8);
    /// Can we send message `msg_id` (stream it, or send it once on request)?
    fn can_emit(&self, msg_id: u32) -> bool;
    /// The current interval of stream `msg_id`, µs (−1 off), for GET_MESSAGE_INTERVAL.
    fn interval_us(&self, msg_id: u32) -> i32;
    /// Would the EKF take an external origin now (it has none yet)?
    fn accepts_origin(&self) -> bool;
    /// The value of parameter `name`, if the vehicle has it. By default those of a vehicle
    /// set up as `config/ardupilot-extnav.parm` says (ArduPilot's defaults otherwise
    /// unknown here).
    fn param(&self, name: &str) -> Option<f32> {
        shipped_param(name)
    }
}

/// The set-up file groundcam ships for ArduPilot.
pub const ARDUPILOT_PARM: &str = include_str!("../../config/ardupilot-extnav.parm");

/// A parameter's value in [`ARDUPILOT_PARM`] (`NAME,VALUE` lines, `#` comments).
pub fn shipped_param(name: &str) -> Option<f32> {
    ARDUPILOT_PARM.lines().find_map(|l| {
        let l = l.split('#').next()?.trim();
        let (n, v) = l
            .split_once(',')
            .or_else(|| l.split_once(char::is_whitespace))?;
        (n.trim() == name).then(|| v.trim().parse().ok())?
    })
}

/// Answer `msg` from `from`.
pub fn respond(me: &impl CommandTarget, from: &MavHeader, msg: &MavMessage) -> Response {
    let (sys, comp) = me.identity();
    let for_us = |ts: u8, tc: u8| (ts == sys || ts == 0) && (tc == comp || tc == 0);
    match msg {
        #[allow(deprecated)]
        MavMessage::SET_GPS_GLOBAL_ORIGIN(o) if o.target_system == sys || o.target_system == 0 => {
            let mut effects = Vec::new();
            if me.accepts_origin() {
                effects.push(Effect::SetOrigin(Geodetic::from_mavlink(
                    o.latitude,
                    o.longitude,
                    o.altitude,
                )));
            }
            effects.push(Effect::Emit(GPS_GLOBAL_ORIGIN_ID));
            Response {
                replies: vec![],
                effects,
            }
        }
        MavMessage::PARAM_REQUEST_READ(r) if for_us(r.target_system, r.target_component) => {
            let name = r.param_id.to_str().unwrap_or("").trim_end_matches('\0');
            let replies = me
                .param(name)
                .map(|value| {
                    MavMessage::PARAM_VALUE(apm::PARAM_VALUE_DATA {
                        param_value: value,
                        param_count: 1,
                        param_index: u16::MAX,
                        param_id: name.into(),
                        param_type: apm::MavParamType::MAV_PARAM_TYPE_REAL32,
                    })
                })
                .into_iter()
                .collect();
            Response {
                replies,
                effects: vec![],
            }
        }
        MavMessage::COMMAND_LONG(c)
            if for_us(c.target_system, c.target_component)
                && c.command == MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN =>
        {
            Response {
                replies: vec![ack_to(from, c.command, MavResult::MAV_RESULT_UNSUPPORTED)],
                effects: vec![],
            }
        }
        MavMessage::COMMAND_LONG(c) if for_us(c.target_system, c.target_component) => {
            let origin = Geodetic::new(c.param5 as f64, c.param6 as f64, c.param7 as f64);
            command(me, from, c.command, [c.param1, c.param2], origin)
        }
        MavMessage::COMMAND_INT(c) if for_us(c.target_system, c.target_component) => {
            let origin = Geodetic::new(c.x as f64 * 1e-7, c.y as f64 * 1e-7, c.z as f64);
            command(me, from, c.command, [c.param1, c.param2], origin)
        }
        _ => Response::default(),
    }
}

// GET_MESSAGE_INTERVAL is deprecated in favour of REQUEST_MESSAGE, but ArduPilot answers it.
#[allow(deprecated)]
fn command(
    me: &impl CommandTarget,
    from: &MavHeader,
    cmd: MavCmd,
    p: [f32; 2],
    origin: Geodetic,
) -> Response {
    let mut effects = Vec::new();
    let mut after = Vec::new();
    let id = if p[0].is_finite() && p[0] >= 0.0 {
        p[0] as u32
    } else {
        u32::MAX
    };
    let result = match cmd {
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
            if me.can_emit(id) {
                let interval = if p[1] < -0.5 {
                    Interval::Disabled
                } else if p[1] < 0.5 {
                    Interval::Default
                } else {
                    Interval::Every(p[1] as u64)
                };
                effects.push(Effect::SetInterval {
                    msg_id: id,
                    interval,
                });
                MavResult::MAV_RESULT_ACCEPTED
            } else {
                MavResult::MAV_RESULT_FAILED
            }
        }
        MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL => {
            if me.can_emit(id) {
                after.push(MavMessage::MESSAGE_INTERVAL(apm::MESSAGE_INTERVAL_DATA {
                    interval_us: me.interval_us(id),
                    message_id: id as u16,
                }));
                MavResult::MAV_RESULT_ACCEPTED
            } else {
                MavResult::MAV_RESULT_FAILED
            }
        }
        MavCmd::MAV_CMD_REQUEST_MESSAGE => {
            if me.can_emit(id) {
                effects.push(Effect::Emit(id));
                MavResult::MAV_RESULT_ACCEPTED
            } else {
                MavResult::MAV_RESULT_FAILED
            }
        }
        MavCmd::MAV_CMD_SET_EKF_SOURCE_SET => {
            let set = p[0].round();
            if p[0].is_finite() && (1.0..=3.0).contains(&set) {
                effects.push(Effect::SetSourceSet(set as u8));
                MavResult::MAV_RESULT_ACCEPTED
            } else {
                MavResult::MAV_RESULT_DENIED
            }
        }
        MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN => {
            if origin.validate().is_err() {
                MavResult::MAV_RESULT_DENIED
            } else if me.accepts_origin() {
                effects.push(Effect::SetOrigin(origin));
                effects.push(Effect::Emit(GPS_GLOBAL_ORIGIN_ID));
                MavResult::MAV_RESULT_ACCEPTED
            } else {
                effects.push(Effect::Emit(GPS_GLOBAL_ORIGIN_ID));
                MavResult::MAV_RESULT_FAILED
            }
        }
        _ => MavResult::MAV_RESULT_UNSUPPORTED,
    };
    let mut replies = vec![ack_to(from, cmd, result)];
    replies.extend(after);
    Response { replies, effects }
}

fn ack_to(from: &MavHeader, command: MavCmd, result: MavResult) -> MavMessage {
    MavMessage::COMMAND_ACK(apm::COMMAND_ACK_DATA {
        command,
        result,
        progress: 0,
        result_param2: 0,
        target_system: from.system_id as u8,
        target_component: from.component_id,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Me {
        has_origin: bool,
    }

    impl CommandTarget for Me {
        fn identity(&self) -> (u8, u8) {
            (1, 1)
        }
        fn can_emit(&self, id: u32) -> bool {
            [
                apm::HEARTBEAT_DATA::ID,
                apm::GPS_RAW_INT_DATA::ID,
                apm::ATTITUDE_DATA::ID,
                apm::GLOBAL_POSITION_INT_DATA::ID,
                apm::GPS_GLOBAL_ORIGIN_DATA::ID,
                apm::EKF_STATUS_REPORT_DATA::ID,
            ]
            .contains(&id)
        }
        fn interval_us(&self, id: u32) -> i32 {
            if id == apm::ATTITUDE_DATA::ID {
                50_000
            } else {
                -1
            }
        }
        fn accepts_origin(&self) -> bool {
            !self.has_origin
        }
    }

    fn bridge() -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 197,
            sequence: 0,
        }
    }

    fn long(cmd: MavCmd, p1: f32, p2: f32, target: (u8, u8)) -> MavMessage {
        MavMessage::COMMAND_LONG(apm::COMMAND_LONG_DATA {
            param1: p1,
            param2: p2,
            command: cmd,
            target_system: target.0,
            target_component: target.1,
            ..Default::default()
        })
    }

    fn ack(r: &Response) -> (MavCmd, MavResult, u8, u8) {
        match &r.replies[0] {
            MavMessage::COMMAND_ACK(a) => {
                (a.command, a.result, a.target_system, a.target_component)
            }
            other => panic!("not an ACK: {other:?}"),
        }
    }

    #[test]
    #[allow(deprecated)]
    fn message_intervals() {
        let me = Me { has_origin: true };
        let r = respond(
            &me,
            &bridge(),
            &long(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 40_000.0, (1, 1)),
        );
        assert_eq!(
            ack(&r),
            (
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                MavResult::MAV_RESULT_ACCEPTED,
                1,
                197
            )
        );
        assert_eq!(
            r.effects,
            vec![Effect::SetInterval {
                msg_id: apm::ATTITUDE_DATA::ID,
                interval: Interval::Every(40_000)
            }]
        );
        for (p2, want) in [(-1.0, Interval::Disabled), (0.0, Interval::Default)] {
            let r = respond(
                &me,
                &bridge(),
                &long(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, 24.0, p2, (0, 0)),
            );
            assert_eq!(
                r.effects,
                vec![Effect::SetInterval {
                    msg_id: apm::GPS_RAW_INT_DATA::ID,
                    interval: want
                }]
            );
        }
        let r = respond(
            &me,
            &bridge(),
            &long(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, 300.0, 1e5, (1, 1)),
        );
        assert_eq!(ack(&r).1, MavResult::MAV_RESULT_FAILED);
        assert!(r.effects.is_empty());

        let r = respond(
            &me,
            &bridge(),
            &long(MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL, 30.0, 0.0, (1, 1)),
        );
        assert_eq!(ack(&r).1, MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(
            r.replies[1],
            MavMessage::MESSAGE_INTERVAL(apm::MESSAGE_INTERVAL_DATA {
                interval_us: 50_000,
                message_id: 30
            })
        );
    }

    #[test]
    fn request_message_and_source_sets() {
        let me = Me { has_origin: true };
        let r = respond(
            &me,
            &bridge(),
            &long(MavCmd::MAV_CMD_REQUEST_MESSAGE, 49.0, 0.0, (1, 1)),
        );
        assert_eq!(ack(&r).1, MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(r.effects, vec![Effect::Emit(49)]);
        let r = respond(
            &me,
            &bridge(),
            &long(MavCmd::MAV_CMD_REQUEST_MESSAGE, 245.0, 0.0, (1, 1)),
        );
        assert_eq!(ack(&r).1, MavResult::MAV_RESULT_FAILED);

        let r = respond(
            &me,
            &bridge(),
            &long(MavCmd::MAV_CMD_SET_EKF_SOURCE_SET, 2.0, 0.0, (1, 1)),
        );
        assert_eq!(ack(&r).1, MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(r.effects, vec![Effect::SetSourceSet(2)]);
        for bad in [0.0, 4.0, f32::NAN] {
            let r = respond(
                &me,
                &bridge(),
                &long(MavCmd::MAV_CMD_SET_EKF_SOURCE_SET, bad, 0.0, (1, 1)),
            );
            assert_eq!(ack(&r).1, MavResult::MAV_RESULT_DENIED, "{bad}");
            assert!(r.effects.is_empty());
        }
        let r = respond(
            &me,
            &bridge(),
            &long(MavCmd::MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, (1, 1)),
        );
        assert_eq!(ack(&r).1, MavResult::MAV_RESULT_UNSUPPORTED);
    }

    #[test]
    fn commands_for_others_are_ignored() {
        let me = Me { has_origin: true };
        for target in [(2, 1), (1, 2)] {
            let r = respond(
                &me,
                &bridge(),
                &long(MavCmd::MAV_CMD_REQUEST_MESSAGE, 49.0, 0.0, target),
            );
            assert_eq!(r, Response::default(), "{target:?}");
        }
        let hb = MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA::default());
        assert_eq!(respond(&me, &bridge(), &hb), Response::default());
    }

    #[test]
    #[allow(deprecated)]
    fn origin_is_taken_only_when_the_ekf_has_none() {
        let set = MavMessage::SET_GPS_GLOBAL_ORIGIN(apm::SET_GPS_GLOBAL_ORIGIN_DATA {
            latitude: 473_977_420,
            longitude: 85_455_940,
            altitude: 488_000,
            target_system: 1,
            time_usec: 0,
        });
        let r = respond(&Me { has_origin: false }, &bridge(), &set);
        assert!(r.replies.is_empty());
        match r.effects[0] {
            Effect::SetOrigin(g) => {
                assert!((g.lat_deg - 47.397742).abs() < 1e-9 && (g.alt_m - 488.0).abs() < 1e-9)
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(r.effects[1], Effect::Emit(49));
        let r = respond(&Me { has_origin: true }, &bridge(), &set);
        assert_eq!(r.effects, vec![Effect::Emit(49)]);

        let cmd = MavMessage::COMMAND_INT(apm::COMMAND_INT_DATA {
            command: MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN,
            x: 473_977_420,
            y: 85_455_940,
            z: 488.0,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        });
        let r = respond(&Me { has_origin: false }, &bridge(), &cmd);
        assert_eq!(ack(&r).1, MavResult::MAV_RESULT_ACCEPTED);
        assert!(matches!(r.effects[0], Effect::SetOrigin(_)));
        let r = respond(&Me { has_origin: true }, &bridge(), &cmd);
        assert_eq!(ack(&r).1, MavResult::MAV_RESULT_FAILED);
        // As COMMAND_LONG ArduPilot does not know the command.
        let r = respond(
            &Me { has_origin: false },
            &bridge(),
            &long(MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN, 0.0, 0.0, (1, 1)),
        );
        assert_eq!(ack(&r).1, MavResult::MAV_RESULT_UNSUPPORTED);
        assert!(r.effects.is_empty());
    }

    #[test]
    fn parameters_are_read_by_name() {
        let read = |name: &str| {
            MavMessage::PARAM_REQUEST_READ(apm::PARAM_REQUEST_READ_DATA {
                param_index: -1,
                target_system: 1,
                target_component: 1,
                param_id: name.into(),
            })
        };
        let r = respond(&Me { has_origin: true }, &bridge(), &read("EK3_SRC2_YAW"));
        match &r.replies[..] {
            [MavMessage::PARAM_VALUE(v)] => {
                assert_eq!(v.param_id.to_str().unwrap(), "EK3_SRC2_YAW");
                assert_eq!(v.param_value, 1.0);
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(shipped_param("VISO_TYPE"), Some(1.0));
        assert_eq!(shipped_param("EK3_SRC_OPTIONS"), Some(0.0));
        assert!(
            respond(&Me { has_origin: true }, &bridge(), &read("NO_SUCH"))
                .replies
                .is_empty()
        );
    }
}
