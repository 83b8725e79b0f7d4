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

/// Largest unseen share the widening believes: beyond it the silhouette is mostly unseen and
/// its ln-range error is taken at this share's.
const MAX_UNSEEN_SHARE: f64 = 0.9;

/// Error (1σ, ln units) of a range read from a silhouette of which about `share` (0–1) may be
/// unseen: the silhouette's area reads short by the factor 1 − share, and range goes as
/// area^−½, so the range reads long by −½·ln(1 − share).
///
/// A dark drone in front of dark trees is detected in parts: the frame differs from the
/// background only where the drone covers something lighter. Its range error then comes from
/// the scene, not from the size model's calibrated noise (seen on tuning scenes: 12–20 m at
/// 65–110 m with σ of 2–4 m), and only the scene around the blob can say how large it may be.
pub fn unseen_ln_range_sigma(share: f64) -> f64 {
    -0.5 * (1.0 - share.clamp(0.0, MAX_UNSEEN_SHARE)).ln()
}

/// `est` with its σ widened along the line of sight from the model's camera by the range
/// error of a silhouette `unseen_share` of which may be unseen ([`unseen_ln_range_sigma`]),
/// axis by axis. Unchanged for a model without a camera or a blob seen whole.
pub fn widen_for_unseen(model: &Model, est: &Estimate, unseen_share: f64) -> Estimate {
    let beta = unseen_ln_range_sigma(unseen_share);
    let PointModel::Best(b) = &model.point else {
        return *est;
    };
    let los = est.ned - b.camera.centre;
    let range = los.norm();
    if beta <= 0.0 || range.is_nan() || range <= 0.0 {
        return *est;
    }
    let extra = los * beta;
    Estimate {
        ned: est.ned,
        sigma: est.sigma.zip_map(&extra, |s, e| s.hypot(e)),
    }
}

/// The estimate `est` of blob `obs` (track `track`, captured at `t_us`) as the gate judges
/// it, with the size and volume facts the model can give. `unseen_share`: the blob's
/// (`Blob::unseen_share`), which widens the size-only range's σ as it widens `est`'s.
pub fn input(
    model: &Model,
    t_us: i64,
    track: u64,
    obs: &Observation,
    est: &Estimate,
    unseen_share: f64,
) -> GateInput {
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
        let unseen = unseen_ln_range_sigma(unseen_share);
        if ln_size.is_finite() && sd.is_finite() && range > 0.0 {
            x.size = Some(gate::SizeFit {
                ln_range_size: ln_size,
                sigma_ln: sd.hypot(unseen),
                sigma_ln_drone: cues.plain_sd.hypot(unseen),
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_partly_unseen_silhouette_widens_sigma_along_the_line_of_sight_only() {
        let (m, _) = crate::bridge::estimator::tests::model();
        let PointModel::Best(b) = &m.point else {
            panic!("the test model is not the best one");
        };
        let est = Estimate {
            ned: b.camera.centre + Vector3::new(50.0, 0.0, 0.0),
            sigma: Vector3::repeat(1.0),
        };
        // Half of the silhouette's surroundings hide the drone: its area may read half, its
        // range √2 long, ln √2 = 0.347 of 50 m along the line of sight (north).
        let w = widen_for_unseen(&m, &est, 0.5);
        assert!((w.sigma.x - 1.0f64.hypot(50.0 * 0.5f64.ln().abs() / 2.0)).abs() < 1e-9);
        assert_eq!((w.sigma.y, w.sigma.z, w.ned), (1.0, 1.0, est.ned));
        // Counter-check: a blob seen whole keeps its σ.
        assert_eq!(widen_for_unseen(&m, &est, 0.0), est);
        assert!(unseen_ln_range_sigma(1.0).is_finite());
    }
}
