//! Scenario files (`sitl/scenarios/*.toml`): the site, the camera, the drone, the flight, the
//! GNSS outages, the simulated autopilot and the seed of one simulated test flight.
//!
//! Frames and units: positions are site NED metres (north, east, down) about the `[site]`
//! origin, whose altitude is AMSL; the ground is flat at `d = 0`; heights are metres above it
//! (positive up, `d = -height`); times are seconds from the flight start; angles in degrees
//! in the file, radians in code.
//!
//! Parsing is strict (`deny_unknown_fields` everywhere except the renderer's opaque tables
//! `[drone]`, `[noise]`, `[sensor]`, `[renderer]`), and every error is one line naming the file
//! and the dotted key. [`Scenario::from_toml_str`] also checks the values and plans the flight
//! once, so a scenario that loads always yields a trajectory, outage windows and a camera.

use std::path::Path;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::gnss::{GnssOutage, OutageProfile, ReceiverQuality};
use super::trajectory::{Phase, Trajectory};
use crate::camera::PinholeCamera;
use crate::config::{AutoOr, Check};
use crate::error::{Error, Result};
use crate::geo::Geodetic;

/// The scenarios compiled into the binary: (name, TOML text). `default` is what
/// `groundcam sim` runs without `--scenario`; `short` is the CI flight.
pub const EMBEDDED: &[(&str, &str)] = &[
    ("default", include_str!("../../sitl/scenarios/default.toml")),
    ("short", include_str!("../../sitl/scenarios/short.toml")),
];

/// One simulated test flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name (used in reports and output folders).
    pub name: String,
    /// What the flight is for.
    #[serde(default)]
    pub description: String,
    /// Seed of every random draw (sensor noise, EKF noise, renderer noise).
    pub seed: u64,
    /// UNIX time of the flight start, seconds (SYSTEM_TIME, offline tlog timestamps).
    #[serde(default = "default_start_unix_s")]
    pub start_unix_s: f64,
    pub site: SiteSection,
    pub camera: CameraSection,
    /// Drone shape for the renderer (opaque here).
    #[serde(default)]
    pub drone: toml::Table,
    /// Image noise for the renderer (opaque here).
    #[serde(default)]
    pub noise: toml::Table,
    /// Sensor model for the renderer (opaque here).
    #[serde(default)]
    pub sensor: toml::Table,
    /// Background and other renderer options (opaque here).
    #[serde(default)]
    pub renderer: toml::Table,
    pub flight: FlightSection,
    /// The GNSS receiver's quality outside outages.
    #[serde(default)]
    pub gnss: ReceiverQuality,
    /// GNSS outage windows (`[[gnss_outage]]`).
    #[serde(default, rename = "gnss_outage")]
    pub gnss_outages: Vec<OutageSection>,
    #[serde(default)]
    pub autopilot: AutopilotSection,
}

fn default_start_unix_s() -> f64 {
    // 2025-06-15 12:00:00 UTC: any fixed instant keeps offline runs reproducible.
    1_749_988_800.0
}

/// `[site]`: the geodetic origin of site NED.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiteSection {
    /// Latitude, degrees (WGS84).
    pub lat_deg: f64,
    /// Longitude, degrees (WGS84).
    pub lon_deg: f64,
    /// Altitude of the origin (on the ground), metres AMSL.
    pub alt_m: f64,
    /// Geoid height above the WGS84 ellipsoid, metres (GPS_RAW_INT.alt_ellipsoid = AMSL + it).
    #[serde(default)]
    pub geoid_separation_m: f64,
}

/// `[camera]`: the static ground camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSection {
    /// Optical centre, site NED metres.
    pub position_ned_m: [f64; 3],
    /// Point the optical axis goes through, site NED metres; absent: aimed automatically at
    /// the framed points.
    #[serde(default)]
    pub aim_ned_m: Option<[f64; 3]>,
    /// Box to keep in frame (site NED metres); absent: the whole trajectory is framed.
    #[serde(default)]
    pub frame_box: Option<FrameBox>,
    /// Focal length, pixels; `"auto"` zooms so the framed points fill the image.
    #[serde(default = "auto")]
    pub focal_px: AutoOr<f64>,
    /// Share of the half-image kept free around the framed points (auto framing).
    #[serde(default = "default_margin")]
    pub margin: f64,
    /// Image width, pixels.
    #[serde(default = "default_width")]
    pub width: u32,
    /// Image height, pixels.
    #[serde(default = "default_height")]
    pub height: u32,
    /// Frame rate, frames per second.
    #[serde(default = "default_fps")]
    pub fps: f64,
}

