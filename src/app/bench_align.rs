//! `groundcam bench align`: `--align auto` tried on `collect` sessions, whose frames and
//! telemetry share one clock so the true offset is known. The session's frames are moved
//! to a video clock starting at 0 and the search is centred on guesses 0–30 s off the truth,
//! as `train --video V --tlog T --video-start S --align auto` would see them. Every guess
//! must end in the true offset (within [`MAX_ERROR_S`]) or a refusal, never a wrong offset.

use std::path::Path;

use serde::Serialize;

use crate::config::Settings;
use crate::error::{Error, Result};
use crate::features::{read_session_features, FeatureRow, FeatureTable};
use crate::regress::model_file::ImageSize;
use crate::session::{SessionInfo, SessionPaths};
use crate::telemetry::labels::labels_from_tlog;
use crate::workflow::video_training::align_frames;

/// How far the guessed start is from the truth, seconds.
pub const GUESSES_S: [f64; 7] = [0.0, 2.3, -5.0, 9.0, -14.0, 21.0, 29.0];
/// Half-width of the search around each guess (the `--align-window` default), seconds.
pub const WINDOW_S: f64 = 30.0;
/// An offset further than this from the truth is wrong, seconds (the bound).
pub const MAX_ERROR_S: f64 = 0.040;

/// One guess.
#[derive(Debug, Clone, Serialize)]
pub struct AlignTrialRow {
    /// Guessed start − true start, seconds.
    pub guess_off_s: f64,
    /// Found offset − true offset, seconds (`None`: refused).
    pub error_s: Option<f64>,
    /// The σ the aligner claimed, seconds.
    pub sigma_s: Option<f64>,
    pub inlier_share: Option<f64>,
    pub robust_px: Option<f64>,
    /// Independent looks the fit had (frames over their errors' autocorrelation time).
    pub looks: Option<f64>,
    /// The refusal, when there was one.
    pub refused: Option<String>,
}

/// A session's trials.
#[derive(Debug, Clone, Default, Serialize)]
pub struct AlignSummary {
    pub trials: Vec<AlignTrialRow>,
}

impl AlignSummary {
    /// Guesses that ended in an offset further than [`MAX_ERROR_S`] from the truth.
    pub fn wrong(&self) -> usize {
        self.trials
            .iter()
            .filter(|t| t.error_s.is_some_and(|e| e.abs() > MAX_ERROR_S))
            .count()
    }

    pub fn refused(&self) -> usize {
        self.trials.iter().filter(|t| t.refused.is_some()).count()
    }

    /// Largest |error| of the offsets found, seconds.
    pub fn worst_s(&self) -> Option<f64> {
        self.trials
            .iter()
            .filter_map(|t| t.error_s.map(f64::abs))
            .max_by(f64::total_cmp)
    }

    /// Largest |error|/σ of the offsets found.
    pub fn worst_z(&self) -> Option<f64> {
        self.trials
            .iter()
            .filter_map(|t| Some(t.error_s?.abs() / t.sigma_s?))
            .max_by(f64::total_cmp)
    }

    /// "found/refused/wrong, worst error ms, worst |z|".
    pub fn cell(&self) -> String {
        format!(
            "{}/{}/{} {:>5} {:>5}",
            self.trials.len() - self.refused(),
            self.refused(),
            self.wrong(),
            self.worst_s()
                .map(|w| format!("{:.0}", w * 1e3))
                .unwrap_or_else(|| "-".into()),
            self.worst_z()
                .map(|z| format!("{z:.1}"))
                .unwrap_or_else(|| "-".into()),
        )
    }
}

/// Try every guess of [`GUESSES_S`] on the session in `dir`.
pub fn check_session(dir: &Path, settings: &Settings) -> Result<AlignSummary> {
    let paths = SessionPaths::new(dir);
    let info = SessionInfo::load(&paths.info())?;
    let (table, _) = read_session_features(&paths.features())?;
    let (labels, _) = labels_from_tlog(&paths.telemetry(), &settings.labels, None, None)?;
    let t0 = table
        .rows
        .first()
        .map(|r| r.t)
        .ok_or_else(|| Error::bad_input(paths.features(), "no tracked frame"))?;
    let video = FeatureTable {
        rows: table
            .rows
            .iter()
            .map(|r| FeatureRow { t: r.t - t0, ..*r })
            .collect(),
        ..table
    };
    let image = ImageSize {
        width: info.width,
        height: info.height,
    };
    let trials = GUESSES_S
        .iter()
        .map(|&g| {
            let guess = t0 + g;
            match align_frames(
                &video,
                &labels.track,
                (guess - WINDOW_S, guess + WINDOW_S),
                image,
                &settings.labels,
            ) {
                Ok(a) => AlignTrialRow {
                    guess_off_s: g,
                    error_s: Some(a.offset_s - t0),
                    sigma_s: Some(a.sigma_s),
                    inlier_share: Some(a.inlier_share),
                    robust_px: Some(a.robust_px),
                    looks: Some(a.looks),
                    refused: None,
                },
                Err(e) => AlignTrialRow {
                    guess_off_s: g,
                    error_s: None,
                    sigma_s: None,
                    inlier_share: None,
                    robust_px: None,
                    looks: None,
                    refused: Some(e.to_string()),
                },
            }
        })
        .collect();
    Ok(AlignSummary { trials })
}

/// `bench align --session DIR...`.
pub fn run(sessions: &[std::path::PathBuf], settings: &Settings, json: bool) -> anyhow::Result<()> {
    println!(
        "bench align: guesses {GUESSES_S:?} s off the true start, ±{WINDOW_S} s searched; \
         an offset more than {:.0} ms off is wrong",
        MAX_ERROR_S * 1e3
    );
    let mut wrong = 0;
    for dir in sessions {
        let s = check_session(dir, settings)?;
        println!("{}", dir.display());
        for t in &s.trials {
            match (t.refused.as_deref(), t.error_s) {
                (None, Some(e)) => println!(
                    "  guess {:+6.1} s: error {:+7.1} ms, σ {:5.1} ms, {:.0} % inliers, {:.2} px, {:.0} looks{}",
                    t.guess_off_s,
                    e * 1e3,
                    t.sigma_s.unwrap_or(f64::NAN) * 1e3,
                    100.0 * t.inlier_share.unwrap_or(0.0),
                    t.robust_px.unwrap_or(f64::NAN),
                    t.looks.unwrap_or(f64::NAN),
                    if e.abs() > MAX_ERROR_S { "  WRONG" } else { "" }
                ),
                (r, _) => println!(
                    "  guess {:+6.1} s: refused: {}",
                    t.guess_off_s,
                    r.unwrap_or("-")
                ),
            }
        }
        println!(
            "  found/refused/wrong, worst ms, worst |err|/σ: {}",
            s.cell()
        );
        wrong += s.wrong();
        if json {
            println!("{}", serde_json::to_string(&s)?);
        }
    }
    if wrong > 0 {
        anyhow::bail!("{wrong} guesses ended in a wrong offset");
    }
    Ok(())
}
