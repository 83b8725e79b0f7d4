//! Property tests on features CSVs and tlogs (the runner and the model files are in
//! [`super::props`]): mutated at random, then read, trained on, labelled and replayed the way
//! the commands do; every case succeeds or is refused with a one-line input error.

use std::io::Cursor;
use std::sync::OnceLock;

use groundcam::config::Settings;
use groundcam::features::{read_features, read_session_features, write_features};
use groundcam::regress::model_file::{ImageSize, ModelFile};
use groundcam::regress::settings::SplitKind;
use groundcam::regress::RegressorKind;
use groundcam::sitl::gnss::GnssOutage;
use groundcam::sitl::replay::{ReplayOptions, TlogReplay};
use groundcam::sitl::vehicle::run_offline;
use groundcam::synth::{synthesise, Noise, SynthSpec};
use groundcam::telemetry::labels::{LabelExtractor, LabelSettings};
use groundcam::telemetry::{TlogReader, TlogSlice};
use groundcam::workflow::training::{train_and_save, TrainInput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::fixtures::{flight_frames, write_flight_tlog};
use super::props::{refused, run_cases, CI_CASES, LONG_CASES};

// ---- features CSV ------------------------------------------------------------------------

fn base_csv() -> &'static String {
    static C: OnceLock<String> = OnceLock::new();
    C.get_or_init(|| {
        let spec = SynthSpec {
            bbox: true,
            attitude: true,
            ..SynthSpec::paper(150, 9, Noise::Pixel)
        };
        let (t, _) = synthesise(&spec);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f.csv");
        write_features(&p, &t).unwrap();
        std::fs::read_to_string(&p).unwrap()
    })
}

const NASTY_CELLS: [&str; 14] = [
    "",
    "NaN",
    "inf",
    "-inf",
    "1e300",
    "-1e300",
    "1e-320",
    "-0",
    "x",
    "0",
    "-1",
    "1e6",
    "4294967296",
    "0x10",
];

fn mutate_csv(text: &str, rng: &mut ChaCha8Rng) -> Vec<u8> {
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    for _ in 0..rng.gen_range(1..5) {
        let i = rng.gen_range(0..lines.len());
        match rng.gen_range(0..8) {
            0..=2 => {
                let mut c: Vec<String> = lines[i].split(',').map(String::from).collect();
                let j = rng.gen_range(0..c.len());
                c[j] = match (rng.gen_range(0..3), c[j].parse::<f64>()) {
                    (0, _) => NASTY_CELLS[rng.gen_range(0..NASTY_CELLS.len())].to_string(),
                    // A plausible but wrong value: scaled or shifted.
                    (1, Ok(x)) => format!(
                        "{}",
                        x * rng.gen_range(0.1..10.0) + rng.gen_range(-100.0..100.0)
                    ),
                    _ => format!("{:e}", rng.gen_range(-1e7..1e7)),
                };
                lines[i] = c.join(",");
            }
            3 if lines.len() > 1 => {
                lines.remove(i);
            }
            4 => {
                let dup = lines[i].clone();
                lines.insert(i, dup);
            }
            5 => {
                let mut c: Vec<&str> = lines[i].split(',').collect();
                if c.len() > 1 {
                    c.remove(rng.gen_range(0..c.len()));
                }
                lines[i] = c.join(",");
            }
            6 => {
                // Every row at one point: no spread to calibrate from.
                let keep = lines[1].clone();
                for l in lines.iter_mut().skip(1) {
                    *l = keep.clone();
                }
            }
            _ => lines.insert(i, String::new()),
        }
    }
    let end = if rng.gen_bool(0.2) { "\r\n" } else { "\n" };
    let mut b = (lines.join(end) + end).into_bytes();
    if rng.gen_bool(0.15) {
        b.truncate(rng.gen_range(0..b.len()));
    }
    if rng.gen_bool(0.1) {
        let i = rng.gen_range(0..b.len().max(1));
        if i < b.len() {
            b[i] = rng.gen();
        }
    }
    b
}

fn csv_case(seed: u64) -> Result<&'static str, String> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let bytes = mutate_csv(base_csv(), &mut rng);
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let path = dir.path().join("f.csv");
    std::fs::write(&path, &bytes).map_err(|e| e.to_string())?;
    if let Err(e) = read_session_features(&path) {
        refused(&e, "")?;
    }
    let table = match read_features(&path, true) {
        Ok(t) => t,
        Err(e) => return refused(&e, "refused when read"),
    };
    let kind = RegressorKind::ALL[rng.gen_range(0..4)];
    let split = if rng.gen_bool(0.5) {
        SplitKind::Random
    } else {
        SplitKind::Blocked
    };
    let input = TrainInput {
        table,
        origin: None,
        image: ImageSize {
            width: 1440,
            height: 1080,
        },
        describe: "fuzz".into(),
        labelled_here: false,
        background: None,
    };
    let out = dir.path().join("m.json");
    match train_and_save(
        &input,
        kind,
        split,
        &Settings::default(),
        &out,
        &mut std::io::sink(),
    ) {
        Ok(_) => ModelFile::load(&out)
            .map(|_| "trained, saved and loaded")
            .map_err(|e| format!("a saved model does not load: {e}")),
        Err(e) => refused(&e, "refused when trained"),
    }
}

