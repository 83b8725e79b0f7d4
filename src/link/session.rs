//! The autopilot session: one task that runs the pure [`SessionCore`] against an
//! [`AutopilotLink`] and publishes what the camera pipeline needs.
//!
//! The core feeds every received message to the autopilot tracker and the GNSS monitor and
//! asks for our heartbeat, stream and origin requests, EKF source-set switches and (opt-in)
//! the origin; this task writes them and publishes a [`VehicleView`] through a `watch`
//! channel. The camera pipeline
//! reads the view once per frame (a copy of a few dozen bytes) and passes it to
//! [`super::vision_sender::VisionSender::decide`]; it never waits on this task.
//!
//! ```text
//!   link.subscribe() ──▶ tracker ─┬─▶ watch<VehicleView> ──▶ bridge (per frame)
//!                       gnss mon ─┘
//!   every `tick`: heartbeat, requests, switch retries, origin ──▶ link.send()
//!   notable changes ──▶ broadcast<SessionEvent> (and the log)
//! ```

use std::time::Duration;

use tokio::sync::{broadcast, watch};

use super::autopilot::RebootCause;
use super::commands::SwitchOutcome;
use super::edge::{AutopilotLink, Inbox, LinkState};
use super::gnss_monitor::GnssTransition;
use super::session_core::SessionCore;
use super::settings::{GnssSettings, LinkSettings, SenderSettings};
use super::vehicle::{GeoPoint, Target, VehicleView};
use crate::clock::SharedClock;

/// What a session needs to run.
#[derive(Debug, Clone)]
pub struct SessionConfig {
    pub link: LinkSettings,
    pub gnss: GnssSettings,
    pub sender: SenderSettings,
    /// The model's site origin, for the opt-in SET_GPS_GLOBAL_ORIGIN (altitude AMSL).
    pub site_origin: Option<GeoPoint>,
    /// How often time-driven work runs (GNSS silence, retries, heartbeat), default 50 ms.
    pub tick: Duration,
}

/// Something notable the session saw or did (also logged).
#[derive(Debug, Clone, PartialEq)]
pub enum SessionEvent {
    TargetSelected(Target),
    Rebooted(RebootCause),
    OriginReceived {
        origin: GeoPoint,
        changed: bool,
    },
    Gnss(GnssTransition),
    SourceSwitch(SwitchOutcome),
    /// The EKF origin was sent (MAV_CMD_DO_SET_GLOBAL_ORIGIN or SET_GPS_GLOBAL_ORIGIN).
    OriginSet(GeoPoint),
    /// A start-up parameter check result.
    Param(super::param_check::Finding),
}

struct TaskGuard(tokio::task::JoinHandle<()>);

impl Drop for TaskGuard {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// A running session. Dropping it stops the task.
pub struct Session {
    view: watch::Receiver<VehicleView>,
    ready: watch::Sender<bool>,
    events: broadcast::Sender<SessionEvent>,
    _task: TaskGuard,
}

impl Session {
    /// Start a session on `link` (inside a tokio runtime). It subscribes to the link before
    /// returning, so nothing received from then on is missed.
    pub fn spawn<L: AutopilotLink>(link: L, clock: SharedClock, cfg: SessionConfig) -> Session {
        let (view_tx, view) = watch::channel(VehicleView::default());
        let (events, _) = broadcast::channel(256);
        let (ready, ready_rx) = watch::channel(false);
        let inbox = link.subscribe();
        let runner = Runner::new(link, clock, cfg, view_tx, events.clone(), ready_rx);
        let task = tokio::spawn(runner.run(inbox));
        Session {
            view,
            ready,
            events,
            _task: TaskGuard(task),
        }
    }

    /// The latest vehicle view (a copy).
    pub fn view(&self) -> VehicleView {
        *self.view.borrow()
    }

    /// A receiver of view changes (`changed().await`, `wait_for(..)`).
    pub fn watch(&self) -> watch::Receiver<VehicleView> {
        self.view.clone()
    }

