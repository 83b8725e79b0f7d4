//! The session core on simulated time against a scripted ArduPilot: GNSS judging, source
//! switching, stream requests, TIMESYNC.

use std::collections::VecDeque;

use super::*;
use crate::config::Settings;
use crate::link::apm::{self, GpsFixType};
use crate::link::settings::SenderSettings;
use crate::link::vision_sender::{Decision, PositionSample, SkipReason, VisionSender};

const MS: u64 = 1_000;
const S: u64 = 1_000_000;
const STEP: u64 = 50 * MS;

fn hdr() -> MavHeader {
    MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    }
}

fn heartbeat(autopilot: apm::MavAutopilot) -> MavMessage {
    MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
        autopilot,
        mavtype: apm::MavType::MAV_TYPE_QUADROTOR,
        base_mode: apm::MavModeFlag::empty(),
        ..Default::default()
    })
}

fn gps(ok: bool) -> MavMessage {
    MavMessage::GPS_RAW_INT(apm::GPS_RAW_INT_DATA {
        fix_type: if ok {
            GpsFixType::GPS_FIX_TYPE_3D_FIX
        } else {
            GpsFixType::GPS_FIX_TYPE_NO_FIX
        },
        eph: 80,
        satellites_visible: if ok { 16 } else { 3 },
        ..Default::default()
    })
}

fn attitude() -> MavMessage {
    MavMessage::ATTITUDE(Default::default())
}

fn ekf_status(glitch: bool) -> MavMessage {
    MavMessage::EKF_STATUS_REPORT(apm::EKF_STATUS_REPORT_DATA {
        flags: if glitch {
            apm::EkfStatusFlags::EKF_GPS_GLITCHING | apm::EkfStatusFlags::EKF_ATTITUDE
        } else {
            apm::EkfStatusFlags::EKF_ATTITUDE
        },
        ..Default::default()
    })
}

fn every(t: u64, period: u64) -> bool {
    t % period == 0
}

/// The session core wired to a scripted ArduPilot that answers MAV_CMD_SET_EKF_SOURCE_SET
/// (ACCEPTED unless `answers` says otherwise) and holds the active set.
struct Sim {
    core: SessionCore,
    t: u64,
    active_set: u8,
    /// Answers to the next source-set commands (None: no answer); ACCEPTED once empty.
    answers: VecDeque<Option<MavResult>>,
    acks: Vec<MavMessage>,
    /// Every message the core sent, with its time.
    sent: Vec<(u64, MavMessage)>,
    /// (time, set) of every source-set command.
    switches: Vec<(u64, u8)>,
}

impl Sim {
    fn new(switching: bool) -> Sim {
        let mut cfg = SessionConfig::from_settings(&Settings::default(), None);
        cfg.sender.switch_source_set = switching;
        let mut core = SessionCore::new(cfg, (1, 197));
        core.set_estimate_ready(true);
        Sim {
            core,
            t: 0,
            active_set: 1,
            answers: VecDeque::new(),
            acks: Vec::new(),
            sent: Vec::new(),
            switches: Vec::new(),
        }
    }

    fn receive(&mut self, m: &MavMessage) {
        self.core.on_received(self.t, &hdr(), m);
        self.drain();
    }

    fn drain(&mut self) {
        for m in self.core.take_outbox() {
            if let MavMessage::COMMAND_LONG(c) = &m {
                if c.command == MavCmd::MAV_CMD_SET_EKF_SOURCE_SET {
                    let set = c.param1 as u8;
                    self.switches.push((self.t, set));
                    let answer = self
                        .answers
                        .pop_front()
                        .unwrap_or(Some(MavResult::MAV_RESULT_ACCEPTED));
                    if let Some(result) = answer {
                        if result == MavResult::MAV_RESULT_ACCEPTED {
                            self.active_set = set;
                        }
                        self.acks
                            .push(MavMessage::COMMAND_ACK(apm::COMMAND_ACK_DATA {
                                command: c.command,
                                result,
                                ..Default::default()
                            }));
                    }
                }
            }
            self.sent.push((self.t, m));
        }
    }

