//! MAVLink telemetry logs (`.tlog`): each raw frame preceded by its time as an 8-byte
//! big-endian count of microseconds since the Unix epoch (pymavlink's `mavlogfile`,
//! MAVProxy, MAVExplorer). Pure: records to and from bytes; files live with the caller.

use crate::law::StepOutput;
use crate::proto::{self, DecodeStats, Frame, MavMessage};
use crate::swarm_id::SwarmId;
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

/// The refusal counters a companion logs (`RJ_*`; `SIG_OK`, the frames whose signature
/// verified; `ID_2SRC`, peer frames of an identity heard from two addresses), in this order.
pub const COUNTERS: [&str; 16] = [
    "RJ_VALUE",
    "RJ_UNKPEER",
    "RJ_OWNID",
    "RJ_STATUS",
    "RJ_FOREIGN",
    "RJ_ORDER",
    "RJ_DUP",
    "RJ_TIME",
    "RJ_FLOOD",
    "RJ_IMPLAUS",
    "RJ_UNSIGND",
    "RJ_BADSIG",
    "RJ_REPLAY",
    "RJ_CRC",
    "SIG_OK",
    "ID_2SRC",
];

/// One decision record of a companion's field log: the log schema, written
/// ([`Decision::to_msg`]) and read ([`Decision::from_msg`]) here only. Each is a
/// `NAMED_VALUE_FLOAT` from the companion (component 191) that is logged, never sent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decision {
    /// `BOOT`: the companion started here.
    Boot,
    /// `PASS`: one pass ran here; what it produced follows.
    Pass,
    /// `READY` (0/1): the session flies the formation.
    Ready(bool),
    /// `TICK` (0/1): a control tick; 1 = a setpoint was computed, 0 = no fresh own state.
    Tick(bool),
    /// `SCALE`: the formation scale s.
    Scale(f64),
    /// `SCALE_T`: the target scale.
    ScaleTarget(f64),
    /// `RC`: own R_c, m.
    Rc(f64),
    /// `LAG`: the leader's lag, m.
    Lag(f64),
    /// `SLOT_N`: own slot north, m.
    SlotN(f64),
    /// `SLOT_E`: own slot east, m.
    SlotE(f64),
    /// `HEADING`: the formation heading, rad.
    Heading(f64),
    /// `ESCAPE` (0/1): the escape mode of the SAPF.
    Escape(bool),
    /// `SAFETY` (0/1): the safety layer changed the command.
    Safety(bool),
    /// `RC_<id>`: R_c this vehicle computes for vehicle `id`, m.
    RcOf(SwarmId, f64),
    /// `DLV_<id>`: share of vehicle id's companion frames that arrived (sequence numbers).
    DlvOf(SwarmId, f64),
    /// `FLOOR`: our noise-plus-interference floor estimate, dBm (our radio's reports).
    Floor(f64),
    /// `FLOOR_SD`: its spread, dB.
    FloorSd(f64),
    /// `ALPHA_UAV`: the UAV-UAV path-loss exponent fitted to our radio's RSSI.
    AlphaUav(f64),
    /// `MAP_N`: sources the interference map located (a new fit, `radiomap`).
    MapSources(usize),
    /// `MAP_RMS`: the fit's residual RMS, dB.
    MapRms(f64),
    /// `MAP_MARGIN`: the margin the law's R_c keeps for it, dB.
    MapMargin(f64),
    /// `LOC<k>_N`, `LOC<k>_E`: where the map puts source k, m (local NED).
    LocN(u8, f64),
    /// See [`Decision::LocN`].
    LocE(u8, f64),
    /// `LOC<k>_DBM`: source k's fitted power, dBm (without the margin).
    LocDbm(u8, f64),
    /// `LINKS`: usable links this vehicle sees.
    Links(f64),
    /// `KNOWN`: vehicles it knows, itself included.
    Known(f64),
    /// `LAMBDA2`: lambda_2 of its picture.
    Lambda2(f64),
    /// `EPOCH`: a reassignment, the new epoch.
    Epoch(u16),
    /// `ASSIGNED`: own slot after it.
    Assigned(usize),
    /// `DISAGREE`: a peer published a different assignment.
    Disagree(SwarmId),
    /// One of [`COUNTERS`] (its index) and its count so far.
    Counter(usize, u64),
    /// `FENCE` (0/1): a breach of the mission fence began (1) or ended (0).
    Fence(bool),
    /// `FENCE_CUT`: the mission fence changed this setpoint by this much, m/s.
    FenceCut(f64),
    /// `BRAKE`: the deceleration the safety layer assumes from now on, m/s^2.
    Brake(f64),
    /// `BRAKE_LAG`: the response lag it assumes from now on, s.
    BrakeLag(f64),
    /// `PUSH_HOLD` (0/1): a hold by the bound on the safety layer's push began (1) or
    /// ended (0).
    PushHold(bool),
    /// `ADRIFT` (0/1): the vehicle stopped (1) or went back to (0) following its setpoints
    /// (`follow`).
    Adrift(bool),
    /// `ID_ALARM`: an identity alarm about this vehicle began.
    IdAlarm(SwarmId),
    /// `ID_CLEAR`: the identity alarm about this vehicle ended.
    IdClear(SwarmId),
    /// `SILENT`: this vehicle fell silent in the air; kept clear of as a capsule
    /// (`agent::ghost_segment`, `agent::capsule_discs`).
    Silent(SwarmId),
    /// `HEARD`: the silent vehicle is heard again (or was last heard on the ground).
    Heard(SwarmId),
}

