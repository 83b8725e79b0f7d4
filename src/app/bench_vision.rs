//! `groundcam bench vision`: issue 3's targets on rendered 1440×1080 MJPG flights.
//!
//! For each flight: render it to MJPG (the drone 45–100 m away, focal lengths spread so it
//! spans about 20–140 px over the set), then in the same run and on the same file measure
//! OpenCV's decode-only rate (plain `VideoCapture::read`, BGR, the floor `detect` is held to),
//! the grey fast-path decode rate, the rate of `detect` (file → CSV, the same code as the
//! command) and the rate of detection + tracking on frames already decoded; score the
//! tracked observations against the true mask. OpenCV runs on one thread throughout.

use std::path::PathBuf;
use std::time::Instant;

use opencv::core::Mat;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};
use serde::Serialize;

use super::detect::run_detect;
use crate::cli::BenchVisionArgs;
use crate::config::Settings;
use crate::error::{Error, Result};
use crate::features::FeatureWriter;
use crate::sim::score::{Detection, VisionScore};
use crate::sim::{TestFlight, TestFlightSpec};
use crate::vision::capture::{quiet_opencv_logging, FileOptions, FileSource};
use crate::vision::{FrameSource, VisionPipeline};

/// Start-up allowance before coverage counts, seconds (issue 3: at most 1 s).
const STARTUP_S: f64 = 1.0;

#[derive(Debug, Clone, Serialize)]
struct FlightReport {
    seed: u64,
    focal_px: f64,
    frames: u64,
    /// Drone bounding-box width over the flight, pixels (min, max).
    span_px: (i32, i32),
    /// Distance over the flight, metres (min, max).
    distance_m: (f64, f64),
    bird: bool,
    post: bool,
    leave_frame: bool,
    render_fps: f64,
    /// Rendering alone (no encoding), frames/s.
    render_only_fps: f64,
    decode_bgr_fps: f64,
    decode_gray_fps: f64,
    detect_fps: f64,
    detect_vs_decode: f64,
    detect_vs_gray_decode: f64,
    pipeline_fps: f64,
    score: VisionScore,
}

#[derive(Debug, Serialize)]
struct Report {
    flights: Vec<FlightReport>,
    pooled: VisionScore,
    /// Frame-weighted rates over all flights, frames/s.
    decode_bgr_fps: f64,
    decode_gray_fps: f64,
    detect_fps: f64,
    detect_vs_decode: f64,
    detect_vs_gray_decode: f64,
    pipeline_fps: f64,
}

fn cv(e: opencv::Error) -> Error {
    Error::Runtime(format!("opencv: {e}"))
}

/// The flights of the benchmark: focal lengths spread over 1700–4900 px, every one with a
/// crossing bird, some with a post to hide behind, some leaving the frame.
pub fn bench_flights(n: usize, seconds: f64, seed: u64) -> Vec<TestFlightSpec> {
    (0..n)
        .map(|i| {
            let t = if n > 1 {
                i as f64 / (n - 1) as f64
            } else {
                0.5
            };
            TestFlightSpec {
                seed: seed + i as u64,
                focal_px: 1700.0 + t * 3200.0,
                duration_s: seconds,
                bird: true,
                post: i % 3 == 1,
                leave_frame: i % 3 == 2,
                ..Default::default()
            }
        })
        .collect()
}

/// `groundcam bench vision`.
pub fn run(settings: &Settings, args: &BenchVisionArgs) -> anyhow::Result<()> {
    quiet_opencv_logging();
    opencv::core::set_num_threads(1).map_err(cv)?;
    let scratch =
        std::env::temp_dir().join(format!("groundcam-bench-vision-{}", std::process::id()));
    let dir: PathBuf = args.keep.clone().unwrap_or_else(|| scratch.clone());
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, "create", e))?;
    let result = run_in(settings, args, &dir);
    if args.keep.is_none() {
        let _ = std::fs::remove_dir_all(&scratch);
    }
    result
}

