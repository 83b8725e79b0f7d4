//! A recorded flight replayed as the autopilot: the tlog's frames re-emitted at their recorded
//! pace (times `speed`), with GNSS outages injected in given windows, the bridge's commands
//! answered as the simulated autopilot answers them, and everything the bridge sends recorded.
//!
//! - **Which frames**: those of one system, the autopilot's (the first HEARTBEAT of an
//!   autopilot unless named), all its components, byte for byte: system and component ids,
//!   sequence numbers, MAVLink version and signatures are kept.
//! - **Pace**: record *i* is due at `(t_i − t_0) / speed` vehicle µs; a timestamp that steps
//!   back (a logger's clock set during the flight) does not reorder anything.
//! - **Outage windows** (seconds from the first record, as `--gnss-outage A:B` gives them):
//!   GPS_RAW_INT and GPS2_RAW are rewritten as [`super::gnss`] says (fix, satellites, DOP,
//!   accuracy; position held at the last good fix), EKF_STATUS_REPORT gets the GPS-glitch flag.
//!   Rewritten frames are re-encoded with the same header and version and a fresh checksum; a
//!   signed frame can only go out unsigned then (counted in [`ReplayStats`]).
//!   GLOBAL_POSITION_INT is left alone: it is the log's own GNSS truth the estimates are
//!   scored against ([`TlogReplay::gnss_truth`]).
//! - **Commands**: as [`super::responder`]. A replay cannot create data the log lacks:
//!   SET_MESSAGE_INTERVAL is acknowledged but does not change the recorded rates;
//!   REQUEST_MESSAGE re-sends the latest recorded frame of that message (GPS_GLOBAL_ORIGIN:
//!   the log's origin, or [`ReplayOptions::origin`] for a log without one).

use std::collections::BTreeMap;
use std::path::Path;

use mavlink::{MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};

use super::gnss::{
    degrade_ekf_status, degrade_gps2_raw, degrade_gps_raw, outage_at, GnssOutage, HeldFix,
};
use super::responder::{respond, CommandTarget, Effect, GPS_GLOBAL_ORIGIN_ID};
use super::vehicle::{BridgeRecord, Heard, Outgoing, ReceivedVision, SimVehicle};
use crate::error::{Error, Result};
use crate::geo::Geodetic;
use crate::link::apm::{self, MavAutopilot, MavMessage, MavType};
use crate::link::framing::{FrameEncoder, FrameScanner, RawFrame};
use crate::telemetry::tlog::{read_file, TlogReport, TlogSlice};

/// How to replay.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// Playback speed: 1 = as recorded, 2 = twice as fast.
    pub speed: f64,
    /// GNSS outage windows, seconds from the first record.
    pub outages: Vec<GnssOutage>,
    /// The autopilot's system id; `None`: from the first autopilot HEARTBEAT.
    pub system_id: Option<u8>,
    /// The EKF origin to report when the log holds no GPS_GLOBAL_ORIGIN.
    pub origin: Option<Geodetic>,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        ReplayOptions {
            speed: 1.0,
            outages: Vec::new(),
            system_id: None,
            origin: None,
        }
    }
}

/// Counters of a replay.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReplayStats {
    /// Frames of the replayed system in the log.
    pub frames: u64,
    /// Frames emitted so far.
    pub emitted: u64,
    /// Frames rewritten for an outage.
    pub rewritten: u64,
    /// Frames held back by an outage (a silent receiver, fix 0 at 1 Hz).
    pub suppressed: u64,
    /// Rewritten frames that were signed in the log and go out unsigned.
    pub signatures_dropped: u64,
    /// Frames of other systems left out.
    pub other_systems: u64,
}

#[derive(Debug, Clone)]
struct LogFrame {
    log_us: u64,
    due_us: u64,
    frame: RawFrame,
    header: MavHeader,
    version: MavlinkVersion,
    signed: bool,
    message: MavMessage,
}

/// A tlog replayed as the autopilot.
#[derive(Debug)]
pub struct TlogReplay {
    place: String,
    frames: Vec<LogFrame>,
    first_unix_us: u64,
    opts: ReplayOptions,
    next: usize,
    identity: (u8, u8),
    log_origin: Option<Geodetic>,
    adopted_origin: Option<Geodetic>,
    source_set: u8,
    source_set_log: Vec<(u64, u8)>,
    held: Option<HeldFix>,
    held2: Option<HeldFix>,
    last_gps_us: Option<u64>,
    /// The last frame emitted of each message id (what REQUEST_MESSAGE re-sends).
    last_out: BTreeMap<u32, (RawFrame, MavMessage)>,
    encoder: FrameEncoder,
    truth: GnssTrack,
    report: TlogReport,
    stats: ReplayStats,
    record: BridgeRecord,
}

