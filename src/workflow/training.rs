//! The training workflow `train`, `sim`, `fly-sitl`, `eval` and the tests share: labelled rows
//! (from a `collect` session: frames and telemetry on one clock), validation on the random and
//! the time-blocked split (errors in metres, site NED), the fit on every row, and the model file
//! saved with its labelled rows and site background beside it.

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::config::Settings;
use crate::features::{read_session_features, write_features, FeatureTable};
use crate::geo::GeoOrigin;
use crate::regress::model_file::{ImageSize, ModelFile, Validation};
use crate::regress::settings::SplitKind;
use crate::regress::{fit, score, split, validation_split, RegressorKind, TrainData};
use crate::session::{SessionInfo, SessionPaths};
use crate::telemetry::dataset::label_features;
use crate::telemetry::labels::labels_from_tlog;
use crate::vision::site_background::{self, SiteBackground};
use crate::workflow::progress::Step;
use crate::workflow::report::{metrics_header, metrics_row};

/// Fit `kind` on the rows `idx` of `table`.
pub fn fit_rows(
    kind: RegressorKind,
    settings: &Settings,
    table: &FeatureTable,
    idx: &[usize],
    image: ImageSize,
) -> crate::Result<crate::regress::Model> {
    let obs = split::pick(&table.observations(), idx);
    let labels = split::pick(&table.labels(), idx);
    let times = split::pick(&table.times(), idx);
    fit(
        kind,
        &settings.regression,
        &settings.training,
        table.has_bbox,
        TrainData {
            obs: &obs,
            labels: &labels,
            times: &times,
            image: Some((image.width, image.height)),
        },
    )
}

/// Validate `kind` on `split_kind`: fit on the training part, score the held-out part — only
/// its rows marked in `scored` when given (see [`drone_rows`]).
pub fn validate(
    kind: RegressorKind,
    settings: &Settings,
    table: &FeatureTable,
    split_kind: SplitKind,
    image: ImageSize,
    scored: Option<&[bool]>,
) -> crate::Result<crate::regress::metrics::Metrics> {
    let s = validation_split(split_kind, &table.times(), &settings.training);
    let model = fit_rows(kind, settings, table, &s.train, image)?;
    let held: Vec<usize> = s
        .validation
        .iter()
        .copied()
        .filter(|&i| scored.is_none_or(|k| k[i]))
        .collect();
    let obs = split::pick(&table.observations(), &held);
    let labels = split::pick(&table.labels(), &held);
    Ok(score(&model, &obs, &labels))
}

/// Which rows of a labelled table show the drone: those whose pixel fits the camera that the
/// rows calibrate (`regress::geometric_inliers`). A collection holds stretches where the
/// tracker followed foliage or a bird while the label followed the drone; scoring a
/// regressor on them measures the tracker, and a few rows hundreds of pixels off made the
/// time-blocked figures of one simulated collection swing between 0.8 and 3.7 m. None when
/// every row fits (or no camera can be fitted).
pub fn drone_rows(table: &FeatureTable, image: ImageSize) -> Option<Vec<bool>> {
    let (obs, labels, times) = (table.observations(), table.labels(), table.times());
    let keep = crate::regress::geometric_inliers(TrainData {
        obs: &obs,
        labels: &labels,
        times: &times,
        image: Some((image.width, image.height)),
    })?;
    if keep.len() == table.rows.len() || keep.len() < 20 {
        return None;
    }
    let mut mark = vec![false; table.rows.len()];
    keep.iter().for_each(|&i| mark[i] = true);
    Some(mark)
}

/// Human label of a split.
pub fn split_label(kind: SplitKind, settings: &Settings) -> String {
    match kind {
        SplitKind::Random => format!(
            "random {:.0} % held out",
            100.0 * settings.training.validation_fraction
        ),
        SplitKind::Blocked => format!("time-blocked ({} blocks)", settings.training.blocks),
    }
}

/// The labelled rows to train on and where they came from.
pub struct TrainInput {
    pub table: FeatureTable,
    pub origin: Option<GeoOrigin>,
    pub image: ImageSize,
    /// One line describing the source (and its labelling).
    pub describe: String,
    /// Whether the table was labelled here (then it is written next to the model).
    pub labelled_here: bool,
    /// The site without the drone, from the same flight (kept beside the model).
    pub background: Option<SiteBackground>,
}

/// `image` (width, height px) when given, else the config's `camera.width/height`.
pub(crate) fn image_size(image: Option<(u32, u32)>, settings: &Settings) -> ImageSize {
    image
        .map(|(width, height)| ImageSize { width, height })
        .unwrap_or(ImageSize {
            width: settings.camera.width,
            height: settings.camera.height,
        })
}

