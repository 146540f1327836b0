//! Links at the edge of the daemon: the FC link (any `mavlink` connection string, through
//! the crate's blocking transports on their own threads) and the peer link (UDP broadcast,
//! multicast or unicast list). Both hand validated [`Frame`]s to the async core through
//! channels, with the wall-clock instant they arrived; neither knows about the law.

pub use crate::keys::PeerSigning;
use crate::keys::TimestampStore;
use cmufc_core::ingest::PeerGate;
use cmufc_core::proto::{self, DecodeStats, Frame, MavHeader, MavMessage};
use cmufc_core::signing::{self, AuthStats, Signer, Verifier};
use mavlink::MavConnection;
use mavlink::error::MessageReadError;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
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
    /// listens, for up to `connect_timeout`. With `signing`, the crate's connection-level
    /// signing is on: every frame out is signed, and frames in without a valid signature
    /// are dropped by the crate (uncounted; see docs/security.md).
    pub fn open_signed(
        address: &str,
        connect_timeout: Duration,
        signing: Option<mavlink::SigningConfig>,
    ) -> anyhow::Result<Self> {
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
        if signing.is_some() {
            conn.setup_signing(signing);
        }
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

/// The signing clock now: Unix time in signing units (10 µs since 2015).
pub fn signing_now() -> u64 {
    signing::timestamp_of_unix_us(
        SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_micros() as u64),
    )
}

/// The peer link: one UDP socket, frames out to every `send_to` address.
pub struct PeerLink {
    sock: UdpSocket,
    send_to: Vec<SocketAddr>,
    /// Frames from peers.
    pub rx: mpsc::Receiver<Received>,
    /// Counters of what the decoder rejected.
    pub stats: Arc<Mutex<DecodeStats>>,
    /// Counters of the signature checks (all zero with signing off).
    pub auth: Arc<Mutex<AuthStats>>,
    /// Signs our frames (None: signing off), with its timestamp store.
    signer: Option<(Signer, TimestampStore)>,
    /// The newest timestamp accepted from a peer: our timestamps follow it if our clock
    /// is behind (the spec's rule).
    newest_rx: Arc<AtomicU64>,
    seq: u8,
    buf: Vec<u8>,
    /// Frames queued for the next datagram ([`PeerLink::queue`], [`PeerLink::flush`]).
    pending: Vec<u8>,
    send_errors: u64,
}

/// The largest peer datagram we build, bytes: several frames in one, as a serial radio's
/// byte stream or ArduPilot's UDP output carries them, under an Ethernet or 802.11 MTU
/// with room for IP and UDP headers.
pub const PEER_DATAGRAM_MAX: usize = 1400;

