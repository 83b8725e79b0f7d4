//! `groundcam sim`: the operator's whole workflow on a simulated flight.
//!
//! 1. **Collection** (GNSS good): the scenario's collect phase is rendered through its ground
//!    camera and run through the vision front end; the simulated autopilot's telemetry for the
//!    same minutes is written as the session tlog. Both go into a `collect`-style session
//!    folder (`DIR/collect/`), which is labelled and trained exactly as `train --session` does.
//!    This part runs as fast as the machine allows: nothing in it depends on wall time.
//! 2. **Landing** (GNSS lost): the simulated autopilot runs on a UDP loopback socket in real
//!    time, the rendered camera delivers frames at their exposure times, and the real bridge
//!    (`run_bridge`, unchanged) sends VISION_POSITION_ESTIMATE to it.
//! 3. **Scoring**: what the vehicle received, against the true trajectory in its EKF frame
//!    ([`crate::sitl::score`]), what the vehicle's own EKF3 model made of it (its estimate
//!    against the truth in the outage, gate rejections, resets, timeouts, yaw fusion:
//!    [`crate::sitl::score::score_vehicle`]), plus the unsmoothed regressor output against
//!    the same truth (the smoother's benefit, measured), metrics JSON and the paper's plots.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use nalgebra::Vector3;
use serde::Serialize;

use crate::app::plots::{write_plots, PlotData};
use crate::app::sitl_run::{fly_bridge, FlightSetup};
use crate::bridge::core::FrameDecision;
use crate::bridge::run::BridgeReport;
use crate::bridge::vision_thread::SourceFactory;
use crate::cli::SimArgs;
use crate::clock::SystemClock;
use crate::config::Settings;
use crate::error::{Error, Result};
use crate::features::FeatureWriter;
use crate::geo::autopilot::{EkfFrame, NedConvention, SiteToEkf};
use crate::regress::metrics::{metrics, Metrics};
use crate::regress::model_file::Validation;
use crate::regress::settings::SplitKind;
use crate::regress::RegressorKind;
use crate::session::{SessionInfo, SessionPaths};
use crate::sitl::autopilot::SimAutopilot;
use crate::sitl::offline::{fly_offline, FrameRecord, OfflineSetup};
use crate::sitl::scenario::Scenario;
use crate::sitl::score::{score, score_vehicle, RunScore, ScoreInput, VehicleEstimateScore};
use crate::sitl::trajectory::Phase;
use crate::sitl::vehicle::{run_offline, write_tlog};
use crate::sitl::world::{FrameTruth, Timing, World, WorldSource};
use crate::vision::site_background::Recording;
use crate::vision::{FrameSource, VisionPipeline};
use crate::workflow::model::{estimator_for, site_point};
use crate::workflow::progress::Step;

/// Everything a sim run measured (the `--json` object; DESIGN.md §4 fields at the top).
#[derive(Debug, Clone, Serialize)]
pub struct SimReport {
    pub scenario: String,
    #[serde(flatten)]
    pub score: RunScore,
    /// What the vehicle made of them: its EKF3 model's estimate against the truth in the
    /// outage, gate rejections, resets, timeouts, yaw fusion.
    pub vehicle_estimate: VehicleEstimateScore,
    /// The regressor's own positions (before the 3D smoother) against the same truth, for
    /// the frames whose estimate was sent.
    pub metrics_unsmoothed: Metrics,
    /// The bridge's own capture → write latency, ms.
    pub bridge_latency_ms: LatencyPair,
    /// Detection + tracking per frame on the landing, ms (p50).
    pub processing_p50_ms: f64,
    /// Estimates the integrity gate refused on the landing, by reason.
    pub refused: crate::integrity::RefusalCounts,
    /// What the tracker followed, frame by frame (simulated time only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tracking: Option<TrackingScore>,
    /// The trained model's validation (random and time-blocked splits) on the collection.
    pub training: Validation,
    /// Collection frames with a confirmed track / labelled for training.
    pub collection_frames: u64,
    pub collection_tracked: u64,
    /// Where the outputs went.
    pub out_dir: PathBuf,
    pub plots: Vec<PathBuf>,
    /// SIGINT/SIGTERM cut the landing short: the scores cover only part of it.
    pub interrupted: bool,
}

