//! The agent's self-repair (Sec. 3.3): when the set of problem vehicles changes, the
//! assignment of vehicles to slots is recomputed ([`crate::repair::assign`]) or adopted from
//! a peer; the relay bias of the repair chain; the events for the logs.

use super::Agent;
use crate::geo::Ne;
use crate::gossip::{VACANT, occupant_digest};
use crate::kin::Kin;
use crate::repair::{Assignment, Reach, assign};
use crate::swarm_id::SwarmId;

/// How near the target our leader must be for a peer's word that its assignment is frozen
/// to freeze ours, m (a forged word cannot stop the repair elsewhere on the route).
pub const ARRIVAL_HEARD_M: f64 = 50.0;

/// A self-repair decision or a disagreement, for the logs (see [`Agent::take_events`]).
#[derive(Debug, Clone, PartialEq)]
pub enum RepairEvent {
    /// The set of problem vehicles changed and the assignment was recomputed.
    Reassigned {
        /// New epoch.
        epoch: u16,
        /// The problem vehicles.
        problems: Vec<SwarmId>,
        /// Refills: (vehicle, from slot, to slot).
        moves: Vec<(SwarmId, usize, usize)>,
        /// Our slot now.
        own_slot: usize,
        /// Digest of the assignment.
        digest: u16,
    },
    /// A peer with the same problem vehicles published a different assignment.
    Disagreement {
        /// The peer.
        peer: SwarmId,
        /// Our epoch and digest.
        epoch: u16,
        /// Our digest.
        digest: u16,
        /// The peer's epoch.
        peer_epoch: u16,
    },
}

impl std::fmt::Display for RepairEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Reassigned {
                epoch,
                problems,
                moves,
                own_slot,
                digest,
            } => {
                write!(f, "repair epoch {epoch}: lost {problems:?}")?;
                for (v, from, to) in moves {
                    write!(f, ", {v} slot {from}->{to}")?;
                }
                write!(f, "; own slot {own_slot}, digest {digest:04x}")
            }
            Self::Disagreement {
                peer,
                epoch,
                digest,
                peer_epoch,
            } => write!(
                f,
                "repair disagreement with {peer}: ours epoch {epoch} digest {digest:04x}, theirs epoch {peer_epoch}"
            ),
        }
    }
}

/// The self-repair's memory (Sec. 3.3).
#[derive(Debug, Clone)]
pub(super) struct RepairState {
    /// Alive set the assignment was computed from.
    pub(super) alive: Vec<bool>,
    pub(super) assignment: Assignment,
    /// `assignment` as the swarm status's occupant list, and the vehicles it places: kept
    /// with the assignment, so a received status is compared without rebuilding them.
    pub(super) occupant: Vec<u16>,
    pub(super) placed: Vec<bool>,
    /// [`occupant_digest`] of `occupant`: what a paged status says of it.
    pub(super) digest: u32,
    pub(super) epoch: u16,
    pub(super) repairs: u64,
    pub(super) disagreements: u64,
    pub(super) events: Vec<RepairEvent>,
}

/// The swarm status's occupant list of `a`: the vehicle in each slot, [`VACANT`] if none.
pub(super) fn occupant_list(a: &Assignment) -> Vec<u16> {
    a.occupant
        .iter()
        .map(|o| o.map_or(VACANT, |v| v as u16))
        .collect()
}

/// Which of `n` vehicles an occupant list places, or None if it places one twice (no
/// assignment does: such a list is not adopted).
pub(super) fn present(occupant: &[u16], n: usize) -> Option<Vec<bool>> {
    let mut p = vec![false; n];
    for &v in occupant.iter().filter(|&&v| v != VACANT) {
        let x = p.get_mut(usize::from(v))?;
        if std::mem::replace(x, true) {
            return None;
        }
    }
    Some(p)
}

impl Agent {
    /// Replaces the assignment, keeping what is derived from it in step.
    pub(super) fn set_assignment(&mut self, a: Assignment) {
        self.repair.occupant = occupant_list(&a);
        self.repair.placed = present(&self.repair.occupant, a.occupant.len()).unwrap_or_default();
        self.repair.digest = occupant_digest(&self.repair.occupant);
        self.forget_gathered(self.repair.digest);
        self.repair.assignment = a;
        self.follow_cache = None;
    }

    /// Takes `occupant` (a peer's list, validated: same vehicles as ours) as our assignment.
    pub(super) fn adopt(&mut self, occupant: &[u16], peer_epoch: u16) {
        let n = occupant.len();
        let mut a = Assignment {
            occupant: occupant
                .iter()
                .map(|&v| (v != VACANT).then_some(usize::from(v)))
                .collect(),
            slot_of: vec![None; n],
            moves: Vec::new(),
        };
        for (s, o) in a.occupant.iter().enumerate() {
            if let Some(v) = *o {
                a.slot_of[v] = Some(s);
                if v != s {
                    // Every vehicle moves at most once, from its designed slot.
                    a.moves.push(crate::repair::Move {
                        vehicle: v,
                        from: v,
                        to: s,
                    });
                }
            }
        }
        self.repair.epoch = self.repair.epoch.max(peer_epoch);
        self.set_assignment(a);
    }

