//! The I/O edge of SITL: runs a [`SimVehicle`] (the simulated autopilot or a tlog replay) on
//! a real socket, paced by an injected clock, and records everything that crosses it.
//!
//! ```text
//!  clock ──now──▶ vehicle.poll(now) ──frames──▶ socket ──▶ bridge (src/link MavLink)
//!                 vehicle.receive(now, frame) ◀── FrameScanner ◀── socket ◀── bridge
//!                         └────── every frame sent and received ──▶ tlog file + memory
//! ```
//!
//! Transports, named by the peer's own end (the bridge takes the opposite one):
//! `udpin:HOST:PORT` binds and answers whoever spoke last (bridge: `udpout:` to it);
//! `udpout:HOST:PORT` sends there from an ephemeral port (bridge: `udpin:` on it);
//! `tcpin:HOST:PORT` listens, the newest client wins (bridge: `tcpout:`, as with ArduPilot
//! SITL's port 5760); `tcpout:HOST:PORT` connects and reconnects (bridge: `tcpin:`).
//!
//! Pacing: vehicle time is `clock.monotonic_us() − start`. The peer sleeps until the next
//! frame is due, at most [`MAX_IDLE`] (so a [`crate::clock::ManualClock`] moved by a test is
//! noticed even without [`SitlPeer::wake`]). Frame contents depend only on their due times,
//! so a run is deterministic given the seed whatever the scheduling; what the bridge sends,
//! and so the answers, depend on when it sends.
//!
//! A frame due while there is no one to send it to (a udpin or tcpin peer nobody has
//! contacted yet) is dropped and counted, not recorded: records hold what crossed the socket.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use mavlink::{MavHeader, MavlinkVersion};
use tokio::sync::{watch, Notify};

use super::vehicle::{Outgoing, ReceivedVision, SimVehicle};
use crate::clock::SharedClock;
use crate::error::{Error, Result};
use crate::link::apm::MavMessage;
use crate::link::framing::FrameScanner;
use crate::link::url::LinkUrl;
use crate::telemetry::TlogWriter;

/// Longest the peer waits without looking at the clock.
pub const MAX_IDLE: Duration = Duration::from_millis(20);

/// How to run a peer.
#[derive(Debug, Clone)]
pub struct PeerOptions {
    /// The peer's own end of the link (udpin, udpout, tcpin, tcpout).
    pub url: LinkUrl,
    /// Record every frame sent and received in this tlog (UNIX µs stamps from the clock).
    pub tlog: Option<PathBuf>,
    /// Keep every frame sent and received in memory too ([`SitlPeer::frames`]).
    pub keep_frames: bool,
    /// Monotonic clock reading that is vehicle time 0; `None`: when the peer starts.
    pub start_at_us: Option<u64>,
}

impl PeerOptions {
    /// Options for `url`, keeping frames in memory, no tlog.
    pub fn new(url: LinkUrl) -> PeerOptions {
        PeerOptions {
            url,
            tlog: None,
            keep_frames: true,
            start_at_us: None,
        }
    }
}

/// Which way a frame went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// From the vehicle to the bridge.
    Sent,
    /// From the bridge to the vehicle.
    Received,
}

/// A frame that crossed the socket.
#[derive(Debug, Clone)]
pub struct PeerFrame {
    /// Vehicle µs when it was written or read.
    pub t_us: u64,
    /// For sent frames: the vehicle µs it was due (its content's time).
    pub due_us: Option<u64>,
    /// UNIX µs from the clock (the tlog stamp).
    pub unix_us: u64,
    pub direction: Direction,
    pub header: MavHeader,
    pub version: MavlinkVersion,
    pub message: MavMessage,
}

/// Counters of a peer.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PeerStats {
    pub frames_sent: u64,
    pub bytes_sent: u64,
    pub frames_received: u64,
    pub bytes_received: u64,
    /// Received bytes that were no valid frame.
    pub garbage_bytes: u64,
    pub crc_errors: u64,
    /// Valid frames whose payload did not decode.
    pub decode_errors: u64,
    /// Frames due while nobody was there to send them to.
    pub unsent_no_peer: u64,
    /// Writes that failed.
    pub send_errors: u64,
    /// TCP connections accepted or made.
    pub connections: u64,
    /// Largest lateness of a frame (written − due), µs.
    pub max_late_us: u64,
}

#[derive(Debug, Clone, Copy, Default)]
struct Progress {
    /// Everything due at or before this vehicle µs has been handled (`None`: not started).
    emitted_until_us: Option<u64>,
    finished: bool,
    stopped: bool,
}

struct Shared<V> {
    vehicle: Mutex<V>,
    clock: SharedClock,
    start_us: u64,
    wake: Notify,
    stop: Notify,
    progress: watch::Sender<Progress>,
    stats: Mutex<PeerStats>,
    frames: Mutex<Vec<PeerFrame>>,
    keep_frames: bool,
}

