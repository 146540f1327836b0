//! Whether a vehicle follows the velocity setpoints it is sent. Pure: setpoints, the
//! vehicle's velocity and acceleration, and the time go in.
//!
//! A vehicle that follows its setpoints accelerates toward one of the setpoints of the
//! last [`WINDOW_S`] (its response lags them, so not always toward the newest). One pushed
//! off course (by a force it cannot hold against, by its pilot's sticks, by an avoidance of
//! the FC's own behind GUIDED or offboard) accelerates away from all of them, or, far from
//! all of them, does not close on any. Such a
//! vehicle is *adrift*: it announces it in its swarm status, and its peers' safety layers
//! then take its acceleration to last (`safety::OtherUav::acc`), which they do not for a
//! vehicle that flies the formation (docs/algorithm.md §3.24).

use crate::geo::Ne;
use std::collections::VecDeque;

/// Setpoints looked back over, seconds: beyond the lag of the slowest fitted response
/// (ArduCopter's jerk-limited reversal takes about 1.2 s).
pub const WINDOW_S: f64 = 1.5;
/// Acceleration away from every recent setpoint that counts, m/s^2 (the estimate from
/// reported velocities is good to about 0.6 m/s^2).
pub const AWAY_ACCEL: f64 = 1.0;
/// A setpoint within this of the velocity is being met, m/s: nothing is learned from it.
pub const MET_MPS: f64 = 1.0;
/// A setpoint this far from the velocity is being closed on at [`CLOSING_ACCEL`] or more
/// by a vehicle that follows it, m/s.
pub const FAR_MPS: f64 = 3.0;
/// The least acceleration toward a far setpoint of a vehicle that follows it, m/s^2 (the
/// fitted vehicles close at 2.5 m/s^2 or more; PX4's slow tail is within [`FAR_MPS`]).
pub const CLOSING_ACCEL: f64 = 0.5;
/// How long the vehicle must accelerate away before it is adrift, seconds.
pub const SUSTAIN_S: f64 = 0.4;
/// How long it stays adrift after it last accelerated away, seconds.
pub const HOLD_S: f64 = 2.0;

/// Watches one vehicle's response to its setpoints.
#[derive(Debug, Clone, Default)]
pub struct FollowWatch {
    sent: VecDeque<(f64, Ne)>,
    away_since: Option<f64>,
    adrift_until: Option<f64>,
}

impl FollowWatch {
    /// Records the setpoint `sp` (NED, m/s) sent at `t` seconds.
    pub fn sent(&mut self, t: f64, sp: Ne) {
        while self.sent.front().is_some_and(|&(t0, _)| t - t0 > WINDOW_S) {
            self.sent.pop_front();
        }
        if sp.x.is_finite() && sp.y.is_finite() {
            self.sent.push_back((t, sp));
        }
    }

