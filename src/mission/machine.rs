//! The operator's mission as a pure state machine: time and telemetry in, commands out.
//!
//! [`Mission::step`] is called periodically (the I/O edge does it at ~10 Hz) with the time
//! and the latest [`Telemetry`]; it returns the [`Command`]s to send. Results that only the
//! edge knows (training finished, the bridge is up) come in through [`Mission::input`]. No
//! clock, no sockets: the tests drive it with a toy vehicle on simulated time.
//!
//! The sequence (ArduCopter's GUIDED take-off: mode GUIDED (4), arm, MAV_CMD_NAV_TAKEOFF;
//! position targets in GUIDED; LAND (9) lands and disarms by itself):
//!
//! 1. wait for a 3D GPS fix and the vehicle's position; GUIDED; arm (retried until the
//!    pre-arm checks pass); take off to the plan's height;
//! 2. fly the legs with a moving position target (a carrot at the leg's speed, with its
//!    velocity as feed-forward); `Collect` legs are recorded ([`Command::StartRecording`],
//!    [`Command::StopRecording`]);
//! 3. hover while the edge trains ([`Command::Train`]);
//! 4. fly to the approach start, start the bridge ([`Command::StartBridge`]), hover
//!    `settle_s`, cut the simulated GPS (PARAM_SET `SIM_GPS1_ENABLE` 0, repeated until the
//!    vehicle echoes it), hover so that touchdown comes `cut_lead_s` after the cut;
//! 5. fly the approach to the point above the pad, LAND, wait for the disarm.
//!
//! A mode the mission did not ask for (a failsafe) ends the commanding: the machine only
//! records it and waits for the vehicle to land and disarm ([`Stage::Observing`]).
//!
//! Frames and units: site NED metres, m/s, radians from north, seconds of the edge's clock.

use nalgebra::Vector3;

pub use super::types::*;
use crate::sitl::trajectory::Phase;

/// The carrot on one straight piece: a trapezoidal speed profile from rest to rest (speeds
/// m/s, acceleration m/s², times s of the edge's clock). ArduCopter's GUIDED controller
/// shapes its own path to each position-and-velocity target; a target that jumps to cruise
/// speed leaves it a second behind, and it then flies faster than the cruise to catch up
/// (7 m/s on a 4 m/s approach, measured against SITL).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Carrot {
    pub from: Vector3<f64>,
    pub to: Vector3<f64>,
    pub speed: f64,
    pub accel: f64,
    pub start_s: f64,
    pub yaw: f64,
}

impl Carrot {
    /// (cruise speed reached, time to reach it, total time) of the piece.
    fn profile(&self) -> (f64, f64, f64) {
        let len = (self.to - self.from).norm();
        let a = self.accel.max(1e-3);
        let v = self.speed.min((a * len).sqrt());
        let t_acc = v / a;
        let cruise = (len - v * t_acc).max(0.0) / v.max(1e-9);
        (v, t_acc, 2.0 * t_acc + cruise)
    }

    /// Position (site NED m) and velocity (NED m/s) of the carrot at `t_s`.
    pub fn at(&self, t_s: f64) -> (Vector3<f64>, Vector3<f64>) {
        let d = self.to - self.from;
        let len = d.norm();
        if len < 1e-6 {
            return (self.to, Vector3::zeros());
        }
        let dir = d / len;
        let (v, t_acc, total) = self.profile();
        let a = self.accel.max(1e-3);
        let tau = (t_s - self.start_s).max(0.0);
        let (s, speed) = if tau >= total {
            (len, 0.0)
        } else if tau < t_acc {
            (0.5 * a * tau * tau, a * tau)
        } else if tau <= total - t_acc {
            (0.5 * v * t_acc + v * (tau - t_acc), v)
        } else {
            let r = total - tau;
            (len - 0.5 * a * r * r, a * r)
        };
        (self.from + dir * s.min(len), dir * speed)
    }

    /// The carrot has reached the end of the piece.
    pub fn done(&self, t_s: f64) -> bool {
        t_s - self.start_s >= self.profile().2
    }
}

/// The mission.
#[derive(Debug, Clone)]
pub struct Mission {
    cfg: MissionConfig,
    stage: Stage,
    /// The mode last asked for, and whether the vehicle has been seen in it.
    asked_mode: Option<(u32, bool)>,
    last_mode: Option<u32>,
    last_sent_s: f64,
    last_target_s: f64,
    carrot: Option<Carrot>,
    yaw: f64,
    trained: Option<Result<(), String>>,
    events: Vec<MissionEvent>,
    /// Times of note, s.
    pub times: MissionTimes,
}

