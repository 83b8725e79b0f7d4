//! Commands groundcam sends on its own initiative: EKF source-set switching and origin setting.
//! Pure state machines: time, acknowledgements and the vehicle view come in, messages go out.
//!
//! **Source sets** (ArduPilot): `MAV_CMD_SET_EKF_SOURCE_SET` (42007) with param1 = 1..3 picks
//! one of the three `EK3_SRCn_*` sets. ArduPilot switches at once and answers ACCEPTED
//! (`handle_command_set_ekf_source_set`, GCS_Common.cpp); it reports the active set nowhere
//! else, so the set last acknowledged is all groundcam can know. While the wanted set differs
//! from it the command is sent: again every `command_timeout_s` without an answer
//! (confirmation counting up) for `command_attempts` sends, then — and after a refusal — a new
//! round after a pause that doubles from 2 s to 30 s. It is never given up: a vehicle left on
//! ExtNav with no estimates flies on dead reckoning until its EKF failsafe.
//! One command is in flight at a time (COMMAND_ACK does not say which set it answers): a newer
//! wish waits for the answer to, or the timeout of, the one in flight.
//! The switch to the vision set waits until the bridge has a plausible estimate to send
//! (EKF3 resets its position to the first ExtNav sample after the switch and fuses nothing
//! until one arrives, AP_NavEKF3_PosVelFusion.cpp `SelectVelPosFusion`). From the first
//! vision-set command until the GNSS set is acknowledged the EKF may be on ExtNav:
//! [`SourceSwitcher::ekf_may_use_vision`] keeps estimates flowing until then.
//!
//! **Origin**: a vehicle that booted without GNSS has no EKF origin and cannot use NED
//! estimates. With `set_origin_if_missing`, once the origin has been missing (and GNSS
//! degraded) for `origin_retry_s`, the model's site origin is sent, and again every
//! `origin_retry_s` until GPS_GLOBAL_ORIGIN confirms it. First as COMMAND_INT
//! MAV_CMD_DO_SET_GLOBAL_ORIGIN (611), which is acknowledged — ArduPilot handles it only as
//! COMMAND_INT (`handle_command_int_packet`, GCS_Common.cpp; as COMMAND_LONG it is
//! UNSUPPORTED); an UNSUPPORTED answer, or none within `command_timeout_s`, falls back to the
//! older SET_GPS_GLOBAL_ORIGIN (48, never acknowledged) for good.

use super::apm::{self, MavCmd, MavMessage, MavResult};
use super::gnss_monitor::{GnssState, GnssTransition};
use super::settings::SenderSettings;
use super::vehicle::{command_long, GeoPoint, Target, VehicleView};

/// How one round of a source-set switch ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SwitchOutcome {
    /// COMMAND_ACK MAV_RESULT_ACCEPTED after `attempts` sends.
    Accepted { set: u8, attempts: u32 },
    /// The autopilot refused it; asked again after `retry_in_s` seconds.
    Rejected {
        set: u8,
        result: MavResult,
        attempts: u32,
        retry_in_s: f64,
    },
    /// No acknowledgement after every attempt of a round; asked again after `retry_in_s`.
    TimedOut {
        set: u8,
        attempts: u32,
        retry_in_s: f64,
    },
}

#[derive(Debug, Clone, Copy)]
struct InFlight {
    set: u8,
    sent_us: u64,
    /// Sends of this set in its round so far.
    attempt: u32,
}

/// First pause between rounds, µs (doubling up to [`MAX_ROUND_PAUSE_US`]).
const ROUND_PAUSE_US: u64 = 2_000_000;
const MAX_ROUND_PAUSE_US: u64 = 30_000_000;

/// Switches ArduPilot's EKF source set on GNSS transitions.
#[derive(Debug, Clone)]
pub struct SourceSwitcher {
    enabled: bool,
    gnss_set: u8,
    vision_set: u8,
    timeout_us: u64,
    max_attempts: u32,
    wanted: Option<u8>,
    acked: Option<u8>,
    attempts: u32,
    in_flight: Option<InFlight>,
    failed_rounds: u32,
    next_round_us: Option<u64>,
    vision_sent: bool,
}

