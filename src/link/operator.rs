//! What the pilot is told on the ground station: STATUSTEXT on every change of state that
//! matters for flying on the camera. ArduPilot prints nothing when a source set is changed by
//! MAVLink (`handle_command_set_ekf_source_set`, GCS_Common.cpp; only the RC switch prints
//! "Using EKF Source Set"), so these messages are the pilot's only sign.
//!
//! Severities follow how ground stations show them: Mission Planner puts WARNING and more
//! severe on its HUD, QGroundControl counts EMERGENCY..ERROR as errors; ArduPilot itself uses
//! WARNING for degradations ("EKF3 IMU0 stopped aiding") and INFO for state notices. So:
//! WARNING for the switch to the camera, a refused switch, GNSS lost, the drone lost and
//! estimates refused; NOTICE for back on GNSS and GNSS good again; INFO for the rest.
//! Each kind is sent at most once per [`MIN_INTERVAL_US`]; texts fit STATUSTEXT's 50 chars.
//! Pure: events and time in, messages out.

use super::apm::{self, MavMessage, MavSeverity};

/// Shortest spacing of two messages of one kind, µs.
pub const MIN_INTERVAL_US: u64 = 5_000_000;
/// STATUSTEXT's text length.
pub const TEXT_LEN: usize = 50;

/// A change the pilot must know about.
#[derive(Debug, Clone, PartialEq)]
pub enum OperatorEvent {
    /// GNSS judged degraded (the first reason).
    GnssLost(String),
    /// GNSS judged good again.
    GnssBack,
    /// The autopilot accepted the switch to the vision source set.
    OnVision { set: u8 },
    /// The autopilot accepted the switch back to the GNSS source set.
    OnGnss { set: u8 },
    /// A switch was refused or went unanswered (it is asked again).
    SwitchFailed { set: u8, why: String },
    /// Estimates started going out.
    VisionActive,
    /// The camera lost the drone while estimates were going out.
    DroneLost,
    /// The drone's estimates are accepted again after a loss.
    DroneBack,
    /// The integrity gate refuses the drone's estimates, with the reason.
    Refused(&'static str),
}

impl OperatorEvent {
    fn kind(&self) -> usize {
        match self {
            OperatorEvent::GnssLost(_) => 0,
            OperatorEvent::GnssBack => 1,
            OperatorEvent::OnVision { .. } => 2,
            OperatorEvent::OnGnss { .. } => 3,
            OperatorEvent::SwitchFailed { .. } => 4,
            OperatorEvent::VisionActive => 5,
            OperatorEvent::DroneLost => 6,
            OperatorEvent::DroneBack => 7,
            OperatorEvent::Refused(_) => 8,
        }
    }

    /// Severity as a GCS should show it.
    pub fn severity(&self) -> MavSeverity {
        use MavSeverity::*;
        match self {
            OperatorEvent::GnssLost(_)
            | OperatorEvent::OnVision { .. }
            | OperatorEvent::SwitchFailed { .. }
            | OperatorEvent::DroneLost
            | OperatorEvent::Refused(_) => MAV_SEVERITY_WARNING,
            OperatorEvent::GnssBack | OperatorEvent::OnGnss { .. } => MAV_SEVERITY_NOTICE,
            OperatorEvent::VisionActive | OperatorEvent::DroneBack => MAV_SEVERITY_INFO,
        }
    }

    /// The text, at most [`TEXT_LEN`] bytes.
    pub fn text(&self) -> String {
        let t = match self {
            OperatorEvent::GnssLost(why) => format!("groundcam: GNSS bad: {why}"),
            OperatorEvent::GnssBack => "groundcam: GNSS good again".into(),
            OperatorEvent::OnVision { set } => format!("groundcam: EKF on camera (src set {set})"),
            OperatorEvent::OnGnss { set } => format!("groundcam: EKF back on GPS (src set {set})"),
            OperatorEvent::SwitchFailed { set, why } => {
                format!("groundcam: src set {set} {why}, retrying")
            }
            OperatorEvent::VisionActive => "groundcam: sending camera positions".into(),
            OperatorEvent::DroneLost => "groundcam: camera lost the drone".into(),
            OperatorEvent::DroneBack => "groundcam: camera has the drone again".into(),
            OperatorEvent::Refused(why) => format!("groundcam refused: {why}"),
        };
        truncate(t)
    }
}

fn truncate(mut s: String) -> String {
    if s.len() > TEXT_LEN {
        let mut end = TEXT_LEN;
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        s.truncate(end);
    }
    s
}

/// Rate-limits events per kind and turns them into STATUSTEXT.
#[derive(Debug, Clone, Default)]
pub struct Notifier {
    last_us: [Option<u64>; 9],
}

impl Notifier {
    /// The STATUSTEXT for `ev` at `t_us`, unless one of its kind went out less than
    /// [`MIN_INTERVAL_US`] ago.
    pub fn message(&mut self, t_us: u64, ev: &OperatorEvent) -> Option<MavMessage> {
        let last = &mut self.last_us[ev.kind()];
        if last.is_some_and(|l| t_us < l + MIN_INTERVAL_US) {
            return None;
        }
        *last = Some(t_us);
        tracing::debug!("STATUSTEXT {:?}: {}", ev.severity(), ev.text());
        Some(MavMessage::STATUSTEXT(apm::STATUSTEXT_DATA {
            severity: ev.severity(),
            text: ev.text().as_str().into(),
            id: 0,
            chunk_seq: 0,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000;

    fn text(m: &MavMessage) -> (MavSeverity, String) {
        match m {
            MavMessage::STATUSTEXT(s) => (s.severity, s.text.to_str().unwrap().to_string()),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn every_text_fits_and_severities_suit_a_gcs() {
        let all = [
            OperatorEvent::GnssLost("GPS1 fix type 1, GPS1 3 satellites and more".into()),
            OperatorEvent::GnssBack,
            OperatorEvent::OnVision { set: 2 },
            OperatorEvent::OnGnss { set: 1 },
            OperatorEvent::SwitchFailed {
                set: 1,
                why: "refused (DENIED)".into(),
            },
            OperatorEvent::VisionActive,
            OperatorEvent::DroneLost,
            OperatorEvent::DroneBack,
            OperatorEvent::Refused("the blob's size does not fit the range"),
        ];
        for e in &all {
            assert!(e.text().len() <= TEXT_LEN, "{e:?}: {}", e.text());
            assert!(e.text().starts_with("groundcam"));
        }
        use MavSeverity::*;
        assert_eq!(
            all[2].severity(),
            MAV_SEVERITY_WARNING,
            "switch to vision: HUD"
        );
        assert_eq!(all[4].severity(), MAV_SEVERITY_WARNING);
        assert_eq!(all[3].severity(), MAV_SEVERITY_NOTICE, "back to GPS");
        assert_eq!(all[8].severity(), MAV_SEVERITY_WARNING);
    }

    #[test]
    fn each_kind_is_rate_limited_on_its_own() {
        let mut n = Notifier::default();
        let lost = OperatorEvent::DroneLost;
        assert!(n.message(0, &lost).is_some());
        // Another kind is not held back by it.
        let (sev, t) = text(&n.message(S, &OperatorEvent::DroneBack).unwrap());
        assert_eq!(
            (sev, t.as_str()),
            (
                MavSeverity::MAV_SEVERITY_INFO,
                "groundcam: camera has the drone again"
            )
        );
        assert!(n.message(2 * S, &lost).is_none());
        assert!(n.message(5 * S - 1, &lost).is_none());
        assert!(n.message(5 * S, &lost).is_some());
    }
}
