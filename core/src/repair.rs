//! Layered recursive self-repair of the formation (paper Sec. 3.3, ALGORITHM.md item 11).
//! Pure: the designed formation, who is alive and where everyone is go in; the assignment of
//! vehicles to slots comes out.
//!
//! - **Layering.** The root is the slot with the most designed links (tie: the one nearer the
//!   target, i.e. furthest forward in the formation frame; then the lowest slot index, which
//!   is the lowest position in the mission's vehicle list). Layer k is the hop distance from
//!   the root over designed links; within a layer slots are ordered left to right.
//! - **Weights.** `w = BETA_Q * (layers - layer) + BETA_P * (layer_size - index_in_layer)`,
//!   with `BETA_Q >> BETA_P`: any slot outweighs every slot of a deeper layer, and within a
//!   layer the left one outweighs the right one.
//! - **Tree.** Each slot's parent is its highest-weight neighbour in the layer ahead; its
//!   children are the slots whose parent it is.
//! - **Refill.** A slot whose vehicle is a problem (lost, or cut off) is vacant. Vacant slots
//!   are refilled highest weight first: among the alive vehicles in the vacancy's subtree at
//!   the smallest depth below it (its children, or, if those are vacant too, the next layer),
//!   the one that reaches the slot fastest (from position, velocity, v_max and a_max; within
//!   [`TIE_S`] of the fastest, the higher-weight one) becomes the repair UAV. The slot it
//!   leaves is refilled the same way, recursively down the tree, until a vacancy has no
//!   alive vehicle below it. Moves only go toward the root, so the refill ends.
//! - **Weights after the repair** are those of the slots the vehicles now hold (the paper's
//!   "the repair UAV sums the new weight and its own weight" reduces to taking the slot's
//!   weight, since weights belong to slots of the unchanged topology).
//! - **Majority.** Only a group that holds a strict majority of the formation repairs; a
//!   vehicle cut off in a minority keeps its designed slot and flies back toward it. Two
//!   halves of a split therefore never both claim the same slots.
//!
//! Every daemon runs [`assign`] on the same shared state and gets the same assignment, with
//! no negotiation; the [`Assignment::digest`] it publishes makes a disagreement visible.

use crate::formation::Formation;
use crate::geo::Ne;
use crate::kin::Kin;

/// Layer weight beta_q.
pub const BETA_Q: f64 = 1000.0;
/// Position weight beta_p (<< beta_q).
pub const BETA_P: f64 = 1.0;
/// Reach times within this of the fastest candidate's count as a tie, seconds: the
/// candidates' views of each other differ by a few tenths of a second of extrapolation, and
/// a tie is broken by weight, which every daemon agrees on.
pub const TIE_S: f64 = 1.0;

/// The layered tree of a formation (fixed for a mission).
#[derive(Debug, Clone, PartialEq)]
pub struct Layering {
    /// The root slot.
    pub root: usize,
    /// Layer of each slot (0 = root). Slots not reachable over designed links get the
    /// layer after the deepest one.
    pub layer: Vec<u32>,
    /// Parent of each slot in the tree (None for the root).
    pub parent: Vec<Option<usize>>,
    /// Children of each slot, highest weight first.
    pub children: Vec<Vec<usize>>,
    /// Weight of each slot.
    pub weight: Vec<f64>,
}

