//! A fake ArduPilot for integration tests, written against the `mavlink` crate's own reader
//! and writer (not groundcam's framing), so it checks groundcam from the outside.
//!
//! It streams HEARTBEAT, GPS_RAW_INT, ATTITUDE, GLOBAL_POSITION_INT, EKF_STATUS_REPORT at
//! configurable rates, answers COMMAND_LONG with COMMAND_ACK (SET_MESSAGE_INTERVAL changes its
//! rates, REQUEST_MESSAGE 49 sends GPS_GLOBAL_ORIGIN), records everything it receives, and can
//! drop the link, inject random bytes and reboot. Transports: UDP (either direction), TCP
//! (server or client) and serial (a pty path or an open pty).

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use groundcam::link::apm::{self, MavCmd, MavMessage, MavResult};
use mavlink::{MavHeader, MavlinkVersion, Message, SigningConfig, SigningData};
use rand::{Rng, SeedableRng};
use tokio::io::{AsyncRead, AsyncWrite, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::{mpsc, watch};

pub const GPS_RAW_INT: u32 = 24;
pub const ATTITUDE: u32 = 30;
pub const GLOBAL_POSITION_INT: u32 = 33;
pub const EKF_STATUS_REPORT: u32 = 193;
pub const GPS_GLOBAL_ORIGIN: u32 = 49;

/// How the fake reaches groundcam.
pub enum ApTransport {
    /// Send to groundcam's `udpin` socket from an ephemeral port.
    UdpOut(SocketAddr),
    /// Listen here (port 0 = any); groundcam uses `udpout:` to [`FakeAutopilot::local_addr`].
    UdpIn(SocketAddr),
    /// Listen for groundcam's `tcpout` (port 0 = any).
    TcpServer(SocketAddr),
    /// Connect to groundcam's `tcpin`.
    TcpClient(SocketAddr),
    /// Open a serial device path (e.g. one end of a socat pty pair), reopening it when lost.
    SerialPath(String),
    /// An already open pty master (from `tokio_serial::SerialStream::pair()`).
    Pty(tokio_serial::SerialStream),
}

/// What the fake sends and how.
#[derive(Clone)]
pub struct FakeAutopilotConfig {
    pub system_id: u8,
    pub component_id: u8,
    /// MAVLink version of everything it sends.
    pub version: MavlinkVersion,
    pub heartbeat_period: Duration,
    /// Stream rates by message id, Hz (0 or absent = off until requested).
    pub rates_hz: BTreeMap<u32, f64>,
    /// Its EKF origin (sent on request and once at start when set; SET_GPS_GLOBAL_ORIGIN
    /// replaces it).
    pub origin: Option<apm::GPS_GLOBAL_ORIGIN_DATA>,
    /// Sign outgoing frames and require signed incoming ones.
    pub signing_key: Option<[u8; 32]>,
    /// Where the vehicle is at an instant (GLOBAL_POSITION_INT); `None` keeps it parked at
    /// the default origin, 12 m up.
    pub vehicle: Option<VehicleAt>,
}

/// The vehicle's position at an instant, as its GLOBAL_POSITION_INT reports it.
pub type VehicleAt = Arc<dyn Fn(Instant) -> VehicleFix + Send + Sync>;

/// One GLOBAL_POSITION_INT's worth of vehicle state.
#[derive(Debug, Clone, Copy)]
pub struct VehicleFix {
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Altitude above mean sea level, metres.
    pub alt_msl_m: f64,
    /// Height above home, metres.
    pub relative_alt_m: f64,
    /// Velocity north, east, down, m/s.
    pub vel_ned_mps: [f64; 3],
}

impl Default for FakeAutopilotConfig {
    fn default() -> Self {
        FakeAutopilotConfig {
            system_id: 1,
            component_id: 1,
            version: MavlinkVersion::V2,
            heartbeat_period: Duration::from_secs(1),
            rates_hz: BTreeMap::from([
                (GPS_RAW_INT, 5.0),
                (ATTITUDE, 10.0),
                (EKF_STATUS_REPORT, 2.0),
            ]),
            origin: Some(apm::GPS_GLOBAL_ORIGIN_DATA {
                latitude: 473_977_419,
                longitude: 85_455_938,
                altitude: 488_000,
                time_usec: 0,
            }),
            signing_key: None,
            vehicle: None,
        }
    }
}

/// One message the fake received.
#[derive(Debug, Clone)]
pub struct Heard {
    pub at: Instant,
    pub header: MavHeader,
    pub msg: MavMessage,
}

enum Control {
    Garbage(Vec<u8>),
    Drop(Duration),
    Reboot(Duration),
    Send(Box<MavMessage>),
}

struct Shared {
    cfg: FakeAutopilotConfig,
    heard: Mutex<Vec<Heard>>,
    heard_count: watch::Sender<usize>,
    fix: Mutex<apm::GpsFixType>,
    ack_results: Mutex<BTreeMap<u32, MavResult>>,
    connections: watch::Sender<u32>,
    origin: Mutex<Option<apm::GPS_GLOBAL_ORIGIN_DATA>>,
}

/// A running fake autopilot. Dropping it stops it.
pub struct FakeAutopilot {
    shared: Arc<Shared>,
    control: mpsc::UnboundedSender<Control>,
    local_addr: Option<SocketAddr>,
    task: tokio::task::JoinHandle<()>,
}

impl Drop for FakeAutopilot {
    fn drop(&mut self) {
        self.task.abort();
    }
}

type BoxRead = Box<dyn AsyncRead + Send + Unpin>;
type BoxWrite = Box<dyn AsyncWrite + Send + Unpin>;

enum Conn {
    Udp {
        socket: Arc<UdpSocket>,
        peer: Option<SocketAddr>,
    },
    Stream {
        reader: mavlink::AsyncMavlinkReader<BoxRead>,
        writer: BoxWrite,
    },
}

enum Endpoint {
    UdpOut(SocketAddr),
    UdpIn(Arc<UdpSocket>),
    TcpServer(SocketAddr, Option<TcpListener>),
    TcpClient(SocketAddr),
    SerialPath(String),
    Pty(Option<tokio_serial::SerialStream>),
}

impl FakeAutopilot {
    /// Start the fake. Listening transports are bound before this returns.
    pub async fn start(transport: ApTransport, cfg: FakeAutopilotConfig) -> FakeAutopilot {
        let (endpoint, local_addr) = match transport {
            ApTransport::UdpOut(a) => (Endpoint::UdpOut(a), None),
            ApTransport::UdpIn(a) => {
                let s = UdpSocket::bind(a).await.expect("fake: bind udp");
                let local = s.local_addr().ok();
                (Endpoint::UdpIn(Arc::new(s)), local)
            }
            ApTransport::TcpServer(a) => {
                let l = TcpListener::bind(a).await.expect("fake: bind tcp");
                let local = l.local_addr().unwrap();
                (Endpoint::TcpServer(local, Some(l)), Some(local))
            }
            ApTransport::TcpClient(a) => (Endpoint::TcpClient(a), None),
            ApTransport::SerialPath(p) => (Endpoint::SerialPath(p), None),
            ApTransport::Pty(p) => (Endpoint::Pty(Some(p)), None),
        };
        let cfg_origin = cfg.origin.clone();
        let (heard_count, _) = watch::channel(0);
        let (connections, _) = watch::channel(0);
        let shared = Arc::new(Shared {
            cfg,
            heard: Mutex::new(Vec::new()),
            heard_count,
            fix: Mutex::new(apm::GpsFixType::GPS_FIX_TYPE_RTK_FIXED),
            ack_results: Mutex::new(BTreeMap::new()),
            connections,
            origin: Mutex::new(cfg_origin),
        });
        let (control, rx) = mpsc::unbounded_channel();
        let task = tokio::spawn(run(shared.clone(), endpoint, rx));
        FakeAutopilot {
            shared,
            control,
            local_addr,
            task,
        }
    }

    /// The bound address of a listening fake.
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr.expect("a listening transport")
    }

    /// Change the GPS fix type reported from now on.
    pub fn set_fix(&self, fix: apm::GpsFixType) {
        *self.shared.fix.lock().unwrap() = fix;
    }

    /// Answer COMMAND_LONG `command` with `result` (default: ACCEPTED).
    pub fn set_ack_result(&self, command: MavCmd, result: MavResult) {
        self.shared
            .ack_results
            .lock()
            .unwrap()
            .insert(command as u32, result);
    }

    /// Write `n` seeded random bytes on the link (UDP: in 1000-byte datagrams).
    pub fn inject_garbage(&self, seed: u64, n: usize) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut bytes = vec![0u8; n];
        rng.fill(&mut bytes[..]);
        let _ = self.control.send(Control::Garbage(bytes));
    }

    /// Send one arbitrary message from the autopilot.
    pub fn send(&self, msg: MavMessage) {
        let _ = self.control.send(Control::Send(Box::new(msg)));
    }

    /// Drop the link for `d` (TCP: close and refuse; UDP and serial: go deaf and mute).
    pub fn drop_link(&self, d: Duration) {
        let _ = self.control.send(Control::Drop(d));
    }

    /// Reboot: silent for `d`, then boot time restarts from 0 and requested rates are
    /// forgotten.
    pub fn reboot(&self, d: Duration) {
        let _ = self.control.send(Control::Reboot(d));
    }

    /// Connections made so far (TCP accepts/connects, serial opens).
    pub fn connections(&self) -> u32 {
        *self.shared.connections.borrow()
    }

    /// Everything received so far.
    pub fn heard(&self) -> Vec<Heard> {
        self.shared.heard.lock().unwrap().clone()
    }

    /// Wait until `pred` holds over everything received (checked on each new message).
    pub async fn wait_heard<T>(
        &self,
        timeout: Duration,
        what: &str,
        mut pred: impl FnMut(&[Heard]) -> Option<T>,
    ) -> T {
        let mut w = self.shared.heard_count.subscribe();
        let fut = async {
            loop {
                if let Some(t) = pred(&self.shared.heard.lock().unwrap()) {
                    return t;
                }
                w.changed().await.expect("fake alive");
            }
        };
        tokio::time::timeout(timeout, fut)
            .await
            .unwrap_or_else(|_| panic!("fake autopilot: timed out waiting for {what}"))
    }
}