fn auto() -> AutoOr<f64> {
    AutoOr::Auto
}
fn default_margin() -> f64 {
    0.08
}
fn default_width() -> u32 {
    1440
}
fn default_height() -> u32 {
    1080
}
fn default_fps() -> f64 {
    25.0
}

/// An axis-aligned box in site NED, metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameBox {
    pub min_ned_m: [f64; 3],
    pub max_ned_m: [f64; 3],
}

/// `[flight]`: where the drone starts, its limits, and the segments it flies in order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlightSection {
    /// Start position, site NED metres.
    pub start_ned_m: [f64; 3],
    /// The drone stands on the ground at the start (disarmed before, armed from t = 0).
    #[serde(default = "yes")]
    pub start_on_ground: bool,
    /// Initial heading, degrees from north.
    #[serde(default)]
    pub start_yaw_deg: f64,
    /// Horizontal speed limit, m/s.
    #[serde(default = "default_max_speed")]
    pub max_speed_mps: f64,
    /// Acceleration limit (any direction), m/s².
    #[serde(default = "default_max_accel")]
    pub max_accel_mps2: f64,
    /// Climb rate limit, m/s.
    #[serde(default = "default_max_climb")]
    pub max_climb_mps: f64,
    /// Descent rate limit, m/s.
    #[serde(default = "default_max_descent")]
    pub max_descent_mps: f64,
    /// Yaw rate limit, degrees/s.
    #[serde(default = "default_yaw_rate")]
    pub max_yaw_rate_dps: f64,
    /// Width of the smoothing kernel that rounds corners and turns the planned motion into a
    /// flyable one (the position controller's lag), seconds.
    #[serde(default = "default_smoothing")]
    pub smoothing_s: f64,
    /// Linear aerodynamic drag per unit air speed (tilt needed to fly at constant speed), 1/s.
    #[serde(default = "default_drag")]
    pub drag_per_s: f64,
    /// Steady wind, NED m/s (the drone leans into it).
    #[serde(default)]
    pub wind_ned_mps: [f64; 3],
    /// The segments, flown in order (`[[flight.segment]]`).
    #[serde(rename = "segment")]
    pub segments: Vec<Segment>,
}

fn yes() -> bool {
    true
}
fn default_max_speed() -> f64 {
    8.0
}
fn default_max_accel() -> f64 {
    4.0
}
fn default_max_climb() -> f64 {
    3.0
}
fn default_max_descent() -> f64 {
    2.0
}
fn default_yaw_rate() -> f64 {
    60.0
}
fn default_smoothing() -> f64 {
    1.6
}
fn default_drag() -> f64 {
    0.25
}

/// Horizontal axis along which survey lines run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    North,
    East,
}