fn is_autopilot(hb: &apm::HEARTBEAT_DATA) -> bool {
    hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
        && !matches!(
            hb.mavtype,
            MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER
        )
}

/// Wrap complete frame bytes (checks the checksum on the way).
fn frame_of(bytes: &[u8]) -> Option<RawFrame> {
    let mut s = FrameScanner::new();
    s.push(bytes);
    s.next_frame()
}

/// Encode `msg` with exactly `header` as MAVLink `version` (v1 only carries ids ≤ 255).
fn encode_like(header: MavHeader, version: MavlinkVersion, msg: &MavMessage) -> RawFrame {
    let bytes = if version == MavlinkVersion::V1 && msg.message_id() <= 255 {
        let mut raw = MAVLinkV1MessageRaw::new();
        raw.serialize_message(header, msg);
        raw.raw_bytes().to_vec()
    } else {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(header, msg);
        raw.raw_bytes().to_vec()
    };
    frame_of(&bytes).expect("a frame we encoded scans")
}

impl TlogReplay {
    /// Read `path` and prepare its replay. Errors: unreadable file, no frames, no autopilot.
    pub fn open(path: &Path, opts: ReplayOptions) -> Result<TlogReplay> {
        let data = read_file(path)?;
        TlogReplay::from_bytes(&data, &path.display().to_string(), opts)
    }

    /// Prepare the replay of tlog bytes; `place` names them in errors.
    pub fn from_bytes(data: &[u8], place: &str, opts: ReplayOptions) -> Result<TlogReplay> {
        if !(opts.speed.is_finite() && opts.speed > 0.0 && opts.speed <= 1000.0) {
            return Err(Error::Usage(format!(
                "replay speed {} must be in (0, 1000]",
                opts.speed
            )));
        }
        let mut slice = TlogSlice::new(data);
        let records: Vec<_> = slice.by_ref().collect();
        let report = slice.report().clone();
        if records.is_empty() {
            return Err(Error::bad_input(
                place,
                "no valid MAVLink record: nothing to replay",
            ));
        }
        let system = match opts.system_id {
            Some(s) => s,
            None => records
                .iter()
                .find_map(|r| match &r.message {
                    MavMessage::HEARTBEAT(hb) if is_autopilot(hb) => Some(r.header.system_id as u8),
                    _ => None,
                })
                .ok_or_else(|| {
                    Error::bad_input(
                        place,
                        "no autopilot HEARTBEAT: cannot tell which system to replay (name its system id)",
                    )
                })?,
        };
        let mut stats = ReplayStats::default();
        let mut frames = Vec::with_capacity(records.len());
        let mut identity = None;
        let first_unix_us = records
            .iter()
            .find(|r| r.header.system_id == system as u32)
            .map(|r| r.t_us)
            .ok_or_else(|| Error::bad_input(place, format!("no frame from system {system}")))?;
        let mut last_due = 0;
        for r in &records {
            if r.header.system_id != system as u32 {
                stats.other_systems += 1;
                continue;
            }
            let Some(frame) = frame_of(&data[r.frame_range()]) else {
                continue;
            };
            if identity.is_none() {
                if let MavMessage::HEARTBEAT(hb) = &r.message {
                    if is_autopilot(hb) {
                        identity = Some((system, r.header.component_id));
                    }
                }
            }
            let log_us = r.t_us.saturating_sub(first_unix_us);
            let due_us = ((log_us as f64 / opts.speed).round() as u64).max(last_due);
            last_due = due_us;
            frames.push(LogFrame {
                log_us,
                due_us,
                frame,
                header: r.header,
                version: r.version,
                signed: r.signed,
                message: r.message.clone(),
            });
        }
        stats.frames = frames.len() as u64;
        let log_origin = frames.iter().find_map(|f| match &f.message {
            MavMessage::GPS_GLOBAL_ORIGIN(o) => {
                Some(Geodetic::from_mavlink(o.latitude, o.longitude, o.altitude))
            }
            _ => None,
        });
        let truth = GnssTrack::from_frames(
            frames.iter().map(|f| (f.log_us, f.due_us, &f.message)),
            first_unix_us,
            &opts.outages,
        );
        Ok(TlogReplay {
            place: place.to_string(),
            identity: identity.unwrap_or((system, 1)),
            frames,
            first_unix_us,
            opts,
            next: 0,
            log_origin,
            adopted_origin: None,
            source_set: 1,
            source_set_log: vec![(0, 1)],
            held: None,
            held2: None,
            last_gps_us: None,
            last_out: BTreeMap::new(),
            encoder: FrameEncoder::new(),
            truth,
            report,
            stats,
            record: BridgeRecord::default(),
        })
    }

