//! MAVLink 2 message signing (mavlink-devguide `en/guide/message_signing.md`) at the byte
//! boundary: the formation key, signing our frames and verifying a peer's, with the
//! reason of every refusal. Pure: times are inputs, files live with the caller.
//!
//! The frame layout and the signature itself (the first 48 bits of
//! `sha256(key + header + payload + CRC + link id + timestamp)`) come from the `mavlink`
//! crate (`MAVLinkV2MessageRaw::serialize_message_for_signing`, `calculate_signature` and
//! the signature field accessors, feature `mav2-message-signing`); no cryptography is
//! written here. The crate's own `SigningData` is not used for the peer link because it
//! reads the wall clock inside, cannot be started from a persisted timestamp, answers a
//! refusal with a bare `false`, and its `SigningConfig` derives `Debug` with the key in it.
//! What this module adds is the bookkeeping the spec asks for: timestamps that rise across
//! restarts (the caller persists [`Signer::last_timestamp`]), per-stream replay
//! protection, and counters by reason. Tests check both ways against the crate's
//! `SigningData` and (tests/e2e/interop.rs) against pymavlink.

use crate::proto::{MavHeader, MavMessage};
use mavlink::MAVLinkV2MessageRaw;
use sha2::{Digest, Sha256};
use std::collections::HashMap;

/// Key length, bytes (a MAVLink 2 signing secret key).
pub const KEY_LEN: usize = 32;
/// Signing timestamps count 10 µs units since 2015-01-01 00:00:00 UTC (this, in Unix s).
pub const TIMESTAMP_EPOCH_UNIX_S: u64 = 1_420_070_400;
/// Timestamp units per second.
pub const TICKS_PER_S: u64 = 100_000;
/// A stream not seen before is refused when its timestamp is more than this behind the
/// newest time we know (one minute, as the spec says), in timestamp units.
pub const NEW_STREAM_WINDOW: u64 = 60 * TICKS_PER_S;
/// The largest timestamp the 48-bit field holds.
pub const TIMESTAMP_MAX: u64 = (1 << 48) - 1;
/// Streams (link id, system, component) remembered for replay protection at most; past
/// that the stream with the oldest timestamp is forgotten. Only frames with a valid
/// signature create streams, so only a key holder can fill the table.
pub const MAX_STREAMS: usize = 1024;
/// The incompatibility flag of a signed frame.
const IFLAG_SIGNED: u8 = 0x01;

/// The formation's 32-byte secret key. Its `Debug` shows only the key id, and it is
/// overwritten with zeros when dropped.
#[derive(Clone)]
pub struct SigningKey([u8; KEY_LEN]);

/// Why a key file did not yield a key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// Not 64 hex digits on one line.
    #[error(
        "not a cmufc signing key: expected one line of 64 hex digits (32 bytes); make one with `cmufc keygen`"
    )]
    Format,
    /// The file can be read by its group or by others.
    #[error("permissions {0:#o}: readable by group or others; `chmod 600` it")]
    Permissions(u32),
}

impl SigningKey {
    /// A key from its 32 bytes.
    pub fn from_bytes(bytes: [u8; KEY_LEN]) -> Self {
        Self(bytes)
    }

    /// The key bytes, for the signature only.
    fn bytes(&self) -> &[u8; KEY_LEN] {
        &self.0
    }

    /// Parses a key file's text: 64 hex digits, surrounding whitespace allowed, and lines
    /// starting with `#` ignored (docs/security.md, "Key file").
    pub fn parse(text: &str) -> Result<Self, KeyError> {
        let mut lines = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.starts_with('#'));
        let hex = lines.next().ok_or(KeyError::Format)?;
        if lines.next().is_some() || hex.len() != 2 * KEY_LEN {
            return Err(KeyError::Format);
        }
        let mut k = [0u8; KEY_LEN];
        for (i, b) in k.iter_mut().enumerate() {
            let pair = hex.get(2 * i..2 * i + 2).ok_or(KeyError::Format)?;
            *b = u8::from_str_radix(pair, 16).map_err(|_| KeyError::Format)?;
        }
        Ok(Self(k))
    }

    /// The key file's text (see [`SigningKey::parse`]).
    pub fn to_file_text(&self) -> String {
        let mut s = String::from(
            "# cmufc MAVLink 2 signing key (32 bytes, hex). Secret: keep it 0600, never log it.\n",
        );
        for b in &self.0 {
            s.push_str(&format!("{b:02x}"));
        }
        s.push('\n');
        s
    }

    /// The crate's own signing configuration with this key, for a `mavlink` connection's
    /// `setup_signing` (the FC link). Never print it: its `Debug` shows the key.
    pub fn crate_config(
        &self,
        link_id: u8,
        sign_outgoing: bool,
        allow_unsigned: bool,
    ) -> mavlink::SigningConfig {
        mavlink::SigningConfig::new(self.0, link_id, sign_outgoing, allow_unsigned)
    }

    /// A short public fingerprint: the first 4 bytes of `sha256("cmufc key id" + key)`, in
    /// hex. Equal on every vehicle that has the same key; it does not reveal the key.
    pub fn key_id(&self) -> String {
        let mut h = Sha256::new();
        h.update(b"cmufc key id");
        h.update(self.0);
        h.finalize()[..4]
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }
}

