//! A SITL flight on simulated time: the simulated vehicle, the pure session core, the vision
//! pipeline and the bridge's per-frame decision stepped in one thread in vehicle time, with no
//! socket and no wall clock. Every stage is the one the live bridge runs
//! ([`crate::link::SessionCore`], [`crate::vision::VisionPipeline`],
//! [`crate::bridge::BridgeCore`]); only the transport between them is replaced by direct
//! calls, so a flight is exactly reproducible and runs as fast as the frames render.
//!
//! Timing model: vehicle frames reach the bridge when they are due; the bridge's messages
//! reach the vehicle when written; a camera frame is decided on [`DECISION_DELAY_US`] after
//! its exposure (the detection and tracking time of the live bridge, a few milliseconds).
//! The session ticks every `SessionConfig::tick`, as the live task does.

use std::path::PathBuf;
use std::time::Instant;

use mavlink::MavHeader;

use super::vehicle::{Outgoing, ReceivedVision, SimVehicle};
use crate::bridge::core::{BridgeCore, FrameDecision};
use crate::bridge::run::BridgeReport;
use crate::bridge::status::LatencyMs;
use crate::bridge::Estimator;
use crate::check::AutoOr;
use crate::config::Settings;
use crate::error::{Error, Result};
use crate::link::apm::MavMessage;
use crate::link::framing::{FrameEncoder, RawFrame};
use crate::link::{GeoPoint, SessionConfig, SessionCore};
use crate::telemetry::{FlushPolicy, TlogWriter};
use crate::tracking::{ImagePrior, TrackObservation};
use crate::vision::{FrameSource, VisionPipeline};

/// Capture → decision, µs: what detection and tracking take on the live bridge.
pub const DECISION_DELAY_US: u64 = 4_000;

/// How an offline flight runs.
pub struct OfflineSetup {
    /// Vehicle µs at which the flight starts (the vehicle was already advanced there).
    pub begin_us: u64,
    /// The bridge's monotonic µs at vehicle time 0 (the frames' stamps use the same base).
    pub start_us: u64,
    /// The model's site origin (for the opt-in SET_GPS_GLOBAL_ORIGIN).
    pub site: Option<GeoPoint>,
    /// UNIX µs of vehicle time 0 (tlog stamps; MAVLink 2 signing and the origin setter).
    pub unix_at_zero_us: u64,
    /// Record both directions into this tlog.
    pub tlog: Option<PathBuf>,
}

/// The outcome of an offline flight (as [`crate::app::sitl_run::BridgeFlight`]).
pub struct OfflineFlight<V> {
    pub vehicle: V,
    pub vision: Vec<ReceivedVision>,
    pub start_us: u64,
    pub bridge: BridgeReport,
    /// What became of every frame.
    pub frames: Vec<FrameRecord>,
}

/// One frame of an offline flight as the bridge handled it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameRecord {
    /// Capture stamp, µs (the bridge's clock).
    pub t_us: i64,
    /// Where the bridge expected the drone (the prior the tracker was given).
    pub prior: Option<ImagePrior>,
    /// The primary track's measurement.
    pub obs: Option<TrackObservation>,
    pub decision: FrameDecision,
}

struct Wire<V> {
    vehicle: V,
    session: SessionCore,
    encoder: FrameEncoder,
    identity: (u8, u8),
    start_us: u64,
    next_tick_us: u64,
    tick_us: u64,
    /// Vehicle frames not yet delivered.
    inbound: Vec<Outgoing>,
    unix_at_zero_us: u64,
    tlog: Option<TlogWriter<std::fs::File>>,
    tlog_error: Option<crate::Error>,
}

impl<V: SimVehicle> Wire<V> {
    fn deliver_to_vehicle(&mut self, t_us: u64, message: &MavMessage) {
        let raw = self
            .encoder
            .encode(self.identity.0, self.identity.1, message, false);
        let frame = RawFrame::from_v2_raw(&raw);
        self.record(t_us, &frame);
        let mut replies = Vec::new();
        self.vehicle.receive(t_us, &frame, message, &mut replies);
        self.inbound.extend(replies);
    }

    fn record(&mut self, t_us: u64, frame: &RawFrame) {
        if let Some(w) = self.tlog.as_mut() {
            if let Err(e) = w.write_frame(self.unix_at_zero_us + t_us, frame.as_bytes()) {
                self.tlog_error.get_or_insert(e);
                self.tlog = None;
            }
        }
    }

    fn flush_session(&mut self, t_us: u64) {
        if let Some(sys) = self.session.take_identity_change() {
            self.identity.0 = sys;
            self.session.set_identity(self.identity);
        }
        self.session.take_events();
        for m in self.session.take_outbox() {
            self.deliver_to_vehicle(t_us, &m);
        }
    }

    fn deliver_inbound(&mut self, upto_us: u64) {
        while let Some(i) = self.inbound.iter().position(|o| o.due_us <= upto_us) {
            let o = self.inbound.remove(i);
            self.record(o.due_us, &o.frame);
            let header: MavHeader = o.frame.header();
            self.session
                .on_received(self.start_us + o.due_us, &header, &o.message);
            self.flush_session(o.due_us);
        }
    }

