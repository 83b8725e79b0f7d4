//! `groundcam bench sites`: the generalization targets on randomized sites
//! ([`crate::sitl::sites`]). Each site is flown through the whole workflow on simulated time
//! — the collection with GNSS good, training, the landing with GNSS lost and the real bridge
//! on the simulated vehicle — and its collection session is aligned from guesses 0–29 s off
//! ([`crate::app::bench_align`]). Rows show each site's landing accuracy, σ honesty and
//! alignment; the summary applies the targets per half and range band; a PNG shows
//! the horizontal error of every estimate against its range from the camera.

use std::path::Path;

use serde::Serialize;

use crate::app::bench_align::{check_session, AlignSummary};
use crate::app::bench_integrity::{in_parallel, pad_range, seeds, write_scenario};
use crate::app::sim::{simulate, LandingClock};
use crate::cli::{BenchSitesArgs, SceneHalf};
use crate::config::Settings;
use crate::error::{Error, Result};
use crate::sitl::sites::{site, span_m};

/// Pads at most this far from the camera are "near", metres (the band).
const NEAR_M: f64 = 40.0;

/// One site flown.
#[derive(Debug, Clone, Serialize)]
pub struct SiteRow {
    pub half: &'static str,
    pub seed: u64,
    /// Horizontal distance of the pad from the camera, metres.
    pub pad_range_m: f64,
    pub image: (u32, u32),
    pub span_m: f64,
    pub landing_gear: bool,
    /// Estimates sent in the outage and their errors against the truth, metres.
    pub estimates: usize,
    pub horizontal_p95_m: f64,
    pub vertical_p95_m: f64,
    /// Share of errors inside ±1.96σ of the σ sent, north/east/down.
    pub sigma_coverage: Option<[f64; 3]>,
    /// Share of drone-visible outage frames with an estimate.
    pub coverage: f64,
    /// Estimates beyond max(5 m, 4σ) of the truth.
    pub violations: u64,
    pub align: AlignSummary,
    /// Why the site could not be flown (training refused the collection, say).
    pub error: Option<String>,
    /// Every estimate's (range from the camera, horizontal error), metres.
    #[serde(skip)]
    pub errors_by_range: Vec<(f64, f64)>,
}

/// Every estimate's (range from the camera, horizontal error), metres, and the ±1.96σ
/// coverage north/east/down (`None` without estimates).
type SentEstimates = (Vec<(f64, f64)>, Option<[f64; 3]>);

/// What `estimates.csv` says: every estimate's (range from the camera, horizontal error),
/// and the share of errors inside ±1.96 of the σ sent with them, north/east/down. Its
/// positions are in the vehicle's EKF-origin frame: the simulated vehicle takes its origin
/// at its first fix, on the ground at the flight's start, so the camera sits at its site
/// position minus the start's.
fn read_estimates(path: &Path, camera_ekf: [f64; 3]) -> Result<SentEstimates> {
    let mut r = csv::Reader::from_path(path)
        .map_err(|e| Error::Runtime(format!("{}: {e}", path.display())))?;
    let heads = r
        .headers()
        .map_err(|e| Error::Runtime(format!("{}: {e}", path.display())))?
        .clone();
    let col = |name: &str| {
        heads
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| Error::bad_input(path, format!("no column {name}")))
    };
    let idx = [
        col("n")?,
        col("e")?,
        col("true_n")?,
        col("true_e")?,
        col("true_d")?,
        col("d")?,
        col("sigma_n")?,
        col("sigma_e")?,
        col("sigma_d")?,
    ];
    let mut out = Vec::new();
    let mut inside = [0usize; 3];
    for rec in r.records() {
        let rec = rec.map_err(|e| Error::Runtime(format!("{}: {e}", path.display())))?;
        let v: Vec<f64> = idx
            .iter()
            .map(|&i| rec.get(i).and_then(|x| x.parse().ok()).unwrap_or(f64::NAN))
            .collect();
        let range = ((v[2] - camera_ekf[0]).powi(2)
            + (v[3] - camera_ekf[1]).powi(2)
            + (v[4] - camera_ekf[2]).powi(2))
        .sqrt();
        let err = (v[0] - v[2]).hypot(v[1] - v[3]);
        if range.is_finite() && err.is_finite() {
            out.push((range, err));
            let e = [v[0] - v[2], v[1] - v[3], v[5] - v[4]];
            for k in 0..3 {
                if e[k].abs() <= 1.96 * v[6 + k] {
                    inside[k] += 1;
                }
            }
        }
    }
    let n = out.len() as f64;
    let coverage = (!out.is_empty()).then(|| inside.map(|c| c as f64 / n));
    Ok((out, coverage))
}