impl Layering {
    /// Layers the designed formation.
    pub fn new(f: &Formation) -> Self {
        let n = f.len();
        let mut degree = vec![0usize; n];
        for &(a, b) in f.links() {
            degree[a] += 1;
            degree[b] += 1;
        }
        let root = (0..n)
            .min_by(|&a, &b| {
                degree[b]
                    .cmp(&degree[a])
                    .then(f.offset(b).x.total_cmp(&f.offset(a).x))
                    .then(a.cmp(&b))
            })
            .unwrap_or(0);
        // BFS hop distance over designed links.
        let mut layer = vec![u32::MAX; n];
        let mut queue = std::collections::VecDeque::new();
        if n > 0 {
            layer[root] = 0;
            queue.push_back(root);
        }
        while let Some(s) = queue.pop_front() {
            for &(a, b) in f.links() {
                let o = if a == s {
                    b
                } else if b == s {
                    a
                } else {
                    continue;
                };
                if layer[o] == u32::MAX {
                    layer[o] = layer[s] + 1;
                    queue.push_back(o);
                }
            }
        }
        let deepest = layer.iter().copied().filter(|&l| l != u32::MAX).max();
        let unreached = deepest.map_or(0, |d| d + 1);
        for l in &mut layer {
            if *l == u32::MAX {
                *l = unreached;
            }
        }
        let layers = layer.iter().copied().max().map_or(0, |m| m + 1);
        // Left to right within a layer: y ascending (y is to the right), then x descending.
        let mut weight = vec![0.0; n];
        for q in 0..layers {
            let mut in_layer: Vec<usize> = (0..n).filter(|&s| layer[s] == q).collect();
            in_layer.sort_by(|&a, &b| {
                f.offset(a)
                    .y
                    .total_cmp(&f.offset(b).y)
                    .then(f.offset(b).x.total_cmp(&f.offset(a).x))
                    .then(a.cmp(&b))
            });
            let m = in_layer.len();
            for (i, &s) in in_layer.iter().enumerate() {
                weight[s] = BETA_Q * f64::from(layers - q) + BETA_P * (m - i) as f64;
            }
        }
        let mut parent = vec![None; n];
        for s in 0..n {
            parent[s] = f
                .links()
                .iter()
                .filter_map(|&(a, b)| {
                    let o = if a == s {
                        b
                    } else if b == s {
                        a
                    } else {
                        return None;
                    };
                    (layer[o] + 1 == layer[s]).then_some(o)
                })
                .max_by(|&a, &b| weight[a].total_cmp(&weight[b]));
        }
        let mut children = vec![Vec::new(); n];
        for (s, p) in parent.iter().enumerate() {
            if let Some(p) = *p {
                children[p].push(s);
            }
        }
        for c in &mut children {
            c.sort_by(|&a, &b| weight[b].total_cmp(&weight[a]));
        }
        Self {
            root,
            layer,
            parent,
            children,
            weight,
        }
    }

    /// Number of slots.
    pub fn len(&self) -> usize {
        self.layer.len()
    }

    /// True when there are no slots.
    pub fn is_empty(&self) -> bool {
        self.layer.is_empty()
    }
}

/// Motion limits used to rank repair candidates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reach {
    /// Largest speed, m/s.
    pub v_max: f64,
    /// Largest acceleration, m/s^2.
    pub a_max: f64,
}

impl Reach {
    /// Time for a vehicle at `k` to reach `target`, seconds: it first cancels its velocity
    /// across the line of sight (`|v_perp| / a`), then accelerates along it from its closing
    /// speed to v_max and cruises. Deceleration at arrival is left out: it is the same for
    /// every candidate.
    pub fn time_to(&self, k: Kin, target: Ne) -> f64 {
        let a = self.a_max.max(1e-6);
        let vm = self.v_max.max(1e-6);
        let d_vec = target - k.pos;
        let d = d_vec.norm();
        if d < 1e-9 {
            return k.vel.norm() / a;
        }
        let u = d_vec / d;
        let vc = k.vel.dot(&u).min(vm);
        let v_perp = (k.vel - vc * u).norm();
        // Distance covered while accelerating from vc to v_max.
        let d_acc = (vm * vm - vc * vc.abs()) / (2.0 * a);
        let along = if d_acc >= d {
            (-vc + (vc * vc + 2.0 * a * d).max(0.0).sqrt()) / a
        } else {
            (vm - vc) / a + (d - d_acc) / vm
        };
        along + v_perp / a
    }
}

/// One refill: `vehicle` moves from slot `from` (None: it held no slot) to the vacant `to`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Move {
    /// The repair UAV (vehicle index = its designed slot).
    pub vehicle: usize,
    /// Slot it leaves.
    pub from: usize,
    /// Vacant slot it fills.
    pub to: usize,
}