    /// The file replayed.
    pub fn place(&self) -> &str {
        &self.place
    }

    /// What reading the log found (skipped ranges, truncated tail).
    pub fn report(&self) -> &TlogReport {
        &self.report
    }

    /// Counters so far.
    pub fn stats(&self) -> ReplayStats {
        self.stats
    }

    /// The replayed autopilot's (system id, component id).
    pub fn identity(&self) -> (u8, u8) {
        self.identity
    }

    /// UNIX µs of the first replayed record (log time 0).
    pub fn first_unix_us(&self) -> u64 {
        self.first_unix_us
    }

    /// Log time (µs since the first record) of vehicle time `t_us`.
    pub fn log_us_of(&self, t_us: u64) -> u64 {
        (t_us as f64 * self.opts.speed).round() as u64
    }

    /// Vehicle µs at which the whole log has been replayed.
    pub fn end_us(&self) -> u64 {
        self.frames.last().map_or(0, |f| f.due_us)
    }

    /// The log's own GNSS positions (GLOBAL_POSITION_INT): the truth to score against.
    pub fn gnss_truth(&self) -> &GnssTrack {
        &self.truth
    }

    /// The EKF origin the vehicle reports.
    pub fn origin(&self) -> Option<Geodetic> {
        self.log_origin.or(self.opts.origin).or(self.adopted_origin)
    }

    /// The EKF source set the bridge last switched to (1 at the start).
    pub fn source_set(&self) -> u8 {
        self.source_set
    }

    /// Every source-set change: (vehicle µs, set).
    pub fn source_set_log(&self) -> &[(u64, u8)] {
        &self.source_set_log
    }

    /// The injected outage windows (log seconds).
    pub fn outages(&self) -> &[GnssOutage] {
        &self.opts.outages
    }

    /// Is log time `log_us` inside an outage window?
    pub fn in_outage(&self, log_us: u64) -> bool {
        outage_at(&self.opts.outages, log_us as f64 * 1e-6).is_some()
    }

    /// The frame of record `i` as it goes out (rewritten in outages), or `None` if held back.
    fn outgoing(&mut self, i: usize) -> Option<Outgoing> {
        let f = &self.frames[i];
        let t_s = f.log_us as f64 * 1e-6;
        let due_us = f.due_us;
        let outage =
            outage_at(&self.opts.outages, t_s).map(|(o, since)| (o.profile.clone(), since));
        let Some((p, since)) = outage else {
            match &f.message {
                MavMessage::GPS_RAW_INT(g) if g.fix_type as u8 >= 3 => {
                    self.held = Some(HeldFix {
                        lat: g.lat,
                        lon: g.lon,
                        alt: g.alt,
                        alt_ellipsoid: g.alt_ellipsoid,
                        time_usec: g.time_usec,
                    })
                }
                MavMessage::GPS2_RAW(g) if g.fix_type as u8 >= 3 => {
                    self.held2 = Some(HeldFix {
                        lat: g.lat,
                        lon: g.lon,
                        alt: g.alt,
                        alt_ellipsoid: g.alt_ellipsoid,
                        time_usec: g.time_usec,
                    })
                }
                _ => {}
            }
            return Some(Outgoing {
                due_us,
                frame: f.frame,
                message: f.message.clone(),
            });
        };
        let mut msg = f.message.clone();
        match &mut msg {
            MavMessage::GPS_RAW_INT(g) => {
                if p.silent
                    || (p.fix_type == 0
                        && self.last_gps_us.is_some_and(|l| f.log_us < l + 1_000_000))
                {
                    self.stats.suppressed += 1;
                    return None;
                }
                self.last_gps_us = Some(f.log_us);
                degrade_gps_raw(g, &p, since, self.held.as_ref());
            }
            MavMessage::GPS2_RAW(g) => {
                if p.silent {
                    self.stats.suppressed += 1;
                    return None;
                }
                degrade_gps2_raw(g, &p, since, self.held2.as_ref());
            }
            MavMessage::EKF_STATUS_REPORT(e) => degrade_ekf_status(e, &p, since),
            _ => {
                return Some(Outgoing {
                    due_us,
                    frame: f.frame,
                    message: f.message.clone(),
                })
            }
        }
        self.stats.rewritten += 1;
        if f.signed {
            self.stats.signatures_dropped += 1;
        }
        Some(Outgoing {
            due_us,
            frame: encode_like(f.header, f.version, &msg),
            message: msg,
        })
    }

