//! Command-line definitions (clap). Only parsing lives here; `app` runs the commands.

use std::path::PathBuf;

use clap::{ArgGroup, Args, Parser, Subcommand};

use crate::regress::settings::SplitKind;
use crate::regress::RegressorKind;
use crate::synth::{DroneShape, Noise};

/// groundcam: a ground camera as a positioning source for a drone's autopilot.
#[derive(Debug, Parser)]
#[command(name = "groundcam", version, about, propagate_version = true)]
pub struct Cli {
    #[command(flatten)]
    pub global: GlobalArgs,
    #[command(subcommand)]
    pub command: Command,
}

/// Options every subcommand takes.
#[derive(Debug, Args)]
pub struct GlobalArgs {
    /// Settings file (TOML); keys not set keep the defaults of config/default.toml.
    #[arg(long, global = true, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// More log output (-v info, -vv debug, -vvv trace).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Synthesise a labelled features dataset with the paper's protocol.
    Synth(SynthArgs),
    /// Fit a model on labelled features and print its validation metrics.
    Train(TrainArgs),
    /// Score a model on labelled features, or compare every regressor (--compare).
    Eval(EvalArgs),
    /// Find and track the drone in a video or live camera; write one features-CSV row per
    /// frame with a confirmed primary track.
    Detect(DetectArgs),
    /// Field data collection: camera features + every MAVLink message into a session folder.
    Collect(CollectArgs),
    /// The bridge: camera → position → VISION_POSITION_ESTIMATE when GNSS degrades.
    Run(RunArgs),
    /// SITL against recorded telemetry: the bridge, fed by a video, talks over UDP loopback
    /// to a simulated autopilot replaying a tlog with injected GNSS outages; scored against
    /// the log's own GNSS positions.
    Replay(ReplayArgs),
    /// The embedded default: a simulated collection flight, training on it, and a landing
    /// with GNSS lost flown with the bridge; metrics JSON, tlogs and plots.
    Sim(SimArgs),
    /// The operator's mission against an external simulated vehicle (ArduPilot SITL): take
    /// off with GPS, collect, train, cut the simulated GPS and land on the camera's estimates,
    /// the camera rendered live from the vehicle's SIM_STATE truth.
    FlySitl(FlySitlArgs),
    /// Benchmarks that print the figures the issues ask for (release build).
    Bench(BenchArgs),
}

#[derive(Debug, Args)]
pub struct SimArgs {
    /// Scenario: a TOML file or an embedded name (default, short, northwest, short-birds,
    /// short-foliage-restart: the files of sitl/scenarios/).
    #[arg(long, value_name = "FILE|NAME")]
    pub scenario: Option<String>,
    /// Output folder (default: sim-out/NAME).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print one JSON object (DESIGN.md §4) instead of the report.
    #[arg(long)]
    pub json: bool,
    /// Fly the landing on simulated time (the same stages, no socket, as fast as the frames
    /// render, exactly reproducible) instead of in real time over UDP loopback.
    #[arg(long)]
    pub fast: bool,
}