    /// Step 50 ms at a time until `until` µs: the world's messages for (time, active set),
    /// then the answers to commands sent in the step before, then the tick.
    fn run(&mut self, until: u64, mut world: impl FnMut(u64, u8) -> Vec<MavMessage>) {
        while self.t < until {
            self.t += STEP;
            for m in world(self.t, self.active_set) {
                self.receive(&m);
            }
            for a in std::mem::take(&mut self.acks) {
                self.receive(&a);
            }
            self.core.on_tick(self.t, 0, true);
            self.drain();
        }
    }

    fn vision_commands(&self) -> usize {
        self.switches.iter().filter(|s| s.1 == 2).count()
    }
}

/// An ArduPilot with HEARTBEAT 1 Hz, ATTITUDE 20 Hz and GPS_RAW_INT 5 Hz (`gps_ok` decides
/// the fix), nothing at all while `link_down`.
fn vehicle(
    gps_ok: impl Fn(u64) -> bool,
    link_down: impl Fn(u64) -> bool,
) -> impl FnMut(u64, u8) -> Vec<MavMessage> {
    move |t, _| {
        if link_down(t) {
            return vec![];
        }
        let mut out = Vec::new();
        if every(t, S) {
            out.push(heartbeat(apm::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA));
        }
        out.push(attitude());
        if every(t, 200 * MS) {
            out.push(gps(gps_ok(t)));
        }
        out
    }
}

#[test]
fn never_heard_gps_is_not_degraded_and_streams_are_requested_at_once() {
    let mut sim = Sim::new(true);
    // ArduPilot with its default stream rates: heartbeats only.
    sim.run(10 * S, |t, _| {
        if every(t, S) {
            vec![heartbeat(apm::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA)]
        } else {
            vec![]
        }
    });
    assert_eq!(sim.core.view().gnss, GnssState::Unknown);
    assert!(sim.switches.is_empty(), "{:?}", sim.switches);
    // GPS_RAW_INT was asked for in the same step the autopilot was first heard.
    let first_request = sim.sent.iter().find(|(_, m)| {
        matches!(m, MavMessage::COMMAND_LONG(c)
            if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL && c.param1 == 24.0)
    });
    assert_eq!(first_request.map(|r| r.0), Some(S));
}

fn degradations(sim: &mut Sim) -> usize {
    sim.core
        .take_events()
        .iter()
        .filter(|e| matches!(e, SessionEvent::Gnss(tr) if tr.to == GnssState::Degraded))
        .count()
}

#[test]
fn a_two_second_link_gap_causes_no_switch() {
    let mut sim = Sim::new(true);
    let mut world = vehicle(|_| true, |t| (5 * S..7 * S).contains(&t));
    sim.run(15 * S, |t, set| {
        // After the gap the first messages of the burst are not the GPS report.
        let mut m = world(t, set);
        m.sort_by_key(|m| matches!(m, MavMessage::GPS_RAW_INT(_)));
        m
    });
    assert_eq!(sim.core.view().gnss, GnssState::Good);
    assert_eq!(degradations(&mut sim), 0);
    assert!(sim.switches.is_empty(), "{:?}", sim.switches);
    // Counter-check: the same 2 s without GPS reports while the link stays alive is GNSS
    // silence: degraded and switched.
    let mut sim = Sim::new(true);
    let mut world = vehicle(|_| true, |_| false);
    sim.run(15 * S, |t, set| {
        let mut m = world(t, set);
        if (5 * S..7 * S).contains(&t) {
            m.retain(|m| !matches!(m, MavMessage::GPS_RAW_INT(_)));
        }
        m
    });
    assert_eq!(degradations(&mut sim), 1);
    assert_eq!(sim.switches.first().map(|s| s.1), Some(2));
}

#[test]
fn the_glitch_flag_of_gps_only_does_not_flip_flop() {
    // EKF3 raises the glitch flag only while GPS (set 1) is the active source; here its
    // innovations fail on GPS whose reports look fine.
    let mut sim = Sim::new(true);
    let mut base = vehicle(|_| true, |_| false);
    sim.run(120 * S, |t, set| {
        let mut m = base(t, set);
        if every(t, 500 * MS) {
            m.push(ekf_status(set == 1));
        }
        m
    });
    let to_gps: Vec<u64> = sim
        .switches
        .iter()
        .filter(|s| s.1 == 1)
        .map(|s| s.0)
        .collect();
    // Each return to GPS waits twice as long as the one before: 10 s, 20 s, 40 s.
    assert!(sim.switches.len() <= 7, "{:?}", sim.switches);
    assert!(to_gps.len() >= 2, "{:?}", sim.switches);
    assert!(to_gps[1] - to_gps[0] >= 20 * S, "{to_gps:?}");
}

