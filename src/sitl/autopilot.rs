//! A simulated ArduPilot copter: a pure state machine that, given the time, emits the
//! telemetry an ArduCopter streams about a truth trajectory, answers a companion's commands,
//! and records what the companion sends.
//!
//! It navigates on a model of EKF3 ([`super::ekf3_model`], parameters `[autopilot.ekf3]`)
//! fed by its own simulated IMU, receiver and barometer ([`super::autopilot_sensors`]) and by
//! every VISION_POSITION_ESTIMATE and source-set command the companion sends: the model gates,
//! fuses, resets and times out as EKF3 does, and its estimate is what the vehicle reports.
//!
//! Streams (rates from `[autopilot.rates_hz]`, changed by MAV_CMD_SET_MESSAGE_INTERVAL):
//! HEARTBEAT (quadrotor, ArduPilotMega, armed while flying, AUTO or LAND), GPS_RAW_INT (RTK
//! fixed, degraded in outage windows by [`super::gnss`]), GLOBAL_POSITION_INT (the EKF's
//! estimate: truth + correlated noise while it navigates on good GNSS; the EKF model's
//! estimate inside outages and whenever its horizontal source is not GPS), ATTITUDE,
//! EKF_STATUS_REPORT (flags and test ratios from the EKF model: the GPS-glitch flag only while
//! GPS is the horizontal source), SYSTEM_TIME, GPS_GLOBAL_ORIGIN (once when the origin is set,
//! and on request), and the simulator's truth as ArduPilot SITL sends it, SIM_STATE and
//! SIMSTATE ([`sim_state`]; off by default, like SIM_STATE in ArduPilot, until requested).
//! Commands: see [`super::responder`].
//!
//! Field knowledge modelled:
//! - The EKF origin is set from GNSS at the first good fix after boot, at the vehicle's
//!   position then; it is lost on reboot and set again from GNSS (or by SET_GPS_GLOBAL_ORIGIN
//!   while the vehicle has none).
//! - A reboot is silent for `reboot_silence_s`; then `time_boot_ms` restarts from 0, stream
//!   intervals requested before are forgotten and the EKF is back on source set 1.
//! - GLOBAL_POSITION_INT is lat/lon/alt AMSL in degE7/mm with `relative_alt` above home (the
//!   arming point), velocities in cm/s NED, heading in cdeg.
//!
//! Times: vehicle µs since the flight start; `time_boot_ms` counts from the last boot
//! (`boot_s` before the start at first). Randomness ([`super::noise`]) is seeded by the
//! scenario and a pure function of time: what a message says at an instant does not depend on
//! what the bridge asked for before (stream requests), only on what it sent that the EKF uses
//! (estimates, source sets), so a run is reproducible given the seed and the bridge.

use std::sync::Arc;

use mavlink::MavHeader;
use nalgebra::Vector3;

pub use super::autopilot_config::AutopilotConfig;
use super::autopilot_config::OriginMode;
use super::autopilot_sensors::SimSensors;
use super::ekf3_model::{Ekf3Model, ExtNavInput};
use super::gnss::{outage_at, GnssOutage, HeldFix};
use super::noise::GaussMarkov;
use super::responder::{respond, CommandTarget, Effect, Interval, GPS_GLOBAL_ORIGIN_ID};
use super::scenario::Scenario;
use super::trajectory::{TruthSource, TruthState};
use super::vehicle::{BridgeRecord, Heard, Outgoing, ReceivedVision, SimVehicle};
use crate::geo::autopilot::{EkfFrame, NedConvention, SiteToEkf};
use crate::geo::{Geodetic, LocalNed};
use crate::link::apm::{self, MavMessage};
use crate::link::framing::{FrameEncoder, RawFrame};
use mavlink::MessageData;

/// Message ids the simulated autopilot can send (the crate's, not written out).
pub const HEARTBEAT: u32 = <apm::HEARTBEAT_DATA as MessageData>::ID;
pub const SYSTEM_TIME: u32 = <apm::SYSTEM_TIME_DATA as MessageData>::ID;
pub const GPS_RAW_INT: u32 = <apm::GPS_RAW_INT_DATA as MessageData>::ID;
pub const ATTITUDE: u32 = <apm::ATTITUDE_DATA as MessageData>::ID;
pub const GLOBAL_POSITION_INT: u32 = <apm::GLOBAL_POSITION_INT_DATA as MessageData>::ID;
pub const EKF_STATUS_REPORT: u32 = <apm::EKF_STATUS_REPORT_DATA as MessageData>::ID;
/// The simulator's truth ([`sim_state`]): off until requested, as in ArduPilot.
pub const SIM_STATE: u32 = <apm::SIM_STATE_DATA as MessageData>::ID;
pub const SIMSTATE: u32 = <apm::SIMSTATE_DATA as MessageData>::ID;