impl SourceSwitcher {
    /// From the `[sender]` settings (inactive unless `switch_source_set = true`).
    pub fn from_settings(s: &SenderSettings) -> SourceSwitcher {
        SourceSwitcher {
            enabled: s.switch_source_set,
            gnss_set: s.gnss_source_set,
            vision_set: s.vision_source_set,
            timeout_us: (s.command_timeout_s * 1e6) as u64,
            max_attempts: s.command_attempts,
            wanted: None,
            acked: None,
            attempts: 0,
            in_flight: None,
            failed_rounds: 0,
            next_round_us: None,
            vision_sent: false,
        }
    }

    /// Whether switching is on.
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// The set last acknowledged, if any.
    pub fn active_set(&self) -> Option<u8> {
        self.acked
    }

    /// The set wanted but not acknowledged yet, if any.
    pub fn pending_set(&self) -> Option<u8> {
        self.wanted.filter(|&w| Some(w) != self.acked)
    }

    /// Whether the EKF may be using ExtNav: a vision-set command went out and the GNSS set
    /// has not been acknowledged since.
    pub fn ekf_may_use_vision(&self) -> bool {
        self.enabled && self.vision_sent
    }

    /// React to a GNSS transition: vision set on degradation, GNSS set on recovery. The
    /// start-up `Unknown → Good` changes nothing (the vehicle is on its GNSS set already).
    pub fn on_gnss(&mut self, tr: &GnssTransition) {
        match (tr.from, tr.to) {
            (_, GnssState::Degraded) => self.request(self.vision_set),
            (GnssState::Degraded, GnssState::Good) => self.request(self.gnss_set),
            _ => {}
        }
    }

    /// The autopilot rebooted: it is back on source set 1 (AP_NavEKF_Source starts there) and
    /// nothing in flight will be answered. While GNSS is degraded the vision set is asked for
    /// again.
    pub fn on_reboot(&mut self, gnss: GnssState) {
        self.acked = Some(1);
        self.vision_sent = false;
        self.in_flight = None;
        self.wanted = None;
        if gnss == GnssState::Degraded {
            self.request(self.vision_set);
        }
    }

    /// Ask for source set `set` (1..3).
    pub fn request(&mut self, set: u8) {
        if !self.enabled || self.wanted == Some(set) {
            return;
        }
        self.wanted = Some(set);
        self.attempts = 0;
        self.failed_rounds = 0;
        self.next_round_us = None;
    }

    /// A round failed at `t_us`: pause before the next one. Returns the pause, seconds.
    fn end_round(&mut self, t_us: u64) -> f64 {
        self.attempts = 0;
        let pause = (ROUND_PAUSE_US << self.failed_rounds.min(8)).min(MAX_ROUND_PAUSE_US);
        self.failed_rounds += 1;
        self.next_round_us = Some(t_us + pause);
        pause as f64 * 1e-6
    }

