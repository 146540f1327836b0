//! The order check of one peer's positions when more than one clock is heard under its
//! system id: a forger's stream, or the genuine one after a restart.
//!
//! A single `time_boot_ms` order lets a forger shut the genuine sender out: once one of
//! its positions is accepted with a clock ahead of the genuine one (a copy of the genuine
//! position is plausible), every genuine frame after it looks out of order. So the order is
//! kept per *clock* (a run of `time_boot_ms` values), up to [`MAX_CLOCKS`] per sender:
//!
//! - a position is in order when it is newer than the latest accepted one of some clock
//!   heard within [`SENDER_RESTART_S`]; of several, it continues the one whose elapsed
//!   sender time best matches our elapsed arrival time;
//! - a position older than every clock's latest is refused as out of order, and starts a
//!   candidate clock of its own: the next position that continues it is in order. So a
//!   second source is heard from its second frame on, whatever the other one's clock says,
//!   and a reordered frame of one sender is still refused (nothing continues its candidate);
//! - a time equal to a clock's latest accepted one is a duplicate, unless it continues
//!   another clock with accepted positions.
//!
//! Either way every position must still pass the plausibility gate (`identity`) against
//! the sender's latest accepted state, so two sources under one id can only move the
//! track within what one vehicle could fly. Two clocks interleaved for
//! [`TWO_CLOCK_FRAMES`] accepted positions are an identity alarm.

use super::SENDER_RESTART_S;
use super::boundary::Reject;

/// Clocks (accepted or candidate) kept per sender.
pub const MAX_CLOCKS: usize = 3;
/// Accepted positions on a second clock, interleaved with another, that raise the alarm.
pub const TWO_CLOCK_FRAMES: u32 = 5;

/// One run of a sender's `time_boot_ms`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Clock {
    /// Latest `time_boot_ms` on it (accepted, or the candidate's first).
    last_tbm: u32,
    /// Agent time of that frame, s.
    last_t: f64,
    /// Agent time it was first heard, s.
    born_t: f64,
    /// Positions accepted on it.
    accepted: u32,
}

/// Where a position's `time_boot_ms` fits (see [`Clocks::classify`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Fit {
    /// Index of the clock it continues or starts.
    index: usize,
    /// Sender time since that clock's latest, s (None: it starts the clock).
    pub(super) sender_dt: Option<f64>,
}

/// The clocks heard under one sender's system id.
#[derive(Debug, Clone, Default)]
pub(super) struct Clocks {
    clocks: [Option<Clock>; MAX_CLOCKS],
    /// Index of the clock of the latest accepted position.
    track: Option<usize>,
}

/// What accepting a position on a clock revealed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Commit {
    /// One clock, or not yet an alarm.
    Quiet,
    /// The position's clock and another have been interleaved for
    /// [`TWO_CLOCK_FRAMES`] positions: (sender time minus arrival time) of this clock
    /// minus that of the other, s.
    TwoClocks { apart_s: f64 },
}

impl Clocks {
    /// Where a position stamped `tbm` arriving at `now` fits, or why it is refused. A
    /// refusal as out of order starts a candidate clock (see the module documentation).
    pub(super) fn classify(&mut self, tbm: u32, now: f64) -> Result<Fit, Reject> {
        for c in &mut self.clocks {
            if c.is_some_and(|k| now - k.last_t > SENDER_RESTART_S) {
                *c = None;
            }
        }
        if self.track.is_some_and(|i| self.clocks[i].is_none()) {
            self.track = None;
        }
        if !self.clocks.iter().flatten().any(|k| k.accepted > 0) {
            // Nothing accepted for SENDER_RESTART_S: a restarted sender starts afresh.
            self.clocks = [None; MAX_CLOCKS];
            self.track = None;
            return Ok(Fit {
                index: 0,
                sender_dt: None,
            });
        }
        let mut best: Option<(f64, usize, f64)> = None;
        let mut bad_time = false;
        // The latest time of an accepted clock again: a duplicate, unless the frame
        // continues another accepted clock (a forger's clock ahead can hit the genuine
        // times exactly).
        let duplicate = self
            .clocks
            .iter()
            .flatten()
            .any(|k| k.accepted > 0 && k.last_tbm == tbm);
        for (i, k) in self.clocks.iter().enumerate() {
            let Some(k) = k else { continue };
            if tbm <= k.last_tbm || duplicate && k.accepted == 0 {
                continue;
            }
            let quiet = (now - k.last_t).max(0.0);
            let sender_dt = f64::from(tbm - k.last_tbm) / 1000.0;
            // Its clock may run at most twice as fast as ours, plus 10 s of slack.
            if sender_dt > 2.0 * quiet + 10.0 {
                bad_time = true;
                continue;
            }
            let mismatch = (sender_dt - quiet).abs();
            if best.is_none_or(|(m, ..)| mismatch < m) {
                best = Some((mismatch, i, sender_dt));
            }
        }
        if let Some((_, index, dt)) = best {
            return Ok(Fit {
                index,
                sender_dt: Some(dt),
            });
        }
        if duplicate {
            return Err(Reject::Duplicate);
        }
        if bad_time {
            return Err(Reject::BadTime);
        }
        // Older than every clock: a candidate clock of its own, in a free place or in that
        // of the candidate heard longest ago (never over a clock with accepted positions).
        let free = self.clocks.iter().position(Option::is_none).or_else(|| {
            (0..MAX_CLOCKS)
                .filter(|&i| self.clocks[i].is_some_and(|k| k.accepted == 0))
                .min_by(|&a, &b| {
                    let t = |i: usize| self.clocks[i].map_or(f64::INFINITY, |k| k.last_t);
                    t(a).total_cmp(&t(b))
                })
        });
        if let Some(i) = free {
            self.clocks[i] = Some(Clock {
                last_tbm: tbm,
                last_t: now,
                born_t: now,
                accepted: 0,
            });
        }
        Err(Reject::OutOfOrder)
    }

