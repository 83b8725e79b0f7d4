//! The vehicle as the rest of groundcam sees it: small copyable value types filled by the
//! [`super::autopilot::AutopilotTracker`] and read by the sender and the bridge.

use super::apm::{self, MavAutopilot, MavCmd, MavMessage, MavType};
use super::gnss_monitor::GnssState;

/// The autopilot served.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    pub system: u8,
    pub component: u8,
    pub autopilot: MavAutopilot,
    pub mavtype: MavType,
}

/// A geodetic point: the EKF origin, or the model's site origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeoPoint {
    /// Latitude, degrees (WGS84).
    pub lat_deg: f64,
    /// Longitude, degrees (WGS84).
    pub lon_deg: f64,
    /// Altitude above mean sea level, metres (what GPS_GLOBAL_ORIGIN and
    /// SET_GPS_GLOBAL_ORIGIN carry, in mm).
    pub alt_msl_m: f64,
}

impl GeoPoint {
    /// From GPS_GLOBAL_ORIGIN's degE7 / mm fields.
    pub fn from_origin(o: &apm::GPS_GLOBAL_ORIGIN_DATA) -> GeoPoint {
        GeoPoint {
            lat_deg: o.latitude as f64 * 1e-7,
            lon_deg: o.longitude as f64 * 1e-7,
            alt_msl_m: o.altitude as f64 * 1e-3,
        }
    }
}

/// The vehicle's attitude from its latest ATTITUDE message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Attitude {
    /// Receipt time, monotonic µs.
    pub t_us: u64,
    /// Roll, pitch, yaw, radians (body to NED, as ATTITUDE gives them).
    pub roll: f32,
    pub pitch: f32,
    pub yaw: f32,
    /// Body angular rates p, q, r (ATTITUDE's rollspeed, pitchspeed, yawspeed), rad/s.
    pub rates: [f32; 3],
}

/// Longest time an attitude is carried forward on its body rates, µs.
pub const ATTITUDE_PROPAGATION_MAX_US: i64 = 100_000;

impl Attitude {
    /// Roll, pitch, yaw (radians) at monotonic time `t_us`: this sample carried along its
    /// body rates for at most [`ATTITUDE_PROPAGATION_MAX_US`] either way.
    ///
    /// ATTITUDE streams at 10–50 Hz, so the latest sample is up to 100 ms older than the
    /// frame it is used with; in a turn the vehicle pitches and rolls at up to a radian per
    /// second, a degree or more in that time — and seen within a few degrees of its rotor
    /// plane a quadcopter's area changes by tens of per cent per degree. Training rows get
    /// their attitude interpolated to the frame's time from the log, so the live view must
    /// be at the frame's time too.
    pub fn at(&self, t_us: i64) -> (f64, f64, f64) {
        let dt = (t_us - self.t_us as i64)
            .clamp(-ATTITUDE_PROPAGATION_MAX_US, ATTITUDE_PROPAGATION_MAX_US)
            as f64
            * 1e-6;
        let (phi, theta, psi) = (self.roll as f64, self.pitch as f64, self.yaw as f64);
        let [p, q, r] = self.rates.map(|x| x as f64);
        // Euler-angle rates from body rates (ZYX); cos θ is never near zero for a multirotor
        // in flight, but keep the division finite.
        let (sp, cp) = phi.sin_cos();
        let ct = theta.cos().abs().max(1e-3).copysign(theta.cos());
        let phi_dot = p + (q * sp + r * cp) * theta.sin() / ct;
        let theta_dot = q * cp - r * sp;
        let psi_dot = (q * sp + r * cp) / ct;
        (
            phi + phi_dot * dt,
            theta + theta_dot * dt,
            psi + psi_dot * dt,
        )
    }
}

/// A value with its receipt time (monotonic µs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamped<T> {
    pub t_us: u64,
    pub value: T,
}

/// The vehicle's own position estimate, from its GLOBAL_POSITION_INT.
///
/// With GNSS good this is the EKF's GNSS-aided position; without it, whatever the EKF fuses
/// (dead reckoning, or our own estimates on source set 2). Its altitude stays valid without
/// GNSS when the EKF's height source is the barometer (`EK3_SRCn_POSZ = 1`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehiclePosition {
    /// WGS84 degrees.
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Altitude above mean sea level, metres.
    pub alt_msl_m: f64,
    /// Altitude above home, metres.
    pub relative_alt_m: f64,
    /// Velocity north, east, down, m/s.
    pub vel_ned_mps: [f64; 3],
}

