//! The flight metrics of `summary.json`, computed once for every source: the lockstep
//! simulator ([`crate::sim`]), the UDP SITL (`cmufc sitl`) and the log review
//! (`cmufc review`). Each source feeds [`FlightMetrics`] the samples it observes and
//! [`RepairTally`] the repair decisions it sees, then builds the [`Summary`] with
//! [`FlightMetrics::summary`].
//!
//! A figure a source cannot know is `None` (`null` in summary.json), never a made-up 0;
//! each field's doc comment says which source leaves it out and why.
//!
//! Samples:
//! - [`FlightMetrics::safety`]: positions of every vehicle (north, east, metres), for the
//!   l_min distance and obstacle-clearance metrics (the simulator: every physics step);
//! - [`FlightMetrics::connectivity`]: positions, R_c (Eq. 10, metres) of every vehicle and
//!   the designed links between the slots' current occupants, for the usable-link graph,
//!   lambda_2, the designed-link ratio and the reconnect time (every control step);
//! - [`FlightMetrics::slot_error`] and [`FlightMetrics::scale`]: a vehicle's distance from
//!   its slot target and the formation scale, when the source knows them.
//!
//! Vehicles marked lost are left out of every sample: the metrics are over the vehicles
//! still flying (re-indexed densely for the graph).

use crate::spatial::Grid;
use cmufc_core::agent::Rejects;
use cmufc_core::geo::Ne;
use cmufc_core::graph::{algebraic_connectivity, is_connected};
use cmufc_core::mission::Mission;
use cmufc_core::sapf::Obstacle;
use serde::Serialize;

/// Up to this many vehicles still flying, lambda_2 is computed on every connectivity sample.
pub const LAMBDA2_DENSE_MAX: usize = 64;
/// Above [`LAMBDA2_DENSE_MAX`] vehicles lambda_2 of a connected graph is sampled once per
/// this long, seconds, so `min_lambda2` is the smallest sampled value.
pub const LAMBDA2_PERIOD_S: f64 = 1.0;

