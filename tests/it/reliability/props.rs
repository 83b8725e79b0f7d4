//! Property tests: valid model JSON, features CSV and tlog bytes mutated at random, then
//! loaded and used the way the commands use them (model files here, features and tlogs in
//! [`super::props_files`]). Every case must succeed or fail with a one-line input error
//! (exit status 2) — never panic, never hang (each case runs under a watchdog far above its
//! normal milliseconds).
//!
//! CI runs [`CI_CASES`] cases per input kind; the long run (`cargo test --release --test it
//! -- --ignored reliability::props`) runs [`LONG_CASES`]. Cases are drawn from a fixed seed, so a
//! failure names the case seed and reproduces.

use std::path::Path;
use std::sync::{mpsc, OnceLock};
use std::time::Duration;

use groundcam::regress::model_file::{ImageSize, ModelFile, Validation};
use groundcam::regress::{fit, score, Attitude, Observation, RegressorKind, TrainData};
use groundcam::synth::{synthesise, Noise, SynthSpec};
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestRng, TestRunner};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

use super::fixtures::ORIGIN;

/// Cases per input kind in CI.
pub const CI_CASES: u32 = 500;
/// Cases per input kind in the long run.
pub const LONG_CASES: u32 = 10_000;
/// A case still running after this long is a hang.
const WATCHDOG: Duration = Duration::from_secs(120);

/// Run `body` on its own thread: a panic becomes a failed case, a hang a test failure.
fn guarded(
    seed: u64,
    body: impl FnOnce() -> Result<(), String> + Send + 'static,
) -> Result<(), TestCaseError> {
    let (tx, rx) = mpsc::channel();
    let worker = std::thread::spawn(move || {
        let _ = tx.send(body());
    });
    match rx.recv_timeout(WATCHDOG) {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => Err(TestCaseError::fail(format!("case {seed:#x}: {e}"))),
        Err(mpsc::RecvTimeoutError::Disconnected) => {
            let why = worker
                .join()
                .err()
                .and_then(|p| {
                    p.downcast_ref::<String>()
                        .cloned()
                        .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                })
                .unwrap_or_default();
            Err(TestCaseError::fail(format!(
                "case {seed:#x} panicked: {why}"
            )))
        }
        Err(mpsc::RecvTimeoutError::Timeout) => {
            panic!("case {seed:#x}: no result after {WATCHDOG:?} (a hang)")
        }
    }
}

/// An error a command would report: exit status 2, one line; `what` names the outcome.
pub fn refused(e: &groundcam::Error, what: &'static str) -> Result<&'static str, String> {
    let s = e.to_string();
    if e.exit_code() != 2 || s.contains('\n') || s.is_empty() {
        return Err(format!(
            "not a one-line input error (exit {}): {s:?}",
            e.exit_code()
        ));
    }
    Ok(what)
}

/// How cases ended, by kind of outcome (printed with the run's time).
static OUTCOMES: std::sync::Mutex<Vec<(String, &'static str)>> = std::sync::Mutex::new(Vec::new());

fn outcome(kind: &str, what: &'static str) {
    OUTCOMES.lock().unwrap().push((kind.to_string(), what));
}

pub fn run_cases(cases: u32, kind: &'static str, case: fn(u64) -> Result<&'static str, String>) {
    let config = Config {
        cases,
        failure_persistence: None,
        max_shrink_iters: 0,
        ..Config::default()
    };
    let rng = TestRng::deterministic_rng(RngAlgorithm::ChaCha);
    let mut runner = TestRunner::new_with_rng(config, rng);
    let start = std::time::Instant::now();
    let result = runner.run(&proptest::num::u64::ANY, |seed| {
        guarded(seed, move || {
            let what = case(seed)?;
            outcome(kind, what);
            Ok(())
        })
    });
    let mut counts = std::collections::BTreeMap::new();
    for (k, w) in OUTCOMES.lock().unwrap().iter() {
        if k == kind {
            *counts.entry(*w).or_insert(0u32) += 1;
        }
    }
    eprintln!(
        "{kind}: {cases} cases in {:.1} s: {counts:?}",
        start.elapsed().as_secs_f64()
    );
    if let Err(e) = result {
        panic!("{kind}: {e}");
    }
}

// ---- model files -------------------------------------------------------------------------

fn models() -> &'static Vec<Value> {
    static M: OnceLock<Vec<Value>> = OnceLock::new();
    M.get_or_init(|| {
        let spec = SynthSpec {
            bbox: true,
            attitude: true,
            ..SynthSpec::paper(300, 21, Noise::Pixel)
        };
        let (t, _) = synthesise(&spec);
        RegressorKind::ALL
            .iter()
            .map(|&kind| {
                let model = fit(
                    kind,
                    &Default::default(),
                    &Default::default(),
                    true,
                    TrainData {
                        obs: &t.observations(),
                        labels: &t.labels(),
                        times: &t.times(),
                        image: Some((1440, 1080)),
                    },
                )
                .unwrap();
                let f = ModelFile::new(
                    model,
                    ImageSize {
                        width: 1440,
                        height: 1080,
                    },
                    Some(groundcam::geo::GeoOrigin::new(ORIGIN.0, ORIGIN.1, ORIGIN.2)),
                    Validation::new(),
                    300,
                );
                serde_json::to_value(&f).unwrap()
            })
            .collect()
    })
}

/// A number a hostile edit would put in: zero, signs, extremes, indices just out of range.
fn nasty_number(rng: &mut ChaCha8Rng) -> Value {
    let x: f64 = match rng.gen_range(0..12) {
        0 => 0.0,
        1 => -1.0,
        2 => 1e300,
        3 => -1e300,
        4 => 1e-300,
        5 => 4_294_967_295.0,
        6 => 65_536.0,
        7 => rng.gen_range(-10.0..10.0),
        8 => rng.gen_range(0.0..1e6),
        9 => 1.0,
        10 => 1e20,
        _ => rng.gen_range(-1e9..1e9),
    };
    if x.fract() == 0.0 && x.abs() < 1e15 {
        serde_json::json!(x as i64)
    } else {
        serde_json::json!(x)
    }
}

/// Every value's JSON pointer in `v` (objects and arrays too).
fn pointers(v: &Value, at: String, out: &mut Vec<String>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                pointers(x, format!("{at}/{k}"), out);
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                pointers(x, format!("{at}/{i}"), out);
            }
        }
        _ => {}
    }
    out.push(at);
}

