//! Speed-based artificial potential field, SAPF (paper Sec. 3.2, Eq. 12-17).
//!
//! Distances to an obstacle are measured to its **edge** (ALGORITHM.md item 6). Forces are
//! per unit mass here (m/s^2); Eq. 20 multiplies by nothing more because m_i = 1 by default
//! and the law divides the sum by m_i.

use crate::geo::{Ne, cross, rot90};
use serde::{Deserialize, Serialize};

/// A disc obstacle (paper Sec. 2): centre in the local NED frame and radius r_o.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Obstacle {
    /// Centre, local NED (north, east), metres.
    pub center: Ne,
    /// Radius r_o, metres.
    pub radius: f64,
}

impl Obstacle {
    /// l(p, p_obs): distance from `p` to the obstacle's edge, metres (negative inside).
    #[inline]
    pub fn edge_distance(&self, p: Ne) -> f64 {
        (p - self.center).norm() - self.radius
    }

    /// Unit vector from the obstacle's centre toward `p` (away from the obstacle). At the
    /// centre itself it is north, so the result is always defined.
    #[inline]
    pub fn outward(&self, p: Ne) -> Ne {
        let d = p - self.center;
        let n = d.norm();
        if n > 1e-9 { d / n } else { Ne::new(1.0, 0.0) }
    }
}

/// Gains of Eq. 12-17.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SapfGains {
    /// k_att (Eq. 12, 14), 1/s^2.
    pub k_att: f64,
    /// k_rep (Eq. 13, 15), m^4/s^2.
    pub k_rep: f64,
    /// k_rep^v (Eq. 16), m/s.
    pub k_rep_v: f64,
    /// l_o (Eq. 13), metres from the obstacle edge.
    pub l_o: f64,
}

/// Smallest edge distance used in 1/l terms, metres: keeps the field finite on the edge.
const L_FLOOR: f64 = 0.5;

/// Eq. 12: attractive potential toward `goal`, m^2/s^2.
pub fn attractive_potential(g: &SapfGains, p: Ne, goal: Ne) -> f64 {
    0.5 * g.k_att * (p - goal).norm_squared()
}

/// Eq. 14: attractive force F_att = -k_att (p - goal), m/s^2. The goal is the UAV's own
/// slot (ALGORITHM.md item 8), not the common target.
#[inline]
pub fn attractive_force(g: &SapfGains, p: Ne, goal: Ne) -> Ne {
    -g.k_att * (p - goal)
}

/// Eq. 13: repulsive potential of one obstacle, m^2/s^2 (0 beyond l_o).
pub fn repulsive_potential(g: &SapfGains, p: Ne, o: &Obstacle) -> f64 {
    let l = o.edge_distance(p).max(L_FLOOR);
    if l > g.l_o {
        0.0
    } else {
        let k = 1.0 / l - 1.0 / g.l_o;
        0.5 * g.k_rep * k * k
    }
}

/// Eq. 15: repulsive force of one obstacle, m/s^2, pointing away from it; 0 beyond l_o.
/// `dl/dp` is the outward unit vector.
#[inline]
pub fn repulsive_force(g: &SapfGains, p: Ne, o: &Obstacle) -> Ne {
    let l = o.edge_distance(p).max(L_FLOOR);
    if l > g.l_o {
        return Ne::zeros();
    }
    let mag = g.k_rep * (1.0 / l - 1.0 / g.l_o) / (l * l);
    mag * o.outward(p)
}

/// Eq. 16: speed-steering force of one obstacle, m/s^2, perpendicular to `v`.
///
/// Decisions (docs/algorithm.md, "Eq. 16"):
/// - the magnitude is `k_rep^v (1/l - 1/l_o) |v| cos(phi)`, where phi is the angle between
///   `v` and the direction to the obstacle, and 0 when moving away or alongside: the term
///   exists to break the head-on local minimum, not to push a UAV that is only passing by;
/// - the side is the one that turns `v` away from the obstacle (ALGORITHM.md item 7); when
///   the obstacle is dead ahead (|sin phi| < 1e-6), the side toward `prefer` (the UAV's slot)
///   is taken, and if that is also ambiguous, the right-hand side of `v`.
pub fn speed_steering_force(g: &SapfGains, p: Ne, v: Ne, o: &Obstacle, prefer: Ne) -> Ne {
    let l = o.edge_distance(p).max(L_FLOOR);
    let speed = v.norm();
    if l > g.l_o || speed < 1e-6 {
        return Ne::zeros();
    }
    let to_obs = -o.outward(p);
    let vhat = v / speed;
    let cos_phi = vhat.dot(&to_obs);
    if cos_phi <= 0.0 {
        return Ne::zeros();
    }
    let right = rot90(vhat);
    // The obstacle is on the right when cross(v, to_obs) > 0 (clockwise from v): turn left.
    let side = cross(vhat, to_obs);
    let sign = if side.abs() > 1e-6 {
        -side.signum()
    } else {
        let pref = cross(vhat, prefer - p);
        if pref.abs() > 1e-6 {
            pref.signum()
        } else {
            1.0
        }
    };
    let mag = g.k_rep_v * (1.0 / l - 1.0 / g.l_o) * speed * cos_phi;
    sign * mag * right
}

