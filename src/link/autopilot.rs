//! What groundcam knows about the vehicle: a pure state machine fed with received messages.
//!
//! - **Target**: the first HEARTBEAT from an autopilot (autopilot type not
//!   MAV_AUTOPILOT_INVALID, vehicle type not a GCS, companion, gimbal, camera...) picks the
//!   system and component served, unless the config names them. Everything from other
//!   systems or components is ignored afterwards.
//! - **Latest telemetry**: ATTITUDE, GPS_RAW_INT, GPS2_RAW, GLOBAL_POSITION_INT,
//!   EKF_STATUS_REPORT, GPS_GLOBAL_ORIGIN, each with its receipt time.
//! - **Reboots**: `time_boot_ms` going back, or a heartbeat gap longer than `reboot_gap_s`.
//!   A reboot forgets the EKF origin (it must be read again: a vehicle may come back with
//!   another one) and bumps `reset_epoch`, which the sender turns into a new `reset_counter`.
//! - **Requests**: every wanted stream is asked for with MAV_CMD_SET_MESSAGE_INTERVAL (511) as
//!   soon as the target is selected (ArduPilot 4.7 streams nothing by default on a link whose
//!   `MAVn_*` rates are 0), and again whenever it arrives at less than half its rate; a
//!   missing origin with MAV_CMD_REQUEST_MESSAGE (512). EKF_STATUS_REPORT is ArduPilot's
//!   (ardupilotmega.xml) and not asked of PX4.
//!   Unanswered requests are repeated with a doubling delay (autopilots forget message
//!   intervals on reboot, and radios drop commands).

use mavlink::{MavHeader, MessageData};

use super::apm::{self, MavAutopilot, MavCmd, MavMessage, MavType};
use super::gnss_monitor::GnssState;
use super::settings::LinkSettings;
use super::vehicle::{
    command_long, Attitude, GeoPoint, Stamped, Target, VehiclePosition, VehicleView,
};
use crate::check::AutoOr;

/// Longest step back of `time_boot_ms` that is still taken as reordering, not a reboot, ms.
const BOOT_TIME_TOLERANCE_MS: u32 = 500;
/// Longest delay between repeated requests, µs.
const MAX_RETRY_US: u64 = 30_000_000;

/// Why a reboot was declared.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RebootCause {
    /// `time_boot_ms` went from `from_ms` back to `to_ms`.
    BootTimeWentBack { from_ms: u32, to_ms: u32 },
    /// No heartbeat for `gap_ms`.
    HeartbeatGap { gap_ms: u64 },
}

/// Something the tracker noticed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TrackerEvent {
    TargetSelected(Target),
    Rebooted(RebootCause),
    /// GPS_GLOBAL_ORIGIN arrived; `changed` when it differs from the one known before.
    OriginReceived {
        origin: GeoPoint,
        changed: bool,
    },
}

/// Tracker parameters (from `[link]`).
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerConfig {
    pub target_system: Option<u8>,
    pub target_component: Option<u8>,
    /// Heartbeat gap taken as a reboot, µs.
    pub reboot_gap_us: u64,
    /// Stream judging window and first retry delay, µs.
    pub retry_us: u64,
    /// Wanted streams: (message id, rate Hz).
    pub streams: Vec<(u32, f64)>,
}

impl TrackerConfig {
    /// From the `[link]` settings.
    pub fn from_settings(s: &LinkSettings) -> TrackerConfig {
        let opt = |a: AutoOr<u8>| match a {
            AutoOr::Auto => None,
            AutoOr::Value(v) => Some(v),
        };
        TrackerConfig {
            target_system: opt(s.target_system),
            target_component: opt(s.target_component),
            reboot_gap_us: (s.reboot_gap_s * 1e6) as u64,
            retry_us: (s.request_retry_s * 1e6) as u64,
            streams: vec![
                (24, s.gps_raw_hz),         // GPS_RAW_INT
                (33, s.global_position_hz), // GLOBAL_POSITION_INT
                (30, s.attitude_hz),        // ATTITUDE
                (193, s.ekf_status_hz),     // EKF_STATUS_REPORT
            ],
        }
    }
}

