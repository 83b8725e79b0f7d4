//! The inputs and the row checker of [`super::cli_table`]: the synthetic data, models broken
//! one field at a time, videos, a torn session and replay logs the sweep's commands read.

use std::path::{Path, PathBuf};

use serde_json::{json, Value};

use super::fixtures::*;

/// One row: the arguments, the exit status wanted, words the last stderr line must hold.
pub struct Row {
    pub what: &'static str,
    pub args: Vec<String>,
    pub code: i32,
    pub says: Vec<&'static str>,
}

pub fn row(what: &'static str, args: &[&str], code: i32, says: &[&'static str]) -> Row {
    Row {
        what,
        args: args.iter().map(|s| s.to_string()).collect(),
        code,
        says: says.to_vec(),
    }
}

/// Run row `r`; what does not hold is returned (every row runs, so one failing row does not
/// hide the others).
pub fn check(r: &Row, limit_s: f64) -> (Outcome, Vec<String>) {
    let args: Vec<&str> = r.args.iter().map(String::as_str).collect();
    let o = finish(groundcam(&args), limit_s, r.what);
    // clap's usage errors put the message on their first line ("error: invalid value …"),
    // followed by a hint; groundcam's own errors are the last line.
    let clap = o.stderr.starts_with("error: ");
    let line = if clap {
        o.stderr.lines().next().unwrap_or("").to_string()
    } else {
        o.error_line().to_string()
    };
    let mut bad = Vec::new();
    if o.hung {
        bad.push(format!("{}: hung (killed after {limit_s} s)", r.what));
    }
    if o.stderr.contains("panicked") || o.stderr.contains("RUST_BACKTRACE") {
        bad.push(format!("{}: panicked: {}", r.what, o.stderr));
    }
    if o.code != Some(r.code) {
        bad.push(format!(
            "{}: exit {:?}, wanted {}: {line}",
            r.what, o.code, r.code
        ));
    }
    for w in &r.says {
        if !line.contains(w) {
            bad.push(format!("{}: expected {w:?} in {line:?}", r.what));
        }
    }
    if r.code != 0 && !clap && !line.starts_with("groundcam: error: ") {
        bad.push(format!("{}: not a groundcam error line: {line:?}", r.what));
    }
    (o, bad)
}

/// Write `v` as JSON to `dir/name`, returning the path as a string.
fn json_file(dir: &Path, name: &str, v: &Value) -> String {
    let p = dir.join(name);
    std::fs::write(&p, v.to_string()).unwrap();
    p.to_str().unwrap().to_string()
}

fn edit(v: &Value, f: impl FnOnce(&mut Value)) -> Value {
    let mut m = v.clone();
    f(&mut m);
    m
}

