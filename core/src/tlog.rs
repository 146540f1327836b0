//! MAVLink telemetry logs (`.tlog`): each raw frame preceded by its time as an 8-byte
//! big-endian count of microseconds since the Unix epoch (pymavlink's `mavlogfile`,
//! MAVProxy, MAVExplorer). Pure: records to and from bytes; files live with the caller.

use crate::law::StepOutput;
use crate::proto::{self, DecodeStats, Frame, MavMessage};
use mavlink::dialects::ardupilotmega::{MavSeverity, NAMED_VALUE_FLOAT_DATA, STATUSTEXT_DATA};

/// A `NAMED_VALUE_FLOAT` (names up to 10 characters), MAVExplorer can graph it.
pub fn named(time_boot_ms: u32, name: &str, value: f64) -> MavMessage {
    let mut n = [0u8; 10];
    let b = name.as_bytes();
    let k = b.len().min(10);
    n[..k].copy_from_slice(&b[..k]);
    MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
        time_boot_ms,
        value: value as f32,
        name: n.into(),
    })
}

/// A vehicle's picture of the network, logged at the peer rate: `RC_<id>` (R_c it computes
/// for each known vehicle, m), `LINKS` (usable links it sees), `KNOWN` (vehicles it knows,
/// itself included) and `LAMBDA2`.
pub fn network(
    time_boot_ms: u32,
    view: &crate::agent::NetworkView,
    sysids: &[u8],
) -> Vec<MavMessage> {
    let mut v: Vec<MavMessage> = view
        .rc
        .iter()
        .zip(sysids)
        .filter_map(|(rc, id)| rc.map(|r| named(time_boot_ms, &format!("RC_{id}"), r)))
        .collect();
    v.push(named(time_boot_ms, "LINKS", view.usable_links as f64));
    v.push(named(time_boot_ms, "KNOWN", view.known as f64));
    v.push(named(time_boot_ms, "LAMBDA2", view.lambda2));
    v
}

/// The decisions of one agent tick, as `NAMED_VALUE_FLOAT`s: `TICK` (1 = a setpoint was
/// computed, 0 = no fresh own state), and with a setpoint `SCALE` (s), `SCALE_T` (target
/// s), `RC` (own R_c, m), `LAG` (m), `SLOT_N`/`SLOT_E` (m), `HEADING` (rad), `ESCAPE`,
/// `SAFETY` (0/1).
pub fn decisions(time_boot_ms: u32, out: Option<&StepOutput>) -> Vec<MavMessage> {
    let Some(o) = out else {
        return vec![named(time_boot_ms, "TICK", 0.0)];
    };
    vec![
        named(time_boot_ms, "TICK", 1.0),
        named(time_boot_ms, "SCALE", o.scale),
        named(time_boot_ms, "SCALE_T", o.scale_target),
        named(time_boot_ms, "RC", o.own_rc),
        named(time_boot_ms, "LAG", o.lag),
        named(time_boot_ms, "SLOT_N", o.slot_pos.x),
        named(time_boot_ms, "SLOT_E", o.slot_pos.y),
        named(time_boot_ms, "HEADING", o.heading),
        named(time_boot_ms, "ESCAPE", if o.escaping { 1.0 } else { 0.0 }),
        named(
            time_boot_ms,
            "SAFETY",
            if o.safety_active { 1.0 } else { 0.0 },
        ),
    ]
}

/// `STATUSTEXT`s carrying `s`: one per 50 bytes, split at spaces (the sender is known by
/// its component id, 191, so there is no prefix). Continuations start with "..".
pub fn texts(severity: MavSeverity, s: &str) -> Vec<MavMessage> {
    let mut out = Vec::new();
    let mut line = String::new();
    let flush = |line: &mut String, out: &mut Vec<MavMessage>| {
        let mut t = [0u8; 50];
        let b = line.as_bytes();
        let n = b.len().min(50);
        t[..n].copy_from_slice(&b[..n]);
        out.push(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: t.into(),
        }));
        line.clear();
        line.push_str("..");
    };
    for word in s.split(' ') {
        // A single word longer than a chunk is cut.
        let word = if word.len() > 46 {
            &word[..(0..=46)
                .rev()
                .find(|&i| word.is_char_boundary(i))
                .unwrap_or(0)]
        } else {
            word
        };
        let sep = usize::from(!(line.is_empty() || line == ".."));
        if line.len() + sep + word.len() > 50 {
            flush(&mut line, &mut out);
        }
        if !(line.is_empty() || line == "..") {
            line.push(' ');
        }
        line.push_str(word);
    }
    if !(line.is_empty() || line == "..") {
        flush(&mut line, &mut out);
    }
    out
}