#[derive(Debug, Args)]
pub struct FlySitlArgs {
    /// The vehicle's link the mission commands on (ArduPilot SITL SERIAL0).
    #[arg(long, value_name = "URL", default_value = "tcpout:127.0.0.1:5760")]
    pub autopilot: String,
    /// The vehicle's link the bridge sends on (ArduPilot SITL SERIAL1).
    #[arg(long, value_name = "URL", default_value = "tcpout:127.0.0.1:5762")]
    pub bridge_link: String,
    /// Scenario whose site, camera, scene and flight are flown (file or embedded name).
    #[arg(long, value_name = "FILE|NAME")]
    pub scenario: Option<String>,
    /// Output folder (default: fly-sitl-out/NAME).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Use this model instead of collecting and training (the collection legs are skipped).
    #[arg(long, value_name = "M.json")]
    pub model: Option<PathBuf>,
    /// The control run: no collection, no bridge; the GPS is cut all the same.
    #[arg(long)]
    pub no_bridge: bool,
    /// Give up (and ask for LAND) after this many seconds.
    #[arg(long, default_value_t = 900.0, value_name = "S")]
    pub timeout_s: f64,
    /// Print the mission's JSON object instead of the report.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
#[command(group(ArgGroup::new("timing").args(["video_start", "time_offset"])))]
pub struct ReplayArgs {
    /// The recorded flight (telemetry log).
    #[arg(long, value_name = "T")]
    pub tlog: PathBuf,
    /// The video of the same flight.
    #[arg(long, value_name = "V")]
    pub video: PathBuf,
    /// UNIX time of the video's first frame, seconds.
    #[arg(long, value_name = "UNIX_S", value_parser = parse_unix_seconds)]
    pub video_start: Option<f64>,
    /// The video's first frame is this many seconds after the log's first record (default 0;
    /// the same meaning as in `train`).
    #[arg(long, value_name = "S", allow_hyphen_values = true, value_parser = parse_seconds)]
    pub time_offset: Option<f64>,
    /// The model to run (train on a good-GNSS part of the same site).
    #[arg(long, value_name = "M.json")]
    pub model: PathBuf,
    /// GNSS outage windows, seconds from the log's first record (A:B; repeatable).
    #[arg(long = "gnss-outage", value_name = "A:B")]
    pub gnss_outage: Vec<String>,
    /// Playback speed (1 = as recorded), in (0, 20].
    #[arg(long, default_value_t = 1.0, value_parser = parse_speed)]
    pub speed: f64,
    /// Record everything that crossed the socket to this tlog.
    #[arg(long, value_name = "OUT.tlog")]
    pub record: Option<PathBuf>,
    /// Replay only the autopilot of this system id (default: the first autopilot heard).
    #[arg(long, value_name = "ID")]
    pub system: Option<u8>,
    /// Print one JSON object (DESIGN.md §4) instead of the report.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
#[command(group(ArgGroup::new("input").required(true).args(["video", "camera"])))]
pub struct DetectArgs {
    /// Video file (MJPG .avi, MP4/H.264, ... as OpenCV/FFmpeg read them).
    #[arg(long, value_name = "FILE")]
    pub video: Option<PathBuf>,
    /// Live source: camera index (0), device (/dev/video0) or stream URL (rtsp://, http://).
    #[arg(long, value_name = "SRC")]
    pub camera: Option<String>,
    /// Output features CSV (t,frame,u,v,area,w,h,track).
    #[arg(long, value_name = "F.csv")]
    pub out: PathBuf,
    /// Play a file at its own frame rate, as a live camera would deliver it.
    #[arg(long, requires = "video")]
    pub paced: bool,
    /// Stop after this many frames.
    #[arg(long, value_name = "N")]
    pub max_frames: Option<u64>,
}

#[derive(Debug, Args)]
pub struct SynthArgs {
    /// Number of samples (1 to 2 000 000; the rows are held in memory, about 160 bytes each).
    #[arg(long, default_value_t = 100_000, value_parser = parse_sample_count)]
    pub n: usize,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output features CSV (labelled).
    #[arg(long, value_name = "F.csv")]
    pub out: PathBuf,
    /// Measurement noise.
    #[arg(long, value_enum, default_value_t = Noise::None)]
    pub noise: Noise,
    /// Drone shape (sphere: the paper's; flat and quad: area depends on the viewing angle).
    #[arg(long, value_enum, default_value_t = DroneShape::Sphere)]
    pub shape: DroneShape,
    /// Camera position in the site frame, metres north,east,down (default: the paper's,
    /// 30 m off the box's south and west edges on the ground: -30,-30,0).
    #[arg(long, value_name = "N,E,D", allow_hyphen_values = true, value_parser = parse_triple)]
    pub camera_at: Option<[f64; 3]>,
    /// Also write the blob's bounding box (w, h columns), which the paper does not use.
    #[arg(long)]
    pub bbox: bool,
}

#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["features", "session", "video"])))]
#[command(group(ArgGroup::new("timing").args(["video_start", "time_offset"])))]
pub struct TrainArgs {
    /// Labelled features CSV.
    #[arg(long, value_name = "F.csv")]
    pub features: Option<PathBuf>,
    /// A session folder from `groundcam collect` (frames + telemetry on one clock).
    #[arg(long, value_name = "DIR", conflicts_with = "origin")]
    pub session: Option<PathBuf>,
    /// A video recorded separately from the telemetry (with --tlog).
    #[arg(long, value_name = "V", requires = "tlog", conflicts_with = "origin")]
    pub video: Option<PathBuf>,
    /// The flight's telemetry log (with --video).
    #[arg(long, value_name = "T", requires = "video")]
    pub tlog: Option<PathBuf>,
    /// UNIX time (s) at which the video's first frame was captured.
    #[arg(long, value_name = "UNIX_S", requires = "video", value_parser = parse_unix_seconds)]
    pub video_start: Option<f64>,
    /// The video's first frame was captured this many seconds after the log's first record
    /// of the labelled vehicle (the same meaning as in `replay`).
    #[arg(long, value_name = "S", requires = "video", allow_hyphen_values = true, value_parser = parse_seconds)]
    pub time_offset: Option<f64>,
    /// Estimate the video-to-log offset from the data (`auto`): the offset at which the image
    /// track and the telemetry trajectory agree on one camera. Searches ±`--align-window`
    /// around the given start/offset, or the whole log without one.
    #[arg(long, value_name = "auto", value_parser = ["auto"], requires = "video")]
    pub align: Option<String>,
    /// Half-width of the --align search around a given start/offset, seconds (0, 86400].
    #[arg(long, value_name = "S", default_value_t = 30.0, requires = "align", value_parser = parse_positive_seconds)]
    pub align_window: f64,
    /// Vehicle system id whose telemetry labels the frames (default: the only vehicle).
    #[arg(long, value_name = "ID")]
    pub system: Option<u8>,
    /// Geodetic origin of the labels' site NED frame: LAT,LON,ALT (WGS84 degrees, degrees,
    /// metres in the labels' altitude datum, e.g. AMSL as MAVLink reports it), stored in the
    /// model.
    #[arg(long, value_name = "LAT,LON,ALT", allow_hyphen_values = true, value_parser = parse_origin)]
    pub origin: Option<[f64; 3]>,
    /// Output model file (JSON).
    #[arg(long, value_name = "M.json")]
    pub out: PathBuf,
    /// Regressor to fit.
    #[arg(long, value_enum, default_value_t = RegressorKind::Best)]
    pub regressor: RegressorKind,
    /// Validation split (default: config `training.split`).
    #[arg(long, value_enum)]
    pub split: Option<SplitKind>,
    /// Image size WIDTHxHEIGHT in pixels (default: config `camera.width/height`).
    #[arg(long, value_name = "WxH", value_parser = parse_image_size)]
    pub image: Option<(u32, u32)>,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Model file to score (not with --compare).
    #[arg(
        long,
        value_name = "M.json",
        required_unless_present = "compare",
        conflicts_with = "compare"
    )]
    pub model: Option<PathBuf>,
    /// Labelled features CSV.
    #[arg(long, value_name = "F.csv")]
    pub features: PathBuf,
    /// Train every regressor on the same split and print the paper's table.
    #[arg(long)]
    pub compare: bool,
    /// Validation split for --compare (default: config `training.split`).
    #[arg(long, value_enum, requires = "compare")]
    pub split: Option<SplitKind>,
    /// Print Metrics JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Write PNG plots (top view, error along time, error histograms) into this folder.
    #[arg(long, value_name = "DIR", conflicts_with = "compare")]
    pub plots: Option<PathBuf>,
}