impl VehiclePosition {
    /// From GLOBAL_POSITION_INT's degE7 / mm / cm/s fields.
    pub fn from_global(g: &apm::GLOBAL_POSITION_INT_DATA) -> VehiclePosition {
        VehiclePosition {
            lat_deg: g.lat as f64 * 1e-7,
            lon_deg: g.lon as f64 * 1e-7,
            alt_msl_m: g.alt as f64 * 1e-3,
            relative_alt_m: g.relative_alt as f64 * 1e-3,
            vel_ned_mps: [g.vx, g.vy, g.vz].map(|v| v as f64 * 0.01),
        }
    }
}

/// What the camera pipeline needs to know about the vehicle, as one small copyable snapshot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleView {
    pub target: Option<Target>,
    pub attitude: Option<Attitude>,
    /// The EKF origin (positions sent are NED relative to it); `None` until received.
    pub origin: Option<GeoPoint>,
    /// GNSS quality as the monitor judges it.
    pub gnss: GnssState,
    /// Bumped on every reboot and origin change: the sender bumps `reset_counter` on it.
    pub reset_epoch: u32,
    /// Reboots detected.
    pub reboots: u32,
    /// Monotonic µs of the target's last HEARTBEAT.
    pub last_heartbeat_us: Option<u64>,
    /// The vehicle's latest position estimate (GLOBAL_POSITION_INT).
    pub position: Option<Stamped<VehiclePosition>>,
    /// Its latest position estimate received while GNSS was good and passing every check:
    /// the last position known independently of the camera.
    pub last_good_position: Option<Stamped<VehiclePosition>>,
    /// The receiver's horizontal and vertical accuracy (GPS_RAW_INT h_acc, v_acc, metres)
    /// when that position was taken, where it reports them.
    pub last_good_accuracy_m: Option<(f64, f64)>,
    /// The EKF may be on its vision source set: a switch to it was sent and the switch back
    /// to the GNSS set has not been acknowledged (estimates must keep flowing until then).
    pub ekf_may_use_vision: bool,
}

impl Default for VehicleView {
    fn default() -> Self {
        VehicleView {
            target: None,
            attitude: None,
            origin: None,
            gnss: GnssState::Unknown,
            reset_epoch: 0,
            reboots: 0,
            last_heartbeat_us: None,
            position: None,
            last_good_position: None,
            last_good_accuracy_m: None,
            ekf_may_use_vision: false,
        }
    }
}

/// A COMMAND_LONG to `target`.
pub fn command_long(target: &Target, command: MavCmd, params: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(apm::COMMAND_LONG_DATA {
        param1: params[0],
        param2: params[1],
        param3: params[2],
        param4: params[3],
        param5: params[4],
        param6: params[5],
        param7: params[6],
        command,
        target_system: target.system,
        target_component: target.component,
        confirmation: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn att(roll: f32, pitch: f32, rates: [f32; 3]) -> Attitude {
        Attitude {
            t_us: 1_000_000,
            roll,
            pitch,
            yaw: 0.5,
            rates,
        }
    }

    #[test]
    fn attitude_is_carried_to_the_frame_time_on_its_body_rates() {
        // Level, pitching up at 1 rad/s: 40 ms later the pitch is 0.04 rad higher.
        let (r, p, y) = att(0.0, 0.1, [0.0, 1.0, 0.0]).at(1_040_000);
        assert!(r.abs() < 1e-9 && (p - 0.14).abs() < 1e-6 && (y - 0.5).abs() < 1e-9);
        // Rolled 90°: a body pitch rate turns the heading, not the pitch.
        let a = att(std::f32::consts::FRAC_PI_2, 0.0, [0.0, 1.0, 0.0]);
        let (_, p, y) = a.at(1_040_000);
        assert!(p.abs() < 1e-6 && (y - 0.54).abs() < 1e-6, "{p} {y}");
        // Never carried further than 100 ms, either way.
        let (_, p, _) = att(0.0, 0.1, [0.0, 1.0, 0.0]).at(3_000_000);
        assert!((p - 0.2).abs() < 1e-6, "{p}");
        let (_, p, _) = att(0.0, 0.1, [0.0, 1.0, 0.0]).at(0);
        assert!((p - 0.0).abs() < 1e-6, "{p}");
        // At its own time it is the sample.
        let (r, p, y) = att(0.2, -0.1, [1.0, 1.0, 1.0]).at(1_000_000);
        assert!((r - 0.2).abs() < 1e-7 && (p + 0.1).abs() < 1e-7 && (y - 0.5).abs() < 1e-9);
    }
}