/// Messages of one kind, with their headers, from everything heard.
pub fn of_kind<'a>(heard: &'a [Heard], id: u32) -> impl Iterator<Item = &'a Heard> + 'a {
    heard.iter().filter(move |h| h.msg.message_id() == id)
}

struct Streams {
    rates: BTreeMap<u32, f64>,
    next: BTreeMap<u32, Instant>,
    next_heartbeat: Instant,
}

struct Sim {
    boot: Instant,
    silent_until: Option<Instant>,
    streams: Streams,
    seq: u8,
    signing: Option<SigningData>,
}

fn signing_data(key: Option<[u8; 32]>) -> Option<SigningData> {
    key.map(|k| SigningData::from_config(SigningConfig::new(k, 1, true, false)))
}

async fn connect(shared: &Shared, ep: &mut Endpoint) -> Option<Conn> {
    let stream = |r: BoxRead, w: BoxWrite| Conn::Stream {
        reader: mavlink::AsyncMavlinkReader::new(r),
        writer: w,
    };
    let conn = match ep {
        Endpoint::UdpOut(a) => {
            let s = UdpSocket::bind("127.0.0.1:0").await.ok()?;
            Conn::Udp {
                socket: Arc::new(s),
                peer: Some(*a),
            }
        }
        Endpoint::UdpIn(s) => Conn::Udp {
            socket: s.clone(),
            peer: None,
        },
        Endpoint::TcpServer(addr, listener) => {
            if listener.is_none() {
                *listener = Some(TcpListener::bind(*addr).await.ok()?);
            }
            let (s, _) = listener.as_ref().unwrap().accept().await.ok()?;
            let (r, w) = s.into_split();
            stream(Box::new(r), Box::new(w))
        }
        Endpoint::TcpClient(a) => {
            let s = TcpStream::connect(*a).await.ok()?;
            let (r, w) = s.into_split();
            stream(Box::new(r), Box::new(w))
        }
        Endpoint::SerialPath(p) => {
            use tokio_serial::SerialPortBuilderExt;
            let port = tokio_serial::new(p.as_str(), 115_200)
                .open_native_async()
                .ok()?;
            let (r, w) = tokio::io::split(port);
            stream(Box::new(r), Box::new(w))
        }
        Endpoint::Pty(p) => {
            let port = p.take()?;
            let (r, w) = tokio::io::split(port);
            stream(Box::new(r), Box::new(w))
        }
    };
    shared.connections.send_modify(|n| *n += 1);
    Some(conn)
}

