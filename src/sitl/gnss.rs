//! What a GNSS receiver reports, in good times and in outages: the simulated autopilot fills
//! its GPS_RAW_INT and EKF_STATUS_REPORT from here, and the tlog replay rewrites recorded ones
//! with the same rules, so both degrade GNSS the same way. The `[gnss]` and `[[gnss_outage]]`
//! sections of a scenario file are [`ReceiverQuality`] and [`OutageSection`].
//!
//! Field knowledge behind the defaults:
//! - RTK fixed (fix 6) with a multi-constellation receiver: 20–30 satellites, HDOP ≈ 0.6–0.9,
//!   h_acc 1–2 cm, v_acc 2–3 cm, speed accuracy a few cm/s.
//! - A receiver that lost its fix (fix 1, "no fix") still reports satellites it tracks and
//!   HDOP 99.99 (u-blox), with accuracy estimates of tens of metres that keep growing; its
//!   position fields hold the last fix (ArduPilot keeps `location()` and `last_fix_time_ms`
//!   frozen, and GPS_RAW_INT.time_usec is that last fix time).
//! - fix 0 means no receiver at all: ArduPilot then sends GPS_RAW_INT at only 1 Hz.
//! - EKF3 flags GPS glitching (EKF_STATUS_REPORT bit 32768) when GPS innovations fail, and
//!   loses the absolute horizontal position flags when it cannot use GPS.

use serde::{Deserialize, Serialize};

use crate::check::Check;
use crate::error::Result;
use crate::link::apm::{self, EkfStatusFlags, GpsFixType};

/// EKF_STATUS_REPORT flags of a healthy EKF3 navigating on GPS in flight.
pub fn healthy_ekf_flags() -> EkfStatusFlags {
    EkfStatusFlags::EKF_ATTITUDE
        | EkfStatusFlags::EKF_VELOCITY_HORIZ
        | EkfStatusFlags::EKF_VELOCITY_VERT
        | EkfStatusFlags::EKF_POS_HORIZ_REL
        | EkfStatusFlags::EKF_POS_HORIZ_ABS
        | EkfStatusFlags::EKF_POS_VERT_ABS
        | EkfStatusFlags::EKF_PRED_POS_HORIZ_REL
        | EkfStatusFlags::EKF_PRED_POS_HORIZ_ABS
}

/// `[gnss]`: the receiver's quality outside outages.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReceiverQuality {
    /// Fix type (6 = RTK fixed).
    pub fix_type: u8,
    /// Satellites used (a slow ±1 wander is added).
    pub satellites: u8,
    pub hdop: f64,
    pub vdop: f64,
    /// Reported horizontal accuracy, metres.
    pub h_acc_m: f64,
    /// Reported vertical accuracy, metres.
    pub v_acc_m: f64,
    /// Reported speed accuracy, m/s.
    pub vel_acc_mps: f64,
    /// Actual horizontal position noise of the reports, σ metres per axis.
    pub position_noise_m: f64,
    /// Actual vertical position noise, σ metres.
    pub altitude_noise_m: f64,
}

impl Default for ReceiverQuality {
    fn default() -> Self {
        ReceiverQuality {
            fix_type: 6,
            satellites: 24,
            hdop: 0.7,
            vdop: 1.1,
            h_acc_m: 0.014,
            v_acc_m: 0.022,
            vel_acc_mps: 0.04,
            position_noise_m: 0.008,
            altitude_noise_m: 0.012,
        }
    }
}

impl ReceiverQuality {
    pub(crate) fn validate(&self, c: &Check, prefix: &str) -> Result<()> {
        c.range(
            &format!("{prefix}.fix_type"),
            self.fix_type as f64,
            0.0,
            8.0,
        )?;
        c.range(&format!("{prefix}.hdop"), self.hdop, 0.0, 655.0)?;
        c.range(&format!("{prefix}.vdop"), self.vdop, 0.0, 655.0)?;
        for (k, v) in [
            ("h_acc_m", self.h_acc_m),
            ("v_acc_m", self.v_acc_m),
            ("vel_acc_mps", self.vel_acc_mps),
            ("position_noise_m", self.position_noise_m),
            ("altitude_noise_m", self.altitude_noise_m),
        ] {
            c.range(&format!("{prefix}.{k}"), v, 0.0, 1000.0)?;
        }
        Ok(())
    }
}

