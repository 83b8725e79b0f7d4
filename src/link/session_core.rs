//! The pure heart of the autopilot session: every pure link stage behind one state machine
//! that takes received messages and ticks (time passed in) and gives back the messages to
//! send, the events worth telling, and the [`VehicleView`] the camera pipeline reads.
//!
//! [`super::session::Session`] runs it against a real link in a task; the offline SITL
//! driver ([`crate::sitl::offline`]) runs it against a simulated vehicle on simulated time,
//! so both see the same vehicle view from the same messages.

use mavlink::MavHeader;

use super::apm::{MavAutopilot, MavCmd, MavMessage, MavResult};
use super::autopilot::{AutopilotTracker, TrackerConfig, TrackerEvent};
use super::commands::{OriginSetter, SourceSwitcher, SwitchOutcome};
use super::gnss_monitor::{GnssMonitor, GnssState, GnssTransition};
use super::heartbeat::{companion_heartbeat, HeartbeatSchedule};
use super::operator::{Notifier, OperatorEvent};
use super::param_check::{expected_for, Finding, ParamCheck};
use super::session::{SessionConfig, SessionEvent};
use super::vehicle::{Stamped, VehiclePosition, VehicleView};
use crate::check::AutoOr;

/// The session's pure state.
pub struct SessionCore {
    cfg: SessionConfig,
    tracker: AutopilotTracker,
    gnss: GnssMonitor,
    switcher: SourceSwitcher,
    origin_setter: OriginSetter,
    heartbeat: HeartbeatSchedule,
    /// Our (system, component) identity on the link.
    identity: (u8, u8),
    /// A system id the link should adopt (the vehicle's, when ours is "auto").
    adopt_system_id: Option<u8>,
    outbox: Vec<MavMessage>,
    events: Vec<SessionEvent>,
    interval_refusals: u32,
    last_tick_us: Option<u64>,
    t_floor: u64,
    last_good_position: Option<Stamped<VehiclePosition>>,
    last_good_accuracy_m: Option<(f64, f64)>,
    estimate_ready: bool,
    notifier: Notifier,
    params: Option<ParamCheck>,
}

impl SessionCore {
    /// A session that has heard nothing yet, speaking as `identity` (system, component).
    pub fn new(cfg: SessionConfig, identity: (u8, u8)) -> SessionCore {
        SessionCore {
            tracker: AutopilotTracker::new(TrackerConfig::from_settings(&cfg.link)),
            gnss: GnssMonitor::new(cfg.gnss.clone()),
            switcher: SourceSwitcher::from_settings(&cfg.sender),
            origin_setter: OriginSetter::from_settings(&cfg.sender),
            heartbeat: HeartbeatSchedule::new(),
            cfg,
            identity,
            adopt_system_id: None,
            outbox: Vec::new(),
            events: Vec::new(),
            interval_refusals: 0,
            last_tick_us: None,
            t_floor: 0,
            last_good_position: None,
            last_good_accuracy_m: None,
            estimate_ready: false,
            notifier: Notifier::default(),
            params: None,
        }
    }

    /// Tell the pilot (STATUSTEXT to the ground station, rate-limited per kind) at `t_us`.
    pub fn notify(&mut self, t_us: u64, ev: OperatorEvent) {
        if self.tracker.target().is_none() {
            return;
        }
        if let Some(m) = self.notifier.message(t_us, &ev) {
            self.outbox.push(m);
        }
    }

    fn on_param_finding(&mut self, f: Finding) {
        match &f {
            Finding::Wrong { .. } => tracing::warn!("{f}"),
            Finding::Unanswered { .. } => tracing::info!("{f}"),
            Finding::Ok { .. } => tracing::debug!("{f}"),
        }
        self.events.push(SessionEvent::Param(f));
    }

    /// Whether the bridge has a plausible estimate to send now (its integrity gate accepted
    /// the latest frame's): the switch to the vision source set waits for one.
    pub fn set_estimate_ready(&mut self, ready: bool) {
        self.estimate_ready = ready;
    }

    /// The configuration it runs with.
    pub fn config(&self) -> &SessionConfig {
        &self.cfg
    }