/// Repeats an action with a doubling delay until reset.
#[derive(Debug, Clone)]
pub(crate) struct RetryPace {
    base_us: u64,
    next_due: Option<u64>,
    attempts: u32,
}

impl RetryPace {
    pub(crate) fn new(base_us: u64) -> RetryPace {
        RetryPace {
            base_us,
            next_due: None,
            attempts: 0,
        }
    }

    /// Is an attempt due at `t`? If so, it is recorded.
    pub(crate) fn fire(&mut self, t: u64) -> bool {
        if self.next_due.is_some_and(|due| t < due) {
            return false;
        }
        let delay = (self.base_us << self.attempts.min(16)).min(MAX_RETRY_US);
        self.attempts += 1;
        self.next_due = Some(t + delay);
        true
    }

    pub(crate) fn reset(&mut self) {
        self.next_due = None;
        self.attempts = 0;
    }
}

#[derive(Debug, Clone)]
struct StreamWatch {
    id: u32,
    hz: f64,
    window_start: u64,
    window_us: u64,
    count: u32,
    starved: bool,
    pace: RetryPace,
}

/// The vehicle-state machine. Feed every received message to [`on_message`](Self::on_message)
/// and call [`poll`](Self::poll) a few times a second for the requests it wants sent.
#[derive(Debug, Clone)]
pub struct AutopilotTracker {
    cfg: TrackerConfig,
    target: Option<Target>,
    last_heartbeat: Option<u64>,
    boot_ms_high: Option<u32>,
    attitude: Option<Attitude>,
    gps_raw: Option<Stamped<apm::GPS_RAW_INT_DATA>>,
    gps2_raw: Option<Stamped<apm::GPS2_RAW_DATA>>,
    global_position: Option<Stamped<apm::GLOBAL_POSITION_INT_DATA>>,
    ekf_status: Option<Stamped<apm::EKF_STATUS_REPORT_DATA>>,
    origin: Option<GeoPoint>,
    origin_pace: RetryPace,
    streams: Vec<StreamWatch>,
    reset_epoch: u32,
    reboots: u32,
    requests_sent: u64,
}

pub(crate) fn is_vehicle_autopilot(hb: &apm::HEARTBEAT_DATA) -> bool {
    use MavType::*;
    hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
        && !matches!(
            hb.mavtype,
            MAV_TYPE_GCS
                | MAV_TYPE_ONBOARD_CONTROLLER
                | MAV_TYPE_GIMBAL
                | MAV_TYPE_CAMERA
                | MAV_TYPE_ADSB
                | MAV_TYPE_ODID
                | MAV_TYPE_ANTENNA_TRACKER
                | MAV_TYPE_FLARM
                | MAV_TYPE_SERVO
                | MAV_TYPE_BATTERY
                | MAV_TYPE_CHARGING_STATION
                | MAV_TYPE_LOG
                | MAV_TYPE_OSD
                | MAV_TYPE_IMU
                | MAV_TYPE_GPS
                | MAV_TYPE_WINCH
                | MAV_TYPE_GENERIC
        )
}

impl AutopilotTracker {
    /// A tracker that has seen nothing yet.
    pub fn new(cfg: TrackerConfig) -> AutopilotTracker {
        let streams = cfg
            .streams
            .iter()
            .map(|&(id, hz)| StreamWatch {
                id,
                hz,
                window_start: 0,
                window_us: cfg.retry_us.min(1_000_000),
                count: 0,
                starved: false,
                pace: RetryPace::new(cfg.retry_us),
            })
            .collect();
        AutopilotTracker {
            origin_pace: RetryPace::new(cfg.retry_us),
            cfg,
            target: None,
            last_heartbeat: None,
            boot_ms_high: None,
            attitude: None,
            gps_raw: None,
            gps2_raw: None,
            global_position: None,
            ekf_status: None,
            origin: None,
            streams,
            reset_epoch: 0,
            reboots: 0,
            requests_sent: 0,
        }
    }