/// One part of the flight. `name` labels it in reports and lets outages refer to it; `phase`
/// says what `sim` uses it for (default: survey → collect, landing → approach, else transit).
/// `yaw_deg` absent = heading along the track.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Segment {
    /// Fly straight to a point and stop.
    Goto {
        #[serde(default)]
        name: Option<String>,
        #[serde(default)]
        phase: Option<Phase>,
        /// Target, site NED metres.
        to_ned_m: [f64; 3],
        /// Cruise speed, m/s (default: the flight's limit).
        #[serde(default)]
        speed_mps: Option<f64>,
        #[serde(default)]
        yaw_deg: Option<f64>,
    },
    /// Hold position.
    Hover {
        #[serde(default)]
        name: Option<String>,
        #[serde(default)]
        phase: Option<Phase>,
        /// Seconds.
        duration_s: f64,
        /// Turn to this heading while holding (degrees from north).
        #[serde(default)]
        yaw_deg: Option<f64>,
    },
    /// Lawnmower over a rectangle, one full pattern per height.
    Survey {
        #[serde(default)]
        name: Option<String>,
        #[serde(default)]
        phase: Option<Phase>,
        /// North extent [min, max], site metres.
        north_m: [f64; 2],
        /// East extent [min, max], site metres.
        east_m: [f64; 2],
        /// Heights above the ground, metres, one pattern each, in order.
        heights_m: Vec<f64>,
        /// Distance between lines, metres.
        spacing_m: f64,
        /// Lines run along this axis.
        #[serde(default = "default_axis")]
        lines_along: Axis,
        /// Swap the line axis from one height to the next (crossing patterns).
        #[serde(default)]
        alternate_axis: bool,
        /// Cruise speed, m/s.
        speed_mps: f64,
        #[serde(default)]
        yaw_deg: Option<f64>,
    },
    /// Approach a pad, descend onto it and stay on the ground.
    Landing {
        #[serde(default)]
        name: Option<String>,
        #[serde(default)]
        phase: Option<Phase>,
        /// Where the approach starts (flown to first), site NED metres; absent: from here.
        #[serde(default)]
        from_ned_m: Option<[f64; 3]>,
        /// The pad's surface, site NED metres.
        pad_ned_m: [f64; 3],
        /// Height above the pad where the straight approach ends and the vertical descent
        /// begins, metres.
        #[serde(default = "default_final_height")]
        final_height_m: f64,
        /// Speed along the approach, m/s.
        speed_mps: f64,
        /// Descent rate limit on the approach, m/s.
        descent_mps: f64,
        /// Descent rate of the final vertical descent, m/s.
        #[serde(default = "default_final_descent")]
        final_descent_mps: f64,
        /// Height of the drone's centre above the pad once landed, metres.
        #[serde(default = "default_touchdown_height")]
        touchdown_height_m: f64,
        /// Time on the pad after touchdown before the flight ends (disarm), seconds.
        #[serde(default = "default_ground_s")]
        ground_s: f64,
        #[serde(default)]
        yaw_deg: Option<f64>,
    },
}

fn default_axis() -> Axis {
    Axis::East
}
fn default_final_height() -> f64 {
    2.5
}
fn default_final_descent() -> f64 {
    0.6
}
fn default_touchdown_height() -> f64 {
    0.2
}
fn default_ground_s() -> f64 {
    1.5
}

impl Segment {
    /// The segment's name, if it has one.
    pub fn name(&self) -> Option<&str> {
        match self {
            Segment::Goto { name, .. }
            | Segment::Hover { name, .. }
            | Segment::Survey { name, .. }
            | Segment::Landing { name, .. } => name.as_deref(),
        }
    }

    /// The segment type as written in the file.
    pub fn kind(&self) -> &'static str {
        match self {
            Segment::Goto { .. } => "goto",
            Segment::Hover { .. } => "hover",
            Segment::Survey { .. } => "survey",
            Segment::Landing { .. } => "landing",
        }
    }

    /// What `sim` uses the segment for.
    pub fn phase(&self) -> Phase {
        let (explicit, default) = match self {
            Segment::Goto { phase, .. } | Segment::Hover { phase, .. } => (phase, Phase::Transit),
            Segment::Survey { phase, .. } => (phase, Phase::Collect),
            Segment::Landing { phase, .. } => (phase, Phase::Approach),
        };
        explicit.unwrap_or(default)
    }
}

/// `[[gnss_outage]]`: a window of degraded GNSS and what the receiver reports in it.
///
/// The window is either absolute (`start_s`, `end_s`) or relative to a named segment
/// (`segment`, then `start_offset_s` after its start and `end_offset_s` after its end —
/// negative ends it earlier).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutageSection {
    #[serde(default)]
    pub start_s: Option<f64>,
    #[serde(default)]
    pub end_s: Option<f64>,
    #[serde(default)]
    pub segment: Option<String>,
    #[serde(default)]
    pub start_offset_s: f64,
    #[serde(default)]
    pub end_offset_s: f64,
    /// GPS_RAW_INT fix type in the window (0 no GPS, 1 no fix, 2 2D, 3 3D...).
    #[serde(default = "d_fix")]
    pub fix_type: u8,
    /// Satellites reported.
    #[serde(default = "d_sats")]
    pub satellites: u8,
    /// HDOP reported (GPS_RAW_INT.eph = HDOP × 100).
    #[serde(default = "d_hdop")]
    pub hdop: f64,
    /// VDOP reported (epv = VDOP × 100).
    #[serde(default = "d_vdop")]
    pub vdop: f64,
    /// Horizontal accuracy at the window start, metres, growing by `h_acc_growth_mps`.
    #[serde(default = "d_hacc")]
    pub h_acc_m: f64,
    #[serde(default = "d_hacc_growth")]
    pub h_acc_growth_mps: f64,
    /// Vertical accuracy at the window start, metres, growing by `v_acc_growth_mps`.
    #[serde(default = "d_vacc")]
    pub v_acc_m: f64,
    #[serde(default = "d_vacc_growth")]
    pub v_acc_growth_mps: f64,
    /// Speed accuracy, m/s.
    #[serde(default = "d_velacc")]
    pub vel_acc_mps: f64,
    /// EKF_STATUS_REPORT carries the GPS-glitching flag (32768) in the window.
    #[serde(default = "yes")]
    pub ekf_gps_glitch: bool,
    /// The receiver stops reporting altogether (no GPS_RAW_INT in the window).
    #[serde(default)]
    pub silent: bool,
    /// Drift of the autopilot's own estimate (GLOBAL_POSITION_INT) while it dead-reckons,
    /// m/s (horizontal, in a seeded random direction).
    #[serde(default = "d_drift")]
    pub ekf_drift_mps: f64,
}

