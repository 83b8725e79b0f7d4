//! EKF3's measurement selection, gates, resets and timeouts for [`Ekf3Model`]: the parts of
//! `SelectVelPosFusion`, `FuseVelPosNED`, `setAidingMode`, `calcGpsGoodForFlight` and Copter's
//! `ekf_check` the model keeps (file and line cited at each).

use nalgebra::Vector3;

use super::{source, Aiding, Ekf3Model, ExtNavSample, GpsFix, ResetCause, STEP_US};

impl Ekf3Model {
    /// setAidingMode's AID_ABSOLUTE checks (Control.cpp:317-400).
    pub(super) fn control_modes(&mut self, t: u64) {
        if self.aiding != Aiding::Absolute {
            return;
        }
        let since = |u: u64| t.saturating_sub(u);
        let min_test = 7_000_000;
        let pos_used = since(self.last_pos_pass_us) <= min_test;
        let vel_used = since(self.last_vel_pass_us) <= min_test;
        let vel_aiding = pos_used || vel_used;
        if !pos_used && !vel_used && since(self.last_pos_pass_us) > 15_000_000 {
            self.aiding = Aiding::None;
            self.pos_timeout = true;
            self.last_known = self.position();
            self.log.aiding_stopped_us.push(t);
            return;
        }
        if !pos_used {
            let max_loss = if vel_aiding { 10_000_000 } else { 7_000_000 };
            if since(self.last_pos_pass_us) > max_loss && !self.pos_timeout {
                self.pos_timeout = true;
                self.log.pos_timeouts_us.push(t);
            }
        }
    }

    /// calcGpsGoodForFlight (VehicleStatus.cpp:241-317), run on a report with a 3D fix.
    pub(super) fn gps_good_for_flight(&mut self, t: u64, s_acc: f64) {
        let dt = self
            .last_gps_check_us
            .map_or(0.0, |l| t.saturating_sub(l) as f64 * 1e-6);
        self.last_gps_check_us = Some(t);
        let alpha2 = (dt / 10.0).clamp(0.0, 1.0);
        self.s_acc_1 = (0.2 * s_acc + 0.8 * self.s_acc_1).clamp(0.0, 10.0);
        self.s_acc_2 = self.s_acc_1.max((1.0 - alpha2) * self.s_acc_2);
        if self.s_acc_2 > 1.5 {
            self.gps_spd_acc_pass = false;
        } else if self.s_acc_2 < 1.0 {
            self.gps_spd_acc_pass = true;
        }
        if self.vel_test_ratio < 1.0 && self.pos_test_ratio < 1.0 {
            self.gps_innov_pass_us = t;
        } else if self.vel_test_ratio > 0.7 || self.pos_test_ratio > 0.7 {
            self.gps_innov_fail_us = t;
        }
        if t.saturating_sub(self.gps_innov_pass_us) > 1_000_000 {
            self.gps_innov_pass = false;
        } else if t.saturating_sub(self.gps_innov_fail_us) > 10_000_000 {
            self.gps_innov_pass = true;
        }
        self.gps_accuracy_good = self.gps_spd_acc_pass && self.gps_innov_pass;
    }

