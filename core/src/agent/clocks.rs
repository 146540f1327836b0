//! The order check of one peer's positions when more than one clock is heard under its
//! system id: a forger's stream, or the genuine one after a restart.
//!
//! A single `time_boot_ms` order lets a forger shut the genuine sender out: once one of
//! its positions is accepted with a clock ahead of the genuine one (a copy of the genuine
//! position is plausible), every genuine frame after it looks out of order. So the order is
//! kept per *clock* (a run of `time_boot_ms` values), up to [`MAX_CLOCKS`] per sender:
//!
//! - a position belongs to a clock when its sender time minus its arrival time (its
//!   *offset*) is at most [`CLOCK_MATCH_S`] above that clock's *lead* (the greatest offset
//!   heard on it: its least delayed frame) and at most [`CLOCK_LATE_S`] below it (a frame
//!   held up in a radio's queue or a busy host). Of the clocks it fits, it takes the one
//!   whose lead is lowest: a late frame is not a clock ahead. On it, a time not after the
//!   latest is refused as a duplicate or out of order (a reordered frame);
//! - a position on no clock heard within [`SENDER_RESTART_S`] is refused as out of order
//!   (or, far ahead of every clock, as a bad time), and starts a candidate clock: the next
//!   position that continues it is heard. So a second source is heard from its second frame
//!   on, whatever the other one's clock says. With every place taken, the candidate takes
//!   that of the oldest candidate, or else of the youngest accepted clock (never the
//!   track's): clocks a forger adds cannot push out the sender heard before them.
//!
//! Either way every position must still pass the plausibility gate (`identity`) against
//! the sender's latest accepted state, so two sources under one id can only move the
//! track within what one vehicle could fly. Two clocks interleaved for
//! [`TWO_CLOCK_FRAMES`] accepted positions, [`TWO_CLOCKS_MIN_APART_S`] or more apart, are an
//! identity alarm.

use super::SENDER_RESTART_S;
use super::boundary::{Reject, too_far_ahead};

/// How far a frame's offset may be above a clock's lead (less delayed than any frame heard
/// on it) to belong to it, s: a radio's jitter.
pub const CLOCK_MATCH_S: f64 = 0.25;
/// How far a frame's offset may be below a clock's lead (held up longer than its least
/// delayed frame) to belong to it, s. Delay only ever lowers an offset; at 0.25 s a host
/// stall of 30 ms at 10x speed-up split one sender into two clocks and raised a false
/// identity alarm (`tests/e2e/launch.rs`). At 1 s, the unsigned replay of the attack suite
/// (`sitl/tests/attacks.rs`) took vehicle 5's identity over at vehicle 3 when the genuine
/// sender fell silent for 1.05 s (docs/security.md, residual risks).
pub const CLOCK_LATE_S: f64 = 0.5;
/// How fast a clock's lead may fall without a frame that restores it, s per s: two
/// crystals' drift (tens of ppm) with a wide margin.
const LEAD_DRIFT: f64 = 1e-3;
/// Clocks (accepted or candidate) kept per sender.
pub const MAX_CLOCKS: usize = 3;
/// Accepted positions on a second clock, interleaved with another, that raise the alarm.
pub const TWO_CLOCK_FRAMES: u32 = 5;

/// Two clocks whose leads are at least this far apart are two sources, s: more than a
/// radio's jitter.
pub const TWO_CLOCKS_MIN_APART_S: f64 = 0.25;

/// Sender time minus arrival time (agent clock) of a frame stamped `tbm` at `now`, s.
fn offset(tbm: u32, now: f64) -> f64 {
    f64::from(tbm) / 1000.0 - now
}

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
    /// The greatest offset heard on it (its least delayed frame), falling at
    /// [`LEAD_DRIFT`], s.
    lead: f64,
}