fn flag(b: bool) -> f64 {
    if b { 1.0 } else { 0.0 }
}

impl Decision {
    /// The record as a `NAMED_VALUE_FLOAT` at `time_boot_ms`.
    pub fn to_msg(&self, time_boot_ms: u32) -> MavMessage {
        use Decision::*;
        let (name, value): (std::borrow::Cow<'static, str>, f64) = match *self {
            Boot => ("BOOT".into(), 1.0),
            Pass => ("PASS".into(), 1.0),
            Ready(b) => ("READY".into(), flag(b)),
            Tick(b) => ("TICK".into(), flag(b)),
            Scale(x) => ("SCALE".into(), x),
            ScaleTarget(x) => ("SCALE_T".into(), x),
            Rc(x) => ("RC".into(), x),
            Lag(x) => ("LAG".into(), x),
            SlotN(x) => ("SLOT_N".into(), x),
            SlotE(x) => ("SLOT_E".into(), x),
            Heading(x) => ("HEADING".into(), x),
            Escape(b) => ("ESCAPE".into(), flag(b)),
            Safety(b) => ("SAFETY".into(), flag(b)),
            RcOf(id, x) => (format!("RC_{id}").into(), x),
            DlvOf(id, x) => (format!("DLV_{id}").into(), x),
            Floor(x) => ("FLOOR".into(), x),
            FloorSd(x) => ("FLOOR_SD".into(), x),
            AlphaUav(x) => ("ALPHA_UAV".into(), x),
            MapSources(k) => ("MAP_N".into(), k as f64),
            MapRms(x) => ("MAP_RMS".into(), x),
            MapMargin(x) => ("MAP_MARGIN".into(), x),
            LocN(k, x) => (format!("LOC{k}_N").into(), x),
            LocE(k, x) => (format!("LOC{k}_E").into(), x),
            LocDbm(k, x) => (format!("LOC{k}_DBM").into(), x),
            Links(x) => ("LINKS".into(), x),
            Known(x) => ("KNOWN".into(), x),
            Lambda2(x) => ("LAMBDA2".into(), x),
            Epoch(e) => ("EPOCH".into(), f64::from(e)),
            Assigned(k) => ("ASSIGNED".into(), k as f64),
            Disagree(id) => ("DISAGREE".into(), f64::from(id.get())),
            Counter(i, n) => (COUNTERS.get(i).copied().unwrap_or("RJ_?").into(), n as f64),
            Fence(b) => ("FENCE".into(), flag(b)),
            FenceCut(x) => ("FENCE_CUT".into(), x),
            Brake(x) => ("BRAKE".into(), x),
            BrakeLag(x) => ("BRAKE_LAG".into(), x),
            PushHold(b) => ("PUSH_HOLD".into(), flag(b)),
            Adrift(b) => ("ADRIFT".into(), flag(b)),
            IdAlarm(id) => ("ID_ALARM".into(), f64::from(id.get())),
            IdClear(id) => ("ID_CLEAR".into(), f64::from(id.get())),
            Silent(id) => ("SILENT".into(), f64::from(id.get())),
            Heard(id) => ("HEARD".into(), f64::from(id.get())),
        };
        named(time_boot_ms, &name, value)
    }

