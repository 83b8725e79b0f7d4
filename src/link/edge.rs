//! The autopilot-link edge: the trait the bridge talks to, the types crossing it, and an
//! in-memory fake for tests.
//!
//! [`AutopilotLink`] is implemented by [`super::connection::MavLink`] (serial/UDP/TCP) and by
//! [`FakeLink`]. Sending is an `async fn` that completes when the frame is on the socket and
//! returns the [`Written`] timestamp (frame capture → `Written::t_us` is the latency users set
//! `VISO_DELAY_MS` from); it fails at once when the link is down. Receiving goes through an
//! [`Inbox`]: any number of subscribers each see every message received after they subscribed.

use std::future::Future;
use std::sync::atomic::{AtomicBool, AtomicU16, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use mavlink::{MavHeader, MavlinkVersion};
use tokio::sync::{broadcast, mpsc};

use super::apm::MavMessage;
use super::framing::{FrameEncoder, FrameScanner, RawFrame};
use crate::clock::SharedClock;

/// One received, checksum-valid, decoded message.
#[derive(Debug, Clone)]
pub struct Received {
    /// Receipt time, monotonic µs (the link's clock).
    pub t_us: u64,
    /// Receipt time, UNIX µs (for tlog records).
    pub unix_us: u64,
    /// Sender's system id, component id and sequence number.
    pub header: MavHeader,
    /// MAVLink 1 or 2.
    pub version: MavlinkVersion,
    /// The decoded message.
    pub message: MavMessage,
    /// The frame's bytes as received.
    pub frame: RawFrame,
}

/// A frame written to the transport.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Written {
    /// Monotonic µs just after the write returned (the frame is in the kernel's socket or
    /// tty buffer).
    pub t_us: u64,
    /// The frame's sequence number.
    pub sequence: u8,
    /// Bytes written.
    pub len: usize,
}

/// Why a send failed. The link itself reconnects; a caller just drops the message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LinkError {
    /// The transport is down (reconnecting) — nothing was written.
    #[error("link is down")]
    Down,
    /// A udpin link has not heard from any peer yet, so there is no one to reply to.
    #[error("no peer heard yet on this udpin link")]
    NoPeer,
    /// The write did not complete within the write timeout.
    #[error("write timed out")]
    Timeout,
    /// The transport refused the write.
    #[error("write failed: {0}")]
    Io(String),
}

impl From<LinkError> for crate::Error {
    fn from(e: LinkError) -> Self {
        crate::Error::Runtime(format!("MAVLink: {e}"))
    }
}

/// Transport state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkState {
    /// Opening the transport for the first time.
    Connecting,
    /// Bound and waiting: a tcpin server without a client, a udpin socket no one spoke to.
    Listening,
    /// Open; sends are written.
    Up,
    /// Lost or failed to open; reconnecting with backoff.
    Down,
}

/// A snapshot of a link's counters (all since the link was opened).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkStats {
    pub state: LinkState,
    pub bytes_rx: u64,
    pub bytes_tx: u64,
    /// Valid frames received and decoded.
    pub frames_rx: u64,
    pub frames_tx: u64,
    /// Received bytes that belonged to no valid frame.
    pub garbage_bytes: u64,
    /// Complete candidate frames whose checksum failed.
    pub crc_errors: u64,
    /// Checksum-valid frames whose payload did not decode (e.g. an enum value unknown to
    /// this dialect).
    pub decode_errors: u64,
    /// Frames refused by signing (unsigned, bad signature, replayed).
    pub signature_rejects: u64,
    /// Sends that failed (down, no peer, timeout, I/O).
    pub send_errors: u64,
    /// Successful re-connections after a loss (tcpin: clients after the first).
    pub reconnects: u64,
    /// Failed attempts to open the transport.
    pub connect_failures: u64,
    /// Monotonic µs of the last valid frame received.
    pub last_rx_us: Option<u64>,
    /// Messages a slow subscriber missed.
    pub lagged: u64,
    /// Frames kept with an enum value the dialect lacks replaced by a stand-in
    /// ([`super::lenient`]).
    pub substituted: u64,
    /// tcpin clients connected now.
    pub tcp_clients: u64,
    /// The last fault, as logged.
    pub last_error: Option<String>,
}

/// The edge between groundcam and the autopilot.
pub trait AutopilotLink: Clone + Send + Sync + 'static {
    /// Serialise `msg` as MAVLink 2 from our identity and write it. Completes once written;
    /// fails at once when the link is down (never waits for a reconnection).
    fn send(&self, msg: &MavMessage) -> impl Future<Output = Result<Written, LinkError>> + Send;
    /// A new subscription to received messages.
    fn subscribe(&self) -> Inbox;
    /// Counters and state.
    fn stats(&self) -> LinkStats;
    /// The transport state alone (cheaper than [`stats`](Self::stats)).
    fn state(&self) -> LinkState;
    /// Change our system id (a companion adopts its vehicle's).
    fn set_system_id(&self, system_id: u8);
    /// Our (system id, component id).
    fn identity(&self) -> (u8, u8);
}

