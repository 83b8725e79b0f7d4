//! `groundcam bench regress`: the regression core's accuracy and speed figures on the paper's
//! synthetic protocol (train and test sets drawn independently, default 100 k each), every
//! number measured in this run.

use std::time::Instant;

use nalgebra::Vector3;
use serde::Serialize;

use crate::cli::BenchRegressArgs;
use crate::config::Settings;
use crate::features::FeatureTable;
use crate::regress::metrics::Metrics;
use crate::regress::{fit, score, Model, RegressorKind, TrainData};
use crate::synth::{paper_bounds, synthesise, DroneShape, Noise, SynthSpec};

/// The paper's synthetic tree-ensemble MAD (x/north, y/east, z/down), metres.
const PAPER_LSBOOST_MAD: [f64; 3] = [0.68, 0.73, 0.26];

#[derive(Debug, Clone, Serialize)]
struct Case {
    scenario: String,
    regressor: &'static str,
    train_rows: usize,
    test_rows: usize,
    mad: [f64; 3],
    mean: [f64; 3],
    p95: [f64; 3],
    sigma_coverage: [f64; 3],
    train_s: f64,
    predict_us: f64,
}

#[derive(Debug, Clone, Serialize)]
struct Check {
    target: String,
    measured: String,
    met: bool,
}

struct Scenario {
    name: &'static str,
    spec: SynthSpec,
    /// Test set drawn from a different box (extrapolation check).
    test_bounds: Option<(Vector3<f64>, Vector3<f64>)>,
}

fn table_data(
    t: &FeatureTable,
) -> (
    Vec<crate::regress::Observation>,
    Vec<Vector3<f64>>,
    Vec<f64>,
) {
    (t.observations(), t.labels(), t.times())
}

fn run_case(
    settings: &Settings,
    scenario: &str,
    kind: RegressorKind,
    train: &FeatureTable,
    test: &FeatureTable,
    n_train: usize,
) -> crate::Result<(Case, Model)> {
    let (obs, labels, times) = table_data(train);
    let n = n_train.min(obs.len());
    let t0 = Instant::now();
    let model = fit(
        kind,
        &settings.regression,
        &settings.training,
        train.has_bbox,
        TrainData {
            obs: &obs[..n],
            labels: &labels[..n],
            times: &times[..n],
            image: Some((1440, 1080)),
        },
    )?;
    let train_s = t0.elapsed().as_secs_f64();
    let (tobs, tlabels, _) = table_data(test);
    let t1 = Instant::now();
    let est = model.predict_all(&tobs);
    let predict_us = t1.elapsed().as_secs_f64() * 1e6 / tobs.len().max(1) as f64;
    std::hint::black_box(&est);
    let m: Metrics = score(&model, &tobs, &tlabels);
    let a = m.axes.to_array();
    let cov = m
        .sigma_coverage
        .map(|c| c.to_array())
        .unwrap_or([f64::NAN; 3]);
    let case = Case {
        scenario: scenario.to_string(),
        regressor: kind.name(),
        train_rows: n,
        test_rows: tobs.len(),
        mad: a.map(|x| x.mad),
        mean: a.map(|x| x.mean),
        p95: a.map(|x| x.p95),
        sigma_coverage: cov,
        train_s,
        predict_us,
    };
    eprintln!(
        "  {:<28} {:<8} train {:>6}  MAD {:.3}/{:.3}/{:.3} m  p95 {:.2}/{:.2}/{:.2} m  ±1.96σ {:.0}/{:.0}/{:.0} %  fit {:.1} s  predict {:.2} µs",
        scenario,
        kind.name(),
        n,
        case.mad[0],
        case.mad[1],
        case.mad[2],
        case.p95[0],
        case.p95[1],
        case.p95[2],
        100.0 * cov[0],
        100.0 * cov[1],
        100.0 * cov[2],
        train_s,
        predict_us
    );
    Ok((case, model))
}

fn fmt3(x: [f64; 3]) -> String {
    format!("{:.3}/{:.3}/{:.3}", x[0], x[1], x[2])
}