/// What the tracker followed on the landing, against the renderer's truth.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct TrackingScore {
    /// Frames whose primary measurement was not on the drone, and of those the ones nearer a
    /// bird or insect than the drone.
    pub off_drone_frames: u64,
    pub bird_frames: u64,
    /// Of the estimates sent, those from a frame not on the drone.
    pub sent_off_drone: u64,
    /// First estimate received in the first outage, seconds after the drone was first
    /// visible to the bridge in it (the bridge may start after the outage began).
    pub first_after_visible_s: Option<f64>,
    /// Closest a bird or insect came to the drone in the image during the first outage, px.
    pub closest_bird_px: Option<f64>,
}

/// A measurement farther than this from the drone's true centroid (px), or than half its
/// box, is not on the drone.
const ON_DRONE_PX: f64 = 8.0;

fn tracking_score(
    truth: &[FrameTruth],
    log: &[FrameRecord],
    vision_rx_s: &[f64],
    outage: (f64, f64),
) -> TrackingScore {
    let mut t = TrackingScore::default();
    for (f, r) in truth.iter().zip(log) {
        let (Some(o), Some(d)) = (r.obs, f.drone_px) else {
            continue;
        };
        let to_drone = (o.u - d.0).hypot(o.v - d.1);
        if to_drone <= ON_DRONE_PX.max(0.5 * o.w.max(o.h) as f64) {
            continue;
        }
        t.off_drone_frames += 1;
        let to_bird = f.nearest_bird_px.map(|b| (o.u - b.0).hypot(o.v - b.1));
        t.bird_frames += to_bird.is_some_and(|b| b < to_drone) as u64;
        t.sent_off_drone += (r.decision == FrameDecision::Sent) as u64;
    }
    let in_outage = |f: &&FrameTruth| f.t_s >= outage.0 && f.t_s < outage.1;
    t.closest_bird_px = truth
        .iter()
        .filter(in_outage)
        .filter_map(|f| {
            let (d, b) = (f.drone_px?, f.nearest_bird_px?);
            Some((d.0 - b.0).hypot(d.1 - b.1))
        })
        .min_by(f64::total_cmp);
    let visible = truth
        .iter()
        .filter(in_outage)
        .find(|f| f.visible)
        .map(|f| f.t_s);
    t.first_after_visible_s = visible.and_then(|v| {
        vision_rx_s
            .iter()
            .find(|&&rx| rx >= outage.0 && rx < outage.1)
            .map(|rx| rx - v)
    });
    t
}

/// p50/p99 pair, ms.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct LatencyPair {
    pub p50: f64,
    pub p99: f64,
}

/// Resolve `--scenario`: a file if one exists at that path, else an embedded name.
pub fn load_scenario(arg: Option<&str>) -> Result<Scenario> {
    let arg = arg.unwrap_or("default");
    let path = Path::new(arg);
    if path.exists() {
        return Scenario::load(path);
    }
    let name = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or(arg)
        .to_string();
    Scenario::embedded(&name).ok_or_else(|| {
        let names: Vec<&str> = crate::sitl::scenario::EMBEDDED
            .iter()
            .map(|e| e.0)
            .collect();
        Error::Usage(format!(
            "scenario {arg}: no such file, and no embedded scenario of that name ({})",
            names.join(", ")
        ))
    })
}

