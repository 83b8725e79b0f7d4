//! The real autopilot link: a tokio task that owns the transport, reconnects it, scans the
//! byte stream for frames and fans received messages out; sends write straight to the socket.
//!
//! ```text
//!  MavLink::open(url) ──spawns──▶ supervisor task: open transport ─▶ read ─▶ FrameScanner
//!        │                           ▲   │ lost: Down, backoff, reopen      │ verify (signing)
//!        │ send(msg): encode, sign,  │   ▼                                  ▼ decode
//!        └──── write under a lock ───┘ writer slot (None while down)   broadcast<Received>
//! ```
//!
//! `send` never waits for a reconnection: while the transport is down it fails at once with
//! [`LinkError::Down`]. The stats (bytes, frames, garbage, CRC errors, reconnects...) are
//! atomics readable at any time; the state is a `watch` so callers can wait for changes.
//! The supervisor task and the transports it serves — with the autopilot's peer kept on
//! `tcpin` and `udpin` whoever else connects — are in [`servers`].

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU16, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncWrite, AsyncWriteExt};
use tokio::net::UdpSocket;
use tokio::sync::{broadcast, watch};

use super::apm::MavMessage;
use super::edge::{AutopilotLink, Inbox, LinkError, LinkState, LinkStats, Received, Written};
use super::framing::{FrameEncoder, RawFrame, ScanCounters};
use super::settings::LinkSettings;
use super::signing::{Rejection, Signer, SigningKey};
use super::url::LinkUrl;
use crate::check::AutoOr;
use crate::clock::SharedClock;

#[path = "servers.rs"]
mod servers;

/// How to open and run a link.
#[derive(Debug, Clone)]
pub struct LinkOptions {
    /// Where to connect.
    pub url: LinkUrl,
    /// Our system id (changeable later with [`AutopilotLink::set_system_id`]).
    pub system_id: u8,
    /// Our component id.
    pub component_id: u8,
    /// MAVLink 2 signing, if wanted.
    pub signing: Option<SigningOptions>,
    /// First reconnection delay.
    pub reconnect_initial: Duration,
    /// Longest reconnection delay.
    pub reconnect_max: Duration,
    /// Longest a single write may take.
    pub write_timeout: Duration,
    /// Received messages buffered per subscriber before the slowest one loses some.
    pub rx_capacity: usize,
    /// The autopilot's system id (`link.target_system`; None: the first vehicle autopilot
    /// heard). On tcpin/udpin its peer keeps our frames whoever else connects.
    pub target_system: Option<u8>,
}

/// MAVLink 2 signing parameters.
#[derive(Debug, Clone)]
pub struct SigningOptions {
    /// The shared secret.
    pub key: SigningKey,
    /// Link id on our frames.
    pub link_id: u8,
    /// Accept unsigned / MAVLink 1 frames too.
    pub accept_unsigned: bool,
}

impl LinkOptions {
    /// Options for `url` with every other value at its default (system id 1, component 197).
    pub fn new(url: LinkUrl) -> LinkOptions {
        LinkOptions::from_settings(url, &LinkSettings::default())
            .expect("default link settings name no key file")
    }

    /// Options from the `[link]` settings (reads the signing key file if one is named).
    pub fn from_settings(url: LinkUrl, s: &LinkSettings) -> crate::Result<LinkOptions> {
        let signing = if s.signing_key_file.is_empty() {
            None
        } else {
            Some(SigningOptions {
                key: SigningKey::load(std::path::Path::new(&s.signing_key_file))?,
                link_id: s.signing_link_id,
                accept_unsigned: s.signing_accept_unsigned,
            })
        };
        Ok(LinkOptions {
            url,
            system_id: match s.system_id {
                AutoOr::Value(v) => v,
                AutoOr::Auto => 1,
            },
            component_id: s.component_id,
            signing,
            reconnect_initial: Duration::from_secs_f64(s.reconnect_initial_s),
            reconnect_max: Duration::from_secs_f64(s.reconnect_max_s),
            write_timeout: Duration::from_secs_f64(s.write_timeout_ms / 1000.0),
            rx_capacity: 1024,
            target_system: match s.target_system {
                AutoOr::Value(v) => Some(v),
                AutoOr::Auto => None,
            },
        })
    }
}