impl std::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "SigningKey(id {})", self.key_id())
    }
}

impl Drop for SigningKey {
    fn drop(&mut self) {
        for b in self.0.iter_mut() {
            // SAFETY: `b` is a valid, aligned, exclusive reference into our own array.
            unsafe { std::ptr::write_volatile(b, 0) };
        }
    }
}

/// The signing timestamp (10 µs units since 2015) of a Unix time in microseconds; 0 for
/// a clock before 2015.
pub fn timestamp_of_unix_us(unix_us: u64) -> u64 {
    (unix_us.saturating_sub(TIMESTAMP_EPOCH_UNIX_S * 1_000_000) / 10).min(TIMESTAMP_MAX)
}

/// Signs our outgoing frames on one link.
pub struct Signer {
    key: SigningKey,
    link_id: u8,
    /// The timestamp of the latest frame signed (or the floor we started from).
    last: u64,
}

impl std::fmt::Debug for Signer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Signer")
            .field("key", &self.key)
            .field("link_id", &self.link_id)
            .field("last", &self.last)
            .finish()
    }
}

impl Signer {
    /// A signer whose first timestamp will be above `floor` (the persisted timestamp plus
    /// the start-up margin, see docs/security.md).
    pub fn new(key: SigningKey, link_id: u8, floor: u64) -> Self {
        Self {
            key,
            link_id,
            last: floor.min(TIMESTAMP_MAX),
        }
    }

    /// Appends one signed MAVLink 2 frame carrying `msg` from `header` to `out`. Its
    /// timestamp is `now` (from the caller's clock, see [`timestamp_of_unix_us`]) or one
    /// more than the previous frame's, whichever is larger: timestamps always rise.
    pub fn encode(&mut self, header: MavHeader, msg: &MavMessage, now: u64, out: &mut Vec<u8>) {
        let ts = now.max(self.last.saturating_add(1)).min(TIMESTAMP_MAX);
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message_for_signing(header, msg);
        *raw.signature_link_id_mut() = self.link_id;
        raw.signature_timestamp_bytes_mut()
            .copy_from_slice(&ts.to_le_bytes()[..6]);
        let mut sig = [0u8; 6];
        raw.calculate_signature(self.key.bytes(), &mut sig);
        raw.signature_value_mut().copy_from_slice(&sig);
        self.last = ts;
        out.extend_from_slice(raw.raw_bytes());
    }

    /// The latest timestamp used: persist it, and start the next run above it.
    pub fn last_timestamp(&self) -> u64 {
        self.last
    }

    /// The link id in our signatures.
    pub fn link_id(&self) -> u8 {
        self.link_id
    }
}

/// Why a frame was refused by [`Verifier::verify`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AuthReject {
    /// No signature (and MAVLink 1, which has none).
    Unsigned,
    /// The signature does not match: another key, or a forged or altered frame.
    BadSignature,
    /// A valid signature with a timestamp not after the stream's latest (a replay or a
    /// duplicate), or a new stream more than a minute behind.
    Replayed,
}

/// Counts of what the verifier decided.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AuthStats {
    /// Frames with a valid, fresh signature.
    pub verified: u64,
    /// Frames refused: no signature.
    pub unsigned: u64,
    /// Frames refused: signature wrong (another key or altered).
    pub bad_signature: u64,
    /// Frames refused: timestamp replayed or too old.
    pub replayed: u64,
    /// The system ids (as the frames claim) of refused frames, as a bitmap.
    pub refused_from: [u64; 4],
}

impl AuthStats {
    /// The system ids of refused frames, ascending.
    pub fn refused_sysids(&self) -> Vec<u8> {
        (0..=255u8)
            .filter(|&s| self.refused_from[usize::from(s / 64)] & (1 << (s % 64)) != 0)
            .collect()
    }

    /// Frames refused, all reasons.
    pub fn rejected(&self) -> u64 {
        self.unsigned + self.bad_signature + self.replayed
    }
}