/// `summary.json`: the required keys first, then extras. Built by [`FlightMetrics::summary`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// "cmufc" or "apf".
    pub controller: String,
    /// Seed of the layout and radio. `null` in `cmufc review` unless the logs record it
    /// (a sidecar's `seed` key; the simulator's sidecars do not carry one yet).
    pub seed: Option<u64>,
    /// Number of UAVs.
    pub uavs: usize,
    /// Simulated time, seconds.
    pub sim_time_s: f64,
    /// Wall time of the simulation (planning and loop, with the in-memory field logs when
    /// they are recorded), without writing outputs or plots, seconds.
    pub wall_time_s: f64,
    /// True when every UAV arrived in its final slot at the target.
    pub reached_target: bool,
    /// When that happened, seconds.
    pub time_to_target_s: Option<f64>,
    /// Smallest UAV-UAV distance over the run, metres.
    pub min_uav_distance_m: f64,
    /// Smallest distance of a UAV to an obstacle edge, metres (None without obstacles).
    pub min_obstacle_clearance_m: Option<f64>,
    /// Safety-sample UAV pairs closer than l_min (the simulator samples every physics step).
    pub uav_distance_violations: u64,
    /// Safety-sample UAV-obstacle pairs closer than l_min to the edge.
    pub obstacle_clearance_violations: u64,
    /// Fraction of control steps in which the usable-link graph of the UAVs is connected.
    pub connected_fraction: f64,
    /// Fraction of control steps in which every designed link is usable.
    pub designed_links_usable_fraction: f64,
    /// Smallest lambda_2 of the usable-link graph over the run.
    pub min_lambda2: f64,
    /// RMS distance of the UAVs from their assigned slots over the run, metres.
    pub formation_rms_error_m: f64,
    /// Formation repairs performed: reassignments that moved at least one vehicle, as the
    /// vehicle that saw the most of them counted (over its daemon's restarts).
    pub repairs: u64,
    /// The longest time from losing connectivity (of the vehicles not lost) to regaining
    /// it, seconds; 0 if it never broke. A break still open at the end counts to the end.
    pub max_reconnect_s: f64,
    /// Extra: vehicles lost to faults. `null` in `cmufc review`: a log that ends does not
    /// say whether its vehicle was lost or its logging stopped.
    pub lost_vehicles: Option<usize>,
    /// Extra: assignment recomputations (a vehicle's set of problem vehicles changed),
    /// summed over vehicles. A vehicle lost costs each survivor one or two; more means
    /// vehicles were taken for lost and back.
    pub reassignments: u64,
    /// Extra: peer assignments that disagreed with a vehicle's own (same problem vehicles,
    /// different slots), summed over vehicles.
    pub repair_disagreements: u64,
    /// Extra: largest (designed link length / usable range) over the run.
    pub max_designed_link_ratio: f64,
    /// Extra: smallest formation scale reached. `null` when the source heard no scale (the
    /// UDP SITL and review read it from the companions' `SLOT` vectors and `SCALE` records).
    pub min_scale: Option<f64>,
    /// Extra: length of the planned route, metres.
    pub route_length_m: f64,
    /// Extra: peer frames sent, delivered, and lost to the radio.
    pub radio_frames_sent: u64,
    /// Frames delivered.
    pub radio_frames_delivered: u64,
    /// Extra: inputs refused at a boundary: every agent refusal reason but the own-id one
    /// ([`refused_inputs`]), the daemons' signature and CRC refusals (`RJ_*` in their
    /// logs), and in the simulator the vehicles' refused setpoints and undecodable frames.
    /// `null` in the UDP SITL (the refusals happen inside the daemons, whose logs carry
    /// them: `cmufc review` reads them) and in review when a vehicle's logs carry no
    /// `RJ_*` counters.
    pub rejected_inputs: Option<u64>,
    /// Extra: identity alarms raised (a system id heard as two vehicles or jumping about;
    /// `ID_ALARM` in the logs), summed over vehicles. `null` in the UDP SITL (the daemons'
    /// logs carry them: `cmufc review` reads them).
    pub identity_alarms: Option<u64>,
    /// Extra: holds by the bound on the safety layer's push (`PUSH_HOLD` 1 in the logs),
    /// summed over vehicles; `null` in the UDP SITL.
    pub push_holds: Option<u64>,
    /// Extra: vehicles whose companion died for good in the air (`companion_dead`), and
    /// when. They leave the mission metrics (target, connectivity, formation error) and stay
    /// in the safety ones (l_min against every vehicle in the air). `null` in review: a log
    /// that ends does not say whether its daemon died or its logging stopped.
    pub silent_vehicles: Option<Vec<SilentVehicle>>,
    /// Extra: the world's interferers the formation passed within 300 m of, and how well
    /// the vehicles' interference maps located them (`crate::localise`). Only when the
    /// daemons sensed the interference (`[mission] sense_interference`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub localisation: Vec<Localisation>,
    /// Extra: each vehicle's peer frames and bytes per second (`crate::radio_load`), where
    /// the source saw every frame leave (the simulator, the UDP SITL's radio hub).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub radio_load: Option<crate::radio_load::RadioLoad>,
}

/// One interferer of the world against the sources the vehicles located, in `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Localisation {
    /// Its true position, local NED, m.
    pub north_m: f64,
    /// See `north_m`.
    pub east_m: f64,
    /// Its true power, dBm.
    pub power_dbm: f64,
    /// Whether the mission was told of it (a prior).
    pub known: bool,
    /// The closest any vehicle came to it, horizontal m.
    pub passed_within_m: f64,
    /// Vehicles whose final map has a source within 300 m of it...
    pub located_by: usize,
    /// ... of the vehicles that sensed.
    pub vehicles: usize,
    /// Median over those vehicles of the distance from it to their nearest source, m.
    pub position_error_m: Option<f64>,
    /// Median of that source's power minus the true power, dB.
    pub power_error_db: Option<f64>,
}

/// A vehicle whose companion went silent for good, in `summary.json`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SilentVehicle {
    /// The vehicle (its system id in a formation of at most 254, `swarm_id`).
    pub id: cmufc_core::swarm_id::SwarmId,
    /// When its companion died, simulated seconds from the start of the run.
    pub at_s: f64,
}

/// The agent's refused inputs that `rejected_inputs` counts: every reason of [`Rejects`]
/// but `spoofed_own_id`. On a broadcast radio a daemon hears its own frames back, and
/// that echo counts as an own-id refusal all the time (`RJ_OWNID` in the field logs); a
/// real spoof is still visible in that counter of the logs, it is just not an input
/// anyone sent the vehicle by mistake. Exhaustive: a new reason does not compile until it
/// is sorted in or out here.
pub fn refused_inputs(r: &Rejects) -> u64 {
    let Rejects {
        bad_value,
        unknown_peer,
        spoofed_own_id: _,
        bad_status,
        foreign_fc,
        out_of_order,
        duplicate,
        bad_time,
        flood,
        implausible,
    } = *r;
    bad_value
        + unknown_peer
        + bad_status
        + foreign_fc
        + out_of_order
        + duplicate
        + bad_time
        + flood
        + implausible
}

