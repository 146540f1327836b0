//! What a lockstep run counts for its summary, beside the metrics: each companion's repair
//! decisions, and the vehicles whose companion died.

use crate::metrics::{RepairTally, SilentVehicle};
use cmufc_core::companion::CompanionStats;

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
pub fn silent_list(sysids: &[u8], silent: &[Option<f64>]) -> Vec<SilentVehicle> {
    sysids
        .iter()
        .zip(silent)
        .filter_map(|(&sysid, at)| at.map(|at_s| SilentVehicle { sysid, at_s }))
        .collect()
}