#[derive(Debug, Args)]
#[command(group(ArgGroup::new("collect_source").args(["video", "camera"])))]
pub struct CollectArgs {
    /// MAVLink URL of the autopilot (or of a telemetry radio / MAVProxy output).
    #[arg(long, value_name = "URL")]
    pub mavlink: String,
    /// Camera: index (0), device (/dev/video0) or stream URL (default: config `bridge.camera`).
    #[arg(long, value_name = "SRC")]
    pub camera: Option<String>,
    /// A video file played at its frame rate as if it were the camera.
    #[arg(long, value_name = "FILE")]
    pub video: Option<PathBuf>,
    /// Session folder to create.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Also record the video (video.avi, MJPG).
    #[arg(long)]
    pub save_video: bool,
    /// Stop after this many frames.
    #[arg(long, value_name = "N")]
    pub max_frames: Option<u64>,
}

#[derive(Debug, Args)]
#[command(group(ArgGroup::new("camera_source").args(["video", "camera"])))]
pub struct RunArgs {
    /// MAVLink URL of the autopilot: serial:/dev/ttyX:BAUD, udpin:HOST:PORT, udpout:HOST:PORT,
    /// tcpin:HOST:PORT, tcpout:HOST:PORT (default: config `link.url`).
    #[arg(long, value_name = "URL")]
    pub mavlink: Option<String>,
    /// Camera: index (0), device (/dev/video0) or stream URL (default: config `bridge.camera`).
    #[arg(long, value_name = "SRC")]
    pub camera: Option<String>,
    /// A video file played at its frame rate as if it were the camera.
    #[arg(long, value_name = "FILE")]
    pub video: Option<PathBuf>,
    /// Model file (default: config `bridge.model`).
    #[arg(long, value_name = "M.json")]
    pub model: Option<PathBuf>,
    /// Playback speed of --video, in (0, 20].
    #[arg(long, default_value_t = 1.0, requires = "video", value_parser = parse_speed)]
    pub speed: f64,
    /// Stop after this many frames.
    #[arg(long, value_name = "N")]
    pub max_frames: Option<u64>,
}