/// What the receiver reports inside an outage window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OutageProfile {
    /// Fix type (0 no GPS, 1 no fix, 2 2D, 3 3D, ...).
    pub fix_type: u8,
    pub satellites: u8,
    pub hdop: f64,
    pub vdop: f64,
    /// Horizontal accuracy at the window start, metres.
    pub h_acc_m: f64,
    /// Growth of the horizontal accuracy, metres per second in the window.
    pub h_acc_growth_mps: f64,
    /// Vertical accuracy at the window start, metres.
    pub v_acc_m: f64,
    pub v_acc_growth_mps: f64,
    /// Speed accuracy, m/s.
    pub vel_acc_mps: f64,
    /// EKF_STATUS_REPORT carries the GPS-glitching flag.
    pub ekf_gps_glitch: bool,
    /// No GPS_RAW_INT / GPS2_RAW at all in the window.
    pub silent: bool,
    /// Horizontal drift of the autopilot's dead-reckoned estimate, m/s.
    pub ekf_drift_mps: f64,
}

impl Default for OutageProfile {
    /// A receiver that lost its fix (jamming, a canopy): fix 1, 4 satellites, HDOP 99.99,
    /// accuracy estimates from 20 m growing, GPS glitch flagged.
    fn default() -> Self {
        OutageProfile {
            fix_type: 1,
            satellites: 4,
            hdop: 99.99,
            vdop: 99.99,
            h_acc_m: 20.0,
            h_acc_growth_mps: 2.0,
            v_acc_m: 30.0,
            v_acc_growth_mps: 3.0,
            vel_acc_mps: 5.0,
            ekf_gps_glitch: true,
            silent: false,
            ekf_drift_mps: 0.3,
        }
    }
}

impl OutageProfile {
    pub(crate) fn validate(&self, c: &Check, prefix: &str) -> Result<()> {
        c.range(
            &format!("{prefix}.fix_type"),
            self.fix_type as f64,
            0.0,
            8.0,
        )?;
        c.range(&format!("{prefix}.hdop"), self.hdop, 0.0, 655.0)?;
        c.range(&format!("{prefix}.vdop"), self.vdop, 0.0, 655.0)?;
        for (k, v) in [
            ("h_acc_m", self.h_acc_m),
            ("h_acc_growth_mps", self.h_acc_growth_mps),
            ("v_acc_m", self.v_acc_m),
            ("v_acc_growth_mps", self.v_acc_growth_mps),
            ("vel_acc_mps", self.vel_acc_mps),
            ("ekf_drift_mps", self.ekf_drift_mps),
        ] {
            c.range(&format!("{prefix}.{k}"), v, 0.0, 10_000.0)?;
        }
        Ok(())
    }

    /// Reported (h_acc, v_acc) in metres `since_s` seconds into the window.
    pub fn accuracy_m(&self, since_s: f64) -> (f64, f64) {
        let s = since_s.max(0.0);
        (
            self.h_acc_m + self.h_acc_growth_mps * s,
            self.v_acc_m + self.v_acc_growth_mps * s,
        )
    }

    /// The receiver holds its last position (no fix to report a new one).
    pub fn holds_position(&self) -> bool {
        self.fix_type < 2
    }
}

