//! Consensus formation control with a virtual leader (paper Eq. 2, 18, 19).

use crate::geo::Ne;

/// What UAV i knows of a neighbour j it has a usable designed link with (a_ij = 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbour {
    /// p_j, local NED, metres.
    pub pos: Ne,
    /// v_j, m/s.
    pub vel: Ne,
    /// Delta h_ij = slot_i - slot_j: desired relative position of i from j, metres.
    pub desired_offset: Ne,
}

/// Gains of Eq. 18-19.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConsensusGains {
    /// c1, stiffness, 1/s^2.
    pub c1: f64,
    /// c2, damping, 1/s.
    pub c2: f64,
    /// c3, leader-tracking stiffness, 1/s^2.
    pub c3: f64,
    /// c4, leader-tracking damping, 1/s.
    pub c4: f64,
}

/// Eq. 18 neighbour term of one pair: -(c1 (p_i - p_j - Delta h_ij) + c2 (v_i - v_j)).
#[inline]
pub fn pair_term(g: &ConsensusGains, p_i: Ne, v_i: Ne, n: &Neighbour) -> Ne {
    -(g.c1 * (p_i - n.pos - n.desired_offset) + g.c2 * (v_i - n.vel))
}

/// Eq. 19: f_r = c3 (p_i - p_slot) + c4 (v_i - v_slot). The paper writes p_nabla, the
/// leader's position; with a formation the tracking point is the UAV's slot (leader plus
/// offset), whose velocity is v_slot (docs/algorithm.md).
#[inline]
pub fn leader_term(g: &ConsensusGains, p_i: Ne, v_i: Ne, slot: Ne, slot_vel: Ne) -> Ne {
    g.c3 * (p_i - slot) + g.c4 * (v_i - slot_vel)
}

/// Eq. 18: u_i = sum_j a_ij * pair_term - f_r, m/s^2.
pub fn consensus_input(
    g: &ConsensusGains,
    p_i: Ne,
    v_i: Ne,
    neighbours: &[Neighbour],
    slot: Ne,
    slot_vel: Ne,
) -> Ne {
    let mut u = Ne::zeros();
    for n in neighbours {
        u += pair_term(g, p_i, v_i, n);
    }
    u - leader_term(g, p_i, v_i, slot, slot_vel)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::ne;
    use proptest::prelude::*;

    const G: ConsensusGains = ConsensusGains {
        c1: 0.2,
        c2: 0.5,
        c3: 0.3,
        c4: 0.8,
    };

    #[test]
    fn eq18_by_hand() {
        // i at (10, 0) moving (1, 0); j at (0, 0) still; desired offset (5, 0).
        // pair: -(0.2 * (10 - 0 - 5) + 0.5 * 1) = -1.5 north
        let n = Neighbour {
            pos: ne(0.0, 0.0),
            vel: ne(0.0, 0.0),
            desired_offset: ne(5.0, 0.0),
        };
        let u = pair_term(&G, ne(10.0, 0.0), ne(1.0, 0.0), &n);
        assert!((u - ne(-1.5, 0.0)).norm() < 1e-12);
        // Eq. 19 with slot (8, 0) moving (1, 0): 0.3 * 2 + 0.8 * 0 = 0.6, subtracted.
        let u = consensus_input(
            &G,
            ne(10.0, 0.0),
            ne(1.0, 0.0),
            &[n],
            ne(8.0, 0.0),
            ne(1.0, 0.0),
        );
        assert!((u - ne(-2.1, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn in_formation_at_leader_speed_gives_zero() {
        let v = ne(3.0, 4.0);
        let n = Neighbour {
            pos: ne(0.0, 0.0),
            vel: v,
            desired_offset: ne(0.0, 20.0),
        };
        let u = consensus_input(&G, ne(0.0, 20.0), v, &[n], ne(0.0, 20.0), v);
        assert!(u.norm() < 1e-12);
    }

    proptest! {
        /// The pair forces of Eq. 18 are antisymmetric: what i feels from j, j feels
        /// reversed from i, so the pair terms of a formation sum to zero.
        #[test]
        fn pair_terms_are_antisymmetric(
            pi in prop::array::uniform2(-500.0..500.0f64),
            pj in prop::array::uniform2(-500.0..500.0f64),
            vi in prop::array::uniform2(-30.0..30.0f64),
            vj in prop::array::uniform2(-30.0..30.0f64),
            h in prop::array::uniform2(-100.0..100.0f64),
        ) {
            let (pi, pj, vi, vj, h) = (ne(pi[0], pi[1]), ne(pj[0], pj[1]), ne(vi[0], vi[1]),
                ne(vj[0], vj[1]), ne(h[0], h[1]));
            let ij = pair_term(&G, pi, vi, &Neighbour { pos: pj, vel: vj, desired_offset: h });
            let ji = pair_term(&G, pj, vj, &Neighbour { pos: pi, vel: vi, desired_offset: -h });
            prop_assert!((ij + ji).norm() < 1e-9);
        }
    }
}
