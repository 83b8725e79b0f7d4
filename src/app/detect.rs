//! `groundcam detect`: frames → detector → tracker → features CSV (DESIGN.md §4 columns
//! `t,frame,u,v,area,w,h,track`, flushed about every second of video so a killed run keeps
//! all but the last second).

use std::sync::Arc;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};

use crate::cli::DetectArgs;

/// Rows between flushes: about a second of video.
pub const FLUSH_EVERY: usize = 25;
use crate::clock::SystemClock;
use crate::config::Settings;
use crate::error::{Error, Result};
use crate::features::{FeatureRow, FeatureWriter};
use crate::vision::capture::{open_source, quiet_opencv_logging};
use crate::vision::live::LiveOptions;
use crate::vision::{FrameSource, Paced, SourceSpec, VisionPipeline};

/// What a detect run did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DetectSummary {
    /// Frames read from the source.
    pub frames: u64,
    /// Frames with a primary-track observation (rows written).
    pub with_track: u64,
    /// Tracks started / confirmed.
    pub tracks_started: u64,
    pub tracks_confirmed: u64,
    /// Frames that could not be decoded.
    pub corrupt: u64,
    /// Live reconnects.
    pub reconnects: u64,
    /// Wall time, seconds.
    pub elapsed_s: f64,
}

impl DetectSummary {
    /// Frames per second of wall time.
    pub fn fps(&self) -> f64 {
        self.frames as f64 / self.elapsed_s.max(1e-9)
    }
}

/// Run frames from `source` through `pipeline` into `out` until the source ends (or
/// `max_frames`).
pub fn run_detect(
    source: &mut dyn FrameSource,
    pipeline: &mut VisionPipeline,
    out: &mut FeatureWriter,
    progress: Option<&ProgressBar>,
    max_frames: Option<u64>,
) -> Result<DetectSummary> {
    let start = Instant::now();
    let mut s = DetectSummary::default();
    while max_frames.is_none_or(|m| s.frames < m) {
        let Some(frame) = source.next_frame()? else {
            break;
        };
        s.frames += 1;
        if let Some(obs) = pipeline.process(&frame)? {
            out.write(&FeatureRow::from_track(&obs))?;
            s.with_track += 1;
        }
        if let Some(p) = progress {
            p.set_position(frame.index + 1);
        }
    }
    out.flush()?;
    let st = source.stats();
    let ts = pipeline.tracker_stats();
    s.tracks_started = ts.started;
    s.tracks_confirmed = ts.confirmed;
    s.corrupt = st.corrupt;
    s.reconnects = st.reconnects;
    s.elapsed_s = start.elapsed().as_secs_f64();
    Ok(s)
}

/// `groundcam detect`.
pub fn run(settings: &Settings, args: &DetectArgs) -> anyhow::Result<()> {
    quiet_opencv_logging();
    // One OpenCV thread: the per-frame work is small and the other core decodes.
    opencv::core::set_num_threads(1).map_err(|e| Error::Runtime(e.to_string()))?;
    let spec = match (&args.video, &args.camera) {
        (Some(v), None) => SourceSpec::File(v.clone()),
        (None, Some(c)) => SourceSpec::parse_camera(c).map_err(Error::Usage)?,
        _ => {
            return Err(
                Error::Usage("give exactly one of --video FILE or --camera SRC".into()).into(),
            )
        }
    };
    let clock = Arc::new(SystemClock::new());
    let inner = open_source(&spec, clock.clone(), LiveOptions::default()).map_err(Error::from)?;
    let mut source: Box<dyn FrameSource> = if args.paced {
        Box::new(Paced::new(inner, clock, 1.0, false))
    } else {
        inner
    };
    let info = source.info().clone();
    let mut out = FeatureWriter::create(&args.out, true, false)?;
    out.set_flush_every(FLUSH_EVERY);
    let mut pipeline = VisionPipeline::new(&settings.vision, &settings.tracking);
    let progress = info.frame_count.filter(|_| !info.live).map(|n| {
        let p = ProgressBar::new(n);
        p.set_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} frames {per_sec} eta {eta}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        p
    });
    let s = run_detect(
        &mut *source,
        &mut pipeline,
        &mut out,
        progress.as_ref(),
        args.max_frames,
    )?;
    if let Some(p) = progress {
        p.finish_and_clear();
    }
    if s.frames == 0 {
        return Err(Error::bad_input(&info.name, "no frames").into());
    }
    println!("{}: {}x{}", info.name, info.width, info.height);
    println!(
        "frames read        {} ({} corrupt, skipped)",
        s.frames, s.corrupt
    );
    println!(
        "frames with track  {} ({:.1} %)",
        s.with_track,
        100.0 * s.with_track as f64 / s.frames as f64
    );
    println!(
        "tracks started     {} ({} confirmed)",
        s.tracks_started, s.tracks_confirmed
    );
    if info.live {
        println!("reconnects         {}", s.reconnects);
    }
    println!(
        "rate               {:.1} frames/s ({:.1} s)",
        s.fps(),
        s.elapsed_s
    );
    println!("wrote {} rows to {}", out.rows(), args.out.display());
    Ok(())
}