/// The `RJ_*` counter of the field logs that [`refused_inputs`] leaves out.
pub const OWN_ID_COUNTER: &str = "RJ_OWNID";

/// The formation's repair decisions as a source sees them, per vehicle (slot index).
#[derive(Debug, Clone, Default)]
pub struct RepairTally {
    /// Reassignments that moved at least one vehicle, per vehicle.
    moved: Vec<u64>,
    /// Reassignments, all vehicles.
    reassignments: u64,
    /// Disagreements, all vehicles.
    disagreements: u64,
}

impl RepairTally {
    /// No decisions yet, for `n` vehicles.
    pub fn new(n: usize) -> Self {
        Self {
            moved: vec![0; n],
            ..Self::default()
        }
    }

    /// Vehicle `k` recomputed its assignment; `moved`: the new one refills a slot.
    pub fn reassigned(&mut self, k: usize, moved: bool) {
        self.reassignments += 1;
        if moved {
            if self.moved.len() <= k {
                self.moved.resize(k + 1, 0);
            }
            self.moved[k] += 1;
        }
    }

    /// A peer's assignment disagreed with vehicle `k`'s.
    pub fn disagreed(&mut self, _k: usize) {
        self.disagreements += 1;
    }

    /// Vehicle `k` announced `a` (see [`Announcement::parse`]).
    pub fn announced(&mut self, k: usize, a: Announcement) {
        match a {
            Announcement::Reassigned { moved } => self.reassigned(k, moved),
            Announcement::Disagreement => self.disagreed(k),
        }
    }

    /// Repairs, as the vehicle that saw the most counted.
    pub fn repairs(&self) -> u64 {
        self.moved.iter().copied().max().unwrap_or(0)
    }
}

/// A repair decision as a companion announces it in `STATUSTEXT` (the `Display` of
/// `cmufc_core::agent::RepairEvent`, split by `cmufc_core::tlog::texts`). The UDP SITL
/// has only these: the `EPOCH`/`ASSIGNED`/`DISAGREE` decision records stay in the logs,
/// and an epoch jump in the swarm status can be an adopted peer assignment, not a
/// recomputation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Announcement {
    /// "repair epoch E: lost [..], V slot A->B, ...; own slot S, digest D".
    Reassigned {
        /// It lists at least one refill ("V slot A->B").
        moved: bool,
    },
    /// "repair disagreement with P: ...".
    Disagreement,
}

impl Announcement {
    /// The announcement in a whole (reassembled) text, if it is one.
    pub fn parse(text: &str) -> Option<Self> {
        if let Some(rest) = text.strip_prefix("repair epoch") {
            let moves = rest.split("; own slot").next().unwrap_or("");
            Some(Self::Reassigned {
                moved: moves.contains(" slot "),
            })
        } else if text.starts_with("repair disagreement") {
            Some(Self::Disagreement)
        } else {
            None
        }
    }
}

/// Joins one sender's `STATUSTEXT` chunks back into texts: a chunk starting with ".."
/// continues the previous one (`cmufc_core::tlog::texts`).
#[derive(Debug, Clone, Default)]
pub struct Reassembler {
    pending: Option<String>,
}

impl Reassembler {
    /// The next chunk; returns the previous text when this one starts a new text.
    pub fn push(&mut self, chunk: &str) -> Option<String> {
        match (chunk.strip_prefix(".."), self.pending.as_mut()) {
            (Some(more), Some(p)) => {
                p.push(' ');
                p.push_str(more);
                None
            }
            _ => self.pending.replace(chunk.to_string()),
        }
    }

    /// The text in progress, ending it.
    pub fn flush(&mut self) -> Option<String> {
        self.pending.take()
    }
}