/// Run the benchmark.
pub fn run(args: &BenchRegressArgs, settings: &Settings) -> anyhow::Result<()> {
    let n_train = args.train;
    let n_test = args.test;
    let scenarios = scenarios(n_train, args.seed);
    let mut cases = Vec::new();
    let mut checks = Vec::new();
    let mut best_fit_s: f64 = 0.0;
    let mut best_predict_us: f64 = 0.0;
    eprintln!(
        "bench regress: train {n_train} / test {n_test} rows per scenario, seed {}",
        args.seed
    );
    for sc in &scenarios {
        let (train, _) = synthesise(&sc.spec);
        let test_spec = SynthSpec {
            n: n_test,
            seed: args.seed + 1000,
            sample_bounds: sc.test_bounds,
            ..sc.spec.clone()
        };
        let (test, _) = synthesise(&test_spec);
        let (lsb, _) = run_case(
            settings,
            sc.name,
            RegressorKind::Lsboost,
            &train,
            &test,
            n_train,
        )?;
        let (best, _) = run_case(
            settings,
            sc.name,
            RegressorKind::Best,
            &train,
            &test,
            n_train,
        )?;
        // Speed targets hold for the slowest scenario, not the easiest.
        best_fit_s = best_fit_s.max(best.train_s);
        best_predict_us = best_predict_us.max(best.predict_us);
        scenario_checks(
            settings,
            sc,
            (&train, &test),
            n_train,
            (&lsb, &best),
            &mut checks,
            &mut cases,
        )?;
        coverage_checks(sc, &lsb, &best, &mut checks);
        cases.push(lsb);
        cases.push(best);
    }
    checks.push(Check {
        target: format!("training best on {n_train} rows takes ≤ 15 s (slowest scenario)"),
        measured: format!("{best_fit_s:.1} s"),
        met: best_fit_s <= 15.0,
    });
    checks.push(Check {
        target: "best predicts in ≤ 10 µs per sample (one thread, slowest scenario)".into(),
        measured: format!("{best_predict_us:.2} µs"),
        met: best_predict_us <= 10.0,
    });
    print_report(args.json, &cases, &checks)
}

/// The benchmark's scenarios: the paper's box at three noise levels, other drone shapes and
/// camera places, and a test box larger than the training one.
fn scenarios(n_train: usize, seed: u64) -> Vec<Scenario> {
    let other_camera = Vector3::new(140.0, 40.0, -2.0);
    let (lo, hi) = paper_bounds();
    let ext = Vector3::new(10.0, 10.0, 3.0);
    vec![
        Scenario {
            name: "paper/none",
            spec: SynthSpec::paper(n_train, seed, Noise::None),
            test_bounds: None,
        },
        Scenario {
            name: "paper/pixel",
            spec: SynthSpec::paper(n_train, seed, Noise::Pixel),
            test_bounds: None,
        },
        Scenario {
            name: "paper/realistic",
            spec: SynthSpec::paper(n_train, seed, Noise::Realistic),
            test_bounds: None,
        },
        Scenario {
            name: "flat+other-camera/pixel",
            spec: SynthSpec {
                shape: DroneShape::Flat,
                camera_at: other_camera,
                ..SynthSpec::paper(n_train, seed, Noise::Pixel)
            },
            test_bounds: None,
        },
        Scenario {
            name: "quad+other-camera/pixel",
            spec: SynthSpec {
                shape: DroneShape::Quad,
                camera_at: other_camera,
                ..SynthSpec::paper(n_train, seed, Noise::Pixel)
            },
            test_bounds: None,
        },
        Scenario {
            name: "quad+bbox/pixel",
            spec: SynthSpec {
                shape: DroneShape::Quad,
                camera_at: other_camera,
                bbox: true,
                ..SynthSpec::paper(n_train, seed, Noise::Pixel)
            },
            test_bounds: None,
        },
        Scenario {
            // The same yawing quad with the yaw its ATTITUDE stream would give.
            name: "quad+bbox+attitude/pixel",
            spec: SynthSpec {
                shape: DroneShape::Quad,
                camera_at: other_camera,
                bbox: true,
                attitude: true,
                ..SynthSpec::paper(n_train, seed, Noise::Pixel)
            },
            test_bounds: None,
        },
        Scenario {
            name: "outside-box/pixel",
            spec: SynthSpec::paper(n_train, seed, Noise::Pixel),
            test_bounds: Some((
                lo - ext,
                Vector3::new(hi.x + ext.x, hi.y + ext.y, hi.z + 3.0),
            )),
        },
    ]
}