    /// Run everything scheduled up to vehicle µs `t_end`, in time order.
    fn advance_to(&mut self, t_end: u64) {
        loop {
            let t_vehicle = self.vehicle.next_due_us().filter(|&t| t <= t_end);
            let t_tick = Some(self.next_tick_us).filter(|&t| t <= t_end);
            match (t_vehicle, t_tick) {
                (Some(tv), tt) if tt.is_none_or(|tt| tv <= tt) => {
                    let mut out = Vec::new();
                    self.vehicle.poll(tv, &mut out);
                    self.inbound.extend(out);
                    self.deliver_inbound(tv);
                }
                (_, Some(tt)) => {
                    self.deliver_inbound(tt);
                    self.session
                        .on_tick(self.start_us + tt, self.unix_at_zero_us + tt, true);
                    self.flush_session(tt);
                    self.next_tick_us = tt + self.tick_us;
                }
                _ => break,
            }
        }
        self.deliver_inbound(t_end);
    }
}

/// Fly `vehicle` with the bridge on simulated time, frames from `source` (stamped on the
/// bridge's monotonic clock: `start_us` + vehicle µs), until the source ends.
pub fn fly_offline<V: SimVehicle>(
    vehicle: V,
    settings: &Settings,
    estimator: Estimator,
    mut source: Box<dyn FrameSource>,
    setup: OfflineSetup,
) -> Result<OfflineFlight<V>> {
    let cfg = SessionConfig::from_settings(settings, setup.site);
    let identity = (
        match settings.link.system_id {
            AutoOr::Auto => 1,
            AutoOr::Value(v) => v,
        },
        settings.link.component_id,
    );
    let tick_us = cfg.tick.as_micros() as u64;
    let mut wire = Wire {
        vehicle,
        session: SessionCore::new(cfg, identity),
        encoder: FrameEncoder::new(),
        identity,
        start_us: setup.start_us,
        next_tick_us: setup.begin_us,
        tick_us,
        inbound: Vec::new(),
        unix_at_zero_us: setup.unix_at_zero_us,
        tlog: match setup.tlog.as_deref() {
            Some(p) => Some(TlogWriter::create(p)?.with_policy(FlushPolicy::Interval {
                interval_us: 1_000_000,
            })),
            None => None,
        },
        tlog_error: None,
    };
    let mut pipeline = VisionPipeline::new(&settings.vision, &settings.tracking)
        .with_site_background(estimator.site_background());
    let mut core = BridgeCore::new(settings, estimator);
    let mut notifier = crate::link::operator::Notifier::default();
    core.check_source(source.info().width, source.info().height)?;
    let mut report = BridgeReport::default();
    let (mut latency, mut processing) = (Vec::new(), Vec::new());
    let mut frames = Vec::new();
    loop {
        let frame = match source.next_frame() {
            Ok(Some(f)) => f,
            Ok(None) => break,
            Err(e) => {
                report.source_error = Some(Error::from(e).to_string());
                break;
            }
        };
        let exposed = (frame.t_us as u64).saturating_sub(setup.start_us);
        let decided = exposed + DECISION_DELAY_US;
        wire.advance_to(decided);
        let t0 = Instant::now();
        let prior = core.image_prior();
        let obs = pipeline.process_with(&frame, prior.as_ref())?;
        processing.push(t0.elapsed().as_micros() as u64);
        report.frames += 1;
        report.tracked_frames += obs.is_some() as u64;
        let view = wire.session.view();
        let out = core.on_frame(setup.start_us + decided, frame.t_us, obs.as_ref(), &view);
        wire.session.set_estimate_ready(core.estimate_ready());
        let mut extra: Vec<MavMessage> = core
            .take_events()
            .iter()
            .filter_map(|e| notifier.message(setup.start_us + decided, e))
            .collect();
        extra.extend(core.take_messages());
        for m in extra {
            wire.deliver_to_vehicle(decided, &m);
        }
        frames.push(FrameRecord {
            t_us: frame.t_us,
            prior,
            obs,
            decision: core.last_decision(),
        });
        if let Some(out) = out {
            wire.deliver_to_vehicle(decided, &out.message);
            latency.push(DECISION_DELAY_US);
            report.estimates.push(crate::bridge::SentEstimate {
                written_us: setup.start_us + decided,
                ..out.estimate
            });
        }
    }
    if let Some(e) = wire.tlog_error.take() {
        return Err(e);
    }
    if let Some(w) = wire.tlog.as_mut() {
        w.flush()?;
    }
    report.sender = core.sender_counters();
    report.refusals = core.refusals();
    report.latency = LatencyMs::from_us(&latency);
    report.processing = LatencyMs::from_us(&processing);
    report.source = source.stats();
    let vision = wire.vehicle.record().vision.clone();
    Ok(OfflineFlight {
        vehicle: wire.vehicle,
        vision,
        start_us: setup.start_us,
        bridge: report,
        frames,
    })
}
