//! The live world: the ground camera rendered from the autopilot's own simulator truth as it
//! arrives, so that the camera sees where the vehicle really is (a closed loop with ArduPilot
//! SITL or with [`super::autopilot::SimAutopilot`], which sends SIM_STATE the same way).
//!
//! - [`LiveWorld`], a pure renderer: a scenario's scene ([`World`]: camera, backdrop, trees,
//!   birds, sensor) with the drone at the pose of a [`SimStateTruth`] instead of the scenario's
//!   trajectory. No clock, no sockets.
//! - [`TruthSlot`]: where the I/O edge leaves the latest truths and the camera takes the last
//!   one received by each exposure.
//! - [`feed_sim_state`], the I/O edge: decodes SIM_STATE from a link's [`Inbox`] into a slot;
//!   [`request_sim_state`] asks the vehicle for it (SIM_STATE is in no ArduPilot stream set).
//! - [`LiveWorldSource`], a [`FrameSource`]: at every camera period on a clock, the last
//!   truth received by then, rendered and stamped with that exposure time.
//!
//! The camera site: the scene is built in the scenario's site NED (origin
//! [`Scenario::site_origin`](super::scenario::Scenario::site_origin)). Against
//! `SimAutopilot` that is the vehicle's own site. Against ArduPilot SITL the site is placed
//! relative to SITL's home with [`LiveWorld::site_from_home`].
//!
//! A frame shows the last SIM_STATE received before its exposure (no extrapolation): at a
//! 50 Hz request the picture lags the truth by at most 20 ms plus the link's delay.

use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use nalgebra::Vector3;
use opencv::core::{Mat, Scalar, CV_8UC1};
use opencv::prelude::*;

use super::autopilot::sim_state::SimStateTruth;
use super::autopilot::SIM_STATE;
use super::world::World;
use crate::camera::PinholeCamera;
use crate::clock::SharedClock;
use crate::geo::{Geodetic, LocalNed};
use crate::link::apm::{self, MavCmd, MavMessage, MavResult};
use crate::link::{AutopilotLink, Inbox, LinkError};
use crate::sim::drone::DronePose;
use crate::sim::render::{RenderTruth, Renderer};
use crate::vision::frame::Frame;
use crate::vision::source::{FrameSource, SourceError, SourceInfo, SourceStats};

/// The pure renderer of the live world.
pub struct LiveWorld {
    world: Arc<World>,
    site: LocalNed,
    renderer: Renderer,
}

impl LiveWorld {
    /// The scene of `world` with its site NED origin at `site_origin`.
    pub fn new(world: Arc<World>, site_origin: Geodetic) -> LiveWorld {
        LiveWorld {
            renderer: world.renderer(),
            site: LocalNed::new(site_origin),
            world,
        }
    }

    /// The scene at its scenario's own site (what [`super::autopilot::SimAutopilot`] flies).
    pub fn at_scenario_site(world: Arc<World>) -> LiveWorld {
        let origin = world.scenario.site_origin();
        LiveWorld::new(world, origin)
    }

    /// The site origin that puts SITL's `home` at `home_in_site_ned` (metres, site NED): the
    /// camera then stands where the scenario puts it relative to the take-off point. Exact to
    /// the curvature of the earth over that distance (≈ 1 mm at 100 m).
    pub fn site_from_home(home: Geodetic, home_in_site_ned: Vector3<f64>) -> Geodetic {
        LocalNed::new(home).geodetic(&(-home_in_site_ned))
    }

    /// The drone's pose (site NED, ZYX Euler) of a SIM_STATE truth.
    pub fn pose(&self, truth: &SimStateTruth) -> DronePose {
        let (roll, pitch, yaw) = truth.attitude.euler_angles();
        DronePose {
            position: self.site.ned(&truth.position),
            roll,
            pitch,
            yaw,
        }
    }

