//! Training labels from a vehicle's own telemetry (DESIGN.md §5).
//!
//! Feed every record of a tlog to a [`LabelExtractor`]; [`LabelExtractor::finish`] applies the
//! rules below and returns a [`LabelTrack`]: timestamped positions in the site NED frame (m)
//! that can be interpolated to frame capture times ([`LabelTrack::at`]).
//!
//! **Position source** (`labels.source`): GLOBAL_POSITION_INT (the autopilot's filtered
//! estimate, default) or GPS_RAW_INT (the receiver's own fix). Latitude, longitude and the AMSL
//! altitude of the message; the site origin uses the same datum (see [`crate::geo`]).
//!
//! **GNSS gate.** A sample is accepted only if the latest GPS_RAW_INT of the vehicle, received
//! no more than `gps_timeout_ms` before it, has `fix_type ≥ required_fix` and, where it reports
//! them, `h_acc ≤ max_h_acc_m` and `v_acc ≤ max_v_acc_m`; and if no *failing* GPS_RAW_INT was
//! received within `fix_margin_ms` before or after it (the EKF needs time to re-converge after
//! RTK fixed returns, and a drop is reported a little after it happened). h_acc/v_acc = 0 counts
//! as "not reported": MAVLink 1 frames lack these extension fields and MAVLink 2 truncates
//! trailing zeros, so 0 and absent cannot be told apart (no receiver reports 0 mm).
//!
//! **Vision exclusion** (GLOBAL_POSITION_INT source only; the receiver's raw fix does not
//! depend on what the EKF fuses). Excluded are all samples within `vision_margin_ms` of
//! - a period in which an EKF source set that uses external navigation was active: switched by
//!   COMMAND_LONG/COMMAND_INT `MAV_CMD_SET_EKF_SOURCE_SET` (42007) to the vehicle and accepted
//!   by its COMMAND_ACK; the period starts at the command and ends at the accepted switch to a
//!   non-vision set. A set counts as vision if the log's PARAM_VALUE says its
//!   `EK3_SRCn_POSXY` or `EK3_SRCn_POSZ` is 6 (ExternalNav), otherwise if it is listed in
//!   `vision_source_sets`. An accepted ACK whose command is not in the log switches to an
//!   unknown set, which counts as vision;
//! - with `vision_rule = "any_message"` (default) also every external-position message in the
//!   log (VISION_POSITION_ESTIMATE, GLOBAL_VISION_POSITION_ESTIMATE, VICON_POSITION_ESTIMATE,
//!   ATT_POS_MOCAP, VISION_POSITION_DELTA, and ODOMETRY not sent by the vehicle itself), because
//!   a log alone does not prove the EKF ignored them. `"source_switch"` trusts the source sets
//!   only: for ArduPilot logs in which the bridge kept streaming while GPS was the active set.
//!
//! **Times.** Gating works on the tlog receive times. Label times are, with
//! `timebase = "autopilot"` (default), the message's own timestamp mapped onto the receive
//! clock without link jitter ([`crate::telemetry::timebase`]), or the plain receive time with `"receive"`.
//!
//! **Origin.** The log's GPS_GLOBAL_ORIGIN (the EKF origin) from the vehicle, else the first
//! accepted sample; a caller-given origin (e.g. an existing model's) overrides both.

use std::fmt;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::tlog::{read_file, MavMessage, TlogRecord, TlogReport, TlogSlice};
use crate::check::Check;
use crate::error::Result;
use crate::geo::{GeoOrigin, Geodetic, LocalNed};
use crate::regress::Attitude;
use crate::telemetry::attitude::AttitudeTrack;
use mavlink::dialects::ardupilotmega::{MavCmd, MavResult};

mod rules;
mod track;

pub use track::{FrameLabelStats, Label, LabelTrack};

/// Which message the label positions come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LabelSource {
    /// The autopilot's filtered estimate.
    GlobalPositionInt,
    /// The GNSS receiver's raw position.
    GpsRawInt,
}