fn d_fix() -> u8 {
    OutageProfile::default().fix_type
}
fn d_sats() -> u8 {
    OutageProfile::default().satellites
}
fn d_hdop() -> f64 {
    OutageProfile::default().hdop
}
fn d_vdop() -> f64 {
    OutageProfile::default().vdop
}
fn d_hacc() -> f64 {
    OutageProfile::default().h_acc_m
}
fn d_hacc_growth() -> f64 {
    OutageProfile::default().h_acc_growth_mps
}
fn d_vacc() -> f64 {
    OutageProfile::default().v_acc_m
}
fn d_vacc_growth() -> f64 {
    OutageProfile::default().v_acc_growth_mps
}
fn d_velacc() -> f64 {
    OutageProfile::default().vel_acc_mps
}
fn d_drift() -> f64 {
    OutageProfile::default().ekf_drift_mps
}

impl OutageSection {
    /// The receiver behaviour inside the window.
    pub fn profile(&self) -> OutageProfile {
        OutageProfile {
            fix_type: self.fix_type,
            satellites: self.satellites,
            hdop: self.hdop,
            vdop: self.vdop,
            h_acc_m: self.h_acc_m,
            h_acc_growth_mps: self.h_acc_growth_mps,
            v_acc_m: self.v_acc_m,
            v_acc_growth_mps: self.v_acc_growth_mps,
            vel_acc_mps: self.vel_acc_mps,
            ekf_gps_glitch: self.ekf_gps_glitch,
            silent: self.silent,
            ekf_drift_mps: self.ekf_drift_mps,
        }
    }
}

/// How the simulated autopilot gets its EKF origin.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OriginMode {
    /// From the first good GNSS fix after boot, at the vehicle's position then (ArduPilot).
    FirstFix,
    /// Only from SET_GPS_GLOBAL_ORIGIN (a vehicle that navigates without GNSS from boot).
    External,
}

/// `[autopilot]`: the simulated ArduPilot vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AutopilotSection {
    pub system_id: u8,
    pub component_id: u8,
    /// Time since boot at the flight start, seconds (time_boot_ms starts there).
    pub boot_s: f64,
    pub ekf_origin: OriginMode,
    /// Horizontal noise of the EKF's position (GLOBAL_POSITION_INT) with good GNSS, σ metres.
    pub position_noise_m: f64,
    /// Vertical noise of the EKF's position, σ metres.
    pub altitude_noise_m: f64,
    /// Correlation time of that noise (first-order Gauss–Markov), seconds.
    pub noise_time_constant_s: f64,
    /// Noise on ATTITUDE roll/pitch/yaw, σ radians.
    pub attitude_noise_rad: f64,
    /// Reboot at this time (seconds from the start); absent: no reboot.
    pub reboot_at_s: Option<f64>,
    /// Silence during the reboot, seconds.
    pub reboot_silence_s: f64,
    /// Telemetry keeps streaming this long after the flight ends, seconds.
    pub linger_s: f64,
    /// Stream rates at boot, Hz (0 = off until requested).
    pub rates_hz: StreamRates,
}

impl Default for AutopilotSection {
    fn default() -> Self {
        AutopilotSection {
            system_id: 1,
            component_id: 1,
            boot_s: 40.0,
            ekf_origin: OriginMode::FirstFix,
            position_noise_m: 0.02,
            altitude_noise_m: 0.03,
            noise_time_constant_s: 2.0,
            attitude_noise_rad: 0.002,
            reboot_at_s: None,
            reboot_silence_s: 2.0,
            linger_s: 1.0,
            rates_hz: StreamRates::default(),
        }
    }
}