#[test]
fn estimates_flow_until_the_switch_back_is_accepted_and_refusals_are_retried() {
    let mut sim = Sim::new(true);
    // GNSS lost from 2 s to 5 s.
    let mut world = vehicle(|t| !(2 * S..5 * S).contains(&t), |_| false);
    sim.run(6 * S, &mut world);
    assert_eq!(sim.active_set, 2);
    // Set 2 went out, was accepted; now set 1 is refused twice, then accepted.
    sim.answers = VecDeque::from([
        Some(MavResult::MAV_RESULT_DENIED),
        Some(MavResult::MAV_RESULT_FAILED),
    ]);
    let mut sender = VisionSender::new(SenderSettings::default());
    let mut sent_while_good = 0;
    let mut held_after_ack = 0;
    let mut t_back = None;
    while sim.t < 40 * S {
        sim.run(sim.t + STEP, &mut world);
        let view = sim.core.view();
        let sample = PositionSample {
            capture_t_us: sim.t,
            ned_m: [1.0, 2.0, -10.0],
            sigma_m: [0.5; 3],
            track_id: 1,
        };
        match sender.decide(sim.t, &sample, &view) {
            Decision::Send(_) if view.gnss == GnssState::Good => sent_while_good += 1,
            Decision::Skip(SkipReason::GnssNotDegraded) => {
                held_after_ack += 1;
                t_back.get_or_insert(sim.t);
            }
            _ => {}
        }
    }
    let to_gps = sim.switches.iter().filter(|s| s.1 == 1).count();
    assert_eq!(to_gps, 3, "refused twice, accepted the third time");
    assert_eq!(sim.active_set, 1);
    assert!(!sim.core.view().ekf_may_use_vision);
    // Recovery at ~15 s; the refusals cost 2 s + 4 s of pauses: estimates went on meanwhile.
    assert!(sent_while_good >= 100, "{sent_while_good}");
    assert!(held_after_ack > 0);
    assert!(t_back.unwrap() > 20 * S, "{t_back:?}");
}

#[test]
fn the_switch_to_vision_waits_for_a_plausible_estimate() {
    let mut sim = Sim::new(true);
    sim.core.set_estimate_ready(false);
    let mut world = vehicle(|t| t < 2 * S, |_| false);
    sim.run(8 * S, &mut world);
    assert_eq!(sim.core.view().gnss, GnssState::Degraded);
    assert_eq!(sim.vision_commands(), 0);
    assert!(!sim.core.view().ekf_may_use_vision);
    sim.core.set_estimate_ready(true);
    sim.run(8 * S + STEP, &mut world);
    assert_eq!(sim.switches, vec![(8 * S + STEP, 2)]);
}

#[test]
fn px4_gets_no_source_switch() {
    let mut sim = Sim::new(true);
    sim.run(8 * S, |t, _| {
        let mut m = vec![attitude()];
        if every(t, S) {
            m.push(heartbeat(apm::MavAutopilot::MAV_AUTOPILOT_PX4));
        }
        if every(t, 200 * MS) {
            m.push(gps(t < 2 * S));
        }
        m
    });
    assert_eq!(sim.core.view().gnss, GnssState::Degraded);
    assert!(sim.switches.is_empty());
}

#[test]
fn timesync_requests_are_answered_per_spec() {
    let mut sim = Sim::new(false);
    sim.run(2 * S, vehicle(|_| true, |_| false));
    sim.t = 2_500 * MS;
    let req = |tc1: i64, target: (u8, u8)| {
        MavMessage::TIMESYNC(apm::TIMESYNC_DATA {
            tc1,
            ts1: 123_456_789,
            target_system: target.0,
            target_component: target.1,
        })
    };
    let n = sim.sent.len();
    sim.receive(&req(0, (0, 0)));
    sim.receive(&req(0, (1, 197)));
    // A response (tc1 != 0) and a request for someone else are not answered.
    sim.receive(&req(77, (0, 0)));
    sim.receive(&req(0, (9, 197)));
    let answers: Vec<&apm::TIMESYNC_DATA> = sim.sent[n..]
        .iter()
        .filter_map(|(_, m)| match m {
            MavMessage::TIMESYNC(ts) => Some(ts),
            _ => None,
        })
        .collect();
    assert_eq!(answers.len(), 2);
    for a in answers {
        assert_eq!(a.tc1, 2_500_000_000, "our clock, ns");
        assert_eq!(a.ts1, 123_456_789, "echoed");
        assert_eq!(
            (a.target_system, a.target_component),
            (1, 1),
            "the requester"
        );
    }
}