/// What marks a period as "fed with external positions".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VisionRule {
    /// Source-set switches and any external-position message.
    AnyMessage,
    /// Source-set switches only.
    SourceSwitch,
}

/// Which clock the label times are on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Timebase {
    /// The message's own timestamp mapped onto the receive clock (no link jitter).
    Autopilot,
    /// The tlog receive time.
    Receive,
}

/// The `[labels]` settings section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LabelSettings {
    /// Position source.
    pub source: LabelSource,
    /// Minimum GPS_RAW_INT fix_type (3 3D, 4 DGPS, 5 RTK float, 6 RTK fixed).
    pub required_fix: u8,
    /// Maximum reported horizontal accuracy (GPS_RAW_INT.h_acc), metres.
    pub max_h_acc_m: f64,
    /// Maximum reported vertical accuracy (GPS_RAW_INT.v_acc), metres.
    pub max_v_acc_m: f64,
    /// A sample needs a GPS_RAW_INT received at most this long before it, ms.
    pub gps_timeout_ms: u64,
    /// Samples this close to a failing GPS_RAW_INT are rejected too, ms.
    pub fix_margin_ms: u64,
    /// What marks vision periods.
    pub vision_rule: VisionRule,
    /// Samples this close to a vision period are rejected too, ms.
    pub vision_margin_ms: u64,
    /// EKF source sets (1..3) treated as vision when the log has no EK3_SRCn_POSXY/POSZ.
    pub vision_source_sets: Vec<u8>,
    /// Labels are never interpolated across a gap longer than this, ms.
    pub max_gap_ms: u64,
    /// Clock of the label times.
    pub timebase: Timebase,
}

impl Default for LabelSettings {
    fn default() -> Self {
        LabelSettings {
            source: LabelSource::GlobalPositionInt,
            required_fix: 6,
            max_h_acc_m: 0.10,
            max_v_acc_m: 0.20,
            gps_timeout_ms: 1500,
            fix_margin_ms: 2000,
            vision_rule: VisionRule::AnyMessage,
            vision_margin_ms: 5000,
            vision_source_sets: vec![2, 3],
            max_gap_ms: 500,
            timebase: Timebase::Autopilot,
        }
    }
}

impl LabelSettings {
    /// Check ranges; errors name the key.
    pub fn validate(&self, c: &Check) -> Result<()> {
        c.range("labels.required_fix", self.required_fix as f64, 0.0, 8.0)?;
        c.positive("labels.max_h_acc_m", self.max_h_acc_m)?;
        c.positive("labels.max_v_acc_m", self.max_v_acc_m)?;
        c.range(
            "labels.gps_timeout_ms",
            self.gps_timeout_ms as f64,
            1.0,
            60_000.0,
        )?;
        c.range(
            "labels.fix_margin_ms",
            self.fix_margin_ms as f64,
            0.0,
            600_000.0,
        )?;
        c.range(
            "labels.vision_margin_ms",
            self.vision_margin_ms as f64,
            0.0,
            600_000.0,
        )?;
        c.range("labels.max_gap_ms", self.max_gap_ms as f64, 1.0, 60_000.0)?;
        if let Some(bad) = self
            .vision_source_sets
            .iter()
            .find(|s| !(1..=3).contains(*s))
        {
            return Err(c.fail(
                "labels.vision_source_sets",
                format!("{bad} is no EKF source set (1, 2 or 3)"),
            ));
        }
        Ok(())
    }
}

/// Where the site origin came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OriginSource {
    /// The log's GPS_GLOBAL_ORIGIN.
    GpsGlobalOrigin,
    /// The first accepted label.
    FirstLabel,
    /// Given by the caller.
    Given,
}

