//! The safety layer: a velocity filter that keeps every UAV at least l_min (plus a margin)
//! from every other UAV and from every obstacle edge, whatever the other terms ask.
//!
//! Eq. 15's repulsion with Table 1's gains is too weak to guarantee Eq. 11's l_min on its
//! own (1.35 m/s^2 at 10 m). This layer is a discrete control-barrier filter: for each
//! hazard at gap `g` beyond the stand-off distance, the closing speed is limited to
//! `sqrt(2 a_b g)`, the speed from which the vehicle can still brake to a stop at the
//! stand-off with deceleration `a_b`; inside the stand-off it must open the gap at
//! `g / 1 s`. The gap is first reduced by the distance covered during the vehicle's velocity
//! response lag. Another UAV moving away at `u` may brake at any moment, as hard as `a_o`
//! (its failsafe's brake can be harder than ours), so its speed away counts only as far as
//! its own stop does: `sqrt(u^2 a_b / a_o + 2 a_b g)`, not `u + sqrt(2 a_b g)`
//! (docs/algorithm.md §3.16).

use crate::geo::Ne;
use crate::sapf::Obstacle;

/// Other UAVs the filter constrains against at most (the nearest); obstacles are never
/// dropped.
pub const MAX_UAV_HAZARDS: usize = 24;

/// Parameters of the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyParams {
    /// Stand-off distance, metres (l_min + margin).
    pub stand_off: f64,
    /// Assumed braking deceleration a_b, m/s^2.
    pub brake: f64,
    /// Velocity response lag allowed for, seconds.
    pub lag_s: f64,
    /// The hardest another UAV is taken to brake, m/s^2 (at least `brake`): its failsafe
    /// may stop it harder than it flies (PX4 brakes at its jerk and acceleration limits).
    pub other_brake: f64,
    /// Hazards farther than this are ignored, metres.
    pub horizon: f64,
}

/// Another UAV as the filter sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OtherUav {
    /// Position, local NED, metres.
    pub pos: Ne,
    /// Velocity, m/s.
    pub vel: Ne,
}

/// Largest allowed closing speed at gap `g` metres beyond the stand-off, m/s.
#[inline]
fn allowed_closing(p: &SafetyParams, g: f64) -> f64 {
    if g >= 0.0 {
        (2.0 * p.brake * g).sqrt()
    } else {
        g
    }
}

/// What the filter made of a command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Filtered {
    /// The filtered velocity, m/s.
    pub v: Ne,
    /// Another UAV's constraint changed the command (not only an obstacle's).
    pub uav_bound: bool,
}

/// Filters the commanded velocity `v_cmd` of a UAV at `pos` moving at `vel` (measured).
/// Returns the closest velocity (after a few projection passes) that satisfies every
/// constraint. Obstacles are applied last in each pass, so they win a conflict.
pub fn filter(
    p: &SafetyParams,
    pos: Ne,
    vel: Ne,
    v_cmd: Ne,
    others: &[OtherUav],
    obstacles: &[Obstacle],
) -> Ne {
    filter_report(p, pos, vel, v_cmd, others, obstacles, &[]).v
}