    /// Tell the session whether the bridge has a plausible estimate to send now (see
    /// [`SessionCore::set_estimate_ready`]); it is read on the next tick.
    pub fn set_estimate_ready(&self, ready: bool) {
        self.ready
            .send_if_modified(|r| std::mem::replace(r, ready) != ready);
    }

    /// A receiver of events from now on.
    pub fn events(&self) -> broadcast::Receiver<SessionEvent> {
        self.events.subscribe()
    }
}

struct Runner<L> {
    link: L,
    clock: SharedClock,
    core: SessionCore,
    view_tx: watch::Sender<VehicleView>,
    events: broadcast::Sender<SessionEvent>,
    ready: watch::Receiver<bool>,
}

impl<L: AutopilotLink> Runner<L> {
    fn new(
        link: L,
        clock: SharedClock,
        cfg: SessionConfig,
        view_tx: watch::Sender<VehicleView>,
        events: broadcast::Sender<SessionEvent>,
        ready: watch::Receiver<bool>,
    ) -> Self {
        Runner {
            core: SessionCore::new(cfg, link.identity()),
            link,
            clock,
            view_tx,
            events,
            ready,
        }
    }

    async fn run(mut self, mut inbox: Inbox) {
        let mut tick = tokio::time::interval(self.core.config().tick);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            // Received messages first (their timestamps are when they arrived, so judging
            // them late is exact); the tick still runs under a continuous stream.
            tokio::select! {
                biased;
                r = inbox.recv() => match r {
                    Some(r) => {
                        self.core.on_received(r.t_us, &r.header, &r.message);
                        if self.core.tick_due(self.clock.monotonic_us()) {
                            self.tick();
                        }
                    }
                    None => break,
                },
                _ = tick.tick() => self.tick(),
            }
            if let Some(sys) = self.core.take_identity_change() {
                self.link.set_system_id(sys);
                self.core.set_identity(self.link.identity());
            }
            for e in self.core.take_events() {
                let _ = self.events.send(e);
            }
            self.publish();
            for m in self.core.take_outbox() {
                if let Err(e) = self.link.send(&m).await {
                    // The link logs its own state changes; a dropped request is retried.
                    tracing::debug!("not sent ({e}): {}", mavlink::Message::message_name(&m));
                }
            }
        }
    }

    fn tick(&mut self) {
        self.core.set_estimate_ready(*self.ready.borrow());
        self.core.on_tick(
            self.clock.monotonic_us(),
            self.clock.unix_us(),
            self.link.state() == LinkState::Up,
        );
    }