    /// Take in one message received at `t_us`. Returns true if it came from the target (and
    /// so should be used by the other stages), false if it was ignored.
    pub fn on_message(
        &mut self,
        t_us: u64,
        header: &MavHeader,
        msg: &MavMessage,
        events: &mut Vec<TrackerEvent>,
    ) -> bool {
        let sys = header.system_id;
        let comp = header.component_id;
        if self.target.is_none() {
            let MavMessage::HEARTBEAT(hb) = msg else {
                return false;
            };
            let wanted_sys = self.cfg.target_system.is_none_or(|s| s as u32 == sys);
            let wanted_comp = self.cfg.target_component.is_none_or(|c| c == comp);
            if !(wanted_sys && wanted_comp && sys <= 255 && is_vehicle_autopilot(hb)) {
                return false;
            }
            let target = Target {
                system: sys as u8,
                component: comp,
                autopilot: hb.autopilot,
                mavtype: hb.mavtype,
            };
            self.target = Some(target);
            for s in &mut self.streams {
                s.window_start = t_us;
                s.starved = true;
            }
            events.push(TrackerEvent::TargetSelected(target));
        }
        let target = self.target.expect("set above");
        if sys != target.system as u32 || comp != target.component {
            return false;
        }
        for s in &mut self.streams {
            if s.id == mavlink::Message::message_id(msg) {
                s.count += 1;
            }
        }
        match msg {
            MavMessage::HEARTBEAT(_) => {
                if let Some(last) = self.last_heartbeat {
                    let gap = t_us.saturating_sub(last);
                    if gap > self.cfg.reboot_gap_us {
                        self.rebooted(RebootCause::HeartbeatGap { gap_ms: gap / 1000 }, events);
                    }
                }
                self.last_heartbeat = Some(t_us);
            }
            MavMessage::ATTITUDE(a) => {
                self.boot_time(a.time_boot_ms, events);
                self.attitude = Some(Attitude {
                    t_us,
                    roll: a.roll,
                    pitch: a.pitch,
                    yaw: a.yaw,
                    rates: [a.rollspeed, a.pitchspeed, a.yawspeed],
                });
            }
            MavMessage::GLOBAL_POSITION_INT(g) => {
                self.boot_time(g.time_boot_ms, events);
                self.global_position = Some(Stamped {
                    t_us,
                    value: g.clone(),
                });
            }
            MavMessage::SYSTEM_TIME(s) => self.boot_time(s.time_boot_ms, events),
            MavMessage::GPS_RAW_INT(g) => {
                self.gps_raw = Some(Stamped {
                    t_us,
                    value: g.clone(),
                })
            }
            MavMessage::GPS2_RAW(g) => {
                self.gps2_raw = Some(Stamped {
                    t_us,
                    value: g.clone(),
                })
            }
            MavMessage::EKF_STATUS_REPORT(e) => {
                self.ekf_status = Some(Stamped {
                    t_us,
                    value: e.clone(),
                })
            }
            MavMessage::GPS_GLOBAL_ORIGIN(o) => {
                let origin = GeoPoint::from_origin(o);
                let changed = self.origin.is_some_and(|old| old != origin);
                if changed {
                    self.reset_epoch += 1;
                }
                if self.origin != Some(origin) {
                    events.push(TrackerEvent::OriginReceived { origin, changed });
                }
                self.origin = Some(origin);
                self.origin_pace.reset();
            }
            _ => {}
        }
        true
    }

    fn boot_time(&mut self, ms: u32, events: &mut Vec<TrackerEvent>) {
        match self.boot_ms_high {
            Some(high) if ms.saturating_add(BOOT_TIME_TOLERANCE_MS) < high => {
                self.rebooted(
                    RebootCause::BootTimeWentBack {
                        from_ms: high,
                        to_ms: ms,
                    },
                    events,
                );
                self.boot_ms_high = Some(ms);
            }
            Some(high) => self.boot_ms_high = Some(high.max(ms)),
            None => self.boot_ms_high = Some(ms),
        }
    }