/// Frames and telemetry of a `collect` session in `dir`, labelled on the session clock from
/// the autopilot `system` (default: the first heard); `image` overrides the session's size.
pub fn session_input(
    dir: &Path,
    system: Option<u8>,
    image: Option<(u32, u32)>,
    settings: &Settings,
) -> crate::Result<TrainInput> {
    let paths = SessionPaths::new(dir);
    let info = match paths.info().exists() {
        true => Some(SessionInfo::load(&paths.info())?),
        false => None,
    };
    // The session's writer flushes rows as they come: a killed `collect` leaves its last
    // line torn, which is left out (and said), not a reason to refuse the session.
    let (frames, torn) = read_session_features(&paths.features())?;
    let torn_note = match &torn {
        Some(t) => {
            let note = format!(
                "; {}: line {} was cut off mid-write ({} bytes, the session was interrupted) and is left out",
                paths.features().display(),
                t.line,
                t.bytes
            );
            tracing::warn!("{}", &note[2..]);
            note
        }
        None => String::new(),
    };
    let (labels, report) = labels_from_tlog(&paths.telemetry(), &settings.labels, system, None)?;
    let (table, stats) = label_features(&frames, &labels.track, Some(&labels.attitude), 0.0);
    if table.rows.is_empty() {
        return Err(crate::Error::bad_input(
            paths.features(),
            format!(
                "no frame falls inside the accepted labels ({}; {})",
                labels.stats, report
            ),
        ));
    }
    let background = match paths.background().exists() {
        true => Some(SiteBackground::load(&paths.background())?),
        false => None,
    };
    let image = match (&info, image) {
        (Some(i), None) => ImageSize {
            width: i.width,
            height: i.height,
        },
        _ => image_size(image, settings),
    };
    Ok(TrainInput {
        table,
        origin: Some(labels.track.origin()),
        image,
        describe: format!(
            "session {}: {} of {} tracked frames labelled ({} unlabelled); {}; tlog: {}{torn_note}",
            dir.display(),
            stats.labelled,
            stats.frames,
            stats.unlabelled,
            labels.stats,
            report
        ),
        labelled_here: true,
        background,
    })
}

/// The labelled features written next to a model: `M.json` → `M.features.csv`.
pub fn labelled_csv_path(model: &Path) -> PathBuf {
    model.with_extension("features.csv")
}

/// Validate `regressor` on both splits (`primary` first), fit it on every row and save it
/// to `out` (and the labelled rows next to it when they were labelled here); the report goes
/// to `w`.
pub fn train_and_save(
    input: &TrainInput,
    regressor: RegressorKind,
    primary: SplitKind,
    settings: &Settings,
    out: &Path,
    w: &mut dyn std::io::Write,
) -> crate::Result<ModelFile> {
    let table = &input.table;
    let splits = match primary {
        SplitKind::Random => [SplitKind::Random, SplitKind::Blocked],
        SplitKind::Blocked => [SplitKind::Blocked, SplitKind::Random],
    };
    check_enough_rows(table, &splits, settings)?;
    let io = |e: std::io::Error| crate::Error::Runtime(format!("writing the report: {e}"));
    writeln!(w, "train {} on {}", regressor.name(), input.describe).map_err(io)?;
    if input.labelled_here {
        let csv = labelled_csv_path(out);
        write_features(&csv, table)?;
        writeln!(w, "wrote the labelled features to {}", csv.display()).map_err(io)?;
    }
    let scored = drone_rows(table, input.image);
    writeln!(w, "{}", metrics_header("validation")).map_err(io)?;
    let mut validation = Validation::new();
    for kind in splits {
        let step = Step::start(&format!(
            "validating on the {} split",
            split_label(kind, settings)
        ));
        let m = validate(
            regressor,
            settings,
            table,
            kind,
            input.image,
            scored.as_deref(),
        )?;
        step.finish();
        writeln!(w, "{}", metrics_row(&split_label(kind, settings), &m)).map_err(io)?;
        validation.insert(format!("{kind:?}").to_lowercase(), m);
    }
    if let Some(k) = &scored {
        let off = k.iter().filter(|&&x| !x).count();
        writeln!(
            w,
            "({off} of {} rows not scored: their pixel does not fit the camera the other rows \
             calibrate — the tracker on another object)",
            k.len()
        )
        .map_err(io)?;
    }
    let step = Step::start(&format!(
        "fitting {} on all {} rows",
        regressor.name(),
        table.rows.len()
    ));
    let t0 = Instant::now();
    let all: Vec<usize> = (0..table.rows.len()).collect();
    let model = fit_rows(regressor, settings, table, &all, input.image)?;
    let secs = t0.elapsed().as_secs_f64();
    step.finish();
    let file = ModelFile::new(
        model,
        input.image,
        input.origin,
        validation,
        table.rows.len(),
    );
    file.save(out)?;
    keep_site_background(input, out, w)?;
    writeln!(
        w,
        "saved {} ({} fitted on all {} rows in {:.1} s; the validation above is of fits on the training parts)",
        out.display(),
        regressor.name(),
        table.rows.len(),
        secs
    )
    .map_err(io)?;
    Ok(file)
}