/// Verifies the frames of one link against the formation key.
pub struct Verifier {
    key: SigningKey,
    /// Latest timestamp accepted per (link id, system id, component id).
    streams: HashMap<(u8, u8, u8), u64>,
    /// The newest time known: the floor we started from, the latest accepted timestamp.
    newest: u64,
    /// What was decided.
    pub stats: AuthStats,
}

impl std::fmt::Debug for Verifier {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Verifier")
            .field("key", &self.key)
            .field("streams", &self.streams.len())
            .field("newest", &self.newest)
            .field("stats", &self.stats)
            .finish()
    }
}

impl Verifier {
    /// A verifier that knows time `floor` has passed (our persisted timestamp): new
    /// streams more than a minute behind it are refused even if the clock is wrong.
    pub fn new(key: SigningKey, floor: u64) -> Self {
        Self {
            key,
            streams: HashMap::new(),
            newest: floor,
            stats: AuthStats::default(),
        }
    }

    /// Checks one whole MAVLink 2 frame (its CRC already checked, see
    /// `proto::decode_all_raw`) received at `now` (signing timestamp units, from the
    /// caller's clock), and counts the outcome.
    pub fn verify(&mut self, frame: &[u8], now: u64) -> Result<(), AuthReject> {
        let r = self.check(frame, now);
        match r {
            Ok(()) => self.stats.verified += 1,
            Err(AuthReject::Unsigned) => self.stats.unsigned += 1,
            Err(AuthReject::BadSignature) => self.stats.bad_signature += 1,
            Err(AuthReject::Replayed) => self.stats.replayed += 1,
        }
        if r.is_err()
            && let Some(&sys) = frame.get(5)
        {
            self.stats.refused_from[usize::from(sys / 64)] |= 1 << (sys % 64);
        }
        r
    }

    /// The newest time known (signing units): the start floor or the latest timestamp
    /// accepted.
    pub fn newest(&self) -> u64 {
        self.newest
    }

    fn check(&mut self, frame: &[u8], now: u64) -> Result<(), AuthReject> {
        let mut raw = MAVLinkV2MessageRaw::new();
        let n = frame.len().min(raw.as_slice().len());
        raw.as_mut_slice()[..n].copy_from_slice(&frame[..n]);
        let signed_len = 10 + usize::from(raw.payload_length()) + 2 + 13;
        if frame.first() != Some(&crate::proto::STX_V2)
            || raw.incompatibility_flags() & IFLAG_SIGNED == 0
            || n < signed_len
        {
            return Err(AuthReject::Unsigned);
        }
        let mut sig = [0u8; 6];
        raw.calculate_signature(self.key.bytes(), &mut sig);
        if sig != raw.signature_value() {
            return Err(AuthReject::BadSignature);
        }
        let ts = raw.signature_timestamp();
        let sys = u8::try_from(raw.system_id()).map_err(|_| AuthReject::BadSignature)?;
        let stream = (raw.signature_link_id(), sys, raw.component_id());
        let reference = self.newest.max(now);
        match self.streams.get(&stream) {
            Some(&last) if ts <= last => return Err(AuthReject::Replayed),
            None if ts.saturating_add(NEW_STREAM_WINDOW) < reference => {
                return Err(AuthReject::Replayed);
            }
            _ => {}
        }
        if !self.streams.contains_key(&stream)
            && self.streams.len() >= MAX_STREAMS
            && let Some(oldest) = self
                .streams
                .iter()
                .min_by_key(|(_, t)| **t)
                .map(|(k, _)| *k)
        {
            self.streams.remove(&oldest);
        }
        self.streams.insert(stream, ts);
        self.newest = self.newest.max(ts);
        Ok(())
    }
}

/// The timestamp file's text (docs/security.md, "Timestamp file"): the latest signing
/// timestamp used, in decimal, on one line; followed by ` running` while the link is in
/// use (so a start after a crash knows timestamps past it may have been used).
pub fn timestamp_file_text(ts: u64, running: bool) -> String {
    if running {
        format!("{ts} running\n")
    } else {
        format!("{ts}\n")
    }
}

