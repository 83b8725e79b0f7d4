//! The regression commands end to end: the real binary on real files, bad inputs included.

use groundcam::regress::model_file::FORMAT_VERSION;
use std::path::Path;
use std::process::{Command, Output};

fn groundcam(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_groundcam"))
        .args(args)
        .output()
        .expect("groundcam runs")
}

fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout: {}\nstderr: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Exit code 2 and exactly one line on stderr that contains every `needle`.
fn fails_with(out: &Output, needles: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    for n in needles {
        assert!(err.contains(n), "{n:?} not in {err}");
    }
}

fn synth(dir: &Path, name: &str, n: usize, noise: &str) -> String {
    let p = dir.join(name).display().to_string();
    ok(&groundcam(&[
        "synth",
        "--n",
        &n.to_string(),
        "--seed",
        "3",
        "--noise",
        noise,
        "--out",
        &p,
    ]));
    p
}

#[test]
fn synth_train_eval_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let train = synth(dir.path(), "train.csv", 3000, "pixel");
    let model = dir.path().join("m.json").display().to_string();
    let out = ok(&groundcam(&[
        "train",
        "--features",
        &train,
        "--out",
        &model,
        "--origin",
        "47.3977,8.5456,488",
    ]));
    assert!(
        out.contains("random 33 % held out") && out.contains("time-blocked"),
        "{out}"
    );
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&model).unwrap()).unwrap();
    assert_eq!(file["format_version"], FORMAT_VERSION);
    assert_eq!(file["regressor"], "best");
    assert_eq!(file["features"], serde_json::json!(["u", "v", "area"]));
    assert_eq!(file["image"]["width"], 1440);
    assert_eq!(file["origin"]["lat_deg"], 47.3977);
    assert!(
        file["validation"]["random"]["axes"]["n"]["mad"]
            .as_f64()
            .unwrap()
            < 0.5
    );
    assert!(file["validation"]["blocked"]["samples"].as_u64().unwrap() > 500);

    let test = synth(dir.path(), "test.csv", 1000, "pixel");
    let json = ok(&groundcam(&[
        "eval",
        "--model",
        &model,
        "--features",
        &test,
        "--json",
    ]));
    let m: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(m["samples"], 1000);
    for axis in ["n", "e", "d"] {
        let a = &m["axes"][axis];
        for key in ["mean", "mad", "medad", "rmse", "p95"] {
            assert!(a[key].is_number(), "{axis}.{key}");
        }
        assert!(a["mad"].as_f64().unwrap() < 0.5, "{axis}: {a}");
    }
    assert!(m["horizontal_p95"].as_f64().unwrap() < 2.0);
}

#[test]
fn compare_prints_every_regressor_as_json_and_table() {
    let dir = tempfile::tempdir().unwrap();
    let data = synth(dir.path(), "d.csv", 1500, "none");
    let json = ok(&groundcam(&[
        "eval",
        "--compare",
        "--features",
        &data,
        "--json",
    ]));
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    for name in ["lsboost", "kernel", "svr", "best"] {
        assert_eq!(v[name]["samples"], 500, "{name}");
        assert!(v[name]["train_s"].as_f64().unwrap() >= 0.0);
        assert!(v[name]["axes"]["d"]["mad"].is_number());
    }
    // best recovers the noise-free camera; the paper's baseline does not.
    assert!(v["best"]["axes"]["n"]["mad"].as_f64().unwrap() < 0.01);
    assert!(v["lsboost"]["axes"]["n"]["mad"].as_f64().unwrap() > 0.3);
    let table = ok(&groundcam(&[
        "eval",
        "--compare",
        "--features",
        &data,
        "--split",
        "blocked",
    ]));
    assert!(
        table.contains("time-blocked") && table.lines().count() >= 6,
        "{table}"
    );
}

