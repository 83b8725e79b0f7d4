//! The table: every defect the issue-15 sweep found, as the command a user ran, the exit
//! status the contract now gives (README "Exit status") and what the one-line message must
//! say. Each command runs under a watchdog (a hang fails the row); no row may panic.

use std::path::Path;

use serde_json::{json, Value};

use super::fixtures::*;

/// One row: the arguments, the exit status wanted, words the last stderr line must hold.
struct Row {
    what: &'static str,
    args: Vec<String>,
    code: i32,
    says: Vec<&'static str>,
}

fn row(what: &'static str, args: &[&str], code: i32, says: &[&'static str]) -> Row {
    Row {
        what,
        args: args.iter().map(|s| s.to_string()).collect(),
        code,
        says: says.to_vec(),
    }
}

/// Run row `r`; what does not hold is returned (every row runs, so one failing row does not
/// hide the others).
fn check(r: &Row, limit_s: f64) -> (Outcome, Vec<String>) {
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

#[test]
fn every_defect_of_the_sweep_exits_as_the_contract_says() {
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
    blank_video(&blank, 10, 64, 48);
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

    let (bs, blank_s, log_s) = (s(&best), s(&blank), s(&log));
    let udp = "udpout:127.0.0.1:9";
    let replay = |tlog: &str, extra: &[&str]| -> Vec<String> {
        let mut a: Vec<String> = [
            "replay", "--tlog", tlog, "--video", &blank_s, "--model", &bs, "--speed", "20",
        ]
        .iter()
        .map(|x| x.to_string())
        .collect();
        a.extend(extra.iter().map(|x| x.to_string()));
        a
    };
    let rrow = |what, args: Vec<String>, says: &[&'static str]| Row {
        what,
        args,
        code: 2,
        says: says.to_vec(),
    };
    let u1e300 = s(&d.join("u1e300.csv"));
    let uall = s(&d.join("uall.csv"));
    let csv_s = s(&csv);
    let rows =
        vec![
        // Panics, an abort and a hang.
        row(
            "train, one u = 1e300",
            &[
                "train",
                "--features",
                &u1e300,
                "--out",
                &s(&d.join("x.json")),
            ],
            2,
            &["u1e300.csv: line 6, column `u`: 1e300 is outside"],
        ),
        row(
            "eval --compare, one u = 1e300",
            &["eval", "--compare", "--features", &u1e300],
            2,
            &["line 6, column `u`"],
        ),
        row(
            "train svr, every u huge",
            &[
                "train",
                "--features",
                &uall,
                "--regressor",
                "svr",
                "--out",
                &s(&d.join("x.json")),
            ],
            2,
            &["uall.csv: line 2, column `u`"],
        ),
        row(
            "eval, camera matrix all zeros",
            &["eval", "--model", &k0, "--features", &csv_s],
            2,
            &["k0.json: field `model.point.camera.k`: degenerate intrinsics"],
        ),
        row(
            "run, camera matrix all zeros",
            &["run", "--model", &k0, "--video", &blank_s, "--mavlink", udp],
            2,
            &["field `model.point.camera.k`"],
        ),
        row(
            "eval, tree feature out of range",
            &["eval", "--model", &feat, "--features", &csv_s],
            2,
            &[
                "feat.json: field `model.point.axes[0].trees[",
                "feature index 9",
            ],
        ),
        row(
            "eval, child index out of range",
            &["eval", "--model", &child, "--features", &csv_s],
            2,
            &["child index 100000"],
        ),
        row(
            "eval, a tree without nodes",
            &["eval", "--model", &empty, "--features", &csv_s],
            2,
            &["model.point.axes[1].trees[0].nodes`: a tree needs at least one node"],
        ),
        row(
            "eval, a node pointing to itself",
            &["eval", "--model", &cycle, "--features", &csv_s],
            2,
            &["nodes[1].left`: child index 1"],
        ),
        row(
            "eval, origin off the globe",
            &["eval", "--model", &lat, "--features", &csv_s],
            2,
            &["field `origin.lat_deg`: latitude 123"],
        ),
        row(
            "eval, negative σ",
            &["eval", "--model", &neg_sigma, "--features", &csv_s],
            2,
            &["field `model.sigma.scale[1]`: -2 is negative"],
        ),
        row(
            "synth --n 1000000000",
            &[
                "synth",
                "--n",
                "1000000000",
                "--out",
                &s(&d.join("big.csv")),
            ],
            2,
            &["1000000000 rows: give 1 to 2000000"],
        ),
        // Exit statuses that lie.
        row(
            "run, missing video",
            &[
                "run",
                "--model",
                &bs,
                "--video",
                &s(&d.join("missing.avi")),
                "--mavlink",
                udp,
            ],
            2,
            &["missing.avi"],
        ),
        row(
            "run, 0-byte video",
            &[
                "run",
                "--model",
                &bs,
                "--video",
                &s(&empty_avi),
                "--mavlink",
                udp,
            ],
            2,
            &["empty.avi", "0 bytes"],
        ),
        row(
            "run, no such camera",
            &[
                "run",
                "--model",
                &bs,
                "--camera",
                "/dev/video9",
                "--mavlink",
                udp,
            ],
            1,
            &["groundcam: error: the camera never delivered a frame: /dev/video9"],
        ),
        row(
            "run, --mavlink foo:bar",
            &[
                "run",
                "--model",
                &bs,
                "--video",
                &blank_s,
                "--mavlink",
                "foo:bar",
            ],
            2,
            &["MAVLink URL `foo:bar`: unknown scheme"],
        ),
        row(
            "run, --mavlink udpin:",
            &[
                "run",
                "--model",
                &bs,
                "--video",
                &blank_s,
                "--mavlink",
                "udpin:",
            ],
            2,
            &["the port is missing"],
        ),
        row(
            "run, port 99999",
            &[
                "run",
                "--model",
                &bs,
                "--video",
                &blank_s,
                "--mavlink",
                "udpin:127.0.0.1:99999",
            ],
            2,
            &["port `99999`"],
        ),
        row(
            "run, bad URL from the config",
            &[
                "--config",
                &s(&bad_url_cfg),
                "run",
                "--model",
                &bs,
                "--video",
                &blank_s,
            ],
            2,
            &["url.toml: key `link.url`"],
        ),
        row(
            "collect, bad URL",
            &[
                "collect",
                "--mavlink",
                "foo:bar",
                "--video",
                &blank_s,
                "--out",
                &s(&collect_out),
            ],
            2,
            &["MAVLink URL `foo:bar`"],
        ),
        row(
            "collect, unreadable video",
            &[
                "collect",
                "--mavlink",
                "udpin:127.0.0.1:0",
                "--video",
                &s(&empty_avi),
                "--out",
                &s(&collect_out),
            ],
            2,
            &["empty.avi"],
        ),
        rrow(
            "replay, video past the log's end",
            replay(&log_s, &["--time-offset", "100"]),
            &["the video starts 100 s after the log's first record, but the log ends at 29.9 s"],
        ),
        rrow(
            "replay, --time-offset 1e9",
            replay(&log_s, &["--time-offset", "1e9"]),
            &["log ends at 29.9 s"],
        ),
        rrow(
            "replay, no GLOBAL_POSITION_INT",
            replay(&s(&no_gpi), &[]),
            &["nogpi.tlog: no GLOBAL_POSITION_INT from system 1"],
        ),
        rrow(
            "replay, --system 255 (the ground station)",
            replay(&log_s, &["--system", "255"]),
            &["no GLOBAL_POSITION_INT from system 255"],
        ),
        rrow(
            "replay, timestamps all zero",
            replay(&s(&zero_ts), &[]),
            &["zero.tlog: the records of system 1 span 0.000 s"],
        ),
        rrow(
            "replay, timestamps scrambled",
            replay(&s(&scrambled), &[]),
            &["scrambled.tlog: the timestamps jump by more than 3 days"],
        ),
        rrow(
            "replay, nothing scoreable",
            replay(&log_s, &["--time-offset", "2", "--gnss-outage", "0:30"]),
            &["flight.tlog: nothing to score: the bridge sent 0 estimates over 10 video frames"],
        ),
        // Smaller.
        row(
            "--speed 0",
            &["run", "--model", &bs, "--video", &blank_s, "--speed", "0"],
            2,
            &["for '--speed <SPEED>'", "the speed must be a number in (0, 20]"],
        ),
        row(
            "--speed -1",
            &["run", "--model", &bs, "--video", &blank_s, "--speed=-1"],
            2,
            &["the speed must be a number in (0, 20]"],
        ),
        row(
            "--speed NaN",
            &["run", "--model", &bs, "--video", &blank_s, "--speed", "NaN"],
            2,
            &["the speed must be a number in (0, 20]"],
        ),
        row(
            "--align-window -5",
            &[
                "train",
                "--video",
                &blank_s,
                "--tlog",
                &log_s,
                "--align",
                "auto",
                "--align-window=-5",
                "--out",
                &s(&d.join("x.json")),
            ],
            2,
            &["for '--align-window <S>'", "give a number of seconds in (0, 86400]"],
        ),
        row(
            "train, 5 rows",
            &[
                "train",
                "--features",
                &rows5,
                "--out",
                &s(&d.join("x.json")),
            ],
            2,
            &["5 labelled rows are too few"],
        ),
        row(
            "train, 20 rows",
            &[
                "train",
                "--features",
                &rows20,
                "--out",
                &s(&d.join("x.json")),
            ],
            2,
            &[
                "20 labelled rows are too few to validate on: the ",
                " split leaves ",
            ],
        ),
        row(
            "eval, missing model",
            &[
                "eval",
                "--model",
                &s(&d.join("nope.json")),
                "--features",
                &csv_s,
            ],
            2,
            &["nope.json: read: "],
        ),
        row(
            "train --session, torn last line",
            &[
                "train",
                "--session",
                &s(&session),
                "--regressor",
                "lsboost",
                "--out",
                &s(&d.join("session.json")),
            ],
            0,
            &[],
        ),
    ];
    let mut failures = Vec::new();
    for r in &rows {
        let (o, mut bad) = check(r, 60.0);
        if r.what == "eval, missing model" && o.error_line().matches("os error 2").count() != 1 {
            bad.push(format!("{}: {:?}", r.what, o.error_line()));
        }
        if r.what == "train --session, torn last line"
            && !o.stdout.contains("was cut off mid-write")
        {
            bad.push(format!(
                "{}: the torn line is not reported: {}",
                r.what, o.stdout
            ));
        }
        if r.what.starts_with("collect") && collect_out.exists() {
            bad.push(format!("{}: left {}", r.what, collect_out.display()));
            let _ = std::fs::remove_dir_all(&collect_out);
        }
        failures.extend(bad);
    }
    assert!(
        failures.is_empty(),
        "{} of {} rows fail:\n{}",
        failures.len(),
        rows.len(),
        failures.join("\n")
    );
}