    fn rebooted(&mut self, cause: RebootCause, events: &mut Vec<TrackerEvent>) {
        self.reboots += 1;
        self.reset_epoch += 1;
        // Either symptom may come first; forgetting both references keeps one reboot from
        // being declared twice.
        self.boot_ms_high = None;
        self.last_heartbeat = None;
        self.origin = None;
        self.origin_pace.reset();
        for s in &mut self.streams {
            s.pace.reset();
        }
        events.push(TrackerEvent::Rebooted(cause));
    }

    /// Requests due at `t_us` (COMMAND_LONGs to the target), appended to `out`.
    pub fn poll(&mut self, t_us: u64, out: &mut Vec<MavMessage>) {
        let Some(target) = self.target else {
            return;
        };
        let px4 = target.autopilot == MavAutopilot::MAV_AUTOPILOT_PX4;
        for s in &mut self.streams {
            if px4 && s.id == apm::EKF_STATUS_REPORT_DATA::ID {
                continue;
            }
            let elapsed = t_us.saturating_sub(s.window_start);
            if elapsed >= s.window_us {
                let expected = s.hz * elapsed as f64 * 1e-6;
                s.starved = (s.count as f64) < 0.5 * expected;
                s.count = 0;
                s.window_start = t_us;
                s.window_us = self.cfg.retry_us;
                if !s.starved {
                    s.pace.reset();
                }
            }
            if s.starved && s.pace.fire(t_us) {
                let interval_us = (1e6 / s.hz) as f32;
                out.push(command_long(
                    &target,
                    MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                    [s.id as f32, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
                ));
                self.requests_sent += 1;
            }
        }
        if self.origin.is_none() && self.origin_pace.fire(t_us) {
            out.push(command_long(
                &target,
                MavCmd::MAV_CMD_REQUEST_MESSAGE,
                [49.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], // 49 = GPS_GLOBAL_ORIGIN
            ));
            self.requests_sent += 1;
        }
    }

    /// A snapshot for the camera pipeline.
    pub fn view(&self, gnss: GnssState) -> VehicleView {
        VehicleView {
            target: self.target,
            attitude: self.attitude,
            origin: self.origin,
            gnss,
            reset_epoch: self.reset_epoch,
            reboots: self.reboots,
            last_heartbeat_us: self.last_heartbeat,
            position: self.global_position.as_ref().map(|g| Stamped {
                t_us: g.t_us,
                value: VehiclePosition::from_global(&g.value),
            }),
            last_good_position: None,
            last_good_accuracy_m: None,
            ekf_may_use_vision: false,
        }
    }

    pub fn target(&self) -> Option<Target> {
        self.target
    }
    pub fn attitude(&self) -> Option<Attitude> {
        self.attitude
    }
    pub fn gps_raw(&self) -> Option<&Stamped<apm::GPS_RAW_INT_DATA>> {
        self.gps_raw.as_ref()
    }
    pub fn gps2_raw(&self) -> Option<&Stamped<apm::GPS2_RAW_DATA>> {
        self.gps2_raw.as_ref()
    }
    pub fn global_position(&self) -> Option<&Stamped<apm::GLOBAL_POSITION_INT_DATA>> {
        self.global_position.as_ref()
    }
    pub fn ekf_status(&self) -> Option<&Stamped<apm::EKF_STATUS_REPORT_DATA>> {
        self.ekf_status.as_ref()
    }
    pub fn origin(&self) -> Option<GeoPoint> {
        self.origin
    }
    pub fn reboots(&self) -> u32 {
        self.reboots
    }
    /// Requests (COMMAND_LONGs) produced so far.
    pub fn requests_sent(&self) -> u64 {
        self.requests_sent
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000;

    fn cfg() -> TrackerConfig {
        TrackerConfig::from_settings(&LinkSettings::default())
    }

    fn h(sys: u32, comp: u8) -> MavHeader {
        MavHeader {
            system_id: sys,
            component_id: comp,
            sequence: 0,
        }
    }

    fn hb(autopilot: MavAutopilot, mavtype: MavType) -> MavMessage {
        MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
            autopilot,
            mavtype,
            base_mode: apm::MavModeFlag::empty(),
            ..Default::default()
        })
    }

