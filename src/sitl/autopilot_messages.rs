//! The telemetry a [`SimAutopilot`] sends, built for one instant from the truth: what each
//! field means and how ArduPilot fills it, and the sensor and EKF noise on top.

use super::{SimAutopilot, ATTITUDE, GPS_RAW_INT};
use crate::link::apm::{self, EkfStatusFlags, MavMessage};
use crate::sitl::gnss::{degrade_gps_raw, healthy_ekf_flags, outage_at, HeldFix};
use crate::sitl::noise::white;
use crate::sitl::trajectory::{wrap_pi, Phase};
use nalgebra::Vector3;

impl SimAutopilot {
    pub(super) fn heartbeat(&self, t_s: f64) -> MavMessage {
        use apm::MavModeFlag as F;
        let armed = (0.0..self.truth.duration_s()).contains(&t_s);
        let landing = self.truth.truth(t_s).phase == Phase::Approach;
        let mut base = F::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | F::MAV_MODE_FLAG_STABILIZE_ENABLED;
        // ArduCopter flags AUTO (and the other navigation modes) as guided; LAND is not.
        let mode = if landing {
            apm::CopterMode::COPTER_MODE_LAND
        } else {
            base |= F::MAV_MODE_FLAG_GUIDED_ENABLED;
            apm::CopterMode::COPTER_MODE_AUTO
        };
        if armed {
            base |= F::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
            custom_mode: mode as u32,
            mavtype: apm::MavType::MAV_TYPE_QUADROTOR,
            autopilot: apm::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: base,
            system_status: if armed {
                apm::MavState::MAV_STATE_ACTIVE
            } else {
                apm::MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        })
    }

    pub(super) fn gps_raw(&mut self, t_us: u64) -> Option<MavMessage> {
        let t_s = t_us as f64 * 1e-6;
        let outage = outage_at(&self.cfg.outages, t_s).map(|(o, since)| (o.profile.clone(), since));
        if let Some((p, _)) = &outage {
            if p.silent {
                return None;
            }
            // No receiver at all: ArduPilot sends GPS_RAW_INT at 1 Hz only.
            if p.fix_type == 0 && self.last_gps_us.is_some_and(|l| t_us < l + 1_000_000) {
                return None;
            }
        }
        let truth = self.truth.truth(t_s);
        let q = self.cfg.gnss.clone();
        let noise = white(self.cfg.seed, GPS_RAW_INT as u64, t_us).component_mul(&Vector3::new(
            q.position_noise_m,
            q.position_noise_m,
            q.altitude_noise_m,
        ));
        // A degraded fix that still reports positions wanders with its accuracy.
        let wander = match &outage {
            Some((p, since)) if !p.holds_position() => {
                self.gps_wander.at(t_us) * (p.accuracy_m(*since).0 / 2.0)
            }
            _ => Vector3::zeros(),
        };
        self.last_gps_us = Some(t_us);
        let g = self.site.geodetic(&(truth.position_ned_m + noise + wander));
        let v = truth.velocity_ned_mps;
        let speed = v.xy().norm();
        let alt = (g.alt_m * 1e3).round() as i32;
        let sats_wander = (1.3 * (t_s * std::f64::consts::TAU / 47.0).sin()).round() as i32;
        let mut m = apm::GPS_RAW_INT_DATA {
            time_usec: self.time_boot_us(t_us),
            lat: (g.lat_deg * 1e7).round() as i32,
            lon: (g.lon_deg * 1e7).round() as i32,
            alt,
            eph: (q.hdop * 100.0).round() as u16,
            epv: (q.vdop * 100.0).round() as u16,
            vel: (speed * 100.0).round().min(65_534.0) as u16,
            cog: centidegrees(v.y.atan2(v.x)),
            fix_type: crate::sitl::gnss::fix_type(q.fix_type),
            satellites_visible: (q.satellites as i32 + sats_wander).clamp(0, 254) as u8,
            alt_ellipsoid: alt + (self.cfg.geoid_separation_m * 1e3).round() as i32,
            h_acc: (q.h_acc_m * 1e3).round() as u32,
            v_acc: (q.v_acc_m * 1e3).round() as u32,
            vel_acc: (q.vel_acc_mps * 1e3).round() as u32,
            hdg_acc: 0,
            yaw: 0,
        };
        match &outage {
            Some((p, since)) => degrade_gps_raw(&mut m, p, *since, self.held.as_ref()),
            None => {
                self.held = Some(HeldFix {
                    lat: m.lat,
                    lon: m.lon,
                    alt: m.alt,
                    alt_ellipsoid: m.alt_ellipsoid,
                    time_usec: m.time_usec,
                })
            }
        }
        Some(MavMessage::GPS_RAW_INT(m))
    }

