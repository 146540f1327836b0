//! Links at the edge of the daemon: the FC link (any `mavlink` connection string, through
//! the crate's blocking transports on their own threads) and the peer link (UDP broadcast,
//! multicast or unicast list). Both hand validated [`Frame`]s to the async core through
//! channels, with the wall-clock instant they arrived; neither knows about the law.

use cmufc_core::proto::{self, DecodeStats, Frame, MavHeader, MavMessage};
use mavlink::MavConnection;
use mavlink::error::MessageReadError;
use std::net::{SocketAddr, UdpSocket};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

/// A received frame and when it arrived.
pub type Received = (Frame, Instant);

/// The flight-controller link.
pub struct FcLink {
    conn: Arc<mavlink::Connection<MavMessage>>,
    /// Frames from the FC.
    pub rx: mpsc::Receiver<Received>,
    /// Counters of what the decoder rejected.
    pub stats: Arc<Mutex<DecodeStats>>,
    seq: u8,
}

impl FcLink {
    /// Opens `address` (a `mavlink` connection string). TCP clients retry until the far end
    /// listens, for up to `connect_timeout`.
    pub fn open(address: &str, connect_timeout: Duration) -> anyhow::Result<Self> {
        let start = Instant::now();
        let mut conn = loop {
            match mavlink::connect::<MavMessage>(address) {
                Ok(c) => break c,
                Err(e) if start.elapsed() < connect_timeout => {
                    tracing::debug!("FC link {address}: {e}; retrying");
                    std::thread::sleep(Duration::from_millis(200));
                }
                Err(e) => anyhow::bail!("cannot open FC link {address}: {e}"),
            }
        };
        // Receive MAVLink 1 too, only to say why it is refused (the crate would drop it
        // silently): an FC speaking MAVLink 1 must be switched to MAVLink 2.
        conn.set_allow_recv_any_version(true);
        let conn = Arc::new(conn);
        let (tx, rx) = mpsc::channel(1024);
        let stats = Arc::new(Mutex::new(DecodeStats::default()));
        let (c2, s2) = (conn.clone(), stats.clone());
        let addr = address.to_string();
        std::thread::Builder::new()
            .name("fc-rx".into())
            .spawn(move || {
                loop {
                    match c2.recv_raw() {
                        Ok(raw) => {
                            let bytes = match &raw {
                                mavlink::MAVLinkMessageRaw::V2(r) => r.raw_bytes().to_vec(),
                                mavlink::MAVLinkMessageRaw::V1(_) => {
                                    if let Ok(mut s) = s2.lock() {
                                        if s.unknown == 0 {
                                            tracing::warn!(
                                                "FC link {addr}: MAVLink 1 frames refused; set the FC port to MAVLink 2 (PX4 MAV_PROTO_VER=2, ArduPilot SERIALn_PROTOCOL=2)"
                                            );
                                        }
                                        s.unknown += 1;
                                    }
                                    continue;
                                }
                            };
                            let mut out = Vec::new();
                            if let Ok(mut s) = s2.lock() {
                                proto::decode_all(&bytes, &mut s, |f| out.push(f));
                            }
                            for f in out {
                                if tx.blocking_send((f, Instant::now())).is_err() {
                                    return;
                                }
                            }
                        }
                        Err(MessageReadError::Io(e))
                            if matches!(
                                e.kind(),
                                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                            ) => {}
                        Err(MessageReadError::Io(e))
                            if e.kind() == std::io::ErrorKind::UnexpectedEof =>
                        {
                            tracing::warn!("FC link {addr} closed");
                            return;
                        }
                        Err(e) => {
                            tracing::debug!("FC link {addr}: {e}");
                            if let Ok(mut s) = s2.lock() {
                                s.crc_errors += 1;
                            }
                            std::thread::sleep(Duration::from_millis(5));
                        }
                    }
                    if tx.is_closed() {
                        return;
                    }
                }
            })?;
        Ok(Self {
            conn,
            rx,
            stats,
            seq: 0,
        })
    }

    /// Takes the receiver (for a `select!` loop that owns it separately).
    pub fn take_rx(&mut self) -> mpsc::Receiver<Received> {
        std::mem::replace(&mut self.rx, mpsc::channel(1).1)
    }

