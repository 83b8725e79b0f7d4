//! Decoding that keeps a message whose enum field holds a value the dialect lacks.
//!
//! The `mavlink` crate (0.21) refuses a whole payload when one enum field holds a value its
//! generated dialect does not define (`ParserError::InvalidEnum`): a GPS_RAW_INT from a
//! receiver that reports a fix type newer than the crate (9) is then dropped, GPS looks
//! silent and GNSS is declared degraded while it is fine; ArduPlane 3.10's COMMAND_ACKs for
//! SET_MODE (command = 11, a message id, no MAV_CMD) read as corrupt. pymavlink does not check
//! enums and shows them all.
//!
//! For the messages groundcam reads, an unknown value is replaced by a documented stand-in
//! and the payload decoded again; every other field is read as sent, and the frame's raw
//! bytes (where the true value stays) are passed on unchanged. The stand-ins are chosen so
//! that nothing is believed that the value did not say:
//!
//! | message | field | stand-in |
//! |---|---|---|
//! | GPS_RAW_INT, GPS2_RAW | `fix_type` | `GPS_FIX_TYPE_3D_FIX`: values past the list are newer kinds of fix (7 static and 8 PPP were added the same way); the accuracy fields still judge it, and labels that need RTK fixed do not take it |
//! | HEARTBEAT | `type` | `MAV_TYPE_GENERIC`, which the autopilot choice does not take by itself (name `link.target_system` for such a vehicle); a chosen target's heartbeats still count |
//! | HEARTBEAT | `autopilot` | `MAV_AUTOPILOT_GENERIC` (a newer autopilot is still an autopilot) |
//! | HEARTBEAT | `system_status` | `MAV_STATE_UNINIT` |
//! | COMMAND_ACK | `command` | `MAV_CMD_USER_5` (31014), an id left to users that groundcam never sends, so no command of ours is taken as acknowledged |
//! | COMMAND_ACK | `result` | `MAV_RESULT_FAILED`: an answer we cannot read is no acceptance |
//! | COMMAND_LONG, COMMAND_INT | `command` | `MAV_CMD_USER_5` |
//! | STATUSTEXT | `severity` | `MAV_SEVERITY_INFO` |
//!
//! Any other message with an unknown enum value is still refused, as before.

use mavlink::error::ParserError;
use mavlink::{MavlinkVersion, Message, MessageData};

use super::apm::{self, MavMessage};

/// One enum field of a payload: where it is and what stands in for an unknown value.
struct EnumField {
    msg_id: u32,
    /// The crate's name of the enum (as `ParserError::InvalidEnum` reports it).
    enum_type: &'static str,
    /// Field name, for messages.
    field: &'static str,
    /// Byte offset in the payload (MAVLink wire order: by type size, extensions last).
    offset: usize,
    /// 1 (u8) or 2 (u16, little-endian).
    width: usize,
    stand_in: u16,
}

const FIELDS: [EnumField; 10] = [
    EnumField {
        msg_id: apm::GPS_RAW_INT_DATA::ID,
        enum_type: "GpsFixType",
        field: "GPS_RAW_INT.fix_type",
        offset: 28,
        width: 1,
        stand_in: 3,
    },
    EnumField {
        msg_id: apm::GPS2_RAW_DATA::ID,
        enum_type: "GpsFixType",
        field: "GPS2_RAW.fix_type",
        offset: 32,
        width: 1,
        stand_in: 3,
    },
    EnumField {
        msg_id: apm::HEARTBEAT_DATA::ID,
        enum_type: "MavType",
        field: "HEARTBEAT.type",
        offset: 4,
        width: 1,
        stand_in: 0,
    },
    EnumField {
        msg_id: apm::HEARTBEAT_DATA::ID,
        enum_type: "MavAutopilot",
        field: "HEARTBEAT.autopilot",
        offset: 5,
        width: 1,
        stand_in: 0,
    },
    EnumField {
        msg_id: apm::HEARTBEAT_DATA::ID,
        enum_type: "MavState",
        field: "HEARTBEAT.system_status",
        offset: 7,
        width: 1,
        stand_in: 0,
    },
    EnumField {
        msg_id: apm::COMMAND_ACK_DATA::ID,
        enum_type: "MavCmd",
        field: "COMMAND_ACK.command",
        offset: 0,
        width: 2,
        stand_in: 31014,
    },
    EnumField {
        msg_id: apm::COMMAND_ACK_DATA::ID,
        enum_type: "MavResult",
        field: "COMMAND_ACK.result",
        offset: 2,
        width: 1,
        stand_in: 4,
    },
    EnumField {
        msg_id: apm::COMMAND_LONG_DATA::ID,
        enum_type: "MavCmd",
        field: "COMMAND_LONG.command",
        offset: 28,
        width: 2,
        stand_in: 31014,
    },
    EnumField {
        msg_id: apm::COMMAND_INT_DATA::ID,
        enum_type: "MavCmd",
        field: "COMMAND_INT.command",
        offset: 28,
        width: 2,
        stand_in: 31014,
    },
    EnumField {
        msg_id: apm::STATUSTEXT_DATA::ID,
        enum_type: "MavSeverity",
        field: "STATUSTEXT.severity",
        offset: 0,
        width: 1,
        stand_in: 6,
    },
];

/// An enum value the dialect lacks, replaced by its stand-in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Substitution {
    /// `MESSAGE.field`.
    pub field: &'static str,
    /// The value sent.
    pub raw: u64,
    /// The value decoded in its place.
    pub stand_in: u16,
}

impl std::fmt::Display for Substitution {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} = {} is not in this dialect; read as {}",
            self.field, self.raw, self.stand_in
        )
    }
}

/// Decode `payload` of message `msg_id`; an unknown enum value in one of the fields in the
/// module table is replaced by its stand-in (the first such replacement is returned).
pub fn parse(
    version: MavlinkVersion,
    msg_id: u32,
    payload: &[u8],
) -> Result<(MavMessage, Option<Substitution>), ParserError> {
    let err = match MavMessage::parse(version, msg_id, payload) {
        Ok(m) => return Ok((m, None)),
        Err(e) => e,
    };
    let ParserError::InvalidEnum { .. } = err else {
        return Err(err);
    };
    // Patch a copy (zero-padded to cover every field: MAVLink 2 trims trailing zeros) and
    // try again, once per field of the message at most.
    let mut buf = [0u8; 256];
    buf[..payload.len()].copy_from_slice(payload);
    let mut len = payload.len();
    let mut first = None;
    let mut err = err;
    for _ in 0..FIELDS.len() {
        let ParserError::InvalidEnum { enum_type, value } = err else {
            return Err(err);
        };
        let Some(f) = FIELDS
            .iter()
            .find(|f| f.msg_id == msg_id && f.enum_type == enum_type)
        else {
            return Err(err);
        };
        let bytes = f.stand_in.to_le_bytes();
        buf[f.offset..f.offset + f.width].copy_from_slice(&bytes[..f.width]);
        len = len.max(f.offset + f.width);
        first.get_or_insert(Substitution {
            field: f.field,
            raw: value,
            stand_in: f.stand_in,
        });
        match MavMessage::parse(version, msg_id, &buf[..len]) {
            Ok(m) => return Ok((m, first)),
            Err(e) => err = e,
        }
    }
    Err(err)
}

#[cfg(test)]
#[path = "lenient_tests.rs"]
mod tests;
