//! What a lockstep run counts for its summary, beside the metrics: each companion's repair
//! decisions, and the vehicles whose companion died.

use crate::metrics::{RepairTally, SilentVehicle};
use cmufc_core::companion::CompanionStats;
use cmufc_core::swarm_id::SwarmId;

/// Adds to `tally` vehicle `k`'s repair decisions since `counted`, its companion's
/// counters then; `now` are its counters now.
pub(super) fn count_repairs(
    tally: &mut RepairTally,
    k: usize,
    counted: &mut CompanionStats,
    now: CompanionStats,
) {
    let was = std::mem::replace(counted, now);
    for r in was.reassignments..now.reassignments {
        tally.reassigned(k, r - was.reassignments < now.repairs - was.repairs);
    }
    for _ in was.disagreements..now.disagreements {
        tally.disagreed(k);
    }
}

/// The vehicles whose companion died, with when, for `summary.json`.
pub fn silent_list(ids: &[SwarmId], silent: &[Option<f64>]) -> Vec<SilentVehicle> {
    ids.iter()
        .zip(silent)
        .filter_map(|(&id, at)| at.map(|at_s| SilentVehicle { id, at_s }))
        .collect()
}