#[derive(Debug, Clone)]
struct Stream {
    id: u32,
    default_us: Option<u64>,
    interval_us: Option<u64>,
    next_due: u64,
}

fn interval_of(hz: f64) -> Option<u64> {
    (hz > 0.0).then(|| (1e6 / hz).round().max(1.0) as u64)
}

/// The simulated vehicle.
pub struct SimAutopilot {
    cfg: AutopilotConfig,
    truth: Arc<dyn TruthSource>,
    site: LocalNed,
    encoder: FrameEncoder,
    streams: Vec<Stream>,
    /// Vehicle µs of the last boot (negative: before the start).
    boot_at_us: i64,
    reboot_at_us: Option<u64>,
    silent_until_us: u64,
    origin: Option<Geodetic>,
    origin_log: Vec<(u64, Option<Geodetic>)>,
    source_set: u8,
    source_set_log: Vec<(u64, u8)>,
    home: Geodetic,
    /// The EKF's correlated position error (m, NED).
    ekf_noise: GaussMarkov,
    /// Unit wander of a degraded GNSS fix, scaled by its accuracy.
    gps_wander: GaussMarkov,
    last_gps_us: Option<u64>,
    held: Option<HeldFix>,
    end_us: u64,
    record: BridgeRecord,
    reboots: Vec<u64>,
    /// The EKF3 model the vehicle navigates on, and the sensors it reads.
    ekf: Ekf3Model,
    sensors: SimSensors,
    /// Logs of the EKF models before each reboot.
    ekf_history: Vec<super::ekf3_model::Ekf3Log>,
}

impl std::fmt::Debug for SimAutopilot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimAutopilot")
            .field("origin", &self.origin)
            .field("source_set", &self.source_set)
            .field("end_us", &self.end_us)
            .finish()
    }
}

impl SimAutopilot {
    /// A vehicle flying `truth` as `cfg` says, booted `boot_s` before vehicle time 0.
    pub fn new(cfg: AutopilotConfig, truth: Arc<dyn TruthSource>) -> SimAutopilot {
        let streams = cfg
            .autopilot
            .rates_hz
            .by_id()
            .iter()
            .map(|&(id, hz)| Stream {
                id,
                default_us: interval_of(hz),
                interval_us: interval_of(hz),
                next_due: 0,
            })
            .collect();
        let site = LocalNed::new(cfg.site);
        let home = site.geodetic(&truth.truth(0.0).position_ned_m);
        let end_us = ((truth.duration_s() + cfg.autopilot.linger_s) * 1e6) as u64;
        let sensors = SimSensors::new(
            truth.clone(),
            cfg.seed,
            cfg.outages.clone(),
            cfg.gnss.clone(),
            &cfg.autopilot.ekf3,
        );
        let t0 = truth.truth(0.0);
        let ekf = Ekf3Model::new(
            cfg.autopilot.ekf3.clone(),
            0,
            t0.position_ned_m,
            t0.velocity_ned_mps,
        );
        SimAutopilot {
            ekf,
            sensors,
            ekf_history: Vec::new(),
            boot_at_us: -(cfg.autopilot.boot_s * 1e6) as i64,
            reboot_at_us: cfg.autopilot.reboot_at_s.map(|s| (s * 1e6) as u64),
            silent_until_us: 0,
            origin: None,
            origin_log: Vec::new(),
            source_set: 1,
            source_set_log: vec![(0, 1)],
            home,
            ekf_noise: GaussMarkov::new(
                cfg.seed,
                GLOBAL_POSITION_INT as u64,
                Vector3::new(
                    cfg.autopilot.position_noise_m,
                    cfg.autopilot.position_noise_m,
                    cfg.autopilot.altitude_noise_m,
                ),
                cfg.autopilot.noise_time_constant_s,
                100_000,
            ),
            gps_wander: GaussMarkov::new(
                cfg.seed,
                GPS_RAW_INT as u64 + 1000,
                Vector3::new(1.0, 1.0, 1.5),
                5.0,
                200_000,
            ),
            last_gps_us: None,
            held: None,
            end_us,
            record: BridgeRecord::default(),
            reboots: Vec::new(),
            encoder: FrameEncoder::new(),
            streams,
            site,
            truth,
            cfg,
        }
    }

