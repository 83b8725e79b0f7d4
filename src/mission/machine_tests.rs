use nalgebra::Vector3;

use super::*;
use crate::mission::MissionPlan;
use crate::sitl::scenario::Scenario;

/// A toy vehicle: GUIDED/LAND modes, arming after `arm_ready_s`, a point mass flying to its
/// target at most 6 m/s, climbing at 2 m/s on take-off, descending at 0.5 m/s in LAND and
/// disarming on the ground. Optionally it fails over to LAND `failsafe_after_cut_s` after
/// the GPS cut (what ArduCopter does without another position source).
struct Toy {
    mode: u32,
    armed: bool,
    pos: Vector3<f64>,
    vel: Vector3<f64>,
    target: Option<Vector3<f64>>,
    gps_enable: f32,
    cut_s: Option<f64>,
    arm_ready_s: f64,
    failsafe_after_cut_s: Option<f64>,
    targets_after_failsafe: usize,
    failsafe: bool,
}

impl Toy {
    fn new(home: Vector3<f64>) -> Toy {
        Toy {
            mode: 0,
            armed: false,
            pos: home,
            vel: Vector3::zeros(),
            target: None,
            gps_enable: 1.0,
            cut_s: None,
            arm_ready_s: 5.0,
            failsafe_after_cut_s: None,
            targets_after_failsafe: 0,
            failsafe: false,
        }
    }

    fn telemetry(&self) -> Telemetry {
        Telemetry {
            mode: Some(self.mode),
            armed: self.armed,
            position: Some(self.pos),
            velocity: Some(self.vel),
            gps_fix: 3,
            gps_enable: Some(self.gps_enable),
        }
    }

    fn apply(&mut self, t_s: f64, cmds: &[Command]) {
        for c in cmds {
            match c {
                Command::SetMode(m) => self.mode = *m,
                Command::Arm => self.armed = t_s >= self.arm_ready_s,
                Command::Takeoff { height_m } if self.armed && self.mode == MODE_GUIDED => {
                    self.target = Some(Vector3::new(self.pos.x, self.pos.y, -height_m));
                }
                Command::Target { position, .. } => {
                    if self.failsafe {
                        self.targets_after_failsafe += 1;
                    } else if self.mode == MODE_GUIDED {
                        self.target = Some(*position);
                    }
                }
                Command::SetParam { name, value } if *name == GPS_ENABLE_PARAM => {
                    self.gps_enable = *value;
                    self.cut_s.get_or_insert(t_s);
                }
                _ => {}
            }
        }
    }

    fn advance(&mut self, t_s: f64, dt: f64) {
        if let (Some(cut), Some(after)) = (self.cut_s, self.failsafe_after_cut_s) {
            if t_s >= cut + after && !self.failsafe {
                self.failsafe = true;
                self.mode = MODE_LAND;
            }
        }
        let before = self.pos;
        self.step(t_s, dt);
        self.vel = (self.pos - before) / dt;
    }

    fn step(&mut self, t_s: f64, dt: f64) {
        let _ = t_s;
        if !self.armed {
            return;
        }
        if self.mode == MODE_LAND {
            self.pos.z = (self.pos.z + 0.5 * dt).min(0.0);
            if self.pos.z >= 0.0 {
                self.armed = false;
            }
        } else if let Some(t) = self.target {
            let d = t - self.pos;
            let step = 6.0 * dt;
            self.pos += if d.norm() <= step {
                d
            } else {
                d.normalize() * step
            };
        }
    }
}

struct Run {
    /// The toy's speed and distance from the approach's end when LAND was asked.
    at_land: Option<(f64, f64)>,
    mission: Mission,
    commands: Vec<(f64, Command)>,
    toy: Toy,
}