    /// Takes the vehicle's velocity `vel` (m/s) and acceleration `acc` (m/s^2) at `t`, and
    /// says whether it is adrift.
    pub fn observe(&mut self, t: f64, vel: Ne, acc: Ne) -> bool {
        let recent = self.sent.iter().filter(|&&(t0, _)| t - t0 <= WINDOW_S);
        let mut any = false;
        let mut away = true;
        for &(_, sp) in recent {
            any = true;
            // No faster than it flies now: a vehicle at its top speed (its FC's limit, which
            // the law's v_max may exceed) follows a faster setpoint's direction only.
            let e = sp.cap_magnitude(vel.norm()) - vel;
            let toward = if e.norm() < MET_MPS {
                f64::INFINITY
            } else {
                acc.dot(&e) / e.norm()
            };
            away &= toward <= -AWAY_ACCEL || (e.norm() >= FAR_MPS && toward < CLOSING_ACCEL);
        }
        if any && away {
            let since = *self.away_since.get_or_insert(t);
            if t - since >= SUSTAIN_S {
                self.adrift_until = Some(t + HOLD_S);
            }
        } else {
            self.away_since = None;
        }
        self.adrift_until.is_some_and(|u| t < u)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::ne;

    /// A vehicle at `vel0` sent `sp` every 0.1 s, its velocity moving at `acc`: adrift
    /// after how many seconds, if within 3 s.
    fn adrift_after(sp: impl Fn(f64) -> Ne, vel0: Ne, acc: impl Fn(f64) -> Ne) -> Option<f64> {
        let mut w = FollowWatch::default();
        let mut vel = vel0;
        for k in 0..30 {
            let t = f64::from(k) * 0.1;
            w.sent(t, sp(t));
            let a = acc(t);
            vel += a * 0.1;
            if w.observe(t, vel, a) {
                return Some(t);
            }
        }
        None
    }

    #[test]
    fn a_vehicle_pushed_away_from_its_setpoints_is_adrift_within_half_a_second() {
        // Cruising east at 10 m/s, told to keep on; it accelerates south-west at 3 m/s^2.
        let t = adrift_after(|_| ne(0.0, 10.0), ne(0.0, 10.0), |_| ne(-2.4, -1.8));
        assert!(t.is_some_and(|t| t <= 0.9), "{t:?}");
    }

    #[test]
    fn a_vehicle_that_follows_a_reversal_late_is_not_adrift() {
        // Told +10 then, from 1 s, -10 north: it keeps accelerating north for 1 s of lag
        // before it turns. Within the window it still heads toward a setpoint it was sent.
        let sp = |t: f64| ne(if t < 1.0 { 10.0 } else { -10.0 }, 0.0);
        let acc = |t: f64| ne(if t < 2.0 { 2.5 } else { -2.5 }, 0.0);
        assert_eq!(adrift_after(sp, ne(0.0, 0.0), acc), None);
    }

    #[test]
    fn a_vehicle_that_meets_its_setpoint_or_hovers_is_not_adrift() {
        assert_eq!(
            adrift_after(|_| ne(0.0, 10.0), ne(0.0, 10.0), |_| ne(0.0, 0.0)),
            None
        );
        assert_eq!(
            adrift_after(|_| ne(0.0, 0.0), ne(0.0, 0.0), |_| ne(0.3, 0.2)),
            None
        );
        // At its top speed of 10.3 m/s, told 30 m/s the same way.
        assert_eq!(
            adrift_after(|_| ne(0.0, 30.0), ne(0.0, 10.3), |_| ne(0.0, 0.0)),
            None
        );
    }

    #[test]
    fn adrift_lasts_hold_s_after_the_push_ends() {
        // Pushed north-to-south at 3 m/s^2 for 1 s, then closing back at 2.5 m/s^2.
        let mut w = FollowWatch::default();
        let mut last = 0.0;
        for k in 0..60 {
            let t = f64::from(k) * 0.1;
            w.sent(t, ne(0.0, 10.0));
            let (vn, an) = if t < 1.0 {
                (-3.0 * t, -3.0)
            } else {
                ((-3.0 + 2.5 * (t - 1.0)).min(0.0), 2.5)
            };
            if w.observe(t, ne(vn, 10.0), ne(if vn < 0.0 { an } else { 0.0 }, 0.0)) {
                last = t;
            }
        }
        assert!((last - (0.9 + HOLD_S)).abs() < 0.11, "{last}");
    }

    #[test]
    fn held_far_from_its_setpoints_it_stays_adrift() {
        // Pushed to 10 m/s south, told east: no acceleration, and no closing either.
        let t = adrift_after(|_| ne(0.0, 10.0), ne(-10.0, 0.0), |_| ne(0.0, 0.0));
        assert!(t.is_some_and(|t| t <= 0.5), "{t:?}");
        // Closing on them at 2.5 m/s^2, it follows.
        let closing = |_| ne(1.77, 1.77);
        assert_eq!(
            adrift_after(|_| ne(0.0, 10.0), ne(-10.0, 0.0), closing),
            None
        );
    }
}
