//! Inputs of the reliability tests, made here: a synthetic flight's telemetry (tlog) and
//! frames (features CSV, a session folder), small videos, trained models, and a way to run the
//! binary with a watchdog (a command that has not exited after its limit is killed and
//! reported as a hang, never waited on forever).

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use groundcam::features::{write_features, FeatureRow, FeatureTable};
use groundcam::geo::{GeoOrigin, LocalNed};
use groundcam::link::apm;
use groundcam::regress::Observation;
use groundcam::telemetry::tlog_writer::TlogWriter;
use groundcam::telemetry::MavMessage;
use mavlink::{MavHeader, MavlinkVersion};
use nalgebra::Vector3;

/// UNIX µs of the synthetic flight's first record.
pub const T0_US: u64 = 1_766_000_000_000_000;
/// The site origin of the synthetic flight (and of the models trained on it).
pub const ORIGIN: (f64, f64, f64) = (47.397742, 8.545594, 488.0);

/// What a finished command left.
#[derive(Debug)]
pub struct Outcome {
    pub code: Option<i32>,
    /// Still running at the watchdog's limit (then killed).
    pub hung: bool,
    pub stdout: String,
    pub stderr: String,
}

impl Outcome {
    /// The last stderr line (where the one-line error is).
    pub fn error_line(&self) -> &str {
        self.stderr.trim_end().lines().last().unwrap_or("")
    }
}

/// A `groundcam` command with `args`.
pub fn groundcam(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_groundcam"));
    c.args(args).stdin(Stdio::null());
    c
}

/// Run `cmd` to its end; if it has not exited after `limit_s` it is killed and reported as
/// hung (the limit is a watchdog far above the command's normal time, not a measure).
pub fn finish(mut cmd: Command, limit_s: f64, what: &str) -> Outcome {
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start groundcam");
    let (mut out, mut err) = (child.stdout.take().unwrap(), child.stderr.take().unwrap());
    let t_out = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = out.read_to_string(&mut s);
        s
    });
    let t_err = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = err.read_to_string(&mut s);
        s
    });
    let start = Instant::now();
    let mut hung = false;
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if start.elapsed() > Duration::from_secs_f64(limit_s) {
            eprintln!("{what}: still running after {limit_s} s (a hang): killed");
            hung = true;
            let _ = child.kill();
            break child.wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    Outcome {
        code: status.code(),
        hung,
        stdout: t_out.join().unwrap(),
        stderr: t_err.join().unwrap(),
    }
}

/// The flight's position at `t` seconds, site NED metres: a loop over a 100 × 100 m box at
/// 12–28 m height (in the synthetic camera's view).
pub fn position(t: f64) -> Vector3<f64> {
    Vector3::new(
        50.0 + 40.0 * (0.11 * t).sin(),
        50.0 + 40.0 * (0.07 * t).cos(),
        -20.0 - 8.0 * (0.13 * t).sin(),
    )
}

fn origin() -> GeoOrigin {
    GeoOrigin::new(ORIGIN.0, ORIGIN.1, ORIGIN.2)
}

/// Telemetry of `seconds` of the flight as tlog records: the vehicle (system 1) sends
/// HEARTBEAT (1 Hz), GPS_RAW_INT (RTK fixed) and GLOBAL_POSITION_INT (10 Hz), its origin once;
/// a ground station (system 255) sends HEARTBEAT (1 Hz). `with_gpi: false` leaves out
/// GLOBAL_POSITION_INT; `stamp` maps each record's true UNIX µs to the one written.
pub fn write_flight_tlog(path: &Path, seconds: f64, with_gpi: bool, stamp: &dyn Fn(u64) -> u64) {
    let ned = LocalNed::new(origin());
    let mut w = TlogWriter::create(path).unwrap();
    let vehicle = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let gcs = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    let v2 = MavlinkVersion::V2;
    let mut put = |t_us: u64, h: MavHeader, m: MavMessage| {
        w.write_message(stamp(t_us), h, v2, &m).unwrap();
    };
    put(
        T0_US,
        vehicle,
        MavMessage::GPS_GLOBAL_ORIGIN(apm::GPS_GLOBAL_ORIGIN_DATA {
            latitude: (ORIGIN.0 * 1e7).round() as i32,
            longitude: (ORIGIN.1 * 1e7).round() as i32,
            altitude: (ORIGIN.2 * 1e3).round() as i32,
            time_usec: 0,
        }),
    );
    for k in 0..(seconds * 10.0) as u64 {
        let t = k as f64 / 10.0;
        let t_us = T0_US + (t * 1e6) as u64;
        if k % 10 == 0 {
            put(
                t_us,
                vehicle,
                MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
                    custom_mode: 4,
                    mavtype: apm::MavType::MAV_TYPE_QUADROTOR,
                    autopilot: apm::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                    base_mode: apm::MavModeFlag::empty(),
                    system_status: apm::MavState::MAV_STATE_ACTIVE,
                    mavlink_version: 3,
                }),
            );
            put(t_us + 100, gcs, groundcam::link::heartbeat::gcs_heartbeat());
        }
        let g = ned.geodetic(&position(t));
        let (lat, lon, alt) = (
            (g.lat_deg * 1e7).round() as i32,
            (g.lon_deg * 1e7).round() as i32,
            (g.alt_m * 1e3).round() as i32,
        );
        put(
            t_us + 200,
            vehicle,
            MavMessage::GPS_RAW_INT(apm::GPS_RAW_INT_DATA {
                time_usec: t_us,
                fix_type: apm::GpsFixType::GPS_FIX_TYPE_RTK_FIXED,
                lat,
                lon,
                alt,
                eph: 70,
                epv: 120,
                satellites_visible: 24,
                h_acc: 20,
                v_acc: 30,
                ..Default::default()
            }),
        );
        if with_gpi {
            put(
                t_us + 500,
                vehicle,
                MavMessage::GLOBAL_POSITION_INT(apm::GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: (t * 1000.0) as u32 + 5000,
                    lat,
                    lon,
                    alt,
                    relative_alt: ((g.alt_m - ORIGIN.2) * 1e3).round() as i32,
                    ..Default::default()
                }),
            );
        }
    }
    w.flush().unwrap();
}