/// Eq. 17 summed over all obstacles: F_rep^sum = sum_o (F_rep + F_rep^v), m/s^2.
/// With `speed_term = false` this is the classic APF of the baseline (Eq. 15 only).
pub fn repulsion_sum(
    g: &SapfGains,
    p: Ne,
    v: Ne,
    obstacles: &[Obstacle],
    prefer: Ne,
    speed_term: bool,
) -> Ne {
    let mut f = Ne::zeros();
    for o in obstacles {
        f += repulsive_force(g, p, o);
        if speed_term {
            f += speed_steering_force(g, p, v, o, prefer);
        }
    }
    f
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::ne;

    fn gains() -> SapfGains {
        SapfGains {
            k_att: 0.1,
            k_rep: 1500.0,
            k_rep_v: 100.0,
            l_o: 100.0,
        }
    }
    fn obs() -> Obstacle {
        Obstacle {
            center: ne(0.0, 0.0),
            radius: 40.0,
        }
    }

    #[test]
    fn eq14_attraction_by_hand() {
        let f = attractive_force(&gains(), ne(10.0, -20.0), ne(0.0, 0.0));
        assert_eq!(f, ne(-1.0, 2.0));
        assert!((attractive_potential(&gains(), ne(10.0, 0.0), ne(0.0, 0.0)) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn eq15_repulsion_at_10_m_from_the_edge_is_1_35() {
        // k_rep (1/10 - 1/100) / 10^2 = 1500 * 0.09 / 100 = 1.35 m/s^2, outward.
        let f = repulsive_force(&gains(), ne(50.0, 0.0), &obs());
        assert!((f.x - 1.35).abs() < 1e-12 && f.y.abs() < 1e-12, "{f:?}");
        // Eq. 13: 0.5 * 1500 * 0.09^2 = 6.075
        assert!((repulsive_potential(&gains(), ne(50.0, 0.0), &obs()) - 6.075).abs() < 1e-9);
    }

    #[test]
    fn eq15_is_zero_beyond_l_o() {
        assert_eq!(
            repulsive_force(&gains(), ne(141.0, 0.0), &obs()),
            Ne::zeros()
        );
        assert_eq!(repulsive_potential(&gains(), ne(0.0, 141.0), &obs()), 0.0);
    }

    #[test]
    fn eq16_head_on_at_50_m_and_10_m_per_s_is_10() {
        // k_rep^v (1/50 - 1/100) * 10 = 100 * 0.01 * 10 = 10 m/s^2, perpendicular to v.
        let p = ne(-90.0, 0.0); // 50 m from the edge, flying north straight at it
        let v = ne(10.0, 0.0);
        let f = speed_steering_force(&gains(), p, v, &obs(), ne(-80.0, 5.0));
        assert!((f.norm() - 10.0).abs() < 1e-9, "{f:?}");
        assert!(f.dot(&v).abs() < 1e-9);
        // Dead ahead: it takes the side of the preferred point (east here).
        assert!(f.y > 0.0);
    }

    #[test]
    fn eq16_turns_away_from_the_obstacle() {
        // Obstacle slightly to the east of the path: steer west.
        let p = ne(-90.0, -10.0);
        let f = speed_steering_force(&gains(), p, ne(10.0, 0.0), &obs(), p);
        assert!(f.y < 0.0, "{f:?}");
        let p = ne(-90.0, 10.0);
        let f = speed_steering_force(&gains(), p, ne(10.0, 0.0), &obs(), p);
        assert!(f.y > 0.0, "{f:?}");
    }

    #[test]
    fn eq16_is_zero_when_flying_away_or_alongside() {
        let p = ne(-90.0, 0.0);
        assert_eq!(
            speed_steering_force(&gains(), p, ne(-10.0, 0.0), &obs(), p),
            Ne::zeros()
        );
        assert_eq!(
            speed_steering_force(&gains(), p, ne(0.0, 10.0), &obs(), p),
            Ne::zeros()
        );
    }

    #[test]
    fn baseline_has_no_speed_term() {
        let p = ne(-90.0, -10.0);
        let v = ne(10.0, 0.0);
        let a = repulsion_sum(&gains(), p, v, &[obs()], p, false);
        assert_eq!(a, repulsive_force(&gains(), p, &obs()));
        let b = repulsion_sum(&gains(), p, v, &[obs()], p, true);
        assert!((b - a).norm() > 1.0);
    }
}