#[derive(Default)]
struct Counters {
    bytes_rx: AtomicU64,
    bytes_tx: AtomicU64,
    frames_rx: AtomicU64,
    frames_tx: AtomicU64,
    garbage_bytes: AtomicU64,
    crc_errors: AtomicU64,
    decode_errors: AtomicU64,
    signature_rejects: AtomicU64,
    send_errors: AtomicU64,
    reconnects: AtomicU64,
    connect_failures: AtomicU64,
    last_rx_us: AtomicU64,
    lagged: AtomicU64,
    substituted: AtomicU64,
    tcp_clients: AtomicU64,
}

enum Sink {
    Stream(Box<dyn AsyncWrite + Send + Unpin>),
    /// The write half of the tcpin client our frames go to ([`servers`]).
    Tcp(tokio::net::tcp::OwnedWriteHalf),
    Udp {
        socket: Arc<UdpSocket>,
        /// `Some` for udpout; `None` for udpin (reply to the last peer heard).
        fixed: Option<SocketAddr>,
    },
}

struct WriterSlot {
    sink: Option<Sink>,
    encoder: FrameEncoder,
}

pub(crate) struct Shared {
    url: LinkUrl,
    clock: SharedClock,
    identity: AtomicU16,
    writer: tokio::sync::Mutex<WriterSlot>,
    signer: Option<Mutex<Signer>>,
    udp_peer: Mutex<Option<SocketAddr>>,
    local_addr: Mutex<Option<SocketAddr>>,
    counters: Counters,
    state: watch::Sender<LinkState>,
    last_error: Mutex<Option<String>>,
    rx: broadcast::Sender<Received>,
    write_timeout: Duration,
    /// The autopilot system whose HEARTBEAT marks the autopilot's peer: `link.target_system`
    /// when configured, else the first vehicle autopilot heard; u16::MAX while none.
    autopilot_system: AtomicU16,
    /// The autopilot's address on a tcpin/udpin link, once identified.
    autopilot_peer: Mutex<Option<String>>,
}

/// What [`Shared::deliver`] did with a frame.
enum Delivery {
    /// Refused by signing, or not decodable.
    Refused,
    /// Handed to subscribers; `autopilot`: it is the target autopilot's HEARTBEAT.
    Delivered { autopilot: bool },
}

struct TaskGuard(tokio::task::JoinHandle<()>);

impl Drop for TaskGuard {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// A MAVLink link over serial, UDP or TCP. Cheap to clone; the I/O task stops when the last
/// clone is dropped.
#[derive(Clone)]
pub struct MavLink {
    shared: Arc<Shared>,
    _task: Arc<TaskGuard>,
}

impl std::fmt::Debug for MavLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MavLink")
            .field("url", &self.shared.url.to_string())
            .field("state", &*self.shared.state.borrow())
            .finish()
    }
}

impl MavLink {
    /// Start the link's I/O task (must be called inside a tokio runtime). Returns at once;
    /// the transport is opened, and reopened after losses, in the background.
    pub fn open(opts: LinkOptions, clock: SharedClock) -> MavLink {
        let (state, _) = watch::channel(LinkState::Connecting);
        let (rx, _) = broadcast::channel(opts.rx_capacity.max(16));
        let shared = Arc::new(Shared {
            url: opts.url.clone(),
            clock,
            identity: AtomicU16::new(u16::from_be_bytes([opts.system_id, opts.component_id])),
            writer: tokio::sync::Mutex::new(WriterSlot {
                sink: None,
                encoder: FrameEncoder::new(),
            }),
            signer: opts
                .signing
                .as_ref()
                .map(|s| Mutex::new(Signer::new(s.key.clone(), s.link_id, s.accept_unsigned))),
            udp_peer: Mutex::new(None),
            local_addr: Mutex::new(None),
            counters: Counters::default(),
            state,
            last_error: Mutex::new(None),
            rx,
            write_timeout: opts.write_timeout,
            autopilot_system: AtomicU16::new(opts.target_system.map_or(u16::MAX, u16::from)),
            autopilot_peer: Mutex::new(None),
        });
        let task = tokio::spawn(servers::supervise(shared.clone(), opts));
        MavLink {
            shared,
            _task: Arc::new(TaskGuard(task)),
        }
    }

    /// The URL this link serves.
    pub fn url(&self) -> &LinkUrl {
        &self.shared.url
    }

