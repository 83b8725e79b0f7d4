//! The I/O task of a [`super::MavLink`]: opening each transport, reconnecting it with
//! backoff, reading it into frames. The inbound transports — a `tcpin` listener and a `udpin`
//! socket — can hear more than one peer: the autopilot, and also a ground station, a port
//! scanner or a client sending junk.
//!
//! Both keep **the autopilot**: the peer whose HEARTBEAT is the target system's (the
//! configured `link.target_system`, else the first vehicle autopilot heard, by the same rule
//! as the session's target choice). Until one is heard, the newest TCP client / the last UDP
//! sender that sent a valid frame gets our frames, as before.
//!
//! - **tcpin**: every client is served (read, its frames delivered) for as long as it stays
//!   connected; our frames go to the autopilot's connection only. A client that connects,
//!   closes, or sends garbage never takes its place. The autopilot's place passes to another
//!   connection only when that one sends the target's HEARTBEAT (a vehicle that rebooted may
//!   not have closed its old socket, which is then dropped). When the autopilot's connection
//!   ends, nothing is sent until a client connects again. At most [`MAX_TCP_CLIENTS`] are
//!   served: a new one beyond that replaces the oldest that is not the autopilot.
//! - **udpin**: replies go to the address the target's heartbeats come from; a ground
//!   station's heartbeats on the same port do not move them.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::Arc;

use tokio::net::tcp::OwnedWriteHalf;
use tokio::net::{TcpListener, UdpSocket};
use tokio::sync::mpsc;

use tokio::io::{AsyncRead, AsyncReadExt};

use super::{Delivery, LinkOptions, Shared, Sink};
use crate::link::edge::LinkState;
use crate::link::framing::{FrameScanner, ScanCounters};
use crate::link::transport::{self, Backoff, StreamHalves};
use crate::link::url::LinkUrl;

/// Most TCP clients served at once.
pub const MAX_TCP_CLIENTS: usize = 8;

/// What a client's reader task reports to the listener.
pub(super) enum ClientEvent {
    /// The client sent the target autopilot's HEARTBEAT.
    Autopilot(u64),
    /// The client's connection ended.
    Closed(u64, String),
}

struct Client {
    peer: SocketAddr,
    /// Our write half while another client is the write target (`None` while it is).
    writer: Option<OwnedWriteHalf>,
    reader: tokio::task::JoinHandle<()>,
}

impl Drop for Client {
    fn drop(&mut self) {
        self.reader.abort();
    }
}

/// The listener's state: the clients, which one our frames go to, which is the autopilot.
struct Clients {
    map: BTreeMap<u64, Client>,
    /// The client whose write half is installed as the sink.
    target: Option<u64>,
    autopilot: Option<u64>,
    /// Whether a write target ever existed (a later one counts as a reconnection).
    had_target: bool,
}

impl Clients {
    /// Make `id` the write target: its write half goes into the sink, the previous target's
    /// comes back to it.
    async fn retarget(&mut self, sh: &Shared, id: u64) {
        if self.target == Some(id) {
            return;
        }
        let Some(w) = self.map.get_mut(&id).and_then(|c| c.writer.take()) else {
            return;
        };
        let old = sh.writer.lock().await.sink.replace(Sink::Tcp(w));
        if let (Some(prev), Some(Sink::Tcp(w))) = (self.target, old) {
            if let Some(c) = self.map.get_mut(&prev) {
                c.writer = Some(w);
            }
        }
        if self.had_target {
            sh.counters.reconnects.fetch_add(1, Ordering::Relaxed);
        }
        self.had_target = true;
        self.target = Some(id);
        sh.set_state(LinkState::Up);
    }

    /// Forget client `id`. If it was the write target: when it was the autopilot, the link
    /// waits for a new connection (the others did not prove to be the vehicle); before an
    /// autopilot is known, the newest remaining client becomes the target.
    async fn remove(&mut self, sh: &Shared, id: u64) {
        let Some(c) = self.map.remove(&id) else {
            return;
        };
        // Counted before the state changes, so a caller woken by the state sees the count.
        sh.counters
            .tcp_clients
            .store(self.map.len() as u64, Ordering::Relaxed);
        let was_autopilot = self.autopilot == Some(id);
        if was_autopilot {
            self.autopilot = None;
            *sh.autopilot_peer.lock().unwrap() = None;
        }
        if self.target == Some(id) {
            self.target = None;
            uninstall(sh).await;
            let next = (!was_autopilot)
                .then(|| self.map.keys().next_back().copied())
                .flatten();
            if let Some(next) = next {
                self.retarget(sh, next).await;
            } else {
                sh.set_state(LinkState::Listening);
            }
        }
        drop(c);
    }
}

