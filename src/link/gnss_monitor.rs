//! GNSS quality, judged from what ArduPilot's EKF3 uses (DESIGN.md §5), with hysteresis.
//!
//! A report (GPS_RAW_INT or GPS2_RAW) fails when fix_type < `min_fix_type`, h_acc >
//! `max_h_acc_m`, v_acc > `max_v_acc_m`, vel_acc > `max_vel_acc_mps`, HDOP (eph/100) >
//! `max_hdop` or satellites < `min_satellites`. Fields a receiver does not report (accuracy 0,
//! eph 65535, satellites 255) are not checked, as EKF3 skips checks it has no data for.
//!
//! **Silence.** "Never heard" is not "degraded": a receiver counts as silent only once it has
//! been heard, and only for time the link itself was alive — link time accrues between
//! consecutive messages from the autopilot no further apart than [`LINK_GAP_US`] (HEARTBEAT is
//! 1 Hz), so a whole-link outage adds nothing, and silence is not judged at all while nothing
//! arrives. A receiver silent for `silence_s` of live link fails; like every fault it must
//! persist `degrade_after_s` (a report arriving in the burst after an outage clears it).
//!
//! **EKF glitch flag.** EKF_STATUS_REPORT's GPS-glitch flag (32768) fails GNSS while the latest
//! report (no older than 2 × `silence_s`) carries it — but only while GNSS is judged good, i.e.
//! while GPS is the EKF's active source. EKF3 raises it only then
//! (`status.flags.gps_glitching` requires the position source to be GPS,
//! AP_NavEKF3_Control.cpp), and it freezes at its last value when the fix is lost (it is
//! computed in `readGpsData` after the 3D-fix check, AP_NavEKF3_Measurements.cpp): so it can
//! neither tell that GNSS recovered nor that it did not, and recovery is judged on the
//! receivers' reports alone.
//!
//! **Combining receivers** (`receivers = "any"`): GNSS is good while any receiver that has been
//! heard passes; GPS2_RAW only counts once it has been heard. EKF3 uses the primary receiver,
//! which with ArduPilot's default `GPS_AUTO_SWITCH = 1` (UseBest, AP_GPS.cpp) is the best one.
//! With `"primary"` only GPS_RAW_INT (GPS instance 0) counts, for `GPS_AUTO_SWITCH = 0`.
//!
//! **Hysteresis.** `Good → Degraded` once failing has persisted `degrade_after_s`;
//! `Degraded → Good` after `recover_after_s` of continuous passing (EKF3's innovation checks
//! pass again after 10 s without failing, AP_NavEKF3_VehicleStatus.cpp). A degradation within
//! [`FLAP_WINDOW_US`] of the last recovery doubles the next recovery wait (up to 8×): when the
//! EKF's own checks fail on GPS whose reports look fine, only switching back can tell, and
//! each switch resets the EKF's position. The state starts `Unknown`: the first passing report
//! makes it `Good` at once; failing ones make it `Degraded` after `degrade_after_s`.

use std::fmt;

use super::apm;
use super::settings::{GnssSettings, ReceiverRule};

/// GNSS quality.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GnssState {
    /// Nothing heard yet.
    Unknown,
    /// Trustworthy: the autopilot navigates on GNSS.
    Good,
    /// Not trustworthy: vision estimates are wanted.
    Degraded,
}

/// Which receiver a fault concerns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Receiver {
    /// GPS_RAW_INT.
    Gps1,
    /// GPS2_RAW.
    Gps2,
}

/// One reason GNSS fails.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GnssFault {
    /// No report for `silent_s` seconds.
    Silent {
        rx: Receiver,
        silent_s: f64,
    },
    FixType {
        rx: Receiver,
        fix_type: u8,
    },
    HorizontalAccuracy {
        rx: Receiver,
        m: f64,
    },
    VerticalAccuracy {
        rx: Receiver,
        m: f64,
    },
    SpeedAccuracy {
        rx: Receiver,
        mps: f64,
    },
    Hdop {
        rx: Receiver,
        hdop: f64,
    },
    Satellites {
        rx: Receiver,
        n: u8,
    },
    /// EKF_STATUS_REPORT flag 32768.
    EkfGpsGlitch,
}

