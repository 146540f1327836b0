//! The bound on the safety layer's push: it may move a vehicle off its slot to keep l_min
//! from another UAV, but not without limit.
//!
//! A real formation member runs its own safety layer and opens the gap too, so a crossing
//! or a near pass pushes a vehicle a few tens of metres at most. A hazard that keeps
//! following the vehicle while it flees (a forged peer placed beside it, a vehicle flying
//! out of control) would push it for ever: at `v_max`, across the country. Past
//! `[law] safety_push_max_m` the vehicle holds (zero horizontal velocity, or what the obstacles
//! and the silent vehicles' discs demand, as they do not move out of its way, keeping clear of
//! the UAVs it hears meanwhile) and the companion raises an alarm, until no other UAV has
//! bound its command for [`PUSH_QUIET_S`].
//!
//! **The push** of an episode (consecutive steps in which another UAV's constraint changed
//! the command, with gaps shorter than [`PUSH_QUIET_S`]) is the smaller of
//! - how far the vehicle moved since the episode began, and
//! - how much farther from its slot it got than the nearest it came since then.
//!
//! The first alone would count the formation's own progress (a vehicle flying its slot while
//! a neighbour limits it sideways moves hundreds of metres); the second alone would count a
//! wait (blocked by a crossing vehicle while the slot moves on). A chase makes both grow.
//! Flying toward the slot is no push, nor is a slot that jumps ([`SLOT_JUMP_M`] in one step:
//! a repair gave the vehicle another slot); the distance is counted from the new slot on.
//! (Before, the change of the offset counted: a reassignment 117 m away in the middle of a
//! long episode, and the flight to the new slot, made a vehicle hold, cut off from the
//! formation: ArduCopter apex-companion-dead, seed 231.)

use crate::geo::Ne;

/// A push episode ends after this long without another UAV binding the command, s.
pub const PUSH_QUIET_S: f64 = 3.0;

/// A slot that moves farther than this in one control step was reassigned, m: the leader
/// moves it at most `v_max * dt` (2 m at 20 m/s and 0.1 s) and the scale slowly.
pub const SLOT_JUMP_M: f64 = 5.0;

/// One vehicle's push episode.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PushBound {
    /// Own position when the episode began, and the nearest own distance from the slot
    /// since then (or since the slot last jumped), m; None outside an episode.
    start: Option<(Ne, f64)>,
    /// Time since another UAV last bound the command, s.
    quiet_s: f64,
    /// The slot of the previous step, m.
    last_slot: Option<Ne>,
    /// The largest push of this episode, m.
    pub pushed_m: f64,
    /// Pushed beyond the bound in this episode: hold.
    pub holding: bool,
}