    /// The record `msg` is, if it is one (a `NAMED_VALUE_FLOAT` of a known name).
    pub fn from_msg(msg: &MavMessage) -> Option<Self> {
        let MavMessage::NAMED_VALUE_FLOAT(d) = msg else {
            return None;
        };
        let name = d.name.to_str().unwrap_or("");
        Self::parse(name.trim_end_matches('\0'), f64::from(d.value))
    }

    /// The record of `name` with `value`.
    pub fn parse(name: &str, value: f64) -> Option<Self> {
        use Decision::*;
        let on = value > 0.5;
        Some(match name {
            "BOOT" => Boot,
            "PASS" => Pass,
            "READY" => Ready(on),
            "TICK" => Tick(on),
            "SCALE" => Scale(value),
            "SCALE_T" => ScaleTarget(value),
            "RC" => Rc(value),
            "LAG" => Lag(value),
            "SLOT_N" => SlotN(value),
            "SLOT_E" => SlotE(value),
            "HEADING" => Heading(value),
            "ESCAPE" => Escape(on),
            "SAFETY" => Safety(on),
            "LINKS" => Links(value),
            "KNOWN" => Known(value),
            "LAMBDA2" => Lambda2(value),
            "EPOCH" => Epoch(value as u16),
            "ASSIGNED" => Assigned(value as usize),
            "DISAGREE" => Disagree(SwarmId::try_from(value as u16).ok()?),
            "FENCE" => Fence(on),
            "FENCE_CUT" => FenceCut(value),
            "BRAKE" => Brake(value),
            "BRAKE_LAG" => BrakeLag(value),
            "PUSH_HOLD" => PushHold(on),
            "ADRIFT" => Adrift(on),
            "ID_ALARM" => IdAlarm(SwarmId::try_from(value as u16).ok()?),
            "ID_CLEAR" => IdClear(SwarmId::try_from(value as u16).ok()?),
            "SILENT" => Silent(SwarmId::try_from(value as u16).ok()?),
            "HEARD" => Heard(SwarmId::try_from(value as u16).ok()?),
            "FLOOR" => Floor(value),
            "FLOOR_SD" => FloorSd(value),
            "ALPHA_UAV" => AlphaUav(value),
            "MAP_N" => MapSources(value as usize),
            "MAP_RMS" => MapRms(value),
            "MAP_MARGIN" => MapMargin(value),
            n if n.starts_with("LOC") => {
                let (k, field) = n[3..].split_once('_')?;
                let k: u8 = k.parse().ok()?;
                match field {
                    "N" => LocN(k, value),
                    "E" => LocE(k, value),
                    "DBM" => LocDbm(k, value),
                    _ => return None,
                }
            }
            n => {
                if let Some(id) = n.strip_prefix("RC_") {
                    RcOf(SwarmId::try_from(id.parse::<u16>().ok()?).ok()?, value)
                } else if let Some(id) = n.strip_prefix("DLV_") {
                    DlvOf(SwarmId::try_from(id.parse::<u16>().ok()?).ok()?, value)
                } else {
                    Counter(COUNTERS.iter().position(|c| *c == n)?, value as u64)
                }
            }
        })
    }

    /// A pass or boot marker.
    pub fn is_marker(&self) -> bool {
        matches!(self, Decision::Boot | Decision::Pass)
    }
}

/// A vehicle's picture of the network, logged at the peer rate: `RC_<id>`, `DLV_<id>`,
/// `FLOOR`, `FLOOR_SD`, `ALPHA_UAV`, `LINKS`, `KNOWN` and `LAMBDA2` ([`Decision`]).
pub fn network(
    time_boot_ms: u32,
    view: &crate::agent::NetworkView,
    ids: &[SwarmId],
) -> Vec<MavMessage> {
    let mut v: Vec<Decision> = view
        .rc
        .iter()
        .zip(ids)
        .filter_map(|(rc, id)| rc.map(|r| Decision::RcOf(*id, r)))
        .collect();
    v.extend(
        view.delivery
            .iter()
            .zip(ids)
            .filter_map(|(d, id)| d.map(|x| Decision::DlvOf(*id, x))),
    );
    if let Some((f, sd)) = view.floor {
        v.push(Decision::Floor(f));
        v.push(Decision::FloorSd(sd));
    }
    if let Some(a) = view.alpha_uav {
        v.push(Decision::AlphaUav(a));
    }
    v.push(Decision::Links(view.usable_links as f64));
    v.push(Decision::Known(view.known as f64));
    v.push(Decision::Lambda2(view.lambda2));
    v.iter().map(|d| d.to_msg(time_boot_ms)).collect()
}