impl<V> Shared<V> {
    fn now_us(&self) -> u64 {
        self.clock.monotonic_us().saturating_sub(self.start_us)
    }
}

/// What a stopped peer hands back.
pub struct PeerReport<V> {
    /// The vehicle, with what it recorded of the bridge.
    pub vehicle: V,
    pub stats: PeerStats,
    /// Every frame sent and received (empty unless `keep_frames`).
    pub frames: Vec<PeerFrame>,
    /// Monotonic clock reading of vehicle time 0.
    pub start_monotonic_us: u64,
}

/// A vehicle running on a socket. Dropping it stops it (without the final tlog flush check
/// [`SitlPeer::stop`] makes).
pub struct SitlPeer<V: SimVehicle> {
    shared: Arc<Shared<V>>,
    task: Option<tokio::task::JoinHandle<Result<()>>>,
    local_addr: Option<SocketAddr>,
}

impl<V: SimVehicle> Drop for SitlPeer<V> {
    fn drop(&mut self) {
        if let Some(t) = self.task.take() {
            t.abort();
        }
    }
}

impl<V: SimVehicle> SitlPeer<V> {
    /// Open the transport (bound before this returns) and start running `vehicle` on it.
    pub async fn start(vehicle: V, clock: SharedClock, opts: PeerOptions) -> Result<SitlPeer<V>> {
        let io = Io::open(&opts.url).await?;
        let local_addr = io.local_addr();
        let tlog = match &opts.tlog {
            Some(p) => Some(TlogWriter::create(p)?),
            None => None,
        };
        let start_us = opts.start_at_us.unwrap_or_else(|| clock.monotonic_us());
        let (progress, _) = watch::channel(Progress::default());
        let shared = Arc::new(Shared {
            vehicle: Mutex::new(vehicle),
            clock,
            start_us,
            wake: Notify::new(),
            stop: Notify::new(),
            progress,
            stats: Mutex::new(PeerStats::default()),
            frames: Mutex::new(Vec::new()),
            keep_frames: opts.keep_frames,
        });
        let task = tokio::spawn(run(shared.clone(), io, tlog, opts.url.to_string()));
        Ok(SitlPeer {
            shared,
            task: Some(task),
            local_addr,
        })
    }

    /// The bound address (udpin, udpout's ephemeral port, tcpin).
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.local_addr
    }

    /// Monotonic clock reading of vehicle time 0 (map the bridge's `usec` with it when both
    /// share a clock).
    pub fn start_monotonic_us(&self) -> u64 {
        self.shared.start_us
    }

    /// Vehicle time now, µs.
    pub fn now_us(&self) -> u64 {
        self.shared.now_us()
    }

    /// Look at the clock now (after moving a manual clock).
    pub fn wake(&self) {
        self.shared.wake.notify_one();
    }

    /// The vehicle (locked: do not hold across an `.await`).
    pub fn vehicle(&self) -> MutexGuard<'_, V> {
        self.shared.vehicle.lock().unwrap()
    }

    /// The VISION_POSITION_ESTIMATEs the vehicle has received so far, with receipt times.
    pub fn vision(&self) -> Vec<ReceivedVision> {
        self.vehicle().record().vision.clone()
    }

    /// Counters so far.
    pub fn stats(&self) -> PeerStats {
        *self.shared.stats.lock().unwrap()
    }

    /// Frames sent and received so far (with `keep_frames`).
    pub fn frames(&self) -> Vec<PeerFrame> {
        self.shared.frames.lock().unwrap().clone()
    }

    /// Wait until everything due at or before vehicle time `t_us` has been handled (or the
    /// vehicle has nothing more to send).
    pub async fn wait_until(&self, t_us: u64) {
        let mut rx = self.shared.progress.subscribe();
        let _ = rx
            .wait_for(|p| p.emitted_until_us.is_some_and(|e| e >= t_us) || p.finished || p.stopped)
            .await;
    }

    /// Wait until the vehicle has nothing more scheduled (the flight or the log is over).
    pub async fn wait_finished(&self) {
        let mut rx = self.shared.progress.subscribe();
        let _ = rx.wait_for(|p| p.finished || p.stopped).await;
    }

    /// Stop, flush the tlog and hand back the vehicle and the records. Errors: the tlog
    /// could not be written, or the task failed.
    pub async fn stop(mut self) -> Result<PeerReport<V>> {
        self.shared.stop.notify_one();
        let task = self.task.take().expect("present until stopped");
        let joined = task.await;
        let shared = self.shared.clone();
        drop(self);
        joined.map_err(|e| Error::Runtime(format!("SITL peer task failed: {e}")))??;
        let shared = Arc::try_unwrap(shared)
            .map_err(|_| Error::Runtime("SITL peer state still shared after stop".into()))?;
        Ok(PeerReport {
            vehicle: shared.vehicle.into_inner().unwrap(),
            stats: shared.stats.into_inner().unwrap(),
            frames: shared.frames.into_inner().unwrap(),
            start_monotonic_us: shared.start_us,
        })
    }
}