/// What the extraction did, for the user.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LabelStats {
    /// The vehicle labelled.
    pub system_id: u8,
    /// The position source used.
    pub source: LabelSource,
    /// Position messages of that source from the vehicle.
    pub messages: usize,
    /// Exact repeats (same own timestamp and position) dropped before gating.
    pub duplicates: usize,
    /// Samples accepted as labels.
    pub accepted: usize,
    /// Rejected: no GPS_RAW_INT within `gps_timeout_ms` before them.
    pub rejected_no_gps: usize,
    /// Rejected: fix type below `required_fix` (or within the margin of such a report).
    pub rejected_fix: usize,
    /// Rejected: h_acc/v_acc over the limits (or within the margin of such a report).
    pub rejected_accuracy: usize,
    /// Rejected: in a vision period.
    pub rejected_vision: usize,
    /// Vision periods (with margins, merged), receive clock µs; an open end is the log's end.
    pub vision_periods: Vec<(i64, i64)>,
    /// Where the origin came from.
    pub origin_source: OriginSource,
    /// Clock segments of the autopilot timebase (reboots split them).
    pub timebase_segments: usize,
}

impl fmt::Display for LabelStats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let source = match self.source {
            LabelSource::GlobalPositionInt => "GLOBAL_POSITION_INT",
            LabelSource::GpsRawInt => "GPS_RAW_INT",
        };
        write!(
            f,
            "labels from {source} of system {}: {} accepted of {} (rejected: {} no GPS status, \
             {} fix, {} accuracy, {} vision in {} periods; {} duplicates)",
            self.system_id,
            self.accepted,
            self.messages,
            self.rejected_no_gps,
            self.rejected_fix,
            self.rejected_accuracy,
            self.rejected_vision,
            self.vision_periods.len(),
            self.duplicates
        )
    }
}

/// The extracted labels with their statistics.
#[derive(Debug, Clone)]
pub struct Labels {
    /// The labels, in the site NED frame, interpolable.
    pub track: LabelTrack,
    /// The same vehicle's attitude (its ATTITUDE messages), on the tlog's receive clock.
    pub attitude: AttitudeTrack,
    /// What was accepted and rejected.
    pub stats: LabelStats,
}

/// A position sample of the chosen source.
#[derive(Debug, Clone, Copy)]
struct Sample {
    system: u8,
    /// Receive time, µs.
    t_recv: i64,
    /// The message's own timestamp, µs.
    t_own: i64,
    lat_e7: i32,
    lon_e7: i32,
    alt_mm: i32,
}

/// A GPS_RAW_INT status report.
#[derive(Debug, Clone, Copy)]
struct GpsReport {
    system: u8,
    t_recv: i64,
    fix: u8,
    h_acc_mm: u32,
    v_acc_mm: u32,
}

/// Collects what the rules need from a stream of tlog records.
#[derive(Debug, Clone)]
pub struct LabelExtractor {
    settings: LabelSettings,
    system: Option<u8>,
    samples: Vec<Sample>,
    gps: Vec<GpsReport>,
    /// External-position messages: (sender system for ODOMETRY, which vehicles also send
    /// about themselves; `None` for the types only external sources send, receive time).
    vision_msgs: Vec<(Option<u8>, i64)>,
    /// Source-set commands: (target system, receive time, set).
    set_commands: Vec<(u8, i64, u8)>,
    /// 42007 ACKs: (sender system, receive time, accepted).
    set_acks: Vec<(u8, i64, bool)>,
    /// EK3_SRCn_POSXY/POSZ values: (sender, set, is ExternalNav).
    source_params: Vec<(u8, u8, bool)>,
    /// GPS_GLOBAL_ORIGIN: (sender, origin).
    origins: Vec<(u8, Geodetic)>,
    /// ATTITUDE: (sender, receive time, attitude).
    attitudes: Vec<(u8, i64, Attitude)>,
    /// Latest GPS_RAW_INT verdict per system (receive time, passes fix and accuracy) and the
    /// running count of samples that passed it, for [`LabelExtractor::provisional_accepted`].
    latest_gps: Vec<(u8, i64, bool)>,
    last_vision_t: i64,
    provisional: usize,
    /// Earliest and latest receive time seen, µs.
    first_t: i64,
    last_t: i64,
}