/// Telemetry stream rates, Hz.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StreamRates {
    pub heartbeat: f64,
    pub gps_raw_int: f64,
    pub global_position_int: f64,
    pub attitude: f64,
    pub ekf_status_report: f64,
    pub system_time: f64,
    pub gps_global_origin: f64,
}

impl Default for StreamRates {
    fn default() -> Self {
        StreamRates {
            heartbeat: 1.0,
            gps_raw_int: 5.0,
            global_position_int: 10.0,
            attitude: 20.0,
            ekf_status_report: 2.0,
            system_time: 1.0,
            gps_global_origin: 0.0,
        }
    }
}

impl StreamRates {
    /// (message id, Hz) of every stream, in a fixed order.
    pub fn by_id(&self) -> [(u32, f64); 7] {
        [
            (0, self.heartbeat),
            (24, self.gps_raw_int),
            (33, self.global_position_int),
            (30, self.attitude),
            (193, self.ekf_status_report),
            (2, self.system_time),
            (49, self.gps_global_origin),
        ]
    }
}

impl Scenario {
    /// An embedded scenario by name (`default`, `short`).
    pub fn embedded(name: &str) -> Option<Scenario> {
        EMBEDDED.iter().find(|(n, _)| *n == name).map(|(n, text)| {
            Scenario::from_toml_str(text, &format!("<embedded sitl/scenarios/{n}.toml>"))
                .expect("embedded scenarios are valid (unit-tested)")
        })
    }