async fn run(shared: Arc<Shared>, mut ep: Endpoint, mut control: mpsc::UnboundedReceiver<Control>) {
    let now = Instant::now();
    let mut sim = Sim {
        boot: now,
        silent_until: None,
        streams: Streams {
            rates: shared.cfg.rates_hz.clone(),
            next: BTreeMap::new(),
            next_heartbeat: now,
        },
        seq: 0,
        signing: signing_data(shared.cfg.signing_key),
    };
    let verify = signing_data(shared.cfg.signing_key);
    loop {
        let Some(mut conn) = connect(&shared, &mut ep).await else {
            // Not there (yet): a refused TCP connect or a vanished serial device.
            tokio::time::sleep(Duration::from_millis(50)).await;
            continue;
        };
        let origin = shared.origin.lock().unwrap().clone();
        if let Some(o) = &origin {
            let _ = write(
                &shared,
                &mut sim,
                &mut conn,
                &MavMessage::GPS_GLOBAL_ORIGIN(o.clone()),
            )
            .await;
        }
        let outage = serve(&shared, &mut sim, &mut conn, &mut control, verify.as_ref()).await;
        drop(conn);
        if let Some(d) = outage {
            if let Endpoint::TcpServer(_, l) = &mut ep {
                *l = None; // refuse connections during the outage
            }
            tokio::time::sleep(d).await;
            while control.try_recv().is_ok() {}
        }
    }
}

