//! The I/O edge of `fly-sitl` on the mission's link: mission [`Command`]s as MAVLink,
//! received messages into [`Telemetry`] and the [`Recording`] the score reads, the stream
//! requests, and the collection session recorder.
//!
//! Frames: the mission works in the scenario's site NED (metres); the vehicle is told
//! positions as SET_POSITION_TARGET_GLOBAL_INT in MAV_FRAME_GLOBAL_RELATIVE_ALT (altitude
//! above home, which stands on the site's ground, d = 0), so the EKF origin never enters.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use crate::bridge::vision_thread::{self, SourceFactory, VisionEvent};
use crate::config::Settings;
use crate::error::{Error, Result};
use crate::features::{FeatureRow, FeatureWriter};
use crate::geo::{Geodetic, LocalNed};
use crate::link::apm::{self, MavCmd, MavMessage};
use crate::link::{AutopilotLink, MavLink, Received};
use crate::mission::{Command, Recording, Telemetry};
use crate::session::{SessionInfo, SessionPaths};
use crate::sitl::autopilot::sim_state::SimStateTruth;
use crate::telemetry::TlogWriter;
use crate::workflow::site_recording::{background_writer, session_tap};
use mavlink::MessageData;

/// Messages the mission asks the vehicle for (id, Hz) with MAV_CMD_SET_MESSAGE_INTERVAL.
pub const STREAMS: [(u32, f32); 8] = [
    (apm::GPS_RAW_INT_DATA::ID, 5.0),
    (apm::GLOBAL_POSITION_INT_DATA::ID, 10.0),
    // The training's body-frame view.
    (apm::ATTITUDE_DATA::ID, 25.0),
    (apm::EKF_STATUS_REPORT_DATA::ID, 2.0),
    (apm::EXTENDED_SYS_STATE_DATA::ID, 2.0),
    (apm::SYSTEM_TIME_DATA::ID, 1.0),
    (apm::GPS_GLOBAL_ORIGIN_DATA::ID, 0.5),
    (apm::HOME_POSITION_DATA::ID, 0.5),
];

fn command_long(target: (u8, u8), command: MavCmd, p: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(apm::COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command,
        target_system: target.0,
        target_component: target.1,
        confirmation: 0,
    })
}

