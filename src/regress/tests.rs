//! Tests of the regression core as a whole: every regressor through [`super::fit`], σ
//! calibration, and model files.

use std::path::Path;

use super::model_file::{ImageSize, ModelFile, Validation, FORMAT_VERSION};
use super::settings::{RegressionSettings, TrainingSettings};
use super::*;
use crate::synth::{synthesise, DroneShape, Noise, SynthSpec};

fn train_and_score(
    kind: RegressorKind,
    spec: &SynthSpec,
    n_test: usize,
) -> (Model, metrics::Metrics) {
    train_and_score_with(&RegressionSettings::default(), kind, spec, n_test)
}

fn train_and_score_with(
    reg: &RegressionSettings,
    kind: RegressorKind,
    spec: &SynthSpec,
    n_test: usize,
) -> (Model, metrics::Metrics) {
    let (train, _) = synthesise(spec);
    let test_spec = SynthSpec {
        n: n_test,
        seed: spec.seed + 100,
        ..spec.clone()
    };
    let (test, _) = synthesise(&test_spec);
    let model = fit(
        kind,
        reg,
        &TrainingSettings::default(),
        train.has_bbox,
        TrainData {
            obs: &train.observations(),
            labels: &train.labels(),
            times: &train.times(),
            image: Some((1440, 1080)),
        },
    )
    .unwrap();
    let m = score(&model, &test.observations(), &test.labels());
    (model, m)
}

fn mad(m: &metrics::Metrics) -> [f64; 3] {
    m.axes.to_array().map(|a| a.mad)
}

#[test]
fn every_regressor_fits_small_seeded_data() {
    let spec = SynthSpec::paper(2000, 11, Noise::Pixel);
    // Label spread is a MAD of ~25 m (n, e) and ~5 m (d).
    let mut results = Vec::new();
    for kind in RegressorKind::ALL {
        let (model, m) = train_and_score(kind, &spec, 2000);
        assert_eq!(model.regressor, kind);
        results.push((kind, mad(&m)));
    }
    let get = |k| results.iter().find(|r| r.0 == k).unwrap().1;
    assert!(
        get(RegressorKind::Svr)[0] < 15.0,
        "{:?}",
        get(RegressorKind::Svr)
    );
    // MATLAB's kernel defaults (unit scale on pixel values) learn next to nothing — the
    // paper's poor kernel figures; standardised with an automatic scale it fits.
    assert!(
        get(RegressorKind::Kernel)[0] > 15.0,
        "{:?}",
        get(RegressorKind::Kernel)
    );
    let mut fair = RegressionSettings::default();
    fair.kernel.standardize = true;
    fair.kernel.kernel_scale = crate::check::AutoOr::Auto;
    let (_, m) = train_and_score_with(&fair, RegressorKind::Kernel, &spec, 2000);
    assert!(mad(&m)[0] < 5.0, "{:?}", mad(&m));
    assert!(
        get(RegressorKind::Lsboost)[0] < 3.0,
        "{:?}",
        get(RegressorKind::Lsboost)
    );
    let best = get(RegressorKind::Best);
    assert!(best.iter().all(|&x| x < 0.5), "{best:?}");
    let lsb = get(RegressorKind::Lsboost);
    assert!(
        best.iter().zip(&lsb).all(|(b, l)| b < l),
        "{best:?} vs {lsb:?}"
    );
}

#[test]
fn best_recovers_noise_free_geometry_exactly() {
    let (_, m) = train_and_score(
        RegressorKind::Best,
        &SynthSpec::paper(1500, 3, Noise::None),
        1000,
    );
    assert!(mad(&m).iter().all(|&x| x < 0.005), "{:?}", mad(&m));
}

#[test]
fn best_learns_a_view_dependent_shape_from_another_camera() {
    let spec = SynthSpec {
        shape: DroneShape::Flat,
        camera_at: nalgebra::Vector3::new(140.0, 40.0, -2.0),
        ..SynthSpec::paper(5000, 5, Noise::Pixel)
    };
    let (_, best) = train_and_score(RegressorKind::Best, &spec, 3000);
    let (_, lsb) = train_and_score(RegressorKind::Lsboost, &spec, 3000);
    for k in 0..3 {
        assert!(
            mad(&best)[k] * 1.5 < mad(&lsb)[k],
            "{:?} vs {:?}",
            mad(&best),
            mad(&lsb)
        );
    }
}