#[test]
fn mutated_features_files_train_or_are_refused() {
    run_cases(CI_CASES, "features CSV", csv_case);
}

#[test]
#[ignore = "long run: cargo test --release --test it -- --ignored reliability::props"]
fn mutated_features_files_train_or_are_refused_long() {
    run_cases(LONG_CASES, "features CSV", csv_case);
}

// ---- tlog bytes --------------------------------------------------------------------------

fn base_tlog() -> &'static Vec<u8> {
    static T: OnceLock<Vec<u8>> = OnceLock::new();
    T.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.tlog");
        write_flight_tlog(&p, 20.0, true, &|t| t);
        std::fs::read(&p).unwrap()
    })
}

fn mutate_tlog(base: &[u8], rng: &mut ChaCha8Rng) -> Vec<u8> {
    let mut b = base.to_vec();
    for _ in 0..rng.gen_range(1..6) {
        let n = b.len().max(1);
        match rng.gen_range(0..6) {
            0 => {
                for _ in 0..rng.gen_range(1..40) {
                    let i = rng.gen_range(0..n);
                    if i < b.len() {
                        b[i] ^= 1 << rng.gen_range(0..8);
                    }
                }
            }
            1 => {
                let i = rng.gen_range(0..n);
                let len = rng.gen_range(1..300).min(b.len() - i.min(b.len()));
                rng.fill(&mut b[i..i + len]);
            }
            2 => b.truncate(rng.gen_range(0..n)),
            3 => {
                let i = rng.gen_range(0..n);
                let j = (i + rng.gen_range(1..2000)).min(b.len());
                let chunk = b[i.min(j)..j].to_vec();
                b.splice(i.min(b.len())..i.min(b.len()), chunk);
            }
            4 => {
                // A record's timestamp (records start every few dozen bytes): anything.
                let i = rng.gen_range(0..n);
                let t: u64 = match rng.gen_range(0..4) {
                    0 => 0,
                    1 => u64::MAX,
                    2 => rng.gen(),
                    _ => rng.gen_range(0..1u64 << 53),
                };
                for (k, byte) in t.to_be_bytes().iter().enumerate() {
                    if i + k < b.len() {
                        b[i + k] = *byte;
                    }
                }
            }
            _ => {
                let i = rng.gen_range(0..n).min(b.len());
                let junk: Vec<u8> = (0..rng.gen_range(1..500)).map(|_| rng.gen()).collect();
                b.splice(i..i, junk);
            }
        }
    }
    b
}

fn tlog_case(seed: u64) -> Result<&'static str, String> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let bytes = mutate_tlog(base_tlog(), &mut rng);
    // The in-memory reader and the streaming reader agree record for record.
    let mut slice = TlogSlice::new(&bytes);
    let records: Vec<_> = slice.by_ref().collect();
    let mut reader = TlogReader::with_capacity(Cursor::new(&bytes), "fuzz.tlog", 4096);
    let mut streamed = 0usize;
    while let Some(r) = reader.next_record().map_err(|e| e.to_string())? {
        if records.get(streamed) != Some(&r) {
            return Err(format!(
                "streamed record {streamed} differs from the slice's"
            ));
        }
        streamed += 1;
    }
    if streamed != records.len() || reader.report() != slice.report() {
        return Err(format!(
            "streamed {streamed} records ({}), the slice {} ({})",
            reader.report(),
            records.len(),
            slice.report()
        ));
    }
    // Labels, as train reads a log.
    let mut labels = LabelExtractor::new(LabelSettings::default(), None);
    for r in &records {
        labels.push(r);
    }
    let labelled = match labels.finish("fuzz.tlog", None) {
        Ok(l) => {
            let _ = groundcam::telemetry::dataset::label_features(
                &flight_frames(4.0),
                &l.track,
                Some(&l.attitude),
                0.0,
            );
            true
        }
        Err(e) => {
            refused(&e, "")?;
            false
        }
    };
    // And replay, as `replay` prepares and flies it (offline).
    let opts = ReplayOptions {
        speed: 1.0,
        outages: vec![GnssOutage::parse_window("5:12").unwrap()],
        system_id: None,
        origin: None,
    };
    let replayed = match TlogReplay::from_bytes(&bytes, "fuzz.tlog", opts) {
        Ok(mut v) => {
            let _ = run_offline(&mut v, u64::MAX);
            true
        }
        Err(e) => {
            refused(&e, "")?;
            false
        }
    };
    Ok(match (labelled, replayed) {
        (true, true) => "labelled and replayed",
        (true, false) => "labelled, replay refused",
        (false, true) => "labels refused, replayed",
        (false, false) => "both refused",
    })
}

#[test]
fn mutated_tlogs_read_label_and_replay_or_are_refused() {
    run_cases(CI_CASES, "tlog bytes", tlog_case);
}

#[test]
#[ignore = "long run: cargo test --release --test it -- --ignored reliability::props"]
fn mutated_tlogs_read_label_and_replay_or_are_refused_long() {
    run_cases(LONG_CASES, "tlog bytes", tlog_case);
}
