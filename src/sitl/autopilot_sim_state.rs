//! SIM_STATE (108) and SIMSTATE (164): the simulator's truth, as ArduPilot SITL sends it, and
//! [`SimStateTruth`], the same read back by a consumer (the live-world frame source).
//!
//! What ArduPilot puts in them (libraries/SITL/SITL.cpp `SIM::sim_state_send`,
//! `SIM::simstate_send`, filled by SIM_Aircraft.cpp `Aircraft::fill_fdm`):
//! - attitude: body → NED; `q1..q4` = w, x, y, z of the DCM's quaternion; roll, pitch, yaw in
//!   radians, yaw wrapped to (−π, π] ("same conventions as DCM");
//! - `xacc, yacc, zacc`: body-frame specific force, m/s² (`dcm.transposed() * (accel_earth +
//!   (0, 0, −GRAVITY_MSS))`: −9.80665 on z in a level hover);
//! - `xgyro, ygyro, zgyro`: body rates, rad/s;
//! - SIM_STATE `lat`, `lon` are floats carrying **degE7** (`state.latitude*1.0e7`), not the
//!   degrees the message spec states; `lat_int`, `lon_int` carry the same as int32 (a C cast:
//!   truncated toward zero); `alt` is metres AMSL; `std_dev_horz`, `std_dev_vert` are 0;
//!   `vn, ve, vd` the true NED velocity, m/s;
//! - the position is the simulator's `Location`, integers: degE7 and AMSL centimetres
//!   (`Aircraft::update_position`: `location.alt = static_cast<int32_t>(home.alt -
//!   position.z * 100.0f)`, truncated), so `alt` moves in 1 cm steps and the floats carry the
//!   same integers as `lat_int`/`lon_int` (to f32 precision);
//! - SIMSTATE carries attitude, accelerations and rates as above and `lat`, `lng` as int32
//!   degE7, and no altitude or velocity.
//!
//! SIM_STATE is in no stream set (GCS_MAVLink_Parameters.cpp): it comes only when asked for
//! with MAV_CMD_SET_MESSAGE_INTERVAL (or once with MAV_CMD_REQUEST_MESSAGE). SIMSTATE is in
//! STREAM_EXTRA1 with ATTITUDE, so it follows `MAVn_EXTRA1` (SRn_EXTRA1 before 4.7) too.

use nalgebra::{UnitQuaternion, Vector3};

use super::SimAutopilot;
use crate::geo::Geodetic;
use crate::link::apm::{self, MavMessage};
use crate::sitl::trajectory::{wrap_pi, TruthState};

/// ArduPilot's GRAVITY_MSS, m/s².
pub const GRAVITY_MSS: f64 = 9.80665;

/// The truth of one SIM_STATE as a consumer reads it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimStateTruth {
    /// Position (altitude AMSL, metres).
    pub position: Geodetic,
    /// Velocity, NED m/s.
    pub velocity_ned_mps: Vector3<f64>,
    /// Attitude, body → NED.
    pub attitude: UnitQuaternion<f64>,
    /// Body-frame specific force, m/s² (what an ideal accelerometer reads).
    pub specific_force_mps2: Vector3<f64>,
    /// Body rates (p, q, r), rad/s.
    pub body_rates_rps: Vector3<f64>,
}

impl SimStateTruth {
    /// Read a SIM_STATE as ArduPilot fills it: `lat_int`/`lon_int` when non-zero (the message
    /// spec: 0 means "use the float field"), else the float fields, which ArduPilot fills
    /// with degE7.
    pub fn from_sim_state(m: &apm::SIM_STATE_DATA) -> SimStateTruth {
        let lat_e7 = if m.lat_int != 0 {
            m.lat_int as f64
        } else {
            m.lat as f64
        };
        let lon_e7 = if m.lon_int != 0 {
            m.lon_int as f64
        } else {
            m.lon as f64
        };
        let q = nalgebra::Quaternion::new(m.q1 as f64, m.q2 as f64, m.q3 as f64, m.q4 as f64);
        SimStateTruth {
            position: Geodetic::new(lat_e7 * 1e-7, lon_e7 * 1e-7, m.alt as f64),
            velocity_ned_mps: Vector3::new(m.vn as f64, m.ve as f64, m.vd as f64),
            attitude: UnitQuaternion::from_quaternion(q),
            specific_force_mps2: Vector3::new(m.xacc as f64, m.yacc as f64, m.zacc as f64),
            body_rates_rps: Vector3::new(m.xgyro as f64, m.ygyro as f64, m.zgyro as f64),
        }
    }
}

