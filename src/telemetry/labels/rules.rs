//! The labelling rules (documented on [`super`]): system choice, GNSS gate, vision periods,
//! timebase, origin.

use super::{
    build_track, GpsReport, LabelExtractor, LabelSource, LabelStats, Labels, OriginSource, Sample,
    Timebase, VisionRule,
};
use crate::error::{Error, Result};
use crate::geo::{GeoOrigin, Geodetic};
use crate::telemetry::attitude::AttitudeTrack;
use crate::telemetry::timebase::map_to_receive_clock;

/// Far enough in the past to stand for "since before the log began", µs.
const LOG_START: i64 = i64::MIN / 4;

/// The EKF source set of an ArduPilot `EK3_SRCn_POSXY` / `EK3_SRCn_POSZ` parameter name.
pub(super) fn ekf_source_param(name: &str) -> Option<u8> {
    let rest = name.strip_prefix("EK3_SRC")?;
    let set = rest.chars().next()?.to_digit(10)? as u8;
    let axis = &rest[1..];
    ((1..=3).contains(&set) && (axis == "_POSXY" || axis == "_POSZ")).then_some(set)
}

/// Why a sample was rejected by the GNSS gate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum GpsFail {
    Fix,
    Accuracy,
}

pub(super) fn finish(ex: LabelExtractor, place: &str, given: Option<GeoOrigin>) -> Result<Labels> {
    let s = &ex.settings;
    let source_name = match s.source {
        LabelSource::GlobalPositionInt => "GLOBAL_POSITION_INT",
        LabelSource::GpsRawInt => "GPS_RAW_INT",
    };
    let system = choose_system(&ex, place, source_name)?;
    let (samples, messages) = samples_of(&ex, system);
    let duplicates = messages - samples.len();
    let gate = GnssGate::of(&ex, system);
    let vision = if s.source == LabelSource::GlobalPositionInt {
        vision_periods(&ex, system)
    } else {
        Vec::new()
    };
    let (label_times, timebase_segments) = match s.timebase {
        Timebase::Receive => (samples.iter().map(|x| x.t_recv).collect(), 1),
        Timebase::Autopilot => {
            let pairs: Vec<(i64, i64)> = samples.iter().map(|x| (x.t_recv, x.t_own)).collect();
            map_to_receive_clock(&pairs)
        }
    };
    let mut rejected = Rejected::default();
    let mut accepted = Vec::new();
    for (x, &t_label) in samples.iter().zip(&label_times) {
        match gate.verdict(x.t_recv) {
            Err(None) => rejected.no_gps += 1,
            Err(Some(GpsFail::Fix)) => rejected.fix += 1,
            Err(Some(GpsFail::Accuracy)) => rejected.accuracy += 1,
            Ok(()) if inside(&vision, x.t_recv) => rejected.vision += 1,
            Ok(()) => accepted.push((t_label, *x)),
        }
    }
    if accepted.is_empty() {
        let r = &rejected;
        return Err(Error::bad_input(
            place,
            format!(
                "no {source_name} sample of system {system} passes the label rules ({messages} \
                 messages: {} without GPS status, {} below fix type {}, {} over \
                 the accuracy limits, {} in vision periods)",
                r.no_gps, r.fix, s.required_fix, r.accuracy, r.vision
            ),
        ));
    }
    let (origin, origin_source) = match (given, ex.origins.iter().find(|(sys, _)| *sys == system)) {
        (Some(o), _) => (o, OriginSource::Given),
        (None, Some(&(_, o))) => (o, OriginSource::GpsGlobalOrigin),
        (None, None) => {
            let x = accepted[0].1;
            (
                Geodetic::from_mavlink(x.lat_e7, x.lon_e7, x.alt_mm),
                OriginSource::FirstLabel,
            )
        }
    };
    origin
        .validate()
        .map_err(|m| Error::bad_input(place, format!("site origin: {m}")))?;
    let track =
        build_track(&accepted, origin, s.max_gap_ms).map_err(|m| Error::bad_input(place, m))?;
    let stats = LabelStats {
        system_id: system,
        source: s.source,
        messages,
        duplicates,
        accepted: accepted.len(),
        rejected_no_gps: rejected.no_gps,
        rejected_fix: rejected.fix,
        rejected_accuracy: rejected.accuracy,
        rejected_vision: rejected.vision,
        vision_periods: vision
            .iter()
            .map(|&(a, b)| (a.max(ex.first_t), b.min(ex.last_t)))
            .filter(|(a, b)| a <= b)
            .collect(),
        origin_source,
        timebase_segments,
    };
    let attitude = AttitudeTrack::new(
        ex.attitudes
            .iter()
            .filter(|a| a.0 == system)
            .map(|a| (a.1, a.2))
            .collect(),
        s.max_gap_ms as i64 * 1000,
    );
    Ok(Labels {
        track,
        attitude,
        stats,
    })
}