impl fmt::Display for GnssFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let name = |rx: &Receiver| match rx {
            Receiver::Gps1 => "GPS1",
            Receiver::Gps2 => "GPS2",
        };
        match self {
            GnssFault::Silent { rx, silent_s } => {
                write!(f, "{} silent for {silent_s:.1} s", name(rx))
            }
            GnssFault::FixType { rx, fix_type } => write!(f, "{} fix type {fix_type}", name(rx)),
            GnssFault::HorizontalAccuracy { rx, m } => write!(f, "{} h_acc {m:.2} m", name(rx)),
            GnssFault::VerticalAccuracy { rx, m } => write!(f, "{} v_acc {m:.2} m", name(rx)),
            GnssFault::SpeedAccuracy { rx, mps } => write!(f, "{} vel_acc {mps:.2} m/s", name(rx)),
            GnssFault::Hdop { rx, hdop } => write!(f, "{} HDOP {hdop:.2}", name(rx)),
            GnssFault::Satellites { rx, n } => write!(f, "{} {n} satellites", name(rx)),
            GnssFault::EkfGpsGlitch => write!(f, "EKF reports a GPS glitch"),
        }
    }
}

/// A change of [`GnssState`].
#[derive(Debug, Clone, PartialEq)]
pub struct GnssTransition {
    /// When it was declared, monotonic µs.
    pub t_us: u64,
    pub from: GnssState,
    pub to: GnssState,
    /// The faults behind a degradation (empty for a recovery).
    pub reasons: Vec<GnssFault>,
}

impl fmt::Display for GnssTransition {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "GNSS {:?} -> {:?}", self.from, self.to)?;
        for (i, r) in self.reasons.iter().enumerate() {
            write!(f, "{}{r}", if i == 0 { ": " } else { ", " })?;
        }
        Ok(())
    }
}

/// The fields of GPS_RAW_INT / GPS2_RAW the checks use.
#[derive(Debug, Clone, Copy)]
struct Report {
    fix_type: u8,
    h_acc_mm: u32,
    v_acc_mm: u32,
    vel_acc_mmps: u32,
    eph: u16,
    satellites: u8,
}

#[derive(Debug, Clone, Default)]
struct ReceiverTrack {
    last_us: Option<u64>,
    /// Link-alive time since the last report, µs.
    silent_us: u64,
    faults: Vec<GnssFault>,
}

/// Consecutive messages from the autopilot further apart than this are an outage of the
/// link, not silence of a stream, µs.
pub const LINK_GAP_US: u64 = 1_500_000;
/// A degradation this soon after a recovery is a flap (see the module notes), µs.
pub const FLAP_WINDOW_US: u64 = 60_000_000;
/// Most doublings of the recovery wait.
const MAX_FLAPS: u32 = 3;

/// The GNSS judge. Feed it reports; call [`poll`](Self::poll) regularly (≥ 10 Hz) so that
/// silence and persistence are noticed between reports.
#[derive(Debug, Clone)]
pub struct GnssMonitor {
    cfg: GnssSettings,
    gps1: ReceiverTrack,
    gps2: ReceiverTrack,
    ekf_glitch: Option<(u64, bool)>,
    last_link_us: Option<u64>,
    state: GnssState,
    flaps: u32,
    recovered_at: Option<u64>,
    failing_since: Option<u64>,
    passing_since: Option<u64>,
}

fn us(s: f64) -> u64 {
    (s * 1e6).round() as u64
}