/// Serve a tcpin listener until accepting fails.
pub(super) async fn serve_tcp_listener(sh: &Arc<Shared>, listener: TcpListener) -> String {
    let (events, mut rx) = mpsc::unbounded_channel::<ClientEvent>();
    let mut clients = Clients {
        map: BTreeMap::new(),
        target: None,
        autopilot: None,
        had_target: false,
    };
    let mut next_id = 0u64;
    loop {
        tokio::select! {
            accepted = listener.accept() => {
                let (stream, peer) = match accepted {
                    Ok(x) => x,
                    Err(e) => {
                        let ids: Vec<u64> = clients.map.keys().copied().collect();
                        for id in ids {
                            clients.remove(sh, id).await;
                        }
                        return format!("accept failed: {e}");
                    }
                };
                let _ = stream.set_nodelay(true);
                if clients.map.len() >= MAX_TCP_CLIENTS {
                    let oldest = clients.map.keys().copied().find(|&id| Some(id) != clients.autopilot);
                    if let Some(old) = oldest {
                        tracing::info!("{}: {} clients: dropping the oldest", sh.url, clients.map.len());
                        clients.remove(sh, old).await;
                    }
                }
                let id = next_id;
                next_id += 1;
                let (r, w) = stream.into_split();
                let (shared, tx) = (sh.clone(), events.clone());
                let reader = tokio::spawn(async move {
                    let cause = read_stream(&shared, Box::new(r), Some((id, &tx))).await;
                    let _ = tx.send(ClientEvent::Closed(id, cause));
                });
                clients.map.insert(id, Client { peer, writer: Some(w), reader });
                sh.counters.tcp_clients.store(clients.map.len() as u64, Ordering::Relaxed);
                tracing::info!("{}: client {peer} connected", sh.url);
                // Until an autopilot is known the newest client gets our frames (a vehicle
                // that rebooted may not have closed its old socket).
                if clients.autopilot.is_none() {
                    clients.retarget(sh, id).await;
                }
            }
            Some(ev) = rx.recv() => match ev {
                ClientEvent::Autopilot(id) => {
                    if clients.autopilot == Some(id) || !clients.map.contains_key(&id) {
                        continue;
                    }
                    let peer = clients.map[&id].peer;
                    let old = clients.autopilot.replace(id);
                    clients.retarget(sh, id).await;
                    *sh.autopilot_peer.lock().unwrap() = Some(peer.to_string());
                    if let Some(old) = old {
                        tracing::info!("{}: the autopilot is now at {peer}; dropping its old connection", sh.url);
                        clients.remove(sh, old).await;
                    } else {
                        tracing::info!("{}: the autopilot is the client at {peer}", sh.url);
                    }
                }
                ClientEvent::Closed(id, cause) => {
                    if let Some(c) = clients.map.get(&id) {
                        let msg = format!("client {}: {cause}", c.peer);
                        if clients.target == Some(id) {
                            link_lost(sh, &msg);
                        } else {
                            tracing::info!("{}: {msg}", sh.url);
                        }
                    }
                    clients.remove(sh, id).await;
                }
            },
        }
    }
}

/// Serve a udpin socket (`fixed` = None) or a udpout one until receiving keeps failing.
pub(super) async fn serve_udp(sh: &Shared, socket: UdpSocket, fixed: Option<SocketAddr>) -> String {
    let socket = Arc::new(socket);
    *sh.local_addr.lock().unwrap() = socket.local_addr().ok();
    install(
        sh,
        Sink::Udp {
            socket: socket.clone(),
            fixed,
        },
    )
    .await;
    sh.set_state(if fixed.is_some() {
        LinkState::Up
    } else {
        LinkState::Listening
    });
    tracing::info!(
        "{}: bound to {}",
        sh.url,
        socket
            .local_addr()
            .map(|a| a.to_string())
            .unwrap_or_default()
    );
    let mut scanner = FrameScanner::new();
    let mut prev = ScanCounters::default();
    let mut buf = vec![0u8; 65536];
    let mut consecutive_errors = 0u32;
    let mut autopilot_at: Option<SocketAddr> = None;
    loop {
        let (n, from) = match socket.recv_from(&mut buf).await {
            Ok(x) => x,
            // ICMP "port unreachable" surfaces here on some systems: not fatal for UDP.
            Err(e) if consecutive_errors < 100 => {
                consecutive_errors += 1;
                tracing::debug!("{}: receive error: {e}", sh.url);
                continue;
            }
            Err(e) => {
                uninstall(sh).await;
                return format!("receive keeps failing: {e}");
            }
        };
        consecutive_errors = 0;
        scanner.push(&buf[..n]);
        let (mut valid, mut autopilot) = (false, false);
        while let Some(frame) = scanner.next_frame() {
            match sh.deliver(frame) {
                Delivery::Refused => {}
                Delivery::Delivered { autopilot: a } => {
                    valid = true;
                    autopilot |= a;
                }
            }
        }
        scanner.discard_partial();
        sh.account(scanner.counters(), &mut prev);
        if fixed.is_some() || !valid {
            continue;
        }
        // Replies follow the autopilot; before it is heard, any peer that sent a valid frame.
        let moved = autopilot && autopilot_at != Some(from);
        if moved {
            tracing::info!("{}: the autopilot is at {from}", sh.url);
            autopilot_at = Some(from);
        }
        let reply_to = autopilot_at.unwrap_or(from);
        let mut peer = sh.udp_peer.lock().unwrap();
        if *peer != Some(reply_to) {
            tracing::info!("{}: replying to {reply_to}", sh.url);
            *peer = Some(reply_to);
            drop(peer);
            sh.set_state(LinkState::Up);
        }
        // Published after the reply address, so whoever sees it sees the address too.
        if moved {
            *sh.autopilot_peer.lock().unwrap() = Some(from.to_string());
        }
    }
}