    /// Whether `fit` continues the clock of the latest accepted position (then its sender
    /// time is comparable with that position's).
    pub(super) fn on_track(&self, fit: &Fit) -> bool {
        fit.sender_dt.is_some() && self.track == Some(fit.index)
    }

    /// The position classified as `fit` was accepted.
    pub(super) fn commit(&mut self, fit: Fit, tbm: u32, now: f64) -> Commit {
        let born_t = match self.clocks[fit.index] {
            Some(k) if fit.sender_dt.is_some() => k.born_t,
            _ => now,
        };
        let accepted = self.clocks[fit.index].map_or(0, |k| k.accepted) + 1;
        self.clocks[fit.index] = Some(Clock {
            last_tbm: tbm,
            last_t: now,
            born_t,
            accepted,
        });
        self.track = Some(fit.index);
        if accepted < TWO_CLOCK_FRAMES {
            return Commit::Quiet;
        }
        // Another clock with accepted positions, fed since this one began: two sources.
        let offset = |k: &Clock| f64::from(k.last_tbm) / 1000.0 - k.last_t;
        let this = offset(&self.clocks[fit.index].expect("just set"));
        self.clocks
            .iter()
            .enumerate()
            .filter(|&(i, _)| i != fit.index)
            .filter_map(|(_, k)| *k)
            .find(|k| k.accepted > 0 && k.last_t > born_t)
            .map_or(Commit::Quiet, |k| Commit::TwoClocks {
                apart_s: this - offset(&k),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Accepts the position at (tbm, now) if it is in order, as the agent does after its
    /// other checks passed.
    fn offer(c: &mut Clocks, tbm: u32, now: f64) -> Result<Commit, Reject> {
        let fit = c.classify(tbm, now)?;
        Ok(c.commit(fit, tbm, now))
    }

    #[test]
    fn one_sender_is_checked_as_before() {
        let mut c = Clocks::default();
        assert_eq!(offer(&mut c, 5000, 1.0), Ok(Commit::Quiet));
        assert_eq!(offer(&mut c, 5000, 1.05), Err(Reject::Duplicate));
        assert_eq!(offer(&mut c, 4900, 1.06), Err(Reject::OutOfOrder));
        assert_eq!(offer(&mut c, 1_000_000, 1.07), Err(Reject::BadTime));
        // A candidate from a reordered frame does not let a duplicate through.
        assert_eq!(offer(&mut c, 5000, 1.065), Err(Reject::Duplicate));
        // Nothing continues the candidate: the next frames go on the first clock.
        for k in 1..20u32 {
            let r = offer(&mut c, 5000 + 100 * k, 1.0 + 0.1 * f64::from(k));
            assert_eq!(r, Ok(Commit::Quiet), "{k}");
            assert!(c.track == Some(0));
        }
    }

    #[test]
    fn a_clock_ahead_cannot_shut_the_genuine_one_out_and_two_clocks_alarm() {
        // Genuine at 10 Hz from tbm 1000; a copy with its clock 500 ms ahead, 50 ms later.
        let mut c = Clocks::default();
        let mut genuine_refused = 0;
        let mut alarm = None;
        for k in 0..30u32 {
            let t = 1.0 + 0.1 * f64::from(k);
            match offer(&mut c, 1000 + 100 * k, t) {
                Ok(Commit::TwoClocks { apart_s }) => alarm = alarm.or(Some((k, apart_s))),
                Ok(Commit::Quiet) => {}
                Err(_) => genuine_refused += 1,
            }
            offer(&mut c, 1500 + 100 * k, t + 0.05).expect("the forger's frames fit too");
        }
        // One genuine frame refused (the one the forger's first frame overtook), then both
        // are heard.
        assert_eq!(genuine_refused, 1);
        let (k, apart) = alarm.expect("two clocks alarm");
        assert!(k <= 8, "{k}");
        assert!((apart + 0.45).abs() < 0.01, "{apart}");
    }

    #[test]
    fn a_restarted_sender_is_heard_from_its_second_frame_and_is_no_alarm() {
        let mut c = Clocks::default();
        for k in 0..10u32 {
            offer(&mut c, 60_000 + 100 * k, 10.0 + 0.1 * f64::from(k)).unwrap();
        }
        // Restarted at 11.0: from 500 ms again.
        assert_eq!(offer(&mut c, 500, 11.0), Err(Reject::OutOfOrder));
        for k in 1..20u32 {
            let r = offer(&mut c, 500 + 100 * k, 11.0 + 0.1 * f64::from(k));
            assert_eq!(r, Ok(Commit::Quiet), "{k}");
        }
    }

    #[test]
    fn candidates_never_displace_an_accepted_clock() {
        let mut c = Clocks::default();
        offer(&mut c, 10_000, 1.0).unwrap();
        // A spray of ever older times fills the candidates; the genuine clock stays.
        for k in 0..50u32 {
            let r = offer(&mut c, 9000 - k, 1.0 + 0.001 * f64::from(k));
            assert_eq!(r, Err(Reject::OutOfOrder));
        }
        assert_eq!(offer(&mut c, 10_100, 1.1), Ok(Commit::Quiet));
        assert!(c.clocks.iter().flatten().filter(|k| k.accepted > 0).count() == 1);
    }
}