struct Recorder {
    tlog: Option<TlogWriter<std::fs::File>>,
    error: Option<Error>,
}

impl Recorder {
    fn write(&mut self, unix_us: u64, bytes: &[u8]) {
        if self.error.is_some() {
            return;
        }
        if let Some(w) = &mut self.tlog {
            if let Err(e) = w.write_frame(unix_us, bytes) {
                tracing::warn!("SITL peer: {e}; no more frames are recorded");
                self.error = Some(e);
            }
        }
    }
}

async fn send_all<V>(sh: &Shared<V>, io: &mut Io, rec: &mut Recorder, out: &[Outgoing]) {
    for o in out {
        let bytes = o.frame.as_bytes();
        let result = io.send(bytes).await;
        let t_us = sh.now_us();
        let mut stats = sh.stats.lock().unwrap();
        match result {
            Ok(true) => {
                stats.frames_sent += 1;
                stats.bytes_sent += bytes.len() as u64;
                stats.max_late_us = stats.max_late_us.max(t_us.saturating_sub(o.due_us));
                drop(stats);
                let unix_us = sh.clock.unix_us();
                rec.write(unix_us, bytes);
                if sh.keep_frames {
                    sh.frames.lock().unwrap().push(PeerFrame {
                        t_us,
                        due_us: Some(o.due_us),
                        unix_us,
                        direction: Direction::Sent,
                        header: o.frame.header(),
                        version: o.frame.version(),
                        message: o.message.clone(),
                    });
                }
            }
            Ok(false) => stats.unsent_no_peer += 1,
            Err(_) => stats.send_errors += 1,
        }
    }
}

async fn run<V: SimVehicle>(
    sh: Arc<Shared<V>>,
    mut io: Io,
    tlog: Option<TlogWriter<std::fs::File>>,
    url: String,
) -> Result<()> {
    let mut rec = Recorder { tlog, error: None };
    let mut buf = vec![0u8; 65_536];
    let mut udp_scanner = FrameScanner::new();
    let mut out = Vec::new();
    tracing::info!("SITL peer on {url}");
    loop {
        let now = sh.now_us();
        out.clear();
        let next = {
            let mut v = sh.vehicle.lock().unwrap();
            v.poll(now, &mut out);
            v.next_due_us()
        };
        send_all(&sh, &mut io, &mut rec, &out).await;
        sh.progress.send_modify(|p| {
            p.emitted_until_us = Some(p.emitted_until_us.map_or(now, |e| e.max(now)));
            p.finished = next.is_none();
        });
        let wait = next
            .map(|due| Duration::from_micros(due.saturating_sub(sh.now_us())))
            .unwrap_or(MAX_IDLE)
            .min(MAX_IDLE);
        tokio::select! {
            biased;
            _ = sh.stop.notified() => break,
            ev = io.event(&mut buf, &mut udp_scanner) => {
                match ev {
                    IoEvent::Frames(frames, d) => {
                        {
                            let mut s = sh.stats.lock().unwrap();
                            s.bytes_received += d.bytes;
                            s.garbage_bytes += d.garbage;
                            s.crc_errors += d.crc;
                        }
                        out.clear();
                        for frame in frames {
                            let message = match frame.decode() {
                                Ok(m) => m,
                                Err(_) => {
                                    sh.stats.lock().unwrap().decode_errors += 1;
                                    continue;
                                }
                            };
                            let t_us = sh.now_us();
                            let unix_us = sh.clock.unix_us();
                            sh.stats.lock().unwrap().frames_received += 1;
                            rec.write(unix_us, frame.as_bytes());
                            if sh.keep_frames {
                                sh.frames.lock().unwrap().push(PeerFrame {
                                    t_us,
                                    due_us: None,
                                    unix_us,
                                    direction: Direction::Received,
                                    header: frame.header(),
                                    version: frame.version(),
                                    message: message.clone(),
                                });
                            }
                            sh.vehicle.lock().unwrap().receive(t_us, &frame, &message, &mut out);
                        }
                        send_all(&sh, &mut io, &mut rec, &out).await;
                    }
                    IoEvent::Connected => {
                        sh.stats.lock().unwrap().connections += 1;
                        tracing::info!("SITL peer {url}: connected");
                    }
                    IoEvent::Lost => tracing::info!("SITL peer {url}: connection lost"),
                    IoEvent::Idle => {}
                }
            }
            _ = sh.wake.notified() => {}
            _ = tokio::time::sleep(wait) => {}
        }
    }
    sh.progress.send_modify(|p| p.stopped = true);
    if let Some(mut w) = rec.tlog.take() {
        if rec.error.is_none() {
            w.flush()?;
        }
    }
    match rec.error {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

#[path = "peer_io.rs"]
mod io;
use io::{Io, IoEvent};

#[cfg(test)]
#[path = "peer_tests.rs"]
mod tests;