impl Clock {
    /// Its lead at `now`.
    fn lead_at(&self, now: f64) -> f64 {
        self.lead - LEAD_DRIFT * (now - self.last_t).max(0.0)
    }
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
        // The clock this frame's time belongs to: of those whose lead is at most
        // CLOCK_MATCH_S below its offset (a radio's jitter) and at most CLOCK_LATE_S above
        // it (a frame held up), the one with the lowest lead.
        let o = offset(tbm, now);
        let near = (0..MAX_CLOCKS)
            .filter_map(|i| self.clocks[i].map(|k| (i, k, k.lead_at(now) - o)))
            .filter(|&(.., d)| (-CLOCK_MATCH_S..CLOCK_LATE_S).contains(&d))
            .min_by(|a, b| a.2.total_cmp(&b.2));
        if let Some((index, k, _)) = near {
            if tbm == k.last_tbm {
                return Err(Reject::Duplicate);
            }
            if tbm < k.last_tbm {
                // A reordered frame of that clock.
                return Err(Reject::OutOfOrder);
            }
            return Ok(Fit {
                index,
                sender_dt: Some(f64::from(tbm - k.last_tbm) / 1000.0),
            });
        }
        // A time of its own. Far ahead of the clocks heard (its clock at most twice as fast
        // as ours, plus 10 s): refused. Else a candidate clock, refused until the next frame
        // continues it: in a free place, or that of the oldest candidate, or else of the
        // youngest accepted clock (not the track's), so that clocks a forger adds cannot
        // push out the sender heard before them.
        let far = self
            .clocks
            .iter()
            .flatten()
            .filter(|k| k.accepted > 0)
            .all(|k| {
                let quiet = (now - k.last_t).max(0.0);
                tbm > k.last_tbm && too_far_ahead(f64::from(tbm - k.last_tbm) / 1000.0, quiet)
            });
        if far {
            return Err(Reject::BadTime);
        }
        let last_t = |i: usize| self.clocks[i].map_or(f64::INFINITY, |k| k.last_t);
        let born_t = |i: usize| self.clocks[i].map_or(f64::NEG_INFINITY, |k| k.born_t);
        let count = |i: usize| self.clocks[i].map_or(0, |k| k.accepted);
        let place = self
            .clocks
            .iter()
            .position(Option::is_none)
            .or_else(|| {
                (0..MAX_CLOCKS)
                    .filter(|&i| count(i) == 0)
                    .min_by(|&a, &b| last_t(a).total_cmp(&last_t(b)))
            })
            .or_else(|| {
                (0..MAX_CLOCKS)
                    .filter(|&i| self.track != Some(i))
                    .max_by(|&a, &b| born_t(a).total_cmp(&born_t(b)))
            });
        if let Some(i) = place {
            self.clocks[i] = Some(Clock {
                last_tbm: tbm,
                last_t: now,
                born_t: now,
                accepted: 0,
                lead: offset(tbm, now),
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
        let o = offset(tbm, now);
        let (born_t, lead) = match self.clocks[fit.index] {
            Some(k) if fit.sender_dt.is_some() => (k.born_t, k.lead_at(now).max(o)),
            _ => (now, o),
        };
        let accepted = self.clocks[fit.index].map_or(0, |k| k.accepted) + 1;
        let clock = Clock {
            last_tbm: tbm,
            last_t: now,
            born_t,
            accepted,
            lead,
        };
        self.clocks[fit.index] = Some(clock);
        self.track = Some(fit.index);
        if accepted < TWO_CLOCK_FRAMES {
            return Commit::Quiet;
        }
        // Another clock with accepted positions, fed since this one began, and at least
        // TWO_CLOCKS_MIN_APART_S apart: two sources (closer, a reordered frame's candidate
        // that the jitter fed).
        let this = clock.lead;
        self.clocks
            .iter()
            .enumerate()
            .filter(|&(i, _)| i != fit.index)
            .filter_map(|(_, k)| *k)
            .find(|k| {
                k.accepted > 0
                    && k.last_t > born_t
                    && (this - k.lead_at(now)).abs() >= TWO_CLOCKS_MIN_APART_S
            })
            .map_or(Commit::Quiet, |k| Commit::TwoClocks {
                apart_s: this - k.lead_at(now),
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
            let r = offer(&mut c, 1500 + 100 * k, t + 0.05);
            assert!(
                r.is_ok() || k == 0,
                "the forger's frames fit too: {k} {r:?}"
            );
        }
        // Both are heard: the genuine frames all, the forger's from its second.
        assert_eq!(genuine_refused, 0);
        let (k, apart) = alarm.expect("two clocks alarm");
        assert!(k <= 8, "{k}");
        assert!((apart + 0.45).abs() < 0.01, "{apart}");
    }

    #[test]
    fn one_sender_held_up_in_a_queue_or_a_stall_is_one_clock() {
        // 10 Hz. Frames 30-49 held up 0.3 s (a queue), 60-64 arrive together at the time of
        // 64 plus 0.05 s (a stall of 0.45 s), then on time again. Before leads, the queue
        // started a second clock 0.3 s behind and raised a two-clock alarm (launch e2e).
        let mut c = Clocks::default();
        for k in 0..120u32 {
            let on_time = 1.0 + 0.1 * f64::from(k);
            let t = match k {
                30..=49 => on_time + 0.3,
                60..=64 => 1.0 + 6.4 + 0.05 + 0.001 * f64::from(k - 60),
                _ => on_time,
            };
            assert_eq!(offer(&mut c, 1000 + 100 * k, t), Ok(Commit::Quiet), "{k}");
        }
        assert_eq!(c.clocks.iter().flatten().count(), 1);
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

    #[test]
    fn three_forged_clocks_ahead_cannot_lock_the_genuine_one_out() {
        // Copies of the genuine positions on three clocks 3 s, 1.5 s and 0.5 s ahead (a
        // forger whose frames arrive within CLOCK_MATCH_S of the genuine clock's time is on
        // that clock: docs/security.md, residual risk).
        let mut c = Clocks::default();
        let mut genuine_refused = 0;
        for k in 0..80u32 {
            let t = 1.0 + 0.1 * f64::from(k);
            let g = 1000 + 100 * k;
            if offer(&mut c, g, t).is_err() {
                genuine_refused += 1;
            }
            for (d, ahead) in [(0.02, 3000), (0.04, 1500), (0.06, 500)] {
                let _ = offer(&mut c, g + ahead, t + d);
            }
        }
        assert_eq!(genuine_refused, 0, "{genuine_refused} of 80 refused");
    }

    #[test]
    fn one_jittery_sender_with_reordered_frames_is_no_alarm() {
        // 10 Hz with 0-60 ms of arrival jitter, and now and then a frame overtaken.
        let mut c = Clocks::default();
        let jitter = [0.0, 0.06, 0.01, 0.05, 0.0, 0.03, 0.06, 0.0, 0.02, 0.04];
        for k in 0..300u32 {
            let (a, b) = if k % 17 == 5 { (k + 1, k) } else { (k, k + 1) };
            for (i, f) in [a, b].into_iter().enumerate() {
                if i == 1 && k % 17 != 5 {
                    continue;
                }
                let t = 1.0 + 0.1 * f64::from(f) + jitter[f as usize % 10] + 0.001 * i as f64;
                let r = offer(&mut c, 1000 + 100 * f, t);
                assert!(
                    !matches!(r, Ok(Commit::TwoClocks { .. })),
                    "frame {f}: {r:?}"
                );
            }
        }
    }
}