/// A repair decision as `NAMED_VALUE_FLOAT`s: `EPOCH` and `ASSIGNED` (own slot now) for
/// a reassignment, `DISAGREE` (the peer's system id) for a disagreement.
pub fn repair(time_boot_ms: u32, e: &crate::agent::RepairEvent) -> Vec<MavMessage> {
    use crate::agent::RepairEvent;
    match e {
        RepairEvent::Reassigned {
            epoch, own_slot, ..
        } => vec![
            named(time_boot_ms, "EPOCH", f64::from(*epoch)),
            named(time_boot_ms, "ASSIGNED", *own_slot as f64),
        ],
        RepairEvent::Disagreement { peer, .. } => {
            vec![named(time_boot_ms, "DISAGREE", f64::from(*peer))]
        }
    }
}

/// Appends one record (`t_us`, frame bytes) to `out`.
pub fn append(out: &mut Vec<u8>, t_us: u64, frame: &[u8]) {
    out.extend_from_slice(&t_us.to_be_bytes());
    out.extend_from_slice(frame);
}

/// One record read back.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    /// Timestamp, microseconds since the Unix epoch.
    pub t_us: u64,
    /// The decoded frame.
    pub frame: Frame,
}

/// Reads every complete record of a log. A torn record at the end (a crash mid-write) and
/// garbage are skipped, resynchronising on the next plausible timestamp + 0xFD, and counted
/// in `stats`.
pub fn read(bytes: &[u8], stats: &mut DecodeStats) -> Vec<Record> {
    let mut out = Vec::new();
    let mut i = 0;
    while i + 8 < bytes.len() {
        let mut ts = [0u8; 8];
        ts.copy_from_slice(&bytes[i..i + 8]);
        let t_us = u64::from_be_bytes(ts);
        match proto::decode(&bytes[i + 8..]) {
            Ok((frame, used)) => {
                stats.frames += 1;
                out.push(Record { t_us, frame });
                i += 8 + used;
            }
            Err(proto::FrameError::Truncated { .. }) if i + 8 + 280 > bytes.len() => {
                // The end of the file: a torn last record.
                stats.skipped_bytes += (bytes.len() - i) as u64;
                break;
            }
            Err(_) => {
                stats.skipped_bytes += 1;
                i += 1;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::proto::{COMP_ONBOARD, MavHeader, MavMessage};
    use mavlink::dialects::ardupilotmega::HEARTBEAT_DATA;

    #[test]
    fn round_trip_and_torn_tail() {
        let mut log = Vec::new();
        let mut f = Vec::new();
        let h = MavHeader {
            system_id: 1,
            component_id: COMP_ONBOARD,
            sequence: 0,
        };
        proto::encode(h, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()), &mut f);
        append(&mut log, 1_700_000_000_000_000, &f);
        append(&mut log, 1_700_000_000_100_000, &f);
        // The timestamp is big-endian, as pymavlink reads it.
        assert_eq!(&log[..8], &1_700_000_000_000_000u64.to_be_bytes());
        let whole = log.len();
        append(&mut log, 1_700_000_000_200_000, &f);
        log.truncate(whole + 8 + 5);
        let mut st = DecodeStats::default();
        let r = read(&log, &mut st);
        assert_eq!(r.len(), 2);
        assert_eq!(r[1].t_us, 1_700_000_000_100_000);
        assert_eq!(st.skipped_bytes, 13);
    }
}
