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
    /// One identity heard from two source addresses ([`SourceWatch`]).
    sources: Arc<Mutex<SourceWatch>>,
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
        let sources = Arc::new(Mutex::new(SourceWatch::default()));
        let (s2, a2, n2, w2) = (
            stats.clone(),
            auth.clone(),
            newest_rx.clone(),
            sources.clone(),
        );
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
                read_datagrams(&rsock, &tx, "peer link", |bytes, from| {
                    let mut out = Vec::new();
                    gate.decode = DecodeStats::default();
                    gate.admit(bytes, signing_now(), |f| out.push(f));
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
                    if let Ok(mut w) = w2.lock() {
                        let at = Instant::now();
                        for f in &out {
                            w.note(&f.header, from, at);
                        }
                    }
                    out
                });
            })?;
        Ok(Self {
            sock,
            send_to,
            rx,
            stats,
            auth,
            sources,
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

    /// Frames of one identity from a second source address so far, and the latest such
    /// identity ([`SourceWatch`]).
    pub fn two_sources(&self) -> (u64, u16) {
        self.sources
            .lock()
            .map(|w| (w.two_sources, w.latest_id))
            .unwrap_or_default()
    }
}

/// How recently another address must have sent a (system id, component)'s frames for a
/// frame from a new address to count as a second source.
pub const SECOND_SOURCE_WINDOW: Duration = Duration::from_secs(1);

/// (system id, component) pairs whose source address is remembered, at most; beyond, the
/// oldest are forgotten.
const SOURCES_MAX: usize = 1024;

/// One identity, one source: the source address of each (system id, component) heard on
/// the peer link. A frame from another address than the one the same identity used within
/// [`SECOND_SOURCE_WINDOW`] counts: a forger on the network beside the genuine vehicle
/// (signing off, or a leaked key). A vehicle whose address changed after a silence does
/// not. The frames still go on to the companion, which raises the alarm
/// (`LinkCounters::two_sources`) and whose own checks decide what to believe.
#[derive(Debug, Default)]
pub struct SourceWatch {
    last: std::collections::HashMap<(u32, u8), (SocketAddr, Instant)>,
    /// Frames counted.
    pub two_sources: u64,
    /// The identity of the latest frame counted: a companion's `SwarmId` (its system id
    /// and bank), or any other component's system id.
    pub latest_id: u16,
}

impl SourceWatch {
    /// A frame with `header` arrived from `from` at `at`.
    pub fn note(&mut self, header: &MavHeader, from: SocketAddr, at: Instant) {
        let key = (header.system_id, header.component_id);
        if let Some((addr, t)) = self.last.get(&key)
            && *addr != from
            && at.saturating_duration_since(*t) <= SECOND_SOURCE_WINDOW
        {
            self.two_sources += 1;
            self.latest_id =
                cmufc_core::swarm_id::SwarmId::of_companion(header.system_id, header.component_id)
                    .map_or(u16::try_from(header.system_id).unwrap_or(0), |id| id.get());
        }
        if self.last.len() >= SOURCES_MAX && !self.last.contains_key(&key) {
            self.last
                .retain(|_, (_, t)| at.saturating_duration_since(*t) <= SECOND_SOURCE_WINDOW);
            if self.last.len() >= SOURCES_MAX {
                self.last.clear();
            }
        }
        self.last.insert(key, (from, at));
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

/// Reads `sock` until `tx` closes: each datagram's frames (`frames`, given the bytes and
/// the sender) go to `tx`, stamped when they are handed over. A read timeout checks
/// whether `tx` closed; another error is logged at debug level as `what`'s.
fn read_datagrams(
    sock: &UdpSocket,
    tx: &mpsc::Sender<Received>,
    what: &str,
    mut frames: impl FnMut(&[u8], SocketAddr) -> Vec<Frame>,
) {
    let mut buf = [0u8; 2048];
    loop {
        match sock.recv_from(&mut buf) {
            Ok((n, from)) => {
                for f in frames(&buf[..n], from) {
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
                tracing::debug!("{what}: {e}");
                std::thread::sleep(Duration::from_millis(5));
            }
        }
    }
}

/// The vehicle's own radio reporting on itself (`[peers] radio_report_bind`): link reports
/// (`cmufc_core::linkq::LinkReport`, one `DATA96` frame from our system id and component
/// 68) that a radio adapter sends, for `Link::Radio`. Unsigned; the companion takes only
/// what comes from our own system id and the radio's component.
pub struct RadioLink {
    rx: Option<mpsc::Receiver<Received>>,
}

impl RadioLink {
    /// Binds `bind` and reads it on a thread.
    pub fn open(bind: SocketAddr) -> std::io::Result<Self> {
        let sock = UdpSocket::bind(bind)?;
        sock.set_read_timeout(Some(Duration::from_millis(200)))?;
        let (tx, rx) = mpsc::channel(64);
        std::thread::Builder::new()
            .name("radio-rx".into())
            .spawn(move || {
                read_datagrams(&sock, &tx, "radio report link", |bytes, _| {
                    let mut out = Vec::new();
                    proto::decode_all(bytes, &mut DecodeStats::default(), |f| out.push(f));
                    out
                });
            })?;
        Ok(Self { rx: Some(rx) })
    }

    /// No report socket: a receiver that never yields.
    pub fn none() -> Self {
        Self { rx: None }
    }

    /// The receiver of the frames read (once); without a socket, one whose sender is gone.
    pub fn take_rx(&mut self) -> mpsc::Receiver<Received> {
        self.rx.take().unwrap_or_else(|| mpsc::channel(1).1)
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

    #[test]
    fn one_identity_from_two_addresses_is_counted_a_moved_one_is_not() {
        let (a, b): (SocketAddr, SocketAddr) = (
            "10.0.0.3:14550".parse().unwrap(),
            "10.0.0.9:40000".parse().unwrap(),
        );
        let h = |sys: u32| MavHeader {
            system_id: sys,
            component_id: COMP_ONBOARD,
            sequence: 0,
        };
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let mut w = SourceWatch::default();
        // Vehicle 3 from a, with a forger under its id from b between its frames.
        for k in 0..10 {
            w.note(&h(3), a, at(100 * k));
            w.note(&h(3), b, at(100 * k + 50));
        }
        assert_eq!((w.two_sources, w.latest_id), (19, 3));
        // Another identity from b is its own; vehicle 4 moving to a after 2 s of silence
        // is no second source.
        w.note(&h(4), b, at(0));
        w.note(&h(4), a, at(2000));
        // Nor is another component of vehicle 3 (its FC, forwarded by a router) from b.
        let fc = MavHeader {
            component_id: 1,
            ..h(3)
        };
        w.note(&fc, b, at(2000));
        assert_eq!(w.two_sources, 19);
        // The table stays bounded under a spray of identities.
        for sys in 0..=255u32 {
            for comp in 0..8u8 {
                let hh = MavHeader {
                    component_id: comp,
                    ..h(sys)
                };
                w.note(&hh, b, at(5000));
            }
        }
        assert!(w.last.len() <= SOURCES_MAX);
    }
}