    /// What the camera pipeline needs to know about the vehicle now.
    pub fn view(&self) -> VehicleView {
        let mut v = self.tracker.view(self.gnss.state());
        v.last_good_position = self.last_good_position;
        v.last_good_accuracy_m = self.last_good_accuracy_m;
        v.ekf_may_use_vision = self.switcher.ekf_may_use_vision();
        v
    }

    /// Messages to send, in order (taking them empties the queue).
    pub fn take_outbox(&mut self) -> Vec<MavMessage> {
        std::mem::take(&mut self.outbox)
    }

    /// Events since the last call.
    pub fn take_events(&mut self) -> Vec<SessionEvent> {
        std::mem::take(&mut self.events)
    }

    /// A system id the link should switch to, once (then call [`Self::set_identity`]).
    pub fn take_identity_change(&mut self) -> Option<u8> {
        self.adopt_system_id.take()
    }

    /// Our identity changed (the link adopted another system id).
    pub fn set_identity(&mut self, identity: (u8, u8)) {
        self.identity = identity;
    }

    /// Whether a tick is due at `t_us` (`tick` apart).
    pub fn tick_due(&self, t_us: u64) -> bool {
        let tick_us = self.cfg.tick.as_micros() as u64;
        self.last_tick_us.is_none_or(|l| t_us >= l + tick_us)
    }

    /// Time as the pure stages see it: never earlier than anything they were already given
    /// (a message stamped by the reader just before a tick is processed just after it).
    fn monotonic(&mut self, t: u64) -> u64 {
        self.t_floor = self.t_floor.max(t);
        self.t_floor
    }

    /// Take in one message received at monotonic `t_us`.
    pub fn on_received(&mut self, t_us: u64, header: &MavHeader, message: &MavMessage) {
        let t = self.monotonic(t_us);
        let mut events = Vec::new();
        let ours = self.tracker.on_message(t, header, message, &mut events);
        for e in events {
            self.on_tracker_event(t, e);
        }
        if !ours {
            return;
        }
        self.gnss.note_link(t);
        let tr = match message {
            MavMessage::GPS_RAW_INT(g) => self.gnss.on_gps_raw(t, g),
            MavMessage::GPS2_RAW(g) => self.gnss.on_gps2_raw(t, g),
            MavMessage::EKF_STATUS_REPORT(e) => self.gnss.on_ekf_status(t, e),
            MavMessage::GLOBAL_POSITION_INT(g) => {
                // The last position known without the camera: GNSS judged good and every
                // check passing right now (a fix that is about to be declared degraded has
                // already stopped passing).
                if self.gnss.state() == GnssState::Good && self.gnss.faults(t).is_empty() {
                    self.last_good_position = Some(Stamped {
                        t_us: t,
                        value: VehiclePosition::from_global(g),
                    });
                    // h_acc / v_acc are MAVLink 2 extensions, 0 when the receiver does not
                    // report them.
                    self.last_good_accuracy_m = self.tracker.gps_raw().and_then(|r| {
                        let (h, v) = (r.value.h_acc, r.value.v_acc);
                        (h > 0 && v > 0).then_some((h as f64 * 1e-3, v as f64 * 1e-3))
                    });
                }
                None
            }
            MavMessage::PARAM_VALUE(p) => {
                if let Some(f) = self.params.as_mut().and_then(|c| c.on_param_value(p)) {
                    self.on_param_finding(f);
                }
                None
            }
            MavMessage::TIMESYNC(ts) if ts.tc1 == 0 => {
                self.answer_timesync(t_us, header, ts);
                None
            }
            MavMessage::COMMAND_ACK(ack) => {
                let (our_sys, our_comp) = self.identity;
                let for_us = (ack.target_system == 0 || ack.target_system == our_sys)
                    && (ack.target_component == 0 || ack.target_component == our_comp);
                if for_us {
                    self.on_ack(t, ack);
                }
                None
            }
            _ => None,
        };
        if let Some(tr) = tr {
            self.on_gnss_transition(t, tr);
        }
    }

