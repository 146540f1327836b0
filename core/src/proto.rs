//! MAVLink at the byte boundary: encode and decode MAVLink 2 frames of the ardupilotmega
//! dialect (which contains common), with every failure a typed value.
//!
//! This is the only module that touches the `mavlink` crate's framing. The crate's API
//! changed a lot between releases; keeping it behind these few functions pins the blast
//! radius of an upgrade. Frames are parsed from byte slices (a UDP datagram, a chunk of a
//! serial stream, a simulated radio packet), never from sockets.

pub use mavlink::MavHeader;
pub use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavlinkVersion, Message};

/// MAVLink 2 start-of-frame marker.
pub const STX_V2: u8 = 0xFD;
/// Component id of a companion computer (MAV_COMP_ID_ONBOARD_COMPUTER).
pub const COMP_ONBOARD: u8 = 191;
/// Component id of an autopilot (MAV_COMP_ID_AUTOPILOT1).
pub const COMP_AUTOPILOT: u8 = 1;
/// Incompatibility flag: the frame is signed (13-byte trailer).
const IFLAG_SIGNED: u8 = 0x01;
/// Header length after the STX byte.
const HEADER_LEN: usize = 9;
/// Signature trailer length.
const SIGNATURE_LEN: usize = 13;

/// Why bytes did not yield a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// The buffer does not start with 0xFD (MAVLink 1 frames are refused too).
    #[error("no MAVLink 2 start-of-frame marker")]
    NoStart,
    /// The buffer ends before the frame does.
    #[error("truncated frame ({have} of {need} bytes)")]
    Truncated {
        /// Bytes available.
        have: usize,
        /// Bytes the header announces.
        need: usize,
    },
    /// Unknown incompatibility flags (anything but "signed").
    #[error("unsupported incompatibility flags {0:#04x}")]
    BadFlags(u8),
    /// The checksum does not match (corrupted, or a message id we do not know).
    #[error("CRC mismatch on message id {0}")]
    Crc(u32),
    /// The checksum matched but the payload is not a message of the dialect.
    #[error("message id {0} not in the dialect")]
    Unknown(u32),
}

/// A decoded frame: who sent it and what it says.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Sender's system id, component id and sequence number.
    pub header: MavHeader,
    /// The message.
    pub msg: MavMessage,
    /// True when the frame carried a signature trailer (not verified here).
    pub signed: bool,
}

/// Appends one MAVLink 2 frame carrying `msg` from `header` to `out`.
pub fn encode(header: MavHeader, msg: &MavMessage, out: &mut Vec<u8>) {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(header, msg);
    out.extend_from_slice(raw.raw_bytes());
}

/// Decodes the frame at the start of `buf`. Returns the frame and the bytes it used.
pub fn decode(buf: &[u8]) -> Result<(Frame, usize), FrameError> {
    if buf.first() != Some(&STX_V2) {
        return Err(FrameError::NoStart);
    }
    if buf.len() < 1 + HEADER_LEN {
        return Err(FrameError::Truncated {
            have: buf.len(),
            need: 1 + HEADER_LEN,
        });
    }
    let len = usize::from(buf[1]);
    let flags = buf[2];
    if flags & !IFLAG_SIGNED != 0 {
        return Err(FrameError::BadFlags(flags));
    }
    let signed = flags & IFLAG_SIGNED != 0;
    let need = 1 + HEADER_LEN + len + 2 + if signed { SIGNATURE_LEN } else { 0 };
    if buf.len() < need {
        return Err(FrameError::Truncated {
            have: buf.len(),
            need,
        });
    }
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.as_mut_slice()[..need].copy_from_slice(&buf[..need]);
    let id = raw.message_id();
    if !raw.has_valid_crc::<MavMessage>() {
        return Err(FrameError::Crc(id));
    }
    let msg = MavMessage::parse(MavlinkVersion::V2, id, raw.payload())
        .map_err(|_| FrameError::Unknown(id))?;
    let header = MavHeader {
        system_id: u32::from(raw.system_id() as u8),
        component_id: raw.component_id(),
        sequence: raw.sequence(),
    };
    Ok((
        Frame {
            header,
            msg,
            signed,
        },
        need,
    ))
}