    /// Sends `msg` from (`sysid`, `comp`) and returns the header used. Errors are logged,
    /// not fatal: a dead link shows up as missing heartbeats.
    pub fn send(&mut self, sysid: u8, comp: u8, msg: &MavMessage) -> MavHeader {
        let h = MavHeader {
            system_id: u32::from(sysid),
            component_id: comp,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        if let Err(e) = self.conn.send(&h, msg) {
            tracing::debug!("FC link send: {e}");
        }
        h
    }
}

/// The peer link: one UDP socket, frames out to every `send_to` address.
pub struct PeerLink {
    sock: UdpSocket,
    send_to: Vec<SocketAddr>,
    /// Frames from peers.
    pub rx: mpsc::Receiver<Received>,
    /// Counters of what the decoder rejected.
    pub stats: Arc<Mutex<DecodeStats>>,
    seq: u8,
    buf: Vec<u8>,
    send_errors: u64,
}

impl PeerLink {
    /// Binds `bind` and sends to `send_to` (broadcast allowed if `broadcast`; multicast
    /// groups among `send_to` are joined on all interfaces).
    pub fn open(
        bind: SocketAddr,
        send_to: Vec<SocketAddr>,
        broadcast: bool,
    ) -> anyhow::Result<Self> {
        let sock = UdpSocket::bind(bind)
            .map_err(|e| anyhow::anyhow!("cannot bind peer link {bind}: {e}"))?;
        sock.set_broadcast(broadcast)?;
        for a in &send_to {
            if let SocketAddr::V4(v4) = a
                && v4.ip().is_multicast()
            {
                sock.join_multicast_v4(v4.ip(), &std::net::Ipv4Addr::UNSPECIFIED)?;
                sock.set_multicast_loop_v4(true)?;
            }
        }
        sock.set_read_timeout(Some(Duration::from_millis(200)))?;
        let rsock = sock.try_clone()?;
        let (tx, rx) = mpsc::channel(4096);
        let stats = Arc::new(Mutex::new(DecodeStats::default()));
        let s2 = stats.clone();
        std::thread::Builder::new()
            .name("peer-rx".into())
            .spawn(move || {
                let mut buf = [0u8; 2048];
                loop {
                    match rsock.recv_from(&mut buf) {
                        Ok((n, _from)) => {
                            let mut out = Vec::new();
                            if let Ok(mut s) = s2.lock() {
                                proto::decode_all(&buf[..n], &mut s, |f| out.push(f));
                            }
                            for f in out {
                                if tx.blocking_send((f, Instant::now())).is_err() {
                                    return;
                                }
                            }
                        }
                        Err(e)
                            if matches!(
                                e.kind(),
                                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                            ) =>
                        {
                            if tx.is_closed() {
                                return;
                            }
                        }
                        Err(e) => {
                            tracing::debug!("peer link: {e}");
                            std::thread::sleep(Duration::from_millis(5));
                        }
                    }
                }
            })?;
        Ok(Self {
            sock,
            send_to,
            rx,
            stats,
            seq: 0,
            buf: Vec::with_capacity(300),
            send_errors: 0,
        })
    }

    /// Takes the receiver (for a `select!` loop that owns it separately).
    pub fn take_rx(&mut self) -> mpsc::Receiver<Received> {
        std::mem::replace(&mut self.rx, mpsc::channel(1).1)
    }

    /// Sends `msg` from (`sysid`, `comp`) to every destination; returns the encoded frame.
    pub fn send(&mut self, sysid: u8, comp: u8, msg: &MavMessage) -> &[u8] {
        self.buf.clear();
        let h = MavHeader {
            system_id: u32::from(sysid),
            component_id: comp,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        proto::encode(h, msg, &mut self.buf);
        for a in &self.send_to {
            if let Err(e) = self.sock.send_to(&self.buf, a) {
                // Say it once per destination: a wrong broadcast setting would otherwise
                // silence this vehicle without a word.
                if self.send_errors == 0 {
                    tracing::warn!("peer send to {a} failed: {e} (is peers.broadcast needed?)");
                }
                self.send_errors += 1;
            }
        }
        &self.buf
    }
}