    fn copter() -> MavMessage {
        hb(
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            MavType::MAV_TYPE_QUADROTOR,
        )
    }

    fn att(ms: u32) -> MavMessage {
        MavMessage::ATTITUDE(apm::ATTITUDE_DATA {
            time_boot_ms: ms,
            roll: 0.1,
            pitch: 0.2,
            yaw: 0.3,
            ..Default::default()
        })
    }

    fn origin(lat: i32) -> MavMessage {
        MavMessage::GPS_GLOBAL_ORIGIN(apm::GPS_GLOBAL_ORIGIN_DATA {
            latitude: lat,
            longitude: 80_000_000,
            altitude: 450_000,
            time_usec: 0,
        })
    }

    fn feed(t: &mut AutopilotTracker, at: u64, hd: MavHeader, m: MavMessage) -> Vec<TrackerEvent> {
        let mut ev = Vec::new();
        t.on_message(at, &hd, &m, &mut ev);
        ev
    }

    #[test]
    fn target_is_the_first_autopilot_heartbeat() {
        let mut t = AutopilotTracker::new(cfg());
        // A GCS, a companion and an autopilot-less gimbal do not qualify.
        feed(
            &mut t,
            1,
            h(255, 190),
            hb(MavAutopilot::MAV_AUTOPILOT_INVALID, MavType::MAV_TYPE_GCS),
        );
        feed(
            &mut t,
            2,
            h(1, 191),
            hb(
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            ),
        );
        feed(
            &mut t,
            3,
            h(1, 154),
            hb(
                MavAutopilot::MAV_AUTOPILOT_INVALID,
                MavType::MAV_TYPE_QUADROTOR,
            ),
        );
        assert!(t.target().is_none());
        // Telemetry before a target is known is not used.
        let mut ev = Vec::new();
        assert!(!t.on_message(4, &h(1, 1), &att(10), &mut ev));
        let ev = feed(&mut t, 5, h(3, 1), copter());
        let tg = t.target().unwrap();
        assert_eq!((tg.system, tg.component), (3, 1));
        assert_eq!(ev, vec![TrackerEvent::TargetSelected(tg)]);
        // Others are ignored from now on.
        let mut ev = Vec::new();
        assert!(!t.on_message(6, &h(4, 1), &att(10), &mut ev));
        assert!(!t.on_message(6, &h(3, 2), &att(10), &mut ev));
        assert!(t.attitude().is_none());
        assert!(t.on_message(7, &h(3, 1), &att(10), &mut ev));
        assert_eq!(t.attitude().unwrap().yaw, 0.3);
    }

    #[test]
    fn configured_target_wins() {
        let mut c = cfg();
        c.target_system = Some(7);
        let mut t = AutopilotTracker::new(c);
        feed(&mut t, 1, h(3, 1), copter());
        assert!(t.target().is_none());
        feed(&mut t, 2, h(7, 1), copter());
        assert_eq!(t.target().unwrap().system, 7);
    }