#[test]
fn bad_csv_inputs_exit_2_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m.json").display().to_string();
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p.display().to_string()
    };
    let missing = write("missing.csv", "t,frame,u,v,n,e,d\n0,0,1,2,0,0,0\n");
    fails_with(
        &groundcam(&["train", "--features", &missing, "--out", &out]),
        &["missing.csv", "missing required column `area`"],
    );
    let nan = write(
        "nan.csv",
        "t,frame,u,v,area,n,e,d\n0,0,1,2,3,0,0,0\n0.04,1,1,2,NaN,0,0,0\n",
    );
    fails_with(
        &groundcam(&["train", "--features", &nan, "--out", &out]),
        &["nan.csv", "line 3", "column `area`"],
    );
    let text = write("text.csv", "t,frame,u,v,area,n,e,d\n0,0,1,abc,3,0,0,0\n");
    fails_with(
        &groundcam(&["eval", "--compare", "--features", &text]),
        &["text.csv", "line 2", "column `v`", "not a number"],
    );
    let empty = write("empty.csv", "t,frame,u,v,area,n,e,d\n");
    fails_with(
        &groundcam(&["train", "--features", &empty, "--out", &out]),
        &["empty.csv", "no data rows"],
    );
    let nolabel = write("nolabel.csv", "t,frame,u,v,area\n0,0,1,2,3\n");
    fails_with(
        &groundcam(&["train", "--features", &nolabel, "--out", &out]),
        &["nolabel.csv", "label columns"],
    );
    fails_with(
        &groundcam(&["train", "--features", "/nonexistent/f.csv", "--out", &out]),
        &["/nonexistent/f.csv"],
    );
}

#[test]
fn bad_models_outputs_and_configs_exit_2_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let data = synth(dir.path(), "d.csv", 600, "pixel");
    let model = dir.path().join("m.json").display().to_string();
    ok(&groundcam(&["train", "--features", &data, "--out", &model]));
    let text = std::fs::read_to_string(&model).unwrap();

    let v2 = dir.path().join("v2.json");
    let other = text.replacen(
        &format!("\"format_version\":{FORMAT_VERSION}"),
        "\"format_version\":7",
        1,
    );
    assert_ne!(other, text, "the version field was not found");
    std::fs::write(&v2, other).unwrap();
    fails_with(
        &groundcam(&["eval", "--model", v2.to_str().unwrap(), "--features", &data]),
        &["v2.json", "format_version", "7 is not supported"],
    );
    let schema = dir.path().join("schema.json");
    std::fs::write(
        &schema,
        text.replacen(
            "\"features\":[\"u\",\"v\",\"area\"]",
            "\"features\":[\"u\",\"v\",\"size\"]",
            1,
        ),
    )
    .unwrap();
    fails_with(
        &groundcam(&[
            "eval",
            "--model",
            schema.to_str().unwrap(),
            "--features",
            &data,
        ]),
        &["schema.json", "features[2]", "unknown feature"],
    );
    fails_with(
        &groundcam(&[
            "train",
            "--features",
            &data,
            "--out",
            "/nonexistent-dir/m.json",
        ]),
        &["/nonexistent-dir/m.json", "create"],
    );
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "[regression.lsboost]\ntrees = 0\n").unwrap();
    fails_with(
        &groundcam(&[
            "--config",
            cfg.to_str().unwrap(),
            "train",
            "--features",
            &data,
            "--out",
            &model,
        ]),
        &["bad.toml", "regression.lsboost.trees"],
    );
    std::fs::write(&cfg, "[regression.best]\nresidual_tres = 10\n").unwrap();
    fails_with(
        &groundcam(&[
            "--config",
            cfg.to_str().unwrap(),
            "eval",
            "--compare",
            "--features",
            &data,
        ]),
        &["bad.toml", "residual_tres"],
    );
    // Usage errors are clap's (exit 2 as well).
    let out = groundcam(&[
        "train",
        "--features",
        &data,
        "--out",
        &model,
        "--origin",
        "95,0,0",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("latitude"));
}