/// A subscription to received messages.
pub struct Inbox {
    rx: broadcast::Receiver<Received>,
    lagged: u64,
}

impl Inbox {
    pub(crate) fn new(rx: broadcast::Receiver<Received>) -> Inbox {
        Inbox { rx, lagged: 0 }
    }

    /// The next message; `None` once the link is gone. A subscriber that fell behind skips
    /// what it missed (counted in [`Inbox::lagged`]) rather than stalling the link.
    pub async fn recv(&mut self) -> Option<Received> {
        loop {
            match self.rx.recv().await {
                Ok(m) => return Some(m),
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    if self.lagged == 0 {
                        tracing::warn!("a link subscriber fell behind and missed {n} messages");
                    }
                    self.lagged += n;
                }
                Err(broadcast::error::RecvError::Closed) => return None,
            }
        }
    }

    /// Messages this subscriber missed because it fell behind.
    pub fn lagged(&self) -> u64 {
        self.lagged
    }
}

/// A message the code under test sent through a [`FakeLink`].
#[derive(Debug, Clone)]
pub struct SentMessage {
    /// Monotonic µs of the "write".
    pub t_us: u64,
    /// The header it went out with.
    pub header: MavHeader,
    pub message: MavMessage,
    /// The encoded MAVLink 2 frame.
    pub frame: RawFrame,
}

struct FakeShared {
    clock: SharedClock,
    identity: AtomicU16,
    up: AtomicBool,
    rx: broadcast::Sender<Received>,
    sent: mpsc::UnboundedSender<SentMessage>,
    encoder: Mutex<FrameEncoder>,
    frames_tx: AtomicU64,
    frames_rx: AtomicU64,
    send_errors: AtomicU64,
    peer_encoder: Mutex<FrameEncoder>,
}

/// An in-memory [`AutopilotLink`]: messages sent are encoded for real and handed to the
/// [`FakePeer`]; messages the peer injects reach subscribers. The clock is injected.
#[derive(Clone)]
pub struct FakeLink {
    shared: Arc<FakeShared>,
}

/// The far end of a [`FakeLink`]: plays the autopilot in unit tests.
pub struct FakePeer {
    shared: Arc<FakeShared>,
    sent: mpsc::UnboundedReceiver<SentMessage>,
}

impl FakeLink {
    /// A connected pair; the link starts `Up` with identity (1, 197).
    pub fn pair(clock: SharedClock) -> (FakeLink, FakePeer) {
        let (rx, _) = broadcast::channel(1024);
        let (tx, sent) = mpsc::unbounded_channel();
        let shared = Arc::new(FakeShared {
            clock,
            identity: AtomicU16::new(u16::from_be_bytes([1, 197])),
            up: AtomicBool::new(true),
            rx,
            sent: tx,
            encoder: Mutex::new(FrameEncoder::new()),
            frames_tx: AtomicU64::new(0),
            frames_rx: AtomicU64::new(0),
            send_errors: AtomicU64::new(0),
            peer_encoder: Mutex::new(FrameEncoder::new()),
        });
        (
            FakeLink {
                shared: shared.clone(),
            },
            FakePeer { shared, sent },
        )
    }
}

impl AutopilotLink for FakeLink {
    async fn send(&self, msg: &MavMessage) -> Result<Written, LinkError> {
        let sh = &self.shared;
        if !sh.up.load(Ordering::SeqCst) {
            sh.send_errors.fetch_add(1, Ordering::Relaxed);
            return Err(LinkError::Down);
        }
        let (sys, comp) = self.identity();
        let raw = sh.encoder.lock().unwrap().encode(sys, comp, msg, false);
        let frame = RawFrame::from_v2_raw(&raw);
        let t_us = sh.clock.monotonic_us();
        sh.frames_tx.fetch_add(1, Ordering::Relaxed);
        let _ = sh.sent.send(SentMessage {
            t_us,
            header: frame.header(),
            message: msg.clone(),
            frame,
        });
        Ok(Written {
            t_us,
            sequence: raw.sequence(),
            len: frame.as_bytes().len(),
        })
    }

    fn subscribe(&self) -> Inbox {
        Inbox::new(self.shared.rx.subscribe())
    }