fn mutate_json(v: &mut Value, rng: &mut ChaCha8Rng) {
    let mut all = Vec::new();
    pointers(v, String::new(), &mut all);
    if rng.gen_bool(0.6) {
        // Most edits keep the file's shape and change a number: those reach the arithmetic.
        let numbers: Vec<&String> = all
            .iter()
            .filter(|p| v.pointer(p).is_some_and(Value::is_number))
            .collect();
        if !numbers.is_empty() {
            let p = numbers[rng.gen_range(0..numbers.len())].clone();
            *v.pointer_mut(&p).unwrap() = nasty_number(rng);
            return;
        }
    }
    let p = &all[rng.gen_range(0..all.len())];
    let Some(x) = v.pointer_mut(p) else { return };
    match (x, rng.gen_range(0..6)) {
        (Value::Array(a), 0) if !a.is_empty() => {
            a.truncate(rng.gen_range(0..a.len()));
        }
        (Value::Array(a), 1) if !a.is_empty() => {
            let i = rng.gen_range(0..a.len());
            let dup = a[i].clone();
            a.insert(i, dup);
        }
        (Value::Object(m), 2) if !m.is_empty() => {
            let k = m.keys().nth(rng.gen_range(0..m.len())).unwrap().clone();
            m.remove(&k);
        }
        (x, 3) => *x = Value::Null,
        (x, 4) => *x = serde_json::json!("x"),
        (x, _) => *x = nasty_number(rng),
    }
}

fn model_case(seed: u64) -> Result<&'static str, String> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let pool = models();
    let mut v = pool[rng.gen_range(0..pool.len())].clone();
    let text = if rng.gen_bool(0.15) {
        // Bytes, not values: a torn or bit-flipped file.
        let mut b = v.to_string().into_bytes();
        for _ in 0..rng.gen_range(1..8) {
            let i = rng.gen_range(0..b.len());
            b[i] = rng.gen();
        }
        if rng.gen_bool(0.3) {
            b.truncate(rng.gen_range(0..b.len()));
        }
        String::from_utf8_lossy(&b).into_owned()
    } else {
        for _ in 0..rng.gen_range(1..5) {
            mutate_json(&mut v, &mut rng);
        }
        v.to_string()
    };
    let file = match ModelFile::from_json(&text, Path::new("m.json")) {
        Ok(f) => f,
        Err(e) => return refused(&e, "refused"),
    };
    // What eval and the bridge do with a model: predict over the image and beyond it.
    let att = Attitude {
        roll: 0.3,
        pitch: -0.2,
        yaw: 3.0,
    };
    let mut obs = Vec::new();
    for (u, v) in [(0.0, 0.0), (720.0, 540.0), (1e6, -1e6), (-3.0, 2000.0)] {
        for area in [1e-9, 1.0, 90.0, 1e12] {
            for with_att in [false, true] {
                obs.push(Observation {
                    u,
                    v,
                    area,
                    w: Some(area.sqrt()),
                    h: Some(0.5 * area.sqrt()),
                    att: with_att.then_some(att),
                });
            }
        }
    }
    let labels = vec![nalgebra::Vector3::new(10.0, 20.0, -15.0); obs.len()];
    let _ = score(&file.model, &obs, &labels);
    Ok("loaded and predicted")
}

#[test]
fn mutated_model_files_load_or_are_refused() {
    run_cases(CI_CASES, "model JSON", model_case);
}

#[test]
#[ignore = "long run: cargo test --release --test it -- --ignored reliability::props"]
fn mutated_model_files_load_or_are_refused_long() {
    run_cases(LONG_CASES, "model JSON", model_case);
}