/// Run the whole workflow of `scenario` into `out_dir`; progress and the training report go
/// to `log`.
pub fn simulate(
    scenario: &Scenario,
    settings: &Settings,
    out_dir: &Path,
    timing: LandingClock,
    log: &mut dyn std::io::Write,
) -> Result<SimReport> {
    std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, "create", e))?;
    let world = Arc::new(World::new(scenario)?);
    let (collect, outages, first_outage) = flight_windows(scenario, &world)?;

    // 1. Collection session and training.
    let session_dir = out_dir.join("collect");
    let (frames, tracked) = record_collection(&world, &collect, settings, &session_dir)?;
    let model_path = out_dir.join("model.json");
    let input = crate::workflow::training::session_input(&session_dir, None, None, settings)?;
    let model = crate::workflow::training::train_and_save(
        &input,
        RegressorKind::Best,
        SplitKind::Blocked,
        settings,
        &model_path,
        log,
    )?;

    // 2. Landing with the bridge, in real time.
    // In the field the bridge runs from take-off, long before GNSS fails: by then it has the
    // fix, the EKF origin, the attitude stream and a settled primary track. The landing run
    // starts `[run] lead_s` before the outage (overlapping the end of the collection if need
    // be) to stand for that.
    let begin_s = (first_outage.0 - scenario.run.lead_s).max(0.0);
    let end_s = world.trajectory.duration_s();
    let step = Step::start(&format!(
        "flying {:.0} s with the bridge (GNSS lost at {:.1} s)",
        end_s - begin_s,
        first_outage.0 - begin_s
    ));
    let landing = match timing {
        LandingClock::RealTime => {
            fly_landing(&world, settings, &model_path, out_dir, begin_s, end_s)?
        }
        LandingClock::Simulated => {
            fly_landing_offline(&world, settings, &model_path, out_dir, begin_s, end_s)?
        }
    };
    step.finish();

    // 3. Scores.
    let vehicle = &landing.vehicle;
    let run = score(
        &ScoreInput {
            vision: &landing.vision,
            start_monotonic_us: landing.start_us,
            outages: &outages,
            recover_after_s: settings.gnss.recover_after_s,
            frames: &landing.frames,
        },
        |t, origin| Some(vehicle.truth_in_ekf(t, origin)),
    );
    let vehicle_estimate = score_vehicle(&vehicle.ekf_logs(), &outages, |t| {
        vehicle.truth(t).position_ned_m
    });
    let LandingOutputs { raw, truth, plots } =
        write_landing_outputs(scenario, &world, &landing, out_dir)?;
    let rx_s: Vec<f64> = landing
        .vision
        .iter()
        .map(|v| v.t_us as f64 * 1e-6)
        .collect();
    let tracking = (!landing.frame_log.is_empty())
        .then(|| tracking_score(&landing.frames, &landing.frame_log, &rx_s, first_outage));
    let report = SimReport {
        scenario: scenario.name.clone(),
        score: run,
        vehicle_estimate,
        metrics_unsmoothed: metrics(&raw, &truth, None),
        bridge_latency_ms: LatencyPair {
            p50: landing.bridge.latency.p50,
            p99: landing.bridge.latency.p99,
        },
        processing_p50_ms: landing.bridge.processing.p50,
        refused: landing.bridge.refusals,
        tracking,
        training: model.validation.clone(),
        collection_frames: frames,
        collection_tracked: tracked,
        out_dir: out_dir.to_path_buf(),
        plots,
        interrupted: landing.interrupted,
    };
    let json = serde_json::to_string_pretty(&report).expect("report serialises");
    let path = out_dir.join("metrics.json");
    std::fs::write(&path, json + "\n").map_err(|e| Error::io(&path, "write", e))?;
    Ok(report)
}

/// Spans of flight time, (start, end) s.
type Windows = Vec<(f64, f64)>;

/// The scenario's collection windows and GNSS outages (s of flight time), and the first
/// outage; an error naming the scenario when it has no collection or no outage.
fn flight_windows(scenario: &Scenario, world: &World) -> Result<(Windows, Windows, (f64, f64))> {
    let collect = scenario.phase_windows(&world.trajectory, Phase::Collect);
    if collect.is_empty() {
        return Err(Error::bad_input(
            format!("<scenario {}>", scenario.name),
            "no segment has phase = \"collect\": nothing to train on",
        ));
    }
    let outages: Vec<(f64, f64)> = scenario
        .outages(&world.trajectory)?
        .iter()
        .map(|o| (o.start_s, o.end_s))
        .collect();
    let first_outage = outages.first().copied().ok_or_else(|| {
        Error::bad_input(
            format!("<scenario {}>", scenario.name),
            "no [[gnss_outage]]: the bridge would never send",
        )
    })?;
    Ok((collect, outages, first_outage))
}