/// What a source knows of the run besides the samples, for [`FlightMetrics::summary`].
#[derive(Debug, Clone, PartialEq)]
pub struct RunFacts {
    /// Scenario (or run) name.
    pub scenario: String,
    /// Seed, if known.
    pub seed: Option<u64>,
    /// Number of UAVs.
    pub uavs: usize,
    /// End of the run, seconds: a reconnect still open counts to here.
    pub sim_time_s: f64,
    /// Wall time, seconds.
    pub wall_time_s: f64,
    /// When every UAV arrived, seconds.
    pub time_to_target_s: Option<f64>,
    /// Vehicles lost, if known.
    pub lost_vehicles: Option<usize>,
    /// Peer frames sent (times receivers) and delivered.
    pub radio_frames: (u64, u64),
    /// Refused inputs, if known (see [`Summary::rejected_inputs`]).
    pub rejected_inputs: Option<u64>,
    /// Identity alarms and safety-push holds, if known ([`Summary::identity_alarms`],
    /// [`Summary::push_holds`]).
    pub alarms: Option<(u64, u64)>,
    /// Vehicles whose companion died for good, if known ([`Summary::silent_vehicles`]).
    pub silent: Option<Vec<SilentVehicle>>,
}

/// What one connectivity sample found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Connectivity {
    /// The usable-link graph of the vehicles still flying is connected.
    pub connected: bool,
    /// Its lambda_2, when this sample computed it (see [`LAMBDA2_PERIOD_S`]).
    pub lambda2: Option<f64>,
}

/// The one accumulator of the flight metrics.
#[derive(Debug)]
pub struct FlightMetrics {
    /// Controller name.
    controller: String,
    /// l_min, metres.
    l_min: f64,
    /// The mission's obstacles.
    obstacles: Vec<Obstacle>,
    /// Length of the planned route, metres.
    route_length_m: f64,
    /// Smallest UAV-UAV distance so far, metres.
    min_uav: f64,
    /// Smallest obstacle-edge clearance so far, metres.
    min_obs: f64,
    /// Safety-sample pairs closer than l_min: UAV-UAV, UAV-obstacle.
    violations: (u64, u64),
    /// Connectivity samples; of them connected; of them with every designed link usable.
    samples: u64,
    connected: u64,
    designed: u64,
    /// Smallest lambda_2 so far, and when the next sparse sample is due, seconds.
    min_l2: f64,
    lambda2_due: f64,
    /// Sum of squared slot errors (m^2) and their count.
    err_sq: f64,
    err_n: u64,
    /// Largest designed link length / usable range.
    max_ratio: f64,
    /// Smallest scale heard.
    min_scale: Option<f64>,
    /// Start of the current disconnection, seconds, and the longest one closed so far.
    broken_since: Option<f64>,
    max_reconnect: f64,
    /// Spatial hashes: the l_min pairs, the usable-link pairs.
    near_grid: Grid,
    link_grid: Grid,
    /// Vehicle index -> dense index of the last connectivity sample.
    dense_of: Vec<usize>,
    /// The last connectivity sample's usable links, dense indices.
    edges: Vec<(usize, usize)>,
}

impl FlightMetrics {
    /// Nothing sampled yet, for `mission`; `route_length_m` of its planned route.
    pub fn new(mission: &Mission, route_length_m: f64) -> Self {
        Self {
            controller: mission.controller.name().to_string(),
            l_min: mission.law.l_min,
            obstacles: mission.obstacles.clone(),
            route_length_m,
            min_uav: f64::INFINITY,
            min_obs: f64::INFINITY,
            violations: (0, 0),
            samples: 0,
            connected: 0,
            designed: 0,
            min_l2: f64::INFINITY,
            lambda2_due: 0.0,
            err_sq: 0.0,
            err_n: 0,
            max_ratio: 0.0,
            min_scale: None,
            broken_since: None,
            max_reconnect: 0.0,
            near_grid: Grid::new(),
            link_grid: Grid::new(),
            dense_of: Vec::new(),
            edges: Vec::new(),
        }
    }

    /// One safety sample: the l_min distances between the vehicles not `lost` and to the
    /// obstacles. Only pairs closer than max(l_min, the smallest distance so far) can
    /// change the figures; before the first sample that is every pair.
    pub fn safety(&mut self, pos: &[Ne], lost: &[bool]) {
        self.safety_with(pos, lost, &[]);
    }