impl SimStateTruth {
    /// Check that the message carried a usable state: a position inside the WGS84 ranges
    /// ([`Geodetic::validate`]), finite velocity, force and rates, and an attitude (a zero or
    /// non-finite quaternion normalises to NaN). The message names the first bad field.
    pub fn validate(&self) -> Result<(), String> {
        self.position.validate()?;
        let finite = |name: &str, v: &Vector3<f64>| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err(format!("{name} = {v:?} is not finite"))
            }
        };
        finite("velocity", &self.velocity_ned_mps)?;
        finite("acceleration", &self.specific_force_mps2)?;
        finite("gyro", &self.body_rates_rps)?;
        if self.attitude.coords.iter().all(|x| x.is_finite()) {
            Ok(())
        } else {
            Err("the attitude quaternion q1..q4 is zero or not finite".into())
        }
    }
}

/// The attitude quaternion (body → NED) of ZYX Euler angles.
fn attitude(s: &TruthState) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(s.roll_rad, s.pitch_rad, s.yaw_rad)
}

/// Body-frame specific force: the NED acceleration less gravity, rotated into the body.
fn specific_force(s: &TruthState) -> Vector3<f64> {
    attitude(s).inverse() * (s.acceleration_ned_mps2 - Vector3::new(0.0, 0.0, GRAVITY_MSS))
}

/// degE7 as ArduPilot's `(int32_t)(deg*1.0e7)`: truncated toward zero.
fn e7(deg: f64) -> i32 {
    (deg * 1e7) as i32
}

/// Metres AMSL on the simulator's centimetre grid (truncated toward zero, as the int32 cast).
fn cm(alt_m: f64) -> f64 {
    (alt_m * 100.0).trunc() / 100.0
}

/// SIM_STATE for a vehicle in state `s` at `at` (altitude AMSL).
pub fn sim_state_of(s: &TruthState, at: &Geodetic) -> apm::SIM_STATE_DATA {
    let q = attitude(s);
    let a = specific_force(s);
    let w = s.body_rates_rps;
    let v = s.velocity_ned_mps;
    apm::SIM_STATE_DATA {
        q1: q.w as f32,
        q2: q.i as f32,
        q3: q.j as f32,
        q4: q.k as f32,
        roll: s.roll_rad as f32,
        pitch: s.pitch_rad as f32,
        yaw: wrap_pi(s.yaw_rad) as f32,
        xacc: a.x as f32,
        yacc: a.y as f32,
        zacc: a.z as f32,
        xgyro: w.x as f32,
        ygyro: w.y as f32,
        zgyro: w.z as f32,
        lat: e7(at.lat_deg) as f32,
        lon: e7(at.lon_deg) as f32,
        alt: cm(at.alt_m) as f32,
        std_dev_horz: 0.0,
        std_dev_vert: 0.0,
        vn: v.x as f32,
        ve: v.y as f32,
        vd: v.z as f32,
        lat_int: e7(at.lat_deg),
        lon_int: e7(at.lon_deg),
    }
}

/// SIMSTATE for a vehicle in state `s` at `at`.
pub fn simstate_of(s: &TruthState, at: &Geodetic) -> apm::SIMSTATE_DATA {
    let a = specific_force(s);
    let w = s.body_rates_rps;
    apm::SIMSTATE_DATA {
        roll: s.roll_rad as f32,
        pitch: s.pitch_rad as f32,
        yaw: wrap_pi(s.yaw_rad) as f32,
        xacc: a.x as f32,
        yacc: a.y as f32,
        zacc: a.z as f32,
        xgyro: w.x as f32,
        ygyro: w.y as f32,
        zgyro: w.z as f32,
        lat: e7(at.lat_deg),
        lng: e7(at.lon_deg),
    }
}

impl SimAutopilot {
    /// SIM_STATE of the simulated vehicle's truth at vehicle µs `t_us`.
    pub(super) fn sim_state(&self, t_us: u64) -> MavMessage {
        let s = self.truth.truth(t_us as f64 * 1e-6);
        let at = self.site.geodetic(&s.position_ned_m);
        MavMessage::SIM_STATE(sim_state_of(&s, &at))
    }