/// What [`write_landing_outputs`] leaves for the report.
struct LandingOutputs {
    /// The regressor's positions (before the smoother) of every sent estimate, EKF NED, m.
    raw: Vec<Vector3<f64>>,
    /// The truth at each of them, EKF NED, m.
    truth: Vec<Vector3<f64>>,
    /// The plot files written.
    plots: Vec<PathBuf>,
}

/// The landing's outputs a user reads: `frames.csv` (simulated time only), `estimates.csv`
/// and the plots.
fn write_landing_outputs(
    scenario: &Scenario,
    world: &World,
    landing: &Landing,
    out_dir: &Path,
) -> Result<LandingOutputs> {
    let vehicle = &landing.vehicle;
    let origin = vehicle.origin();
    let (mut raw, mut smooth, mut truth, mut t_s) = (vec![], vec![], vec![], vec![]);
    if let Some(o) = origin {
        for e in &landing.bridge.estimates {
            let t = (e.capture_us as f64 - landing.start_us as f64) * 1e-6;
            raw.push(Vector3::from(e.raw_ned));
            smooth.push(Vector3::from(e.ned));
            truth.push(vehicle.truth_in_ekf(t, o));
            t_s.push(t);
        }
    }
    if !landing.frame_log.is_empty() {
        write_frames_csv(
            &out_dir.join("frames.csv"),
            &landing.frames,
            &landing.frame_log,
        )?;
    }
    write_estimates_csv(
        &out_dir.join("estimates.csv"),
        &landing.bridge.estimates,
        &t_s,
        &truth,
    )?;
    let camera = origin.map(|o| {
        SiteToEkf::new(
            scenario.site_origin(),
            EkfFrame::new(o, NedConvention::ArduPilot),
        )
        .point(&world.camera.centre)
    });
    let plots = if truth.is_empty() {
        Vec::new()
    } else {
        write_plots(
            &out_dir.join("plots"),
            &PlotData {
                title: &format!("sim {}", scenario.name),
                t_s: &t_s,
                truth: &truth,
                estimate: &smooth,
                camera,
            },
        )?
    };
    Ok(LandingOutputs { raw, truth, plots })
}

/// Render the collection windows into a session folder: `telemetry.tlog` (the autopilot's
/// messages, UNIX-stamped), `features.csv` (frames on the same clock), `session.json` and
/// `background.png` (the site without the drone), as `collect` writes them.
/// Returns (frames, frames with a track).
fn record_collection(
    world: &Arc<World>,
    windows: &[(f64, f64)],
    settings: &Settings,
    dir: &Path,
) -> Result<(u64, u64)> {
    let scenario = &world.scenario;
    let paths = SessionPaths::new(dir);
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, "create", e))?;
    let start_unix_us = (scenario.start_unix_s * 1e6).round() as u64;
    let end_s = windows.last().map_or(0.0, |w| w.1) + 1.0;
    let mut vehicle = SimAutopilot::from_scenario(scenario)?;
    let telemetry = run_offline(&mut vehicle, (end_s * 1e6) as u64);
    write_tlog(&paths.telemetry(), &telemetry, start_unix_us)?;

    let truth = Arc::new(Mutex::new(Vec::new()));
    let mut source = WorldSource::new(
        world.clone(),
        windows,
        Timing::Free {
            base_us: start_unix_us as i64,
        },
        truth,
    );
    let info = source.info().clone();
    SessionInfo::of_source(
        Some("sim"),
        &info,
        scenario.start_unix_s,
        "sim (offline)".into(),
        false,
        serde_json::to_value(settings).unwrap_or_default(),
    )
    .save(&paths.info())?;
    let mut pipeline = VisionPipeline::new(&settings.vision, &settings.tracking);
    let mut writer = FeatureWriter::create(&paths.features(), true, false)?;
    let bar = crate::workflow::progress::bar(info.frame_count.unwrap_or(0), "collection flight");
    let mut recording = Recording::new(&mut source);
    let s = crate::app::detect::run_detect(
        &mut recording,
        &mut pipeline,
        &mut writer,
        Some(&bar),
        None,
    )?;
    bar.finish_and_clear();
    if let Some(bg) = recording.recorder().median() {
        bg.save(&paths.background())?;
    }
    Ok((s.frames, s.with_track))
}