    /// Recomputes the assignment when the set of problem vehicles changed (after the
    /// start only: before it, a vehicle not heard yet is still booting).
    pub(super) fn update_assignment(&mut self, now: f64) {
        let n = self.peers.len();
        // The baseline (ALGORITHM.md item 12) does not repair.
        let baseline = self.ctx.mission.controller != crate::mission::Controller::Cmufc;
        if !self.started || baseline || self.frozen_at_target() {
            return;
        }
        let is_alive =
            |v: usize| v == self.own_slot || self.news_fresh(v, now, self.repair.alive[v]);
        if (0..n).all(|v| is_alive(v) == self.repair.alive[v]) {
            return;
        }
        let alive: Vec<bool> = (0..n).map(is_alive).collect();
        let own = self.own.map(|o| o.kin);
        let states: Vec<Option<Kin>> = (0..n)
            .map(|v| {
                if v == self.own_slot {
                    own
                } else {
                    self.peer_view(v, now).or(self.peers[v].map(|s| s.kin))
                }
            })
            .collect();
        let law = &self.ctx.mission.law;
        let reach = Reach {
            v_max: law.v_max,
            a_max: law.a_formation.min(law.a_max),
        };
        let a = assign(
            &self.ctx.layering,
            &alive,
            &states,
            |s| self.ctx.desired_slot(&self.law, s),
            reach,
        );
        self.repair.alive = alive;
        if a == self.repair.assignment {
            return;
        }
        self.repair.epoch = self.repair.epoch.wrapping_add(1);
        if !a.moves.is_empty() {
            self.repair.repairs += 1;
        }
        let problems = (0..n)
            .filter(|&v| !self.repair.alive[v])
            .map(|v| self.cfg.slots[v])
            .collect();
        let moves = a
            .moves
            .iter()
            .map(|m| (self.cfg.slots[m.vehicle], m.from, m.to))
            .collect();
        self.repair.events.push(RepairEvent::Reassigned {
            epoch: self.repair.epoch,
            problems,
            moves,
            own_slot: a.slot_of[self.own_slot].unwrap_or(self.own_slot),
            digest: a.digest(),
        });
        self.set_assignment(a);
    }

    /// At the target the assignment is frozen: vehicles that end their mission one by one
    /// (and so stop flying the formation) are not repaired around. Frozen once our leader
    /// is there, or once a peer said its assignment is frozen while ours is within
    /// [`ARRIVAL_HEARD_M`] of the target: in a large formation the copies of the leader
    /// arrive seconds apart, and the first vehicles to end their missions were taken for
    /// lost by those whose copy had not (a 250-vehicle nested V logged a repair storm there).
    pub(super) fn frozen_at_target(&self) -> bool {
        let remaining = self.law.route.length() - self.law.sigma;
        self.law.escape.is_none()
            && (remaining <= 0.5 || (self.heard_arrived && remaining <= ARRIVAL_HEARD_M))
    }

    /// Relay (Sec. 3.3): the repair UAV that took a problem vehicle's slot, and the one
    /// that took its slot in turn, reach toward where the problem vehicle was last heard
    /// going, within `relay_window_s` of its last news, by at most one designed link and
    /// no further than their own R_c leaves spare over their longest link.
    pub(super) fn relay_bias(&self, now: f64, slot: usize) -> Ne {
        let moves = &self.repair.assignment.moves;
        let Some(mut i) = moves.iter().position(|m| m.vehicle == self.own_slot) else {
            return Ne::zeros();
        };
        let mut depth = 0;
        while let Some(j) = moves.iter().position(|m| m.from == moves[i].to) {
            i = j;
            depth += 1;
            if depth > 1 {
                return Ne::zeros();
            }
        }
        // The head of the chain filled the designed slot of problem vehicle p.
        let p = moves[i].to;
        let heard = self.news[p].t;
        let Some(last) = self.peers[p].filter(|_| heard.is_finite()) else {
            return Ne::zeros();
        };
        let age = now - heard;
        if self.repair.alive[p] || !(0.0..=self.cfg.relay_window_s).contains(&age) {
            return Ne::zeros();
        }
        let toward = last.kin.pos + last.kin.vel * (now - last.t).clamp(0.0, 3.0);
        let here = self.ctx.desired_slot(&self.law, slot);
        let d = toward - here;
        let dist = d.norm();
        if dist < 1e-6 {
            return Ne::zeros();
        }
        let scale = self.law.scale;
        let f = &self.ctx.formation;
        let longest = f
            .links()
            .iter()
            .zip(f.link_lengths())
            .filter(|((a, b), _)| *a == slot || *b == slot)
            .map(|(_, &l)| l * scale)
            .fold(0.0, f64::max);
        let spare = self.ctx.mission.law.scale_margin * self.ctx.comm_range(here) - longest;
        let reach = dist.min(f.longest_link() * scale).min(spare.max(0.0));
        d * (reach / dist)
    }

    /// True when this vehicle's group (itself and the vehicles it has news of) is no
    /// majority of the formation: it is the one cut off.
    pub(super) fn is_straggler(&self) -> bool {
        let n = self.repair.alive.len();
        n > 1 && 2 * self.repair.alive.iter().filter(|&&a| a).count() <= n
    }

    /// Repair decisions and disagreements since the last call, oldest first.
    pub fn take_events(&mut self) -> Vec<RepairEvent> {
        std::mem::take(&mut self.repair.events)
    }

    /// The slot this vehicle flies now (its designed slot unless a repair moved it).
    pub fn assigned_slot(&self) -> usize {
        self.repair.assignment.slot_of[self.own_slot].unwrap_or(self.own_slot)
    }

    /// The current assignment.
    pub fn assignment(&self) -> &Assignment {
        &self.repair.assignment
    }

    /// Assignment epoch.
    pub fn epoch(&self) -> u16 {
        self.repair.epoch
    }

    /// Reassignments that moved at least one vehicle.
    pub fn repairs(&self) -> u64 {
        self.repair.repairs
    }

    /// Peer assignments seen that disagreed with ours.
    pub fn disagreements(&self) -> u64 {
        self.repair.disagreements
    }
}
