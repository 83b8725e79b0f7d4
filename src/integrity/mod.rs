//! Integrity: the stage between the regressor and the sender that asks "can this be the
//! drone?" before anything reaches the EKF.
//!
//! A GNSS-denied landing aid is only as good as its worst estimate: ArduPilot fuses what it
//! is sent within its innovation gate, and after a source switch or a `reset_counter` change
//! it resets its position to the next sample without any gate (AP_NavEKF3_PosVelFusion.cpp,
//! `SelectVelPosFusion` → `ResetPositionNE`). The bridge is the only safety net, so:
//!
//! - [`gate`]: each estimate is checked against physics (what a multirotor can fly, the
//!   vehicle's own barometric height, the blob's size against its range, the trained
//!   volume) and against where the drone is known to be ([`reference`]); a new track earns
//!   trust before anything is sent;
//! - [`image_prior`]: the same knowledge projected into the image, so the tracker chooses the
//!   blob that can be the drone and the background does not learn a drone that holds still.
//!
//! Pure: time and the vehicle's state come with the inputs.

pub mod gate;
pub mod image_prior;
pub mod reference;
pub mod settings;

pub use gate::{GateContext, GateInput, HeightFix, IntegrityGate, Refusal, RefusalCounts, Verdict};
pub use reference::{Kinematics, Prediction, Reference, ReferenceKind};
pub use settings::IntegritySettings;

use nalgebra::Vector3;

use crate::geo::{Geodetic, LocalNed};
use crate::link::settings::GnssSettings;
use crate::link::vehicle::{Stamped, VehiclePosition, VehicleView};
use crate::regress::{Estimate, Model, Observation, PointModel};

/// Least σ of the vehicle's GNSS-aided position, metres: its EKF's own noise on top of a
/// receiver (RTK) that reports centimetres.
const GNSS_SIGMA_FLOOR_M: f64 = 0.1;
/// Velocity σ of a GNSS-aided velocity estimate, m/s.
const GNSS_VELOCITY_SIGMA_MPS: f64 = 0.5;
/// Velocity σ of the vehicle's estimate without GNSS, m/s.
const VEHICLE_VELOCITY_SIGMA_MPS: f64 = 1.0;

fn site_ned(site: &LocalNed, p: &VehiclePosition) -> Vector3<f64> {
    site.ned(&Geodetic::new(p.lat_deg, p.lon_deg, p.alt_msl_m))
}

fn reference(
    site: &LocalNed,
    p: &Stamped<VehiclePosition>,
    sigma_m: Vector3<f64>,
    velocity_sigma_mps: f64,
    kind: ReferenceKind,
) -> Reference {
    Reference {
        t_us: p.t_us as i64,
        position: site_ned(site, &p.value),
        velocity: Vector3::from(p.value.vel_ned_mps),
        sigma_m,
        velocity_sigma_mps: Vector3::repeat(velocity_sigma_mps),
        kind,
    }
}

/// What the vehicle says about where it is, in the model's site frame `site`.
///
/// The last position while GNSS was good carries the accuracy its receiver reported then, or
/// where it reports none the accuracy the GNSS checks let through (`gnss.max_h_acc_m`,
/// `gnss.max_v_acc_m`: a fix judged good may be that far off); the vehicle's own estimate without GNSS carries `ekf_sigma_m` horizontally and the height
/// σ vertically (a barometric height stays good).
pub fn context(
    view: &VehicleView,
    site: &LocalNed,
    s: &IntegritySettings,
    gnss: &GnssSettings,
) -> GateContext {
    let anchor = view.last_good_position.map(|p| {
        let (h, v) = view
            .last_good_accuracy_m
            .unwrap_or((gnss.max_h_acc_m, gnss.max_v_acc_m));
        let (h, v) = (h.max(GNSS_SIGMA_FLOOR_M), v.max(GNSS_SIGMA_FLOOR_M));
        reference(
            site,
            &p,
            Vector3::new(h, h, v),
            GNSS_VELOCITY_SIGMA_MPS,
            ReferenceKind::Gnss,
        )
    });
    GateContext {
        height: view.position.map(|p| HeightFix {
            t_us: p.t_us as i64,
            down_m: site_ned(site, &p.value).z,
        }),
        gnss: anchor,
        vehicle: view.position.map(|p| {
            // Dead reckoning since the last good fix, or nothing known of it.
            let horizontal = anchor.map_or(s.ekf_sigma_m, |a| {
                let since = (p.t_us as i64 - a.t_us).max(0) as f64 * 1e-6;
                (a.sigma_m.x + s.ekf_drift_mps * since).min(s.ekf_sigma_m)
            });
            reference(
                site,
                &p,
                Vector3::new(horizontal, horizontal, s.height_sigma_m),
                VEHICLE_VELOCITY_SIGMA_MPS,
                ReferenceKind::Vehicle,
            )
        }),
    }
}

/// The estimate `est` of blob `obs` (track `track`, captured at `t_us`) as the gate judges
/// it, with the size and volume facts the model can give.
pub fn input(model: &Model, t_us: i64, track: u64, obs: &Observation, est: &Estimate) -> GateInput {
    let mut x = GateInput {
        t_us,
        track,
        position: est.ned,
        sigma_m: est.sigma,
        size: None,
        outside_volume_m: None,
    };
    if let PointModel::Best(b) = &model.point {
        let cues = b.range_cues(obs);
        let (ln_size, sd) = cues.fused;
        let range = (est.ned - b.camera.centre).norm();
        if ln_size.is_finite() && sd.is_finite() && range > 0.0 {
            x.size = Some(gate::SizeFit {
                ln_range_size: ln_size,
                sigma_ln: sd,
                sigma_ln_drone: cues.plain_sd,
                cue_chi2: cues.agreement.0,
                cue_dof: cues.agreement.1,
                ln_range_estimate: range.ln(),
                camera_m: b.camera.centre,
            });
        }
        x.outside_volume_m = b.training_volume().map(|(lo, hi)| {
            let d = Vector3::from_fn(|k, _| (lo[k] - est.ned[k]).max(est.ned[k] - hi[k]).max(0.0));
            d.norm()
        });
    }
    x
}