#[test]
fn a_view_the_training_did_not_see_widens_the_range_sigma_and_leaves_the_position() {
    let spec = SynthSpec {
        shape: DroneShape::Quad,
        bbox: true,
        attitude: true,
        ..SynthSpec::paper(1500, 23, Noise::Pixel)
    };
    let (model, _) = train_and_score(RegressorKind::Best, &spec, 10);
    let PointModel::Best(b) = &model.point else {
        panic!("best")
    };
    let (test, _) = synthesise(&SynthSpec {
        n: 20,
        seed: 99,
        ..spec.clone()
    });
    let o = test.observations()[0];
    assert!(o.att.is_some());
    // Without a support term (or with one that costs nothing) the prediction is the model's.
    let mut plain = b.clone();
    if let Some(set) = plain.attitude_cues.as_mut() {
        set.view_support = None;
    }
    let (p0, s0) = plain.predict(&o);
    // A support table with no rows: every view is unseen and costs τ² = 0.01 (10 % in ln
    // range, far above the fused σ of a pixel-noise flight).
    let mut widened = plain.clone();
    widened
        .attitude_cues
        .as_mut()
        .expect("attitude cue set fitted")
        .view_support = Some(best::ViewSupport {
        table: best::ViewTable::new(&[], &[], 3f64.to_radians()),
        unseen_var: 0.01,
    });
    let (p1, s1) = widened.predict(&o);
    assert_eq!(p0, p1, "the range itself is the fusion's");
    let range = (p0 - b.camera.centre).norm();
    assert!(
        s1.norm() > s0.norm() + 0.05 * range,
        "σ shape {s1:?} vs {s0:?} at {range:.1} m"
    );
}

#[test]
fn best_uses_the_vehicle_attitude_to_read_range_from_a_yawing_quad() {
    // A quad-like ellipsoid at a random yaw per frame: without its heading the area and box
    // say little about range; with the yaw its ATTITUDE would give, the body-view size factor
    // is learnable (measured MAD 0.68/0.68/0.16 m with it, 1.35/1.35/0.30 m without). The
    // same model must still serve frames whose attitude is missing.
    let spec = SynthSpec {
        shape: DroneShape::Quad,
        bbox: true,
        attitude: true,
        ..SynthSpec::paper(4000, 21, Noise::Pixel)
    };
    let (with, m_with) = train_and_score(RegressorKind::Best, &spec, 2000);
    let plain = SynthSpec {
        attitude: false,
        ..spec.clone()
    };
    let (_, m_plain) = train_and_score(RegressorKind::Best, &plain, 2000);
    let PointModel::Best(b) = &with.point else {
        panic!("best")
    };
    let set = b.attitude_cues.as_ref().expect("attitude cue set fitted");
    assert!(set.cues.iter().any(|c| c.uses_attitude()), "{set:?}");
    for k in 0..3 {
        assert!(
            mad(&m_with)[k] * 1.6 < mad(&m_plain)[k],
            "with attitude {:?} vs without {:?}",
            mad(&m_with),
            mad(&m_plain)
        );
    }
    // Frames without attitude fall back to the NED-view cues: as good as the plain model.
    let (test, _) = synthesise(&SynthSpec {
        n: 2000,
        seed: spec.seed + 100,
        ..plain
    });
    let fallback = score(&with, &test.observations(), &test.labels());
    for k in 0..3 {
        assert!(
            mad(&fallback)[k] < 1.2 * mad(&m_plain)[k],
            "fallback {:?} vs plain {:?}",
            mad(&fallback),
            mad(&m_plain)
        );
    }
}

#[test]
fn sigma_is_calibrated_on_held_out_rows() {
    for kind in [RegressorKind::Best, RegressorKind::Lsboost] {
        let (_, m) = train_and_score(kind, &SynthSpec::paper(6000, 8, Noise::Realistic), 6000);
        let c = m.sigma_coverage.unwrap().to_array();
        assert!(
            c.iter().all(|&x| (0.90..=0.98).contains(&x)),
            "{kind:?} {c:?}"
        );
    }
}