    /// Render the scene at `t_s` (seconds of the scene's animation: trees, exposure drift,
    /// birds) with the drone where `truth` says (`None`: no drone), into `out` (width×height
    /// grey bytes).
    pub fn render(
        &mut self,
        t_s: f64,
        truth: Option<&SimStateTruth>,
        out: &mut [u8],
    ) -> RenderTruth {
        let pose = truth.map(|t| self.pose(t));
        self.world
            .render_pose(&mut self.renderer, t_s, pose.as_ref(), out)
    }

    /// The ground camera (site NED).
    pub fn camera(&self) -> &PinholeCamera {
        &self.world.camera
    }

    /// The scene.
    pub fn world(&self) -> &World {
        &self.world
    }
}

/// One SIM_STATE as it arrived.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimedTruth {
    /// Receipt time, monotonic µs of the link's clock.
    pub received_us: u64,
    /// The frame's sequence number (to find it in the sender's log).
    pub sequence: u8,
    pub truth: SimStateTruth,
}

/// How many of the latest truths a slot keeps (0.32 s at 50 Hz).
const KEPT: usize = 16;

#[derive(Debug, Default)]
struct SlotState {
    /// The last [`KEPT`] truths, oldest first.
    recent: std::collections::VecDeque<TimedTruth>,
    received: u64,
    rejected: u64,
    closed: bool,
}

/// The latest truths, shared between the I/O edge (writer) and the camera (reader).
#[derive(Debug, Default)]
pub struct TruthSlot {
    state: Mutex<SlotState>,
    changed: Condvar,
}

impl TruthSlot {
    /// Keep `t` as the latest truth.
    pub fn put(&self, t: TimedTruth) {
        let mut s = self.lock();
        if s.recent.len() == KEPT {
            s.recent.pop_front();
        }
        s.recent.push_back(t);
        s.received += 1;
        self.changed.notify_all();
    }

    /// Count a SIM_STATE that carried no usable state.
    pub fn reject(&self) {
        self.lock().rejected += 1;
    }

    /// No more truth will come (the link is gone).
    pub fn close(&self) {
        self.lock().closed = true;
        self.changed.notify_all();
    }

    /// The latest truth, and whether the slot is closed.
    pub fn latest(&self) -> (Option<TimedTruth>, bool) {
        let s = self.lock();
        (s.recent.back().copied(), s.closed)
    }

    /// The latest truth received at or before monotonic `t_us` (among the last kept), and
    /// whether the slot is closed.
    pub fn at(&self, t_us: u64) -> (Option<TimedTruth>, bool) {
        let s = self.lock();
        let t = s
            .recent
            .iter()
            .rev()
            .find(|t| t.received_us <= t_us)
            .copied();
        (t, s.closed)
    }

    /// (SIM_STATE kept, SIM_STATE rejected) so far.
    pub fn counts(&self) -> (u64, u64) {
        let s = self.lock();
        (s.received, s.rejected)
    }