/// A new fit of the interference map: `MAP_N`, `MAP_RMS`, `MAP_MARGIN` and each located
/// source's `LOC<k>_N`, `LOC<k>_E`, `LOC<k>_DBM` ([`Decision`]).
pub fn map_fit(time_boot_ms: u32, fit: &crate::radiomap::Fit) -> Vec<MavMessage> {
    use Decision::*;
    let mut v = vec![
        MapSources(fit.sources.len()),
        MapRms(fit.rms_db),
        MapMargin(fit.margin_db()),
    ];
    for (k, s) in fit.sources.iter().enumerate().take(9) {
        let k = k as u8;
        v.extend([LocN(k, s.pos.x), LocE(k, s.pos.y), LocDbm(k, s.power_dbm)]);
    }
    v.iter().map(|d| d.to_msg(time_boot_ms)).collect()
}

/// The decisions of one agent tick ([`Decision`]): `TICK`, and with a setpoint `SCALE`,
/// `SCALE_T`, `RC`, `LAG`, `SLOT_N`/`SLOT_E`, `HEADING`, `ESCAPE`, `SAFETY`.
pub fn decisions(time_boot_ms: u32, out: Option<&StepOutput>) -> Vec<MavMessage> {
    use Decision::*;
    let v = match out {
        None => vec![Tick(false)],
        Some(o) => vec![
            Tick(true),
            Scale(o.scale),
            ScaleTarget(o.scale_target),
            Rc(o.own_rc),
            Lag(o.lag),
            SlotN(o.slot_pos.x),
            SlotE(o.slot_pos.y),
            Heading(o.heading),
            Escape(o.escaping),
            Safety(o.safety_active),
        ],
    };
    v.iter().map(|d| d.to_msg(time_boot_ms)).collect()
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

/// A repair decision as records ([`Decision`]): `EPOCH` and `ASSIGNED` (own slot now) for
/// a reassignment, `DISAGREE` (the peer's system id) for a disagreement.
pub fn repair(time_boot_ms: u32, e: &crate::agent::RepairEvent) -> Vec<MavMessage> {
    use crate::agent::RepairEvent;
    let v = match e {
        RepairEvent::Reassigned {
            epoch, own_slot, ..
        } => vec![Decision::Epoch(*epoch), Decision::Assigned(*own_slot)],
        RepairEvent::Disagreement { peer, .. } => vec![Decision::Disagree(*peer)],
    };
    v.iter().map(|d| d.to_msg(time_boot_ms)).collect()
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
    /// Its length as logged (the MAVLink 2 frame, signature included), bytes.
    pub len: usize,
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
                out.push(Record {
                    t_us,
                    frame,
                    len: used,
                });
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

#[cfg(test)]
mod decision_tests {
    use super::*;

    #[test]
    fn every_decision_reads_back_as_written() {
        use Decision::*;
        let all = [
            Boot,
            Pass,
            Ready(true),
            Tick(false),
            Scale(0.5),
            ScaleTarget(0.25),
            Rc(120.0),
            Lag(3.5),
            SlotN(-10.0),
            SlotE(20.0),
            Heading(1.5),
            Escape(true),
            Safety(false),
            RcOf(17u8.into(), 88.0),
            Links(4.0),
            Known(5.0),
            Lambda2(0.75),
            Epoch(3),
            Assigned(2),
            Disagree(SwarmId::from(4u8)),
            Counter(8, 12),
            Counter(13, 40),
            Fence(true),
            Fence(false),
            FenceCut(2.5),
            Brake(2.5),
            BrakeLag(0.75),
            AlphaUav(2.0625),
            MapSources(2),
            MapRms(0.75),
            MapMargin(1.5),
            LocN(0, -101.5),
            LocE(1, 1090.25),
            LocDbm(1, 25.5),
        ];
        for d in all {
            assert_eq!(Decision::from_msg(&d.to_msg(1234)), Some(d), "{d:?}");
        }
        assert_eq!(Decision::parse("NOPE", 1.0), None);
        assert_eq!(Decision::parse("RC_x", 1.0), None);
        assert_eq!(Decision::parse("LOC1_X", 1.0), None);
        assert_eq!(Decision::parse("LOCx_N", 1.0), None);
    }
}