#[test]
fn best_sigma_grows_with_range() {
    let (model, _) = train_and_score(
        RegressorKind::Best,
        &SynthSpec::paper(3000, 9, Noise::Realistic),
        10,
    );
    // Same image row, big blob (near) vs small blob (far).
    let near = model.predict(&Observation {
        u: 700.0,
        v: 700.0,
        area: 300.0,
        w: None,
        h: None,
        att: None,
    });
    let far = model.predict(&Observation {
        u: 700.0,
        v: 700.0,
        area: 40.0,
        w: None,
        h: None,
        att: None,
    });
    assert!(
        far.sigma.norm() > 2.0 * near.sigma.norm(),
        "{} {}",
        near.sigma,
        far.sigma
    );
}

#[test]
fn too_few_rows_are_an_error_and_planar_flights_need_the_image_size() {
    let (t, _) = synthesise(&SynthSpec::paper(10, 1, Noise::None));
    let e = fit(
        RegressorKind::Best,
        &RegressionSettings::default(),
        &TrainingSettings::default(),
        false,
        TrainData {
            obs: &t.observations(),
            labels: &t.labels(),
            times: &t.times(),
            image: Some((1440, 1080)),
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("too few"), "{e}");
    let spec = SynthSpec {
        bounds: (
            nalgebra::Vector3::new(0.0, 0.0, -20.0),
            nalgebra::Vector3::new(100.0, 100.0, -20.0),
        ),
        ..SynthSpec::paper(500, 1, Noise::None)
    };
    let (t, cam) = synthesise(&spec);
    let train = |image| {
        fit(
            RegressorKind::Best,
            &RegressionSettings::default(),
            &TrainingSettings::default(),
            false,
            TrainData {
                obs: &t.observations(),
                labels: &t.labels(),
                times: &t.times(),
                image,
            },
        )
    };
    // Without the image size a flight at one height cannot calibrate the camera...
    let e = train(None).unwrap_err();
    assert!(e.to_string().contains("several heights"), "{e}");
    assert_eq!(e.exit_code(), 2);
    // ... with it, the square-pixel camera is recovered and range from area works off the
    // training plane too.
    let model = train(Some((1440, 1080))).unwrap();
    let off_plane = nalgebra::Vector3::new(60.0, 40.0, -14.0);
    let fp = cam
        .sphere_footprint(&off_plane, crate::synth::DRONE_RADIUS_M)
        .unwrap();
    let est = model.predict(&Observation {
        u: fp.u,
        v: fp.v,
        area: fp.area,
        w: None,
        h: None,
        att: None,
    });
    assert!((est.ned - off_plane).norm() < 0.5, "{}", est.ned);
    // With pixel noise too: the flat training volume must not pin estimates to its height.
    let noisy = SynthSpec {
        noise: Noise::Pixel,
        n: 3000,
        ..spec.clone()
    };
    let (t, _) = synthesise(&noisy);
    let model = fit(
        RegressorKind::Best,
        &RegressionSettings::default(),
        &TrainingSettings::default(),
        false,
        TrainData {
            obs: &t.observations(),
            labels: &t.labels(),
            times: &t.times(),
            image: Some((1440, 1080)),
        },
    )
    .unwrap();
    let est = model.predict(&Observation {
        u: fp.u.round(),
        v: fp.v.round(),
        area: fp.area.round(),
        w: None,
        h: None,
        att: None,
    });
    assert!((est.ned - off_plane).norm() < 2.0, "{}", est.ned);
}

#[test]
fn model_files_round_trip_and_refuse_other_versions() {
    let (model, m) = train_and_score(
        RegressorKind::Best,
        &SynthSpec::paper(800, 2, Noise::Pixel),
        200,
    );
    let mut v = Validation::new();
    v.insert("random".into(), m);
    let file = ModelFile::new(
        model,
        ImageSize {
            width: 1440,
            height: 1080,
        },
        None,
        v,
        800,
    );
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.json");
    file.save(&p).unwrap();
    let back = ModelFile::load(&p).unwrap();
    assert_eq!(back, file);
    let probe = Observation {
        u: 500.0,
        v: 600.0,
        area: 80.0,
        w: None,
        h: None,
        att: None,
    };
    assert_eq!(back.model.predict(&probe), file.model.predict(&probe));

    let text = std::fs::read_to_string(&p).unwrap();
    let old = FORMAT_VERSION - 1;
    let other = text.replacen(
        &format!("\"format_version\":{FORMAT_VERSION}"),
        &format!("\"format_version\":{old}"),
        1,
    );
    assert_ne!(other, text, "the version field was not found");
    let e = ModelFile::from_json(&other, Path::new("m.json"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(&format!(
            "m.json: field `format_version`: {old} is not supported"
        )),
        "{e}"
    );
    let other = text.replacen("\"features\":[\"u\"", "\"features\":[\"speed\"", 1);
    let e = ModelFile::from_json(&other, Path::new("m.json"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("field `features[0]`: unknown feature \"speed\""),
        "{e}"
    );
    let e = ModelFile::from_json("{\"a\": 1}", Path::new("x.json"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("format_version`: missing"), "{e}");
    let e = ModelFile::from_json("not json", Path::new("x.json"))
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("x.json: not a JSON model file"), "{e}");
}

#[test]
fn a_collection_mostly_on_a_swaying_crown_still_finds_the_drone_rows() {
    // 400 frames on the drone, then 800 on a crown at the tree line that the tracker kept
    // while the drone flew on (its labels are the drone's, its pixel barely moves).
    let (drone, _) = synthesise(&SynthSpec::paper(1200, 21, Noise::Pixel));
    let (mut obs, labels) = (drone.observations(), drone.labels());
    for (k, o) in obs.iter_mut().enumerate().skip(400) {
        // Sway and a segmentation that wanders over the crown: a few pixels.
        let sway = (k as f64 * 0.15).sin();
        let wander = (k as f64 * 0.011).sin();
        o.u = 270.0 + 0.6 * sway + 3.0 * wander;
        o.v = 698.0 + 0.3 * sway - 1.5 * wander;
        o.area = 450.0;
    }
    let times: Vec<f64> = (0..obs.len()).map(|k| k as f64 * 0.04).collect();
    let idx = geometric_inliers(TrainData {
        obs: &obs,
        labels: &labels,
        times: &times,
        image: Some((1440, 1080)),
    })
    .expect("a camera fits the drone rows");
    let on_drone = idx.iter().filter(|&&i| i < 400).count();
    let on_crown = idx.len() - on_drone;
    // Counter-check: drawing from every row (a third of them on the drone), no draw of 12
    // was all on the drone, and the search kept the crown's rows.
    assert!(
        on_drone >= 390 && on_crown <= 8,
        "kept {on_drone} drone rows and {on_crown} crown rows"
    );
}

#[test]
fn a_camera_fitted_to_a_blob_that_never_moved_is_no_lens() {
    // The labels of a flight and a pixel that stays within a few pixels of one spot (a
    // crown at the tree line the tracker held): the DLT "explains" them with a camera of a
    // focal length under a pixel that squeezes every label into that spot, and such a camera
    // agreed with more rows of a simulated collection than the true one did. The true
    // camera, fitted to the drone's rows, is a lens.
    let (drone, truth) = synthesise(&SynthSpec::paper(1200, 21, Noise::Pixel));
    let (obs, labels) = (drone.observations(), drone.labels());
    let pick: Vec<usize> = (0..1200).step_by(100).collect();
    let xyz: Vec<Vector3<f64>> = pick.iter().map(|&i| labels[i]).collect();
    let on_drone: Vec<Vector2<f64>> = pick
        .iter()
        .map(|&i| Vector2::new(obs[i].u, obs[i].v))
        .collect();
    let on_crown: Vec<Vector2<f64>> = pick
        .iter()
        .map(|&i| {
            let sway = (i as f64 * 0.15).sin();
            Vector2::new(270.0 + 3.0 * sway, 698.0 - 1.5 * sway)
        })
        .collect();
    let scale = f64::from(truth.width.max(truth.height));
    let drone_cam = geometric::calibrate_with(&on_drone, &xyz, truth.width, truth.height, 0)
        .expect("the drone's rows calibrate");
    assert!(
        lens_plausible(&drone_cam.camera, scale),
        "{:?}",
        drone_cam.camera.k
    );
    let crown_cam = geometric::calibrate_with(&on_crown, &xyz, truth.width, truth.height, 0)
        .expect("the DLT fits the crown too: that is the trap");
    assert!(
        !lens_plausible(&crown_cam.camera, scale),
        "focal {:.1} px",
        crown_cam.camera.k[(0, 0)]
    );
}