    /// The command to send at `t_us`, if one is due, or the outcome of a round that timed
    /// out. `estimate_ready`: the bridge has a plausible estimate to send now (the vision set
    /// is only asked for then).
    pub fn poll(
        &mut self,
        t_us: u64,
        target: Option<&Target>,
        estimate_ready: bool,
    ) -> (Option<MavMessage>, Option<SwitchOutcome>) {
        let Some(target) = target else {
            return (None, None);
        };
        if let Some(f) = self.in_flight {
            if t_us < f.sent_us + self.timeout_us {
                return (None, None);
            }
            self.in_flight = None;
            if self.wanted == Some(f.set) && self.attempts >= self.max_attempts {
                let attempts = self.attempts;
                let retry_in_s = self.end_round(t_us);
                let out = SwitchOutcome::TimedOut {
                    set: f.set,
                    attempts,
                    retry_in_s,
                };
                return (None, Some(out));
            }
        }
        let Some(set) = self.pending_set() else {
            return (None, None);
        };
        if self.next_round_us.is_some_and(|n| t_us < n)
            || (set == self.vision_set && !estimate_ready)
        {
            return (None, None);
        }
        let mut cmd = command_long(
            target,
            MavCmd::MAV_CMD_SET_EKF_SOURCE_SET,
            [set as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        if let MavMessage::COMMAND_LONG(c) = &mut cmd {
            c.confirmation = self.attempts.min(255) as u8;
        }
        self.attempts += 1;
        self.in_flight = Some(InFlight {
            set,
            sent_us: t_us,
            attempt: self.attempts,
        });
        if set == self.vision_set {
            self.vision_sent = true;
        }
        (Some(cmd), None)
    }

    /// Take in a COMMAND_ACK from the target received at `t_us`.
    pub fn on_ack(&mut self, t_us: u64, ack: &apm::COMMAND_ACK_DATA) -> Option<SwitchOutcome> {
        if ack.command != MavCmd::MAV_CMD_SET_EKF_SOURCE_SET {
            return None;
        }
        let f = self.in_flight.as_mut()?;
        let (set, attempts) = (f.set, f.attempt);
        match ack.result {
            MavResult::MAV_RESULT_ACCEPTED => {
                self.in_flight = None;
                self.acked = Some(set);
                if set != self.vision_set {
                    self.vision_sent = false;
                }
                if self.wanted == Some(set) {
                    self.attempts = 0;
                    self.failed_rounds = 0;
                    self.next_round_us = None;
                }
                Some(SwitchOutcome::Accepted { set, attempts })
            }
            // Still working / try again later: wait a full timeout from now.
            MavResult::MAV_RESULT_IN_PROGRESS | MavResult::MAV_RESULT_TEMPORARILY_REJECTED => {
                f.sent_us = t_us;
                None
            }
            result => {
                self.in_flight = None;
                let retry_in_s = if self.wanted == Some(set) {
                    self.end_round(t_us)
                } else {
                    0.0
                };
                Some(SwitchOutcome::Rejected {
                    set,
                    result,
                    attempts,
                    retry_in_s,
                })
            }
        }
    }
}

/// Sets the EKF origin from the site origin when the vehicle has none (opt-in).
#[derive(Debug, Clone)]
pub struct OriginSetter {
    enabled: bool,
    wait_us: u64,
    ack_timeout_us: u64,
    missing_since: Option<u64>,
    last_sent_us: Option<u64>,
    /// The old message only (the command went unanswered or unsupported).
    legacy: bool,
    awaiting_ack_since: Option<u64>,
    sent: u32,
}

impl OriginSetter {
    /// From the `[sender]` settings (inactive unless `set_origin_if_missing = true`).
    pub fn from_settings(s: &SenderSettings) -> OriginSetter {
        OriginSetter {
            enabled: s.set_origin_if_missing,
            wait_us: (s.origin_retry_s * 1e6) as u64,
            ack_timeout_us: (s.command_timeout_s * 1e6) as u64,
            missing_since: None,
            last_sent_us: None,
            legacy: false,
            awaiting_ack_since: None,
            sent: 0,
        }
    }

    /// Times the origin was sent (either way).
    pub fn sent(&self) -> u32 {
        self.sent
    }

    /// Whether the fallback SET_GPS_GLOBAL_ORIGIN is in use.
    pub fn uses_legacy_message(&self) -> bool {
        self.legacy
    }

    /// Take in a COMMAND_ACK from the target. Returns true if it answered our command.
    pub fn on_ack(&mut self, ack: &apm::COMMAND_ACK_DATA) -> bool {
        if ack.command != MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN || self.awaiting_ack_since.is_none()
        {
            return false;
        }
        self.awaiting_ack_since = None;
        match ack.result {
            MavResult::MAV_RESULT_ACCEPTED => {}
            MavResult::MAV_RESULT_UNSUPPORTED => {
                tracing::info!(
                    "the autopilot lacks MAV_CMD_DO_SET_GLOBAL_ORIGIN: using SET_GPS_GLOBAL_ORIGIN"
                );
                self.legacy = true;
                // Send the old message at once.
                self.last_sent_us = None;
            }
            other => tracing::warn!(
                "the autopilot refused the EKF origin ({other:?}): it has one already, or \
                 refuses it; asking again in {:.0} s",
                self.wait_us as f64 * 1e-6
            ),
        }
        true
    }

    /// The origin message to send at `t_us`, if due: COMMAND_INT 611, or the fallback
    /// SET_GPS_GLOBAL_ORIGIN (marked superseded in 2025, but every release in the field takes
    /// it and answers with GPS_GLOBAL_ORIGIN). `site` is the origin to set (the model's site
    /// origin, altitude above mean sea level); `unix_us` stamps the old message.
    #[allow(deprecated)]
    pub fn poll(
        &mut self,
        t_us: u64,
        unix_us: u64,
        view: &VehicleView,
        site: Option<GeoPoint>,
    ) -> Option<MavMessage> {
        let wanted = self.enabled
            && view.origin.is_none()
            && view.gnss == GnssState::Degraded
            && view.target.is_some()
            && site.is_some();
        if !wanted {
            self.missing_since = None;
            self.awaiting_ack_since = None;
            return None;
        }
        if self
            .awaiting_ack_since
            .is_some_and(|s| t_us.saturating_sub(s) >= self.ack_timeout_us)
        {
            tracing::info!(
                "no COMMAND_ACK to MAV_CMD_DO_SET_GLOBAL_ORIGIN: using SET_GPS_GLOBAL_ORIGIN"
            );
            self.awaiting_ack_since = None;
            self.legacy = true;
            self.last_sent_us = None;
        }
        let since = *self.missing_since.get_or_insert(t_us);
        let due = t_us.saturating_sub(since) >= self.wait_us
            && self
                .last_sent_us
                .is_none_or(|last| t_us.saturating_sub(last) >= self.wait_us);
        if !due {
            return None;
        }
        let (site, target) = (site?, view.target?);
        self.last_sent_us = Some(t_us);
        self.sent += 1;
        let (lat, lon) = (
            (site.lat_deg * 1e7).round() as i32,
            (site.lon_deg * 1e7).round() as i32,
        );
        if self.legacy {
            return Some(MavMessage::SET_GPS_GLOBAL_ORIGIN(
                apm::SET_GPS_GLOBAL_ORIGIN_DATA {
                    latitude: lat,
                    longitude: lon,
                    altitude: (site.alt_msl_m * 1e3).round() as i32,
                    target_system: target.system,
                    time_usec: unix_us,
                },
            ));
        }
        // The first unanswered command counts: with origin_retry_s shorter than the ACK
        // timeout a resend must not restart the wait.
        self.awaiting_ack_since.get_or_insert(t_us);
        Some(MavMessage::COMMAND_INT(apm::COMMAND_INT_DATA {
            command: MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN,
            frame: apm::MavFrame::MAV_FRAME_GLOBAL,
            x: lat,
            y: lon,
            z: site.alt_msl_m as f32,
            target_system: target.system,
            target_component: target.component,
            ..Default::default()
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use apm::{MavAutopilot, MavType};

    const S: u64 = 1_000_000;

    fn target() -> Target {
        Target {
            system: 1,
            component: 1,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
        }
    }

    fn on() -> SourceSwitcher {
        SourceSwitcher::from_settings(&SenderSettings {
            switch_source_set: true,
            ..Default::default()
        })
    }

    fn tr(from: GnssState, to: GnssState) -> GnssTransition {
        GnssTransition {
            t_us: 0,
            from,
            to,
            reasons: vec![],
        }
    }

    fn ack(result: MavResult) -> apm::COMMAND_ACK_DATA {
        apm::COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_SET_EKF_SOURCE_SET,
            result,
            ..Default::default()
        }
    }

    fn param1_and_confirmation(m: &MavMessage) -> (f32, u8) {
        match m {
            MavMessage::COMMAND_LONG(c) => {
                assert_eq!(c.command, MavCmd::MAV_CMD_SET_EKF_SOURCE_SET);
                assert_eq!((c.target_system, c.target_component), (1, 1));
                (c.param1, c.confirmation)
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn degradation_switches_to_vision_and_recovery_back() {
        let mut s = on();
        let tg = target();
        s.on_gnss(&tr(GnssState::Unknown, GnssState::Good));
        assert_eq!(s.poll(0, Some(&tg), true), (None, None));
        s.on_gnss(&tr(GnssState::Good, GnssState::Degraded));
        assert!(!s.ekf_may_use_vision());
        let (cmd, _) = s.poll(S, Some(&tg), true);
        assert_eq!(param1_and_confirmation(&cmd.unwrap()), (2.0, 0));
        assert!(
            s.ekf_may_use_vision(),
            "sent: the EKF may switch any moment"
        );
        assert_eq!(
            s.on_ack(S + 1, &ack(MavResult::MAV_RESULT_ACCEPTED)),
            Some(SwitchOutcome::Accepted {
                set: 2,
                attempts: 1
            })
        );
        assert_eq!(s.active_set(), Some(2));
        s.on_gnss(&tr(GnssState::Degraded, GnssState::Good));
        let (cmd, _) = s.poll(2 * S, Some(&tg), false);
        assert_eq!(param1_and_confirmation(&cmd.unwrap()).0, 1.0);
        assert!(s.ekf_may_use_vision(), "until set 1 is acknowledged");
        s.on_ack(2 * S + 1, &ack(MavResult::MAV_RESULT_ACCEPTED));
        assert!(!s.ekf_may_use_vision());
    }

    #[test]
    fn the_vision_set_waits_for_a_plausible_estimate() {
        let mut s = on();
        let tg = target();
        s.on_gnss(&tr(GnssState::Good, GnssState::Degraded));
        for i in 0..50 {
            assert_eq!(s.poll(i * S / 10, Some(&tg), false), (None, None));
        }
        assert!(!s.ekf_may_use_vision());
        let (cmd, _) = s.poll(5 * S, Some(&tg), true);
        assert_eq!(param1_and_confirmation(&cmd.unwrap()).0, 2.0);
    }

    #[test]
    fn unanswered_commands_are_retried_in_rounds_never_given_up() {
        let mut s = on();
        let tg = target();
        s.request(2);
        // No target yet: nothing is sent and no attempt is used.
        assert_eq!(s.poll(0, None, true), (None, None));
        let mut sends = Vec::new();
        let mut outcomes = Vec::new();
        for i in 0..200 {
            let t = i * S / 4;
            let (cmd, out) = s.poll(t, Some(&tg), true);
            if let Some(c) = cmd {
                sends.push((t, param1_and_confirmation(&c).1));
            }
            outcomes.extend(out);
        }
        let confirmations: Vec<u8> = sends.iter().map(|s| s.1).collect();
        assert_eq!(&confirmations[..7], &[0, 1, 2, 3, 4, 0, 1]);
        assert_eq!(
            outcomes[0],
            SwitchOutcome::TimedOut {
                set: 2,
                attempts: 5,
                retry_in_s: 2.0
            }
        );
        // Round 1 at 0..4 s, timeout at 5 s, pause 2 s: round 2 starts at 7 s; the next
        // pause is 4 s.
        assert_eq!(sends[5].0, 7 * S);
        assert!(matches!(
            outcomes[1],
            SwitchOutcome::TimedOut { retry_in_s, .. } if retry_in_s == 4.0
        ));
        assert_eq!(s.pending_set(), Some(2), "still wanted after 50 s");
    }

    #[test]
    fn refusals_are_retried_and_answers_belong_to_the_command_in_flight() {
        let mut s = on();
        let tg = target();
        s.request(3);
        s.poll(0, Some(&tg), true);
        assert_eq!(
            s.on_ack(10, &ack(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)),
            None
        );
        // The retry waits a full timeout from the answer.
        assert_eq!(s.poll(S, Some(&tg), true).0, None);
        assert!(s.poll(S + 10, Some(&tg), true).0.is_some());
        assert_eq!(
            s.on_ack(S + 20, &ack(MavResult::MAV_RESULT_DENIED)),
            Some(SwitchOutcome::Rejected {
                set: 3,
                result: MavResult::MAV_RESULT_DENIED,
                attempts: 2,
                retry_in_s: 2.0
            })
        );
        // Asked again after the pause, not given up.
        assert_eq!(s.poll(2 * S, Some(&tg), true).0, None);
        assert_eq!(s.poll(3 * S + 19, Some(&tg), true).0, None);
        let (cmd, _) = s.poll(3 * S + 20, Some(&tg), true);
        assert_eq!(param1_and_confirmation(&cmd.unwrap()), (3.0, 0));
        // A newer wish waits for the answer to the command in flight, which is for set 3.
        s.request(1);
        assert_eq!(s.poll(3 * S + 21, Some(&tg), true).0, None);
        assert_eq!(
            s.on_ack(3 * S + 22, &ack(MavResult::MAV_RESULT_ACCEPTED)),
            Some(SwitchOutcome::Accepted {
                set: 3,
                attempts: 1
            })
        );
        let (cmd, _) = s.poll(3 * S + 23, Some(&tg), true);
        assert_eq!(param1_and_confirmation(&cmd.unwrap()), (1.0, 0));
        // Acks for other commands are not ours.
        let other = apm::COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            ..ack(MavResult::MAV_RESULT_ACCEPTED)
        };
        assert_eq!(s.on_ack(3 * S + 4, &other), None);
        assert_eq!(s.pending_set(), Some(1));
    }

    #[test]
    fn a_reboot_while_degraded_switches_again() {
        let mut s = on();
        let tg = target();
        s.on_gnss(&tr(GnssState::Good, GnssState::Degraded));
        s.poll(0, Some(&tg), true);
        s.on_ack(1, &ack(MavResult::MAV_RESULT_ACCEPTED));
        s.request(2);
        assert_eq!(s.poll(S, Some(&tg), true).0, None, "already active");
        s.on_reboot(GnssState::Degraded);
        assert!(!s.ekf_may_use_vision(), "rebooted onto set 1");
        let (cmd, _) = s.poll(2 * S, Some(&tg), true);
        assert_eq!(param1_and_confirmation(&cmd.unwrap()).0, 2.0);
        let mut s = on();
        s.on_reboot(GnssState::Good);
        assert_eq!(s.poll(0, Some(&tg), true), (None, None));
    }

    #[test]
    fn disabled_switcher_never_sends() {
        let mut s = SourceSwitcher::from_settings(&SenderSettings {
            switch_source_set: false,
            ..Default::default()
        });
        s.on_gnss(&tr(GnssState::Good, GnssState::Degraded));
        assert_eq!(s.poll(0, Some(&target()), true), (None, None));
        assert!(!s.ekf_may_use_vision());
    }

    fn origin_setter() -> OriginSetter {
        OriginSetter::from_settings(&SenderSettings {
            set_origin_if_missing: true,
            ..Default::default()
        })
    }

    fn origin_ack(result: MavResult) -> apm::COMMAND_ACK_DATA {
        apm::COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN,
            result,
            ..Default::default()
        }
    }

    const SITE: GeoPoint = GeoPoint {
        lat_deg: 47.3977419,
        lon_deg: 8.5455938,
        alt_msl_m: 488.1,
    };

    fn lost() -> VehicleView {
        VehicleView {
            target: Some(target()),
            gnss: GnssState::Degraded,
            ..Default::default()
        }
    }

    #[test]
    #[allow(deprecated)]
    fn origin_prefers_the_acknowledged_command_and_falls_back_when_unsupported() {
        let view = lost();
        let mut o = origin_setter();
        assert!(o.poll(0, 7, &view, Some(SITE)).is_none());
        assert!(o.poll(4 * S, 7, &view, Some(SITE)).is_none());
        match o.poll(5 * S, 7, &view, Some(SITE)).unwrap() {
            MavMessage::COMMAND_INT(c) => {
                assert_eq!(c.command, MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN);
                assert_eq!(c.frame, apm::MavFrame::MAV_FRAME_GLOBAL);
                assert_eq!((c.x, c.y), (473_977_419, 85_455_938));
                assert!((c.z - 488.1).abs() < 1e-4);
                assert_eq!((c.target_system, c.target_component), (1, 1));
            }
            other => panic!("{other:?}"),
        }
        // Accepted: no fallback; the next attempt (origin still not reported) is the command.
        assert!(o.on_ack(&origin_ack(MavResult::MAV_RESULT_ACCEPTED)));
        assert!(matches!(
            o.poll(10 * S, 7, &view, Some(SITE)),
            Some(MavMessage::COMMAND_INT(_))
        ));
        // UNSUPPORTED: the old message goes out at once, and from then on.
        assert!(o.on_ack(&origin_ack(MavResult::MAV_RESULT_UNSUPPORTED)));
        match o.poll(10 * S + 1, 7, &view, Some(SITE)).unwrap() {
            MavMessage::SET_GPS_GLOBAL_ORIGIN(d) => {
                assert_eq!(
                    (d.latitude, d.longitude, d.altitude),
                    (473_977_419, 85_455_938, 488_100)
                );
                assert_eq!((d.target_system, d.time_usec), (1, 7));
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            o.poll(20 * S, 7, &view, Some(SITE)),
            Some(MavMessage::SET_GPS_GLOBAL_ORIGIN(_))
        ));
        assert!(o.uses_legacy_message());
        assert!(
            !o.on_ack(&origin_ack(MavResult::MAV_RESULT_ACCEPTED)),
            "nothing awaited"
        );
    }

    #[test]
    #[allow(deprecated)]
    fn an_unanswered_origin_command_falls_back_to_the_old_message() {
        let view = lost();
        let mut o = origin_setter();
        o.poll(0, 0, &view, Some(SITE));
        assert!(matches!(
            o.poll(5 * S, 0, &view, Some(SITE)),
            Some(MavMessage::COMMAND_INT(_))
        ));
        // Counter-check: within the ACK timeout nothing else goes out.
        assert!(o.poll(5 * S + 900_000, 0, &view, Some(SITE)).is_none());
        assert!(matches!(
            o.poll(6 * S, 0, &view, Some(SITE)),
            Some(MavMessage::SET_GPS_GLOBAL_ORIGIN(_))
        ));
        // Resends faster than the ACK timeout do not restart the wait.
        let mut o = OriginSetter::from_settings(&SenderSettings {
            set_origin_if_missing: true,
            origin_retry_s: 0.5,
            ..Default::default()
        });
        let kinds: Vec<bool> = (0..8)
            .filter_map(|i| o.poll(i * S / 4, 0, &view, Some(SITE)))
            .map(|m| matches!(m, MavMessage::COMMAND_INT(_)))
            .collect();
        assert_eq!(kinds, vec![true, true, false]);
    }

    #[test]
    fn origin_is_set_only_when_missing_and_gnss_lost() {
        let mut view = lost();
        let mut o = origin_setter();
        assert!(o.poll(0, 7, &view, Some(SITE)).is_none());
        assert!(o.poll(5 * S, 7, &view, Some(SITE)).is_some());
        o.on_ack(&origin_ack(MavResult::MAV_RESULT_ACCEPTED));
        assert!(o.poll(6 * S, 7, &view, Some(SITE)).is_none());
        assert!(o.poll(10 * S, 7, &view, Some(SITE)).is_some());
        // Once the vehicle reports an origin, nothing more.
        view.origin = Some(SITE);
        assert!(o.poll(20 * S, 7, &view, Some(SITE)).is_none());
        assert_eq!(o.sent(), 2);
        // Good GNSS, no site origin, or not opted in: never.
        view.origin = None;
        let good = VehicleView {
            gnss: GnssState::Good,
            ..view
        };
        let mut o = origin_setter();
        assert!(o.poll(0, 0, &good, Some(SITE)).is_none());
        assert!(o.poll(60 * S, 0, &good, Some(SITE)).is_none());
        assert!(o.poll(120 * S, 0, &view, None).is_none());
        let mut off = OriginSetter::from_settings(&SenderSettings::default());
        assert!(off.poll(0, 0, &view, Some(SITE)).is_none());
        assert!(off.poll(60 * S, 0, &view, Some(SITE)).is_none());
    }
}