impl Mission {
    pub fn new(cfg: MissionConfig) -> Mission {
        let yaw = cfg.plan.yaw_rad;
        Mission {
            cfg,
            stage: Stage::WaitReady,
            asked_mode: None,
            last_mode: None,
            last_sent_s: f64::NEG_INFINITY,
            last_target_s: f64::NEG_INFINITY,
            carrot: None,
            yaw,
            trained: None,
            events: Vec::new(),
            times: MissionTimes::default(),
        }
    }

    pub fn stage(&self) -> &Stage {
        &self.stage
    }

    pub fn config(&self) -> &MissionConfig {
        &self.cfg
    }

    /// Everything that happened so far.
    pub fn events(&self) -> &[MissionEvent] {
        &self.events
    }

    /// Finished (landed, or failed).
    pub fn finished(&self) -> bool {
        matches!(self.stage, Stage::Done | Stage::Failed(_))
    }

    /// Report a result from the edge.
    pub fn input(&mut self, input: Input) {
        match input {
            Input::Trained(r) => self.trained = Some(r),
        }
    }

    fn note(&mut self, t_s: f64, what: impl Into<String>) {
        self.events.push(MissionEvent {
            t_s,
            what: what.into(),
        });
    }

    fn enter(&mut self, t_s: f64, stage: Stage) {
        self.note(t_s, format!("stage {stage:?}"));
        self.stage = stage;
        self.last_sent_s = f64::NEG_INFINITY;
    }

    /// Due to repeat a command not yet in effect.
    fn due(&mut self, t_s: f64) -> bool {
        if t_s - self.last_sent_s >= self.cfg.retry_s {
            self.last_sent_s = t_s;
            true
        } else {
            false
        }
    }

    fn ask_mode(&mut self, t_s: f64, mode: u32, out: &mut Vec<Command>) {
        if self.asked_mode.map(|m| m.0) != Some(mode) {
            self.asked_mode = Some((mode, false));
            self.last_sent_s = f64::NEG_INFINITY;
        }
        if self.due(t_s) {
            out.push(Command::SetMode(mode));
        }
    }

    fn fly_to(&mut self, t_s: f64, from: Vector3<f64>, to: Vector3<f64>, speed: f64) {
        let h = (to - from).xy();
        if h.norm() > 1.0 {
            self.yaw = h.y.atan2(h.x);
        }
        self.carrot = Some(Carrot {
            from,
            to,
            speed,
            accel: self.cfg.carrot_accel_mps2,
            start_s: t_s,
            yaw: self.yaw,
        });
    }

    /// The carrot is at its end and the vehicle within the acceptance radius of it.
    fn arrived(&self, t_s: f64, tel: &Telemetry) -> bool {
        match (self.carrot, tel.position) {
            (Some(c), Some(p)) => c.done(t_s) && (p - c.to).norm() <= self.cfg.accept_radius_m,
            _ => false,
        }
    }

    fn carrot_end(&self, tel: &Telemetry) -> Vector3<f64> {
        self.carrot
            .map(|c| c.to)
            .or(tel.position)
            .unwrap_or(self.cfg.plan.home)
    }

    /// One step at `t_s` with the latest telemetry.
    pub fn step(&mut self, t_s: f64, tel: &Telemetry) -> Vec<Command> {
        let mut out = Vec::new();
        self.watch_mode(t_s, tel);
        if tel.gps_enable == Some(0.0) && self.times.gps_cut_confirmed_s.is_none() {
            self.times.gps_cut_confirmed_s = Some(t_s);
        }
        if tel.armed && self.times.armed_s.is_none() {
            self.times.armed_s = Some(t_s);
        }
        if self.disarmed_in_flight(t_s, tel) {
            return out;
        }
        self.stage_step(t_s, tel, &mut out);
        self.send_target(t_s, &mut out);
        out
    }

    /// The vehicle disarmed while the mission had it flying: done after a landing, failed
    /// otherwise. Returns whether it did.
    fn disarmed_in_flight(&mut self, t_s: f64, tel: &Telemetry) -> bool {
        let airborne = matches!(
            self.stage,
            Stage::Legs { .. }
                | Stage::Holding { .. }
                | Stage::Training
                | Stage::ToApproach
                | Stage::Settling { .. }
                | Stage::CuttingGps
                | Stage::HoldAfterCut { .. }
                | Stage::Approach
                | Stage::Stopping { .. }
                | Stage::Landing
                | Stage::Observing
        );
        if airborne && !tel.armed && self.times.armed_s.is_some() {
            self.times.disarmed_s = Some(t_s);
            let done = matches!(self.stage, Stage::Landing | Stage::Observing);
            self.enter(
                t_s,
                if done {
                    Stage::Done
                } else {
                    Stage::Failed("the vehicle disarmed in flight".into())
                },
            );
            return true;
        }
        false
    }