fn fly(settings: &Settings, dir: &Path, half: &'static str, seed: u64) -> Result<SiteRow> {
    let s = site(seed)?;
    let out = dir.join(&s.name);
    std::fs::create_dir_all(&out).map_err(|e| Error::io(&out, "create", e))?;
    write_scenario(&out, &s)?;
    let gear = s
        .drone
        .get("landing_gear")
        .and_then(|v| v.as_bool())
        .unwrap_or(true);
    let mut row = SiteRow {
        half,
        seed,
        pad_range_m: pad_range(&s),
        image: (s.camera.width, s.camera.height),
        span_m: span_m(&s),
        landing_gear: gear,
        estimates: 0,
        horizontal_p95_m: f64::NAN,
        vertical_p95_m: f64::NAN,
        sigma_coverage: None,
        coverage: 0.0,
        violations: 0,
        align: AlignSummary::default(),
        error: None,
        errors_by_range: Vec::new(),
    };
    let report = simulate(
        &s,
        settings,
        &out,
        LandingClock::Simulated,
        &mut std::io::sink(),
    );
    // The collection is on disk whether or not training accepted it.
    let session = out.join("collect");
    if session.join(crate::session::SESSION_JSON).exists() {
        row.align = check_session(&session, settings)?;
    }
    match report {
        Ok(r) => {
            let m = &r.score.metrics;
            row.estimates = m.samples;
            row.horizontal_p95_m = m.horizontal_p95;
            row.vertical_p95_m = m.axes.d.p95;
            row.coverage = r.score.coverage;
            row.violations = r.score.integrity.violations;
            let (c, st) = (s.camera.position_ned_m, s.flight.start_ned_m);
            let cam = [c[0] - st[0], c[1] - st[1], c[2] - st[2]];
            let (errors, coverage) = read_estimates(&out.join("estimates.csv"), cam)?;
            row.errors_by_range = errors;
            row.sigma_coverage = coverage;
        }
        Err(e) => row.error = Some(e.to_string()),
    }
    Ok(row)
}

/// `bench sites`.
pub fn run(args: &BenchSitesArgs, settings: &Settings) -> anyhow::Result<()> {
    crate::vision::capture::quiet_opencv_logging();
    opencv::core::set_num_threads(1).map_err(|e| Error::Runtime(e.to_string()))?;
    let sites = if args.quick { 4 } else { args.sites.max(2) };
    let per_half = match args.half {
        SceneHalf::Both => sites.div_ceil(2),
        _ => sites,
    };
    let (k, n) = args.shard;
    let jobs: Vec<(&'static str, u64)> = seeds(args.half, per_half)
        .into_iter()
        .enumerate()
        .filter(|(i, _)| i % n == k - 1)
        .map(|(_, j)| j)
        .collect();
    println!(
        "bench sites: {} sites (shard {k}/{n}) on simulated time, {} worker(s); alignment: found/refused/wrong, worst ms, worst |err|/σ",
        jobs.len(),
        args.jobs
    );
    println!("half       seed  range image     span gear   est  hp95  vp95 hp95%  σcov n/e/d      cover viol | align");
    let mut rows = in_parallel(
        jobs,
        args.jobs,
        |(h, seed)| fly(settings, &args.out, h, seed),
        print_row,
    )?;
    rows.sort_by_key(|r| (r.half != "tuning", r.seed));
    for half in ["tuning", "held-out"] {
        let rs: Vec<&SiteRow> = rows.iter().filter(|r| r.half == half).collect();
        summary(half, &rs);
    }
    let png = args.out.join("error_vs_range.png");
    super::bench_sites_plot::error_vs_range(&png, &rows)?;
    println!("plot: {}", png.display());
    if args.json {
        println!("{}", serde_json::to_string(&rows)?);
    }
    Ok(())
}

fn print_row(r: &SiteRow) {
    let cov = r
        .sigma_coverage
        .map(|c| {
            format!(
                "{:3.0}/{:3.0}/{:3.0} %",
                100.0 * c[0],
                100.0 * c[1],
                100.0 * c[2]
            )
        })
        .unwrap_or_else(|| "      -     ".into());
    println!(
        "{:8} {:>6} {:6.1} {:>9} {:4.2} {:>4} {:5} {:5.2} {:5.2} {:5.1} {} {:6.1} {:4} | {}{}",
        r.half,
        r.seed,
        r.pad_range_m,
        format!("{}x{}", r.image.0, r.image.1),
        r.span_m,
        if r.landing_gear { "yes" } else { "no" },
        r.estimates,
        r.horizontal_p95_m,
        r.vertical_p95_m,
        100.0 * r.horizontal_p95_m / r.pad_range_m,
        cov,
        100.0 * r.coverage,
        r.violations,
        r.align.cell(),
        r.error
            .as_ref()
            .map(|e| format!("  not flown: {e}"))
            .unwrap_or_default()
    );
}

/// Median (the mean of the middle two of an even count) and largest of the finite values.
fn median_worst(mut v: Vec<f64>) -> (f64, f64) {
    v.retain(|x| x.is_finite());
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => (f64::NAN, f64::NAN),
        n => (0.5 * (v[(n - 1) / 2] + v[n / 2]), v[n - 1]),
    }
}

