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

use super::gnss::{GnssOutage, ReceiverQuality};
use super::trajectory::{Phase, Trajectory};

pub use super::autopilot_config::{AutopilotSection, OriginMode, StreamRates};
pub use super::flight::{Axis, FlightSection, Segment};
pub use super::gnss::OutageSection;
use crate::camera::PinholeCamera;
use crate::check::{AutoOr, Check};
use crate::error::{Error, Result};
use crate::geo::Geodetic;

/// The scenarios compiled into the binary: (name, TOML text). `default` is what
/// `groundcam sim` runs without `--scenario`; `short` is the CI flight.
pub const EMBEDDED: &[(&str, &str)] = &[
    ("default", include_str!("../../sitl/scenarios/default.toml")),
    ("short", include_str!("../../sitl/scenarios/short.toml")),
    (
        "northwest",
        include_str!("../../sitl/scenarios/northwest.toml"),
    ),
    (
        "short-birds",
        include_str!("../../sitl/scenarios/short-birds.toml"),
    ),
    (
        "short-foliage-restart",
        include_str!("../../sitl/scenarios/short-foliage-restart.toml"),
    ),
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
    /// Drone shape for the renderer, opaque here (the embedded scenarios hold
    /// `crate::sim::drone::QuadModel`'s fields).
    #[serde(default)]
    pub drone: toml::Table,
    /// Extra image noise options for the renderer, opaque here.
    #[serde(default)]
    pub noise: toml::Table,
    /// Camera imperfections for the renderer, opaque here (the embedded scenarios hold
    /// `crate::sim::render::SensorSpec`'s fields).
    #[serde(default)]
    pub sensor: toml::Table,
    /// Other renderer options, opaque here (the embedded scenarios: `bird`, and `backdrop`
    /// with `crate::sim::backdrop::BackdropSpec`'s fields).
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
    /// How `sim` runs the bridge on this flight.
    #[serde(default)]
    pub run: RunSection,
}

/// `[run]`: how `sim` runs the bridge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSection {
    /// The bridge starts this long before GNSS is first lost, seconds. In the field it runs
    /// from take-off, long before GNSS fails; negative: it starts after the loss (a bridge
    /// restarted mid-flight with GNSS already lost).
    #[serde(default = "default_lead_s")]
    pub lead_s: f64,
}

fn default_lead_s() -> f64 {
    12.0
}

impl Default for RunSection {
    fn default() -> Self {
        RunSection {
            lead_s: default_lead_s(),
        }
    }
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

impl Scenario {
    /// An embedded scenario by name (`default`, `short`, `northwest`, `short-birds`,
    /// `short-foliage-restart`: the files of `sitl/scenarios/`).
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
        let s: Scenario = crate::check::parse_toml(text, origin)?;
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
        let traj = super::flight::validate_flight(&self.flight, c)?;
        self.gnss.validate(c, "gnss")?;
        self.resolve_outages(&traj, c)?;
        self.validate_autopilot(c)?;
        c.range("run.lead_s", self.run.lead_s, -3600.0, 3600.0)?;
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
            ("sim_state", r.sim_state),
            ("simstate", r.simstate),
        ] {
            c.range(&format!("autopilot.rates_hz.{key}"), v, 0.0, 400.0)?;
        }
        a.ekf3.validate(c)?;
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
            if end.is_nan() || end <= start {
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