    /// Answer a TIMESYNC request (`tc1 == 0`) as the MAVLink spec asks: `tc1` = our time in
    /// ns, `ts1` echoed, targeted to the requester. Our time is the monotonic clock that
    /// stamps VISION_POSITION_ESTIMATE `usec` (received at `t_us`): PX4 maps `usec` through
    /// the offset it estimates from these round trips (mavlink_timesync.cpp, Timesync.hpp
    /// `sync_stamp`) and uses the arrival time until it has converged.
    fn answer_timesync(&mut self, t_us: u64, header: &MavHeader, ts: &super::apm::TIMESYNC_DATA) {
        let (our_sys, our_comp) = self.identity;
        let for_us = (ts.target_system == 0 || ts.target_system == our_sys)
            && (ts.target_component == 0 || ts.target_component == our_comp);
        if !for_us {
            return;
        }
        self.outbox
            .push(MavMessage::TIMESYNC(super::apm::TIMESYNC_DATA {
                tc1: (t_us.max(1) as i64).saturating_mul(1000),
                ts1: ts.ts1,
                target_system: header.system_id.min(255) as u8,
                target_component: header.component_id,
            }));
    }

    fn is_px4(&self) -> bool {
        self.tracker
            .target()
            .is_some_and(|t| t.autopilot == MavAutopilot::MAV_AUTOPILOT_PX4)
    }

    fn on_ack(&mut self, t: u64, ack: &super::apm::COMMAND_ACK_DATA) {
        if let Some(out) = self.switcher.on_ack(t, ack) {
            self.on_switch_outcome(t, out);
            return;
        }
        if self.origin_setter.on_ack(ack) {
            return;
        }
        let refused = !matches!(
            ack.result,
            MavResult::MAV_RESULT_ACCEPTED | MavResult::MAV_RESULT_IN_PROGRESS
        );
        if ack.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL && refused {
            self.interval_refusals += 1;
            if self.interval_refusals == 1 {
                let advice = if self.is_px4() {
                    "add the streams to its MAVLink instance (mavlink stream -d <dev> -s \
                     GPS_RAW_INT -r 5, or MAV_n_MODE)"
                } else {
                    "set its stream rates for this link: MAVn_* parameters (ArduPilot 4.7 and \
                     later), SRn_* before (EXT_STAT for GPS_RAW_INT, POSITION, EXTRA1)"
                };
                tracing::warn!(
                    "the autopilot refused MAV_CMD_SET_MESSAGE_INTERVAL ({:?}); {advice}",
                    ack.result
                );
            }
        } else {
            tracing::debug!("COMMAND_ACK {:?}: {:?}", ack.command, ack.result);
        }
    }

    fn on_tracker_event(&mut self, _t: u64, e: TrackerEvent) {
        match e {
            TrackerEvent::TargetSelected(target) => {
                tracing::info!(
                    "serving autopilot system {} component {} ({:?}, {:?})",
                    target.system,
                    target.component,
                    target.autopilot,
                    target.mavtype
                );
                if self.cfg.link.system_id == AutoOr::Auto {
                    self.adopt_system_id = Some(target.system);
                }
                if target.autopilot == MavAutopilot::MAV_AUTOPILOT_PX4 && self.switcher.enabled() {
                    tracing::warn!(
                        "sender.switch_source_set is ArduPilot's (EK3_SRCn_*): off on PX4, whose \
                         EKF2 fuses vision alongside GNSS (EKF2_EV_CTRL)"
                    );
                }
                self.params = Some(ParamCheck::new(expected_for(
                    target.autopilot,
                    self.cfg.sender.vision_source_set,
                )));
                self.events.push(SessionEvent::TargetSelected(target));
            }
            TrackerEvent::Rebooted(cause) => {
                tracing::warn!(
                    "autopilot reboot detected ({cause:?}): reading the EKF origin again"
                );
                self.switcher.on_reboot(self.gnss.state());
                self.events.push(SessionEvent::Rebooted(cause));
            }
            TrackerEvent::OriginReceived { origin, changed } => {
                tracing::info!(
                    "EKF origin {:.7}, {:.7}, {:.2} m AMSL{}",
                    origin.lat_deg,
                    origin.lon_deg,
                    origin.alt_msl_m,
                    if changed { " (changed)" } else { "" }
                );
                self.events
                    .push(SessionEvent::OriginReceived { origin, changed });
            }
        }
    }