    /// The GNSS-aided EKF's position error (correlated noise) while it navigates on RTK.
    fn ekf_error(&mut self, t_us: u64) -> Vector3<f64> {
        self.ekf_noise.at(t_us)
    }

    pub(super) fn global_position(&mut self, t_us: u64) -> MavMessage {
        let t_s = t_us as f64 * 1e-6;
        let truth = self.truth.truth(t_s);
        let (p, v) = if self.ekf_drives_estimate(t_us) {
            // GCS_Common.cpp:6026-6045: the AHRS (EKF) location and velocity, stale or not.
            self.ekf.output(t_us, &mut self.sensors)
        } else {
            (
                truth.position_ned_m + self.ekf_error(t_us),
                truth.velocity_ned_mps,
            )
        };
        let g = self.site.geodetic(&p);
        let cm = |x: f64| (x * 100.0).round().clamp(-32_767.0, 32_767.0) as i16;
        MavMessage::GLOBAL_POSITION_INT(apm::GLOBAL_POSITION_INT_DATA {
            time_boot_ms: self.time_boot_ms(t_us),
            lat: (g.lat_deg * 1e7).round() as i32,
            lon: (g.lon_deg * 1e7).round() as i32,
            alt: (g.alt_m * 1e3).round() as i32,
            relative_alt: ((g.alt_m - self.home.alt_m) * 1e3).round() as i32,
            vx: cm(v.x),
            vy: cm(v.y),
            vz: cm(v.z),
            hdg: centidegrees(truth.yaw_rad),
        })
    }

    pub(super) fn attitude(&mut self, t_us: u64) -> MavMessage {
        let s = self.truth.truth(t_us as f64 * 1e-6);
        let n = self.cfg.autopilot.attitude_noise_rad;
        let w = white(self.cfg.seed, ATTITUDE as u64, t_us) * n;
        let (dr, dp, dy) = (w.x, w.y, w.z);
        MavMessage::ATTITUDE(apm::ATTITUDE_DATA {
            time_boot_ms: self.time_boot_ms(t_us),
            roll: (s.roll_rad + dr) as f32,
            pitch: (s.pitch_rad + dp) as f32,
            yaw: wrap_pi(s.yaw_rad + dy) as f32,
            rollspeed: s.body_rates_rps.x as f32,
            pitchspeed: s.body_rates_rps.y as f32,
            yawspeed: s.body_rates_rps.z as f32,
        })
    }

    pub(super) fn ekf_status(&self) -> MavMessage {
        // The model's flags (AP_NavEKF3_Control.cpp:760-790) and test ratios
        // (AP_NavEKF3_Outputs.cpp:493-505, sent by send_status_report).
        let st = self.ekf.status();
        let mut flags = healthy_ekf_flags();
        if !st.horiz_pos_abs {
            flags.remove(
                EkfStatusFlags::EKF_POS_HORIZ_ABS
                    | EkfStatusFlags::EKF_PRED_POS_HORIZ_ABS
                    | EkfStatusFlags::EKF_POS_HORIZ_REL
                    | EkfStatusFlags::EKF_PRED_POS_HORIZ_REL,
            );
        }
        if !st.horiz_vel {
            flags.remove(EkfStatusFlags::EKF_VELOCITY_HORIZ);
        }
        if st.const_pos_mode {
            flags.insert(EkfStatusFlags::EKF_CONST_POS_MODE);
        }
        if st.gps_glitching {
            flags.insert(EkfStatusFlags::EKF_GPS_GLITCHING);
        }
        let mut e = apm::EKF_STATUS_REPORT_DATA {
            velocity_variance: st.vel_variance as f32,
            pos_horiz_variance: st.pos_variance as f32,
            pos_vert_variance: 0.02,
            compass_variance: 0.03,
            terrain_alt_variance: 0.0,
            flags,
            airspeed_variance: 0.0,
        };
        if self.origin.is_none() {
            // No origin, no absolute position: the EKF holds a constant position.
            e.flags = EkfStatusFlags::EKF_ATTITUDE
                | EkfStatusFlags::EKF_VELOCITY_VERT
                | EkfStatusFlags::EKF_POS_VERT_ABS
                | EkfStatusFlags::EKF_CONST_POS_MODE;
        }
        MavMessage::EKF_STATUS_REPORT(e)
    }
}

fn centidegrees(rad: f64) -> u16 {
    ((rad.to_degrees().rem_euclid(360.0) * 100.0).round() as u32 % 36_000) as u16
}