/// Samples rejected, by rule.
#[derive(Debug, Default)]
struct Rejected {
    no_gps: usize,
    fix: usize,
    accuracy: usize,
    vision: usize,
}

/// `system`'s position samples in receive order, duplicates (the same message heard twice,
/// e.g. on two links) dropped, and how many messages there were.
fn samples_of(ex: &LabelExtractor, system: u8) -> (Vec<Sample>, usize) {
    let mut samples: Vec<Sample> = ex
        .samples
        .iter()
        .copied()
        .filter(|x| x.system == system)
        .collect();
    samples.sort_by_key(|x| x.t_recv);
    let messages = samples.len();
    samples.dedup_by(|b, a| {
        (a.t_own, a.lat_e7, a.lon_e7, a.alt_mm) == (b.t_own, b.lat_e7, b.lon_e7, b.alt_mm)
    });
    (samples, messages)
}

/// The GNSS gate of one system: its GPS_RAW_INT reports in receive order, judged against the
/// label settings.
struct GnssGate<'a> {
    s: &'a super::LabelSettings,
    reports: Vec<GpsReport>,
    /// Receive times of the failing reports (µs) and why they fail.
    failing: Vec<(i64, GpsFail)>,
}

impl GnssGate<'_> {
    fn of(ex: &LabelExtractor, system: u8) -> GnssGate<'_> {
        let mut reports: Vec<GpsReport> = ex
            .gps
            .iter()
            .copied()
            .filter(|g| g.system == system)
            .collect();
        reports.sort_by_key(|g| g.t_recv);
        let mut gate = GnssGate {
            s: &ex.settings,
            reports,
            failing: Vec::new(),
        };
        gate.failing = gate
            .reports
            .iter()
            .filter_map(|g| gate.judge(g).map(|f| (g.t_recv, f)))
            .collect();
        gate
    }

    /// Why report `g` fails the fix or accuracy rule, if it does.
    fn judge(&self, g: &GpsReport) -> Option<GpsFail> {
        let s = self.s;
        let over = |acc_mm: u32, max_m: f64| acc_mm > 0 && acc_mm as f64 / 1000.0 > max_m;
        if g.fix < s.required_fix {
            Some(GpsFail::Fix)
        } else if over(g.h_acc_mm, s.max_h_acc_m) || over(g.v_acc_mm, s.max_v_acc_m) {
            Some(GpsFail::Accuracy)
        } else {
            None
        }
    }

    /// A sample received at `t` (µs): accepted, rejected for no recent GPS status
    /// (`Err(None)`), or for the latest report's failure or one within the fix margin.
    fn verdict(&self, t: i64) -> std::result::Result<(), Option<GpsFail>> {
        let timeout = self.s.gps_timeout_ms as i64 * 1000;
        let margin = self.s.fix_margin_ms as i64 * 1000;
        let latest = self
            .reports
            .partition_point(|g| g.t_recv <= t)
            .checked_sub(1)
            .map(|i| &self.reports[i]);
        match latest {
            None => Err(None),
            Some(g) if t - g.t_recv > timeout => Err(None),
            Some(g) => match self
                .judge(g)
                .or_else(|| nearest_failure(&self.failing, t, margin))
            {
                Some(f) => Err(Some(f)),
                None => Ok(()),
            },
        }
    }
}