/// Keep the input's site background beside the model `out` (`M.background.png`), or remove
/// one a previous model of that name left (it would be of another flight, maybe another site).
fn keep_site_background(
    input: &TrainInput,
    out: &Path,
    w: &mut dyn std::io::Write,
) -> crate::Result<()> {
    let io = |e: std::io::Error| crate::Error::Runtime(format!("writing the report: {e}"));
    let path = site_background::beside_model(out);
    let size = (input.image.width as usize, input.image.height as usize);
    let bg = input.background.as_ref();
    if let Some(bg) = bg.filter(|bg| (bg.width(), bg.height()) == size) {
        bg.save(&path)?;
        return writeln!(
            w,
            "saved the site background (the flight without the drone) to {}",
            path.display()
        )
        .map_err(io);
    }
    if let Some(bg) = bg {
        writeln!(
            w,
            "the site background ({}x{}) is not of the training images' size ({}x{}): not kept",
            bg.width(),
            bg.height(),
            size.0,
            size.1
        )
        .map_err(io)?;
    }
    if path.exists() {
        std::fs::remove_file(&path).map_err(|e| crate::Error::io(&path, "remove", e))?;
        writeln!(w, "removed {}: it was an earlier model's", path.display()).map_err(io)?;
    }
    Ok(())
}

/// Fewest labelled rows a model is fitted on ([`crate::regress::fit`] refuses fewer).
pub const MIN_TRAIN_ROWS: usize = 20;

/// Refuse a table too small to validate and fit, in terms of the table the user gave: the
/// fit inside a validation split sees only that split's training part, and a message about
/// "13 rows" for a file of 20 would not say why.
pub fn check_enough_rows(
    table: &FeatureTable,
    splits: &[SplitKind],
    settings: &Settings,
) -> crate::Result<()> {
    let rows = table.rows.len();
    if rows < MIN_TRAIN_ROWS {
        return Err(crate::Error::Usage(format!(
            "{rows} labelled rows are too few to train a model (need at least {MIN_TRAIN_ROWS})"
        )));
    }
    let times = table.times();
    for &kind in splits {
        let s = validation_split(kind, &times, &settings.training);
        if s.train.len() < MIN_TRAIN_ROWS {
            return Err(crate::Error::Usage(format!(
                "{rows} labelled rows are too few to validate on: the {} split leaves {} of them to fit on, and a model needs at least {MIN_TRAIN_ROWS}",
                split_label(kind, settings),
                s.train.len()
            )));
        }
    }
    Ok(())
}

/// Refuse an output path that cannot be created, before any long work.
pub fn check_writable(path: &std::path::Path) -> crate::Result<()> {
    let probe = path.with_extension("json.tmp");
    std::fs::write(&probe, b"").map_err(|e| crate::Error::io(path, "create", e))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(background: Option<SiteBackground>) -> TrainInput {
        TrainInput {
            table: FeatureTable {
                rows: Vec::new(),
                has_bbox: true,
                labelled: true,
            },
            origin: None,
            image: ImageSize {
                width: 8,
                height: 6,
            },
            describe: String::new(),
            labelled_here: true,
            background,
        }
    }

    #[test]
    fn the_site_background_goes_beside_the_model_and_an_older_ones_is_removed() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("m.json");
        let beside = site_background::beside_model(&out);
        let bg = SiteBackground::new(8, 6, vec![90; 48]).unwrap();
        let mut said = Vec::new();
        keep_site_background(&input(Some(bg.clone())), &out, &mut said).unwrap();
        assert_eq!(SiteBackground::load(&beside).unwrap(), bg);
        // Trained again under the same name from a flight without one (a features CSV), or
        // with one of another size: the old background is not left to be used with it.
        keep_site_background(&input(None), &out, &mut said).unwrap();
        assert!(!beside.exists());
        keep_site_background(&input(Some(bg.clone())), &out, &mut said).unwrap();
        let other = SiteBackground::new(4, 3, vec![90; 12]).unwrap();
        keep_site_background(&input(Some(other)), &out, &mut said).unwrap();
        assert!(!beside.exists());
        let said = String::from_utf8(said).unwrap();
        assert!(
            said.contains("not kept") && said.contains("removed"),
            "{said}"
        );
    }
}