impl LabelExtractor {
    /// An extractor for vehicle `system` (`None`: the only system that sends the source
    /// message; several are an error at `finish`).
    pub fn new(settings: LabelSettings, system: Option<u8>) -> Self {
        LabelExtractor {
            settings,
            system,
            samples: Vec::new(),
            gps: Vec::new(),
            vision_msgs: Vec::new(),
            set_commands: Vec::new(),
            set_acks: Vec::new(),
            source_params: Vec::new(),
            origins: Vec::new(),
            attitudes: Vec::new(),
            latest_gps: Vec::new(),
            last_vision_t: i64::MIN / 4,
            provisional: 0,
            first_t: i64::MAX,
            last_t: i64::MIN,
        }
    }

    /// A running estimate of the labels accepted so far (for a live status line): samples of
    /// the vehicle whose latest GPS_RAW_INT passed the gate and that came no sooner than
    /// `vision_margin_ms` after a vision message. An upper bound of what [`finish`] accepts:
    /// margins after a sample, source switches and duplicates are only judged there.
    ///
    /// [`finish`]: LabelExtractor::finish
    pub fn provisional_accepted(&self) -> usize {
        self.provisional
    }

    fn count_provisional(&mut self, system: u8, t: i64) {
        if self.system.is_some_and(|want| want != system) {
            return;
        }
        let timeout = self.settings.gps_timeout_ms as i64 * 1000;
        let gps_ok = self
            .latest_gps
            .iter()
            .any(|&(sys, tg, ok)| sys == system && ok && t.saturating_sub(tg) <= timeout);
        let vision_free = self.settings.source == LabelSource::GpsRawInt
            || t.saturating_sub(self.last_vision_t) > self.settings.vision_margin_ms as i64 * 1000;
        if gps_ok && vision_free {
            self.provisional += 1;
        }
    }

    fn note_gps(&mut self, system: u8, t: i64, fix: u8, h_acc_mm: u32, v_acc_mm: u32) {
        let s = &self.settings;
        let over = |acc_mm: u32, max_m: f64| acc_mm > 0 && acc_mm as f64 / 1000.0 > max_m;
        let ok = fix >= s.required_fix
            && !over(h_acc_mm, s.max_h_acc_m)
            && !over(v_acc_mm, s.max_v_acc_m);
        match self
            .latest_gps
            .iter_mut()
            .find(|(sys, _, _)| *sys == system)
        {
            Some(entry) => *entry = (system, t, ok),
            None => self.latest_gps.push((system, t, ok)),
        }
    }