/// How the landing is flown.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LandingClock {
    /// In real time, the vehicle on a UDP loopback socket (what a user's bridge does).
    RealTime,
    /// On simulated time, no socket ([`crate::sitl::offline`]): reproducible, fast.
    Simulated,
}

struct Landing {
    vehicle: SimAutopilot,
    vision: Vec<crate::sitl::vehicle::ReceivedVision>,
    start_us: u64,
    frames: Vec<FrameTruth>,
    bridge: BridgeReport,
    /// What the bridge did with every frame (simulated time only).
    frame_log: Vec<FrameRecord>,
    interrupted: bool,
}

fn fly_landing(
    world: &Arc<World>,
    settings: &Settings,
    model_path: &Path,
    out_dir: &Path,
    begin_s: f64,
    end_s: f64,
) -> Result<Landing> {
    let (estimator, file) = estimator_for(model_path, settings)?;
    let mut vehicle = SimAutopilot::from_scenario(&world.scenario)?;
    let begin_us = (begin_s * 1e6).round() as u64;
    // Fly the vehicle up to the start of the landing run without anyone listening.
    let _ = run_offline(&mut vehicle, begin_us);
    let truth = Arc::new(Mutex::new(Vec::new()));
    let (w, t) = (world.clone(), truth.clone());
    let flight = fly_bridge(
        vehicle,
        settings,
        estimator,
        SystemClock::shared(),
        FlightSetup {
            begin_us,
            tlog: Some(out_dir.join("landing.tlog")),
            site: site_point(&file),
        },
        move |clock, start_us| -> SourceFactory {
            Box::new(move || {
                Ok(Box::new(WorldSource::new(
                    w,
                    &[(begin_s, end_s)],
                    Timing::Live {
                        clock,
                        base_us: start_us as i64,
                    },
                    t,
                )) as Box<dyn FrameSource>)
            })
        },
    )?;
    let frames = truth.lock().unwrap().clone();
    Ok(Landing {
        vehicle: flight.vehicle,
        vision: flight.vision,
        start_us: flight.start_us,
        frames,
        bridge: flight.bridge,
        frame_log: Vec::new(),
        interrupted: flight.interrupted,
    })
}

/// The landing on simulated time: the same world, vehicle and bridge stages as
/// [`fly_landing`], stepped by [`crate::sitl::offline::fly_offline`].
fn fly_landing_offline(
    world: &Arc<World>,
    settings: &Settings,
    model_path: &Path,
    out_dir: &Path,
    begin_s: f64,
    end_s: f64,
) -> Result<Landing> {
    let (estimator, file) = estimator_for(model_path, settings)?;
    let mut vehicle = SimAutopilot::from_scenario(&world.scenario)?;
    let begin_us = (begin_s * 1e6).round() as u64;
    let _ = run_offline(&mut vehicle, begin_us);
    let start_us = OFFLINE_START_US;
    let truth = Arc::new(Mutex::new(Vec::new()));
    let source = WorldSource::new(
        world.clone(),
        &[(begin_s, end_s)],
        Timing::Free {
            base_us: start_us as i64,
        },
        truth.clone(),
    );
    let flight = fly_offline(
        vehicle,
        settings,
        estimator,
        Box::new(source),
        OfflineSetup {
            begin_us,
            start_us,
            site: site_point(&file),
            unix_at_zero_us: (world.scenario.start_unix_s * 1e6).round() as u64,
            tlog: Some(out_dir.join("landing.tlog")),
        },
    )?;
    let frames = truth.lock().unwrap().clone();
    Ok(Landing {
        vehicle: flight.vehicle,
        vision: flight.vision,
        start_us: flight.start_us,
        frames,
        bridge: flight.bridge,
        frame_log: flight.frames,
        interrupted: false,
    })
}

