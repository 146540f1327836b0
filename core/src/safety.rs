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
    /// How long another UAV's acceleration relative to ours is taken to last, seconds: the
    /// time we need to answer and stop (0 = its velocity only).
    pub predict_s: f64,
    /// The most that acceleration may change its velocity relative to ours, m/s.
    pub predict_dv: f64,
}

/// Relative acceleration taken for noise and ignored, m/s^2 (a peer's estimate from its
/// reported velocities is good to about 0.6 m/s^2; a formation's turn stays under it).
pub const ACCEL_DEADBAND: f64 = 0.5;

/// Another UAV as the filter sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OtherUav {
    /// Position, local NED, metres.
    pub pos: Ne,
    /// Velocity, m/s.
    pub vel: Ne,
    /// Its acceleration, taken to last (`predict_s`), m/s^2: zero for a vehicle that flies
    /// the formation (it answers its own filter), its estimate for one adrift (`follow`).
    pub acc: Ne,
}

impl OtherUav {
    /// The change of its velocity relative to ours over the next `p.predict_s`, m/s: its
    /// relative acceleration beyond [`ACCEL_DEADBAND`], kept up to at most `p.predict_dv`,
    /// if so it comes within the stand-off of `pos` (both velocities otherwise kept); zero if
    /// it passes clear.
    fn predicted_dv(&self, p: &SafetyParams, pos: Ne, vel: Ne) -> Ne {
        let a = self.acc.norm();
        if a <= ACCEL_DEADBAND || p.predict_s <= 0.0 {
            return Ne::zeros();
        }
        let acc = self.acc * ((a - ACCEL_DEADBAND) / a);
        let (r0, w) = (self.pos - pos, self.vel - vel);
        let steps = (p.predict_s / PREDICT_STEP_S).ceil().max(1.0) as usize;
        let dt = p.predict_s / steps as f64;
        let meets = (1..=steps).any(|k| {
            let t = k as f64 * dt;
            let dv = (acc * t).cap_magnitude(p.predict_dv);
            (r0 + w * t + dv * (0.5 * t)).norm() < p.stand_off
        });
        if meets {
            (acc * p.predict_s).cap_magnitude(p.predict_dv)
        } else {
            Ne::zeros()
        }
    }
}

/// Time step of the look along another UAV's predicted path, seconds.
const PREDICT_STEP_S: f64 = 0.5;

/// The nearest [`MAX_UAV_HAZARDS`] of `candidates` within `horizon` metres of `me`,
/// nearest first, and how many there are.
pub fn nearest_hazards(
    me: Ne,
    horizon: f64,
    candidates: impl Iterator<Item = OtherUav>,
) -> ([OtherUav; MAX_UAV_HAZARDS], usize) {
    let none = OtherUav {
        pos: Ne::zeros(),
        vel: Ne::zeros(),
        acc: Ne::zeros(),
    };
    let mut out = [none; MAX_UAV_HAZARDS];
    let mut dist = [f64::INFINITY; MAX_UAV_HAZARDS];
    let mut n = 0;
    for o in candidates {
        let d = (o.pos - me).norm();
        if d >= horizon || (n == out.len() && d >= dist[n - 1]) {
            continue;
        }
        // Insertion into the sorted list, the farthest falling off when full.
        let mut j = n.min(out.len() - 1);
        while j > 0 && dist[j - 1] > d {
            dist[j] = dist[j - 1];
            out[j] = out[j - 1];
            j -= 1;
        }
        dist[j] = d;
        out[j] = o;
        n = (n + 1).min(out.len());
    }
    (out, n)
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
        // Accelerating toward us, it is taken to keep coming (`predict_s`): a vehicle
        // pushed off course at 3 m/s^2 gains 10 m/s toward us before we could stop.
        let u = o.vel.dot(&n) + o.predicted_dv(p, pos, vel).dot(&n).min(0.0);
        let closing = (vel.dot(&n) - u).max(0.0);
        let g = d - p.stand_off - p.lag_s * closing;
        // Its speed away from us, m/s. Moving away, it may stop within u^2 / 2a_o: we may
        // close at most as fast as we can stop (at a_b) at the stand-off behind it.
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
        predict_s: 0.0,
        predict_dv: 0.0,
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
            acc: ne(0.0, 0.0),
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
                acc: ne(0.0, 0.0),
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
            acc: ne(0.0, 0.0),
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

    /// paper-repair on ArduCopter at 101 s: we cruise east at 10 m/s; a neighbour 25 m to
    /// our left and 32 m ahead is pushed to 10.3 m/s south, gaining 3 m/s^2, across our
    /// way. We change velocity at 2.5 m/s^2 and keep flying east unless the filter says.
    /// Returns the closest approach, metres.
    fn crossing(acc_known: bool) -> f64 {
        let p = SafetyParams {
            brake: 2.5,
            predict_s: 10.3 / 2.5,
            predict_dv: 10.3,
            ..P
        };
        let (mut me, mut vel) = (ne(0.0, 0.0), ne(0.0, 10.0));
        let (mut it, mut vit) = (ne(25.0, 32.0), ne(0.5, 9.2));
        let dt = 0.05;
        let mut closest = f64::INFINITY;
        for _ in 0..400 {
            let to = ne(-10.3, 0.0) - vit;
            let a_it = if to.norm() > 1e-9 {
                to * (3.0f64.min(to.norm() / dt) / to.norm())
            } else {
                Ne::zeros()
            };
            let acc = if acc_known { a_it } else { Ne::zeros() };
            let other = OtherUav {
                pos: it,
                vel: vit,
                acc,
            };
            let v = filter(&p, me, vel, ne(0.0, 10.0), &[other], &[]);
            vel += (v - vel).cap_magnitude(2.5 * dt);
            me += vel * dt;
            vit += a_it * dt;
            it += vit * dt;
            closest = closest.min((it - me).norm());
        }
        closest
    }

    #[test]
    fn one_pushed_across_our_way_is_avoided_only_if_its_acceleration_is_taken_to_last() {
        let (blind, told) = (crossing(false), crossing(true));
        assert!(blind < 10.0, "without its acceleration: {blind:.2} m");
        assert!(told >= 10.0, "with it: {told:.2} m");
    }

    #[test]
    fn an_acceleration_that_passes_clear_changes_nothing() {
        let p = SafetyParams {
            predict_s: 4.0,
            predict_dv: 10.0,
            ..P
        };
        // 40 m off to the side, accelerating along its way, parallel to ours.
        let other = OtherUav {
            pos: ne(0.0, 40.0),
            vel: ne(10.0, 0.0),
            acc: ne(3.0, 0.0),
        };
        let v = filter(
            &p,
            ne(0.0, 0.0),
            ne(10.0, 0.0),
            ne(10.0, 2.0),
            &[other],
            &[],
        );
        assert_eq!(v, ne(10.0, 2.0));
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
                let other = OtherUav { pos: ne(it, 0.0), vel: ne(vit, 0.0), acc: ne(0.0, 0.0) };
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
            let other = OtherUav { pos: d * n, vel: ne(0.0, 0.0), acc: ne(0.0, 0.0) };
            let v = filter(&P, ne(0.0, 0.0), ne(0.0, 0.0), ne(vx, vy), &[other], &[]);
            prop_assert!(v.dot(&n) <= (2.0 * 8.0 * (d - 14.0)).sqrt() + 1e-9);
        }
    }
}