/// The targets for one half.
fn summary(half: &str, rows: &[&SiteRow]) {
    if rows.is_empty() {
        return;
    }
    let flown: Vec<&&SiteRow> = rows.iter().filter(|r| r.error.is_none()).collect();
    let near: Vec<&&&SiteRow> = flown.iter().filter(|r| r.pad_range_m <= NEAR_M).collect();
    let far: Vec<&&&SiteRow> = flown.iter().filter(|r| r.pad_range_m > NEAR_M).collect();
    let (nh_med, nh_worst) = median_worst(near.iter().map(|r| r.horizontal_p95_m).collect());
    let (_, nv_worst) = median_worst(near.iter().map(|r| r.vertical_p95_m).collect());
    let (fp_med, fp_worst) = median_worst(
        far.iter()
            .map(|r| 100.0 * r.horizontal_p95_m / r.pad_range_m)
            .collect(),
    );
    let honest = flown
        .iter()
        .filter(|r| {
            r.sigma_coverage
                .is_some_and(|c| c.iter().all(|&x| (0.90..=0.98).contains(&x)))
        })
        .count();
    let wrong: usize = rows.iter().map(|r| r.align.wrong()).sum();
    let refused: usize = rows.iter().map(|r| r.align.refused()).sum();
    let trials: usize = rows.iter().map(|r| r.align.trials.len()).sum();
    println!(
        "{half}: {} sites, {} not flown | pads ≤ {NEAR_M} m ({}): horizontal p95 median {nh_med:.2} m (target ≤ 1.0), worst {nh_worst:.2} m (≤ 2.0), vertical p95 worst {nv_worst:.2} m (≤ 0.5) | 40-120 m ({}): horizontal p95 median {fp_med:.1} % of range (≤ 3), worst {fp_worst:.1} % (≤ 6) | σ honest (90-98 % inside ±1.96σ on every axis) at {honest} of {} sites | alignment: {wrong} wrong, {refused} refused of {trials} guesses",
        rows.len(),
        rows.len() - flown.len(),
        near.len(),
        far.len(),
        flown.len()
    );
}

/// `--shard K/N`: run every N-th site starting at the K-th (1-based).
pub fn parse_shard(s: &str) -> std::result::Result<(usize, usize), String> {
    let (k, n) = s
        .split_once('/')
        .ok_or_else(|| format!("give the shard as K/N (e.g. 1/4), not '{s}'"))?;
    let k: usize = k
        .trim()
        .parse()
        .map_err(|_| format!("shard K '{k}' is not a number"))?;
    let n: usize = n
        .trim()
        .parse()
        .map_err(|_| format!("shard N '{n}' is not a number"))?;
    if n == 0 || k == 0 || k > n {
        return Err(format!("shard {k}/{n}: need 1 ≤ K ≤ N"));
    }
    Ok((k, n))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_partition_the_sites_and_bad_shards_are_refused() {
        assert_eq!(parse_shard("2/4"), Ok((2, 4)));
        assert!(parse_shard("0/4").is_err());
        assert!(parse_shard("5/4").is_err());
        assert!(parse_shard("3").is_err());
        assert!(parse_shard("a/2").is_err());
    }

    #[test]
    fn the_median_of_an_even_count_is_the_mean_of_the_middle_two() {
        assert_eq!(median_worst(vec![7.0, 18.0]), (12.5, 18.0));
        assert_eq!(median_worst(vec![3.0, f64::NAN, 1.0, 2.0]), (2.0, 3.0));
        assert!(median_worst(vec![]).0.is_nan());
    }
}
