//! The transports under a [`super::SitlPeer`]: UDP (either direction) and TCP (server or
//! client), each turning what arrives into checksum-valid frames with the counts of what was
//! not a frame. Every wait here is cancel-safe: the peer's loop drops it whenever the clock
//! says a frame is due (a TCP connection attempt runs in its own task for that reason).

use std::net::SocketAddr;
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{tcp, TcpListener, TcpStream, UdpSocket};

use crate::error::{Error, Result};
use crate::link::framing::{FrameScanner, RawFrame};
use crate::link::transport::{bind_tcp, open_udp};
use crate::link::url::{HostPort, LinkUrl};

pub(super) enum Io {
    Udp {
        socket: UdpSocket,
        peer: Option<SocketAddr>,
        fixed: bool,
    },
    TcpIn {
        listener: TcpListener,
        conn: Option<TcpConn>,
    },
    TcpOut {
        addr: HostPort,
        conn: Option<TcpConn>,
        /// A connection attempt running in its own task (so a cancelled wait loses nothing).
        connecting: Option<tokio::task::JoinHandle<std::io::Result<TcpStream>>>,
    },
}

pub(super) struct TcpConn {
    reader: tcp::OwnedReadHalf,
    writer: tcp::OwnedWriteHalf,
    scanner: FrameScanner,
}

impl TcpConn {
    fn new(s: TcpStream) -> TcpConn {
        let _ = s.set_nodelay(true);
        let (reader, writer) = s.into_split();
        TcpConn {
            reader,
            writer,
            scanner: FrameScanner::new(),
        }
    }
}

pub(super) enum IoEvent {
    /// Frames found in what arrived.
    Frames(Vec<RawFrame>, ScanDelta),
    Connected,
    Lost,
    Idle,
}

#[derive(Default)]
pub(super) struct ScanDelta {
    pub(super) bytes: u64,
    pub(super) garbage: u64,
    pub(super) crc: u64,
}

fn scan(scanner: &mut FrameScanner, data: &[u8], datagram: bool) -> (Vec<RawFrame>, ScanDelta) {
    let before = scanner.counters();
    scanner.push(data);
    let frames: Vec<RawFrame> = std::iter::from_fn(|| scanner.next_frame()).collect();
    if datagram {
        scanner.discard_partial();
    }
    let after = scanner.counters();
    (
        frames,
        ScanDelta {
            bytes: after.bytes - before.bytes,
            garbage: after.garbage_bytes - before.garbage_bytes,
            crc: after.crc_errors - before.crc_errors,
        },
    )
}

impl Io {
    pub(super) async fn open(url: &LinkUrl) -> Result<Io> {
        let fail = |e: String| Error::Runtime(format!("SITL peer {url}: {e}"));
        Ok(match url {
            LinkUrl::UdpIn(hp) | LinkUrl::UdpOut(hp) => {
                let inbound = matches!(url, LinkUrl::UdpIn(_));
                let (socket, fixed) = open_udp(hp, inbound).await.map_err(fail)?;
                Io::Udp {
                    socket,
                    peer: fixed,
                    fixed: fixed.is_some(),
                }
            }
            LinkUrl::TcpIn(hp) => Io::TcpIn {
                listener: bind_tcp(hp).await.map_err(fail)?,
                conn: None,
            },
            LinkUrl::TcpOut(hp) => Io::TcpOut {
                addr: hp.clone(),
                conn: None,
                connecting: None,
            },
            LinkUrl::Serial { .. } => {
                return Err(Error::Usage(format!(
                    "SITL peer {url}: the simulated autopilot serves udpin, udpout, tcpin or tcpout"
                )))
            }
        })
    }

    pub(super) fn local_addr(&self) -> Option<SocketAddr> {
        match self {
            Io::Udp { socket, .. } => socket.local_addr().ok(),
            Io::TcpIn { listener, .. } => listener.local_addr().ok(),
            Io::TcpOut { .. } => None,
        }
    }

    /// Wait for something to happen on the transport.
    pub(super) async fn event(
        &mut self,
        buf: &mut [u8],
        udp_scanner: &mut FrameScanner,
    ) -> IoEvent {
        match self {
            Io::Udp {
                socket,
                peer,
                fixed,
            } => match socket.recv_from(buf).await {
                Ok((n, from)) => {
                    let (frames, d) = scan(udp_scanner, &buf[..n], true);
                    if !*fixed && !frames.is_empty() {
                        *peer = Some(from);
                    }
                    IoEvent::Frames(frames, d)
                }
                // ICMP port unreachable and the like: not fatal for UDP.
                Err(_) => {
                    tokio::time::sleep(Duration::from_millis(5)).await;
                    IoEvent::Idle
                }
            },
            Io::TcpIn { listener, conn } => {
                let accept = listener.accept();
                match conn {
                    Some(c) => tokio::select! {
                        a = accept => match a {
                            Ok((s, _)) => { *conn = Some(TcpConn::new(s)); IoEvent::Connected }
                            Err(_) => IoEvent::Idle,
                        },
                        r = c.reader.read(buf) => match r {
                            Ok(0) | Err(_) => { *conn = None; IoEvent::Lost }
                            Ok(n) => { let (f, d) = scan(&mut c.scanner, &buf[..n], false); IoEvent::Frames(f, d) }
                        },
                    },
                    None => match accept.await {
                        Ok((s, _)) => {
                            *conn = Some(TcpConn::new(s));
                            IoEvent::Connected
                        }
                        Err(_) => IoEvent::Idle,
                    },
                }
            }
            Io::TcpOut {
                addr,
                conn,
                connecting,
            } => match conn {
                Some(c) => match c.reader.read(buf).await {
                    Ok(0) | Err(_) => {
                        *conn = None;
                        IoEvent::Lost
                    }
                    Ok(n) => {
                        let (f, d) = scan(&mut c.scanner, &buf[..n], false);
                        IoEvent::Frames(f, d)
                    }
                },
                None => {
                    let (host, port) = (addr.host.clone(), addr.port);
                    let attempt = connecting.get_or_insert_with(|| {
                        tokio::spawn(async move {
                            let r = TcpStream::connect((host.as_str(), port)).await;
                            if r.is_err() {
                                // Not there yet: try again shortly.
                                tokio::time::sleep(Duration::from_millis(100)).await;
                            }
                            r
                        })
                    });
                    let r = attempt.await;
                    *connecting = None;
                    match r {
                        Ok(Ok(s)) => {
                            *conn = Some(TcpConn::new(s));
                            IoEvent::Connected
                        }
                        _ => IoEvent::Idle,
                    }
                }
            },
        }
    }

    /// Write one frame; `Ok(false)` when there is nobody to write to.
    pub(super) async fn send(&mut self, bytes: &[u8]) -> std::io::Result<bool> {
        match self {
            Io::Udp { socket, peer, .. } => match peer {
                Some(p) => socket.send_to(bytes, *p).await.map(|_| true),
                None => Ok(false),
            },
            Io::TcpIn { conn, .. } | Io::TcpOut { conn, .. } => match conn {
                Some(c) => match c.writer.write_all(bytes).await {
                    Ok(()) => Ok(true),
                    Err(e) => {
                        *conn = None;
                        Err(e)
                    }
                },
                None => Ok(false),
            },
        }
    }
}