/// `[[gnss_outage]]`: a window of degraded GNSS and what the receiver reports in it.
///
/// The window is either absolute (`start_s`, `end_s`) or relative to a named segment
/// (`segment`, then `start_offset_s` after its start and `end_offset_s` after its end —
/// negative ends it earlier).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutageSection {
    #[serde(default)]
    pub start_s: Option<f64>,
    #[serde(default)]
    pub end_s: Option<f64>,
    #[serde(default)]
    pub segment: Option<String>,
    #[serde(default)]
    pub start_offset_s: f64,
    #[serde(default)]
    pub end_offset_s: f64,
    /// GPS_RAW_INT fix type in the window (0 no GPS, 1 no fix, 2 2D, 3 3D...).
    #[serde(default = "d_fix")]
    pub fix_type: u8,
    /// Satellites reported.
    #[serde(default = "d_sats")]
    pub satellites: u8,
    /// HDOP reported (GPS_RAW_INT.eph = HDOP × 100).
    #[serde(default = "d_hdop")]
    pub hdop: f64,
    /// VDOP reported (epv = VDOP × 100).
    #[serde(default = "d_vdop")]
    pub vdop: f64,
    /// Horizontal accuracy at the window start, metres, growing by `h_acc_growth_mps`.
    #[serde(default = "d_hacc")]
    pub h_acc_m: f64,
    #[serde(default = "d_hacc_growth")]
    pub h_acc_growth_mps: f64,
    /// Vertical accuracy at the window start, metres, growing by `v_acc_growth_mps`.
    #[serde(default = "d_vacc")]
    pub v_acc_m: f64,
    #[serde(default = "d_vacc_growth")]
    pub v_acc_growth_mps: f64,
    /// Speed accuracy, m/s.
    #[serde(default = "d_velacc")]
    pub vel_acc_mps: f64,
    /// EKF_STATUS_REPORT carries the GPS-glitching flag (32768) in the window.
    #[serde(default = "yes")]
    pub ekf_gps_glitch: bool,
    /// The receiver stops reporting altogether (no GPS_RAW_INT in the window).
    #[serde(default)]
    pub silent: bool,
    /// Drift of the autopilot's own estimate (GLOBAL_POSITION_INT) while it dead-reckons,
    /// m/s (horizontal, in a seeded random direction).
    #[serde(default = "d_drift")]
    pub ekf_drift_mps: f64,
}

fn d_fix() -> u8 {
    OutageProfile::default().fix_type
}
fn d_sats() -> u8 {
    OutageProfile::default().satellites
}
fn d_hdop() -> f64 {
    OutageProfile::default().hdop
}
fn d_vdop() -> f64 {
    OutageProfile::default().vdop
}
fn d_hacc() -> f64 {
    OutageProfile::default().h_acc_m
}
fn d_hacc_growth() -> f64 {
    OutageProfile::default().h_acc_growth_mps
}
fn d_vacc() -> f64 {
    OutageProfile::default().v_acc_m
}
fn d_vacc_growth() -> f64 {
    OutageProfile::default().v_acc_growth_mps
}
fn d_velacc() -> f64 {
    OutageProfile::default().vel_acc_mps
}
fn d_drift() -> f64 {
    OutageProfile::default().ekf_drift_mps
}

impl OutageSection {
    /// The receiver behaviour inside the window.
    pub fn profile(&self) -> OutageProfile {
        OutageProfile {
            fix_type: self.fix_type,
            satellites: self.satellites,
            hdop: self.hdop,
            vdop: self.vdop,
            h_acc_m: self.h_acc_m,
            h_acc_growth_mps: self.h_acc_growth_mps,
            v_acc_m: self.v_acc_m,
            v_acc_growth_mps: self.v_acc_growth_mps,
            vel_acc_mps: self.vel_acc_mps,
            ekf_gps_glitch: self.ekf_gps_glitch,
            silent: self.silent,
            ekf_drift_mps: self.ekf_drift_mps,
        }
    }
}

fn yes() -> bool {
    true
}

/// A GNSS outage window, seconds from the flight (or log) start: `[start_s, end_s)`.
#[derive(Debug, Clone, PartialEq)]
pub struct GnssOutage {
    pub start_s: f64,
    pub end_s: f64,
    pub profile: OutageProfile,
}

impl GnssOutage {
    /// Parse the CLI form `A:B` (seconds from the start, A < B) with the default profile.
    pub fn parse_window(s: &str) -> std::result::Result<GnssOutage, String> {
        let (a, b) = s
            .split_once(':')
            .ok_or_else(|| format!("GNSS outage `{s}`: expected START:END in seconds"))?;
        let num = |x: &str, what: &str| {
            x.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite() && *v >= 0.0)
                .ok_or_else(|| {
                    format!("GNSS outage `{s}`: {what} `{x}` is not a non-negative number")
                })
        };
        let (start_s, end_s) = (num(a, "start")?, num(b, "end")?);
        if end_s <= start_s {
            return Err(format!(
                "GNSS outage `{s}`: the end must come after the start"
            ));
        }
        Ok(GnssOutage {
            start_s,
            end_s,
            profile: OutageProfile::default(),
        })
    }

    /// Is `t_s` inside the window?
    pub fn contains(&self, t_s: f64) -> bool {
        t_s >= self.start_s && t_s < self.end_s
    }
}