    /// The vehicle of a scenario, flying its trajectory. Fails only for a scenario changed
    /// in code into an invalid one (files are checked when loaded).
    pub fn from_scenario(s: &Scenario) -> crate::Result<SimAutopilot> {
        s.check()?;
        let traj = s.trajectory();
        let outages = s.outages(&traj)?;
        Ok(SimAutopilot::new(
            AutopilotConfig::from_scenario(s, outages),
            Arc::new(traj),
        ))
    }

    /// Take the record out (leaves an empty one).
    pub fn take_record(&mut self) -> BridgeRecord {
        std::mem::take(&mut self.record)
    }

    /// The current EKF origin.
    pub fn origin(&self) -> Option<Geodetic> {
        self.origin
    }

    /// Every change of the EKF origin: (vehicle µs, new origin or none).
    pub fn origin_log(&self) -> &[(u64, Option<Geodetic>)] {
        &self.origin_log
    }

    /// The EKF source set in use (1..3).
    pub fn source_set(&self) -> u8 {
        self.source_set
    }

    /// Every change of the source set: (vehicle µs, set), starting with (0, 1).
    pub fn source_set_log(&self) -> &[(u64, u8)] {
        &self.source_set_log
    }

    /// Vehicle µs of every reboot so far.
    pub fn reboots(&self) -> &[u64] {
        &self.reboots
    }

    /// The EKF model the vehicle navigates on now (since the last reboot).
    pub fn ekf(&self) -> &Ekf3Model {
        &self.ekf
    }

    /// The EKF logs of the whole run: one per boot, oldest first, the current one last.
    pub fn ekf_logs(&self) -> Vec<&super::ekf3_model::Ekf3Log> {
        self.ekf_history
            .iter()
            .chain(std::iter::once(self.ekf.log()))
            .collect()
    }

    /// Does the EKF model drive the reported estimate at `t_us` (GNSS lost, or the EKF on
    /// another horizontal source)? Outside, the vehicle reports its GNSS-aided estimate.
    pub(super) fn ekf_drives_estimate(&self, t_us: u64) -> bool {
        self.in_outage(t_us) || self.ekf.posxy_source() != super::ekf3_model::source::GPS
    }

    /// The outage windows.
    pub fn outages(&self) -> &[GnssOutage] {
        &self.cfg.outages
    }

    /// Is GNSS inside an outage window at vehicle µs `t_us`?
    pub fn in_outage(&self, t_us: u64) -> bool {
        outage_at(&self.cfg.outages, t_us as f64 * 1e-6).is_some()
    }

    /// Vehicle µs after which nothing more is streamed.
    pub fn end_us(&self) -> u64 {
        self.end_us
    }

    /// The truth at `t_s` seconds.
    pub fn truth(&self, t_s: f64) -> TruthState {
        self.truth.truth(t_s)
    }

    /// The true position at `t_s` as NED metres about `origin` in ArduPilot's convention
    /// (what a perfect VISION_POSITION_ESTIMATE would carry).
    pub fn truth_in_ekf(&self, t_s: f64, origin: Geodetic) -> Vector3<f64> {
        SiteToEkf::new(
            self.cfg.site,
            EkfFrame::new(origin, NedConvention::ArduPilot),
        )
        .point(&self.truth.truth(t_s).position_ned_m)
    }

    fn time_boot_ms(&self, t_us: u64) -> u32 {
        ((t_us as i64 - self.boot_at_us).max(0) / 1000) as u32
    }

    fn time_boot_us(&self, t_us: u64) -> u64 {
        (t_us as i64 - self.boot_at_us).max(0) as u64
    }

    /// GNSS good enough for the EKF to set its origin from it.
    fn gnss_usable(&self, t_s: f64) -> bool {
        match outage_at(&self.cfg.outages, t_s) {
            None => self.cfg.gnss.fix_type >= 3,
            Some((o, _)) => !o.profile.silent && o.profile.fix_type >= 3,
        }
    }

    fn set_origin(&mut self, t_us: u64, origin: Option<Geodetic>) {
        self.origin = origin;
        self.origin_log.push((t_us, origin));
    }