    /// A receiver of link-state changes (for waiting on `Up`/`Down` without polling).
    pub fn watch_state(&self) -> watch::Receiver<LinkState> {
        self.shared.state.subscribe()
    }

    /// The local address of a udpin/udpout socket or tcpin listener once bound (useful with
    /// port 0: the OS picks a free port).
    pub fn local_addr(&self) -> Option<SocketAddr> {
        *self.shared.local_addr.lock().unwrap()
    }

    /// The address replies go to on a udpin link (the autopilot's once heard, before that
    /// the last peer that sent a valid frame), if any.
    pub fn udp_peer(&self) -> Option<SocketAddr> {
        *self.shared.udp_peer.lock().unwrap()
    }

    /// The autopilot's address on a tcpin/udpin link, once its HEARTBEAT was heard there.
    pub fn autopilot_peer(&self) -> Option<String> {
        self.shared.autopilot_peer.lock().unwrap().clone()
    }
}

impl AutopilotLink for MavLink {
    async fn send(&self, msg: &MavMessage) -> Result<Written, LinkError> {
        let sh = &self.shared;
        let result = send_frame(sh, msg).await;
        if result.is_err() {
            sh.counters.send_errors.fetch_add(1, Ordering::Relaxed);
        }
        result
    }

    fn subscribe(&self) -> Inbox {
        Inbox::new(self.shared.rx.subscribe())
    }

    fn stats(&self) -> LinkStats {
        let c = &self.shared.counters;
        let r = |a: &AtomicU64| a.load(Ordering::Relaxed);
        LinkStats {
            state: *self.shared.state.borrow(),
            bytes_rx: r(&c.bytes_rx),
            bytes_tx: r(&c.bytes_tx),
            frames_rx: r(&c.frames_rx),
            frames_tx: r(&c.frames_tx),
            garbage_bytes: r(&c.garbage_bytes),
            crc_errors: r(&c.crc_errors),
            decode_errors: r(&c.decode_errors),
            signature_rejects: r(&c.signature_rejects),
            send_errors: r(&c.send_errors),
            reconnects: r(&c.reconnects),
            connect_failures: r(&c.connect_failures),
            last_rx_us: Some(r(&c.last_rx_us)).filter(|&t| t > 0),
            lagged: r(&c.lagged),
            substituted: r(&c.substituted),
            tcp_clients: r(&c.tcp_clients),
            last_error: self.shared.last_error.lock().unwrap().clone(),
        }
    }

    fn state(&self) -> LinkState {
        *self.shared.state.borrow()
    }

    fn set_system_id(&self, system_id: u8) {
        let [_, comp] = self.shared.identity.load(Ordering::Relaxed).to_be_bytes();
        self.shared
            .identity
            .store(u16::from_be_bytes([system_id, comp]), Ordering::Relaxed);
    }

    fn identity(&self) -> (u8, u8) {
        let [sys, comp] = self.shared.identity.load(Ordering::Relaxed).to_be_bytes();
        (sys, comp)
    }
}

async fn send_frame(sh: &Shared, msg: &MavMessage) -> Result<Written, LinkError> {
    let mut slot = sh.writer.lock().await;
    let slot = &mut *slot;
    let Some(sink) = slot.sink.as_mut() else {
        return Err(LinkError::Down);
    };
    let peer = match sink {
        Sink::Udp { fixed: Some(a), .. } => Some(*a),
        Sink::Udp { fixed: None, .. } => {
            Some(sh.udp_peer.lock().unwrap().ok_or(LinkError::NoPeer)?)
        }
        Sink::Stream(_) | Sink::Tcp(_) => None,
    };
    let [sys, comp] = sh.identity.load(Ordering::Relaxed).to_be_bytes();
    let mut raw = slot.encoder.encode(sys, comp, msg, sh.signer.is_some());
    if let Some(signer) = &sh.signer {
        signer.lock().unwrap().sign(&mut raw, sh.clock.unix_us());
    }
    let bytes = raw.raw_bytes();
    let write = async {
        match sink {
            Sink::Stream(w) => w.write_all(bytes).await,
            Sink::Tcp(w) => w.write_all(bytes).await,
            Sink::Udp { socket, .. } => {
                let peer = peer.expect("udp sinks have a peer");
                socket.send_to(bytes, peer).await.map(|_| ())
            }
        }
    };
    match tokio::time::timeout(sh.write_timeout, write).await {
        Err(_) => return Err(LinkError::Timeout),
        Ok(Err(e)) => return Err(LinkError::Io(e.to_string())),
        Ok(Ok(())) => {}
    }
    let t_us = sh.clock.monotonic_us();
    sh.counters.frames_tx.fetch_add(1, Ordering::Relaxed);
    sh.counters
        .bytes_tx
        .fetch_add(bytes.len() as u64, Ordering::Relaxed);
    Ok(Written {
        t_us,
        sequence: raw.sequence(),
        len: bytes.len(),
    })
}

