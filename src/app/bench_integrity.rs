//! `groundcam bench integrity`: the integrity targets on randomized scenes.
//!
//! Each scene ([`crate::sitl::scenes`]) is flown through the whole workflow on simulated time
//! — collection with GNSS good, training, then the landing with GNSS lost and the real bridge
//! stages on the simulated vehicle — in three ways: the bridge running since long before the
//! loss, restarted a few seconds after it, and started while the drone hovers still. Scenes
//! come in two halves of seeds: the tuning half may be looked at while choosing thresholds,
//! the held-out half is only reported (it stands for a user's site). Each row shows, next to
//! what was sent, what the vehicle's EKF3 model made of it (`ekf*` columns).

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use serde::Serialize;

use crate::app::sim::{simulate, LandingClock, SimReport};
use crate::cli::{BenchIntegrityArgs, SceneHalf};
use crate::config::Settings;
use crate::error::Error;
use crate::sitl::flight::Segment;
use crate::sitl::scenes::{scene, Variant, HELD_OUT_SEEDS, TUNING_SEEDS};

/// One scene flown one way.
#[derive(Debug, Clone, Serialize)]
pub struct SceneRow {
    pub half: &'static str,
    pub seed: u64,
    pub variant: Variant,
    /// Distance of the pad from the camera, metres.
    pub pad_range_m: f64,
    /// Estimates off the truth by more than max(5 m, 4σ).
    pub violations: u64,
    pub max_error_m: f64,
    /// Share of drone-visible outage frames with an estimate.
    pub coverage: f64,
    /// Outage start → first estimate, s.
    pub first_estimate_s: Option<f64>,
    /// Drone first visible to the bridge in the outage → first estimate, s.
    pub first_after_visible_s: Option<f64>,
    /// Landing frames whose primary was on a bird or insect; not on the drone at all; and
    /// estimates sent from such frames.
    pub bird_frames: u64,
    pub off_drone_frames: u64,
    pub sent_off_drone: u64,
    pub horizontal_p95_m: f64,
    pub vertical_p95_m: f64,
    pub refused: u64,
    /// The vehicle's own estimate (EKF3 model) in the outage: horizontal and vertical p95,
    /// largest horizontal error, m; ExtNav samples the EKF's gate rejected; position resets
    /// and the largest, m; posTimeouts plus EKF failsafes.
    pub ekf_horizontal_p95_m: f64,
    pub ekf_vertical_p95_m: f64,
    pub ekf_max_m: f64,
    pub ekf_rejections: u64,
    pub ekf_resets: u64,
    pub ekf_largest_reset_m: f64,
    pub ekf_timeouts: u64,
    /// Why the run could not be flown (training refused the collection, say): nothing was
    /// sent, which is safe, but no target is met.
    pub error: Option<String>,
}

/// The targets, as the issue states them.
const MAX_FIRST_AFTER_VISIBLE_S: f64 = 3.0;
const MIN_COVERAGE: f64 = 0.95;

/// Horizontal distance of the scenario's landing pad from its camera, metres (NaN without a
/// landing).
pub(crate) fn pad_range(s: &crate::sitl::scenario::Scenario) -> f64 {
    s.flight
        .segments
        .iter()
        .find_map(|seg| match seg {
            Segment::Landing { pad_ned_m, .. } => {
                let c = s.camera.position_ned_m;
                Some((pad_ned_m[0] - c[0]).hypot(pad_ned_m[1] - c[1]))
            }
            _ => None,
        })
        .unwrap_or(f64::NAN)
}