fn run_in(
    settings: &Settings,
    args: &BenchVisionArgs,
    dir: &std::path::Path,
) -> anyhow::Result<()> {
    let mut flights = Vec::new();
    for spec in bench_flights(args.flights, args.seconds, args.seed) {
        let r = bench_flight(settings, &spec, dir)?;
        if !args.json {
            print_flight(&r);
        }
        flights.push(r);
    }
    let pooled = VisionScore::pool(&flights.iter().map(|f| f.score.clone()).collect::<Vec<_>>());
    let frames: f64 = flights.iter().map(|f| f.frames as f64).sum();
    let rate = |get: fn(&FlightReport) -> f64| {
        frames
            / flights
                .iter()
                .map(|f| f.frames as f64 / get(f))
                .sum::<f64>()
    };
    let (bgr, gray, det, pipe) = (
        rate(|f| f.decode_bgr_fps),
        rate(|f| f.decode_gray_fps),
        rate(|f| f.detect_fps),
        rate(|f| f.pipeline_fps),
    );
    let report = Report {
        flights,
        pooled,
        decode_bgr_fps: bgr,
        decode_gray_fps: gray,
        detect_fps: det,
        detect_vs_decode: det / bgr,
        detect_vs_gray_decode: det / gray,
        pipeline_fps: pipe,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_summary(&report);
    }
    Ok(())
}

fn bench_flight(
    settings: &Settings,
    spec: &TestFlightSpec,
    dir: &std::path::Path,
) -> Result<FlightReport> {
    let flight = TestFlight::generate(spec);
    let video = dir.join(format!("flight-{}.avi", spec.seed));
    let t0 = Instant::now();
    let truths = crate::sim::video::write_mjpg(&flight, &video, None)?;
    let render_fps = truths.len() as f64 / t0.elapsed().as_secs_f64();
    let mut renderer = flight.renderer();
    let mut buf = vec![0u8; spec.width as usize * spec.height as usize];
    let n_render = flight.plan.frames().min(100);
    let t0 = Instant::now();
    for k in 0..n_render {
        flight.render_frame(&mut renderer, k, &mut buf);
    }
    let render_only_fps = n_render as f64 / t0.elapsed().as_secs_f64();
    crate::sim::video::write_truth_csv(
        &dir.join(format!("flight-{}-truth.csv", spec.seed)),
        spec.fps,
        &truths,
    )?;

    // OpenCV alone: the default decode (FFmpeg, BGR frames).
    let mut cap = VideoCapture::from_file(video.to_string_lossy().as_ref(), videoio::CAP_FFMPEG)
        .map_err(cv)?;
    let mut m = Mat::default();
    let t0 = Instant::now();
    let mut n = 0u64;
    while cap.read(&mut m).map_err(cv)? {
        n += 1;
    }
    let decode_bgr_fps = n as f64 / t0.elapsed().as_secs_f64();

    // The grey fast path alone.
    let t0 = Instant::now();
    let mut src = FileSource::open(&video, FileOptions::default())?;
    let mut frames = Vec::with_capacity(n as usize);
    while let Some(f) = src.next_frame()? {
        frames.push(f);
    }
    let decode_gray_fps = frames.len() as f64 / t0.elapsed().as_secs_f64();

    // Detection + tracking on decoded frames.
    let mut pipeline = VisionPipeline::new(&settings.vision, &settings.tracking);
    let mut dets = Vec::new();
    let t0 = Instant::now();
    for f in &frames {
        if let Some(o) = pipeline.process(f)? {
            dets.push(Detection {
                frame: o.frame,
                u: o.u,
                v: o.v,
                area: o.area,
            });
        }
    }
    let pipeline_fps = frames.len() as f64 / t0.elapsed().as_secs_f64();
    drop(frames);

    // `detect` end to end: file → CSV.
    let csv = dir.join(format!("flight-{}-features.csv", spec.seed));
    let mut out = FeatureWriter::create(&csv, true, false)?;
    let mut src = FileSource::open(&video, FileOptions::default())?;
    let mut pipeline = VisionPipeline::new(&settings.vision, &settings.tracking);
    let summary = run_detect(&mut src, &mut pipeline, &mut out, None, None)?;
    if summary.with_track != dets.len() as u64 {
        return Err(Error::Runtime(format!(
            "detect wrote {} rows but the in-memory run had {} observations",
            summary.with_track,
            dets.len()
        )));
    }
    let detect_fps = summary.fps();

    let score = VisionScore::score(&truths, &dets, spec.fps, STARTUP_S);
    let widths: Vec<i32> = truths
        .iter()
        .filter_map(|t| t.drone.as_ref())
        .filter(|d| d.visible())
        .map(|d| d.bbox.2)
        .collect();
    let dists: Vec<f64> = truths
        .iter()
        .filter_map(|t| t.drone.as_ref())
        .map(|d| d.distance_m)
        .collect();
    Ok(FlightReport {
        seed: spec.seed,
        focal_px: spec.focal_px,
        frames: n,
        span_px: (
            widths.iter().copied().min().unwrap_or(0),
            widths.iter().copied().max().unwrap_or(0),
        ),
        distance_m: (
            dists.iter().copied().fold(f64::INFINITY, f64::min),
            dists.iter().copied().fold(0.0, f64::max),
        ),
        bird: spec.bird,
        post: spec.post,
        leave_frame: spec.leave_frame,
        render_fps,
        render_only_fps,
        decode_bgr_fps,
        decode_gray_fps,
        detect_fps,
        detect_vs_decode: detect_fps / decode_bgr_fps,
        detect_vs_gray_decode: detect_fps / decode_gray_fps,
        pipeline_fps,
        score,
    })
}