impl Shared {
    fn set_state(&self, s: LinkState) {
        self.state.send_if_modified(|cur| {
            let changed = *cur != s;
            *cur = s;
            changed
        });
    }

    fn set_error(&self, msg: String) {
        *self.last_error.lock().unwrap() = Some(msg);
    }

    /// Add a scanner's counter increments since `prev` to the link totals.
    fn account(&self, now: ScanCounters, prev: &mut ScanCounters) {
        let c = &self.counters;
        c.bytes_rx
            .fetch_add(now.bytes - prev.bytes, Ordering::Relaxed);
        c.garbage_bytes
            .fetch_add(now.garbage_bytes - prev.garbage_bytes, Ordering::Relaxed);
        c.crc_errors
            .fetch_add(now.crc_errors - prev.crc_errors, Ordering::Relaxed);
        *prev = now;
    }

    /// Whether `message` from system `sys` is the target autopilot's HEARTBEAT (locking onto
    /// the first vehicle autopilot heard when no target is configured).
    fn is_autopilot_heartbeat(&self, sys: u32, message: &MavMessage) -> bool {
        let MavMessage::HEARTBEAT(hb) = message else {
            return false;
        };
        if sys > 255 || !super::autopilot::is_vehicle_autopilot(hb) {
            return false;
        }
        let locked = self.autopilot_system.compare_exchange(
            u16::MAX,
            sys as u16,
            Ordering::SeqCst,
            Ordering::SeqCst,
        );
        match locked {
            Ok(_) => true,
            Err(current) => current == sys as u16,
        }
    }

    /// Verify and decode one frame and hand it to subscribers.
    fn deliver(&self, frame: RawFrame) -> Delivery {
        let unix_us = self.clock.unix_us();
        if let Some(signer) = &self.signer {
            if let Err(why) = signer.lock().unwrap().verify(&frame, unix_us) {
                let n = self
                    .counters
                    .signature_rejects
                    .fetch_add(1, Ordering::Relaxed);
                if n == 0 || why != Rejection::Unsigned && n.is_power_of_two() {
                    tracing::warn!(
                        "{}: refused a frame (msg id {}, system {}): {:?} (signing is on)",
                        self.url,
                        frame.message_id(),
                        frame.header().system_id,
                        why
                    );
                }
                return Delivery::Refused;
            }
        }
        let message = match frame.decode_lenient() {
            Ok((m, None)) => m,
            Ok((m, Some(sub))) => {
                let n = self.counters.substituted.fetch_add(1, Ordering::Relaxed);
                if n == 0 {
                    tracing::warn!(
                        "{}: {sub} (system {}); such frames are kept and counted",
                        self.url,
                        frame.header().system_id
                    );
                }
                m
            }
            Err(e) => {
                let n = self.counters.decode_errors.fetch_add(1, Ordering::Relaxed);
                if n == 0 {
                    tracing::warn!(
                        "{}: undecodable frame (msg id {}): {e}; such frames are counted",
                        self.url,
                        frame.message_id()
                    );
                }
                return Delivery::Refused;
            }
        };
        let autopilot = self.is_autopilot_heartbeat(frame.header().system_id, &message);
        let t_us = self.clock.monotonic_us();
        self.counters.frames_rx.fetch_add(1, Ordering::Relaxed);
        self.counters.last_rx_us.store(t_us, Ordering::Relaxed);
        // No subscriber is not an error: messages are simply not kept.
        let _ = self.rx.send(Received {
            t_us,
            unix_us,
            header: frame.header(),
            version: frame.version(),
            message,
            frame,
        });
        Delivery::Delivered { autopilot }
    }
}