    /// Take what matters from one record (any order of arrival; records are sorted by
    /// receive time where it matters).
    pub fn push(&mut self, rec: &TlogRecord) {
        let t = rec.t_us.min(i64::MAX as u64) as i64;
        let sys = rec.header.system_id.min(255) as u8;
        self.first_t = self.first_t.min(t);
        self.last_t = self.last_t.max(t);
        match &rec.message {
            MavMessage::GLOBAL_POSITION_INT(m)
                if self.settings.source == LabelSource::GlobalPositionInt =>
            {
                self.samples.push(Sample {
                    system: sys,
                    t_recv: t,
                    t_own: m.time_boot_ms as i64 * 1000,
                    lat_e7: m.lat,
                    lon_e7: m.lon,
                    alt_mm: m.alt,
                });
                self.count_provisional(sys, t);
            }
            MavMessage::GPS_RAW_INT(m) => {
                self.gps.push(GpsReport {
                    system: sys,
                    t_recv: t,
                    fix: m.fix_type as u8,
                    h_acc_mm: m.h_acc,
                    v_acc_mm: m.v_acc,
                });
                self.note_gps(sys, t, m.fix_type as u8, m.h_acc, m.v_acc);
                if self.settings.source == LabelSource::GpsRawInt {
                    self.samples.push(Sample {
                        system: sys,
                        t_recv: t,
                        t_own: m.time_usec.min(i64::MAX as u64) as i64,
                        lat_e7: m.lat,
                        lon_e7: m.lon,
                        alt_mm: m.alt,
                    });
                    self.count_provisional(sys, t);
                }
            }
            MavMessage::ATTITUDE(a) => {
                let att = Attitude {
                    roll: a.roll as f64,
                    pitch: a.pitch as f64,
                    yaw: a.yaw as f64,
                };
                if [att.roll, att.pitch, att.yaw].iter().all(|x| x.is_finite()) {
                    self.attitudes.push((sys, t, att));
                }
            }
            MavMessage::VISION_POSITION_ESTIMATE(_)
            | MavMessage::GLOBAL_VISION_POSITION_ESTIMATE(_)
            | MavMessage::VICON_POSITION_ESTIMATE(_)
            | MavMessage::ATT_POS_MOCAP(_)
            | MavMessage::VISION_POSITION_DELTA(_)
            | MavMessage::ODOMETRY(_) => {
                let odometry = matches!(rec.message, MavMessage::ODOMETRY(_));
                self.vision_msgs.push((odometry.then_some(sys), t));
                if self.settings.vision_rule == VisionRule::AnyMessage
                    && !(odometry && self.system.is_none_or(|want| want == sys))
                {
                    self.last_vision_t = self.last_vision_t.max(t);
                }
            }
            MavMessage::COMMAND_LONG(m) if m.command == MavCmd::MAV_CMD_SET_EKF_SOURCE_SET => {
                self.set_commands.push((m.target_system, t, m.param1 as u8));
            }
            MavMessage::COMMAND_INT(m) if m.command == MavCmd::MAV_CMD_SET_EKF_SOURCE_SET => {
                self.set_commands.push((m.target_system, t, m.param1 as u8));
            }
            MavMessage::COMMAND_ACK(m) if m.command == MavCmd::MAV_CMD_SET_EKF_SOURCE_SET => {
                self.set_acks
                    .push((sys, t, m.result == MavResult::MAV_RESULT_ACCEPTED));
            }
            MavMessage::PARAM_VALUE(m) => {
                if let Some(set) = rules::ekf_source_param(m.param_id.to_str().unwrap_or("")) {
                    self.source_params.push((sys, set, m.param_value == 6.0));
                }
            }
            MavMessage::GPS_GLOBAL_ORIGIN(m) => {
                self.origins.push((
                    sys,
                    Geodetic::from_mavlink(m.latitude, m.longitude, m.altitude),
                ));
            }
            _ => {}
        }
    }

    /// Apply the rules. `place` names the log in errors; `origin` overrides the site origin.
    pub fn finish(self, place: &str, origin: Option<GeoOrigin>) -> Result<Labels> {
        rules::finish(self, place, origin)
    }
}

/// Read a tlog file and extract its labels; also returns the reader's report.
pub fn labels_from_tlog(
    path: &Path,
    settings: &LabelSettings,
    system: Option<u8>,
    origin: Option<GeoOrigin>,
) -> Result<(Labels, TlogReport)> {
    let data = read_file(path)?;
    let mut records = TlogSlice::new(&data);
    let mut extractor = LabelExtractor::new(settings.clone(), system);
    for rec in records.by_ref() {
        extractor.push(&rec);
    }
    let labels = extractor.finish(&path.display().to_string(), origin)?;
    Ok((labels, records.report().clone()))
}

/// Convert accepted samples to site NED and build the track (shared by `rules`).
fn build_track(
    accepted: &[(i64, Sample)],
    origin: GeoOrigin,
    max_gap_ms: u64,
) -> Result<LabelTrack, String> {
    let frame = LocalNed::new(origin);
    let labels = accepted
        .iter()
        .map(|&(t_us, s)| Label {
            t_us,
            ned: frame.ned(&Geodetic::from_mavlink(s.lat_e7, s.lon_e7, s.alt_mm)),
        })
        .collect::<Vec<_>>();
    if let Some(bad) = labels.iter().find(|l| !l.ned.iter().all(|v| v.is_finite())) {
        return Err(format!("label at {} µs is not a finite position", bad.t_us));
    }
    Ok(LabelTrack::new(origin, labels, max_gap_ms as i64 * 1000))
}

#[cfg(test)]
#[path = "labels_tests.rs"]
mod tests;