#[derive(Debug, Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub which: BenchKind,
}

#[derive(Debug, Subcommand)]
pub enum BenchKind {
    /// The regression core's targets: paper reproduction, `best` vs `lsboost` per noise level,
    /// data efficiency, σ calibration, training and prediction time.
    Regress(BenchRegressArgs),
    /// The vision front end's targets on rendered 1440x1080 MJPG flights: coverage, centroid
    /// and area errors against the true mask, detection + tracking rate, `detect` rate against
    /// OpenCV's decode-only rate of the same file.
    Vision(BenchVisionArgs),
    /// The bridge's capture → VISION_POSITION_ESTIMATE written latency on one core, on a
    /// simulated landing at 1440x1080, 25 fps.
    Bridge(BenchBridgeArgs),
    /// The integrity targets on randomized scenes (pads 20-120 m away, birds, insects,
    /// foliage, exposure steps), each flown with the bridge running, restarted after GNSS
    /// loss, and started over a hovering drone; a tuning half and a held-out half of seeds.
    Integrity(BenchIntegrityArgs),
    /// `--align auto` on `collect` sessions (frames and telemetry on one clock, so the true
    /// offset is known), searched around guesses 0-30 s off: the truth or a refusal.
    Align(BenchAlignArgs),
    /// The generalization targets on randomized sites (pads 20-120 m, image size and
    /// airframe drawn per site): collection, training and a landing with GNSS lost on each,
    /// its collection aligned from guesses 0-29 s off; a tuning and a held-out half of seeds,
    /// a per-site table, the targets per range band, and a PNG of error against range.
    Sites(BenchSitesArgs),
}

#[derive(Debug, Args)]
pub struct BenchSitesArgs {
    /// Number of sites (split evenly between the halves with --half both).
    #[arg(long, default_value_t = 20)]
    pub sites: usize,
    /// Four sites (two per half): the development set.
    #[arg(long)]
    pub quick: bool,
    /// Which half of the seeds.
    #[arg(long, value_enum, default_value = "both")]
    pub half: SceneHalf,
    /// Run only every N-th site starting at the K-th (K/N, 1-based), to split a long run.
    #[arg(long, value_name = "K/N", default_value = "1/1", value_parser = crate::app::bench_sites::parse_shard)]
    pub shard: (usize, usize),
    /// Sites flown at once (one core each).
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
    /// Every site's outputs and the PNG go here.
    #[arg(long, value_name = "DIR", default_value = "sim-out/bench-sites")]
    pub out: PathBuf,
    /// Also print the rows as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchAlignArgs {
    /// Session folders written by `collect` (or by `sim`/`bench` under `collect/`).
    #[arg(long = "session", value_name = "DIR", required = true)]
    pub sessions: Vec<PathBuf>,
    /// Also print each session's trials as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Which seeds of the scene generator a bench flies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SceneHalf {
    /// Seeds that may be looked at while tuning.
    Tuning,
    /// Seeds that are only reported (a user's site nobody tuned on).
    HeldOut,
    Both,
}

#[derive(Debug, Args)]
pub struct BenchIntegrityArgs {
    /// Number of scenes (split evenly between the halves with --half both).
    #[arg(long, default_value_t = 20)]
    pub scenes: usize,
    /// Six scenes (three per half): the development set.
    #[arg(long)]
    pub quick: bool,
    /// Which half of the seeds.
    #[arg(long, value_enum, default_value = "both")]
    pub half: SceneHalf,
    /// Scenes flown at once (one core each).
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
    /// Every run's outputs (metrics, frames.csv, estimates.csv, plots) go here.
    #[arg(long, value_name = "DIR", default_value = "sim-out/bench-integrity")]
    pub out: PathBuf,
    /// Also print the rows as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchBridgeArgs {
    /// Scenario (embedded name or file).
    #[arg(long, default_value = "short")]
    pub scenario: String,
    /// Do not pin the process to one core.
    #[arg(long)]
    pub all_cores: bool,
}