/// First branch node of `model.point.axes[0]` of an lsboost model.
fn branch(m: &mut Value) -> &mut Value {
    m["model"]["point"]["axes"][0]["trees"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .flat_map(|t| t["nodes"].as_array_mut().unwrap().iter_mut())
        .find(|n| n["left"].as_u64() != Some(0))
        .unwrap()
}

/// Everything the table's commands read, in one temporary folder.
pub struct Inputs {
    pub dir: tempfile::TempDir,
    /// The features with one u = 1e300, and with every u × 1e290.
    pub u1e300: String,
    pub uall: String,
    pub csv: PathBuf,
    pub best: PathBuf,
    pub rows5: String,
    pub rows20: String,
    pub k0: String,
    pub lat: String,
    pub neg_sigma: String,
    pub feat: String,
    pub child: String,
    pub empty: String,
    pub cycle: String,
    pub empty_avi: PathBuf,
    /// Ten grey frames at the models' image size (1440×1080).
    pub blank: PathBuf,
    /// Ten grey frames of 64×48 px: another camera than the models were trained on.
    pub small: PathBuf,
    pub session: PathBuf,
    pub bad_url_cfg: PathBuf,
    pub collect_out: PathBuf,
    pub log: PathBuf,
    pub no_gpi: PathBuf,
    pub zero_ts: PathBuf,
    pub scrambled: PathBuf,
}

/// Make the inputs (trains two small models: a few seconds).
pub fn make() -> Inputs {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let csv = synth_csv(d, "synth.csv", 300, 3);
    let (best, lsboost) = (d.join("best.json"), d.join("lsboost.json"));
    train_model(&csv, "best", &best);
    train_model(&csv, "lsboost", &lsboost);
    let bestv: Value = serde_json::from_str(&std::fs::read_to_string(&best).unwrap()).unwrap();
    let lsv: Value = serde_json::from_str(&std::fs::read_to_string(&lsboost).unwrap()).unwrap();

    // Features: one u = 1e300; every u huge; files of 5 and 20 rows.
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut cells: Vec<String> = lines[5].split(',').map(String::from).collect();
    cells[2] = "1e300".into();
    lines[5] = cells.join(",");
    std::fs::write(d.join("u1e300.csv"), lines.join("\n") + "\n").unwrap();
    let huge: Vec<String> = text
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i == 0 {
                return l.to_string();
            }
            let mut c: Vec<String> = l.split(',').map(String::from).collect();
            c[2] = format!("{:e}", c[2].parse::<f64>().unwrap() * 1e290);
            c.join(",")
        })
        .collect();
    std::fs::write(d.join("uall.csv"), huge.join("\n") + "\n").unwrap();
    let few = |n: usize| {
        let p = d.join(format!("rows{n}.csv"));
        std::fs::write(
            &p,
            text.lines().take(n + 1).collect::<Vec<_>>().join("\n") + "\n",
        )
        .unwrap();
        s(&p)
    };
    let (rows5, rows20) = (few(5), few(20));

    // Model files broken one field at a time.
    let k0 = json_file(
        d,
        "k0.json",
        &edit(&bestv, |m| {
            m["model"]["point"]["camera"]["k"] = json!(vec![0.0; 9])
        }),
    );
    let lat = json_file(
        d,
        "lat.json",
        &edit(&bestv, |m| m["origin"]["lat_deg"] = json!(123.0)),
    );
    let neg_sigma = json_file(
        d,
        "sigma.json",
        &edit(&bestv, |m| m["model"]["sigma"]["scale"][1] = json!(-2.0)),
    );
    let feat = json_file(
        d,
        "feat.json",
        &edit(&lsv, |m| branch(m)["feature"] = json!(9)),
    );
    let child = json_file(
        d,
        "child.json",
        &edit(&lsv, |m| branch(m)["left"] = json!(100_000)),
    );
    let empty = json_file(
        d,
        "empty.json",
        &edit(&lsv, |m| {
            m["model"]["point"]["axes"][1]["trees"][0]["nodes"] = json!([])
        }),
    );
    let cycle = json_file(
        d,
        "cycle.json",
        &edit(&lsv, |m| {
            let n = &mut m["model"]["point"]["axes"][0]["trees"][0]["nodes"];
            n[0]["left"] = json!(1);
            n[1]["left"] = json!(1);
        }),
    );

    // Videos, a session with a torn last line, a config naming a bad URL.
    let empty_avi = d.join("empty.avi");
    std::fs::write(&empty_avi, b"").unwrap();
    let blank = d.join("blank.avi");
    blank_video(&blank, 10, 1440, 1080);
    let small = d.join("small.avi");
    blank_video(&small, 10, 64, 48);
    let session = d.join("session");
    write_session(&session, 60.0);
    let f = session.join("features.csv");
    let full = std::fs::read(&f).unwrap();
    std::fs::write(&f, &full[..full.len() - 17]).unwrap();
    let bad_url_cfg = d.join("url.toml");
    std::fs::write(&bad_url_cfg, "[link]\nurl = \"foo:bar\"\n").unwrap();
    let collect_out = d.join("never");

    // Replay inputs: the flight's log (30 s), without GLOBAL_POSITION_INT, with broken
    // timestamps (all zero; scrambled by days).
    let log = d.join("flight.tlog");
    write_flight_tlog(&log, 30.0, true, &|t| t);
    let no_gpi = d.join("nogpi.tlog");
    write_flight_tlog(&no_gpi, 30.0, false, &|t| t);
    let zero_ts = d.join("zero.tlog");
    write_flight_tlog(&zero_ts, 30.0, true, &|_| 0);
    let scrambled = d.join("scrambled.tlog");
    write_flight_tlog(&scrambled, 30.0, true, &|t| {
        t.wrapping_mul(2_654_435_761) % (1u64 << 52)
    });

    Inputs {
        u1e300: s(&d.join("u1e300.csv")),
        uall: s(&d.join("uall.csv")),
        csv,
        best,
        rows5,
        rows20,
        k0,
        lat,
        neg_sigma,
        feat,
        child,
        empty,
        cycle,
        empty_avi,
        blank,
        small,
        session,
        bad_url_cfg,
        collect_out,
        log,
        no_gpi,
        zero_ts,
        scrambled,
        dir,
    }
}