/// The first window containing `t_s`, with the seconds since its start.
pub fn outage_at(outages: &[GnssOutage], t_s: f64) -> Option<(&GnssOutage, f64)> {
    outages
        .iter()
        .find(|o| o.contains(t_s))
        .map(|o| (o, t_s - o.start_s))
}

/// The last good fix a receiver keeps reporting once it has lost its fix.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HeldFix {
    pub lat: i32,
    pub lon: i32,
    pub alt: i32,
    pub alt_ellipsoid: i32,
    pub time_usec: u64,
}

pub(crate) fn fix_type(n: u8) -> GpsFixType {
    use GpsFixType::*;
    match n {
        0 => GPS_FIX_TYPE_NO_GPS,
        1 => GPS_FIX_TYPE_NO_FIX,
        2 => GPS_FIX_TYPE_2D_FIX,
        3 => GPS_FIX_TYPE_3D_FIX,
        4 => GPS_FIX_TYPE_DGPS,
        5 => GPS_FIX_TYPE_RTK_FLOAT,
        6 => GPS_FIX_TYPE_RTK_FIXED,
        7 => GPS_FIX_TYPE_STATIC,
        _ => GPS_FIX_TYPE_PPP,
    }
}

fn dop(d: f64) -> u16 {
    (d * 100.0).round().clamp(0.0, 65_535.0) as u16
}

fn mm(m: f64) -> u32 {
    (m * 1000.0).round().clamp(0.0, u32::MAX as f64) as u32
}

/// Rewrite a GPS_RAW_INT for `since_s` seconds into an outage with `p`. With no fix
/// (`fix_type < 2`) position and time freeze at `held` (if known) and speed is unknown.
pub fn degrade_gps_raw(
    g: &mut apm::GPS_RAW_INT_DATA,
    p: &OutageProfile,
    since_s: f64,
    held: Option<&HeldFix>,
) {
    let (h, v) = p.accuracy_m(since_s);
    g.fix_type = fix_type(p.fix_type);
    g.satellites_visible = p.satellites;
    g.eph = dop(p.hdop);
    g.epv = dop(p.vdop);
    g.h_acc = mm(h);
    g.v_acc = mm(v);
    g.vel_acc = mm(p.vel_acc_mps);
    if p.holds_position() {
        if let Some(f) = held {
            g.lat = f.lat;
            g.lon = f.lon;
            g.alt = f.alt;
            g.alt_ellipsoid = f.alt_ellipsoid;
            g.time_usec = f.time_usec;
        }
        g.vel = u16::MAX;
        g.cog = u16::MAX;
    }
}

/// Rewrite a GPS2_RAW like [`degrade_gps_raw`] (a second receiver loses its fix too: jamming
/// and canopies do not pick one antenna).
pub fn degrade_gps2_raw(
    g: &mut apm::GPS2_RAW_DATA,
    p: &OutageProfile,
    since_s: f64,
    held: Option<&HeldFix>,
) {
    let (h, v) = p.accuracy_m(since_s);
    g.fix_type = fix_type(p.fix_type);
    g.satellites_visible = p.satellites;
    g.eph = dop(p.hdop);
    g.epv = dop(p.vdop);
    g.h_acc = mm(h);
    g.v_acc = mm(v);
    g.vel_acc = mm(p.vel_acc_mps);
    if p.holds_position() {
        if let Some(f) = held {
            g.lat = f.lat;
            g.lon = f.lon;
            g.alt = f.alt;
            g.alt_ellipsoid = f.alt_ellipsoid;
            g.time_usec = f.time_usec;
        }
        g.vel = u16::MAX;
        g.cog = u16::MAX;
    }
}