    /// [`FlightMetrics::safety`], with the vehicles `fc_flown` (silent, flown by their
    /// FC's failsafe) in the l_min distances between vehicles but not in the obstacle
    /// clearance: their FC flies them, not the control law (a PX4 Return flies straight
    /// home). A shorter `fc_flown` leaves the rest out of it.
    pub fn safety_with(&mut self, pos: &[Ne], lost: &[bool], fc_flown: &[bool]) {
        let l_min = self.l_min;
        let reach = l_min.max(self.min_uav);
        let live = |k: &usize| !lost[*k];
        self.near_grid
            .rebuild((0..pos.len()).filter(live).map(|k| (k, pos[k])), reach);
        for i in (0..pos.len()).filter(live) {
            let pi = pos[i];
            let (min_uav, viol) = (&mut self.min_uav, &mut self.violations.0);
            self.near_grid.for_each_near(pi, reach, |j| {
                if j < i {
                    let d = (pi - pos[j]).norm();
                    *min_uav = min_uav.min(d);
                    if d < l_min {
                        *viol += 1;
                    }
                }
            });
            if fc_flown.get(i).copied().unwrap_or(false) {
                continue;
            }
            for o in &self.obstacles {
                let c = o.edge_distance(pi);
                self.min_obs = self.min_obs.min(c);
                if c < l_min {
                    self.violations.1 += 1;
                }
            }
        }
    }

    /// One connectivity sample at `t` (seconds): the usable-link graph (d <= min(R_c,i,
    /// R_c,j)) of the vehicles not `lost`, and the `designed` links (vehicle index pairs:
    /// the current occupants of each designed link's slots; links of a lost vehicle are
    /// skipped).
    pub fn connectivity(
        &mut self,
        t: f64,
        pos: &[Ne],
        rc: &[f64],
        lost: &[bool],
        designed: impl IntoIterator<Item = (usize, usize)>,
    ) -> Connectivity {
        let n = pos.len();
        let live: Vec<usize> = (0..n).filter(|&k| !lost[k]).collect();
        let rc_max = live.iter().map(|&k| rc[k]).fold(0.0, f64::max);
        self.link_grid
            .rebuild(live.iter().map(|&k| (k, pos[k])), rc_max);
        self.dense_of.clear();
        self.dense_of.resize(n, usize::MAX);
        for (ii, &i) in live.iter().enumerate() {
            self.dense_of[i] = ii;
        }
        self.edges.clear();
        for (ii, &i) in live.iter().enumerate() {
            let (edges, dense_of) = (&mut self.edges, &self.dense_of);
            self.link_grid.for_each_near(pos[i], rc[i], |j| {
                let jj = dense_of[j];
                if jj < ii && (pos[i] - pos[j]).norm() <= rc[i].min(rc[j]) {
                    edges.push((jj, ii));
                }
            });
        }
        self.samples += 1;
        let connected = is_connected(live.len(), self.edges.iter().copied());
        if connected {
            self.connected += 1;
            if let Some(since) = self.broken_since.take() {
                self.max_reconnect = self.max_reconnect.max(t - since);
            }
        } else if self.broken_since.is_none() {
            self.broken_since = Some(t);
        }
        let lambda2 = if live.len() <= LAMBDA2_DENSE_MAX || (connected && t >= self.lambda2_due) {
            if live.len() > LAMBDA2_DENSE_MAX {
                self.lambda2_due = t + LAMBDA2_PERIOD_S;
            }
            Some(algebraic_connectivity(
                live.len(),
                self.edges.iter().copied(),
            ))
        } else if !connected {
            // A disconnected graph's lambda_2 is 0 without the eigenproblem.
            Some(0.0)
        } else {
            None
        };
        if let Some(l2) = lambda2 {
            self.min_l2 = self.min_l2.min(l2);
        }
        let mut all = true;
        for (a, b) in designed {
            if lost[a] || lost[b] {
                continue;
            }
            let ratio = (pos[a] - pos[b]).norm() / rc[a].min(rc[b]);
            self.max_ratio = self.max_ratio.max(ratio);
            if ratio > 1.0 {
                all = false;
            }
        }
        if all {
            self.designed += 1;
        }
        Connectivity { connected, lambda2 }
    }

    /// The last connectivity sample's usable links, as pairs of dense indices (the
    /// vehicles not lost, in index order).
    pub fn usable_links(&self) -> &[(usize, usize)] {
        &self.edges
    }

    /// One vehicle at `pos` whose slot target is `slot` (north, east, metres).
    pub fn slot_error(&mut self, pos: Ne, slot: Ne) {
        self.err_sq += (pos - slot).norm_squared();
        self.err_n += 1;
    }

    /// A formation scale the source heard.
    pub fn scale(&mut self, s: f64) {
        self.min_scale = Some(self.min_scale.map_or(s, |m| m.min(s)));
    }