/// Serve one connection; returns `Some(outage)` when told to drop the link, `None` when the
/// connection failed.
async fn serve(
    shared: &Shared,
    sim: &mut Sim,
    conn: &mut Conn,
    control: &mut mpsc::UnboundedReceiver<Control>,
    verify: Option<&SigningData>,
) -> Option<Duration> {
    let mut tick = tokio::time::interval(Duration::from_millis(5));
    let mut udp_buf = vec![0u8; 65536];
    loop {
        let mut replies = Vec::new();
        tokio::select! {
            _ = tick.tick() => {
                for m in periodic(shared, sim) {
                    if write(shared, sim, conn, &m).await.is_err() {
                        return None;
                    }
                }
            }
            c = control.recv() => match c? {
                Control::Garbage(bytes) => {
                    let r = match conn {
                        Conn::Udp { socket, peer } => {
                            // Paced (1 kB per ms) on its own task: a burst of a thousand
                            // datagrams overflows the receiver's socket buffer on a loaded
                            // machine and the kernel drops them, while the telemetry streams
                            // must keep flowing during the noise.
                            if let Some(p) = *peer {
                                let socket = socket.clone();
                                tokio::spawn(async move {
                                    for chunk in bytes.chunks(1000) {
                                        if socket.send_to(chunk, p).await.is_err() {
                                            return;
                                        }
                                        tokio::time::sleep(Duration::from_millis(1)).await;
                                    }
                                });
                            }
                            Ok(())
                        }
                        Conn::Stream { writer, .. } => writer.write_all(&bytes).await,
                    };
                    if r.is_err() {
                        return None;
                    }
                }
                Control::Drop(d) => return Some(d),
                Control::Reboot(d) => {
                    let now = Instant::now();
                    sim.silent_until = Some(now + d);
                    sim.boot = now + d;
                    sim.streams.rates = shared.cfg.rates_hz.clone();
                }
                Control::Send(m) => replies.push(*m),
            },
            got = read(conn, &mut udp_buf, verify) => match got {
                Err(()) => return None,
                Ok(msgs) => {
                    let silent = sim.silent_until.is_some_and(|t| Instant::now() < t);
                    for (header, msg) in msgs {
                        if silent {
                            continue;
                        }
                        replies.extend(answer(shared, sim, &msg));
                        shared.heard.lock().unwrap().push(Heard { at: Instant::now(), header, msg });
                        shared.heard_count.send_modify(|n| *n += 1);
                    }
                }
            },
        }
        for m in replies {
            if write(shared, sim, conn, &m).await.is_err() {
                return None;
            }
        }
    }
}