fn print_flight(r: &FlightReport) {
    let s = &r.score;
    println!(
        "flight seed {} f={:.0}px: {} frames, drone {}-{} px wide at {:.0}-{:.0} m{}{}{}",
        r.seed,
        r.focal_px,
        r.frames,
        r.span_px.0,
        r.span_px.1,
        r.distance_m.0,
        r.distance_m.1,
        if r.bird { ", bird" } else { "" },
        if r.post { ", post" } else { "" },
        if r.leave_frame { ", leaves frame" } else { "" },
    );
    println!(
        "  coverage {:.2} % ({}/{}), off drone {} (on bird {}), centroid median {:.3} px p95 {:.3} px max {:.2} px, area median {:.1} % p95 {:.1} % bias {:+.1} %",
        100.0 * s.coverage,
        s.covered_frames,
        s.visible_frames,
        s.off_drone,
        s.on_bird,
        s.centroid_median_px,
        s.centroid_p95_px,
        s.centroid_max_px,
        100.0 * s.area_median,
        100.0 * s.area_p95,
        100.0 * s.area_bias
    );
    println!(
        "  render {:.0} fps, render+MJPG encode {:.0} fps | decode (OpenCV, BGR) {:.1} fps | grey decode {:.1} fps | detect {:.1} fps = {:.2}x decode, {:.2}x grey decode | detection+tracking {:.0} fps",
        r.render_only_fps, r.render_fps, r.decode_bgr_fps, r.decode_gray_fps, r.detect_fps, r.detect_vs_decode, r.detect_vs_gray_decode, r.pipeline_fps
    );
}

fn print_summary(r: &Report) {
    let s = &r.pooled;
    println!();
    println!(
        "pooled over {} flights (start-up {STARTUP_S} s excluded):",
        r.flights.len()
    );
    println!(
        "  coverage          {:.2} % of {} drone-visible frames (target >= 97 %)",
        100.0 * s.coverage,
        s.visible_frames
    );
    println!(
        "  followed the bird {} frames (target 0); other off-drone rows {}",
        s.on_bird,
        s.off_drone - s.on_bird
    );
    println!(
        "  centroid error    median {:.3} px (target <= 0.3), p95 {:.3} px (target <= 1.0)",
        s.centroid_median_px, s.centroid_p95_px
    );
    println!(
        "  area error        median {:.1} % (target <= 10 %), p95 {:.1} %",
        100.0 * s.area_median,
        100.0 * s.area_p95
    );
    println!(
        "  detection+tracking on decoded frames {:.0} frames/s (target >= 200)",
        r.pipeline_fps
    );
    println!(
        "  detect on MJPG    {:.1} frames/s vs OpenCV decode-only {:.1} frames/s: ratio {:.2} (target >= 0.80)",
        r.detect_fps, r.decode_bgr_fps, r.detect_vs_decode
    );
    println!(
        "                    vs grey fast-path decode-only {:.1} frames/s: ratio {:.2}",
        r.decode_gray_fps, r.detect_vs_gray_decode
    );
}