/// One row per landing frame: the truth (drone visible, where; the nearest bird), what the
/// bridge expected, what the tracker measured and what became of it.
fn write_frames_csv(path: &Path, truth: &[FrameTruth], log: &[FrameRecord]) -> Result<()> {
    let err = |e: csv::Error| Error::Runtime(format!("{}: {e}", path.display()));
    let mut w = csv::Writer::from_path(path).map_err(err)?;
    w.write_record([
        "t",
        "visible",
        "true_u",
        "true_v",
        "bird_px",
        "prior_u",
        "prior_v",
        "prior_radius",
        "track",
        "u",
        "v",
        "area",
        "decision",
    ])
    .map_err(err)?;
    let f = |x: Option<f64>| x.map_or(String::new(), |x| format!("{x:.1}"));
    for (t, r) in truth.iter().zip(log) {
        let bird = t
            .drone_px
            .zip(t.nearest_bird_px)
            .map(|(d, b)| (d.0 - b.0).hypot(d.1 - b.1));
        let decision = match r.decision {
            FrameDecision::Refused(why) => format!("refused:{}", why.name()),
            FrameDecision::Held(why) => format!("held:{why:?}"),
            other => format!("{other:?}").to_lowercase(),
        };
        w.write_record([
            format!("{:.3}", t.t_s),
            (t.visible as u8).to_string(),
            f(t.drone_px.map(|p| p.0)),
            f(t.drone_px.map(|p| p.1)),
            f(bird),
            f(r.prior.map(|p| p.u)),
            f(r.prior.map(|p| p.v)),
            f(r.prior.map(|p| p.radius_px)),
            r.obs.map_or(String::new(), |o| o.track.to_string()),
            f(r.obs.map(|o| o.u)),
            f(r.obs.map(|o| o.v)),
            f(r.obs.map(|o| o.area)),
            decision,
        ])
        .map_err(err)?;
    }
    w.flush().map_err(|e| Error::io(path, "write", e))
}

/// The bridge's monotonic µs at vehicle time 0 on simulated time (any positive constant).
const OFFLINE_START_US: u64 = 1_000_000_000;

/// One row per estimate the bridge sent: capture time (vehicle s), track, position sent,
/// its σ, the regressor's own position and the truth (EKF-origin NED, m).
fn write_estimates_csv(
    path: &Path,
    sent: &[crate::bridge::SentEstimate],
    t_s: &[f64],
    truth: &[Vector3<f64>],
) -> Result<()> {
    let mut w = csv::Writer::from_path(path)
        .map_err(|e| Error::Runtime(format!("{}: {e}", path.display())))?;
    let err = |e: csv::Error| Error::Runtime(format!("{}: {e}", path.display()));
    w.write_record([
        "t", "frame", "track", "n", "e", "d", "sigma_n", "sigma_e", "sigma_d", "raw_n", "raw_e",
        "raw_d", "true_n", "true_e", "true_d",
    ])
    .map_err(err)?;
    for ((e, t), p) in sent.iter().zip(t_s).zip(truth) {
        let mut row = vec![format!("{t:.3}"), e.frame.to_string(), e.track.to_string()];
        row.extend(
            e.ned
                .iter()
                .chain(&e.sigma)
                .chain(&e.raw_ned)
                .chain(p.iter())
                .map(|x| format!("{x:.3}")),
        );
        w.write_record(&row).map_err(err)?;
    }
    w.flush().map_err(|e| Error::io(path, "write", e))
}