fn statustexts(sim: &Sim) -> Vec<(apm::MavSeverity, String)> {
    sim.sent
        .iter()
        .filter_map(|(_, m)| match m {
            MavMessage::STATUSTEXT(s) => {
                Some((s.severity, s.text.to_str().unwrap_or("").to_string()))
            }
            _ => None,
        })
        .collect()
}

#[test]
fn the_pilot_is_told_of_gnss_loss_and_each_source_switch() {
    use apm::MavSeverity::*;
    let mut sim = Sim::new(true);
    let mut world = vehicle(|t| !(2 * S..5 * S).contains(&t), |_| false);
    sim.run(20 * S, &mut world);
    let texts = statustexts(&sim);
    let want = [
        (MAV_SEVERITY_WARNING, "groundcam: GNSS bad: GPS1 fix type 1"),
        (MAV_SEVERITY_WARNING, "groundcam: EKF on camera (src set 2)"),
        (MAV_SEVERITY_NOTICE, "groundcam: GNSS good again"),
        (
            MAV_SEVERITY_NOTICE,
            "groundcam: EKF back on GPS (src set 1)",
        ),
    ];
    let got: Vec<(apm::MavSeverity, &str)> = texts.iter().map(|(s, t)| (*s, t.as_str())).collect();
    assert_eq!(got, want);
    // Counter-check: without switching, only the GNSS changes are told.
    let mut sim = Sim::new(false);
    let mut world = vehicle(|t| !(2 * S..5 * S).contains(&t), |_| false);
    sim.run(20 * S, &mut world);
    assert_eq!(statustexts(&sim).len(), 2);
}

#[test]
fn the_parameter_check_reads_and_reports_at_start_up_without_holding_anything() {
    use crate::link::param_check::Finding;
    let mut sim = Sim::new(true);
    let mut world = vehicle(|t| t < 2 * S, |_| false);
    let mut answered = false;
    sim.run(8 * S, |t, set| {
        let mut m = world(t, set);
        if !answered && t >= 2 * S {
            answered = true;
            // ArduPilot's default yaw source for set 2, and a correct VISO_TYPE.
            for (name, v) in [("EK3_SRC2_YAW", 0.0), ("VISO_TYPE", 1.0)] {
                m.push(MavMessage::PARAM_VALUE(apm::PARAM_VALUE_DATA {
                    param_value: v,
                    param_count: 1000,
                    param_index: 3,
                    param_id: name.into(),
                    param_type: apm::MavParamType::MAV_PARAM_TYPE_INT8,
                }));
            }
        }
        m
    });
    let reads = sim
        .sent
        .iter()
        .filter(|(t, m)| *t == S && matches!(m, MavMessage::PARAM_REQUEST_READ(_)))
        .count();
    assert_eq!(reads, 7, "asked for at once, by name");
    let findings: Vec<Finding> = sim
        .core
        .take_events()
        .into_iter()
        .filter_map(|e| match e {
            SessionEvent::Param(f) => Some(f),
            _ => None,
        })
        .collect();
    assert!(findings.iter().any(
        |f| matches!(f, Finding::Wrong { name, value, .. } if name == "EK3_SRC2_YAW" && *value == 0.0)
    ));
    assert!(findings
        .iter()
        .any(|f| matches!(f, Finding::Ok { name, .. } if name == "VISO_TYPE")));
    // The five never answered are reported as such after their attempts; meanwhile GNSS was
    // judged and the switch went out as usual.
    assert_eq!(
        findings
            .iter()
            .filter(|f| matches!(f, Finding::Unanswered { .. }))
            .count(),
        5
    );
    assert_eq!(sim.switches.first().map(|s| s.1), Some(2));
}