async fn read(
    conn: &mut Conn,
    buf: &mut [u8],
    verify: Option<&SigningData>,
) -> Result<Vec<(MavHeader, MavMessage)>, ()> {
    match conn {
        Conn::Udp { socket, peer } => {
            let (n, from) = socket.recv_from(buf).await.map_err(|_| ())?;
            peer.get_or_insert(from);
            let mut r = mavlink::MavlinkReader::new(&buf[..n]);
            let mut out = Vec::new();
            while let Ok(m) = r.read_any_message_signed::<MavMessage>(verify) {
                out.push(m);
            }
            Ok(out)
        }
        Conn::Stream { reader, .. } => loop {
            match reader.read_any_message_signed::<MavMessage>(verify).await {
                Ok(m) => return Ok(vec![m]),
                Err(mavlink::error::MessageReadError::Io(_)) => return Err(()),
                // Parse errors / refused signatures: skip that frame.
                Err(_) => continue,
            }
        },
    }
}

#[allow(deprecated)]
fn answer(shared: &Shared, sim: &mut Sim, msg: &MavMessage) -> Vec<MavMessage> {
    // Like ArduPilot: SET_GPS_GLOBAL_ORIGIN sets the EKF origin, which is then reported.
    if let MavMessage::SET_GPS_GLOBAL_ORIGIN(o) = msg {
        if o.target_system != shared.cfg.system_id {
            return vec![];
        }
        let origin = apm::GPS_GLOBAL_ORIGIN_DATA {
            latitude: o.latitude,
            longitude: o.longitude,
            altitude: o.altitude,
            time_usec: o.time_usec,
        };
        *shared.origin.lock().unwrap() = Some(origin.clone());
        return vec![MavMessage::GPS_GLOBAL_ORIGIN(origin)];
    }
    let MavMessage::COMMAND_LONG(c) = msg else {
        return vec![];
    };
    if c.target_system != shared.cfg.system_id {
        return vec![];
    }
    let result = shared
        .ack_results
        .lock()
        .unwrap()
        .get(&(c.command as u32))
        .copied()
        .unwrap_or(MavResult::MAV_RESULT_ACCEPTED);
    let mut out = Vec::new();
    if result == MavResult::MAV_RESULT_ACCEPTED {
        match c.command {
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = c.param1 as u32;
                let hz = if c.param2 > 0.0 {
                    1e6 / c.param2 as f64
                } else {
                    0.0
                };
                sim.streams.rates.insert(id, hz);
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE if c.param1 as u32 == GPS_GLOBAL_ORIGIN => {
                if let Some(o) = shared.origin.lock().unwrap().clone() {
                    out.push(MavMessage::GPS_GLOBAL_ORIGIN(o));
                }
            }
            _ => {}
        }
    }
    out.insert(
        0,
        MavMessage::COMMAND_ACK(apm::COMMAND_ACK_DATA {
            command: c.command,
            result,
            target_system: 0,
            target_component: 0,
            ..Default::default()
        }),
    );
    out
}

