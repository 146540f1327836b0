//! What the companion counts: what it sent ([`CompanionStats`]), the driver's peer-link
//! counters ([`LinkCounters`]), and the refusal records built from them.

use super::*;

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

/// What the driver's peer link saw that the agent cannot: the signature checks and the
/// decoder's CRC failures. Counted into the refusal records.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    /// Signature checks of the peer link.
    pub auth: AuthStats,
    /// Peer frames that failed their CRC.
    pub crc_errors: u64,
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
    pub(super) fn named(&self) -> [(&'static str, &'static str, u64); 15] {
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
            ("RJ_FLOOD", "flood", r.flood),
            ("RJ_IMPLAUS", "implausible", r.implausible),
            ("RJ_UNSIGND", "unsigned", a.unsigned),
            ("RJ_BADSIG", "bad signature", a.bad_signature),
            ("RJ_REPLAY", "replayed", a.replayed),
            ("RJ_CRC", "crc", self.link.crc_errors),
            ("SIG_OK", "verified", a.verified),
        ]
    }

    /// The non-zero refusal counters, for the notice.
    pub(super) fn describe(&self) -> String {
        let parts: Vec<String> = self
            .named()
            .iter()
            .filter(|(n, _, v)| *v > 0 && *n != "SIG_OK")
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