    fn maybe_set_origin(&mut self, t_us: u64, out: &mut Vec<Outgoing>) {
        if self.origin.is_some()
            || self.cfg.autopilot.ekf_origin != OriginMode::FirstFix
            || !self.gnss_usable(t_us as f64 * 1e-6)
        {
            return;
        }
        let p = self.truth.truth(t_us as f64 * 1e-6).position_ned_m;
        let g = self.site.geodetic(&p);
        // The origin is stored as MAVLink integers: round it the same way here.
        let g = Geodetic::from_mavlink(
            (g.lat_deg * 1e7).round() as i32,
            (g.lon_deg * 1e7).round() as i32,
            (g.alt_m * 1e3).round() as i32,
        );
        self.set_origin(t_us, Some(g));
        if let Some(m) = self.build(GPS_GLOBAL_ORIGIN_ID, t_us) {
            self.emit(t_us, m, out);
        }
    }

    fn reboot(&mut self, t_us: u64) {
        let silence = (self.cfg.autopilot.reboot_silence_s * 1e6) as u64;
        self.reboots.push(t_us);
        self.silent_until_us = t_us + silence;
        self.boot_at_us = self.silent_until_us as i64;
        for s in &mut self.streams {
            s.interval_us = s.default_us;
            s.next_due = self.silent_until_us;
        }
        self.set_origin(t_us, None);
        self.source_set = 1;
        self.source_set_log.push((t_us, 1));
        self.held = None;
        self.last_gps_us = None;
        // EKF3 starts again, aligned on GNSS, on source set 1.
        let s = self.truth.truth(t_us as f64 * 1e-6);
        let old = std::mem::replace(
            &mut self.ekf,
            Ekf3Model::new(
                self.cfg.autopilot.ekf3.clone(),
                t_us,
                s.position_ned_m,
                s.velocity_ned_mps,
            ),
        );
        self.ekf_history.push(old.log().clone());
    }

    fn emit(&mut self, t_us: u64, message: MavMessage, out: &mut Vec<Outgoing>) {
        let a = &self.cfg.autopilot;
        let raw = self
            .encoder
            .encode(a.system_id, a.component_id, &message, false);
        out.push(Outgoing {
            due_us: t_us,
            frame: RawFrame::from_v2_raw(&raw),
            message,
        });
    }

    /// The next scheduled event: a reboot (`None` index) or a stream, at its time.
    fn next_event(&self) -> Option<(u64, Option<usize>)> {
        let stream = self
            .streams
            .iter()
            .enumerate()
            .filter(|(_, s)| s.interval_us.is_some())
            .min_by_key(|(i, s)| (s.next_due, *i))
            .map(|(i, s)| (s.next_due, Some(i)));
        let reboot = self.reboot_at_us.map(|t| (t, None));
        let next = match (stream, reboot) {
            (Some(s), Some(r)) => Some(if r.0 <= s.0 { r } else { s }),
            (s, r) => s.or(r),
        };
        next.filter(|(t, _)| *t < self.end_us)
    }

    fn build(&mut self, id: u32, t_us: u64) -> Option<MavMessage> {
        let t_s = t_us as f64 * 1e-6;
        match id {
            HEARTBEAT => Some(self.heartbeat(t_s)),
            SYSTEM_TIME => Some(MavMessage::SYSTEM_TIME(apm::SYSTEM_TIME_DATA {
                time_unix_usec: self.cfg.start_unix_us + t_us,
                time_boot_ms: self.time_boot_ms(t_us),
            })),
            GPS_RAW_INT => self.gps_raw(t_us),
            ATTITUDE => Some(self.attitude(t_us)),
            GLOBAL_POSITION_INT => Some(self.global_position(t_us)),
            EKF_STATUS_REPORT => Some(self.ekf_status()),
            SIM_STATE => Some(self.sim_state(t_us)),
            SIMSTATE => Some(self.simstate(t_us)),
            GPS_GLOBAL_ORIGIN_ID => self.origin.map(|o| {
                MavMessage::GPS_GLOBAL_ORIGIN(apm::GPS_GLOBAL_ORIGIN_DATA {
                    latitude: (o.lat_deg * 1e7).round() as i32,
                    longitude: (o.lon_deg * 1e7).round() as i32,
                    altitude: (o.alt_m * 1e3).round() as i32,
                    time_usec: self.time_boot_us(t_us),
                })
            }),
            _ => None,
        }
    }