    /// What the current stage does at `t_s`, and where it goes next.
    fn stage_step(&mut self, t_s: f64, tel: &Telemetry, out: &mut Vec<Command>) {
        match self.stage.clone() {
            Stage::WaitReady => {
                if tel.gps_fix >= 3 && tel.position.is_some() && tel.mode.is_some() {
                    self.enter(t_s, Stage::Guided);
                }
            }
            Stage::Guided => {
                self.ask_mode(t_s, MODE_GUIDED, out);
                if tel.mode == Some(MODE_GUIDED) {
                    self.enter(t_s, Stage::Arming { since_s: t_s });
                }
            }
            Stage::Arming { since_s } => {
                if tel.armed {
                    self.enter(t_s, Stage::TakingOff);
                } else if t_s - since_s > self.cfg.arm_timeout_s {
                    self.enter(t_s, Stage::Failed("the vehicle did not arm".into()));
                } else if self.due(t_s) {
                    out.push(Command::Arm);
                }
            }
            Stage::TakingOff => self.taking_off(t_s, tel, out),
            Stage::Legs { leg, point } => self.legs(t_s, tel, leg, point, out),
            Stage::Holding { leg, until_s } => {
                if t_s >= until_s {
                    self.next_leg(t_s, tel, leg + 1, out);
                }
            }
            Stage::Training => match self.trained.clone() {
                None => {}
                Some(Ok(())) => self.head_for_approach(t_s, tel),
                Some(Err(e)) => {
                    self.note(t_s, format!("training failed: {e}; landing"));
                    self.enter(t_s, Stage::Landing);
                }
            },
            Stage::ToApproach => {
                if self.arrived(t_s, tel) {
                    self.settle_at_approach(t_s, out);
                }
            }
            Stage::Settling { until_s } => {
                if t_s >= until_s {
                    self.enter(t_s, Stage::CuttingGps);
                }
            }
            Stage::CuttingGps => {
                if tel.gps_enable == Some(0.0) {
                    let until_s = t_s + self.cfg.hold_after_cut_s();
                    self.enter(t_s, Stage::HoldAfterCut { until_s });
                } else if self.due(t_s) {
                    self.times.gps_cut_s.get_or_insert(t_s);
                    out.push(Command::SetParam {
                        name: GPS_ENABLE_PARAM,
                        value: 0.0,
                    });
                }
            }
            Stage::HoldAfterCut { until_s } => {
                if t_s >= until_s {
                    let p = &self.cfg.plan;
                    let (from, to, v) = (p.approach_start, p.approach_end, p.approach_speed_mps);
                    self.fly_to(t_s, from, to, v);
                    self.times.approach_s = Some(t_s);
                    self.enter(t_s, Stage::Approach);
                }
            }
            Stage::Approach => {
                if self.arrived(t_s, tel) {
                    self.enter(t_s, Stage::Stopping { since_s: t_s });
                }
            }
            Stage::Stopping { since_s } => self.stopping(t_s, tel, since_s),
            Stage::Landing => {
                self.ask_mode(t_s, MODE_LAND, out);
                if tel.mode == Some(MODE_LAND) {
                    self.times.land_s.get_or_insert(t_s);
                }
            }
            Stage::Observing | Stage::Done | Stage::Failed(_) => {}
        }
    }

    /// At the approach start: start the bridge, face along the approach and hold there.
    fn settle_at_approach(&mut self, t_s: f64, out: &mut Vec<Command>) {
        if self.cfg.bridge {
            out.push(Command::StartBridge);
        }
        // Face along the approach before the cut, as the rehearsal flew it: the camera then
        // sees the body view it was trained on from the first estimate (no yaw turn in the
        // first seconds without GPS).
        let p = &self.cfg.plan;
        let (start, end) = (p.approach_start, p.approach_end);
        let h = (end - start).xy();
        if h.norm() > 1.0 {
            self.yaw = h.y.atan2(h.x);
        }
        self.carrot = Some(Carrot {
            from: start,
            to: start,
            speed: 1.0,
            accel: 1.0,
            start_s: t_s,
            yaw: self.yaw,
        });
        let until_s = t_s + self.cfg.settle_s;
        self.enter(t_s, Stage::Settling { until_s });
    }

    /// Over the pad after the approach: land once near and still, or after the timeout.
    fn stopping(&mut self, t_s: f64, tel: &Telemetry, since_s: f64) {
        let end = self.cfg.plan.approach_end;
        let near = tel
            .position
            .is_some_and(|p| (p - end).xy().norm() <= self.cfg.still_radius_m);
        let still = tel.velocity.is_some_and(|v| v.norm() <= self.cfg.still_mps);
        if (near && still) || t_s - since_s >= self.cfg.stop_timeout_s {
            if !(near && still) {
                self.note(t_s, "not still above the pad in time; landing anyway");
            }
            self.enter(t_s, Stage::Landing);
        }
    }