/// The vehicle: as asked, or the only system sending the source message.
fn choose_system(ex: &LabelExtractor, place: &str, source_name: &str) -> Result<u8> {
    let mut systems: Vec<u8> = ex.samples.iter().map(|x| x.system).collect();
    systems.sort_unstable();
    systems.dedup();
    let list = || {
        systems
            .iter()
            .map(|s| s.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    };
    match (ex.system, systems.as_slice()) {
        (Some(want), _) if systems.contains(&want) => Ok(want),
        (Some(want), []) => Err(Error::bad_input(
            place,
            format!("no {source_name} in the log (asked for system {want})"),
        )),
        (Some(want), _) => Err(Error::bad_input(
            place,
            format!(
                "no {source_name} from system {want}; systems sending it: {}",
                list()
            ),
        )),
        (None, []) => Err(Error::bad_input(
            place,
            format!("no {source_name} in the log"),
        )),
        (None, [only]) => Ok(*only),
        (None, _) => Err(Error::bad_input(
            place,
            format!(
                "systems {} all send {source_name}: choose the vehicle's system id",
                list()
            ),
        )),
    }
}

/// The failing GPS report nearest to `t` within `margin`, if any.
fn nearest_failure(failing: &[(i64, GpsFail)], t: i64, margin: i64) -> Option<GpsFail> {
    let i = failing.partition_point(|&(ft, _)| ft < t);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter_map(|j| failing.get(j))
        .filter(|(ft, _)| (ft - t).abs() <= margin)
        .min_by_key(|(ft, _)| (ft - t).abs())
        .map(|&(_, f)| f)
}

/// Whether `t` lies in one of the sorted, disjoint intervals.
fn inside(intervals: &[(i64, i64)], t: i64) -> bool {
    let i = intervals.partition_point(|&(a, _)| a <= t);
    i > 0 && t <= intervals[i - 1].1
}

/// Vision periods of `system`, receive clock, margins applied, sorted and merged.
fn vision_periods(ex: &LabelExtractor, system: u8) -> Vec<(i64, i64)> {
    let s = &ex.settings;
    let is_vision = |set: Option<u8>| -> bool {
        let Some(set) = set else { return true };
        let params: Vec<bool> = ex
            .source_params
            .iter()
            .filter(|(sys, n, _)| *sys == system && *n == set)
            .map(|&(_, _, ext)| ext)
            .collect();
        if params.is_empty() {
            s.vision_source_sets.contains(&set)
        } else {
            params.iter().any(|&ext| ext)
        }
    };

    // Source-set switches, in receive order.
    enum Ev {
        Cmd(u8),
        Ack(bool),
    }
    let mut events: Vec<(i64, Ev)> = ex
        .set_commands
        .iter()
        .filter(|(target, _, _)| *target == system || *target == 0)
        .map(|&(_, t, set)| (t, Ev::Cmd(set)))
        .chain(
            ex.set_acks
                .iter()
                .filter(|(sys, _, _)| *sys == system)
                .map(|&(_, t, ok)| (t, Ev::Ack(ok))),
        )
        .collect();
    events.sort_by_key(|(t, _)| *t);
    let mut periods = Vec::new();
    let mut open: Option<i64> = is_vision(Some(1)).then_some(LOG_START);
    let mut pending: Option<(i64, u8)> = None;
    for (t, ev) in events {
        match ev {
            Ev::Cmd(set) => pending = Some((t, set)),
            Ev::Ack(false) => pending = None,
            Ev::Ack(true) => {
                let cmd = pending.take();
                let vision_now = is_vision(cmd.map(|(_, set)| set));
                match (open, vision_now) {
                    (None, true) => open = Some(cmd.map_or(t, |(tc, _)| tc)),
                    (Some(start), false) => {
                        periods.push((start, t));
                        open = None;
                    }
                    _ => {}
                }
            }
        }
    }
    if let Some(start) = open {
        periods.push((start, i64::MAX / 4));
    }
    if s.vision_rule == VisionRule::AnyMessage {
        periods.extend(
            ex.vision_msgs
                .iter()
                .filter(|(sender, _)| *sender != Some(system))
                .map(|&(_, t)| (t, t)),
        );
    }
    let margin = s.vision_margin_ms as i64 * 1000;
    let mut widened: Vec<(i64, i64)> = periods
        .into_iter()
        .map(|(a, b)| (a.saturating_sub(margin), b.saturating_add(margin)))
        .collect();
    widened.sort_unstable();
    let mut merged: Vec<(i64, i64)> = Vec::new();
    for (a, b) in widened {
        match merged.last_mut() {
            Some(last) if a <= last.1 => last.1 = last.1.max(b),
            _ => merged.push((a, b)),
        }
    }
    merged
}
