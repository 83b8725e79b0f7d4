//! Training input from a video recorded separately from the telemetry (`train --video V
//! --tlog T`). The vision front end runs over the video as fast as it decodes, the labels come
//! from the log, and the two clocks are tied by `--video-start` (UNIX s) or `--time-offset`
//! (seconds after the log's first record, as `replay` reads it), or estimated (`--align auto`).

use std::path::Path;

use crate::config::Settings;
use crate::error::{Error, Result};
use crate::features::{FeatureRow, FeatureTable};
use crate::regress::model_file::ImageSize;
use crate::telemetry::align::{estimate_offset, AlignError, AlignParams, Alignment, TrackPoint};
use crate::telemetry::dataset::label_features;
use crate::telemetry::labels::{labels_from_tlog, LabelSettings, LabelTrack};
use crate::vision::capture::{quiet_opencv_logging, FileOptions, FileSource};
use crate::vision::site_background::{Recording, SiteBackground};
use crate::vision::{FrameSource, VisionPipeline};
use crate::workflow::training::TrainInput;

/// Every tracked frame of the video (t = file position, seconds), its image size and the
/// site background (the median of frames sampled over it; `None` for a short video).
pub fn detect_video(
    path: &Path,
    settings: &Settings,
) -> Result<(FeatureTable, ImageSize, Option<SiteBackground>)> {
    quiet_opencv_logging();
    let mut file = FileSource::open(path, FileOptions::default()).map_err(Error::from)?;
    let mut src = Recording::new(&mut file);
    let info = src.info().clone();
    let bar = crate::workflow::progress::bar(info.frame_count.unwrap_or(0), "detecting");
    let mut pipe = VisionPipeline::new(&settings.vision, &settings.tracking);
    let mut rows = Vec::new();
    while let Some(frame) = src.next_frame().map_err(Error::from)? {
        if let Some(o) = pipe.process(&frame)? {
            rows.push(FeatureRow::from_track(&o));
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok((
        FeatureTable {
            rows,
            has_bbox: true,
            labelled: false,
        },
        ImageSize {
            width: info.width,
            height: info.height,
        },
        src.recorder().median(),
    ))
}

/// UNIX seconds of the video's first frame from `--video-start` (UNIX s) or `--time-offset`
/// (seconds after the log's first record, whose UNIX time `log_start_s` reads): one meaning
/// of `--time-offset` in `train` and `replay`. The two exclude each other on the command line.
pub fn video_start_s(
    start: Option<f64>,
    offset: Option<f64>,
    log_start_s: impl FnOnce() -> Result<f64>,
) -> Result<f64> {
    match (start, offset) {
        (Some(u), _) => Ok(u),
        (None, Some(o)) => Ok(log_start_s()? + o),
        (None, None) => Err(Error::Usage(
            "give --video-start UNIX_S or --time-offset S".into(),
        )),
    }
}

/// UNIX seconds of the first record from `system` in `tlog` (log time 0, as `replay` counts
/// it).
pub fn first_record_s(tlog: &Path, system: u8) -> Result<f64> {
    let data = crate::telemetry::tlog::read_file(tlog)?;
    crate::telemetry::TlogSlice::new(&data)
        .find(|r| r.header.system_id == system as u32)
        .map(|r| r.t_us as f64 * 1e-6)
        .ok_or_else(|| Error::bad_input(tlog, format!("no record from system {system}")))
}

/// What separates the blob's centroid from the logged position, metres (1σ per axis): the
/// silhouette's centroid moves with attitude and landing gear by about a quarter of a 1 m
/// airframe's span.
const CENTROID_OFFSET_SD_M: f64 = 0.25;

/// `--align auto`: the offset (s, log UNIX time − video time) in `window` at which the
/// tracked frames and the labels agree on one camera, or why none can be trusted.
pub fn align_frames(
    frames: &FeatureTable,
    labels: &LabelTrack,
    window: (f64, f64),
    image: ImageSize,
    settings: &LabelSettings,
) -> std::result::Result<Alignment, AlignError> {
    let track: Vec<TrackPoint> = frames
        .rows
        .iter()
        .map(|r| TrackPoint {
            t_s: r.t,
            uv: nalgebra::Vector2::new(r.obs.u, r.obs.v),
        })
        .collect();
    let lookup = |t: f64| labels.at((t * 1e6).round() as i64);
    estimate_offset(
        &track,
        &lookup,
        AlignParams {
            search: window,
            coarse_step_s: ALIGN_SCAN_STEP_S,
            image: Some((image.width, image.height)),
            label_sigma_m: settings.max_h_acc_m.hypot(CENTROID_OFFSET_SD_M),
        },
    )
}

/// Scan step of `--align auto`, seconds: at survey speed (8 m/s) the drone moves 2 m.
const ALIGN_SCAN_STEP_S: f64 = 0.25;

/// One line on how an alignment came out.
pub fn describe_alignment(a: &Alignment) -> String {
    format!(
        "estimated ± {:.1} ms (1σ, frame errors correlated) from {} frames, {:.0} % within \
         the noise, reprojection {:.2} px robust / {:.2} px RMS, track jitter {:.2} px{}",
        a.sigma_s * 1e3,
        a.frames,
        100.0 * a.inlier_share,
        a.robust_px,
        a.rms_px,
        a.track_noise_px,
        a.runner_up
            .map(|(o, s)| format!("; next best {o:.2} s with {:.0} %", 100.0 * s))
            .unwrap_or_default()
    )
}

/// The video, its telemetry log and how their clocks are tied (`train --video`'s options).
pub struct VideoArgs<'a> {
    pub video: &'a Path,
    pub tlog: &'a Path,
    /// Vehicle system id whose telemetry labels the frames (default: the only vehicle).
    pub system: Option<u8>,
    /// UNIX time (s) at which the video's first frame was captured (`--video-start`).
    pub video_start: Option<f64>,
    /// The video's first frame was captured this many seconds after the log's first record
    /// of the labelled vehicle (`--time-offset`).
    pub time_offset: Option<f64>,
    /// Estimate the video-to-log offset from the data (`--align auto`).
    pub align: bool,
    /// Half-width of the search around a given start/offset, seconds (`--align-window`).
    pub align_window: f64,
}

/// Build the labelled training input.
pub fn video_input(args: &VideoArgs, settings: &Settings) -> Result<TrainInput> {
    let (video, tlog) = (args.video, args.tlog);
    let (frames, image, background) = detect_video(video, settings)?;
    if frames.rows.is_empty() {
        return Err(Error::bad_input(
            video,
            "the drone was never tracked in this video",
        ));
    }
    let (labels, report) = labels_from_tlog(tlog, &settings.labels, args.system, None)?;
    // One meaning of --time-offset across commands (`replay` too): the video's first frame
    // is that many seconds after the log's first record of the vehicle.
    let given = match (args.video_start, args.time_offset) {
        (None, None) => None,
        (start, offset) => Some(video_start_s(start, offset, || {
            first_record_s(tlog, labels.stats.system_id)
        })?),
    };
    let (offset, how) = match (args.align, given) {
        (false, Some(o)) => (o, "as given".to_string()),
        (false, None) => return Err(Error::Usage(
            "tie the video to the log: give --video-start UNIX_S, --time-offset S or --align auto"
                .into(),
        )),
        (true, _) => {
            let window = match given {
                Some(o) => (o - args.align_window, o + args.align_window),
                None => {
                    let lt = labels.track.labels();
                    let video_len = frames.rows.last().map(|r| r.t).unwrap_or(0.0);
                    (
                        lt[0].t_us as f64 * 1e-6 - video_len,
                        lt[lt.len() - 1].t_us as f64 * 1e-6,
                    )
                }
            };
            let a = align_frames(&frames, &labels.track, window, image, &settings.labels)
                .map_err(|e| Error::bad_input(video, format!("--align auto: {e}")))?;
            (a.offset_s, describe_alignment(&a))
        }
    };
    let (table, stats) = label_features(&frames, &labels.track, Some(&labels.attitude), offset);
    if table.rows.is_empty() {
        return Err(Error::bad_input(
            video,
            format!(
                "no tracked frame falls inside the accepted labels at offset {offset:.3} s ({})",
                labels.stats
            ),
        ));
    }
    Ok(TrainInput {
        table,
        origin: Some(labels.track.origin()),
        image,
        describe: format!(
            "{} + {}: video start {offset:.3} (UNIX s; {how}); {} of {} tracked frames labelled; {}; tlog: {}",
            video.display(),
            tlog.display(),
            stats.labelled,
            stats.frames,
            labels.stats,
            report
        ),
        labelled_here: true,
        background,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_offset_counts_from_the_logs_first_record_as_in_replay() {
        // Issue 15: `train` took --time-offset as an absolute UNIX time, `replay` as seconds
        // after the log's start.
        let log_start = || Ok(1_766_000_000.0);
        assert_eq!(
            video_start_s(None, Some(12.5), log_start).unwrap(),
            1_766_000_012.5
        );
        assert_eq!(
            video_start_s(Some(1_766_000_100.0), None, log_start).unwrap(),
            1_766_000_100.0
        );
        assert!(video_start_s(None, None, log_start).is_err());
    }
}