/// Counts of what a stream of bytes contained.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeStats {
    /// Frames decoded.
    pub frames: u64,
    /// Bytes skipped while hunting for a start marker.
    pub skipped_bytes: u64,
    /// Frames with a bad CRC.
    pub crc_errors: u64,
    /// Frames with an id outside the dialect, or bad flags.
    pub unknown: u64,
}

/// Decodes every frame in `buf` (a datagram or a chunk of stream), resynchronising on the
/// next 0xFD after garbage or a bad frame. A truncated frame at the end is left: the
/// number of bytes consumed is returned so that a stream reader can keep the rest.
pub fn decode_all(buf: &[u8], stats: &mut DecodeStats, mut on_frame: impl FnMut(Frame)) -> usize {
    decode_all_raw(buf, stats, |f, _| on_frame(f))
}

/// [`decode_all`], handing each frame over with its bytes (for signature checks).
pub fn decode_all_raw(
    buf: &[u8],
    stats: &mut DecodeStats,
    mut on_frame: impl FnMut(Frame, &[u8]),
) -> usize {
    let mut i = 0;
    while i < buf.len() {
        match decode(&buf[i..]) {
            Ok((f, used)) => {
                stats.frames += 1;
                on_frame(f, &buf[i..i + used]);
                i += used;
            }
            Err(FrameError::Truncated { .. }) => return i,
            Err(e) => {
                match e {
                    FrameError::Crc(_) => stats.crc_errors += 1,
                    FrameError::Unknown(_) | FrameError::BadFlags(_) => stats.unknown += 1,
                    _ => {}
                }
                // Skip this byte and hunt for the next marker.
                let next = buf[i + 1..]
                    .iter()
                    .position(|&b| b == STX_V2)
                    .map_or(buf.len(), |p| i + 1 + p);
                stats.skipped_bytes += (next - i) as u64;
                i = next;
            }
        }
    }
    i
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::GLOBAL_POSITION_INT_DATA;

    fn gpi() -> MavMessage {
        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: 1234,
            lat: 473_977_420,
            lon: 85_455_940,
            alt: 588_000,
            relative_alt: 100_000,
            vx: 1000,
            vy: -200,
            vz: 0,
            hdg: 9000,
        })
    }
    fn hdr() -> MavHeader {
        MavHeader {
            system_id: 3,
            component_id: COMP_ONBOARD,
            sequence: 7,
        }
    }

    #[test]
    fn round_trip() {
        let mut b = Vec::new();
        encode(hdr(), &gpi(), &mut b);
        // GLOBAL_POSITION_INT: 28-byte payload, no trailing zeros to truncate here.
        assert_eq!(b[0], STX_V2);
        let (f, used) = decode(&b).unwrap();
        assert_eq!(used, b.len());
        assert_eq!(f.header, hdr());
        assert_eq!(f.msg, gpi());
        assert!(!f.signed);
    }

    #[test]
    fn golden_frame_bytes_are_stable() {
        // Golden frame: if this changes, the wire format changed.
        let mut b = Vec::new();
        encode(hdr(), &gpi(), &mut b);
        let hex: String = b.iter().map(|x| format!("{x:02x}")).collect();
        assert_eq!(&hex[..20], "fd1c00000703bf210000", "{hex}");
        assert_eq!(b.len(), 12 + 28);
    }

    #[test]
    fn every_truncation_is_an_error_not_a_panic() {
        let mut b = Vec::new();
        encode(hdr(), &gpi(), &mut b);
        for n in 0..b.len() {
            assert!(decode(&b[..n]).is_err(), "len {n}");
        }
    }

    #[test]
    fn corrupted_byte_is_a_crc_error() {
        let mut b = Vec::new();
        encode(hdr(), &gpi(), &mut b);
        b[15] ^= 0x40;
        assert!(matches!(decode(&b), Err(FrameError::Crc(33))));
    }

    #[test]
    fn decode_all_resyncs_after_garbage() {
        let mut b = vec![0x00, 0xFD, 0x01, 0x77];
        encode(hdr(), &gpi(), &mut b);
        b.extend_from_slice(&[0xFD, 0xFD]);
        encode(hdr(), &gpi(), &mut b);
        let mut st = DecodeStats::default();
        let mut n = 0;
        decode_all(&b, &mut st, |_| n += 1);
        assert_eq!(n, 2);
        assert!(st.skipped_bytes >= 4);
    }
}