impl GnssMonitor {
    /// A monitor in state `Unknown`.
    pub fn new(cfg: GnssSettings) -> GnssMonitor {
        GnssMonitor {
            cfg,
            gps1: ReceiverTrack::default(),
            gps2: ReceiverTrack::default(),
            ekf_glitch: None,
            last_link_us: None,
            state: GnssState::Unknown,
            flaps: 0,
            recovered_at: None,
            failing_since: None,
            passing_since: None,
        }
    }

    /// The current state.
    pub fn state(&self) -> GnssState {
        self.state
    }

    /// A message from the autopilot arrived at `t_us` (any message: it proves the link is
    /// alive). Reports passed to `on_gps_raw` / `on_gps2_raw` count by themselves.
    pub fn note_link(&mut self, t_us: u64) {
        if let Some(last) = self.last_link_us {
            let dt = t_us.saturating_sub(last);
            if dt <= LINK_GAP_US {
                for track in [&mut self.gps1, &mut self.gps2] {
                    if track.last_us.is_some() {
                        track.silent_us += dt;
                    }
                }
            }
        }
        self.last_link_us = Some(self.last_link_us.unwrap_or(0).max(t_us));
    }

    /// The current recovery wait (`recover_after_s`, doubled per recent flap), seconds.
    pub fn recovery_wait_s(&self) -> f64 {
        self.cfg.recover_after_s * (1u32 << self.flaps) as f64
    }

    /// Take in a GPS_RAW_INT received at `t_us`.
    pub fn on_gps_raw(&mut self, t_us: u64, g: &apm::GPS_RAW_INT_DATA) -> Option<GnssTransition> {
        let r = Report {
            fix_type: g.fix_type as u8,
            h_acc_mm: g.h_acc,
            v_acc_mm: g.v_acc,
            vel_acc_mmps: g.vel_acc,
            eph: g.eph,
            satellites: g.satellites_visible,
        };
        self.note_link(t_us);
        self.gps1 = ReceiverTrack {
            last_us: Some(t_us),
            silent_us: 0,
            faults: self.judge(Receiver::Gps1, &r),
        };
        self.evaluate(t_us)
    }

    /// Take in a GPS2_RAW received at `t_us`.
    pub fn on_gps2_raw(&mut self, t_us: u64, g: &apm::GPS2_RAW_DATA) -> Option<GnssTransition> {
        let r = Report {
            fix_type: g.fix_type as u8,
            h_acc_mm: g.h_acc,
            v_acc_mm: g.v_acc,
            vel_acc_mmps: g.vel_acc,
            eph: g.eph,
            satellites: g.satellites_visible,
        };
        self.note_link(t_us);
        self.gps2 = ReceiverTrack {
            last_us: Some(t_us),
            silent_us: 0,
            faults: self.judge(Receiver::Gps2, &r),
        };
        self.evaluate(t_us)
    }

    /// Take in an EKF_STATUS_REPORT received at `t_us`.
    pub fn on_ekf_status(
        &mut self,
        t_us: u64,
        e: &apm::EKF_STATUS_REPORT_DATA,
    ) -> Option<GnssTransition> {
        self.note_link(t_us);
        let glitch = e.flags.contains(apm::EkfStatusFlags::EKF_GPS_GLITCHING);
        self.ekf_glitch = Some((t_us, glitch));
        self.evaluate(t_us)
    }

    /// Re-evaluate at `t_us` (silence, persistence, recovery time).
    pub fn poll(&mut self, t_us: u64) -> Option<GnssTransition> {
        self.evaluate(t_us)
    }

    /// The faults that hold at `t_us` (empty = passing).
    pub fn faults(&self, t_us: u64) -> Vec<GnssFault> {
        self.assess(t_us).1
    }