fn row(half: &'static str, seed: u64, variant: Variant, range: f64, r: &SimReport) -> SceneRow {
    let t = r.tracking.unwrap_or_default();
    SceneRow {
        half,
        seed,
        variant,
        pad_range_m: range,
        violations: r.score.integrity.violations,
        max_error_m: r.score.integrity.max_error_m,
        coverage: r.score.coverage,
        first_estimate_s: r.score.first_estimate_s,
        first_after_visible_s: t.first_after_visible_s,
        bird_frames: t.bird_frames,
        off_drone_frames: t.off_drone_frames,
        sent_off_drone: t.sent_off_drone,
        horizontal_p95_m: r.score.metrics.horizontal_p95,
        vertical_p95_m: r.score.metrics.axes.d.p95,
        refused: r.refused.total(),
        ekf_horizontal_p95_m: r.vehicle_estimate.horizontal_p95_m,
        ekf_vertical_p95_m: r.vehicle_estimate.vertical_p95_m,
        ekf_max_m: r.vehicle_estimate.horizontal_max_m,
        ekf_rejections: r.vehicle_estimate.gate_rejections,
        ekf_resets: r.vehicle_estimate.resets.len() as u64,
        ekf_largest_reset_m: r.vehicle_estimate.largest_reset_m,
        ekf_timeouts: r.vehicle_estimate.pos_timeouts + r.vehicle_estimate.failsafes,
        error: None,
    }
}

fn failed_row(half: &'static str, seed: u64, variant: Variant, range: f64, e: String) -> SceneRow {
    SceneRow {
        half,
        seed,
        variant,
        pad_range_m: range,
        violations: 0,
        max_error_m: 0.0,
        coverage: 0.0,
        first_estimate_s: None,
        first_after_visible_s: None,
        bird_frames: 0,
        off_drone_frames: 0,
        sent_off_drone: 0,
        horizontal_p95_m: f64::NAN,
        vertical_p95_m: f64::NAN,
        refused: 0,
        ekf_horizontal_p95_m: f64::NAN,
        ekf_vertical_p95_m: f64::NAN,
        ekf_max_m: f64::NAN,
        ekf_rejections: 0,
        ekf_resets: 0,
        ekf_largest_reset_m: 0.0,
        ekf_timeouts: 0,
        error: Some(e),
    }
}

/// Whether a row meets the integrity targets (what fails, empty when all pass).
pub fn failures(r: &SceneRow) -> Vec<String> {
    let mut f = Vec::new();
    if let Some(e) = &r.error {
        f.push(format!("not flown: {e}"));
        return f;
    }
    if r.violations > 0 {
        f.push(format!(
            "{} sent beyond max(5 m, 4σ) of the truth",
            r.violations
        ));
    }
    if r.sent_off_drone > 0 {
        f.push(format!(
            "{} sent from a track off the drone",
            r.sent_off_drone
        ));
    }
    if r.bird_frames > 0 {
        f.push(format!("a bird held the primary {} frames", r.bird_frames));
    }
    if r.coverage < MIN_COVERAGE {
        f.push(format!("coverage {:.1} %", 100.0 * r.coverage));
    }
    match r.first_after_visible_s {
        Some(t) if t <= MAX_FIRST_AFTER_VISIBLE_S => {}
        Some(t) => f.push(format!(
            "first estimate {t:.1} s after the drone was visible"
        )),
        None => f.push("no estimate".into()),
    }
    f
}

/// Run `work` on every job with `workers` threads (one core each), handing each result to
/// `report` as it comes; the results in the order they finished, or the first error (the
/// workers stop taking jobs after it).
pub(crate) fn in_parallel<J: Send, R: Send>(
    jobs: Vec<J>,
    workers: usize,
    work: impl Fn(J) -> crate::Result<R> + Sync,
    report: impl Fn(&R) + Sync,
) -> crate::Result<Vec<R>> {
    let queue = Mutex::new(jobs.into_iter());
    let rows = Mutex::new(Vec::new());
    let error = Mutex::new(None);
    std::thread::scope(|sc| {
        for _ in 0..workers.max(1) {
            sc.spawn(|| loop {
                if error.lock().expect("error").is_some() {
                    return;
                }
                let Some(job) = queue.lock().expect("queue").next() else {
                    return;
                };
                match work(job) {
                    Ok(r) => {
                        report(&r);
                        rows.lock().expect("rows").push(r);
                    }
                    Err(e) => {
                        error.lock().expect("error").get_or_insert(e);
                        return;
                    }
                }
            });
        }
    });
    match error.into_inner().expect("error") {
        Some(e) => Err(e),
        None => Ok(rows.into_inner().expect("rows")),
    }
}