/// The frames a ground camera at the paper's position sees of the flight, 25 per second
/// (t in UNIX seconds of the flight's clock, unlabelled, as `collect` writes them).
pub fn flight_frames(seconds: f64) -> FeatureTable {
    let cam = groundcam::synth::framing_camera(
        groundcam::synth::paper_camera_position(),
        groundcam::synth::paper_bounds(),
    );
    let rows = (0..(seconds * 25.0) as u64)
        .map(|k| {
            let t = k as f64 / 25.0;
            let fp = cam
                .sphere_footprint(&position(t), groundcam::synth::DRONE_RADIUS_M)
                .unwrap();
            FeatureRow {
                t: T0_US as f64 * 1e-6 + t,
                frame: k,
                obs: Observation {
                    u: fp.u.round(),
                    v: fp.v.round(),
                    area: fp.area.round(),
                    w: None,
                    h: None,
                    att: None,
                },
                track: Some(1),
                ned: None,
            }
        })
        .collect();
    FeatureTable {
        rows,
        has_bbox: false,
        labelled: false,
    }
}

/// A `collect`-style session folder of `seconds` of the flight (features.csv, telemetry.tlog).
pub fn write_session(dir: &Path, seconds: f64) {
    std::fs::create_dir_all(dir).unwrap();
    write_features(&dir.join("features.csv"), &flight_frames(seconds)).unwrap();
    write_flight_tlog(&dir.join("telemetry.tlog"), seconds, true, &|t| t);
}

/// A blank grey MJPG video of `frames` frames at 25 fps, `w` × `h` pixels.
pub fn blank_video(path: &Path, frames: u32, w: u32, h: u32) {
    use opencv::core::{Mat, Scalar, CV_8UC1};
    use opencv::prelude::*;
    let mut writer = groundcam::sim::video::mjpg_writer(path, 25.0, w, h).unwrap();
    let img =
        Mat::new_rows_cols_with_default(h as i32, w as i32, CV_8UC1, Scalar::all(128.0)).unwrap();
    for _ in 0..frames {
        writer.write(&img).unwrap();
    }
    writer.release().unwrap();
}

/// Labelled synthetic features (the paper's protocol) written by `groundcam synth`.
pub fn synth_csv(dir: &Path, name: &str, n: usize, seed: u64) -> PathBuf {
    let p = dir.join(name);
    let o = finish(
        groundcam(&[
            "synth",
            "--n",
            &n.to_string(),
            "--seed",
            &seed.to_string(),
            "--out",
            p.to_str().unwrap(),
        ]),
        60.0,
        "synth",
    );
    assert_eq!(o.code, Some(0), "{o:?}");
    p
}

/// A model of `regressor` trained by `groundcam train` on `features`, placed at [`ORIGIN`].
pub fn train_model(features: &Path, regressor: &str, out: &Path) {
    let origin = format!("{},{},{}", ORIGIN.0, ORIGIN.1, ORIGIN.2);
    let o = finish(
        groundcam(&[
            "train",
            "--features",
            features.to_str().unwrap(),
            "--regressor",
            regressor,
            "--origin",
            &origin,
            "--out",
            out.to_str().unwrap(),
        ]),
        120.0,
        "train",
    );
    assert_eq!(o.code, Some(0), "{o:?}");
}