impl PeerLink {
    /// Binds `bind` and sends to `send_to` (broadcast allowed if `broadcast`; multicast
    /// groups among `send_to` are joined on all interfaces).
    ///
    /// With `signing`, our frames are signed, and peers' frames that are unsigned, signed
    /// with another key or replayed are refused and counted in `auth`.
    pub fn open_signed(
        bind: SocketAddr,
        send_to: Vec<SocketAddr>,
        broadcast: bool,
        signing: Option<PeerSigning>,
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
        let auth = Arc::new(Mutex::new(AuthStats::default()));
        let newest_rx = Arc::new(AtomicU64::new(0));
        let (s2, a2, n2) = (stats.clone(), auth.clone(), newest_rx.clone());
        let (verifier, signer) = match signing {
            Some(s) => (
                Some(Verifier::new(s.key.clone(), s.stored)),
                Some((Signer::new(s.key, s.link_id, s.floor), s.store)),
            ),
            None => (None, None),
        };
        let mut gate = PeerGate::new(verifier);
        std::thread::Builder::new()
            .name("peer-rx".into())
            .spawn(move || {
                let mut buf = [0u8; 2048];
                loop {
                    match rsock.recv_from(&mut buf) {
                        Ok((n, _from)) => {
                            let mut out = Vec::new();
                            gate.decode = DecodeStats::default();
                            gate.admit(&buf[..n], signing_now(), |f| out.push(f));
                            if let Ok(mut s) = s2.lock() {
                                s.frames += gate.decode.frames;
                                s.skipped_bytes += gate.decode.skipped_bytes;
                                s.crc_errors += gate.decode.crc_errors;
                                s.unknown += gate.decode.unknown;
                            }
                            if let Some(v) = &gate.verifier {
                                if let Ok(mut a) = a2.lock() {
                                    *a = v.stats;
                                }
                                n2.store(v.newest(), Ordering::Relaxed);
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
            auth,
            signer,
            newest_rx,
            seq: 0,
            buf: Vec::with_capacity(300),
            pending: Vec::with_capacity(PEER_DATAGRAM_MAX),
            send_errors: 0,
        })
    }

    /// Takes the receiver (for a `select!` loop that owns it separately).
    pub fn take_rx(&mut self) -> mpsc::Receiver<Received> {
        std::mem::replace(&mut self.rx, mpsc::channel(1).1)
    }

    /// Sends `msg` from (`sysid`, `comp`) to every destination at once, with whatever was
    /// queued before it; returns the encoded frame.
    pub fn send(&mut self, sysid: u8, comp: u8, msg: &MavMessage) -> &[u8] {
        self.queue(sysid, comp, msg);
        self.flush();
        &self.buf
    }

    /// Encodes `msg` from (`sysid`, `comp`) into the next datagram; returns the encoded
    /// frame. One control pass's frames (position, heartbeat, swarm status, slot) go out
    /// as one datagram at [`PeerLink::flush`]: a quarter of the packets on a shared radio
    /// channel, whose cost is per packet more than per byte.
    pub fn queue(&mut self, sysid: u8, comp: u8, msg: &MavMessage) -> &[u8] {
        self.buf.clear();
        let h = MavHeader {
            system_id: u32::from(sysid),
            component_id: comp,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        match self.signer.as_mut() {
            Some((s, store)) => {
                let now = signing_now().max(self.newest_rx.load(Ordering::Relaxed));
                s.encode(h, msg, now, &mut self.buf);
                store.note(s.last_timestamp());
            }
            None => proto::encode(h, msg, &mut self.buf),
        }
        if self.pending.len() + self.buf.len() > PEER_DATAGRAM_MAX {
            self.flush();
        }
        self.pending.extend_from_slice(&self.buf);
        &self.buf
    }

    /// Sends the queued frames, as one datagram, to every destination.
    pub fn flush(&mut self) {
        if self.pending.is_empty() {
            return;
        }
        for a in &self.send_to {
            if let Err(e) = self.sock.send_to(&self.pending, a) {
                // Say it once per destination: a wrong broadcast setting would otherwise
                // silence this vehicle without a word.
                if self.send_errors == 0 {
                    tracing::warn!("peer send to {a} failed: {e} (is peers.broadcast needed?)");
                }
                self.send_errors += 1;
            }
        }
        self.pending.clear();
    }

    /// Whether our frames are signed (and peers' verified).
    pub fn signing(&self) -> bool {
        self.signer.is_some()
    }
}

impl Drop for PeerLink {
    fn drop(&mut self) {
        // The latest timestamp, so that the next run starts above it.
        if let Some((s, store)) = self.signer.as_mut() {
            store.save_now(s.last_timestamp());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::keys::TimestampStore;
    use cmufc_core::proto::COMP_ONBOARD;
    use cmufc_core::signing::SigningKey;
    use mavlink::dialects::ardupilotmega::HEARTBEAT_DATA;

    fn signing(key: u8, dir: &std::path::Path, name: &str) -> PeerSigning {
        let (store, _) = TimestampStore::open(&dir.join(name));
        PeerSigning {
            key: SigningKey::from_bytes([key; 32]),
            link_id: 1,
            store,
            stored: 0,
            floor: 0,
        }
    }

    #[test]
    fn a_signed_peer_link_refuses_unsigned_foreign_and_replayed_frames() {
        let dir = std::env::temp_dir().join(format!("cmufc-link-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let lo: SocketAddr = "127.0.0.1:0".parse().unwrap();
        // Given B listening with the formation key, and A sending to it with the same key.
        let mut b =
            PeerLink::open_signed(lo, vec![lo], false, Some(signing(9, &dir, "b"))).unwrap();
        let b_addr = b.sock.local_addr().unwrap();
        let mut a =
            PeerLink::open_signed(lo, vec![b_addr], false, Some(signing(9, &dir, "a"))).unwrap();
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        let signed = a.send(2, COMP_ONBOARD, &hb).to_vec();
        // When an outsider sends an unsigned frame, one signed with another key, and A's
        // frame again.
        let raw = UdpSocket::bind(lo).unwrap();
        let mut plain = Vec::new();
        proto::encode(
            MavHeader {
                system_id: 2,
                component_id: COMP_ONBOARD,
                sequence: 1,
            },
            &hb,
            &mut plain,
        );
        let mut wrong = Vec::new();
        Signer::new(SigningKey::from_bytes([8; 32]), 1, 0).encode(
            MavHeader {
                system_id: 2,
                component_id: COMP_ONBOARD,
                sequence: 2,
            },
            &hb,
            signing_now(),
            &mut wrong,
        );
        for d in [&plain, &wrong, &signed] {
            raw.send_to(d, b_addr).unwrap();
        }
        // Then B hands on A's frame once and counts the rest by reason.
        let t0 = Instant::now();
        let want = |s: &AuthStats| s.verified + s.rejected() >= 4;
        while !b.auth.lock().map(|s| want(&s)).unwrap() && t0.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(5));
        }
        let s = *b.auth.lock().unwrap();
        assert_eq!(
            (s.verified, s.unsigned, s.bad_signature, s.replayed),
            (1, 1, 1, 1),
            "{s:?}"
        );
        let mut rx = b.take_rx();
        let (f, _) = rx.try_recv().unwrap();
        assert!(f.signed && f.header.system_id == 2);
        assert!(rx.try_recv().is_err());
        // A's timestamp is kept at exit, for its next start.
        let last = signing::timestamp_of_unix_us(u64::MAX);
        drop(a);
        let (_, stored) = TimestampStore::open(&dir.join("a"));
        assert!(
            stored.clean && stored.ts > 0 && stored.ts < last,
            "{stored:?}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