    #[test]
    fn latest_telemetry_is_kept_with_receipt_time() {
        let mut t = AutopilotTracker::new(cfg());
        feed(&mut t, 1, h(1, 1), copter());
        let gps = apm::GPS_RAW_INT_DATA {
            fix_type: apm::GpsFixType::GPS_FIX_TYPE_RTK_FIXED,
            satellites_visible: 20,
            ..Default::default()
        };
        feed(&mut t, 2, h(1, 1), MavMessage::GPS_RAW_INT(gps));
        feed(&mut t, 3, h(1, 1), MavMessage::GPS2_RAW(Default::default()));
        feed(
            &mut t,
            4,
            h(1, 1),
            MavMessage::GLOBAL_POSITION_INT(Default::default()),
        );
        feed(
            &mut t,
            5,
            h(1, 1),
            MavMessage::EKF_STATUS_REPORT(Default::default()),
        );
        assert_eq!(t.gps_raw().unwrap().t_us, 2);
        assert_eq!(t.gps_raw().unwrap().value.satellites_visible, 20);
        assert_eq!(t.gps2_raw().unwrap().t_us, 3);
        assert_eq!(t.global_position().unwrap().t_us, 4);
        assert_eq!(t.ekf_status().unwrap().t_us, 5);
        let ev = feed(&mut t, 6, h(1, 1), origin(470_000_000));
        let o = t.origin().unwrap();
        assert!((o.lat_deg - 47.0).abs() < 1e-9 && (o.alt_msl_m - 450.0).abs() < 1e-9);
        assert_eq!(
            ev,
            vec![TrackerEvent::OriginReceived {
                origin: o,
                changed: false
            }]
        );
        assert_eq!(t.view(GnssState::Good).reset_epoch, 0);
        // The same origin again is no event; another one bumps the epoch.
        assert!(feed(&mut t, 7, h(1, 1), origin(470_000_000)).is_empty());
        let ev = feed(&mut t, 8, h(1, 1), origin(470_000_100));
        assert!(matches!(
            ev[0],
            TrackerEvent::OriginReceived { changed: true, .. }
        ));
        assert_eq!(t.view(GnssState::Good).reset_epoch, 1);
    }

    #[test]
    fn boot_time_going_back_is_one_reboot() {
        let mut t = AutopilotTracker::new(cfg());
        feed(&mut t, 0, h(1, 1), copter());
        feed(&mut t, 1, h(1, 1), origin(1));
        feed(&mut t, 2, h(1, 1), att(600_000));
        // Small reordering is tolerated.
        assert!(feed(&mut t, 3, h(1, 1), att(599_800)).is_empty());
        let ev = feed(&mut t, 4, h(1, 1), att(1_200));
        assert_eq!(
            ev,
            vec![TrackerEvent::Rebooted(RebootCause::BootTimeWentBack {
                from_ms: 600_000,
                to_ms: 1_200
            })]
        );
        assert_eq!(t.reboots(), 1);
        assert!(t.origin().is_none(), "the origin must be read again");
        // The heartbeat after the reboot's silence is not a second reboot.
        assert!(feed(&mut t, 10 * S, h(1, 1), copter()).is_empty());
        assert!(feed(&mut t, 10 * S + 1, h(1, 1), att(1_300)).is_empty());
        assert_eq!(t.view(GnssState::Unknown).reset_epoch, 1);
    }

    #[test]
    fn heartbeat_gap_is_a_reboot() {
        let mut t = AutopilotTracker::new(cfg());
        feed(&mut t, 0, h(1, 1), copter());
        assert!(feed(&mut t, S, h(1, 1), copter()).is_empty());
        assert!(feed(&mut t, 3 * S, h(1, 1), copter()).is_empty()); // 2 s < 3 s
        let ev = feed(&mut t, 7 * S, h(1, 1), copter());
        assert_eq!(
            ev,
            vec![TrackerEvent::Rebooted(RebootCause::HeartbeatGap {
                gap_ms: 4_000
            })]
        );
        assert_eq!(t.view(GnssState::Unknown).last_heartbeat_us, Some(7 * S));
    }

    fn commands(out: &[MavMessage]) -> Vec<(MavCmd, f32, f32)> {
        out.iter()
            .map(|m| match m {
                MavMessage::COMMAND_LONG(c) => {
                    assert_eq!((c.target_system, c.target_component), (1, 1));
                    (c.command, c.param1, c.param2)
                }
                other => panic!("not a command: {other:?}"),
            })
            .collect()
    }