    /// The summary of the run so far.
    pub fn summary(&self, run: RunFacts, repairs: &RepairTally) -> Summary {
        let frac = |a: u64| {
            if self.samples == 0 {
                0.0
            } else {
                a as f64 / self.samples as f64
            }
        };
        let t = run.sim_time_s;
        Summary {
            scenario: run.scenario,
            controller: self.controller.clone(),
            seed: run.seed,
            uavs: run.uavs,
            sim_time_s: t,
            wall_time_s: run.wall_time_s,
            reached_target: run.time_to_target_s.is_some(),
            time_to_target_s: run.time_to_target_s,
            min_uav_distance_m: self.min_uav,
            min_obstacle_clearance_m: (!self.obstacles.is_empty()).then_some(self.min_obs),
            uav_distance_violations: self.violations.0,
            obstacle_clearance_violations: self.violations.1,
            connected_fraction: frac(self.connected),
            designed_links_usable_fraction: frac(self.designed),
            min_lambda2: if self.min_l2.is_finite() {
                self.min_l2
            } else {
                0.0
            },
            formation_rms_error_m: if self.err_n == 0 {
                0.0
            } else {
                (self.err_sq / self.err_n as f64).sqrt()
            },
            repairs: repairs.repairs(),
            max_reconnect_s: self
                .broken_since
                .map_or(self.max_reconnect, |s| self.max_reconnect.max(t - s)),
            lost_vehicles: run.lost_vehicles,
            reassignments: repairs.reassignments,
            repair_disagreements: repairs.disagreements,
            max_designed_link_ratio: self.max_ratio,
            min_scale: self.min_scale,
            route_length_m: self.route_length_m,
            radio_frames_sent: run.radio_frames.0,
            radio_frames_delivered: run.radio_frames.1,
            rejected_inputs: run.rejected_inputs,
            identity_alarms: run.alarms.map(|a| a.0),
            push_holds: run.alarms.map(|a| a.1),
            silent_vehicles: run.silent,
            localisation: Vec::new(),
            radio_load: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cmufc_core::agent::RepairEvent;
    use cmufc_core::formation::{Shape, Topology};
    use cmufc_core::geo::{GeoOrigin, ne};
    use cmufc_core::mission::Controller;
    use cmufc_core::params::{ChannelParams, LawParams};
    use cmufc_core::proto::MavMessage;

    /// l_min = 10 m (the default), one obstacle of radius 40 m at (0, 500).
    fn mission() -> Mission {
        Mission {
            origin: GeoOrigin::default(),
            altitude_m: 100.0,
            start: ne(0.0, 0.0),
            target: ne(0.0, 1000.0),
            uavs: 3,
            shape: Shape::V,
            topology: Topology::Tree,
            spacing_m: 60.0,
            min_spacing_m: 20.0,
            obstacles: vec![Obstacle {
                center: ne(0.0, 500.0),
                radius: 40.0,
            }],
            interferers: vec![],
            arrival_radius_m: 10.0,
            controller: Controller::Cmufc,
            law: LawParams::default(),
            channel: ChannelParams::default(),
            homes: Vec::new(),
            sense_interference: false,
        }
    }

    fn facts(t: f64) -> RunFacts {
        RunFacts {
            scenario: "hand-made".into(),
            seed: Some(7),
            uavs: 3,
            sim_time_s: t,
            wall_time_s: 0.0,
            time_to_target_s: None,
            lost_vehicles: Some(0),
            radio_frames: (0, 0),
            rejected_inputs: None,
            alarms: None,
            silent: None,
        }
    }

    /// Three vehicles on the east axis at these positions, R_c = 100 m each.
    fn line(east: [f64; 3]) -> (Vec<Ne>, Vec<f64>) {
        (east.iter().map(|&e| ne(0.0, e)).collect(), vec![100.0; 3])
    }

    #[test]
    fn connected_fraction_and_the_longest_reconnect() {
        // Given a chain 0-1-2 that breaks at t = 1 and joins again at t = 3,
        // when sampled at t = 0..4, then 3 of 5 samples are connected and the break
        // lasted 2 s.
        let mut m = FlightMetrics::new(&mission(), 0.0);
        let lost = [false; 3];
        for (t, far) in [
            (0.0, 100.0),
            (1.0, 300.0),
            (2.0, 300.0),
            (3.0, 100.0),
            (4.0, 100.0),
        ] {
            let (pos, rc) = line([0.0, 50.0, far]);
            let c = m.connectivity(t, &pos, &rc, &lost, []);
            assert_eq!(c.connected, far < 200.0, "t {t}");
        }
        let s = m.summary(facts(4.0), &RepairTally::new(3));
        assert_eq!(s.connected_fraction, 3.0 / 5.0);
        assert_eq!(s.max_reconnect_s, 2.0);
        // A break still open at the end counts to the end.
        let (pos, rc) = line([0.0, 50.0, 300.0]);
        m.connectivity(5.0, &pos, &rc, &lost, []);
        assert_eq!(
            m.summary(facts(9.0), &RepairTally::new(3)).max_reconnect_s,
            4.0
        );
    }

    #[test]
    fn lambda2_of_a_path_a_triangle_and_a_broken_graph() {
        // Path 0-1-2 (0 and 2 are 100 m apart, within R_c = 100 m: a triangle; 150 m: a
        // path). lambda_2 of a triangle is 3, of a 3-path 1, of a disconnected graph 0.
        let lost = [false; 3];
        let mut m = FlightMetrics::new(&mission(), 0.0);
        let (pos, rc) = line([0.0, 50.0, 100.0]);
        let c = m.connectivity(0.0, &pos, &rc, &lost, []);
        assert!((c.lambda2.unwrap() - 3.0).abs() < 1e-9, "{c:?}");
        let (pos, rc) = line([0.0, 75.0, 150.0]);
        let c = m.connectivity(1.0, &pos, &rc, &lost, []);
        assert!((c.lambda2.unwrap() - 1.0).abs() < 1e-9, "{c:?}");
        assert_eq!(m.usable_links(), &[(0, 1), (1, 2)]);
        let s = m.summary(facts(1.0), &RepairTally::new(3));
        assert!((s.min_lambda2 - 1.0).abs() < 1e-9, "{s:?}");
        let (pos, rc) = line([0.0, 75.0, 400.0]);
        assert_eq!(m.connectivity(2.0, &pos, &rc, &lost, []).lambda2, Some(0.0));
        assert_eq!(m.summary(facts(2.0), &RepairTally::new(3)).min_lambda2, 0.0);
    }

    #[test]
    fn a_lost_vehicle_leaves_the_graph_and_its_links() {
        // Vehicle 2 is far away but lost: the other two are connected, and its designed
        // link does not count.
        let mut m = FlightMetrics::new(&mission(), 0.0);
        let (pos, rc) = line([0.0, 50.0, 900.0]);
        let lost = [false, false, true];
        let c = m.connectivity(0.0, &pos, &rc, &lost, [(0, 1), (1, 2)]);
        assert!(c.connected);
        let s = m.summary(facts(0.0), &RepairTally::new(3));
        assert_eq!(s.designed_links_usable_fraction, 1.0);
        assert_eq!(s.max_designed_link_ratio, 0.5);
    }

    #[test]
    fn designed_links_beyond_range_and_their_ratio() {
        let mut m = FlightMetrics::new(&mission(), 0.0);
        let lost = [false; 3];
        // 0-1 is 50 m, 1-2 is 120 m (ratio 1.2): not every designed link is usable.
        let (pos, rc) = line([0.0, 50.0, 170.0]);
        m.connectivity(0.0, &pos, &rc, &lost, [(0, 1), (1, 2)]);
        let (pos, rc) = line([0.0, 50.0, 100.0]);
        m.connectivity(1.0, &pos, &rc, &lost, [(0, 1), (1, 2)]);
        let s = m.summary(facts(1.0), &RepairTally::new(3));
        assert_eq!(s.designed_links_usable_fraction, 0.5);
        assert!((s.max_designed_link_ratio - 1.2).abs() < 1e-12, "{s:?}");
    }

    #[test]
    fn l_min_violations_count_pairs_per_sample() {
        // Given l_min = 10 m: 0-1 at 5 m violate, 1-2 at 30 m do not; vehicle 2 is 20 m
        // inside the obstacle's edge (clearance -20 m).
        let mut m = FlightMetrics::new(&mission(), 0.0);
        let pos = vec![ne(0.0, 0.0), ne(0.0, 5.0), ne(0.0, 480.0)];
        let lost = [false; 3];
        m.safety(&pos, &lost);
        m.safety(&pos, &lost);
        // A lost vehicle is not sampled.
        m.safety(&pos, &[false, true, true]);
        let s = m.summary(facts(0.0), &RepairTally::new(3));
        assert_eq!(s.uav_distance_violations, 2);
        assert_eq!(s.obstacle_clearance_violations, 2);
        assert_eq!(s.min_uav_distance_m, 5.0);
        assert_eq!(s.min_obstacle_clearance_m, Some(-20.0));
    }

    #[test]
    fn slot_error_scale_and_unknowns() {
        let mut m = FlightMetrics::new(&mission(), 123.0);
        let s = m.summary(facts(0.0), &RepairTally::new(3));
        // Nothing heard: no scale, not a made-up 1.
        assert_eq!(s.min_scale, None);
        assert_eq!(s.formation_rms_error_m, 0.0);
        m.slot_error(ne(3.0, 0.0), ne(0.0, 0.0));
        m.slot_error(ne(0.0, 0.0), ne(0.0, 4.0));
        m.scale(0.8);
        m.scale(0.9);
        let s = m.summary(facts(0.0), &RepairTally::new(3));
        assert!((s.formation_rms_error_m - 12.5f64.sqrt()).abs() < 1e-12);
        assert_eq!(s.min_scale, Some(0.8));
        assert_eq!(s.route_length_m, 123.0);
        assert_eq!(s.seed, Some(7));
        let j = serde_json::to_value(m.summary(
            RunFacts {
                seed: None,
                rejected_inputs: None,
                lost_vehicles: None,
                ..facts(0.0)
            },
            &RepairTally::new(3),
        ))
        .unwrap();
        for k in ["seed", "rejected_inputs", "lost_vehicles"] {
            assert!(j[k].is_null(), "{k}: {j}");
        }
    }

    #[test]
    fn refused_inputs_counts_every_reason_but_the_own_id_echo() {
        // Each reason a distinct power of two: the sum shows which were counted.
        let r = Rejects {
            bad_value: 1,
            unknown_peer: 2,
            spoofed_own_id: 1 << 20,
            bad_status: 4,
            foreign_fc: 8,
            out_of_order: 16,
            duplicate: 32,
            bad_time: 64,
            flood: 128,
            implausible: 256,
        };
        assert_eq!(refused_inputs(&r), 511);
        assert_eq!(r.total() - refused_inputs(&r), r.spoofed_own_id);
    }

    fn chunks(e: &RepairEvent) -> Vec<String> {
        cmufc_core::tlog::texts(
            mavlink::dialects::ardupilotmega::MavSeverity::MAV_SEVERITY_NOTICE,
            &e.to_string(),
        )
        .into_iter()
        .map(|m| match m {
            MavMessage::STATUSTEXT(s) => {
                let b = &s.text[..];
                let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
                String::from_utf8_lossy(&b[..end]).into_owned()
            }
            _ => unreachable!(),
        })
        .collect()
    }

    #[test]
    fn announcements_reassembled_from_their_chunks() {
        // A long list of lost vehicles pushes the refills into a continuation chunk.
        let moved = RepairEvent::Reassigned {
            epoch: 3,
            problems: (10..30u8).map(Into::into).collect(),
            moves: vec![(6u8.into(), 4, 3)],
            own_slot: 2,
            digest: 0xabcd,
        };
        let still = RepairEvent::Reassigned {
            epoch: 4,
            problems: vec![],
            moves: vec![],
            own_slot: 2,
            digest: 0xabcd,
        };
        let dis = RepairEvent::Disagreement {
            peer: 5u8.into(),
            epoch: 4,
            digest: 1,
            peer_epoch: 5,
        };
        assert!(chunks(&moved).len() > 1 && !chunks(&moved)[0].contains(" slot "));
        let mut r = Reassembler::default();
        let mut tally = RepairTally::new(3);
        let texts: Vec<String> = [&moved, &still, &moved, &dis]
            .into_iter()
            .flat_map(chunks)
            .chain(["target reached".to_string()])
            .collect();
        for c in &texts {
            if let Some(a) = r.push(c).and_then(|t| Announcement::parse(&t)) {
                tally.announced(1, a);
            }
        }
        assert_eq!(r.flush().as_deref(), Some("target reached"));
        assert_eq!(tally.reassignments, 3);
        assert_eq!(tally.repairs(), 2);
        assert_eq!(tally.disagreements, 1);
    }

    #[test]
    fn repairs_are_the_most_one_vehicle_saw() {
        let mut t = RepairTally::new(3);
        t.reassigned(0, true);
        t.reassigned(1, true);
        t.reassigned(1, true);
        t.reassigned(2, false);
        assert_eq!((t.repairs(), t.reassignments), (2, 4));
    }
}