    /// Block until a truth is there or the slot is closed, at most `timeout` (wall time).
    /// `None`: closed or timed out with no truth.
    pub fn wait_first(&self, timeout: Duration) -> Option<TimedTruth> {
        let s = self.lock();
        let (s, _) = self
            .changed
            .wait_timeout_while(s, timeout, |s| s.recent.is_empty() && !s.closed)
            .unwrap_or_else(|e| e.into_inner());
        s.recent.back().copied()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, SlotState> {
        // A panicking writer leaves a state that is still consistent: keep using it.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// The I/O edge: every SIM_STATE in `inbox` (from `system_id`, or any system when `None`)
/// decoded into `slot` until the link is gone; a message without a usable state
/// ([`SimStateTruth::validate`]) is counted and skipped.
pub async fn feed_sim_state(mut inbox: Inbox, slot: Arc<TruthSlot>, system_id: Option<u8>) {
    while let Some(r) = inbox.recv().await {
        let MavMessage::SIM_STATE(m) = &r.message else {
            continue;
        };
        if system_id.is_some_and(|id| u32::from(id) != r.header.system_id) {
            continue;
        }
        let truth = SimStateTruth::from_sim_state(m);
        match truth.validate() {
            Ok(()) => slot.put(TimedTruth {
                received_us: r.t_us,
                sequence: r.header.sequence,
                truth,
            }),
            Err(e) => {
                tracing::debug!("SIM_STATE skipped: {e}");
                slot.reject();
            }
        }
    }
    slot.close();
}

/// Why SIM_STATE could not be requested.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RequestError {
    #[error("sending MAV_CMD_SET_MESSAGE_INTERVAL: {0}")]
    Link(#[from] LinkError),
    #[error("the vehicle answered MAV_CMD_SET_MESSAGE_INTERVAL for SIM_STATE with {0:?}")]
    Refused(MavResult),
    #[error("no COMMAND_ACK for SIM_STATE's interval after {0} attempts")]
    NoAck(u32),
}

/// Ask vehicle `target` (system, component) for SIM_STATE every `interval_us` µs with
/// MAV_CMD_SET_MESSAGE_INTERVAL, waiting up to `ack_timeout` for its COMMAND_ACK, three times.
pub async fn request_sim_state<L: AutopilotLink>(
    link: &L,
    target: (u8, u8),
    interval_us: u32,
    ack_timeout: Duration,
) -> Result<(), RequestError> {
    const ATTEMPTS: u32 = 3;
    let cmd = MavMessage::COMMAND_LONG(apm::COMMAND_LONG_DATA {
        param1: SIM_STATE as f32,
        param2: interval_us as f32,
        command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        target_system: target.0,
        target_component: target.1,
        ..Default::default()
    });
    for _ in 0..ATTEMPTS {
        let mut inbox = link.subscribe();
        link.send(&cmd).await?;
        let ack = tokio::time::timeout(ack_timeout, async {
            while let Some(r) = inbox.recv().await {
                if let MavMessage::COMMAND_ACK(a) = &r.message {
                    if a.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL {
                        return Some(a.result);
                    }
                }
            }
            None
        })
        .await;
        match ack {
            Ok(Some(MavResult::MAV_RESULT_ACCEPTED)) => return Ok(()),
            Ok(Some(other)) => return Err(RequestError::Refused(other)),
            Ok(None) | Err(_) => continue,
        }
    }
    Err(RequestError::NoAck(ATTEMPTS))
}

/// What one live frame showed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveFrameTruth {
    /// Exposure stamp, monotonic µs of the clock (the frame's `t_us`).
    pub t_us: i64,
    /// The SIM_STATE the drone was drawn from.
    pub truth: TimedTruth,
    /// The drone's rendered centroid, pixels, when it was in the image.
    pub drone_px: Option<(f64, f64)>,
    /// Detectable against the sensor noise.
    pub visible: bool,
}

/// A live camera over a [`LiveWorld`]: frames on the camera's grid from the first truth on.
pub struct LiveWorldSource {
    world: LiveWorld,
    slot: Arc<TruthSlot>,
    clock: SharedClock,
    info: SourceInfo,
    period_us: f64,
    base_us: Option<u64>,
    next: u64,
    silence: Duration,
    stats: SourceStats,
    log: Arc<Mutex<Vec<LiveFrameTruth>>>,
}

impl LiveWorldSource {
    /// Frames of `world` from `slot`'s truth at the scenario camera's rate, timed on `clock`.
    /// The first frame waits up to `silence` (wall time) for a truth; a later frame whose
    /// newest truth is older than `silence` (the vehicle stopped sending) is a
    /// [`SourceError::Stalled`]. What each frame showed is appended to `log`.
    pub fn new(
        world: LiveWorld,
        slot: Arc<TruthSlot>,
        clock: SharedClock,
        silence: Duration,
        log: Arc<Mutex<Vec<LiveFrameTruth>>>,
    ) -> LiveWorldSource {
        let fps = world.world().fps();
        let info = SourceInfo {
            name: format!("live:{}", world.world().scenario.name),
            width: world.camera().width,
            height: world.camera().height,
            fps: Some(fps),
            frame_count: None,
            live: true,
        };
        LiveWorldSource {
            world,
            slot,
            clock,
            info,
            period_us: 1e6 / fps,
            base_us: None,
            next: 0,
            silence,
            stats: SourceStats::default(),
            log,
        }
    }

    fn silence_us(&self) -> u64 {
        self.silence.as_micros().min(u64::MAX as u128) as u64
    }

    fn read_error(&self, index: u64, msg: String) -> SourceError {
        SourceError::Read {
            source_name: self.info.name.clone(),
            index,
            msg,
        }
    }
}

impl FrameSource for LiveWorldSource {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    /// The next frame at its exposure time; `Ok(None)` once the link is gone. Slots that
    /// passed while the caller was busy are skipped (as a live camera drops frames).
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let base = match self.base_us {
            Some(b) => b,
            None => {
                if self.slot.wait_first(self.silence).is_none() {
                    let (_, closed) = self.slot.latest();
                    if closed {
                        return Ok(None);
                    }
                    return Err(SourceError::Stalled {
                        source_name: self.info.name.clone(),
                        waited_s: self.silence.as_secs_f64(),
                        attempts: 0,
                    });
                }
                // Frame 0 is exposed now, after the first truth came.
                let b = self.clock.monotonic_us();
                self.base_us = Some(b);
                b
            }
        };
        // Slots that already passed are dropped: the next frame is the first slot not
        // before now.
        let now = self.clock.monotonic_us();
        let ahead = (now.saturating_sub(base) as f64 / self.period_us).ceil() as u64;
        self.next = self.next.max(ahead);
        let k = self.next;
        self.next += 1;
        let due = base + (k as f64 * self.period_us).round() as u64;
        self.clock.sleep_until_monotonic_us(due);
        // The last truth received by the exposure (one arriving while this frame is being
        // rendered belongs to the next frame).
        let truth = match self.slot.at(due) {
            (_, true) => return Ok(None),
            (Some(t), false) if due - t.received_us.min(due) <= self.silence_us() => t,
            (Some(t), false) => {
                return Err(SourceError::Stalled {
                    source_name: self.info.name.clone(),
                    waited_s: (due - t.received_us) as f64 * 1e-6,
                    attempts: 0,
                })
            }
            (None, false) => {
                return Err(self.read_error(
                    k,
                    format!(
                        "no SIM_STATE kept was received by the exposure at {due} µs \
                         (the link and the camera must share a clock)"
                    ),
                ))
            }
        };
        let mut m = Mat::new_rows_cols_with_default(
            self.info.height as i32,
            self.info.width as i32,
            CV_8UC1,
            Scalar::all(0.0),
        )
        .map_err(|e| self.read_error(k, e.to_string()))?;
        let buf = m
            .data_bytes_mut()
            .map_err(|e| self.read_error(k, e.to_string()))?;
        let t_s = (due - base) as f64 * 1e-6;
        let seen = self.world.render(t_s, Some(&truth.truth), buf);
        let noise = self.world.world().noise_sigma();
        let t_us = due as i64;
        self.log
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(LiveFrameTruth {
                t_us,
                truth,
                drone_px: seen.drone.as_ref().map(|d| (d.u, d.v)),
                visible: seen.drone.as_ref().is_some_and(|d| d.detectable(noise)),
            });
        self.stats.delivered += 1;
        Frame::new(t_us, k, m)
            .map(Some)
            .map_err(|e| self.read_error(k, e))
    }

    fn stats(&self) -> SourceStats {
        self.stats
    }
}

#[cfg(test)]
#[path = "live_world_tests.rs"]
mod tests;