    fn taking_off(&mut self, t_s: f64, tel: &Telemetry, out: &mut Vec<Command>) {
        let p = &self.cfg.plan;
        let (height, home) = (p.takeoff_height_m, p.home);
        let up = tel.position.map_or(0.0, |q| -q.z);
        if up >= height - 0.3 {
            let here = tel.position.unwrap_or(home);
            self.carrot = Some(Carrot {
                from: here,
                to: here,
                speed: 1.0,
                accel: 1.0,
                start_s: t_s,
                yaw: self.yaw,
            });
            self.next_leg(t_s, tel, 0, out);
        } else if up < 0.5 && self.due(t_s) {
            out.push(Command::Takeoff { height_m: height });
        }
    }

    fn legs(
        &mut self,
        t_s: f64,
        tel: &Telemetry,
        leg: usize,
        point: usize,
        out: &mut Vec<Command>,
    ) {
        if !self.arrived(t_s, tel) {
            return;
        }
        let l = self.cfg.plan.legs[leg].clone();
        if point + 1 < l.points.len() {
            let from = self.carrot_end(tel);
            self.fly_to(t_s, from, l.points[point + 1], l.speed_mps);
            self.stage = Stage::Legs {
                leg,
                point: point + 1,
            };
        } else if l.hold_s > 0.0 {
            let until_s = t_s + l.hold_s;
            self.enter(t_s, Stage::Holding { leg, until_s });
        } else {
            self.next_leg(t_s, tel, leg + 1, out);
        }
    }

    /// Start leg `leg` (recording from the first collection leg to the end of the last one),
    /// or the training / approach after the last.
    fn next_leg(&mut self, t_s: f64, tel: &Telemetry, leg: usize, out: &mut Vec<Command>) {
        let legs = &self.cfg.plan.legs;
        let collect = |i: usize| legs.get(i).is_some_and(|l| l.phase == Phase::Collect);
        let last_collect = legs.iter().rposition(|l| l.phase == Phase::Collect);
        if self.cfg.collect && leg > 0 && last_collect == Some(leg - 1) {
            out.push(Command::StopRecording);
            if let Some(r) = &mut self.times.recording {
                r.1 = t_s;
            }
        }
        if !self.cfg.collect || leg >= legs.len() {
            if self.cfg.collect && self.cfg.plan.has_collection() {
                out.push(Command::Train);
                self.enter(t_s, Stage::Training);
            } else {
                self.head_for_approach(t_s, tel);
            }
            return;
        }
        if collect(leg) && self.times.recording.is_none() {
            out.push(Command::StartRecording);
            self.times.recording = Some((t_s, t_s));
        }
        let l = legs[leg].clone();
        let from = self.carrot_end(tel);
        self.fly_to(t_s, from, l.points[0], l.speed_mps);
        self.enter(t_s, Stage::Legs { leg, point: 0 });
    }

    fn head_for_approach(&mut self, t_s: f64, tel: &Telemetry) {
        let from = self.carrot_end(tel);
        let to = self.cfg.plan.approach_start;
        let speed = self.cfg.plan.approach_speed_mps;
        self.fly_to(t_s, from, to, speed);
        self.enter(t_s, Stage::ToApproach);
    }

    /// Position targets at the target period while a carrot is flown in GUIDED.
    fn send_target(&mut self, t_s: f64, out: &mut Vec<Command>) {
        let guided = matches!(self.asked_mode, Some((MODE_GUIDED, true)));
        let flying = !matches!(
            self.stage,
            Stage::WaitReady
                | Stage::Guided
                | Stage::Arming { .. }
                | Stage::TakingOff
                | Stage::Landing
                | Stage::Observing
                | Stage::Done
                | Stage::Failed(_)
        );
        let Some(c) = self.carrot else { return };
        if guided && flying && t_s - self.last_target_s >= self.cfg.target_period_s {
            self.last_target_s = t_s;
            let (position, velocity) = c.at(t_s);
            out.push(Command::Target {
                position,
                velocity,
                yaw_rad: c.yaw,
            });
        }
    }

    /// Record mode changes; one the mission did not ask for ends the commanding.
    fn watch_mode(&mut self, t_s: f64, tel: &Telemetry) {
        let Some(mode) = tel.mode else { return };
        if self.last_mode != Some(mode) {
            self.note(t_s, format!("mode {mode}"));
            self.last_mode = Some(mode);
        }
        match &mut self.asked_mode {
            Some((asked, seen)) if *asked == mode => *seen = true,
            Some((asked, true)) => {
                let asked = *asked;
                self.note(t_s, format!("unrequested mode change {asked} -> {mode}"));
                self.asked_mode = None;
                if !matches!(self.stage, Stage::Done | Stage::Failed(_)) {
                    self.enter(t_s, Stage::Observing);
                }
            }
            _ => {}
        }
    }
}

#[cfg(test)]
#[path = "machine_tests.rs"]
mod tests;
