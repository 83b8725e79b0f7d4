//! `groundcam eval`: score a model file on labelled features, or (`--compare`) train every
//! regressor on the same split and print the paper's comparison table.

use std::time::Instant;

use serde_json::{json, Map, Value};

use crate::cli::EvalArgs;
use crate::config::Settings;
use crate::features::{read_features, FeatureTable};
use crate::regress::metrics::Metrics;
use crate::regress::model_file::ModelFile;
use crate::regress::{score, split, validation_split, RegressorKind};
use crate::workflow::progress::Step;
use crate::workflow::report::{metrics_header, metrics_row};
use crate::workflow::training::{fit_rows, split_label};

/// Run `eval`.
pub fn run(args: &EvalArgs, settings: &Settings) -> anyhow::Result<()> {
    let table = read_features(&args.features, true)?;
    if args.compare {
        return compare(args, settings, &table);
    }
    let path = args
        .model
        .as_ref()
        .expect("clap requires --model without --compare");
    let file = ModelFile::load(path)?;
    if file.model.features.iter().any(|f| {
        matches!(
            f,
            crate::regress::FeatureName::W | crate::regress::FeatureName::H
        )
    }) && !table.has_bbox
    {
        return Err(crate::Error::bad_input(
            &args.features,
            format!(
                "model {} reads columns `w` and `h`, which this file lacks",
                path.display()
            ),
        )
        .into());
    }
    let obs = table.observations();
    let labels = table.labels();
    let m = score(&file.model, &obs, &labels);
    if let Some(dir) = &args.plots {
        let est: Vec<_> = file.model.predict_all(&obs).iter().map(|e| e.ned).collect();
        let camera = match &file.model.point {
            crate::regress::PointModel::Best(b) => Some(b.camera.centre),
            _ => None,
        };
        let title = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let written = crate::app::plots::write_plots(
            dir,
            &crate::app::plots::PlotData {
                title: &title,
                t_s: &table.times(),
                truth: &labels,
                estimate: &est,
                camera,
            },
        )?;
        for p in written {
            eprintln!("wrote {}", p.display());
        }
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&m)?);
    } else {
        println!(
            "eval {} ({}) on {}",
            path.display(),
            file.regressor.name(),
            args.features.display()
        );
        println!("{}", metrics_header("data"));
        println!("{}", metrics_row("all rows", &m));
    }
    Ok(())
}

/// One regressor's comparison result.
pub struct CompareRow {
    pub kind: RegressorKind,
    pub metrics: Metrics,
    pub train_s: f64,
    pub predict_us: f64,
}

/// Train and score every regressor on the same split of `table`.
pub fn compare_rows(
    settings: &Settings,
    table: &FeatureTable,
    split_kind: crate::regress::settings::SplitKind,
) -> crate::Result<Vec<CompareRow>> {
    crate::workflow::training::check_enough_rows(table, &[split_kind], settings)?;
    let s = validation_split(split_kind, &table.times(), &settings.training);
    let obs = split::pick(&table.observations(), &s.validation);
    let labels = split::pick(&table.labels(), &s.validation);
    let mut rows = Vec::new();
    for kind in RegressorKind::ALL {
        let step = Step::start(&format!(
            "training {} on {} rows",
            kind.name(),
            s.train.len()
        ));
        let t0 = Instant::now();
        let image = crate::regress::model_file::ImageSize {
            width: settings.camera.width,
            height: settings.camera.height,
        };
        let model = fit_rows(kind, settings, table, &s.train, image)?;
        let train_s = t0.elapsed().as_secs_f64();
        step.finish();
        let t1 = Instant::now();
        let metrics = score(&model, &obs, &labels);
        let predict_us = t1.elapsed().as_secs_f64() * 1e6 / obs.len().max(1) as f64;
        rows.push(CompareRow {
            kind,
            metrics,
            train_s,
            predict_us,
        });
    }
    Ok(rows)
}

fn compare(args: &EvalArgs, settings: &Settings, table: &FeatureTable) -> anyhow::Result<()> {
    let split_kind = args.split.unwrap_or(settings.training.split);
    let rows = compare_rows(settings, table, split_kind)?;
    if args.json {
        let mut out = Map::new();
        for r in &rows {
            let mut v = serde_json::to_value(&r.metrics)?;
            if let Value::Object(o) = &mut v {
                o.insert("train_s".into(), json!(r.train_s));
                o.insert("predict_us".into(), json!(r.predict_us));
            }
            out.insert(r.kind.name().into(), v);
        }
        println!("{}", serde_json::to_string_pretty(&Value::Object(out))?);
        return Ok(());
    }
    println!(
        "compare on {} ({} rows; {}; metres; MAD = mean absolute deviation)",
        args.features.display(),
        table.rows.len(),
        split_label(split_kind, settings)
    );
    println!(
        "{}  {:>8}  {:>10}",
        metrics_header("regressor"),
        "train",
        "predict"
    );
    for r in &rows {
        println!(
            "{}  {:>7.1}s  {:>8.2}µs",
            metrics_row(r.kind.name(), &r.metrics),
            r.train_s,
            r.predict_us
        );
    }
    Ok(())
}
