//! The companions of a lockstep run: how each is configured.

use super::{CompanionConfig, Resolved, Scenario};

/// The companion configuration of slot `k` in a lockstep run: the daemon's defaults, with
/// the scenario's rates, H and arrival radius. The sim has no pilot: the companion arms.
pub(super) fn companion_config(
    sc: &Scenario,
    r: &Resolved,
    k: usize,
    logging: bool,
) -> CompanionConfig {
    let m = &r.mission;
    let mut c = CompanionConfig::new(r.ids[k], r.ids.clone(), m.altitude_m);
    c.session.auto_arm = true;
    c.control_hz = sc.sim.control_hz;
    c.peer_hz = sc.sim.peer_hz;
    c.arrival_radius_m = m.arrival_radius_m;
    c.decisions = logging;
    c
}
