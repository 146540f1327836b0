//! What the companion counts: what it sent ([`CompanionStats`]), the driver's peer-link
//! counters ([`LinkCounters`]), and the refusal records built from them.

use super::*;
use mavlink::dialects::ardupilotmega::NAMED_VALUE_INT_DATA;

/// Counters of what the companion sent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CompanionStats {
    /// Formation setpoints sent.
    pub setpoints: u64,
    /// Hold, climb and stale-brake setpoints sent.
    pub other_setpoints: u64,
    /// Control ticks without a fresh own state (nothing sent).
    pub stale_ticks: u64,
    /// Passes run.
    pub passes: u64,
    /// Assignment recomputations (the set of problem vehicles changed).
    pub reassignments: u64,
    /// ... of which refilled at least one slot (a repair).
    pub repairs: u64,
    /// Peer assignments that disagreed with ours.
    pub disagreements: u64,
    /// Setpoints the mission fence changed (cut toward the edge, or held in a breach).
    pub fence_cut: u64,
    /// Breaches of the mission fence begun: the own position outside it.
    pub fence_breaches: u64,
    /// Holds begun because the safety layer was pushing the vehicle beyond `[law]
    /// safety_push_max_m` (`crate::push`).
    pub push_holds: u64,
    /// Identity alarms raised (`agent::identity`).
    pub identity_alarms: u64,
    /// Vehicles taken for silent in the air (`agent::ghosts`), counted each time.
    pub silent_vehicles: u64,
}

/// What the driver's peer link saw that the agent cannot: the signature checks, the
/// decoder's CRC failures, and one identity heard from two network addresses. Counted into
/// the refusal records and announced. An input of the companion: the driver logs it as
/// `LK_*` records where it hands it over ([`LinkCounters::records_since`]), and replay
/// reads it back ([`LinkCounters::apply_record`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    /// Signature checks of the peer link.
    pub auth: AuthStats,
    /// Peer frames that failed their CRC.
    pub crc_errors: u64,
    /// Peer frames whose (system id, component) had been heard from another source
    /// address within the last second: one identity, two sources.
    pub two_sources: u64,
    /// The identity (`swarm_id::SwarmId::get`) of the latest of those (0: none yet).
    pub two_sources_id: u16,
    /// Peer frames the agent refused as a flood that the driver did not log (the daemon
    /// logs none: they would fill the disk). Replay's agent never sees them, so the flood
    /// counter reported is the larger of this and the agent's own.
    pub unlogged_floods: u64,
}

/// The `LK_*` input records of [`LinkCounters`], in the order of its fields.
pub const LINK_RECORDS: [&str; 8] = [
    "LK_SIGOK",
    "LK_UNSIGND",
    "LK_BADSIG",
    "LK_REPLAY",
    "LK_CRC",
    "LK_2SRC",
    "LK_2SRC_ID",
    "LK_FLOOD",
];

impl LinkCounters {
    /// The counters as the field log holds them (`NAMED_VALUE_INT`, at most `i32::MAX`):
    /// a driver hands the companion these, so that replay sees what it saw.
    pub fn logged(self) -> Self {
        let mut c = Self::default();
        for (i, v) in self.fields().into_iter().enumerate() {
            c.set(i, v.min(i32::MAX as u64));
        }
        c
    }

    fn fields(&self) -> [u64; 8] {
        let a = &self.auth;
        [
            a.verified,
            a.unsigned,
            a.bad_signature,
            a.replayed,
            self.crc_errors,
            self.two_sources,
            u64::from(self.two_sources_id),
            self.unlogged_floods,
        ]
    }

    fn set(&mut self, i: usize, v: u64) {
        let a = &mut self.auth;
        match i {
            0 => a.verified = v,
            1 => a.unsigned = v,
            2 => a.bad_signature = v,
            3 => a.replayed = v,
            4 => self.crc_errors = v,
            5 => self.two_sources = v,
            6 => self.two_sources_id = u16::try_from(v).unwrap_or(0),
            _ => self.unlogged_floods = v,
        }
    }

    /// The `LK_*` records (at `time_boot_ms`) of the counters that differ from `before`.
    pub fn records_since(&self, before: &Self, time_boot_ms: u32) -> Vec<MavMessage> {
        let (now, was) = (self.logged().fields(), before.logged().fields());
        (0..LINK_RECORDS.len())
            .filter(|&i| now[i] != was[i])
            .map(|i| {
                let mut name = [0u8; 10];
                let b = LINK_RECORDS[i].as_bytes();
                name[..b.len()].copy_from_slice(b);
                MavMessage::NAMED_VALUE_INT(NAMED_VALUE_INT_DATA {
                    time_boot_ms,
                    value: i32::try_from(now[i]).unwrap_or(i32::MAX),
                    name: name.into(),
                })
            })
            .collect()
    }