/// Rewrite an EKF_STATUS_REPORT for an outage: absolute horizontal position lost (the EKF
/// dead-reckons), position variance growing past 1 (the innovation test ratio), and the
/// GPS-glitching flag when the profile asks for it.
pub fn degrade_ekf_status(e: &mut apm::EKF_STATUS_REPORT_DATA, p: &OutageProfile, since_s: f64) {
    e.flags.remove(
        EkfStatusFlags::EKF_POS_HORIZ_ABS
            | EkfStatusFlags::EKF_PRED_POS_HORIZ_ABS
            | EkfStatusFlags::EKF_VELOCITY_HORIZ,
    );
    if p.ekf_gps_glitch {
        e.flags.insert(EkfStatusFlags::EKF_GPS_GLITCHING);
    }
    let grow = (0.3 + 0.2 * since_s.max(0.0)) as f32;
    e.pos_horiz_variance = e.pos_horiz_variance.max(grow);
    e.velocity_variance = e.velocity_variance.max(0.5 * grow);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_parse_and_contain() {
        let o = GnssOutage::parse_window("12.5:30").unwrap();
        assert_eq!((o.start_s, o.end_s), (12.5, 30.0));
        assert!(o.contains(12.5) && o.contains(29.99) && !o.contains(30.0) && !o.contains(12.0));
        for bad in ["12", "a:3", "5:5", "6:2", "-1:3", "1:inf"] {
            let e = GnssOutage::parse_window(bad).unwrap_err();
            assert!(e.contains(&format!("`{bad}`")), "{e}");
        }
        let list = [
            GnssOutage::parse_window("1:2").unwrap(),
            GnssOutage::parse_window("5:9").unwrap(),
        ];
        let (w, since) = outage_at(&list, 6.0).unwrap();
        assert_eq!(w.start_s, 5.0);
        assert!((since - 1.0).abs() < 1e-12);
        assert!(outage_at(&list, 3.0).is_none());
    }

    #[test]
    fn no_fix_freezes_position_and_grows_accuracy() {
        let mut g = apm::GPS_RAW_INT_DATA {
            lat: 10,
            lon: 20,
            alt: 30,
            fix_type: GpsFixType::GPS_FIX_TYPE_RTK_FIXED,
            satellites_visible: 25,
            eph: 70,
            h_acc: 14,
            time_usec: 999,
            vel: 500,
            ..Default::default()
        };
        let held = HeldFix {
            lat: 1,
            lon: 2,
            alt: 3,
            alt_ellipsoid: 4,
            time_usec: 5,
        };
        let p = OutageProfile::default();
        degrade_gps_raw(&mut g, &p, 2.0, Some(&held));
        assert_eq!(g.fix_type, GpsFixType::GPS_FIX_TYPE_NO_FIX);
        assert_eq!((g.lat, g.lon, g.alt, g.time_usec), (1, 2, 3, 5));
        assert_eq!(g.satellites_visible, 4);
        assert_eq!(g.eph, 9999);
        assert_eq!(g.h_acc, 24_000);
        assert_eq!(g.v_acc, 36_000);
        assert_eq!(g.vel, u16::MAX);

        // A degraded 3D fix keeps reporting positions.
        let mut g2 = apm::GPS_RAW_INT_DATA {
            lat: 10,
            ..Default::default()
        };
        let p3 = OutageProfile {
            fix_type: 3,
            ..OutageProfile::default()
        };
        degrade_gps_raw(&mut g2, &p3, 0.0, Some(&held));
        assert_eq!(g2.lat, 10);
        assert_eq!(g2.fix_type, GpsFixType::GPS_FIX_TYPE_3D_FIX);
    }

    #[test]
    fn ekf_status_loses_absolute_position_and_flags_the_glitch() {
        let mut e = apm::EKF_STATUS_REPORT_DATA {
            flags: healthy_ekf_flags(),
            pos_horiz_variance: 0.02,
            ..Default::default()
        };
        degrade_ekf_status(&mut e, &OutageProfile::default(), 5.0);
        assert!(e.flags.contains(EkfStatusFlags::EKF_GPS_GLITCHING));
        assert!(!e.flags.contains(EkfStatusFlags::EKF_POS_HORIZ_ABS));
        assert!(e.flags.contains(EkfStatusFlags::EKF_ATTITUDE));
        assert!(e.pos_horiz_variance > 1.0);
        assert_eq!(e.flags.bits() & 32768, 32768);
        let mut quiet = apm::EKF_STATUS_REPORT_DATA {
            flags: healthy_ekf_flags(),
            ..Default::default()
        };
        let p = OutageProfile {
            ekf_gps_glitch: false,
            ..OutageProfile::default()
        };
        degrade_ekf_status(&mut quiet, &p, 0.0);
        assert!(!quiet.flags.contains(EkfStatusFlags::EKF_GPS_GLITCHING));
    }
}
