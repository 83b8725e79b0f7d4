//! The load-time checks, on model files of each regressor with one field broken at a time
//! (issue 15: each of these panicked, looped or was used as it was).

use std::path::Path;

use serde_json::{json, Value};

use super::super::model_file::{ImageSize, ModelFile, Validation};
use super::super::settings::{RegressionSettings, TrainingSettings};
use super::super::{fit, Observation, RegressorKind, TrainData};
use crate::geo::GeoOrigin;
use crate::synth::{synthesise, Noise, SynthSpec};

/// A model file of `kind` fitted on 300 synthetic rows, as JSON.
fn model_json(kind: RegressorKind) -> Value {
    let (t, _) = synthesise(&SynthSpec::paper(300, 4, Noise::Pixel));
    let model = fit(
        kind,
        &RegressionSettings::default(),
        &TrainingSettings::default(),
        t.has_bbox,
        TrainData {
            obs: &t.observations(),
            labels: &t.labels(),
            times: &t.times(),
            image: Some((1440, 1080)),
        },
    )
    .unwrap();
    let file = ModelFile::new(
        model,
        ImageSize {
            width: 1440,
            height: 1080,
        },
        Some(GeoOrigin::new(47.0, 8.0, 400.0)),
        Validation::new(),
        300,
    );
    serde_json::to_value(&file).unwrap()
}

fn load(v: &Value) -> Result<ModelFile, String> {
    ModelFile::from_json(&v.to_string(), Path::new("m.json")).map_err(|e| {
        let s = e.to_string();
        assert_eq!(e.exit_code(), 2, "{s}");
        assert!(!s.contains('\n'), "{s}");
        s
    })
}

/// `v` with `edit` applied must be refused with a message containing every part of `want`.
fn refused(v: &Value, edit: impl FnOnce(&mut Value), want: &[&str]) {
    let mut m = v.clone();
    edit(&mut m);
    let e = load(&m).expect_err("a broken model was accepted");
    for w in want {
        assert!(e.contains(w), "expected {w:?} in: {e}");
    }
}

/// The first branch node of the first tree with one, in the ensemble at `gbdt`.
fn first_branch<'a>(m: &'a mut Value, gbdt: &str) -> &'a mut Value {
    m.pointer_mut(gbdt).unwrap()["trees"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .flat_map(|t| t["nodes"].as_array_mut().unwrap().iter_mut())
        .find(|n| n["left"].as_u64() != Some(0))
        .expect("a tree with a split")
}

#[test]
fn fitted_models_of_every_regressor_pass_and_predict_the_same_after_loading() {
    for kind in RegressorKind::ALL {
        let v = model_json(kind);
        let back = load(&v).unwrap_or_else(|e| panic!("{kind:?}: {e}"));
        let o = Observation {
            u: 700.0,
            v: 500.0,
            area: 60.0,
            w: None,
            h: None,
            att: None,
        };
        assert!(back.model.predict(&o).ned.iter().all(|x| x.is_finite()));
    }
}

#[test]
fn broken_trees_are_refused_naming_the_node() {
    let v = model_json(RegressorKind::Lsboost);
    let axis = "/model/point/axes/0";
    let tree = "/model/point/axes/0/trees/0";
    refused(
        &v,
        |m| first_branch(m, axis)["feature"] = json!(7),
        &[
            "model.point.axes[0].trees[",
            "].feature`",
            "feature index 7",
        ],
    );
    refused(
        &v,
        |m| first_branch(m, axis)["left"] = json!(9999),
        &["].left`: child index 9999"],
    );
    refused(
        &v,
        |m| m.pointer_mut(tree).unwrap()["nodes"] = json!([]),
        &["trees[0].nodes`: a tree needs at least one node"],
    );
    // A node pointing at itself (or back up the tree) made `eval` loop forever.
    refused(
        &v,
        |m| {
            let t = m.pointer_mut(tree).unwrap();
            t["nodes"][0]["left"] = json!(1);
            t["nodes"][1]["left"] = json!(1);
        },
        &["nodes[1].left`: child index 1 (and 2) must lie after node 1"],
    );
    refused(
        &v,
        |m| m.pointer_mut(tree).unwrap()["nodes"][0]["left"] = json!(0xffff_ffffu32),
        &["nodes[0].left`: child index 4294967295"],
    );
    // The σ model's trees and `best`'s residual trees are checked the same way.
    let v = model_json(RegressorKind::Kernel);
    refused(
        &v,
        |m| first_branch(m, "/model/sigma/shape/1")["feature"] = json!(3),
        &["model.sigma.shape[1].trees[", "feature index 3"],
    );
}

