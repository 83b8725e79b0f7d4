//! The pure heart of the autopilot session: every pure link stage behind one state machine
//! that takes received messages and ticks (time passed in) and gives back the messages to
//! send, the events worth telling, and the [`VehicleView`] the camera pipeline reads.
//!
//! [`super::session::Session`] runs it against a real link in a task; the offline SITL
//! driver ([`crate::sitl::offline`]) runs it against a simulated vehicle on simulated time,
//! so both see the same vehicle view from the same messages.

use mavlink::MavHeader;

use super::apm::{MavCmd, MavMessage, MavResult};
use super::autopilot::{AutopilotTracker, TrackerConfig, TrackerEvent};
use super::commands::{OriginSetter, SourceSwitcher, SwitchOutcome};
use super::gnss_monitor::{GnssMonitor, GnssState, GnssTransition};
use super::heartbeat::{companion_heartbeat, HeartbeatSchedule};
use super::session::{SessionConfig, SessionEvent};
use super::vehicle::{Stamped, VehiclePosition, VehicleView};
use crate::config::AutoOr;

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
        }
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
            self.on_gnss_transition(tr);
        }
    }

    fn on_ack(&mut self, t: u64, ack: &super::apm::COMMAND_ACK_DATA) {
        if let Some(out) = self.switcher.on_ack(t, ack) {
            self.on_switch_outcome(out);
            return;
        }
        let refused = !matches!(
            ack.result,
            MavResult::MAV_RESULT_ACCEPTED | MavResult::MAV_RESULT_IN_PROGRESS
        );
        if ack.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL && refused {
            self.interval_refusals += 1;
            if self.interval_refusals == 1 {
                tracing::warn!(
                    "the autopilot refused MAV_CMD_SET_MESSAGE_INTERVAL ({:?}); configure its \
                     stream rates (SRx_*) instead",
                    ack.result
                );
            }
        } else {
            tracing::debug!("COMMAND_ACK {:?}: {:?}", ack.command, ack.result);
        }
    }

    fn on_tracker_event(&mut self, t: u64, e: TrackerEvent) {
        match e {
            TrackerEvent::TargetSelected(target) => {
                tracing::info!(
                    "serving autopilot system {} component {} ({:?}, {:?})",
                    target.system,
                    target.component,
                    target.autopilot,
                    target.mavtype
                );
                self.gnss.note_autopilot(t);
                if self.cfg.link.system_id == AutoOr::Auto {
                    self.adopt_system_id = Some(target.system);
                }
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

    fn on_gnss_transition(&mut self, tr: GnssTransition) {
        if tr.to == GnssState::Degraded {
            tracing::warn!("{tr}");
        } else {
            tracing::info!("{tr}");
        }
        self.switcher.on_gnss(&tr);
        self.events.push(SessionEvent::Gnss(tr));
    }

    fn on_switch_outcome(&mut self, out: SwitchOutcome) {
        match out {
            SwitchOutcome::Accepted { set, attempts } => {
                tracing::info!("EKF source set {set} accepted (after {attempts} attempt(s))")
            }
            SwitchOutcome::Rejected { set, result, .. } => {
                tracing::warn!("EKF source set {set} refused by the autopilot: {result:?}")
            }
            SwitchOutcome::TimedOut { set, attempts } => tracing::warn!(
                "EKF source set {set}: no COMMAND_ACK after {attempts} attempts; giving up"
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
            self.on_gnss_transition(tr);
        }
        if link_up {
            let target = self.tracker.target();
            let (cmd, outcome) = self.switcher.poll(t, target.as_ref());
            self.outbox.extend(cmd);
            if let Some(out) = outcome {
                self.on_switch_outcome(out);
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