    /// Load a scenario file.
    pub fn load(path: &Path) -> Result<Scenario> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, "read", e))?;
        Scenario::from_toml_str(&text, &path.display().to_string())
    }

    /// Parse and check TOML text; `origin` names the file in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Scenario> {
        let de = toml::Deserializer::new(text);
        let s: Scenario = serde_path_to_error::deserialize(de).map_err(|e| {
            let key = e.path().to_string();
            let inner = e.into_inner();
            let line = inner
                .span()
                .map(|s| {
                    format!(
                        " (line {})",
                        text[..s.start.min(text.len())].matches('\n').count() + 1
                    )
                })
                .unwrap_or_default();
            Error::Config {
                path: origin.to_string(),
                key: if key == "." {
                    "<top level>".into()
                } else {
                    key
                },
                msg: format!("{}{line}", inner.message().trim()),
            }
        })?;
        s.validate(&Check::new(origin))?;
        Ok(s)
    }

    /// The site NED origin.
    pub fn site_origin(&self) -> Geodetic {
        Geodetic::new(self.site.lat_deg, self.site.lon_deg, self.site.alt_m)
    }

    /// Check a scenario built or changed in code as a file is checked when it is loaded.
    pub fn check(&self) -> Result<()> {
        self.validate(&Check::new(&format!("<scenario {}>", self.name)))
    }

    /// The planned flight (deterministic). Plans whatever values it is given; a scenario from
    /// a file, or one that passed [`Scenario::check`], has sane ones.
    pub fn trajectory(&self) -> Trajectory {
        Trajectory::plan(&self.flight)
    }

    /// The outage windows resolved to seconds from the start, in file order.
    pub fn outages(&self, traj: &Trajectory) -> Result<Vec<GnssOutage>> {
        self.resolve_outages(traj, &Check::new(&format!("<scenario {}>", self.name)))
    }

    /// The ground camera: aimed and zoomed as the `[camera]` section says, framing the
    /// trajectory (sampled every 0.25 s) or the frame box.
    pub fn camera_model(&self, traj: &Trajectory) -> PinholeCamera {
        let c = &self.camera;
        let centre = Vector3::from(c.position_ned_m);
        let points: Vec<Vector3<f64>> = match &c.frame_box {
            Some(b) => box_corners(b),
            None => {
                let n = (traj.duration_s() / 0.25).ceil() as usize + 1;
                (0..=n)
                    .map(|i| traj.sample(i as f64 * 0.25).position_ned_m)
                    .collect()
            }
        };
        let mut cam = match c.aim_ned_m {
            Some(aim) => {
                let cam =
                    PinholeCamera::look_at(centre, Vector3::from(aim), 1000.0, c.width, c.height);
                let f = fit_focal(&cam, &points, c.margin);
                let mut cam = cam;
                cam.k[(0, 0)] = f;
                cam.k[(1, 1)] = f;
                cam
            }
            None => PinholeCamera::framing(centre, &points, c.margin, c.width, c.height),
        };
        if let AutoOr::Value(f) = c.focal_px {
            cam.k[(0, 0)] = f;
            cam.k[(1, 1)] = f;
        }
        cam
    }

    fn validate(&self, c: &Check) -> Result<()> {
        if self.name.trim().is_empty() {
            return Err(c.fail("name", "must not be empty"));
        }
        c.range("start_unix_s", self.start_unix_s, 0.0, 4.0e9)?;
        self.site_origin()
            .validate()
            .map_err(|m| c.fail("site", m))?;
        c.range(
            "site.geoid_separation_m",
            self.site.geoid_separation_m,
            -150.0,
            150.0,
        )?;
        self.validate_camera(c)?;
        let traj = super::trajectory::validate_flight(&self.flight, c)?;
        self.gnss.validate(c, "gnss")?;
        self.resolve_outages(&traj, c)?;
        self.validate_autopilot(c)?;
        // The camera must see something: the trajectory's start or frame box in front of it.
        let cam = self.camera_model(&traj);
        if !cam.fx().is_finite() || cam.fx() <= 0.0 {
            return Err(c.fail(
                "camera",
                "cannot frame the flight from this position (is the camera inside it?)",
            ));
        }
        Ok(())
    }

    fn validate_camera(&self, c: &Check) -> Result<()> {
        let cam = &self.camera;
        finite3(c, "camera.position_ned_m", &cam.position_ned_m)?;
        if let Some(a) = &cam.aim_ned_m {
            finite3(c, "camera.aim_ned_m", a)?;
            if (Vector3::from(*a) - Vector3::from(cam.position_ned_m)).norm() < 0.1 {
                return Err(c.fail("camera.aim_ned_m", "is the camera position itself"));
            }
        }
        if let Some(b) = &cam.frame_box {
            finite3(c, "camera.frame_box.min_ned_m", &b.min_ned_m)?;
            finite3(c, "camera.frame_box.max_ned_m", &b.max_ned_m)?;
            if (0..3).any(|i| b.min_ned_m[i] > b.max_ned_m[i]) {
                return Err(c.fail("camera.frame_box", "min_ned_m exceeds max_ned_m"));
            }
        }
        if let AutoOr::Value(f) = cam.focal_px {
            c.range("camera.focal_px", f, 10.0, 100_000.0)?;
        }
        c.range("camera.margin", cam.margin, 0.0, 0.9)?;
        c.range("camera.width", cam.width as f64, 16.0, 16384.0)?;
        c.range("camera.height", cam.height as f64, 16.0, 16384.0)?;
        c.range("camera.fps", cam.fps, 0.5, 1000.0)
    }

    fn validate_autopilot(&self, c: &Check) -> Result<()> {
        let a = &self.autopilot;
        if a.system_id == 0 {
            return Err(c.fail("autopilot.system_id", "0 is the broadcast id; use 1..=255"));
        }
        if a.component_id == 0 {
            return Err(c.fail(
                "autopilot.component_id",
                "0 is the broadcast id; use 1..=255",
            ));
        }
        c.range("autopilot.boot_s", a.boot_s, 0.0, 3.0e6)?;
        c.range("autopilot.position_noise_m", a.position_noise_m, 0.0, 100.0)?;
        c.range("autopilot.altitude_noise_m", a.altitude_noise_m, 0.0, 100.0)?;
        c.range(
            "autopilot.noise_time_constant_s",
            a.noise_time_constant_s,
            0.01,
            3600.0,
        )?;
        c.range(
            "autopilot.attitude_noise_rad",
            a.attitude_noise_rad,
            0.0,
            0.5,
        )?;
        if let Some(t) = a.reboot_at_s {
            c.range("autopilot.reboot_at_s", t, 0.0, 1.0e6)?;
        }
        c.range("autopilot.reboot_silence_s", a.reboot_silence_s, 0.0, 600.0)?;
        c.range("autopilot.linger_s", a.linger_s, 0.0, 3600.0)?;
        let r = &a.rates_hz;
        for (key, v) in [
            ("heartbeat", r.heartbeat),
            ("gps_raw_int", r.gps_raw_int),
            ("global_position_int", r.global_position_int),
            ("attitude", r.attitude),
            ("ekf_status_report", r.ekf_status_report),
            ("system_time", r.system_time),
            ("gps_global_origin", r.gps_global_origin),
        ] {
            c.range(&format!("autopilot.rates_hz.{key}"), v, 0.0, 400.0)?;
        }
        Ok(())
    }

    fn resolve_outages(&self, traj: &Trajectory, c: &Check) -> Result<Vec<GnssOutage>> {
        let mut out = Vec::with_capacity(self.gnss_outages.len());
        for (i, o) in self.gnss_outages.iter().enumerate() {
            let key = |k: &str| format!("gnss_outage[{i}].{k}");
            let (start, end) =
                match (&o.segment, o.start_s, o.end_s) {
                    (Some(name), None, None) => {
                        let span = traj.span_named(name).ok_or_else(|| {
                            c.fail(&key("segment"), format!("no segment is named `{name}`"))
                        })?;
                        (span.start_s + o.start_offset_s, span.end_s + o.end_offset_s)
                    }
                    (None, Some(a), Some(b)) => {
                        if o.start_offset_s != 0.0 || o.end_offset_s != 0.0 {
                            return Err(c.fail(
                                &key("start_offset_s"),
                                "offsets only apply to a window given by `segment`",
                            ));
                        }
                        (a, b)
                    }
                    (Some(_), _, _) => return Err(c.fail(
                        &key("segment"),
                        "give either `segment` (with offsets) or `start_s` and `end_s`, not both",
                    )),
                    (None, _, _) => {
                        return Err(c.fail(
                            &key("start_s"),
                            "a window needs `start_s` and `end_s`, or `segment`",
                        ))
                    }
                };
            c.range(&key("start_s"), start, 0.0, 1.0e6)?;
            if !(end > start) {
                return Err(c.fail(
                    &key("end_s"),
                    format!("the window ends ({end:.2} s) before it starts ({start:.2} s)"),
                ));
            }
            let profile = o.profile();
            profile.validate(c, &format!("gnss_outage[{i}]"))?;
            out.push(GnssOutage {
                start_s: start,
                end_s: end,
                profile,
            });
        }
        Ok(out)
    }

    /// The time windows (seconds from the start) flown in `phase`, e.g. the collection
    /// flight; consecutive segments of the same phase make one window.
    pub fn phase_windows(&self, traj: &Trajectory, phase: Phase) -> Vec<(f64, f64)> {
        let mut out: Vec<(f64, f64)> = Vec::new();
        for s in traj.spans().iter().filter(|s| s.phase == phase) {
            match out.last_mut() {
                Some(last) if (last.1 - s.start_s).abs() < 1e-9 => last.1 = s.end_s,
                _ => out.push((s.start_s, s.end_s)),
            }
        }
        out
    }
}