#[derive(Debug, Args)]
pub struct BenchVisionArgs {
    /// Number of rendered flights (focal lengths spread so the drone spans 20-140 px).
    #[arg(long, default_value_t = 5)]
    pub flights: usize,
    /// Length of each flight, seconds (25 frames/s).
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Seed of the first flight.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Keep the rendered videos and truth CSVs in this folder.
    #[arg(long, value_name = "DIR")]
    pub keep: Option<PathBuf>,
    /// Print one JSON object instead of tables.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchRegressArgs {
    /// Training samples (the paper: 100 000).
    #[arg(long, default_value_t = 100_000)]
    pub train: usize,
    /// Test samples (the paper: 100 000).
    #[arg(long, default_value_t = 100_000)]
    pub test: usize,
    /// Seed of the synthetic data.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Print one JSON object instead of tables.
    #[arg(long)]
    pub json: bool,
}

/// Most rows `synth` writes: 2 000 000 rows are about 320 MB in memory (the paper's protocol
/// uses 100 000 per half).
pub const MAX_SYNTH_ROWS: usize = 2_000_000;

/// Parse a `synth --n` row count: 1 ..= [`MAX_SYNTH_ROWS`].
pub fn parse_sample_count(s: &str) -> Result<usize, String> {
    let n: usize = s
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a whole number"))?;
    if !(1..=MAX_SYNTH_ROWS).contains(&n) {
        return Err(format!(
            "{n} rows: give 1 to {MAX_SYNTH_ROWS} (the rows are held in memory)"
        ));
    }
    Ok(n)
}

/// Parse a playback speed: a finite factor in (0, 20].
pub fn parse_speed(s: &str) -> Result<f64, String> {
    let x: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a number"))?;
    if !(x.is_finite() && x > 0.0 && x <= 20.0) {
        return Err(format!("{s}: the speed must be a number in (0, 20]"));
    }
    Ok(x)
}

/// Parse a positive, finite number of seconds of at most one day.
pub fn parse_positive_seconds(s: &str) -> Result<f64, String> {
    let x: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a number"))?;
    if !(x.is_finite() && x > 0.0 && x <= 86_400.0) {
        return Err(format!("{s}: give a number of seconds in (0, 86400]"));
    }
    Ok(x)
}

/// Parse a finite number of seconds (negative allowed), e.g. a time offset.
pub fn parse_seconds(s: &str) -> Result<f64, String> {
    let x: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a number"))?;
    if !x.is_finite() {
        return Err(format!("{s}: not a finite number of seconds"));
    }
    Ok(x)
}

/// Parse a UNIX time in seconds: finite, within 1970 ..= 2286 (0 ..= 1e10 s).
pub fn parse_unix_seconds(s: &str) -> Result<f64, String> {
    let x = parse_seconds(s)?;
    if !(0.0..=1e10).contains(&x) {
        return Err(format!("{s}: a UNIX time in seconds lies in 0..=1e10"));
    }
    Ok(x)
}

/// Parse "A,B,C" into three finite numbers.
pub fn parse_triple(s: &str) -> Result<[f64; 3], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!(
            "expected three comma-separated numbers, found {s:?}"
        ));
    }
    let mut out = [0.0; 3];
    for (slot, p) in out.iter_mut().zip(&parts) {
        *slot = p
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("{p:?} is not a number"))?;
    }
    Ok(out)
}

/// Parse "LAT,LON,ALT" (degrees, degrees, metres) with range checks.
pub fn parse_origin(s: &str) -> Result<[f64; 3], String> {
    let [lat, lon, alt] = parse_triple(s)?;
    if !(-90.0..=90.0).contains(&lat) {
        return Err(format!("latitude {lat} is outside [-90, 90] degrees"));
    }
    if !(-180.0..=180.0).contains(&lon) {
        return Err(format!("longitude {lon} is outside [-180, 180] degrees"));
    }
    if !(-1000.0..=20000.0).contains(&alt) {
        return Err(format!("altitude {alt} m is outside [-1000, 20000] m"));
    }
    Ok([lat, lon, alt])
}

/// Parse "WIDTHxHEIGHT" in pixels.
pub fn parse_image_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected WIDTHxHEIGHT, found {s:?}"))?;
    let w: u32 = w
        .trim()
        .parse()
        .map_err(|_| format!("width {w:?} is not a whole number"))?;
    let h: u32 = h
        .trim()
        .parse()
        .map_err(|_| format!("height {h:?} is not a whole number"))?;
    if !(16..=16384).contains(&w) || !(16..=16384).contains(&h) {
        return Err(format!("image size {w}x{h} is outside 16..16384 pixels"));
    }
    Ok((w, h))
}

#[cfg(test)]
#[path = "cli_tests.rs"]
mod tests;