impl PushBound {
    /// One control step of `dt` seconds at own position `pos` with slot `slot` (local NED,
    /// m); `uav_bound` says another UAV's constraint changed the command. Returns whether
    /// the vehicle must hold.
    pub fn step(&mut self, dt: f64, pos: Ne, slot: Ne, uav_bound: bool, limit_m: f64) -> bool {
        let off = (pos - slot).norm();
        let jumped = self
            .last_slot
            .is_some_and(|last| (slot - last).norm() > SLOT_JUMP_M);
        self.last_slot = Some(slot).filter(|s| s.iter().all(|x| x.is_finite()));
        if jumped && let Some((_, r0)) = &mut self.start {
            // The jump moved the slot, not us.
            *r0 = off;
        }
        if uav_bound {
            self.quiet_s = 0.0;
            let (p0, r0) = self.start.get_or_insert((pos, off));
            // Counted from the nearest it came: a vehicle that flew toward its slot and is
            // then pushed away is pushed from there.
            *r0 = r0.min(off);
            let pushed = (pos - *p0).norm().min(off - *r0);
            if pushed.is_finite() {
                self.pushed_m = self.pushed_m.max(pushed);
            }
        } else if self.start.is_some() {
            self.quiet_s += dt.max(0.0);
            if self.quiet_s >= PUSH_QUIET_S - 1e-9 {
                *self = Self {
                    last_slot: self.last_slot,
                    ..Self::default()
                };
            }
        }
        if self.pushed_m > limit_m {
            self.holding = true;
        }
        self.holding
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::ne;

    const DT: f64 = 0.05;

    #[test]
    fn a_chase_turns_into_a_hold_and_ends_when_the_hazard_is_gone() {
        let mut b = PushBound::default();
        // Fleeing west at 20 m/s from a slot that stays put: 100 m after 5 s.
        let mut t = 0.0;
        let mut held_at = None;
        while t < 10.0 {
            let pos = ne(0.0, -20.0 * t);
            if b.step(DT, pos, ne(0.0, 0.0), true, 100.0) && held_at.is_none() {
                held_at = Some(t);
            }
            t += DT;
        }
        let held_at = held_at.expect("held");
        assert!((held_at - 5.0).abs() < 0.1, "{held_at}");
        // Still held while nothing binds, for PUSH_QUIET_S; then free.
        let steps = (PUSH_QUIET_S / DT).round() as usize;
        for _ in 0..steps - 1 {
            assert!(b.step(DT, ne(0.0, -200.0), ne(0.0, 0.0), false, 100.0));
        }
        assert!(!b.step(DT, ne(0.0, -200.0), ne(0.0, 0.0), false, 100.0));
        // A new episode, only the slot remembered.
        let fresh = PushBound {
            last_slot: Some(ne(0.0, 0.0)),
            ..PushBound::default()
        };
        assert_eq!(b, fresh);
    }

    #[test]
    fn a_new_slot_in_the_middle_of_an_episode_is_no_push() {
        // Flying the slot at 10 m/s beside a neighbour for 15 s (150 m), then a repair gives
        // the vehicle a slot 117 m to the side, which it flies to, still bound.
        let mut b = PushBound::default();
        let (mut t, mut side) = (0.0, 0.0);
        while t < 30.0 {
            let slot = ne(10.0 * t, if t < 15.0 { 0.0 } else { 117.0 });
            if t >= 15.0 {
                side = (side + 10.0 * DT).min(117.0);
            }
            assert!(
                !b.step(DT, ne(10.0 * t, side), slot, true, 100.0),
                "{t}: {b:?}"
            );
            t += DT;
        }
        assert!(b.pushed_m < 1.0, "{b:?}");
        // A chase after the jump still counts in full.
        for k in 0..200 {
            let t = 30.0 + f64::from(k) * DT;
            b.step(
                DT,
                ne(10.0 * t, 117.0 - 20.0 * f64::from(k) * DT),
                ne(10.0 * t, 117.0),
                true,
                100.0,
            );
        }
        assert!(b.holding, "{b:?}");
    }

    #[test]
    fn flying_the_slot_beside_a_neighbour_or_waiting_for_one_is_no_push() {
        // Moving with the slot at 10 m/s for 60 s, a neighbour binding all along.
        let mut b = PushBound::default();
        for k in 0..1200 {
            let t = f64::from(k) * DT;
            let p = ne(10.0 * t, 0.0);
            assert!(!b.step(DT, p, p + ne(0.0, 3.0), true, 100.0));
        }
        assert!(b.pushed_m < 1.0, "{b:?}");
        // Blocked in place for 60 s while the slot moves on at 10 m/s.
        let mut b = PushBound::default();
        for k in 0..1200 {
            let t = f64::from(k) * DT;
            assert!(!b.step(DT, ne(0.0, 0.0), ne(10.0 * t, 0.0), true, 100.0));
        }
        assert!(b.pushed_m < 1e-9, "{b:?}");
    }

    #[test]
    fn short_gaps_do_not_reset_the_episode() {
        let mut b = PushBound::default();
        let mut t = 0.0;
        // Bound one step in four: the push still accumulates to the hold.
        let mut k = 0;
        while t < 8.0 {
            b.step(DT, ne(-20.0 * t, 0.0), ne(0.0, 0.0), k % 4 == 0, 100.0);
            t += DT;
            k += 1;
        }
        assert!(b.holding, "{b:?}");
    }

    #[test]
    fn nan_positions_change_nothing() {
        let mut b = PushBound::default();
        assert!(!b.step(DT, ne(f64::NAN, 0.0), ne(0.0, 0.0), true, 100.0));
        assert!(!b.step(DT, ne(0.0, 0.0), ne(f64::NAN, 0.0), true, 100.0));
        assert!(!b.holding);
    }
}