/// The targets specific to scenario `sc`, given its lsboost and best cases (and the extra
/// cases they train, pushed to `cases`).
fn scenario_checks(
    settings: &Settings,
    sc: &Scenario,
    (train, test): (&FeatureTable, &FeatureTable),
    n_train: usize,
    (lsb, best): (&Case, &Case),
    checks: &mut Vec<Check>,
    cases: &mut Vec<Case>,
) -> anyhow::Result<()> {
    let ratio = [0, 1, 2].map(|k| lsb.mad[k] / best.mad[k]);
    // Best trained on a tenth of the rows against lsboost on all of them.
    let tenth_of_the_rows = |noise: &str| -> anyhow::Result<(Check, Case)> {
        let n = n_train / 10;
        let (b10, _) = run_case(settings, sc.name, RegressorKind::Best, train, test, n)?;
        let check = Check {
            target: format!("best on {n} rows beats lsboost on {n_train} (noise {noise})"),
            measured: format!("{} vs {} m", fmt3(b10.mad), fmt3(lsb.mad)),
            met: (0..3).all(|k| b10.mad[k] < lsb.mad[k]),
        };
        Ok((check, b10))
    };
    match sc.name {
        "paper/none" => {
            let rel = [0, 1, 2].map(|k| lsb.mad[k] / PAPER_LSBOOST_MAD[k] - 1.0);
            checks.push(Check {
                target: "lsboost reproduces the paper's MAD 0.68/0.73/0.26 m within ±25 %".into(),
                measured: format!("{} m ({:+.0}/{:+.0}/{:+.0} %)", fmt3(lsb.mad), 100.0 * rel[0], 100.0 * rel[1], 100.0 * rel[2]),
                met: rel.iter().all(|r| r.abs() <= 0.25),
            });
            checks.push(Check {
                target: "best, noise none: MAD ≤ 0.02 m on every axis".into(),
                measured: format!("{} m", fmt3(best.mad)),
                met: best.mad.iter().all(|&m| m <= 0.02),
            });
            let (check, b10) = tenth_of_the_rows("none")?;
            checks.push(check);
            cases.push(b10);
        }
        "paper/pixel" => {
            checks.push(Check {
                target: "best, noise pixel: ≥ 2.5× lower MAD than lsboost on every axis".into(),
                measured: format!("{} vs {} m, ratio {:.2}/{:.2}/{:.2}", fmt3(best.mad), fmt3(lsb.mad), ratio[0], ratio[1], ratio[2]),
                met: ratio.iter().all(|&r| r >= 2.5),
            });
            let (check, b10) = tenth_of_the_rows("pixel")?;
            checks.push(check);
            cases.push(b10);
        }
        "paper/realistic" => {
            let (b1k, _) = run_case(settings, sc.name, RegressorKind::Best, train, test, 1000)?;
            checks.push(Check {
                target: format!("best, noise realistic, trained on 1 000 rows: MAD ≤ lsboost's on {n_train}"),
                measured: format!("{} vs {} m", fmt3(b1k.mad), fmt3(lsb.mad)),
                met: (0..3).all(|k| b1k.mad[k] <= lsb.mad[k]),
            });
            let (l1k, _) = run_case(settings, sc.name, RegressorKind::Lsboost, train, test, 1000)?;
            cases.push(b1k);
            cases.push(l1k);
        }
        "flat+other-camera/pixel" => checks.push(Check {
            target: "best keeps its advantage with a flat drone (area depends on view) seen from elsewhere".into(),
            measured: format!("{} vs {} m, ratio {:.2}/{:.2}/{:.2}", fmt3(best.mad), fmt3(lsb.mad), ratio[0], ratio[1], ratio[2]),
            met: ratio.iter().all(|&r| r >= 2.0),
        }),
        "quad+other-camera/pixel" => checks.push(Check {
            target: "best beats lsboost with a yawing quad (area also depends on unseen yaw)".into(),
            measured: format!("{} vs {} m, ratio {:.2}/{:.2}/{:.2}", fmt3(best.mad), fmt3(lsb.mad), ratio[0], ratio[1], ratio[2]),
            met: ratio.iter().all(|&r| r > 1.0),
        }),
        "outside-box/pixel" => checks.push(Check {
            target: "best behaves a little outside the training box (test box 10 m / 3 m larger)".into(),
            measured: format!("{} vs lsboost {} m", fmt3(best.mad), fmt3(lsb.mad)),
            met: (0..3).all(|k| best.mad[k] < lsb.mad[k]),
        }),
        _ => {}
    }
    Ok(())
}

/// The σ-coverage target of both regressors (in-box scenarios only).
fn coverage_checks(sc: &Scenario, lsb: &Case, best: &Case, checks: &mut Vec<Check>) {
    for c in [lsb, best].into_iter().filter(|_| sc.test_bounds.is_none()) {
        let cov = c.sigma_coverage;
        checks.push(Check {
            target: format!(
                "{} {}: 90–98 % of errors within ±1.96σ",
                sc.name, c.regressor
            ),
            measured: format!(
                "{:.1}/{:.1}/{:.1} %",
                100.0 * cov[0],
                100.0 * cov[1],
                100.0 * cov[2]
            ),
            met: cov.iter().all(|&x| (0.90..=0.98).contains(&x)),
        });
    }
}

/// Print the cases and checks, as JSON or as a table.
fn print_report(json: bool, cases: &[Case], checks: &[Check]) -> anyhow::Result<()> {
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({"cases": cases, "checks": checks}))?
        );
    } else {
        println!("\n{:<6} {:<88} measured", "met", "target");
        for c in checks {
            println!(
                "{:<6} {:<88} {}",
                if c.met { "yes" } else { "NO" },
                c.target,
                c.measured
            );
        }
    }
    Ok(())
}