#[test]
fn a_degenerate_camera_is_refused() {
    let v = model_json(RegressorKind::Best);
    refused(
        &v,
        |m| m["model"]["point"]["camera"]["k"] = json!(vec![0.0; 9]),
        &["field `model.point.camera.k`: degenerate intrinsics"],
    );
    refused(
        &v,
        |m| m["model"]["point"]["camera"]["k"][4] = json!(-1000.0),
        &["camera.k`: degenerate intrinsics: focal lengths"],
    );
    refused(
        &v,
        |m| m["model"]["point"]["camera"]["r"] = json!(vec![0.0; 9]),
        &["field `model.point.camera.r`: not a rotation matrix"],
    );
    refused(
        &v,
        |m| m["model"]["point"]["camera"]["r"][0] = json!(2.0),
        &["camera.r`: not a rotation"],
    );
}

#[test]
fn negative_sigma_and_other_out_of_range_values_are_refused() {
    let v = model_json(RegressorKind::Best);
    // A model file written before σ had its tail factor loads with none (σ as it was).
    let mut old = v.clone();
    old["model"]["sigma"]
        .as_object_mut()
        .expect("sigma object")
        .remove("tail");
    let loaded: super::super::Model =
        serde_json::from_value(old["model"].clone()).expect("a model without tail loads");
    assert_eq!(loaded.sigma.tail(), nalgebra::Vector3::repeat(1.0));
    refused(
        &v,
        |m| m["model"]["sigma"]["scale"][0] = json!(-1.0),
        &["field `model.sigma.scale[0]`: -1 is negative"],
    );
    refused(
        &v,
        |m| m["model"]["sigma"]["tail"][1] = json!(0.5),
        &["field `model.sigma.tail[1]`: 0.5 is below 1"],
    );
    refused(
        &v,
        |m| m["model"]["point"]["cues"]["cues"][0]["noise"][1] = json!(-0.5),
        &["model.point.cues.cues[0].noise[1]`: -0.5 is negative"],
    );
    refused(
        &v,
        |m| m["model"]["point"]["cues"]["corr"][0] = json!(0.5),
        &["model.point.cues.corr[0]`"],
    );
    refused(
        &v,
        |m| m["model"]["point"]["bearing_sigma_rad"] = json!(-0.1),
        &["bearing_sigma_rad`"],
    );
    refused(
        &v,
        |m| {
            let p = &mut m["model"]["point"]["prior"];
            p["lo"][2] = json!(5.0);
            p["hi"][2] = json!(-5.0);
        },
        &["model.point.prior.lo[2]`: 5 is above hi -5"],
    );
    // Each finite, together overflowing: the probe of predictions catches it.
    refused(
        &v,
        |m| m["model"]["point"]["cues"]["cues"][0]["beta"][0] = json!(1e300),
        &["field `model`: the fitted parameters predict a non-finite position"],
    );
    refused(
        &v,
        |m| m["origin"]["lat_deg"] = json!(200.0),
        &["field `origin.lat_deg`: latitude 200 is outside [-90, 90] degrees"],
    );
    refused(
        &v,
        |m| m["origin"]["lon_deg"] = json!(-500.0),
        &["field `origin.lon_deg`: longitude -500 is outside [-180, 180]"],
    );
    refused(
        &v,
        |m| m["image"]["width"] = json!(0),
        &["field `image`: 0x1080 px"],
    );
}

#[test]
fn inconsistent_lengths_and_feature_lists_are_refused() {
    let v = model_json(RegressorKind::Kernel);
    refused(
        &v,
        |m| {
            m["model"]["point"]["freq"].as_array_mut().unwrap().pop();
        },
        &["model.point.freq`: holds"],
    );
    refused(
        &v,
        |m| m["model"]["point"]["std"][1] = json!(0.0),
        &["model.point.std[1]`: 0 must be positive"],
    );
    let v = model_json(RegressorKind::Svr);
    refused(
        &v,
        |m| {
            m["model"]["point"]["weights"][2]
                .as_array_mut()
                .unwrap()
                .pop();
        },
        &["model.point.weights[2]`: holds 3 values, expected 4"],
    );
    let v = model_json(RegressorKind::Lsboost);
    refused(
        &v,
        |m| {
            let six = json!(["u", "v", "area", "w", "h", "u"]);
            m["features"] = six.clone();
            m["model"]["features"] = six.clone();
            m["model"]["point"]["features"] = six;
        },
        &["field `model.features`: 6 features"],
    );
    refused(
        &v,
        |m| m["model"]["point"]["features"] = json!(["u", "u", "area"]),
        &["model.point.features[1]`: U is listed twice"],
    );
}
