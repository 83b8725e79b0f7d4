//! Opt-in: the whole `fly-sitl` mission against a real ArduCopter SITL binary (set
//! `ARDUCOPTER` to `build/sitl/bin/arducopter` of a tree built as sitl/ardupilot/README.md
//! says). Skipped, with a message saying so, when `ARDUCOPTER` is unset. It runs
//! `sitl/ardupilot/run-sitl.sh`, which needs `unshare` (a private network namespace, loopback
//! only) and takes about as long as the mission flies in real time (minutes).

use std::path::Path;
use std::process::Command;

fn arducopter() -> Option<String> {
    match std::env::var("ARDUCOPTER") {
        Ok(p) if !p.is_empty() => Some(p),
        _ => {
            eprintln!(
                "SKIPPED sitl_ardupilot: ARDUCOPTER is not set (the path of a user-built \
                 ArduCopter SITL binary; see sitl/ardupilot/README.md)"
            );
            None
        }
    }
}

fn fly(bin: &str, out: &Path, extra: &[&str]) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("sitl/ardupilot/run-sitl.sh");
    let mut cmd = Command::new(script);
    cmd.arg(bin)
        .arg("--")
        .arg(env!("CARGO_BIN_EXE_groundcam"))
        .args(["fly-sitl", "--json", "--out"])
        .arg(out)
        .args(extra);
    let o = cmd.output().expect("run-sitl.sh runs");
    assert!(
        o.status.success(),
        "fly-sitl failed ({}):\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("fly-sitl --json prints one object")
}

fn num(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v:#}"))
}

#[test]
fn arducopter_lands_on_the_camera_after_the_gps_cut() {
    let Some(bin) = arducopter() else { return };
    let dir = tempfile::tempdir().expect("tempdir");
    let r = fly(&bin, dir.path(), &[]);
    assert_eq!(r["finished"], "Done", "{r:#}");
    assert!(num(&r, "pad_from_camera_m") <= 40.0);
    assert!(num(&r, "cut_to_disarm_s") >= 20.0, "{r:#}");
    assert!(num(&r, "touchdown_error_m") <= 1.0, "{r:#}");
    assert!(num(&r, "ekf_horizontal_p95_m") <= 1.0, "{r:#}");
    assert_eq!(r["failsafes"].as_array().map(Vec::len), Some(0), "{r:#}");
    assert_eq!(
        r["unrequested_mode_changes"].as_array().map(Vec::len),
        Some(0),
        "{r:#}"
    );
    assert!(r["source_set_acks"]
        .as_array()
        .is_some_and(|a| a.iter().any(|x| x[1] == "MAV_RESULT_ACCEPTED")));
}

#[test]
fn arducopter_without_the_bridge_fails_over_to_land_after_the_cut() {
    let Some(bin) = arducopter() else { return };
    let dir = tempfile::tempdir().expect("tempdir");
    let r = fly(&bin, dir.path(), &["--no-bridge"]);
    let changes = r["unrequested_mode_changes"].as_array().expect("array");
    assert!(
        changes
            .iter()
            .any(|c| c[1].as_str().unwrap_or("").ends_with("-> 9")),
        "{r:#}"
    );
    let cut = r["times"]["gps_cut_s"].as_f64().expect("cut");
    let t = changes[0][0].as_f64().expect("time");
    assert!(
        (4.0..15.0).contains(&(t - cut)),
        "failsafe {:.1} s after the cut",
        t - cut
    );
}