/// Write a generated scenario as `DIR/scenario.toml`: `groundcam sim --scenario
/// DIR/scenario.toml` flies it again.
pub(crate) fn write_scenario(dir: &Path, s: &crate::sitl::scenario::Scenario) -> crate::Result<()> {
    let text =
        toml::to_string(s).map_err(|e| Error::Runtime(format!("{} as TOML: {e}", s.name)))?;
    let path = dir.join("scenario.toml");
    std::fs::write(&path, text).map_err(|e| Error::io(&path, "write", e))
}

/// The first `per_half` seeds of each half asked for, with the half's name.
pub(crate) fn seeds(half: SceneHalf, per_half: usize) -> Vec<(&'static str, u64)> {
    let mut out = Vec::new();
    if matches!(half, SceneHalf::Tuning | SceneHalf::Both) {
        out.extend(TUNING_SEEDS.take(per_half).map(|s| ("tuning", s)));
    }
    if matches!(half, SceneHalf::HeldOut | SceneHalf::Both) {
        out.extend(HELD_OUT_SEEDS.take(per_half).map(|s| ("held-out", s)));
    }
    out
}

fn fly(
    settings: &Settings,
    dir: &Path,
    half: &'static str,
    seed: u64,
    variant: Variant,
) -> crate::Result<SceneRow> {
    let s = scene(seed, variant)?;
    let out = dir.join(&s.name);
    std::fs::create_dir_all(&out).map_err(|e| Error::io(&out, "create", e))?;
    write_scenario(&out, &s)?;
    Ok(
        match simulate(
            &s,
            settings,
            &out,
            LandingClock::Simulated,
            &mut std::io::sink(),
        ) {
            Ok(r) => row(half, seed, variant, pad_range(&s), &r),
            Err(e) => failed_row(half, seed, variant, pad_range(&s), e.to_string()),
        },
    )
}

fn print_row(r: &SceneRow) {
    let opt = |x: Option<f64>| x.map_or("  -  ".to_string(), |t| format!("{t:5.2}"));
    let f = failures(r);
    println!(
        "{:8} {:>6} {:8} {:6.1} {:5} {:7.2} {:6.1} {} {} {:5} {:5} {:5} {:6.2} {:6.2} {:5} | {:6.2} {:6.2} {:6.2} {:5} {:5} {:6.2} {:5}  {}",
        r.half,
        r.seed,
        r.variant.name(),
        r.pad_range_m,
        r.violations,
        r.max_error_m,
        100.0 * r.coverage,
        opt(r.first_estimate_s),
        opt(r.first_after_visible_s),
        r.bird_frames,
        r.off_drone_frames,
        r.sent_off_drone,
        r.horizontal_p95_m,
        r.vertical_p95_m,
        r.refused,
        r.ekf_horizontal_p95_m,
        r.ekf_vertical_p95_m,
        r.ekf_max_m,
        r.ekf_rejections,
        r.ekf_resets,
        r.ekf_largest_reset_m,
        r.ekf_timeouts,
        if f.is_empty() {
            "ok".to_string()
        } else {
            f.join("; ")
        }
    );
}

