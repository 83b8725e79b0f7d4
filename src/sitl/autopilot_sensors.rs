//! The simulated vehicle's own sensors as its EKF reads them ([`Ekf3Inputs`]): accelerometer,
//! GNSS receiver and barometer, each the truth plus seeded noise, a pure function of time.
//!
//! - Accelerometer: the trajectory's acceleration plus a Gauss–Markov bias (standing for the
//!   accelerometer bias and the tilt error that leaks gravity into the horizontal) and white
//!   noise per EKF step: what makes dead reckoning between fixes drift.
//! - Receiver: what GPS_RAW_INT reports, at the receiver's own rate (GPS_RATE_MS): RTK outside
//!   outages; inside, silent, without a 3D fix (nothing reaches the EKF's checks), or a degraded
//!   3D fix whose position wanders with its reported accuracy.
//! - Barometer: the true height plus slow noise.

use std::sync::Arc;

use nalgebra::Vector3;

use super::autopilot::GPS_RAW_INT;
use super::ekf3_model::{Ekf3Inputs, Ekf3Params, GpsFix, GpsReading};
use super::gnss::{outage_at, GnssOutage, ReceiverQuality};
use super::noise::{white, GaussMarkov};
use super::trajectory::TruthSource;

const IMU_STREAM: u64 = 0x1a0;
const IMU_BIAS_STREAM: u64 = 0x1a1;
const BARO_STREAM: u64 = 0x1a2;
/// The receiver's own noise stream for the EKF's reports (GPS_RAW_INT uses its message id).
const GPS_EKF_STREAM: u64 = 0x1a3;

/// The sensors of one simulated vehicle.
pub struct SimSensors {
    truth: Arc<dyn TruthSource>,
    seed: u64,
    outages: Vec<GnssOutage>,
    gnss: ReceiverQuality,
    imu_noise_mps2: f64,
    imu_bias: GaussMarkov,
    baro: GaussMarkov,
    /// The same wander GPS_RAW_INT shows (same seed and stream).
    gps_wander: GaussMarkov,
}

impl SimSensors {
    pub fn new(
        truth: Arc<dyn TruthSource>,
        seed: u64,
        outages: Vec<GnssOutage>,
        gnss: ReceiverQuality,
        p: &Ekf3Params,
    ) -> SimSensors {
        SimSensors {
            truth,
            seed,
            outages,
            gnss,
            imu_noise_mps2: p.imu_noise_mps2,
            imu_bias: GaussMarkov::new(
                seed,
                IMU_BIAS_STREAM,
                Vector3::repeat(p.imu_bias_mps2),
                p.imu_bias_time_s,
                1_000_000,
            ),
            baro: GaussMarkov::new(
                seed,
                BARO_STREAM,
                Vector3::repeat(p.baro_noise_m),
                5.0,
                200_000,
            ),
            gps_wander: GaussMarkov::new(
                seed,
                GPS_RAW_INT as u64 + 1000,
                Vector3::new(1.0, 1.0, 1.5),
                5.0,
                200_000,
            ),
        }
    }
}

impl Ekf3Inputs for SimSensors {
    fn accel(&mut self, t_us: u64) -> Vector3<f64> {
        self.truth.truth(t_us as f64 * 1e-6).acceleration_ned_mps2
            + self.imu_bias.at(t_us)
            + white(self.seed, IMU_STREAM, t_us) * self.imu_noise_mps2
    }

    fn gps(&mut self, t_us: u64) -> GpsReading {
        let t_s = t_us as f64 * 1e-6;
        let q = &self.gnss;
        let (fix, h_acc, v_acc, s_acc, wander) = match outage_at(&self.outages, t_s) {
            Some((o, _)) if o.profile.silent => return GpsReading::Silent,
            Some((o, since)) => {
                let (h, v) = o.profile.accuracy_m(since);
                let w = self.gps_wander.at(t_us) * (h / 2.0);
                (o.profile.fix_type, h, v, o.profile.vel_acc_mps, w)
            }
            None => (
                q.fix_type,
                q.h_acc_m,
                q.v_acc_m,
                q.vel_acc_mps,
                Vector3::zeros(),
            ),
        };
        if fix < 3 {
            return GpsReading::NoFix;
        }
        let s = self.truth.truth(t_s);
        let n = white(self.seed, GPS_EKF_STREAM, t_us);
        let noise = Vector3::new(
            q.position_noise_m * n.x,
            q.position_noise_m * n.y,
            q.altitude_noise_m * n.z,
        );
        let vn = white(self.seed, GPS_EKF_STREAM + 1, t_us) * s_acc.min(1.0) * 0.5;
        GpsReading::Fix(GpsFix {
            position: s.position_ned_m + noise + wander,
            velocity: s.velocity_ned_mps + vn,
            h_acc_m: h_acc,
            v_acc_m: v_acc,
            speed_acc_mps: s_acc,
        })
    }

    fn baro_down(&mut self, t_us: u64) -> f64 {
        self.truth.truth(t_us as f64 * 1e-6).position_ned_m.z + self.baro.at(t_us).z
    }
}