    fn judge(&self, rx: Receiver, r: &Report) -> Vec<GnssFault> {
        let c = &self.cfg;
        let mut f = Vec::new();
        if r.fix_type < c.min_fix_type {
            f.push(GnssFault::FixType {
                rx,
                fix_type: r.fix_type,
            });
        }
        let m = |mm: u32| mm as f64 / 1000.0;
        if r.h_acc_mm > 0 && m(r.h_acc_mm) > c.max_h_acc_m {
            f.push(GnssFault::HorizontalAccuracy {
                rx,
                m: m(r.h_acc_mm),
            });
        }
        if r.v_acc_mm > 0 && m(r.v_acc_mm) > c.max_v_acc_m {
            f.push(GnssFault::VerticalAccuracy {
                rx,
                m: m(r.v_acc_mm),
            });
        }
        if r.vel_acc_mmps > 0 && m(r.vel_acc_mmps) > c.max_vel_acc_mps {
            f.push(GnssFault::SpeedAccuracy {
                rx,
                mps: m(r.vel_acc_mmps),
            });
        }
        if r.eph != u16::MAX && r.eph as f64 / 100.0 > c.max_hdop {
            f.push(GnssFault::Hdop {
                rx,
                hdop: r.eph as f64 / 100.0,
            });
        }
        if r.satellites != u8::MAX && r.satellites < c.min_satellites {
            f.push(GnssFault::Satellites {
                rx,
                n: r.satellites,
            });
        }
        f
    }

    /// (is anything known, faults). Passing = known and no faults. Silence is judged only
    /// while the link is alive at `t`.
    fn assess(&self, t: u64) -> (bool, Vec<GnssFault>) {
        let silence = us(self.cfg.silence_s);
        let link_alive = self
            .last_link_us
            .is_some_and(|l| t.saturating_sub(l) <= LINK_GAP_US);
        let mut faults = Vec::new();
        let mut any_ok = false;
        let mut known = false;
        let mut receivers = vec![(Receiver::Gps1, &self.gps1)];
        if self.cfg.receivers == ReceiverRule::Any && self.gps2.last_us.is_some() {
            receivers.push((Receiver::Gps2, &self.gps2));
        }
        for (rx, track) in receivers {
            if track.last_us.is_none() {
                continue;
            }
            if track.silent_us >= silence {
                if link_alive {
                    known = true;
                    faults.push(GnssFault::Silent {
                        rx,
                        silent_s: track.silent_us as f64 * 1e-6,
                    });
                }
            } else {
                known = true;
                any_ok |= track.faults.is_empty();
                faults.extend_from_slice(&track.faults);
            }
        }
        if self.cfg.use_ekf_glitch && self.state != GnssState::Degraded {
            if let Some((at, true)) = self.ekf_glitch {
                if t.saturating_sub(at) < 2 * silence {
                    any_ok = false;
                    faults.push(GnssFault::EkfGpsGlitch);
                }
            }
        }
        if any_ok {
            faults.clear();
        }
        (known, faults)
    }