    fn reply(&mut self, t_us: u64, msg: MavMessage, out: &mut Vec<Outgoing>) {
        let (sys, comp) = self.identity;
        let raw = self.encoder.encode(sys, comp, &msg, false);
        out.push(Outgoing {
            due_us: t_us,
            frame: RawFrame::from_v2_raw(&raw),
            message: msg,
        });
    }
}

impl CommandTarget for TlogReplay {
    fn identity(&self) -> (u8, u8) {
        self.identity
    }
    fn can_emit(&self, msg_id: u32) -> bool {
        msg_id == GPS_GLOBAL_ORIGIN_ID
            || self.frames.iter().any(|f| f.message.message_id() == msg_id)
    }
    fn interval_us(&self, _msg_id: u32) -> i32 {
        // Whatever the log has: not a configured stream.
        0
    }
    fn accepts_origin(&self) -> bool {
        self.origin().is_none()
    }
}

impl SimVehicle for TlogReplay {
    fn record(&self) -> &BridgeRecord {
        &self.record
    }

    fn next_due_us(&self) -> Option<u64> {
        self.frames.get(self.next).map(|f| f.due_us)
    }

    fn poll(&mut self, now_us: u64, out: &mut Vec<Outgoing>) {
        while self.next < self.frames.len() && self.frames[self.next].due_us <= now_us {
            let i = self.next;
            self.next += 1;
            if let Some(o) = self.outgoing(i) {
                self.stats.emitted += 1;
                self.last_out
                    .insert(o.message.message_id(), (o.frame, o.message.clone()));
                out.push(o);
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
        let header = frame.header();
        self.record.heard.push(Heard {
            t_us: now_us,
            header,
            message: message.clone(),
        });
        if let MavMessage::VISION_POSITION_ESTIMATE(v) = message {
            let in_outage = self.in_outage(self.log_us_of(now_us));
            let origin = self.origin();
            self.record.vision.push(ReceivedVision::new(
                now_us,
                &header,
                v,
                in_outage,
                origin,
                self.source_set,
            ));
        }
        let resp = respond(&*self, &header, message);
        for m in resp.replies {
            self.reply(now_us, m, out);
        }
        for e in resp.effects {
            match e {
                // The log's rates are what they are.
                Effect::SetInterval { .. } => {}
                Effect::SetSourceSet(s) => {
                    self.source_set = s;
                    self.source_set_log.push((now_us, s));
                }
                Effect::SetOrigin(g) => self.adopted_origin = Some(g),
                Effect::Emit(GPS_GLOBAL_ORIGIN_ID) => {
                    if let Some(o) = self.origin() {
                        let m = MavMessage::GPS_GLOBAL_ORIGIN(apm::GPS_GLOBAL_ORIGIN_DATA {
                            latitude: (o.lat_deg * 1e7).round() as i32,
                            longitude: (o.lon_deg * 1e7).round() as i32,
                            altitude: (o.alt_m * 1e3).round() as i32,
                            time_usec: 0,
                        });
                        self.reply(now_us, m, out);
                    }
                }
                Effect::Emit(id) => {
                    if let Some((frame, message)) = self.last_out.get(&id) {
                        out.push(Outgoing {
                            due_us: now_us,
                            frame: *frame,
                            message: message.clone(),
                        });
                    }
                }
            }
        }
    }
}

#[path = "replay_truth.rs"]
mod truth;
pub use truth::{GnssTrack, GnssTruth};

#[cfg(test)]
#[path = "replay_tests.rs"]
mod tests;