/// Parses a timestamp file's text into (timestamp, written at a clean exit); None when it
/// is not a decimal number in range, optionally followed by `running`.
pub fn parse_timestamp_file(text: &str) -> Option<(u64, bool)> {
    let mut words = text.split_whitespace();
    let ts = words
        .next()?
        .parse::<u64>()
        .ok()
        .filter(|t| *t <= TIMESTAMP_MAX)?;
    match (words.next(), words.next()) {
        (None, _) => Some((ts, true)),
        (Some("running"), None) => Some((ts, false)),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::proto::{self, COMP_ONBOARD, DecodeStats};
    use mavlink::dialects::ardupilotmega::HEARTBEAT_DATA;
    use mavlink::{SigningConfig, SigningData};

    const T0: u64 = 38_000_000_000_000; // 2027, in 10 µs units since 2015

    fn key(b: u8) -> SigningKey {
        SigningKey::from_bytes([b; KEY_LEN])
    }
    fn hdr(sys: u32, seq: u8) -> MavHeader {
        MavHeader {
            system_id: sys,
            component_id: COMP_ONBOARD,
            sequence: seq,
        }
    }
    fn hb() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())
    }
    fn signed(s: &mut Signer, sys: u32, now: u64) -> Vec<u8> {
        let mut b = Vec::new();
        s.encode(hdr(sys, 0), &hb(), now, &mut b);
        b
    }
    fn raw(b: &[u8]) -> MAVLinkV2MessageRaw {
        let mut r = MAVLinkV2MessageRaw::new();
        r.as_mut_slice()[..b.len()].copy_from_slice(b);
        r
    }

    #[test]
    fn signed_frames_decode_and_verify() {
        let mut s = Signer::new(key(7), 3, 0);
        let b = signed(&mut s, 2, T0);
        assert_eq!(b.len(), 12 + 9 + 13, "HEARTBEAT + signature trailer");
        let (f, used) = proto::decode(&b).unwrap();
        assert!(f.signed && used == b.len());
        let mut v = Verifier::new(key(7), 0);
        assert_eq!(v.verify(&b, T0), Ok(()));
        assert_eq!(raw(&b).signature_link_id(), 3);
        assert_eq!(raw(&b).signature_timestamp(), T0);
    }

    #[test]
    fn unsigned_wrong_key_altered_and_replayed_are_refused_and_counted() {
        let mut s = Signer::new(key(7), 0, 0);
        let mut v = Verifier::new(key(7), 0);
        let mut plain = Vec::new();
        proto::encode(hdr(2, 0), &hb(), &mut plain);
        assert_eq!(v.verify(&plain, T0), Err(AuthReject::Unsigned));
        let other = signed(&mut Signer::new(key(8), 0, 0), 2, T0);
        assert_eq!(v.verify(&other, T0), Err(AuthReject::BadSignature));
        let good = signed(&mut s, 2, T0);
        let mut altered = good.clone();
        altered[10] ^= 1; // payload byte (the CRC would catch it on the wire; here not)
        assert_eq!(v.verify(&altered, T0), Err(AuthReject::BadSignature));
        assert_eq!(v.verify(&good, T0), Ok(()));
        // The same frame again, and an older one of the same stream.
        assert_eq!(v.verify(&good, T0), Err(AuthReject::Replayed));
        let mut older = Signer::new(key(7), 0, 0);
        let old = signed(&mut older, 2, T0 - 5);
        assert_eq!(v.verify(&old, T0), Err(AuthReject::Replayed));
        // A fresh one passes.
        assert_eq!(v.verify(&signed(&mut s, 2, T0 + 10), T0 + 10), Ok(()));
        assert_eq!(
            (
                v.stats.verified,
                v.stats.unsigned,
                v.stats.bad_signature,
                v.stats.replayed
            ),
            (2, 1, 2, 2)
        );
        assert_eq!(v.stats.refused_sysids(), [2]);
        assert_eq!(v.stats.rejected(), 5);
    }

    #[test]
    fn a_new_stream_more_than_a_minute_old_is_a_replay_even_after_a_restart() {
        // A frame recorded two minutes before our persisted time, replayed to a verifier
        // that has just started (no stream known) on a clock that reads 1970.
        let mut s = Signer::new(key(7), 0, 0);
        let recorded = signed(&mut s, 2, T0 - 2 * 60 * TICKS_PER_S);
        let mut v = Verifier::new(key(7), T0);
        assert_eq!(v.verify(&recorded, 0), Err(AuthReject::Replayed));
        // 30 s behind is a new stream the spec lets in.
        let mut s2 = Signer::new(key(7), 0, 0);
        let recent = signed(&mut s2, 3, T0 - 30 * TICKS_PER_S);
        assert_eq!(v.verify(&recent, 0), Ok(()));
    }

    #[test]
    fn timestamps_rise_from_the_floor_and_per_frame() {
        let mut s = Signer::new(key(1), 0, T0);
        let a = signed(&mut s, 1, 5); // the clock is behind the floor
        let b = signed(&mut s, 1, 5);
        let c = signed(&mut s, 1, T0 + 1000);
        let ts: Vec<u64> = [a, b, c]
            .iter()
            .map(|f| raw(f).signature_timestamp())
            .collect();
        assert_eq!(ts, [T0 + 1, T0 + 2, T0 + 1000]);
        assert_eq!(s.last_timestamp(), T0 + 1000);
        assert_eq!(timestamp_of_unix_us(1_420_070_400_000_000 + 10), 1);
        assert_eq!(timestamp_of_unix_us(5), 0);
    }

    #[test]
    fn agrees_with_the_crates_signing_data_both_ways() {
        let k = [0x5au8; 32];
        // Ours verifies in the crate (which reads the wall clock: use a current time).
        let now = timestamp_of_unix_us(
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_micros() as u64,
        );
        let mut s = Signer::new(SigningKey::from_bytes(k), 9, 0);
        let ours = signed(&mut s, 4, now);
        let crate_rx = SigningData::from_config(SigningConfig::new(k, 0, false, false));
        assert!(crate_rx.verify_signature(&raw(&ours)));
        assert!(!crate_rx.verify_signature(&raw(&ours)), "crate: replay");
        // The crate's verifies in ours.
        let crate_tx = SigningData::from_config(SigningConfig::new(k, 2, true, false));
        let mut r = MAVLinkV2MessageRaw::new();
        r.serialize_message_for_signing(hdr(5, 1), &hb());
        crate_tx.sign_message(&mut r);
        let mut v = Verifier::new(SigningKey::from_bytes(k), 0);
        assert_eq!(v.verify(r.raw_bytes(), now), Ok(()));
        assert_eq!(v.verify(r.raw_bytes(), now), Err(AuthReject::Replayed));
        // And decode_all sees one valid frame of each.
        let mut st = DecodeStats::default();
        let mut both = ours.clone();
        both.extend_from_slice(r.raw_bytes());
        let mut n = 0;
        proto::decode_all(&both, &mut st, |_| n += 1);
        assert_eq!(n, 2);
    }

    #[test]
    fn keys_never_show_in_debug_output() {
        let k = SigningKey::parse(&format!("# c\n{}\n", "ab".repeat(32))).unwrap();
        let s = Signer::new(k.clone(), 1, 0);
        let v = Verifier::new(k.clone(), 0);
        for text in [
            format!("{k:?}"),
            format!("{s:?}"),
            format!("{v:?}"),
            format!("{s:#?}"),
        ] {
            assert!(!text.to_lowercase().contains("abab"), "{text}");
            assert!(!text.contains("171, 171"), "{text}"); // 0xab as decimal bytes
            assert!(text.contains(&k.key_id()), "{text}");
        }
    }

    #[test]
    fn key_file_round_trip_and_refusals() {
        let k = SigningKey::from_bytes(std::array::from_fn(|i| i as u8));
        let text = k.to_file_text();
        assert!(
            text.ends_with("000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f\n")
        );
        let back = SigningKey::parse(&text).unwrap();
        assert_eq!(back.bytes(), k.bytes());
        assert_eq!(back.key_id(), k.key_id());
        assert_ne!(k.key_id(), key(0).key_id());
        for bad in [
            "",
            "abcd",
            &"zz".repeat(32),
            &format!("{}\n{}", "00".repeat(32), "00".repeat(32)),
            &"é".repeat(32),
        ] {
            assert_eq!(
                SigningKey::parse(bad).unwrap_err(),
                KeyError::Format,
                "{bad:?}"
            );
        }
        assert_eq!(
            parse_timestamp_file(&timestamp_file_text(T0, false)),
            Some((T0, true))
        );
        assert_eq!(
            parse_timestamp_file(&timestamp_file_text(T0, true)),
            Some((T0, false))
        );
        assert_eq!(parse_timestamp_file("x"), None);
        assert_eq!(parse_timestamp_file("5 stopped"), None);
        assert_eq!(parse_timestamp_file(&u64::MAX.to_string()), None);
    }

    #[test]
    fn the_stream_table_stays_bounded() {
        let mut v = Verifier::new(key(7), 0);
        let mut s = Signer::new(key(7), 0, 0);
        for link in 0..=255u8 {
            for sys in 1..=5u32 {
                let mut b = Vec::new();
                s.link_id = link;
                s.encode(hdr(sys, 0), &hb(), T0, &mut b);
                assert_eq!(v.verify(&b, T0), Ok(()));
            }
        }
        assert_eq!(v.streams.len(), MAX_STREAMS);
    }
}