    /// SelectVelPosFusion (PosVelFusion.cpp:546-641) and the horizontal part of FuseVelPosNED.
    pub(super) fn select_fusion(&mut self, t: u64, gps: Option<GpsFix>, ext: Option<ExtNavSample>) {
        let posxy = self.posxy_source();
        if posxy != self.posxy_last {
            self.posxy_source_reset = posxy != source::NONE;
            self.posxy_last = posxy;
        }
        if self.aiding == Aiding::None {
            // readyToUseExtNav / readyToUseGPS (Control.cpp:470-501): back to AID_ABSOLUTE with
            // a reset to the source.
            let pos = match (posxy, ext, gps) {
                (source::EXTNAV, Some(e), _) => Some(e.position),
                (source::GPS, _, Some(g)) if self.gps_accuracy_good => Some(g.position),
                _ => None,
            };
            if let Some(p) = pos {
                self.aiding = Aiding::Absolute;
                self.pos_timeout = false;
                self.last_pos_pass_us = t;
                self.reset_ne(&p, ResetCause::AidingResumed);
                self.posxy_source_reset = false;
            } else if t % 100_000 < STEP_US {
                // Constant position mode: the last known position as a measurement
                // (PosVelFusion.cpp:673-678), with the GPS position noise.
                let r = self.p.ek3_posne_m_nse.powi(2);
                for k in 0..2 {
                    self.update(k, 0, self.last_known[k], r);
                }
            }
            return;
        }
        if let Some(e) = ext {
            if e.yaw_stored && self.p.set(self.active_set).yaw == source::EXTNAV {
                self.log.yaw_fused += 1;
                self.log.yaw_fused_max_error_rad =
                    self.log.yaw_fused_max_error_rad.max(e.yaw_error_rad.abs());
            }
        }
        let use_gps_vel = self.p.use_vel_xy_source(source::GPS, self.active_set);
        match (posxy, gps, ext) {
            (source::GPS, Some(g), _) => {
                if self.posxy_source_reset {
                    self.posxy_source_reset = false;
                    self.reset_ne(&g.position, ResetCause::SourceToGps);
                }
                if use_gps_vel {
                    self.fuse_velocity(t, &g);
                }
                if self.p.use_vel_z_source(source::GPS, self.active_set) {
                    // fuseVelVertData (PosVelFusion.cpp:563), GPS speed accuracy floored at
                    // EK3_VELD_M_NSE.
                    let r = g.speed_acc_mps.clamp(self.p.ek3_veld_m_nse, 50.0).powi(2);
                    let inn = g.velocity.z - self.x[2][1];
                    let gate = (0.01 * self.p.ek3_vel_i_gate).max(1.0).powi(2);
                    if inn * inn < gate * (self.cov[2][(1, 1)] + r) {
                        self.update(2, 1, g.velocity.z, r);
                    }
                }
                let r = g.h_acc_m.clamp(self.p.ek3_posne_m_nse, 100.0).powi(2);
                let passed = self.fuse_position(t, &g.position, r);
                self.log.gps_rejected += (!passed) as u64;
            }
            (source::EXTNAV, _, Some(e)) => {
                if e.pos_reset || self.posxy_source_reset {
                    let cause = if self.posxy_source_reset {
                        ResetCause::SourceToExtNav
                    } else {
                        ResetCause::ResetCounter
                    };
                    self.posxy_source_reset = false;
                    self.reset_ne(&e.position, cause);
                    if self.p.set(self.active_set).posz == source::EXTNAV {
                        self.reset_d(e.position.z);
                    }
                }
                let r = e.pos_err.clamp(0.01, 100.0).powi(2);
                if self.fuse_position(t, &e.position, r) {
                    self.log.extnav_fused += 1;
                } else {
                    self.log.extnav_rejected_us.push(t);
                }
            }
            _ => {}
        }
    }

    pub(super) fn fuse_velocity(&mut self, t: u64, g: &GpsFix) {
        let r = g.speed_acc_mps.clamp(self.p.ek3_velne_m_nse, 50.0).powi(2);
        let gate = (0.01 * self.p.ek3_vel_i_gate).max(1.0).powi(2);
        let (inn, var): (Vec<f64>, Vec<f64>) = (0..2)
            .map(|k| (g.velocity[k] - self.x[k][1], self.cov[k][(1, 1)] + r))
            .unzip();
        self.vel_test_ratio = (inn[0].powi(2) + inn[1].powi(2)) / (gate * (var[0] + var[1]));
        if self.vel_test_ratio < 1.0 {
            self.last_vel_pass_us = t;
            for k in 0..2 {
                self.update(k, 1, g.velocity[k], r);
            }
        }
    }