    fn on_gnss_transition(&mut self, t: u64, tr: GnssTransition) {
        if tr.to == GnssState::Degraded {
            tracing::warn!("{tr}");
            let why = tr
                .reasons
                .first()
                .map_or_else(|| "no report".to_string(), |r| r.to_string());
            self.notify(t, OperatorEvent::GnssLost(why));
        } else {
            tracing::info!("{tr}");
            if tr.from == GnssState::Degraded {
                self.notify(t, OperatorEvent::GnssBack);
            }
        }
        self.switcher.on_gnss(&tr);
        self.events.push(SessionEvent::Gnss(tr));
    }

    fn on_switch_outcome(&mut self, t: u64, out: SwitchOutcome) {
        let ev = match out {
            SwitchOutcome::Accepted { set, .. } if set == self.cfg.sender.vision_source_set => {
                OperatorEvent::OnVision { set }
            }
            SwitchOutcome::Accepted { set, .. } => OperatorEvent::OnGnss { set },
            SwitchOutcome::Rejected { set, result, .. } => OperatorEvent::SwitchFailed {
                set,
                why: format!(
                    "refused ({})",
                    format!("{result:?}").trim_start_matches("MAV_RESULT_")
                ),
            },
            SwitchOutcome::TimedOut { set, .. } => OperatorEvent::SwitchFailed {
                set,
                why: "unanswered".into(),
            },
        };
        self.notify(t, ev);
        match out {
            SwitchOutcome::Accepted { set, attempts } => {
                tracing::info!("EKF source set {set} accepted (after {attempts} attempt(s))")
            }
            SwitchOutcome::Rejected {
                set,
                result,
                retry_in_s,
                ..
            } => tracing::warn!(
                "EKF source set {set} refused by the autopilot: {result:?}; asking again in \
                 {retry_in_s:.0} s"
            ),
            SwitchOutcome::TimedOut {
                set,
                attempts,
                retry_in_s,
            } => tracing::warn!(
                "EKF source set {set}: no COMMAND_ACK after {attempts} attempts; asking again \
                 in {retry_in_s:.0} s"
            ),
        }
        self.events.push(SessionEvent::SourceSwitch(out));
    }

    /// Time-driven work at monotonic `t_us` (UNIX `unix_us`): heartbeat, stream and origin
    /// requests, GNSS silence and hysteresis, switch retries. `link_up`: frames can be written
    /// now (attempts are only spent then: a switch asked for during a link outage goes out
    /// when the link is back).
    pub fn on_tick(&mut self, t_us: u64, unix_us: u64, link_up: bool) {
        let t = self.monotonic(t_us);
        self.last_tick_us = Some(t);
        if self.heartbeat.due(t) {
            self.outbox.push(companion_heartbeat());
        }
        self.tracker.poll(t, &mut self.outbox);
        if let Some(tr) = self.gnss.poll(t) {
            self.on_gnss_transition(t, tr);
        }
        if let (Some(check), Some(target)) = (self.params.as_mut(), self.tracker.target()) {
            for f in check.poll(t, &target, &mut self.outbox) {
                self.on_param_finding(f);
            }
        }
        if link_up && !self.is_px4() {
            let target = self.tracker.target();
            let (cmd, outcome) = self.switcher.poll(t, target.as_ref(), self.estimate_ready);
            self.outbox.extend(cmd);
            if let Some(out) = outcome {
                self.on_switch_outcome(t, out);
            }
        }
        let view = self.view();
        if let Some(m) = self
            .origin_setter
            .poll(t, unix_us, &view, self.cfg.site_origin)
        {
            if let Some(site) = self.cfg.site_origin {
                tracing::warn!(
                    "no EKF origin from the autopilot and GNSS degraded: setting it to the site \
                     origin {:.7}, {:.7}, {:.2} m AMSL",
                    site.lat_deg,
                    site.lon_deg,
                    site.alt_msl_m
                );
                self.outbox.push(m);
                self.events.push(SessionEvent::OriginSet(site));
            }
        }
    }
}

#[cfg(test)]
#[path = "session_core_tests.rs"]
mod tests;