    fn apply(&mut self, t_us: u64, effect: Effect, out: &mut Vec<Outgoing>) {
        match effect {
            Effect::SetInterval { msg_id, interval } => {
                if let Some(s) = self.streams.iter_mut().find(|s| s.id == msg_id) {
                    s.interval_us = match interval {
                        Interval::Default => s.default_us,
                        Interval::Disabled => None,
                        Interval::Every(us) => Some(us.max(1)),
                    };
                    if let Some(i) = s.interval_us {
                        s.next_due = t_us + i;
                    }
                }
            }
            Effect::Emit(id) => {
                if let Some(m) = self.build(id, t_us) {
                    self.emit(t_us, m, out);
                }
            }
            Effect::SetSourceSet(set) => {
                self.ekf.set_source_set(set);
                self.source_set = set;
                self.source_set_log.push((t_us, set));
            }
            Effect::SetOrigin(g) => self.set_origin(t_us, Some(g)),
        }
    }
}

impl CommandTarget for SimAutopilot {
    fn identity(&self) -> (u8, u8) {
        (
            self.cfg.autopilot.system_id,
            self.cfg.autopilot.component_id,
        )
    }
    fn can_emit(&self, msg_id: u32) -> bool {
        self.streams.iter().any(|s| s.id == msg_id)
    }
    fn interval_us(&self, msg_id: u32) -> i32 {
        self.streams
            .iter()
            .find(|s| s.id == msg_id)
            .and_then(|s| s.interval_us)
            .map_or(-1, |us| us.min(i32::MAX as u64) as i32)
    }
    fn accepts_origin(&self) -> bool {
        self.origin.is_none()
    }
}

impl SimVehicle for SimAutopilot {
    fn record(&self) -> &BridgeRecord {
        &self.record
    }

    fn next_due_us(&self) -> Option<u64> {
        self.next_event().map(|(t, _)| t)
    }

    fn poll(&mut self, now_us: u64, out: &mut Vec<Outgoing>) {
        while let Some((t, which)) = self.next_event() {
            if t > now_us {
                break;
            }
            match which {
                None => {
                    self.reboot_at_us = None;
                    self.reboot(t);
                }
                Some(i) => {
                    let s = &mut self.streams[i];
                    s.next_due += s.interval_us.expect("only enabled streams are due");
                    let id = s.id;
                    self.ekf.advance(t, &mut self.sensors);
                    self.maybe_set_origin(t, out);
                    if let Some(m) = self.build(id, t) {
                        self.emit(t, m, out);
                    }
                }
            }
        }
    }

    fn receive(
        &mut self,
        now_us: u64,
        frame: &RawFrame,
        message: &MavMessage,
        out: &mut Vec<Outgoing>,
    ) {
        self.poll(now_us, out);
        if now_us < self.silent_until_us {
            return; // rebooting: nobody listens
        }
        self.ekf.advance(now_us, &mut self.sensors);
        let header: MavHeader = frame.header();
        self.record.heard.push(Heard {
            t_us: now_us,
            header,
            message: message.clone(),
        });
        if let MavMessage::VISION_POSITION_ESTIMATE(v) = message {
            let in_outage = self.in_outage(now_us);
            self.record.vision.push(ReceivedVision::new(
                now_us,
                &header,
                v,
                in_outage,
                self.origin,
                self.source_set,
            ));
            self.take_in_vision(now_us, v);
        }
        let resp = respond(&*self, &header, message);
        for m in resp.replies {
            self.emit(now_us, m, out);
        }
        for e in resp.effects {
            self.apply(now_us, e, out);
        }
    }
}

impl SimAutopilot {
    /// A VISION_POSITION_ESTIMATE into the EKF model, its position from the EKF-origin frame
    /// into site NED (without an origin EKF3 uses none of it).
    fn take_in_vision(&mut self, now_us: u64, v: &apm::VISION_POSITION_ESTIMATE_DATA) {
        let Some(origin) = self.origin else {
            return;
        };
        let ned = Vector3::new(v.x as f64, v.y as f64, v.z as f64);
        let position = if ned.iter().all(|c| c.is_finite()) {
            self.site
                .ned(&EkfFrame::new(origin, NedConvention::ArduPilot).geodetic(&ned))
        } else {
            ned
        };
        let true_yaw = self.truth.truth(now_us as f64 * 1e-6).yaw_rad;
        self.ekf.on_extnav(&ExtNavInput {
            arrival_us: now_us,
            usec: v.usec,
            position,
            attitude_rad: [v.roll, v.pitch, v.yaw],
            covariance: v.covariance,
            reset_counter: v.reset_counter,
            yaw_error_rad: v.yaw as f64 - true_yaw,
        });
    }
}

#[path = "autopilot_messages.rs"]
mod messages;

#[path = "autopilot_sim_state.rs"]
pub mod sim_state;

#[cfg(test)]
#[path = "autopilot_tests.rs"]
mod tests;