    fn publish(&self) {
        let view = self.core.view();
        self.view_tx.send_if_modified(|v| {
            let changed = *v != view;
            *v = view;
            changed
        });
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::super::apm::{self, MavCmd, MavMessage, MavResult};
    use super::super::edge::{FakeLink, FakePeer, SentMessage};
    use super::super::gnss_monitor::GnssState;
    use super::*;
    use crate::clock::ManualClock;

    const S: u64 = 1_000_000;

    fn copter_hb() -> MavMessage {
        MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
            autopilot: apm::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            mavtype: apm::MavType::MAV_TYPE_QUADROTOR,
            base_mode: apm::MavModeFlag::empty(),
            ..Default::default()
        })
    }

    fn gps(fix: apm::GpsFixType) -> MavMessage {
        MavMessage::GPS_RAW_INT(apm::GPS_RAW_INT_DATA {
            fix_type: fix,
            eph: 70,
            satellites_visible: 16,
            ..Default::default()
        })
    }

    async fn next_matching(
        peer: &mut FakePeer,
        what: impl Fn(&SentMessage) -> bool,
    ) -> SentMessage {
        tokio::time::timeout(Duration::from_secs(5), async {
            loop {
                let m = peer.next_sent().await.expect("link alive");
                if what(&m) {
                    return m;
                }
            }
        })
        .await
        .expect("the expected message was sent within 5 s")
    }

    async fn wait_view(s: &Session, what: impl Fn(&VehicleView) -> bool) -> VehicleView {
        let mut w = s.watch();
        let v = tokio::time::timeout(Duration::from_secs(5), w.wait_for(|v| what(v)))
            .await
            .expect("view reached the expected state within 5 s")
            .expect("session alive");
        *v
    }

    #[tokio::test]
    async fn session_selects_target_judges_gnss_and_switches_sources() {
        let clock = ManualClock::new(10 * S, 1_700_000_000 * S);
        let (link, mut peer) = FakeLink::pair(Arc::new(clock.clone()));
        let mut cfg = SessionConfig::from_settings(&crate::config::Settings::default(), None);
        cfg.sender.switch_source_set = true;
        cfg.tick = Duration::from_millis(5);
        let session = Session::spawn(link.clone(), Arc::new(clock.clone()), cfg);
        session.set_estimate_ready(true);
        let mut events = session.events();

        // Our first heartbeat goes out at once, as system 1 (auto, vehicle not yet heard).
        let hb = next_matching(&mut peer, |m| matches!(m.message, MavMessage::HEARTBEAT(_))).await;
        assert_eq!((hb.header.system_id, hb.header.component_id), (1, 197));

        peer.inject(3, 1, &copter_hb());
        let v = wait_view(&session, |v| v.target.is_some()).await;
        assert_eq!(v.target.unwrap().system, 3);
        assert_eq!(
            events.recv().await.unwrap(),
            SessionEvent::TargetSelected(v.target.unwrap())
        );
        // The origin is requested, and our system id follows the vehicle's.
        let req = next_matching(&mut peer, |m| {
            matches!(&m.message, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_REQUEST_MESSAGE)
        })
        .await;
        assert_eq!(req.header.system_id, 3);

        peer.inject(3, 1, &gps(apm::GpsFixType::GPS_FIX_TYPE_3D_FIX));
        wait_view(&session, |v| v.gnss == GnssState::Good).await;
        clock.advance_us(200_000);
        peer.inject(3, 1, &gps(apm::GpsFixType::GPS_FIX_TYPE_NO_FIX));
        clock.advance_us(300_000);
        let v = wait_view(&session, |v| v.gnss == GnssState::Degraded).await;
        assert_eq!(v.gnss, GnssState::Degraded);
        let cmd = next_matching(&mut peer, |m| {
            matches!(&m.message, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_SET_EKF_SOURCE_SET)
        })
        .await;
        let MavMessage::COMMAND_LONG(c) = cmd.message else {
            unreachable!()
        };
        assert_eq!((c.param1, c.target_system, c.target_component), (2.0, 3, 1));
        peer.inject(
            3,
            1,
            &MavMessage::COMMAND_ACK(apm::COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_SET_EKF_SOURCE_SET,
                result: MavResult::MAV_RESULT_ACCEPTED,
                target_system: 3,
                target_component: 197,
                ..Default::default()
            }),
        );
        let accepted = tokio::time::timeout(Duration::from_secs(5), async {
            loop {
                if let SessionEvent::SourceSwitch(o) = events.recv().await.unwrap() {
                    return o;
                }
            }
        })
        .await
        .unwrap();
        assert_eq!(
            accepted,
            SwitchOutcome::Accepted {
                set: 2,
                attempts: 1
            }
        );

        // Recovery while the link is down: no attempt is spent until it is back.
        peer.set_up(false);
        // Drive simulated time (a 5 Hz GPS stream) until the 10 s recovery is declared.
        for _ in 0..1000 {
            if session.view().gnss == GnssState::Good {
                break;
            }
            clock.advance_us(200_000);
            peer.inject(3, 1, &gps(apm::GpsFixType::GPS_FIX_TYPE_3D_FIX));
            tokio::task::yield_now().await;
        }
        assert_eq!(session.view().gnss, GnssState::Good);
        peer.drain_sent();
        peer.set_up(true);
        let cmd = next_matching(&mut peer, |m| {
            matches!(&m.message, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_SET_EKF_SOURCE_SET)
        })
        .await;
        let MavMessage::COMMAND_LONG(c) = cmd.message else {
            unreachable!()
        };
        assert_eq!(
            (c.param1, c.confirmation),
            (1.0, 0),
            "first attempt, after the outage"
        );
    }
}