    /// The horizontal position test and fusion (PosVelFusion.cpp:812-857); true when it passed.
    pub(super) fn fuse_position(&mut self, t: u64, z: &Vector3<f64>, r: f64) -> bool {
        // velAiding as setAidingMode last judged it (Control.cpp:339-347).
        let vel_aiding = t.saturating_sub(self.last_pos_pass_us) <= 7_000_000
            || t.saturating_sub(self.last_vel_pass_us) <= 7_000_000;
        let gate = (0.01 * self.p.ek3_pos_i_gate).max(1.0).powi(2);
        let inn = [z.x - self.x[0][0], z.y - self.x[1][0]];
        let mut var = [self.cov[0][(0, 0)] + r, self.cov[1][(0, 0)] + r];
        self.pos_test_ratio = (inn[0].powi(2) + inn[1].powi(2)) / (gate * (var[0] + var[1]));
        let mut passed = false;
        if self.pos_test_ratio < 1.0 {
            passed = true;
        } else if self.p.ek3_glitch_rad <= 0.0 {
            // Clipped: the innovation variance grows to a test ratio of 1.
            var = var.map(|v| v * self.pos_test_ratio);
            passed = true;
        }
        if passed {
            self.last_pos_pass_us = t;
        }
        if !(passed || self.pos_timeout) {
            return false;
        }
        let glitch2 = self.p.ek3_glitch_rad.powi(2);
        let too_large =
            self.p.ek3_glitch_rad > 0.0 && self.cov[0][(0, 0)] + self.cov[1][(0, 0)] > glitch2;
        if (self.pos_timeout || too_large) && (!vel_aiding || self.gps_accuracy_good) {
            // ResetPosition(DEFAULT): fresh GPS first, else this ExtNav sample (:131-163).
            let gps_fresh = self
                .last_gps_received_us
                .is_some_and(|g| t.saturating_sub(g) < 250_000);
            let to = match (gps_fresh, self.latest_gps) {
                (true, Some(g)) => g.position,
                _ => *z,
            };
            self.reset_ne(&to, ResetCause::Timeout);
            for k in 0..2 {
                self.cov[k].row_mut(0).fill(0.0);
                self.cov[k].column_mut(0).fill(0.0);
                self.cov[k][(0, 0)] = (0.5 * self.p.ek3_glitch_rad).powi(2);
            }
            self.pos_timeout = false;
            self.pos_test_ratio = 0.0;
            self.last_pos_pass_us = t;
            return true;
        }
        for (k, &v) in var.iter().enumerate() {
            // Sequential scalar fusion with the (possibly inflated) innovation variance.
            let r_k = v - self.cov[k][(0, 0)];
            self.update(k, 0, z[k], r_k);
        }
        passed
    }

    /// Height from the active source (selectHeightForFusion), 5σ-gated; ExtNav height falls
    /// back to baro 500 ms after the last sample (PosVelFusion.cpp:1211, :1288-1326).
    pub(super) fn fuse_height(
        &mut self,
        t: u64,
        baro: Option<f64>,
        gps: Option<GpsFix>,
        ext: Option<ExtNavSample>,
    ) {
        let posz = self.p.set(self.active_set).posz;
        let ext_fresh = self
            .last_extnav_meas_us
            .is_some_and(|m| t.saturating_sub(m) < 500_000);
        let (z, r) = match posz {
            source::EXTNAV if ext_fresh => match ext {
                Some(e) => (e.position.z, e.pos_err.clamp(0.1, 10.0).powi(2)),
                None => return,
            },
            source::GPS => match gps {
                Some(g) => (
                    g.position.z,
                    g.v_acc_m.max(1.5 * self.p.ek3_posne_m_nse).powi(2),
                ),
                None => return,
            },
            _ => match baro {
                Some(b) => (b, self.p.ek3_alt_m_nse.powi(2)),
                None => return,
            },
        };
        let gate = (0.01 * self.p.ek3_hgt_i_gate).max(1.0).powi(2);
        let inn = z - self.x[2][0];
        if inn * inn < gate * (self.cov[2][(0, 0)] + r) {
            self.update(2, 0, z, r);
        }
    }

    /// Copter's ekf_check at 10 Hz: 10 failing iterations raise the failsafe.
    pub(super) fn ekf_check(&mut self, t: u64) {
        let has_position = self.aiding == Aiding::Absolute && !self.pos_timeout;
        if !has_position {
            if !self.failsafe {
                self.fail_count += 1;
                if self.fail_count >= 10 {
                    self.failsafe = true;
                    self.log.failsafes_us.push(t);
                }
            }
        } else if self.fail_count > 0 {
            self.fail_count -= 1;
            if self.fail_count == 0 {
                self.failsafe = false;
            }
        }
    }
}