    fn evaluate(&mut self, t: u64) -> Option<GnssTransition> {
        let (known, faults) = self.assess(t);
        if self.state == GnssState::Good
            && self
                .recovered_at
                .is_some_and(|r| t.saturating_sub(r) >= FLAP_WINDOW_US)
        {
            self.flaps = 0;
        }
        if !known {
            // Nothing to judge (nothing heard, or only silence while the link is down): no
            // failure or recovery persists across it.
            self.failing_since = None;
            self.passing_since = None;
            return None;
        }
        let passing = faults.is_empty();
        let from = self.state;
        let to = match from {
            GnssState::Unknown | GnssState::Good if passing => {
                self.failing_since = None;
                GnssState::Good
            }
            GnssState::Unknown | GnssState::Good => {
                let since = *self.failing_since.get_or_insert(t);
                if t.saturating_sub(since) >= us(self.cfg.degrade_after_s) {
                    GnssState::Degraded
                } else {
                    from
                }
            }
            GnssState::Degraded if passing => {
                let since = *self.passing_since.get_or_insert(t);
                if t.saturating_sub(since) >= us(self.recovery_wait_s()) {
                    GnssState::Good
                } else {
                    from
                }
            }
            GnssState::Degraded => {
                self.passing_since = None;
                from
            }
        };
        if to == from {
            return None;
        }
        if to == GnssState::Degraded
            && from == GnssState::Good
            && self
                .recovered_at
                .is_some_and(|r| t.saturating_sub(r) < FLAP_WINDOW_US)
        {
            self.flaps = (self.flaps + 1).min(MAX_FLAPS);
        }
        if from == GnssState::Degraded && to == GnssState::Good {
            self.recovered_at = Some(t);
        }
        self.state = to;
        self.failing_since = None;
        self.passing_since = None;
        Some(GnssTransition {
            t_us: t,
            from,
            to,
            reasons: if to == GnssState::Degraded {
                faults
            } else {
                Vec::new()
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use apm::GpsFixType::*;

    const MS: u64 = 1_000;
    const S: u64 = 1_000_000;

    fn good() -> apm::GPS_RAW_INT_DATA {
        apm::GPS_RAW_INT_DATA {
            fix_type: GPS_FIX_TYPE_RTK_FIXED,
            eph: 80,
            satellites_visible: 18,
            h_acc: 20,
            v_acc: 40,
            vel_acc: 30,
            ..Default::default()
        }
    }

    fn mon() -> GnssMonitor {
        GnssMonitor::new(GnssSettings::default())
    }

    /// Feed GPS_RAW_INT at 5 Hz from `from` to `to` (exclusive), polling at 20 Hz; returns
    /// the transitions.
    fn run(
        m: &mut GnssMonitor,
        from: u64,
        to: u64,
        g: &apm::GPS_RAW_INT_DATA,
    ) -> Vec<GnssTransition> {
        let mut out = Vec::new();
        let mut t = from;
        while t < to {
            if (t - from) % (200 * MS) == 0 {
                out.extend(m.on_gps_raw(t, g));
            }
            out.extend(m.poll(t));
            t += 50 * MS;
        }
        out
    }

    #[test]
    fn each_ekf3_check_fails_a_report() {
        let m = mon();
        let cases: Vec<(apm::GPS_RAW_INT_DATA, GnssFault)> = vec![
            (
                apm::GPS_RAW_INT_DATA {
                    fix_type: GPS_FIX_TYPE_2D_FIX,
                    ..good()
                },
                GnssFault::FixType {
                    rx: Receiver::Gps1,
                    fix_type: 2,
                },
            ),
            (
                apm::GPS_RAW_INT_DATA {
                    h_acc: 5_100,
                    ..good()
                },
                GnssFault::HorizontalAccuracy {
                    rx: Receiver::Gps1,
                    m: 5.1,
                },
            ),
            (
                apm::GPS_RAW_INT_DATA {
                    v_acc: 7_600,
                    ..good()
                },
                GnssFault::VerticalAccuracy {
                    rx: Receiver::Gps1,
                    m: 7.6,
                },
            ),
            (
                apm::GPS_RAW_INT_DATA {
                    vel_acc: 1_500,
                    ..good()
                },
                GnssFault::SpeedAccuracy {
                    rx: Receiver::Gps1,
                    mps: 1.5,
                },
            ),
            (
                apm::GPS_RAW_INT_DATA { eph: 260, ..good() },
                GnssFault::Hdop {
                    rx: Receiver::Gps1,
                    hdop: 2.6,
                },
            ),
            (
                apm::GPS_RAW_INT_DATA {
                    satellites_visible: 5,
                    ..good()
                },
                GnssFault::Satellites {
                    rx: Receiver::Gps1,
                    n: 5,
                },
            ),
        ];
        for (g, want) in cases {
            let r = Report {
                fix_type: g.fix_type as u8,
                h_acc_mm: g.h_acc,
                v_acc_mm: g.v_acc,
                vel_acc_mmps: g.vel_acc,
                eph: g.eph,
                satellites: g.satellites_visible,
            };
            assert_eq!(m.judge(Receiver::Gps1, &r), vec![want]);
        }
        // Unreported fields are not checked; limits are inclusive.
        let unknown = apm::GPS_RAW_INT_DATA {
            h_acc: 0,
            v_acc: 0,
            vel_acc: 0,
            eph: u16::MAX,
            satellites_visible: 255,
            ..good()
        };
        let edge = apm::GPS_RAW_INT_DATA {
            h_acc: 5_000,
            eph: 250,
            satellites_visible: 6,
            fix_type: GPS_FIX_TYPE_3D_FIX,
            ..good()
        };
        let mut m = mon();
        assert_eq!(m.on_gps_raw(0, &unknown).unwrap().to, GnssState::Good);
        assert!(m.on_gps_raw(1, &edge).is_none());
        assert!(m.faults(2).is_empty());
    }

    #[test]
    fn degradation_within_one_second_of_the_first_bad_report() {
        let mut m = mon();
        let tr = run(&mut m, 0, 5 * S, &good());
        assert_eq!(tr.len(), 1);
        assert_eq!(
            (tr[0].from, tr[0].to, tr[0].t_us),
            (GnssState::Unknown, GnssState::Good, 0)
        );
        let bad = apm::GPS_RAW_INT_DATA {
            fix_type: GPS_FIX_TYPE_NO_FIX,
            ..good()
        };
        let tr = run(&mut m, 5 * S, 7 * S, &bad);
        assert_eq!(tr.len(), 1);
        assert_eq!(tr[0].to, GnssState::Degraded);
        assert_eq!(tr[0].t_us - 5 * S, 300 * MS, "degrade_after_s = 0.3");
        assert!(tr[0].t_us - 5 * S < S);
        assert_eq!(
            tr[0].reasons,
            vec![GnssFault::FixType {
                rx: Receiver::Gps1,
                fix_type: 1
            }]
        );
        assert!(tr[0].to_string().contains("GPS1 fix type 1"), "{}", tr[0]);
    }

    #[test]
    fn a_single_bad_report_does_not_degrade() {
        let mut m = mon();
        m.on_gps_raw(0, &good());
        let bad = apm::GPS_RAW_INT_DATA {
            satellites_visible: 3,
            ..good()
        };
        assert!(m.on_gps_raw(200 * MS, &bad).is_none());
        assert!(m.poll(250 * MS).is_none());
        assert!(m.on_gps_raw(400 * MS, &good()).is_none());
        assert!(run(&mut m, 400 * MS, 3 * S, &good()).is_empty());
        assert_eq!(m.state(), GnssState::Good);
    }

    #[test]
    fn recovery_needs_ten_seconds_of_continuous_good_reports() {
        let mut m = mon();
        m.on_gps_raw(0, &good());
        let bad = apm::GPS_RAW_INT_DATA {
            h_acc: 9_000,
            ..good()
        };
        run(&mut m, 0, S, &bad);
        assert_eq!(m.state(), GnssState::Degraded);
        // 8 s good, one bad report, then good again: recovery restarts from there.
        assert!(run(&mut m, S, 9 * S, &good()).is_empty());
        m.on_gps_raw(9 * S, &bad);
        let tr = run(&mut m, 9 * S + 200 * MS, 30 * S, &good());
        assert_eq!(tr.len(), 1);
        assert_eq!(tr[0].to, GnssState::Good);
        assert_eq!(tr[0].t_us, 19 * S + 200 * MS);
        assert!(tr[0].reasons.is_empty());
    }

    /// Other messages from the autopilot (ATTITUDE at 20 Hz) from `from` to `to`, polling.
    fn link_only(m: &mut GnssMonitor, from: u64, to: u64) -> Vec<GnssTransition> {
        let mut out = Vec::new();
        let mut t = from;
        while t < to {
            m.note_link(t);
            out.extend(m.poll(t));
            t += 50 * MS;
        }
        out
    }

    #[test]
    fn silence_on_a_live_link_degrades_after_one_second_and_the_persistence() {
        let mut m = mon();
        m.on_gps_raw(0, &good());
        assert!(link_only(&mut m, 50 * MS, 1_250 * MS).is_empty());
        let tr = link_only(&mut m, 1_250 * MS, 2 * S);
        assert_eq!(tr.len(), 1);
        assert_eq!(tr[0].t_us, 1_300 * MS, "1 s silence + degrade_after_s");
        let tr = &tr[0];
        assert_eq!(tr.to, GnssState::Degraded);
        assert!(matches!(
            tr.reasons[0],
            GnssFault::Silent {
                rx: Receiver::Gps1,
                ..
            }
        ));
    }

    #[test]
    fn never_heard_is_not_degraded() {
        let mut m = mon();
        // The autopilot talks (heartbeats, attitude) but no GPS report ever came.
        assert!(link_only(&mut m, 0, 30 * S).is_empty());
        assert_eq!(m.state(), GnssState::Unknown);
    }

    #[test]
    fn a_whole_link_outage_is_not_silence() {
        let mut m = mon();
        let mut tr = run(&mut m, 0, 2 * S, &good());
        // Nothing at all arrives for 2 s (polls go on), then a burst in which the first
        // message is not the GPS report.
        for i in 0..40 {
            tr.extend(m.poll(2 * S + i * 50 * MS));
        }
        m.note_link(4 * S);
        tr.extend(m.poll(4 * S));
        tr.extend(m.on_gps_raw(4 * S + 10 * MS, &good()));
        tr.extend(run(&mut m, 4 * S + 200 * MS, 8 * S, &good()));
        assert_eq!(tr.len(), 1, "{tr:?}");
        assert_eq!(m.state(), GnssState::Good);
        // Counter-check: the same 2 s with the link alive (other messages arriving) is silence.
        let mut m = mon();
        run(&mut m, 0, 2 * S, &good());
        let tr = link_only(&mut m, 2 * S, 4 * S);
        assert_eq!(tr.len(), 1);
        assert_eq!(tr[0].to, GnssState::Degraded);
    }

    #[test]
    fn the_glitch_flag_neither_holds_nor_drives_recovery_and_flaps_back_off() {
        let glitch = apm::EKF_STATUS_REPORT_DATA {
            flags: apm::EkfStatusFlags::EKF_GPS_GLITCHING,
            ..Default::default()
        };
        let mut m = mon();
        m.on_gps_raw(0, &good());
        m.on_ekf_status(100 * MS, &glitch);
        assert_eq!(m.poll(400 * MS).unwrap().to, GnssState::Degraded);
        // The flag stays frozen on (fix lost and back): the receiver's reports decide.
        let mut t = 400 * MS;
        let recovered = loop {
            t += 50 * MS;
            let mut tr = None;
            if t % (500 * MS) == 0 {
                tr = tr.or(m.on_ekf_status(t, &glitch));
            }
            if t % (200 * MS) == 0 {
                tr = tr.or(m.on_gps_raw(t, &good()));
            }
            tr = tr.or(m.poll(t));
            if let Some(tr) = tr {
                break tr;
            }
            assert!(t < 20 * S, "never recovered");
        };
        assert_eq!(recovered.to, GnssState::Good);
        assert_eq!(recovered.t_us, 10 * S + 450 * MS);
        let tr = [recovered];
        // Back on GPS the flag returns at once: degraded again, and the next recovery waits
        // twice as long.
        let t = tr[0].t_us;
        m.on_ekf_status(t + 50 * MS, &glitch);
        assert_eq!(m.poll(t + 400 * MS).unwrap().to, GnssState::Degraded);
        assert_eq!(m.recovery_wait_s(), 20.0);
    }

    fn gps2(fix: apm::GpsFixType) -> apm::GPS2_RAW_DATA {
        apm::GPS2_RAW_DATA {
            fix_type: fix,
            eph: 90,
            satellites_visible: 15,
            ..Default::default()
        }
    }

    #[test]
    fn any_receiver_good_keeps_gnss_good() {
        let mut m = mon();
        m.on_gps_raw(0, &good());
        m.on_gps2_raw(0, &gps2(GPS_FIX_TYPE_RTK_FLOAT));
        let bad = apm::GPS_RAW_INT_DATA {
            fix_type: GPS_FIX_TYPE_NO_GPS,
            ..good()
        };
        for i in 1..20 {
            let t = i * 200 * MS;
            assert!(m.on_gps_raw(t, &bad).is_none());
            assert!(m.on_gps2_raw(t, &gps2(GPS_FIX_TYPE_RTK_FLOAT)).is_none());
        }
        // GPS2 goes bad too: degraded, with both reasons.
        m.on_gps2_raw(4 * S, &gps2(GPS_FIX_TYPE_NO_FIX));
        m.on_gps_raw(4 * S, &bad);
        let tr = m.poll(4 * S + 300 * MS).unwrap();
        assert_eq!(tr.to, GnssState::Degraded);
        assert_eq!(tr.reasons.len(), 2);
    }

    #[test]
    fn primary_rule_ignores_gps2() {
        let mut m = GnssMonitor::new(GnssSettings {
            receivers: ReceiverRule::Primary,
            ..Default::default()
        });
        m.on_gps_raw(0, &good());
        let bad = apm::GPS_RAW_INT_DATA {
            fix_type: GPS_FIX_TYPE_NO_FIX,
            ..good()
        };
        m.on_gps2_raw(100 * MS, &gps2(GPS_FIX_TYPE_RTK_FIXED));
        m.on_gps_raw(200 * MS, &bad);
        assert_eq!(m.poll(500 * MS).unwrap().to, GnssState::Degraded);
    }

    #[test]
    fn ekf_glitch_flag_degrades_while_fresh() {
        let mut m = mon();
        m.on_gps_raw(0, &good());
        let glitch = apm::EKF_STATUS_REPORT_DATA {
            flags: apm::EkfStatusFlags::EKF_GPS_GLITCHING | apm::EkfStatusFlags::EKF_ATTITUDE,
            ..Default::default()
        };
        m.on_ekf_status(100 * MS, &glitch);
        m.on_gps_raw(200 * MS, &good());
        let tr = m.poll(400 * MS).unwrap();
        assert_eq!(tr.reasons, vec![GnssFault::EkfGpsGlitch]);
        let mut off = GnssMonitor::new(GnssSettings {
            use_ekf_glitch: false,
            ..Default::default()
        });
        off.on_gps_raw(0, &good());
        off.on_ekf_status(100 * MS, &glitch);
        assert!(off.poll(400 * MS).is_none());
    }

    #[test]
    fn slightly_out_of_order_times_are_harmless() {
        let mut m = mon();
        let bad = apm::GPS_RAW_INT_DATA {
            fix_type: GPS_FIX_TYPE_NO_FIX,
            ..good()
        };
        m.on_gps_raw(S, &good());
        m.on_gps_raw(2 * S, &bad);
        assert_eq!(m.poll(2 * S + 400 * MS).unwrap().to, GnssState::Degraded);
        assert!(m.on_gps_raw(2 * S + 350 * MS, &bad).is_none());
        assert!(m.on_gps_raw(2 * S + 500 * MS, &good()).is_none());
        assert!(m.poll(2 * S + 450 * MS).is_none());
        assert_eq!(m.state(), GnssState::Degraded);
    }

    #[test]
    fn zero_degrade_delay_acts_on_the_first_bad_report() {
        let mut m = GnssMonitor::new(GnssSettings {
            degrade_after_s: 0.0,
            ..Default::default()
        });
        m.on_gps_raw(0, &good());
        let bad = apm::GPS_RAW_INT_DATA {
            fix_type: GPS_FIX_TYPE_NO_FIX,
            ..good()
        };
        assert_eq!(m.on_gps_raw(200 * MS, &bad).unwrap().t_us, 200 * MS);
    }
}