    /// Applies `msg` if it is an `LK_*` record; whether it was one.
    pub fn apply_record(&mut self, msg: &MavMessage) -> bool {
        let MavMessage::NAMED_VALUE_INT(d) = msg else {
            return false;
        };
        let name = d.name.to_str().unwrap_or("").trim_end_matches('\0');
        let Some(i) = LINK_RECORDS.iter().position(|n| *n == name) else {
            return false;
        };
        self.set(i, u64::try_from(d.value).unwrap_or(0));
        true
    }
}

/// Every refusal counter of the companion's inputs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(super) struct Counters {
    pub(super) rejects: Rejects,
    pub(super) link: LinkCounters,
}

impl Counters {
    /// (decision name in the field log, name in the notice, count), in the order of
    /// [`tlog::COUNTERS`] (tested).
    pub(super) fn named(&self) -> [(&'static str, &'static str, u64); 16] {
        let (r, a) = (&self.rejects, &self.link.auth);
        [
            ("RJ_VALUE", "bad value", r.bad_value),
            ("RJ_UNKPEER", "unknown peer", r.unknown_peer),
            ("RJ_OWNID", "own id", r.spoofed_own_id),
            ("RJ_STATUS", "bad status", r.bad_status),
            ("RJ_FOREIGN", "foreign fc", r.foreign_fc),
            ("RJ_ORDER", "out of order", r.out_of_order),
            ("RJ_DUP", "duplicate", r.duplicate),
            ("RJ_TIME", "bad time", r.bad_time),
            ("RJ_FLOOD", "flood", r.flood.max(self.link.unlogged_floods)),
            ("RJ_IMPLAUS", "implausible", r.implausible),
            ("RJ_UNSIGND", "unsigned", a.unsigned),
            ("RJ_BADSIG", "bad signature", a.bad_signature),
            ("RJ_REPLAY", "replayed", a.replayed),
            ("RJ_CRC", "crc", self.link.crc_errors),
            ("SIG_OK", "verified", a.verified),
            ("ID_2SRC", "two sources", self.link.two_sources),
        ]
    }

    /// The non-zero refusal counters, for the notice (not the verified frames, nor the
    /// second-source frames, which are not refused: their alarm says it).
    pub(super) fn describe(&self) -> String {
        let parts: Vec<String> = self
            .named()
            .iter()
            .filter(|(n, _, v)| *v > 0 && *n != "SIG_OK" && *n != "ID_2SRC")
            .map(|(_, h, v)| format!("{h} {v}"))
            .collect();
        if parts.is_empty() {
            "none".into()
        } else {
            parts.join(", ")
        }
    }

    /// Whether a counter other than the always-moving ones (verified frames, and our own
    /// broadcast echo counted as own-id frames) differs.
    pub(super) fn news_against(&self, before: &Self) -> bool {
        let (mut a, mut b) = (*self, *before);
        (a.link.auth.verified, b.link.auth.verified) = (0, 0);
        (a.rejects.spoofed_own_id, b.rejects.spoofed_own_id) = (0, 0);
        a != b
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn link_counters_round_trip_through_their_records() {
        let c = LinkCounters {
            auth: AuthStats {
                verified: 1234,
                unsigned: 7,
                bad_signature: 0,
                replayed: 3,
                refused_from: [0; 4],
            },
            crc_errors: 5_000_000_000,
            two_sources: 19,
            two_sources_id: 3,
            unlogged_floods: 0,
        };
        let recs = c.records_since(&LinkCounters::default(), 100);
        // The zero field is not written; the one beyond i32 is saturated, also for the
        // companion (`logged`).
        assert_eq!(recs.len(), 6);
        let mut back = LinkCounters::default();
        assert!(recs.iter().all(|m| back.apply_record(m)));
        assert_eq!(back, c.logged());
        assert_eq!(back.crc_errors, i32::MAX as u64);
        // Only what changed is written again; other records are not ours.
        let mut d = c;
        d.auth.verified += 1;
        assert_eq!(d.records_since(&c, 200).len(), 1);
        assert!(!back.apply_record(&Decision::Pass.to_msg(0)));
    }
}