fn summary(half: &str, rows: &[&SceneRow]) {
    if rows.is_empty() {
        return;
    }
    let n = rows.len();
    let failing = rows.iter().filter(|r| !failures(r).is_empty()).count();
    let violations: u64 = rows.iter().map(|r| r.violations).sum();
    let birds: u64 = rows.iter().map(|r| r.bird_frames).sum();
    let off: u64 = rows.iter().map(|r| r.sent_off_drone).sum();
    let min_cov = rows.iter().map(|r| r.coverage).fold(1.0, f64::min);
    let worst_first = rows
        .iter()
        .map(|r| r.first_after_visible_s.unwrap_or(f64::INFINITY))
        .fold(0.0, f64::max);
    let mut hp: Vec<f64> = rows
        .iter()
        .map(|r| r.horizontal_p95_m)
        .filter(|x| x.is_finite())
        .collect();
    hp.sort_by(f64::total_cmp);
    if hp.is_empty() {
        hp.push(f64::NAN);
    }
    let n_hp = hp.len();
    let mut ekf: Vec<f64> = rows
        .iter()
        .map(|r| r.ekf_horizontal_p95_m)
        .filter(|x| x.is_finite())
        .collect();
    ekf.sort_by(f64::total_cmp);
    if ekf.is_empty() {
        ekf.push(f64::NAN);
    }
    let rejections: u64 = rows.iter().map(|r| r.ekf_rejections).sum();
    let timeouts: u64 = rows.iter().map(|r| r.ekf_timeouts).sum();
    let resets: u64 = rows.iter().map(|r| r.ekf_resets).sum();
    let largest_reset = rows
        .iter()
        .map(|r| r.ekf_largest_reset_m)
        .fold(0.0, f64::max);
    println!(
        "{half}: {n} runs, {failing} miss a target | sent beyond max(5 m, 4σ) {violations}, sent from off-drone tracks {off}, bird-primary frames {birds} | coverage min {:.1} % | first estimate after the drone is visible: worst {worst_first:.2} s | horizontal p95 median {:.2} m, worst {:.2} m",
        100.0 * min_cov,
        hp[n_hp / 2],
        hp[n_hp - 1],
    );
    println!(
        "{half} vehicle EKF3 model: horizontal p95 median {:.2} m, worst {:.2} m | gate rejections {rejections} | position resets {resets} (largest {largest_reset:.2} m) | posTimeouts + failsafes {timeouts}",
        ekf[ekf.len() / 2],
        ekf[ekf.len() - 1],
    );
}

/// `groundcam bench integrity`.
pub fn run(args: &BenchIntegrityArgs, settings: &Settings) -> anyhow::Result<()> {
    crate::vision::capture::quiet_opencv_logging();
    opencv::core::set_num_threads(1).map_err(|e| Error::Runtime(e.to_string()))?;
    let scenes = if args.quick { 6 } else { args.scenes.max(2) };
    let per_half = match args.half {
        SceneHalf::Both => scenes.div_ceil(2),
        _ => scenes,
    };
    let dir: PathBuf = args.out.clone();
    let jobs: Vec<(&'static str, u64, Variant)> = seeds(args.half, per_half)
        .into_iter()
        .flat_map(|(h, s)| Variant::ALL.into_iter().map(move |v| (h, s, v)))
        .collect();
    println!(
        "bench integrity: {} scenes x {} variants on simulated time, {} worker(s)",
        jobs.len() / Variant::ALL.len(),
        Variant::ALL.len(),
        args.jobs
    );
    println!("half       seed variant  range   viol  maxerr  cover first  visib  bird   off  sent   hp95   vp95 refus | ekfh95 ekfv95 ekfmax rejct reset maxrst tmout  targets");
    println!("(hp95/vp95: what was sent; ekf*: the vehicle's own EKF3-model estimate in the outage, its gate rejections, position resets, posTimeouts + failsafes)");
    let mut rows = in_parallel(
        jobs,
        args.jobs,
        |(h, seed, v)| fly(settings, &dir, h, seed, v),
        print_row,
    )?;
    rows.sort_by_key(|r| (r.half != "tuning", r.seed, r.variant.name()));
    println!();
    for half in ["tuning", "held-out"] {
        let part: Vec<&SceneRow> = rows.iter().filter(|r| r.half == half).collect();
        summary(half, &part);
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    }
    Ok(())
}