/// MAV_CMD_SET_MESSAGE_INTERVAL for message `id` at `hz`.
pub fn interval_request(target: (u8, u8), id: u32, hz: f32) -> MavMessage {
    let us = 1e6 / hz;
    command_long(
        target,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [id as f32, us, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// A mission command as the message to send (`None`: an edge action, not a message).
/// `site` is the site NED frame (its origin on the ground under home).
pub fn message_for(cmd: &Command, target: (u8, u8), site: &LocalNed) -> Option<MavMessage> {
    Some(match cmd {
        // param1 1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED; param2 the ArduCopter mode number.
        Command::SetMode(m) => command_long(
            target,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, *m as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
        ),
        Command::Arm => command_long(
            target,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ),
        // param7: altitude above home, m (ArduCopter takes the frame as relative-alt).
        Command::Takeoff { height_m } => command_long(
            target,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *height_m as f32],
        ),
        Command::Target {
            position,
            velocity,
            yaw_rad,
        } => {
            let g = site.geodetic(position);
            let mask = apm::PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
                | apm::PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
                | apm::PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
                | apm::PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(apm::SET_POSITION_TARGET_GLOBAL_INT_DATA {
                time_boot_ms: 0,
                lat_int: (g.lat_deg * 1e7).round() as i32,
                lon_int: (g.lon_deg * 1e7).round() as i32,
                alt: -position.z as f32,
                vx: velocity.x as f32,
                vy: velocity.y as f32,
                vz: velocity.z as f32,
                afx: 0.0,
                afy: 0.0,
                afz: 0.0,
                yaw: *yaw_rad as f32,
                yaw_rate: 0.0,
                type_mask: mask,
                target_system: target.0,
                target_component: target.1,
                coordinate_frame: apm::MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            })
        }
        Command::SetParam { name, value } => MavMessage::PARAM_SET(apm::PARAM_SET_DATA {
            param_value: *value,
            target_system: target.0,
            target_component: target.1,
            param_id: (*name).into(),
            param_type: apm::MavParamType::MAV_PARAM_TYPE_INT8,
        }),
        Command::StartRecording
        | Command::StopRecording
        | Command::Train
        | Command::StartBridge => return None,
    })
}

/// Fold a message from the vehicle `target` into the telemetry and the recording; `t_s` is
/// its receipt time on the mission's clock.
pub fn absorb(
    r: &Received,
    t_s: f64,
    target: (u8, u8),
    site: &LocalNed,
    tel: &mut Telemetry,
    rec: &mut Recording,
) {
    if r.header.system_id != u32::from(target.0) {
        return;
    }
    match &r.message {
        MavMessage::HEARTBEAT(h) if r.header.component_id == target.1 => {
            tel.mode = Some(h.custom_mode);
            tel.armed = h
                .base_mode
                .contains(apm::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        }
        MavMessage::GLOBAL_POSITION_INT(g) => {
            let p = site.ned(&Geodetic::new(
                g.lat as f64 * 1e-7,
                g.lon as f64 * 1e-7,
                g.alt as f64 * 1e-3,
            ));
            tel.position = Some(p);
            tel.velocity = Some(nalgebra::Vector3::new(
                g.vx as f64 * 0.01,
                g.vy as f64 * 0.01,
                g.vz as f64 * 0.01,
            ));
            rec.estimate.push((t_s, p));
        }
        MavMessage::GPS_RAW_INT(g) => tel.gps_fix = g.fix_type as u8,
        MavMessage::PARAM_VALUE(v)
            if v.param_id.to_str().ok() == Some(crate::mission::machine::GPS_ENABLE_PARAM) =>
        {
            tel.gps_enable = Some(v.param_value);
        }
        MavMessage::EKF_STATUS_REPORT(e) => rec.ekf_flags.push((t_s, e.flags.bits())),
        MavMessage::STATUSTEXT(s) => {
            let text = s.text.to_str().unwrap_or("").to_string();
            eprintln!("  vehicle {t_s:7.1} s: {text}");
            rec.statustext.push((t_s, s.severity as u8, text));
        }
        MavMessage::SIM_STATE(m) => {
            let truth = SimStateTruth::from_sim_state(m);
            if truth.validate().is_ok() {
                rec.truth.push((t_s, site.ned(&truth.position)));
            }
        }
        _ => {}
    }
}

/// The collection session being recorded: the vehicle's messages into `telemetry.tlog`, the
/// tracked drone of every frame into `features.csv` (the layout `groundcam collect` writes),
/// `session.json` once the camera opened, and the site background (`background.png`).
pub struct SessionRecorder {
    paths: SessionPaths,
    features: FeatureWriter,
    tlog: TlogWriter<std::fs::File>,
    stop: Arc<AtomicBool>,
    pub events: tokio::sync::mpsc::Receiver<VisionEvent>,
    camera: Option<std::thread::JoinHandle<()>>,
    background: Option<std::thread::JoinHandle<Result<usize>>>,
    settings_json: serde_json::Value,
    link_name: String,
    pub frames: u64,
    pub tracked: u64,
}

impl SessionRecorder {
    /// Start recording into `dir` with the camera from `camera`.
    pub fn start(
        dir: &Path,
        settings: &Settings,
        camera: SourceFactory,
        link_name: &str,
    ) -> Result<SessionRecorder> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, "create", e))?;
        let paths = SessionPaths::new(dir);
        let mut features = FeatureWriter::create(&paths.features(), true, false)?;
        features.set_flush_every(25);
        let tlog = TlogWriter::create(&paths.telemetry())?;
        let stop = Arc::new(AtomicBool::new(false));
        let (samples, background) = background_writer(paths.background());
        let tap = Some(session_tap(None, samples));
        let (events, camera) = vision_thread::spawn(settings, camera, tap, None, stop.clone());
        Ok(SessionRecorder {
            paths,
            features,
            tlog,
            stop,
            events,
            camera: Some(camera),
            background: Some(background),
            settings_json: serde_json::to_value(settings).unwrap_or_default(),
            link_name: link_name.to_string(),
            frames: 0,
            tracked: 0,
        })
    }

    /// Keep a received message.
    pub fn message(&mut self, r: &Received) -> Result<()> {
        self.tlog.write_frame(r.t_us, r.frame.as_bytes())
    }

    /// Keep a camera event; `Err` when the camera failed.
    pub fn vision(&mut self, ev: VisionEvent, unix_s: f64) -> Result<()> {
        match ev {
            VisionEvent::Opened(info) => SessionInfo::of_source(
                Some("fly-sitl"),
                &info,
                unix_s,
                self.link_name.clone(),
                false,
                self.settings_json.clone(),
            )
            .save(&self.paths.info()),
            VisionEvent::Frame { obs, .. } => {
                self.frames += 1;
                if let Some(o) = obs {
                    self.tracked += 1;
                    self.features.write(&FeatureRow::from_track(&o))?;
                }
                Ok(())
            }
            VisionEvent::End { error: Some(e), .. } => {
                Err(Error::Runtime(format!("collection camera stopped: {e}")))
            }
            _ => Ok(()),
        }
    }

    /// Stop the camera, keep its last frames, flush everything.
    pub async fn finish(mut self) -> Result<(u64, u64)> {
        self.stop.store(true, Ordering::Relaxed);
        while let Some(ev) = self.events.recv().await {
            if let VisionEvent::Frame { .. } = ev {
                self.vision(ev, 0.0)?;
            }
        }
        if let Some(h) = self.camera.take() {
            let _ = tokio::task::spawn_blocking(move || h.join()).await;
        }
        // The camera thread has ended with its tap, so the writer finishes. The session is
        // whole without the background (training does without it): a failure is said, not fatal.
        if let Some(h) = self.background.take() {
            match tokio::task::spawn_blocking(move || h.join()).await {
                Ok(Ok(Ok(0))) => tracing::info!("no site background: the collection was too short"),
                Ok(Ok(Ok(n))) => tracing::info!("site background of {n} samples"),
                Ok(Ok(Err(e))) => tracing::warn!("site background not written: {e}"),
                _ => tracing::warn!("site background not written: its writer failed"),
            }
        }
        self.features.flush()?;
        self.tlog.flush()?;
        Ok((self.frames, self.tracked))
    }
}

/// Send every stream request (twice: the first may go out before the vehicle listens).
pub async fn request_streams(link: &MavLink, target: (u8, u8)) -> Result<()> {
    for _ in 0..2 {
        for (id, hz) in STREAMS {
            link.send(&interval_request(target, id, hz))
                .await
                .map_err(|e| Error::Runtime(format!("requesting message {id}: {e}")))?;
        }
    }
    Ok(())
}
