//! The simulated radio's MAVLink 2 signing (`[sim] signing`, the module documentation of
//! [`super`]): the formation key, the signing clock, each vehicle's signer and verifier,
//! and the counters its companion reads.

use cmufc_core::companion::LinkCounters;
use cmufc_core::proto::{MavHeader, MavMessage};
use cmufc_core::signing::{AuthStats, Signer, SigningKey, Verifier};
use cmufc_core::swarm_id::SwarmId;

/// The formation key of a signed run (`[sim] signing`): a constant, so runs are
/// deterministic.
pub const SIM_KEY: [u8; 32] = *b"cmufc lockstep sim formation key";

/// The signing clock at sim time 0, signing units (10 µs since 2015): 2027-01-16. The
/// clock is this plus the sim time.
pub const SIGNING_BASE_TS: u64 = 38_000_000_000_000;

/// The signing clock at sim time `t_us`.
pub(super) fn signing_ts(t_us: u64) -> u64 {
    SIGNING_BASE_TS + t_us / 10
}

/// The radio's signing in a run with `[sim] signing` (module documentation).
pub(super) struct RadioSigning {
    pub(super) key: SigningKey,
    /// Signs each vehicle's peer frames, by slot.
    pub(super) signers: Vec<Signer>,
    /// Checks what each vehicle receives, by slot.
    pub(super) verifiers: Vec<Verifier>,
    /// The checks of verifiers a daemon restart replaced.
    pub(super) before: AuthStats,
    /// The counters each companion was last handed (and its log holds), by slot.
    pub(super) fed: Vec<LinkCounters>,
}

impl RadioSigning {
    pub(super) fn new(ids: &[SwarmId]) -> Self {
        let key = SigningKey::from_bytes(SIM_KEY);
        Self {
            signers: ids
                .iter()
                .map(|id| Signer::new(key.clone(), id.sysid(), SIGNING_BASE_TS))
                .collect(),
            verifiers: ids
                .iter()
                .map(|_| Verifier::new(key.clone(), SIGNING_BASE_TS))
                .collect(),
            before: AuthStats::default(),
            fed: vec![LinkCounters::default(); ids.len()],
            key,
        }
    }

    /// Vehicle `k`'s daemon started afresh: a new verifier, which knows the time its
    /// predecessor knew (the daemon's persisted timestamp); the signer's timestamps rise
    /// on regardless, as the persisted one makes them.
    pub(super) fn restart(&mut self, k: usize) {
        let floor = self.verifiers[k].newest();
        let old = std::mem::replace(
            &mut self.verifiers[k],
            Verifier::new(self.key.clone(), floor),
        );
        add_auth(&mut self.before, &old.stats);
        self.fed[k] = LinkCounters::default();
    }

    /// Every check so far.
    pub(super) fn total(&self) -> AuthStats {
        let mut a = self.before;
        for v in &self.verifiers {
            add_auth(&mut a, &v.stats);
        }
        a
    }
}

/// Adds `b`'s counts to `a`.
pub(super) fn add_auth(a: &mut AuthStats, b: &AuthStats) {
    a.verified += b.verified;
    a.unsigned += b.unsigned;
    a.bad_signature += b.bad_signature;
    a.replayed += b.replayed;
    for (x, y) in a.refused_from.iter_mut().zip(b.refused_from) {
        *x |= y;
    }
}

/// The peer-link counters a companion reads before its pass, built as the daemon builds
/// them from its peer link (`src/daemon.rs`): here its receiver's signature checks (the
/// simulated radio corrupts no frame, so no CRC errors).
pub(super) fn link_counters(verifier: &Verifier) -> LinkCounters {
    LinkCounters {
        auth: verifier.stats,
        ..Default::default()
    }
    .logged()
}

/// Replaces `buf` with one MAVLink 2 frame of `msg` from companion `id` (its system id
/// and its bank's component), signed by `signer` at signing time `now_ts`, and advances
/// the sequence number.
pub(super) fn sign_into(
    buf: &mut Vec<u8>,
    signer: &mut Signer,
    id: SwarmId,
    now_ts: u64,
    seq: &mut u8,
    msg: &MavMessage,
) {
    buf.clear();
    let h = MavHeader {
        system_id: u32::from(id.sysid()),
        component_id: id.component(),
        sequence: *seq,
    };
    *seq = seq.wrapping_add(1);
    signer.encode(h, msg, now_ts, buf);
}