fn fly(cfg: MissionConfig, toy: Toy, train_after_s: f64) -> Run {
    let mut mission = Mission::new(cfg);
    let mut toy = toy;
    let mut commands = Vec::new();
    let dt = 0.1;
    let mut train_at = None;
    let mut at_land = None;
    for i in 0..20_000 {
        let t = i as f64 * dt;
        let cmds = mission.step(t, &toy.telemetry());
        if cmds.contains(&Command::Train) {
            train_at = Some(t + train_after_s);
        }
        if train_at.is_some_and(|a| t >= a) {
            mission.input(Input::Trained(Ok(())));
            train_at = None;
        }
        if cmds.contains(&Command::SetMode(MODE_LAND)) && at_land.is_none() {
            let end = mission.config().plan.approach_end;
            at_land = Some((toy.vel.norm(), (toy.pos - end).xy().norm()));
        }
        toy.apply(t, &cmds);
        commands.extend(cmds.into_iter().map(|c| (t, c)));
        toy.advance(t, dt);
        if mission.finished() {
            break;
        }
    }
    Run {
        at_land,
        mission,
        commands,
        toy,
    }
}

fn plan() -> MissionPlan {
    MissionPlan::from_scenario(&Scenario::embedded("default").expect("embedded")).expect("plan")
}

fn first(run: &Run, f: impl Fn(&Command) -> bool) -> Option<f64> {
    run.commands.iter().find(|(_, c)| f(c)).map(|(t, _)| *t)
}

#[test]
fn the_whole_mission_records_trains_cuts_the_gps_and_lands_on_the_pad() {
    let cfg = MissionConfig::new(plan());
    let pad = cfg.plan.pad;
    let run = fly(cfg, Toy::new(plan().home), 15.0);
    assert_eq!(
        run.mission.stage(),
        &Stage::Done,
        "{:?}",
        run.mission.events()
    );
    let at = |c: Command| first(&run, |x| *x == c).unwrap_or_else(|| panic!("no {c:?}"));
    let arm = at(Command::Arm);
    let takeoff = first(&run, |c| matches!(c, Command::Takeoff { .. })).expect("takeoff");
    let (start, stop, train) = (
        at(Command::StartRecording),
        at(Command::StopRecording),
        at(Command::Train),
    );
    let bridge = at(Command::StartBridge);
    let cut = first(&run, |c| matches!(c, Command::SetParam { .. })).expect("cut");
    let land = at(Command::SetMode(MODE_LAND));
    assert!(arm < takeoff && takeoff < start && start < stop && stop <= train);
    assert!(train < bridge && bridge < cut && cut < land);
    // The GPS is cut facing along the approach (the yaw of the approach's own targets).
    let yaw_at = |t: f64| {
        run.commands
            .iter()
            .rev()
            .find(|(tc, c)| *tc <= t && matches!(c, Command::Target { .. }))
            .map(|(_, c)| match c {
                Command::Target { yaw_rad, .. } => *yaw_rad,
                _ => unreachable!(),
            })
            .expect("a target before")
    };
    let approach_s = run.mission.times.approach_s.expect("approach");
    assert_eq!(yaw_at(cut), yaw_at(approach_s + 1.0));
    // LAND only once still above the pad (ArduCopter lands from its stopping point).
    let (speed, off) = run.at_land.expect("LAND asked");
    assert!(speed <= 0.2 && off <= 0.3, "speed {speed} m/s, {off} m off");
    // Arming was retried until the toy's pre-arm passed at 5 s.
    assert!(run.toy.armed || run.mission.times.armed_s.unwrap() >= 5.0);
    // The bridge starts at the approach start; the vehicle is within a metre of the pad.
    let touchdown = run.toy.pos;
    assert!((touchdown - pad).xy().norm() < 1.0, "{touchdown:?}");
    // Touchdown (the disarm) comes about cut_lead_s after the cut (the toy stops at once:
    // less the stop the hover is sized for).
    let cut_to_disarm = run.mission.times.disarmed_s.unwrap() - cut;
    let least = 20.0 - STOP_ESTIMATE_S - 0.5;
    assert!((least..26.0).contains(&cut_to_disarm), "{cut_to_disarm}");
    // No mode change the mission did not ask for.
    assert!(!run
        .mission
        .events()
        .iter()
        .any(|e| e.what.contains("unrequested")));
}

