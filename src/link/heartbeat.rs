//! Our HEARTBEAT: groundcam announces itself as a companion component at 1 Hz.
//!
//! Field knowledge: `HEARTBEAT_DATA::default()` in the `mavlink` crate claims
//! MAV_MODE_FLAG_SAFETY_ARMED, which a GCS would show as an armed vehicle — so every field is
//! set here: type MAV_TYPE_ONBOARD_CONTROLLER, autopilot MAV_AUTOPILOT_INVALID (we are not a
//! flight controller, so GCSs and the target selection of other companions skip us),
//! base_mode empty, custom_mode 0, state ACTIVE. Over `udpout` the heartbeat is also what
//! makes a listening peer (SITL, MAVProxy `udpin`) learn our address.

use super::apm::{self, MavMessage};

/// Interval between heartbeats, µs.
pub const HEARTBEAT_PERIOD_US: u64 = 1_000_000;

/// The companion heartbeat message.
pub fn companion_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(companion_heartbeat_data())
}

/// A ground station's heartbeat (type MAV_TYPE_GCS, autopilot MAV_AUTOPILOT_INVALID, the
/// rest as ours): what `fly-sitl` sends on the mission's link as the operator, and what tests
/// put in front of the autopilot as a GCS (ArduPilot's GCS failsafe, FS_GCS_ENABLE, watches
/// the heartbeats of system SYSID_MYGCS).
pub fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
        mavtype: apm::MavType::MAV_TYPE_GCS,
        ..companion_heartbeat_data()
    })
}

fn companion_heartbeat_data() -> apm::HEARTBEAT_DATA {
    apm::HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: apm::MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: apm::MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: apm::MavModeFlag::empty(),
        system_status: apm::MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    }
}

/// When the next heartbeat is due. After a stall it sends one at once and continues from
/// there, instead of bursting the missed ones.
#[derive(Debug, Clone, Default)]
pub struct HeartbeatSchedule {
    next_due_us: Option<u64>,
}

impl HeartbeatSchedule {
    /// A schedule whose first heartbeat is due immediately.
    pub fn new() -> HeartbeatSchedule {
        HeartbeatSchedule { next_due_us: None }
    }

    /// Is a heartbeat due at `t_us`? If so it counts as sent.
    pub fn due(&mut self, t_us: u64) -> bool {
        match self.next_due_us {
            Some(next) if t_us < next => false,
            Some(next) => {
                let mut n = next + HEARTBEAT_PERIOD_US;
                if n <= t_us {
                    n = t_us + HEARTBEAT_PERIOD_US;
                }
                self.next_due_us = Some(n);
                true
            }
            None => {
                self.next_due_us = Some(t_us + HEARTBEAT_PERIOD_US);
                true
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heartbeat_is_an_unarmed_companion() {
        let MavMessage::HEARTBEAT(hb) = companion_heartbeat() else {
            panic!()
        };
        assert_eq!(hb.mavtype, apm::MavType::MAV_TYPE_ONBOARD_CONTROLLER);
        assert_eq!(hb.autopilot, apm::MavAutopilot::MAV_AUTOPILOT_INVALID);
        assert!(hb.base_mode.is_empty());
        assert!(!hb
            .base_mode
            .contains(apm::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
        assert_eq!(hb.mavlink_version, 3);
        // The crate default would have claimed "armed".
        assert!(apm::HEARTBEAT_DATA::default()
            .base_mode
            .contains(apm::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    }

    #[test]
    fn the_gcs_heartbeat_differs_from_ours_only_in_its_type() {
        let (MavMessage::HEARTBEAT(gcs), MavMessage::HEARTBEAT(ours)) =
            (gcs_heartbeat(), companion_heartbeat())
        else {
            panic!()
        };
        assert_eq!(gcs.mavtype, apm::MavType::MAV_TYPE_GCS);
        assert_eq!(
            apm::HEARTBEAT_DATA {
                mavtype: ours.mavtype,
                ..gcs
            },
            ours
        );
    }

    #[test]
    fn one_per_second_without_bursts() {
        let mut s = HeartbeatSchedule::new();
        let beats: Vec<u64> = (0..50u64)
            .map(|i| i * 100_000)
            .filter(|&t| s.due(t))
            .collect();
        assert_eq!(beats, vec![0, 1_000_000, 2_000_000, 3_000_000, 4_000_000]);
        // A 10 s stall: one heartbeat, then 1 Hz from there.
        assert!(s.due(15_000_000));
        assert!(!s.due(15_500_000));
        assert!(s.due(16_000_000));
    }
}
