//! `groundcam detect` end to end: a rendered MJPG flight on disk, the real binary, its CSV
//! scored against the renderer's truth; and the bad-input contract (exit 2, one line).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use groundcam::sim::score::{Detection, VisionScore};
use groundcam::sim::{video, RenderTruth, TestFlight, TestFlightSpec};

fn groundcam() -> Command {
    Command::new(env!("CARGO_BIN_EXE_groundcam"))
}

/// A 4 s, 1440x1080 flight with a bird crossing close to the drone.
fn flight() -> TestFlight {
    TestFlight::generate(&TestFlightSpec {
        seed: 11,
        focal_px: 3000.0,
        duration_s: 4.0,
        bird: true,
        ..Default::default()
    })
}

fn render(dir: &Path) -> (PathBuf, Vec<RenderTruth>, TestFlight) {
    let fl = flight();
    let path = dir.join("flight.avi");
    let truth = video::write_mjpg(&fl, &path, None).unwrap();
    (path, truth, fl)
}

fn read_rows(csv_path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(csv_path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    (header, rows)
}

fn one_error_line(out: &Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "expected one line on stderr, got:\n{err}");
    assert!(lines[0].starts_with("groundcam: error: "), "{err}");
    lines[0].to_string()
}

#[test]
fn detect_tracks_the_rendered_drone_and_not_the_bird() {
    let dir = tempfile::tempdir().unwrap();
    let (video_path, truth, fl) = render(dir.path());
    let bird = fl.plan.bird.as_ref().expect("the flight has a bird");
    assert!(
        bird.t_ref_s > 1.0 && bird.t_ref_s < 3.0,
        "the bird passes after start-up"
    );
    let out_csv = dir.path().join("features.csv");
    let out = groundcam()
        .args(["detect", "--video"])
        .arg(&video_path)
        .arg("--out")
        .arg(&out_csv)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("frames read        100 (0 corrupt"),
        "{stdout}"
    );
    assert!(stdout.contains("tracks started"), "{stdout}");

    let (header, rows) = read_rows(&out_csv);
    assert_eq!(header, ["t", "frame", "u", "v", "area", "w", "h", "track"]);
    let dets: Vec<Detection> = rows
        .iter()
        .map(|r| {
            assert_eq!(r.len(), 8, "{r:?}");
            let frame: u64 = r[1].parse().unwrap();
            let t: f64 = r[0].parse().unwrap();
            assert!(
                (t - frame as f64 / 25.0).abs() < 1e-6,
                "t is the file position: {r:?}"
            );
            Detection {
                frame,
                u: r[2].parse().unwrap(),
                v: r[3].parse().unwrap(),
                area: r[4].parse().unwrap(),
            }
        })
        .collect();
    let s = VisionScore::score(&truth, &dets, 25.0, 1.0);
    assert_eq!(s.on_bird, 0, "{s:?}");
    assert_eq!(s.off_drone, 0, "{s:?}");
    assert!(s.coverage >= 0.95, "coverage {}", s.coverage);
    assert!(
        s.centroid_median_px <= 0.3 && s.centroid_p95_px <= 1.0,
        "{s:?}"
    );
    assert!(s.area_median <= 0.10, "{s:?}");
}

#[test]
fn corrupt_frame_in_the_middle_is_skipped_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let (video_path, _, _) = render(dir.path());
    let mut bytes = std::fs::read(&video_path).unwrap();
    let sois: Vec<usize> = bytes
        .windows(3)
        .enumerate()
        .filter(|(_, w)| w == &[0xff, 0xd8, 0xff])
        .map(|(i, _)| i)
        .collect();
    for b in &mut bytes[sois[50]..sois[50] + 400] {
        *b = 0;
    }
    std::fs::write(&video_path, &bytes).unwrap();
    let out_csv = dir.path().join("f.csv");
    let out = groundcam()
        .args(["detect", "--video"])
        .arg(&video_path)
        .arg("--out")
        .arg(&out_csv)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("frames read        99 (1 corrupt, skipped)"),
        "{stdout}"
    );
    let (_, rows) = read_rows(&out_csv);
    assert!(rows.iter().all(|r| r[1] != "50"));
    assert!(
        rows.iter().any(|r| r[1] == "51"),
        "tracking continues after the bad frame"
    );
}

#[test]
fn bad_inputs_exit_2_with_one_line_naming_the_source() {
    let dir = tempfile::tempdir().unwrap();
    let out_csv = dir.path().join("f.csv");
    let missing = dir.path().join("missing.avi");
    let junk = dir.path().join("junk.avi");
    std::fs::write(&junk, vec![0x5au8; 50_000]).unwrap();
    let zero = dir.path().join("zero.avi");
    video::write_mjpg(&flight(), &zero, Some(0)).unwrap();
    for (video_path, what) in [
        (&missing, "cannot open"),
        (&junk, "not a video"),
        (&zero, "no frames"),
    ] {
        let out = groundcam()
            .args(["detect", "--video"])
            .arg(video_path)
            .arg("--out")
            .arg(&out_csv)
            .output()
            .unwrap();
        assert_eq!(
            out.status.code(),
            Some(2),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let line = one_error_line(&out);
        assert!(
            line.contains(&video_path.display().to_string()) && line.contains(what),
            "{line}"
        );
    }
    let out = groundcam()
        .args(["detect", "--camera", "97", "--out"])
        .arg(&out_csv)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(one_error_line(&out).contains("camera 97: "));
    let out = groundcam()
        .args(["detect", "--camera", "webcam", "--out"])
        .arg(&out_csv)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(one_error_line(&out).contains("webcam"));

    let cfg = dir.path().join("site.toml");
    std::fs::write(&cfg, "[vision]\nignore = [[[0, 0], [100, 0], [0, 80]], [[10, 10], [50, 50], [50, 10], [10, 50]]]\n").unwrap();
    let out = groundcam()
        .arg("--config")
        .arg(&cfg)
        .args(["detect", "--video"])
        .arg(&missing)
        .arg("--out")
        .arg(&out_csv)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let line = one_error_line(&out);
    assert!(
        line.contains("site.toml") && line.contains("vision.ignore[1]") && line.contains("cross"),
        "{line}"
    );
}

#[test]
fn a_killed_run_keeps_complete_rows() {
    let dir = tempfile::tempdir().unwrap();
    let (video_path, _, _) = render(dir.path());
    let out_csv = dir.path().join("f.csv");
    let mut child = groundcam()
        .args(["detect", "--paced", "--video"])
        .arg(&video_path)
        .arg("--out")
        .arg(&out_csv)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Paced at 25 frames/s, rows are flushed every 25: wait (bounded) until some are on disk.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    let rows_on_disk = || {
        std::fs::read_to_string(&out_csv)
            .map(|t| t.lines().count())
            .unwrap_or(0)
    };
    while rows_on_disk() < 2 {
        assert!(std::time::Instant::now() < deadline, "no rows flushed");
        assert!(
            child.try_wait().unwrap().is_none(),
            "detect ended before it was killed"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let text = std::fs::read_to_string(&out_csv).unwrap();
    assert!(text.ends_with('\n'), "no half-written row");
    let mut rdr = csv::Reader::from_path(&out_csv).unwrap();
    let n = rdr
        .records()
        .map(|r| assert_eq!(r.unwrap().len(), 8))
        .count();
    assert!((1..100).contains(&n), "{n} rows");
}