/// [`filter`], saying whether another UAV's constraint bound the command, with the discs
/// of the vehicles silent in the air (`ghosts`, `agent::capsule_discs`) as obstacles
/// too. Those are where a vehicle may be, the heard UAVs and the obstacles are where
/// something is: in each pass the ghosts' constraints come first, so both win a conflict.
pub fn filter_report(
    p: &SafetyParams,
    pos: Ne,
    vel: Ne,
    v_cmd: Ne,
    others: &[OtherUav],
    obstacles: &[Obstacle],
    ghosts: &[Obstacle],
) -> Filtered {
    // Active half-planes v . n <= b: the other UAVs (at most MAX_UAV_HAZARDS, the nearest:
    // the caller passes them nearest first or fewer) and every obstacle in the horizon.
    let mut planes: [(Ne, f64); MAX_UAV_HAZARDS] = [(Ne::zeros(), 0.0); MAX_UAV_HAZARDS];
    let mut k = 0;
    for o in others {
        let d_vec = o.pos - pos;
        let d = d_vec.norm();
        if d > p.horizon || d < 1e-6 || k == planes.len() {
            continue;
        }
        let n = d_vec / d;
        let closing = (vel - o.vel).dot(&n).max(0.0);
        let g = d - p.stand_off - p.lag_s * closing;
        // Its speed away from us, m/s. Moving away, it may stop within u^2 / 2a_o: we may
        // close at most as fast as we can stop (at a_b) at the stand-off behind it.
        let u = o.vel.dot(&n);
        let b = if u > 0.0 && g >= 0.0 {
            (u * u * p.brake / p.other_brake.max(p.brake) + 2.0 * p.brake * g).sqrt()
        } else {
            u + allowed_closing(p, g)
        };
        planes[k] = (n, b);
        k += 1;
    }
    let obstacle_plane = |o: &Obstacle| {
        let d = o.edge_distance(pos);
        if d > p.horizon {
            return None;
        }
        let n = -o.outward(pos);
        let closing = vel.dot(&n).max(0.0);
        let g = d - p.stand_off - p.lag_s * closing;
        Some((n, allowed_closing(p, g)))
    };
    let mut v = v_cmd;
    let mut uav_bound = false;
    for _ in 0..4 {
        let mut clean = true;
        let ghost_planes = ghosts.iter().filter_map(obstacle_plane).map(|p| (p, false));
        let uav_planes = planes[..k].iter().map(|&p| (p, true));
        let obstacle_planes = obstacles
            .iter()
            .filter_map(obstacle_plane)
            .map(|p| (p, false));
        for ((n, b), uav) in ghost_planes.chain(uav_planes).chain(obstacle_planes) {
            let excess = v.dot(&n) - b;
            if excess > 1e-9 {
                v -= excess * n;
                clean = false;
                uav_bound |= uav;
            }
        }
        if clean {
            break;
        }
    }
    Filtered { v, uav_bound }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::ne;
    use proptest::prelude::*;

    const P: SafetyParams = SafetyParams {
        stand_off: 14.0,
        brake: 8.0,
        lag_s: 0.0,
        horizon: 80.0,
        other_brake: 8.0,
    };

    #[test]
    fn free_command_passes_unchanged() {
        let v = filter(&P, ne(0.0, 0.0), ne(5.0, 0.0), ne(5.0, 1.0), &[], &[]);
        assert_eq!(v, ne(5.0, 1.0));
    }

    #[test]
    fn closing_speed_toward_an_obstacle_is_limited_by_hand() {
        // Edge 30 m ahead: gap beyond stand-off = 16 m, allowed = sqrt(2 * 8 * 16) = 16 m/s.
        let o = Obstacle {
            center: ne(70.0, 0.0),
            radius: 40.0,
        };
        let v = filter(&P, ne(0.0, 0.0), ne(0.0, 0.0), ne(25.0, 3.0), &[], &[o]);
        assert!(
            (v.x - 16.0).abs() < 1e-9 && (v.y - 3.0).abs() < 1e-9,
            "{v:?}"
        );
    }

    #[test]
    fn inside_the_stand_off_it_backs_away() {
        let other = OtherUav {
            pos: ne(10.0, 0.0),
            vel: ne(0.0, 0.0),
        };
        let v = filter(&P, ne(0.0, 0.0), ne(0.0, 0.0), ne(3.0, 0.0), &[other], &[]);
        assert!(v.x < 0.0, "{v:?}");
    }

    #[test]
    fn a_full_list_of_vehicles_never_drops_an_obstacle() {
        // 24 vehicles off to the side (no constraint on a northward command) fill the
        // list; the obstacle 30 m ahead still limits the closing speed to 16 m/s.
        let others: Vec<OtherUav> = (0..MAX_UAV_HAZARDS)
            .map(|k| OtherUav {
                pos: ne(-20.0 + k as f64, -60.0),
                vel: ne(0.0, 0.0),
            })
            .collect();
        let o = Obstacle {
            center: ne(70.0, 0.0),
            radius: 40.0,
        };
        let v = filter(&P, ne(0.0, 0.0), ne(0.0, 0.0), ne(25.0, 0.0), &others, &[o]);
        assert!((v.x - 16.0).abs() < 1e-6, "{v:?}");
    }

    #[test]
    fn one_moving_away_may_brake_so_its_speed_counts_only_as_far_as_its_stop() {
        // 30 m ahead, moving away at 6 m/s: gap beyond the stand-off 16 m. Were it to keep
        // its speed, 6 + 16 = 22 m/s toward it would do; it may stop, so only
        // sqrt(36 + 2 * 8 * 16) = sqrt(292) = 17.09 m/s.
        let other = OtherUav {
            pos: ne(30.0, 0.0),
            vel: ne(6.0, 0.0),
        };
        let v = filter(&P, ne(0.0, 0.0), ne(0.0, 0.0), ne(25.0, 0.0), &[other], &[]);
        assert!((v.x - 292f64.sqrt()).abs() < 1e-9, "{v:?}");
        // Coming toward us at 6 m/s it is taken to keep coming: 16 - 6 = 10 m/s.
        let other = OtherUav {
            vel: ne(-6.0, 0.0),
            ..other
        };
        let v = filter(&P, ne(0.0, 0.0), ne(0.0, 0.0), ne(25.0, 0.0), &[other], &[]);
        assert!((v.x - 10.0).abs() < 1e-9, "{v:?}");
    }

    proptest! {
        /// Following one that moves away and then brakes at a_o, a vehicle that flies the
        /// filter (no lag) at a_b <= a_o never comes within the stand-off of it.
        #[test]
        fn following_one_that_brakes_keeps_the_stand_off(
            d in 15.0..79.0f64, u in 0.0..15.0f64, v0 in 0.0..20.0f64, a_b in 2.0..8.0f64
        ) {
            let p = SafetyParams { brake: a_b, ..P };
            let a_o = p.other_brake;
            let start = (u * u * a_b / a_o + 2.0 * a_b * (d - 14.0)).sqrt();
            let (mut me, mut vel) = (0.0, v0.min(start));
            let (mut it, mut vit) = (d, u);
            let dt = 0.01;
            for _ in 0..4000 {
                let other = OtherUav { pos: ne(it, 0.0), vel: ne(vit, 0.0) };
                let v = filter(&p, ne(me, 0.0), ne(vel, 0.0), ne(20.0, 0.0), &[other], &[]);
                // We change speed at a_b at most, as the filter assumes.
                vel += (v.x - vel).clamp(-a_b * dt, a_b * dt);
                me += vel * dt;
                vit = (vit - a_o * dt).max(0.0);
                it += vit * dt;
                prop_assert!(it - me >= 14.0 - 0.5, "gap {} at {} m/s", it - me, vel);
            }
        }

        /// Whatever the command, the filtered velocity never closes on a hazard faster than
        /// the braking law allows (single hazard: exact projection).
        #[test]
        fn single_constraint_always_holds(
            d in 15.0..79.0f64, vx in -30.0..30.0f64, vy in -30.0..30.0f64, ang in 0.0..std::f64::consts::TAU
        ) {
            let n = ne(ang.cos(), ang.sin());
            let other = OtherUav { pos: d * n, vel: ne(0.0, 0.0) };
            let v = filter(&P, ne(0.0, 0.0), ne(0.0, 0.0), ne(vx, vy), &[other], &[]);
            prop_assert!(v.dot(&n) <= (2.0 * 8.0 * (d - 14.0)).sqrt() + 1e-9);
        }
    }
}
