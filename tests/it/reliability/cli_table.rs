//! The table: every defect the issue-15 sweep found, as the command a user ran, the exit
//! status the contract now gives (README "Exit status") and what the one-line message must
//! say. Each command runs under a watchdog (a hang fails the row); no row may panic.

use std::path::Path;

use super::table_inputs::{check, make, row, Inputs, Row};

#[test]
fn every_defect_of_the_sweep_exits_as_the_contract_says() {
    let Inputs {
        dir,
        u1e300,
        uall,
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
    } = make();
    let d = dir.path();
    let s = |p: &Path| p.to_str().unwrap().to_string();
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
        row(
            "run, frames of another size than the model's",
            &["run", "--model", &bs, "--video", &s(&small), "--mavlink", udp],
            2,
            &["camera: frames are 64x48 px but the model was trained on 1440x1080 px"],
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