pub(super) async fn supervise(sh: Arc<Shared>, opts: LinkOptions) {
    let mut backoff = Backoff::new(opts.reconnect_initial, opts.reconnect_max);
    match opts.url.clone() {
        LinkUrl::UdpIn(hp) | LinkUrl::UdpOut(hp) => {
            let inbound = matches!(opts.url, LinkUrl::UdpIn(_));
            loop {
                match transport::open_udp(&hp, inbound).await {
                    Ok((socket, fixed)) => {
                        let cause = serve_udp(&sh, socket, fixed).await;
                        link_lost(&sh, &cause);
                    }
                    Err(e) => connect_failed(&sh, &e, &backoff),
                }
                tokio::time::sleep(backoff.next_delay()).await;
            }
        }
        LinkUrl::TcpIn(hp) => loop {
            match transport::bind_tcp(&hp).await {
                Ok(listener) => {
                    *sh.local_addr.lock().unwrap() = listener.local_addr().ok();
                    sh.set_state(LinkState::Listening);
                    tracing::info!("{}: listening", sh.url);
                    let cause = serve_tcp_listener(&sh, listener).await;
                    link_lost(&sh, &cause);
                }
                Err(e) => connect_failed(&sh, &e, &backoff),
            }
            tokio::time::sleep(backoff.next_delay()).await;
        },
        url @ (LinkUrl::TcpOut(_) | LinkUrl::Serial { .. }) => {
            let mut ever_up = false;
            loop {
                match transport::open_stream(&url).await {
                    Ok(halves) => {
                        backoff.reset();
                        if ever_up {
                            sh.counters.reconnects.fetch_add(1, Ordering::Relaxed);
                        }
                        ever_up = true;
                        let cause = serve_stream(&sh, halves).await;
                        link_lost(&sh, &cause);
                    }
                    Err(e) => connect_failed(&sh, &e, &backoff),
                }
                tokio::time::sleep(backoff.next_delay()).await;
            }
        }
    }
}

fn connect_failed(sh: &Shared, e: &str, backoff: &Backoff) {
    let n = sh.counters.connect_failures.fetch_add(1, Ordering::Relaxed);
    let first_of_run = backoff.attempts() == 0;
    let msg = format!("{}: cannot open: {e}", sh.url);
    if first_of_run || n == 0 {
        tracing::warn!("{msg}; retrying with backoff");
    } else {
        tracing::debug!("{msg}");
    }
    sh.set_error(msg);
    sh.set_state(LinkState::Down);
}

fn link_lost(sh: &Shared, cause: &str) {
    let msg = format!("{}: link lost: {cause}", sh.url);
    tracing::warn!("{msg}; reconnecting");
    sh.set_error(msg);
    sh.set_state(LinkState::Down);
}

async fn install(sh: &Shared, sink: Sink) {
    sh.writer.lock().await.sink = Some(sink);
}

async fn uninstall(sh: &Shared) {
    sh.writer.lock().await.sink = None;
}

async fn serve_stream(sh: &Shared, halves: StreamHalves) -> String {
    let StreamHalves { reader, writer } = halves;
    install(sh, Sink::Stream(writer)).await;
    sh.set_state(LinkState::Up);
    tracing::info!("{}: connected", sh.url);
    let cause = read_stream(sh, reader, None).await;
    uninstall(sh).await;
    cause
}

/// Read a byte stream until it ends; a tcpin `client` (its id and the listener's event
/// channel) reports each target-autopilot HEARTBEAT it carries.
async fn read_stream(
    sh: &Shared,
    mut reader: Box<dyn AsyncRead + Send + Unpin>,
    client: Option<(u64, &mpsc::UnboundedSender<ClientEvent>)>,
) -> String {
    let mut scanner = FrameScanner::new();
    let mut prev = ScanCounters::default();
    let mut buf = vec![0u8; 4096];
    loop {
        match reader.read(&mut buf).await {
            Ok(0) => return "closed by the peer".into(),
            Ok(n) => {
                scanner.push(&buf[..n]);
                while let Some(frame) = scanner.next_frame() {
                    let delivery = sh.deliver(frame);
                    if let (Delivery::Delivered { autopilot: true }, Some((id, tx))) =
                        (delivery, client)
                    {
                        // Every one (1 Hz): the listener decides whether it moves anything.
                        let _ = tx.send(ClientEvent::Autopilot(id));
                    }
                }
                sh.account(scanner.counters(), &mut prev);
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return format!("read failed: {e}"),
        }
    }
}