/// Print the short human report.
pub fn print_report(r: &SimReport, w: &mut dyn std::io::Write) -> std::io::Result<()> {
    let s = &r.score;
    let m = &s.metrics.axes;
    writeln!(
        w,
        "sim {}: landing with GNSS lost, flown with the bridge",
        r.scenario
    )?;
    writeln!(
        w,
        "  estimates: {} received, first {} after the outage began, {:.1} % of outage frames covered, {:.1} Hz, {} while GNSS was good",
        s.received,
        s.first_estimate_s
            .map_or("never".to_string(), |t| format!("{t:.2} s")),
        100.0 * s.coverage,
        s.rate_hz,
        s.sent_while_good
    )?;
    writeln!(
        w,
        "  error (sent, smoothed): horizontal p95 {:.2} m, vertical p95 {:.2} m | MAD n {:.2} e {:.2} d {:.2} m",
        s.metrics.horizontal_p95, m.d.p95, m.n.mad, m.e.mad, m.d.mad
    )?;
    let i = &s.integrity;
    writeln!(
        w,
        "  integrity: {} estimates off by more than max(5 m, 4σ), largest error {:.2} m | ±1.96σ held {:.0}/{:.0}/{:.0} % of n/e/d errors | refused {} ({})",
        i.violations,
        i.max_error_m,
        100.0 * i.sigma_coverage[0],
        100.0 * i.sigma_coverage[1],
        100.0 * i.sigma_coverage[2],
        r.refused.total(),
        r.refused.summary()
    )?;
    let ve = &r.vehicle_estimate;
    writeln!(
        w,
        "  vehicle's estimate (EKF3 model) in the outage: horizontal p95 {:.2} m, vertical p95 {:.2} m, max {:.2} m | ExtNav fused {}, gate rejections {} (most in 1 s: {})",
        ve.horizontal_p95_m,
        ve.vertical_p95_m,
        ve.horizontal_max_m,
        ve.extnav_fused,
        ve.gate_rejections,
        ve.max_rejections_per_s
    )?;
    let causes: Vec<String> = ve
        .resets
        .iter()
        .map(|x| format!("{:?} {:.2} m", x.cause, x.moved_m))
        .collect();
    writeln!(
        w,
        "  vehicle's EKF: {} position resets ({}) | posTimeout {}, EKF failsafe {} | yaw fused from the message: {} ({} stored{})",
        ve.resets.len(),
        if causes.is_empty() { "none".to_string() } else { causes.join(", ") },
        ve.pos_timeouts,
        ve.failsafes,
        if ve.yaw_fused > 0 { "yes" } else { "no" },
        ve.yaw_stored,
        if ve.yaw_fused > 0 {
            format!(", {} fused, heading error up to {:.1}°", ve.yaw_fused, ve.yaw_fused_max_error_deg)
        } else {
            String::new()
        }
    )?;
    let u = &r.metrics_unsmoothed;
    writeln!(
        w,
        "  error (regressor alone):  horizontal p95 {:.2} m, vertical p95 {:.2} m | MAD n {:.2} e {:.2} d {:.2} m",
        u.horizontal_p95, u.axes.d.p95, u.axes.n.mad, u.axes.e.mad, u.axes.d.mad
    )?;
    writeln!(
        w,
        "  latency capture → vehicle: p50 {:.2} ms, p99 {:.2} ms (bridge capture → written p50 {:.2} ms, p99 {:.2} ms)",
        s.latency_ms.p50, s.latency_ms.p99, r.bridge_latency_ms.p50, r.bridge_latency_ms.p99
    )?;
    writeln!(
        w,
        "  wrote {}/metrics.json, estimates.csv, model.json, collect/ (session), landing.tlog, plots/",
        r.out_dir.display()
    )
}

/// `groundcam sim`.
pub fn run(args: &SimArgs, settings: &Settings) -> anyhow::Result<()> {
    crate::vision::capture::quiet_opencv_logging();
    opencv::core::set_num_threads(1).map_err(|e| Error::Runtime(e.to_string()))?;
    let scenario = load_scenario(args.scenario.as_deref())?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("sim-out").join(&scenario.name));
    let timing = if args.fast {
        LandingClock::Simulated
    } else {
        LandingClock::RealTime
    };
    let report = if args.json {
        simulate(&scenario, settings, &out, timing, &mut std::io::stderr())?
    } else {
        simulate(&scenario, settings, &out, timing, &mut std::io::stdout())?
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_report(&report, &mut std::io::stdout())?;
    }
    if report.interrupted {
        return Err(Error::Interrupted(format!(
            "sim interrupted: the landing was cut short ({} estimates); {}/metrics.json says \"interrupted\": true",
            report.score.received,
            report.out_dir.display()
        ))
        .into());
    }
    Ok(())
}