fn finite3(c: &Check, key: &str, v: &[f64; 3]) -> Result<()> {
    if v.iter().all(|x| x.is_finite() && x.abs() < 1.0e5) {
        Ok(())
    } else {
        Err(c.fail(key, format!("{v:?} must be finite metres within 100 km")))
    }
}

fn box_corners(b: &FrameBox) -> Vec<Vector3<f64>> {
    (0..8)
        .map(|i| {
            let pick = |axis: usize| {
                if i >> axis & 1 == 0 {
                    b.min_ned_m[axis]
                } else {
                    b.max_ned_m[axis]
                }
            };
            Vector3::new(pick(0), pick(1), pick(2))
        })
        .collect()
}

/// The largest focal length (pixels) keeping every point in front of `cam` inside the image
/// with `margin` to spare, for a fixed aim.
fn fit_focal(cam: &PinholeCamera, points: &[Vector3<f64>], margin: f64) -> f64 {
    let (w, h) = (cam.width as f64 / 2.0, cam.height as f64 / 2.0);
    let mut f = f64::INFINITY;
    for p in points {
        let q = cam.to_camera(p);
        if q.z <= 1e-6 {
            continue;
        }
        let (x, y) = ((q.x / q.z).abs(), (q.y / q.z).abs());
        if x > 1e-9 {
            f = f.min(w / x);
        }
        if y > 1e-9 {
            f = f.min(h / y);
        }
    }
    if f.is_finite() {
        f * (1.0 - margin)
    } else {
        1000.0
    }
}

#[cfg(test)]
#[path = "scenario_tests.rs"]
mod tests;