    fn stats(&self) -> LinkStats {
        let sh = &self.shared;
        LinkStats {
            state: if sh.up.load(Ordering::SeqCst) {
                LinkState::Up
            } else {
                LinkState::Down
            },
            bytes_rx: 0,
            bytes_tx: 0,
            frames_rx: sh.frames_rx.load(Ordering::Relaxed),
            frames_tx: sh.frames_tx.load(Ordering::Relaxed),
            garbage_bytes: 0,
            crc_errors: 0,
            decode_errors: 0,
            signature_rejects: 0,
            send_errors: sh.send_errors.load(Ordering::Relaxed),
            reconnects: 0,
            connect_failures: 0,
            last_rx_us: None,
            lagged: 0,
            substituted: 0,
            tcp_clients: 0,
            last_error: None,
        }
    }

    fn state(&self) -> LinkState {
        if self.shared.up.load(Ordering::SeqCst) {
            LinkState::Up
        } else {
            LinkState::Down
        }
    }

    fn set_system_id(&self, system_id: u8) {
        let [_, comp] = self.shared.identity.load(Ordering::Relaxed).to_be_bytes();
        self.shared
            .identity
            .store(u16::from_be_bytes([system_id, comp]), Ordering::Relaxed);
    }

    fn identity(&self) -> (u8, u8) {
        let [s, c] = self.shared.identity.load(Ordering::Relaxed).to_be_bytes();
        (s, c)
    }
}

impl FakePeer {
    /// Deliver `msg` from (`system_id`, `component_id`) to every subscriber, stamped with the
    /// clock's current time. Messages injected before anyone subscribed are lost, as on a
    /// real link.
    pub fn inject(&self, system_id: u8, component_id: u8, msg: &MavMessage) {
        let sh = &self.shared;
        let raw = sh
            .peer_encoder
            .lock()
            .unwrap()
            .encode(system_id, component_id, msg, false);
        let mut scanner = FrameScanner::new();
        scanner.push(raw.raw_bytes());
        let frame = scanner.next_frame().expect("an encoded frame scans");
        sh.frames_rx.fetch_add(1, Ordering::Relaxed);
        let _ = sh.rx.send(Received {
            t_us: sh.clock.monotonic_us(),
            unix_us: sh.clock.unix_us(),
            header: frame.header(),
            version: MavlinkVersion::V2,
            message: msg.clone(),
            frame,
        });
    }

    /// The next message the code under test sent, waiting for it.
    pub async fn next_sent(&mut self) -> Option<SentMessage> {
        self.sent.recv().await
    }

    /// Every message sent so far and not yet taken.
    pub fn drain_sent(&mut self) -> Vec<SentMessage> {
        std::iter::from_fn(|| self.sent.try_recv().ok()).collect()
    }

    /// Take the link down (`false`: sends fail with [`LinkError::Down`]) or bring it up.
    pub fn set_up(&self, up: bool) {
        self.shared.up.store(up, Ordering::SeqCst);
    }
}

#[cfg(test)]
mod tests {
    use super::super::apm;
    use super::*;
    use crate::clock::ManualClock;

    fn hb() -> MavMessage {
        MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
            mavtype: apm::MavType::MAV_TYPE_QUADROTOR,
            autopilot: apm::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: apm::MavModeFlag::empty(),
            ..Default::default()
        })
    }

    #[tokio::test]
    async fn fake_link_carries_both_ways_with_the_injected_clock() {
        let clock = ManualClock::new(1_000, 0);
        let (link, mut peer) = FakeLink::pair(Arc::new(clock.clone()));
        let mut inbox = link.subscribe();
        peer.inject(1, 1, &hb());
        let r = inbox.recv().await.unwrap();
        assert_eq!(r.t_us, 1_000);
        assert_eq!(r.header.system_id, 1);
        assert_eq!(r.message, hb());
        assert_eq!(r.frame.decode().unwrap(), hb());

        clock.advance_us(500);
        link.set_system_id(7);
        let w = link.send(&hb()).await.unwrap();
        assert_eq!(w.t_us, 1_500);
        let s = peer.next_sent().await.unwrap();
        assert_eq!(s.header.system_id, 7);
        assert_eq!(s.header.component_id, 197);
        assert_eq!(s.frame.decode().unwrap(), hb());

        peer.set_up(false);
        assert_eq!(link.send(&hb()).await, Err(LinkError::Down));
        assert_eq!(link.stats().state, LinkState::Down);
        assert_eq!(link.stats().send_errors, 1);
    }

    #[tokio::test]
    async fn injected_sequence_numbers_advance() {
        let (link, peer) = FakeLink::pair(Arc::new(ManualClock::default()));
        let mut inbox = link.subscribe();
        peer.inject(1, 1, &hb());
        peer.inject(1, 1, &hb());
        let a = inbox.recv().await.unwrap().header.sequence;
        let b = inbox.recv().await.unwrap().header.sequence;
        assert_eq!(b, a.wrapping_add(1));
    }
}