/// Which vehicle flies which slot. Vehicles are numbered by their designed slot (the
/// mission's vehicle order).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Assignment {
    /// Vehicle in each slot (None = vacant).
    pub occupant: Vec<Option<usize>>,
    /// Slot of each vehicle (None = a problem vehicle, or one left without a slot).
    pub slot_of: Vec<Option<usize>>,
    /// The refills, in the order they were decided.
    pub moves: Vec<Move>,
}

impl Assignment {
    /// The designed assignment: vehicle k in slot k.
    pub fn identity(n: usize) -> Self {
        Self {
            occupant: (0..n).map(Some).collect(),
            slot_of: (0..n).map(Some).collect(),
            moves: Vec::new(),
        }
    }

    /// 16-bit FNV-1a digest of the occupants, published so that disagreements show.
    pub fn digest(&self) -> u16 {
        let mut h: u32 = 0x811c_9dc5;
        for o in &self.occupant {
            h ^= o.map_or(0xff, |v| (v & 0xff) as u32);
            h = h.wrapping_mul(0x0100_0193);
        }
        (h ^ (h >> 16)) as u16
    }
}

/// Assigns vehicles to slots.
///
/// `alive[v]` says whether vehicle v is alive and in this group; `state[v]` is its latest
/// known state (used to rank repair candidates; an alive vehicle without a state ranks
/// last); `slot_pos(s)` is the desired position of slot s now. Deterministic: the result
/// depends only on these inputs, never on the order in which they were learnt.
pub fn assign(
    lay: &Layering,
    alive: &[bool],
    state: &[Option<Kin>],
    slot_pos: impl Fn(usize) -> Ne,
    reach: Reach,
) -> Assignment {
    let n = lay.len();
    let mut a = Assignment::identity(n);
    for v in 0..n {
        if !alive.get(v).copied().unwrap_or(false) {
            a.occupant[v] = None;
            a.slot_of[v] = None;
        }
    }
    let n_alive = (0..n).filter(|&v| a.slot_of[v].is_some()).count();
    if 2 * n_alive <= n {
        // A minority keeps the design and flies back toward it.
        return a;
    }
    // Vacancies, refilled highest weight first.
    let mut vacant: Vec<usize> = (0..n).filter(|&s| a.occupant[s].is_none()).collect();
    let mut exhausted = vec![false; n];
    loop {
        vacant.retain(|&s| a.occupant[s].is_none() && !exhausted[s]);
        let Some(&s) = vacant
            .iter()
            .max_by(|&&x, &&y| lay.weight[x].total_cmp(&lay.weight[y]))
        else {
            break;
        };
        // Alive occupants of the subtree below s, nearest layer first.
        let mut frontier = lay.children[s].clone();
        let mut candidates = Vec::new();
        while !frontier.is_empty() && candidates.is_empty() {
            candidates = frontier
                .iter()
                .copied()
                .filter(|&c| a.occupant[c].is_some())
                .collect();
            frontier = frontier
                .iter()
                .flat_map(|&c| lay.children[c].iter().copied())
                .collect();
        }
        if candidates.is_empty() {
            exhausted[s] = true;
            continue;
        }
        let target = slot_pos(s);
        let time = |c: usize| {
            a.occupant[c]
                .and_then(|v| state.get(v).copied().flatten())
                .map_or(f64::INFINITY, |k| reach.time_to(k, target))
        };
        let best = candidates
            .iter()
            .map(|&c| time(c))
            .fold(f64::INFINITY, f64::min);
        let chosen = candidates
            .iter()
            .copied()
            .filter(|&c| {
                let t = time(c);
                t <= best + TIE_S || !best.is_finite()
            })
            .max_by(|&x, &y| lay.weight[x].total_cmp(&lay.weight[y]))
            .unwrap_or(candidates[0]);
        let Some(v) = a.occupant[chosen] else {
            exhausted[s] = true;
            continue;
        };
        a.occupant[chosen] = None;
        a.occupant[s] = Some(v);
        a.slot_of[v] = Some(s);
        a.moves.push(Move {
            vehicle: v,
            from: chosen,
            to: s,
        });
        vacant.push(chosen);
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formation::{Shape, Topology};
    use crate::geo::ne;
    use proptest::prelude::*;

    fn v5() -> (Formation, Layering) {
        let f = Formation::new(Shape::V, Topology::Tree, 5, 60.0);
        let l = Layering::new(&f);
        (f, l)
    }

    fn in_slots(f: &Formation) -> Vec<Option<Kin>> {
        (0..f.len())
            .map(|k| {
                Some(Kin {
                    pos: f.slot_offset_ne(k, 1.0, 0.0),
                    vel: Ne::zeros(),
                })
            })
            .collect()
    }

    const REACH: Reach = Reach {
        v_max: 30.0,
        a_max: 4.0,
    };

    #[test]
    fn v5_layers_apex_then_arms_and_left_outweighs_right() {
        let (_, l) = v5();
        assert_eq!(l.root, 0);
        assert_eq!(l.layer, vec![0, 1, 1, 2, 2]);
        assert_eq!(l.parent, vec![None, Some(0), Some(0), Some(1), Some(2)]);
        assert_eq!(l.children[0], vec![1, 2]);
        // Slot 1 is the left arm (y < 0).
        assert!(l.weight[1] > l.weight[2]);
        assert!(l.weight[2] > l.weight[3] && l.weight[3] > l.weight[4]);
        assert!(l.weight[0] - l.weight[1] > 500.0);
    }

    #[test]
    fn lost_apex_is_refilled_by_the_left_arm_and_the_refill_recurses() {
        // Worked example of docs/algorithm.md: apex 0 lost, the arms tie, the left one (1)
        // moves up, its child (3) refills slot 1, slot 3 stays vacant.
        let (f, l) = v5();
        let s = in_slots(&f);
        let a = assign(
            &l,
            &[false, true, true, true, true],
            &s,
            |k| f.slot_offset_ne(k, 1.0, 0.0),
            REACH,
        );
        assert_eq!(a.occupant, vec![Some(1), Some(3), Some(2), None, Some(4)]);
        assert_eq!(
            a.moves,
            vec![
                Move {
                    vehicle: 1,
                    from: 1,
                    to: 0
                },
                Move {
                    vehicle: 3,
                    from: 3,
                    to: 1
                }
            ]
        );
    }

    #[test]
    fn the_faster_child_repairs_when_clearly_faster() {
        let (f, l) = v5();
        let mut s = in_slots(&f);
        // The right arm (2) is already flying fast toward the apex slot.
        let apex = f.slot_offset_ne(0, 1.0, 0.0);
        let p2 = s[2].unwrap().pos;
        s[2] = Some(Kin {
            pos: p2,
            vel: (apex - p2).normalize() * 20.0,
        });
        let a = assign(
            &l,
            &[false, true, true, true, true],
            &s,
            |k| f.slot_offset_ne(k, 1.0, 0.0),
            REACH,
        );
        assert_eq!(a.slot_of[2], Some(0));
        assert_eq!(a.slot_of[4], Some(2));
        assert_eq!(a.slot_of[1], Some(1));
    }

    #[test]
    fn two_lost_higher_weight_first_and_a_lost_child_is_skipped() {
        let (f, l) = v5();
        let s = in_slots(&f);
        // 1 and 3 lost: slot 1 has no alive child, so nothing refills it; the tree from
        // the apex still holds 0, 2, 4.
        let a = assign(
            &l,
            &[true, false, true, false, true],
            &s,
            |k| f.slot_offset_ne(k, 1.0, 0.0),
            REACH,
        );
        assert_eq!(a.occupant, vec![Some(0), None, Some(2), None, Some(4)]);
        // 0 and 1 lost: the apex (higher weight) is refilled first, by 2 (its only alive
        // child); then 1 by 3, and 2 by 4.
        let a = assign(
            &l,
            &[false, false, true, true, true],
            &s,
            |k| f.slot_offset_ne(k, 1.0, 0.0),
            REACH,
        );
        assert_eq!(a.occupant[0], Some(2));
        assert_eq!(a.occupant[1], Some(3));
        assert_eq!(a.occupant[2], Some(4));
    }

    #[test]
    fn a_minority_keeps_the_design() {
        let (f, l) = v5();
        let s = in_slots(&f);
        let a = assign(
            &l,
            &[false, false, false, true, true],
            &s,
            |k| f.slot_offset_ne(k, 1.0, 0.0),
            REACH,
        );
        assert_eq!(a.occupant, vec![None, None, None, Some(3), Some(4)]);
        assert!(a.moves.is_empty());
    }

    #[test]
    fn reach_time_grows_with_distance_and_with_a_wrong_way_velocity() {
        let k = Kin {
            pos: ne(0.0, 0.0),
            vel: Ne::zeros(),
        };
        let t1 = REACH.time_to(k, ne(50.0, 0.0));
        let t2 = REACH.time_to(k, ne(100.0, 0.0));
        assert!(t2 > t1 && t1 > 0.0);
        // 50 m from rest at 4 m/s^2: sqrt(2 * 50 / 4) = 5 s.
        assert!((t1 - 5.0).abs() < 1e-9, "{t1}");
        let away = Kin {
            vel: ne(-10.0, 0.0),
            ..k
        };
        assert!(REACH.time_to(away, ne(50.0, 0.0)) > t1);
    }

    #[test]
    fn every_shape_and_topology_layers_into_a_tree() {
        for shape in [
            Shape::V,
            Shape::Line,
            Shape::Wedge,
            Shape::Grid,
            Shape::NestedV,
        ] {
            for topo in [
                Topology::String,
                Topology::Ring,
                Topology::Tree,
                Topology::Star,
            ] {
                for n in [1, 2, 5, 9, 16, 37] {
                    let f = Formation::new(shape, topo, n, 30.0);
                    let l = Layering::new(&f);
                    let roots = (0..n).filter(|&s| l.parent[s].is_none()).count();
                    assert_eq!(roots, 1, "{shape:?} {topo:?} {n}");
                    for s in 0..n {
                        if let Some(p) = l.parent[s] {
                            assert_eq!(l.layer[p] + 1, l.layer[s]);
                            assert!(f.is_linked(p, s));
                        }
                    }
                }
            }
        }
    }

    proptest! {
        /// The assignment is a function of the shared state: the order in which the states
        /// were learnt (here: a permuted copy, put back in vehicle order) cannot change it.
        /// Every alive vehicle holds at most one slot, every slot at most one vehicle, and
        /// no problem vehicle holds a slot.
        #[test]
        fn assignment_is_order_independent_and_consistent(
            alive in prop::collection::vec(any::<bool>(), 5),
            jitter in prop::collection::vec((-30.0..30.0f64, -30.0..30.0f64, -10.0..10.0f64, -10.0..10.0f64), 5),
            perm in Just((0..5usize).collect::<Vec<_>>()).prop_shuffle(),
        ) {
            let (f, l) = v5();
            let states: Vec<Option<Kin>> = (0..5).map(|k| Some(Kin {
                pos: f.slot_offset_ne(k, 1.0, 0.0) + ne(jitter[k].0, jitter[k].1),
                vel: ne(jitter[k].2, jitter[k].3),
            })).collect();
            // Learnt in the order `perm`, stored by vehicle.
            let mut learnt: Vec<Option<Kin>> = vec![None; 5];
            let mut alive_learnt = vec![false; 5];
            for &v in &perm {
                learnt[v] = states[v];
                alive_learnt[v] = alive[v];
            }
            let slot = |k: usize| f.slot_offset_ne(k, 1.0, 0.0);
            let a = assign(&l, &alive, &states, slot, REACH);
            let b = assign(&l, &alive_learnt, &learnt, slot, REACH);
            prop_assert_eq!(&a, &b);
            prop_assert_eq!(a.digest(), b.digest());
            let mut seen = [false; 5];
            for (s, o) in a.occupant.iter().enumerate() {
                if let Some(v) = *o {
                    prop_assert!(alive[v]);
                    prop_assert!(!seen[v]);
                    seen[v] = true;
                    prop_assert_eq!(a.slot_of[v], Some(s));
                }
            }
        }
    }
}