    #[test]
    fn missing_streams_are_requested_at_a_sane_pace() {
        let mut t = AutopilotTracker::new(cfg());
        let mut out = Vec::new();
        t.poll(0, &mut out);
        assert!(out.is_empty(), "no target, no requests");
        feed(&mut t, 0, h(1, 1), copter());
        // Every stream and the origin are asked for at once: never heard is not silent.
        t.poll(1, &mut out);
        use MavCmd::*;
        assert_eq!(
            commands(&out),
            vec![
                (MAV_CMD_SET_MESSAGE_INTERVAL, 24.0, 200_000.0),
                (MAV_CMD_SET_MESSAGE_INTERVAL, 33.0, 100_000.0),
                (MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 50_000.0),
                (MAV_CMD_SET_MESSAGE_INTERVAL, 193.0, 500_000.0),
                (MAV_CMD_REQUEST_MESSAGE, 49.0, 0.0)
            ]
        );
        out.clear();
        // ATTITUDE arrives at 20 Hz, GPS_RAW_INT at 1 Hz (< half of 5 Hz), nothing else.
        for i in 0..20 {
            feed(&mut t, i * 50_000, h(1, 1), att(i as u32 * 50));
        }
        feed(
            &mut t,
            500_000,
            h(1, 1),
            MavMessage::GPS_RAW_INT(Default::default()),
        );
        // The window judges them: nothing is repeated before the retry delay (2 s).
        t.poll(S, &mut out);
        assert!(out.is_empty());
        t.poll(S + 100_000, &mut out);
        assert!(out.is_empty());
        // 2 s after the first requests: the three starved ones again, and the origin.
        t.poll(2 * S + 1, &mut out);
        assert_eq!(
            commands(&out),
            vec![
                (MAV_CMD_SET_MESSAGE_INTERVAL, 24.0, 200_000.0),
                (MAV_CMD_SET_MESSAGE_INTERVAL, 33.0, 100_000.0),
                (MAV_CMD_SET_MESSAGE_INTERVAL, 193.0, 500_000.0),
                (MAV_CMD_REQUEST_MESSAGE, 49.0, 0.0)
            ]
        );
        out.clear();
        // The next window (1 s..3 s) saw nothing: ATTITUDE, silent now, is asked for; the
        // others back off (next at 6 s).
        t.poll(3 * S + 1, &mut out);
        assert_eq!(
            commands(&out),
            vec![(MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 50_000.0)]
        );
        out.clear();
        t.poll(4 * S, &mut out);
        assert!(out.is_empty());
        // Delays double: the next origin request comes 4 s after the previous one.
        t.poll(6 * S + 1, &mut out);
        let origin_requests = |out: &[MavMessage]| {
            commands(out)
                .iter()
                .filter(|c| c.0 == MAV_CMD_REQUEST_MESSAGE)
                .count()
        };
        assert_eq!(origin_requests(&out), 1);
        out.clear();
        // Once the origin is known it is no longer requested.
        feed(&mut t, 7 * S, h(1, 1), origin(5));
        t.poll(100 * S, &mut out);
        assert_eq!(origin_requests(&out), 0);
    }

    #[test]
    fn px4_is_not_asked_for_ekf_status_report() {
        let mut t = AutopilotTracker::new(cfg());
        feed(
            &mut t,
            0,
            h(1, 1),
            hb(MavAutopilot::MAV_AUTOPILOT_PX4, MavType::MAV_TYPE_QUADROTOR),
        );
        let mut out = Vec::new();
        t.poll(1, &mut out);
        t.poll(10 * S, &mut out);
        let ids: Vec<f32> = commands(&out)
            .iter()
            .filter(|c| c.0 == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL)
            .map(|c| c.1)
            .collect();
        assert!(ids.contains(&24.0), "{ids:?}");
        assert!(!ids.contains(&193.0), "{ids:?}");
    }

    #[test]
    fn retry_pace_doubles_and_caps() {
        let mut p = RetryPace::new(2 * S);
        assert!(p.fire(0));
        assert!(!p.fire(S));
        assert!(p.fire(2 * S));
        assert!(!p.fire(5 * S));
        assert!(p.fire(6 * S));
        let mut t = 6 * S;
        for _ in 0..10 {
            t += MAX_RETRY_US;
            assert!(p.fire(t));
        }
        p.reset();
        assert!(p.fire(t + 1));
    }
}