#[test]
fn a_failsafe_after_the_cut_stops_the_commanding_and_the_mission_waits_for_the_landing() {
    let mut cfg = MissionConfig::new(plan());
    cfg.collect = false;
    cfg.bridge = false;
    let mut toy = Toy::new(plan().home);
    toy.failsafe_after_cut_s = Some(8.0);
    let run = fly(cfg, toy, 0.0);
    assert_eq!(run.mission.stage(), &Stage::Done);
    assert!(first(&run, |c| *c == Command::StartRecording).is_none());
    assert!(first(&run, |c| *c == Command::StartBridge).is_none());
    assert!(first(&run, |c| *c == Command::SetMode(MODE_LAND)).is_none());
    assert_eq!(run.toy.targets_after_failsafe, 0);
    let unrequested: Vec<_> = run
        .mission
        .events()
        .iter()
        .filter(|e| e.what.contains("unrequested mode change 4 -> 9"))
        .collect();
    assert_eq!(unrequested.len(), 1);
    let cut = run.mission.times.gps_cut_s.unwrap();
    assert!((unrequested[0].t_s - cut - 8.0).abs() < 0.25);
}

#[test]
fn a_vehicle_that_never_arms_fails_the_mission_after_the_timeout() {
    let mut cfg = MissionConfig::new(plan());
    cfg.arm_timeout_s = 30.0;
    let mut toy = Toy::new(plan().home);
    toy.arm_ready_s = f64::INFINITY;
    let run = fly(cfg, toy, 0.0);
    assert_eq!(
        run.mission.stage(),
        &Stage::Failed("the vehicle did not arm".into())
    );
    // Retried once per second, not every step.
    let arms = run
        .commands
        .iter()
        .filter(|(_, c)| *c == Command::Arm)
        .count();
    assert!((29..=32).contains(&arms), "{arms}");
}

#[test]
fn the_hover_after_the_cut_makes_room_for_twenty_seconds_before_touchdown() {
    let cfg = MissionConfig::new(plan());
    let v = cfg.plan.approach_speed_mps;
    let approach = cfg.plan.approach_length_m() / v + v / cfg.carrot_accel_mps2;
    let land = 2.5 / 0.5 + 1.0;
    let hold = cfg.hold_after_cut_s();
    let wanted = 20.0 - approach - STOP_ESTIMATE_S - land;
    assert_eq!(hold, wanted.max(cfg.min_hold_after_cut_s));
    let mut slow = cfg.clone();
    slow.cut_lead_s = 30.0;
    assert!((slow.hold_after_cut_s() + approach + STOP_ESTIMATE_S + land - 30.0).abs() < 1e-9);
    let mut short = cfg.clone();
    short.cut_lead_s = 5.0;
    assert_eq!(short.hold_after_cut_s(), 3.0);
}

#[test]
fn the_carrot_speeds_up_and_slows_down_within_its_limits_and_ends_on_the_point() {
    let c = Carrot {
        from: Vector3::zeros(),
        to: Vector3::new(30.0, 0.0, 0.0),
        speed: 4.0,
        accel: 1.5,
        start_s: 10.0,
        yaw: 0.0,
    };
    let mut last = (Vector3::zeros(), 0.0);
    for i in 0..300 {
        let t = 10.0 + i as f64 * 0.1;
        let (p, v) = c.at(t);
        assert!(v.norm() <= 4.0 + 1e-9);
        assert!((v.norm() - last.1).abs() <= 1.5 * 0.1 + 1e-9, "at {t}");
        assert!(p.x >= last.0.x - 1e-12 && p.x <= 30.0);
        last = (p, v.norm());
    }
    // 30 m at 4 m/s with 1.5 m/s² ramps: 30/4 + 4/1.5 s.
    let total = 30.0 / 4.0 + 4.0 / 1.5;
    assert!(!c.done(10.0 + total - 0.05) && c.done(10.0 + total + 1e-9));
    assert_eq!(c.at(10.0 + total + 1.0), (c.to, Vector3::zeros()));
    // A piece too short for the cruise speed peaks lower.
    let short = Carrot {
        to: Vector3::new(2.0, 0.0, 0.0),
        ..c
    };
    let peak = (0..100)
        .map(|i| short.at(10.0 + i as f64 * 0.05).1.norm())
        .fold(0.0, f64::max);
    assert!(peak <= (1.5f64 * 2.0).sqrt() + 1e-9 && peak > 1.5, "{peak}");
}