    /// SIMSTATE of the simulated vehicle's truth at vehicle µs `t_us`.
    pub(super) fn simstate(&self, t_us: u64) -> MavMessage {
        let s = self.truth.truth(t_us as f64 * 1e-6);
        let at = self.site.geodetic(&s.position_ned_m);
        MavMessage::SIMSTATE(simstate_of(&s, &at))
    }
}

#[cfg(test)]
mod tests {
    use super::super::{SIMSTATE, SIM_STATE};
    use super::*;
    use crate::link::apm::{MavCmd, MavResult};
    use crate::link::framing::{FrameEncoder, RawFrame};
    use crate::sitl::scenario::Scenario;
    use crate::sitl::vehicle::{run_offline, Outgoing, SimVehicle};
    use mavlink::Message;

    fn vehicle() -> SimAutopilot {
        SimAutopilot::from_scenario(&Scenario::embedded("short").unwrap()).unwrap()
    }

    fn set_interval(ap: &mut SimAutopilot, t_us: u64, id: u32, interval_us: f32) -> MavResult {
        let msg = MavMessage::COMMAND_LONG(apm::COMMAND_LONG_DATA {
            param1: id as f32,
            param2: interval_us,
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        });
        let frame = RawFrame::from_v2_raw(&FrameEncoder::new().encode(255, 190, &msg, false));
        let mut out = Vec::new();
        ap.receive(t_us, &frame, &msg, &mut out);
        match out.iter().find_map(|o| match &o.message {
            MavMessage::COMMAND_ACK(a) => Some(a.result),
            _ => None,
        }) {
            Some(r) => r,
            None => panic!("no COMMAND_ACK in {out:?}"),
        }
    }

    fn due_of(frames: &[Outgoing], id: u32) -> Vec<u64> {
        frames
            .iter()
            .filter(|o| o.message.message_id() == id)
            .map(|o| o.due_us)
            .collect()
    }