fn periodic(shared: &Shared, sim: &mut Sim) -> Vec<MavMessage> {
    let now = Instant::now();
    if sim.silent_until.is_some_and(|t| now < t) {
        return vec![];
    }
    let boot_ms = now.saturating_duration_since(sim.boot).as_millis() as u32;
    let mut out = Vec::new();
    if now >= sim.streams.next_heartbeat {
        sim.streams.next_heartbeat = now + shared.cfg.heartbeat_period;
        out.push(MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
            custom_mode: 4,
            mavtype: apm::MavType::MAV_TYPE_QUADROTOR,
            autopilot: apm::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: apm::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: apm::MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }));
    }
    let fix = *shared.fix.lock().unwrap();
    for (&id, &hz) in &sim.streams.rates {
        if hz <= 0.0 {
            continue;
        }
        let due = sim.streams.next.entry(id).or_insert(now);
        if now < *due {
            continue;
        }
        *due = now + Duration::from_secs_f64(1.0 / hz);
        let t = boot_ms as f32 * 1e-3;
        out.extend(match id {
            GPS_RAW_INT => Some(MavMessage::GPS_RAW_INT(apm::GPS_RAW_INT_DATA {
                time_usec: boot_ms as u64 * 1000,
                lat: 473_977_419,
                lon: 85_455_938,
                alt: 500_000,
                eph: 70,
                epv: 110,
                fix_type: fix,
                satellites_visible: 17,
                h_acc: 15,
                v_acc: 25,
                vel_acc: 40,
                ..Default::default()
            })),
            ATTITUDE => Some(MavMessage::ATTITUDE(apm::ATTITUDE_DATA {
                time_boot_ms: boot_ms,
                roll: 0.02 * t.sin(),
                pitch: -0.01,
                yaw: 1.25,
                ..Default::default()
            })),
            GLOBAL_POSITION_INT => {
                Some(MavMessage::GLOBAL_POSITION_INT(match &shared.cfg.vehicle {
                    None => apm::GLOBAL_POSITION_INT_DATA {
                        time_boot_ms: boot_ms,
                        lat: 473_977_419,
                        lon: 85_455_938,
                        alt: 500_000,
                        relative_alt: 12_000,
                        ..Default::default()
                    },
                    Some(at) => {
                        let f = at(now);
                        apm::GLOBAL_POSITION_INT_DATA {
                            time_boot_ms: boot_ms,
                            lat: (f.lat_deg * 1e7).round() as i32,
                            lon: (f.lon_deg * 1e7).round() as i32,
                            alt: (f.alt_msl_m * 1e3).round() as i32,
                            relative_alt: (f.relative_alt_m * 1e3).round() as i32,
                            vx: (f.vel_ned_mps[0] * 100.0).round() as i16,
                            vy: (f.vel_ned_mps[1] * 100.0).round() as i16,
                            vz: (f.vel_ned_mps[2] * 100.0).round() as i16,
                            hdg: u16::MAX,
                        }
                    }
                }))
            }
            EKF_STATUS_REPORT => Some(MavMessage::EKF_STATUS_REPORT(apm::EKF_STATUS_REPORT_DATA {
                flags: apm::EkfStatusFlags::EKF_ATTITUDE | apm::EkfStatusFlags::EKF_POS_HORIZ_ABS,
                ..Default::default()
            })),
            _ => None,
        });
    }
    out
}

async fn write(
    shared: &Shared,
    sim: &mut Sim,
    conn: &mut Conn,
    msg: &MavMessage,
) -> std::io::Result<()> {
    if sim.silent_until.is_some_and(|t| Instant::now() < t) {
        return Ok(());
    }
    let header = MavHeader {
        system_id: shared.cfg.system_id as u32,
        component_id: shared.cfg.component_id,
        sequence: sim.seq,
    };
    sim.seq = sim.seq.wrapping_add(1);
    let mut buf = Vec::with_capacity(300);
    mavlink::write_versioned_msg_signed(
        &mut buf,
        shared.cfg.version,
        header,
        msg,
        sim.signing.as_ref(),
    )
    .map_err(|e| std::io::Error::other(e.to_string()))?;
    match conn {
        Conn::Udp { socket, peer } => match peer {
            Some(p) => socket.send_to(&buf, *p).await.map(|_| ()),
            None => Ok(()), // udpin fake: nobody to talk to yet
        },
        Conn::Stream { writer, .. } => writer.write_all(&buf).await,
    }
}