    #[test]
    fn sim_state_is_sent_only_when_requested_and_at_the_requested_rate() {
        let mut ap = vehicle();
        let before = run_offline(&mut ap, 2_000_000);
        assert!(due_of(&before, SIM_STATE).is_empty());
        assert!(due_of(&before, SIMSTATE).is_empty());
        let t0 = 2_000_300;
        assert_eq!(
            set_interval(&mut ap, t0, SIM_STATE, 20_000.0),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(
            set_interval(&mut ap, t0, SIMSTATE, 100_000.0),
            MavResult::MAV_RESULT_ACCEPTED
        );
        let mut out = Vec::new();
        ap.poll(4_000_300, &mut out);
        let want: Vec<u64> = (1..=100).map(|k| t0 + k * 20_000).collect();
        assert_eq!(due_of(&out, SIM_STATE), want);
        assert_eq!(due_of(&out, SIMSTATE).len(), 20);
        // Each carries the truth of its own instant.
        for o in out.iter().filter(|o| o.message.message_id() == SIM_STATE) {
            let MavMessage::SIM_STATE(m) = &o.message else {
                unreachable!()
            };
            let truth = ap.truth(o.due_us as f64 * 1e-6);
            let got = SimStateTruth::from_sim_state(m);
            assert!((got.velocity_ned_mps - truth.velocity_ned_mps).norm() < 1e-4);
        }
        // −1 stops it.
        assert_eq!(
            set_interval(&mut ap, 4_000_300, SIM_STATE, -1.0),
            MavResult::MAV_RESULT_ACCEPTED
        );
        out.clear();
        ap.poll(5_000_000, &mut out);
        assert!(due_of(&out, SIM_STATE).is_empty());
        // SIMSTATE goes on: 4.1003 … 4.9003 s.
        assert_eq!(due_of(&out, SIMSTATE).len(), 9);
    }

    /// A level vehicle heading east (yaw 90°) accelerating north at 1 m/s², climbing 2 m/s.
    fn east_facing(ap: &SimAutopilot) -> TruthState {
        let mut s = ap.truth(5.0);
        (s.roll_rad, s.pitch_rad, s.yaw_rad) = (0.0, 0.0, std::f64::consts::FRAC_PI_2);
        s.acceleration_ned_mps2 = Vector3::new(1.0, 0.0, 0.0);
        s.velocity_ned_mps = Vector3::new(3.0, -4.0, -2.0);
        s.body_rates_rps = Vector3::new(0.1, -0.2, 0.3);
        s
    }

    #[test]
    fn sim_state_fields_are_in_ardupilots_frames_and_units() {
        let ap = vehicle();
        let s = east_facing(&ap);
        // Half-way between degE7 steps and centimetres: truncation and rounding differ here.
        let at = Geodetic::new(-35.363_261_75, 149.165_230_85, 584.257);
        let m = sim_state_of(&s, &at);
        // Body x points east, y south: a northward push is −y; gravity is −z (specific force).
        assert!((m.xacc - 0.0).abs() < 1e-6, "{m:?}");
        assert!((m.yacc + 1.0).abs() < 1e-6, "{m:?}");
        assert!((m.zacc as f64 + GRAVITY_MSS).abs() < 1e-5, "{m:?}");
        // Quaternion w, x, y, z of a 90° yaw.
        let h = std::f32::consts::FRAC_1_SQRT_2;
        for (got, want) in [(m.q1, h), (m.q2, 0.0), (m.q3, 0.0), (m.q4, h)] {
            assert!((got - want).abs() < 1e-6, "{m:?}");
        }
        assert!((m.yaw - std::f32::consts::FRAC_PI_2).abs() < 1e-6);
        // Truncated degE7 ints, and the same degE7 in the float fields (ArduPilot's
        // `state.latitude*1.0e7`); the altitude on the simulator's centimetre grid.
        assert_eq!((m.lat_int, m.lon_int), (-353_632_617, 1_491_652_308));
        assert_eq!((m.lat, m.lon), (m.lat_int as f32, m.lon_int as f32));
        assert_eq!(m.alt, 584.25);
        assert_eq!((m.vn, m.ve, m.vd), (3.0, -4.0, -2.0));
        assert_eq!((m.xgyro, m.ygyro, m.zgyro), (0.1, -0.2, 0.3));
        assert_eq!((m.std_dev_horz, m.std_dev_vert), (0.0, 0.0));
        let ss = simstate_of(&s, &at);
        assert_eq!((ss.lat, ss.lng), (m.lat_int, m.lon_int));
        assert_eq!((ss.xacc, ss.yacc, ss.zacc), (m.xacc, m.yacc, m.zacc));
        assert_eq!((ss.roll, ss.pitch, ss.yaw), (m.roll, m.pitch, m.yaw));
    }

    #[test]
    fn yaw_is_wrapped_like_ardupilots_dcm() {
        let ap = vehicle();
        let mut s = east_facing(&ap);
        s.yaw_rad = 1.5 * std::f64::consts::PI;
        let at = Geodetic::new(0.0, 0.0, 0.0);
        let m = sim_state_of(&s, &at);
        assert!(
            (m.yaw + std::f32::consts::FRAC_PI_2).abs() < 1e-6,
            "{}",
            m.yaw
        );
        assert!((simstate_of(&s, &at).yaw - m.yaw).abs() < 1e-7);
    }

    #[test]
    fn a_consumer_reads_back_the_truth_from_either_latitude_field() {
        let ap = vehicle();
        for t in [0.0, 3.0, 7.5, 12.0] {
            let s = ap.truth(t);
            let at = ap.site.geodetic(&s.position_ned_m);
            let mut m = sim_state_of(&s, &at);
            let exact = crate::geo::LocalNed::new(at);
            let got = SimStateTruth::from_sim_state(&m);
            assert!(exact.ned(&got.position).xy().norm() < 0.02, "t {t}");
            let below = at.alt_m - got.position.alt_m;
            assert!((-1e-4..0.0101).contains(&below), "t {t}: {below} m below");
            let angle = got.attitude.angle_to(&attitude(&s));
            assert!(angle < 1e-5, "t {t}: {angle}");
            // lat_int/lon_int 0: the float fields (degE7 in f32, ≈ 0.3 m steps).
            (m.lat_int, m.lon_int) = (0, 0);
            let coarse = SimStateTruth::from_sim_state(&m);
            assert!(exact.ned(&coarse.position).xy().norm() < 0.6, "t {t}");
        }
    }
}
