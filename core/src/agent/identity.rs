//! One identity, one vehicle: the physical-plausibility gate on each peer's positions, and
//! the alarm when a system id is heard as two vehicles, or jumps about.
//!
//! Without signing, any node on the radio can send positions under a member's system id.
//! The order checks ([`super::boundary::check_order`]) keep out replays by time; this gate
//! keeps out positions that no vehicle could have flown to from the sender's latest:
//! each accepted position must lie in the set reachable from the previous one,
//!
//! |p - (p_0 + v_0 dt)| <= a dt_a^2 / 2 + e_p + e_v dt,   |v - v_0| <= a dt_a + e_v,
//!
//! with `a` = [`super::AgentConfig::peer_max_accel`], `dt` the sender's own time between the
//! two (`time_boot_ms`) but at most our time between their arrivals plus
//! [`LATENCY_SLACK_S`] (so a forged clock cannot widen the set), dt_a = dt + 0.2 s, and the
//! noise allowances [`POS_NOISE_M`], [`VEL_NOISE_MPS`]. A refused frame never touches the
//! sender's order state, so a second source cannot lock the genuine one out by running its
//! clock ahead: its own frames are the ones refused.
//!
//! A sender silent for `SENDER_RESTART_S` starts afresh (a restarted daemon, a vehicle back
//! in range): its next position is believed. So a teleporting sender is believed at most
//! once a second, and each time it is refused in between. While an alarm is in force, a
//! position that continues the refused stream is refused, also when it is reachable from the
//! track, and also once the track is silent, until it has been silent for [`ALARM_CLEAR_S`]:
//! a forger does not take the identity over where its phantom passes close to the genuine
//! vehicle, nor when the genuine vehicle drops out of range for a few seconds.
//!
//! **The alarm.** [`ALARM_REFUSALS`] such refusals of one identity (implausible, out of
//! order, bad time; and swarm statuses that put the leader where no formation around
//! their sender could be) within [`ALARM_WINDOW_S`] raise it; it is said again every
//! [`ALARM_CLEAR_S`] while refusals go on, and ends after that long without one. When the
//! refused positions are consistent with each other, the identity is being heard as two
//! vehicles (one of them forged), and the alarm says how far apart.

use super::Stamped;
use crate::kin::Kin;
use crate::swarm_id::SwarmId;

/// Slack on the time between two positions of one sender for the radio's latency jitter, s.
pub const LATENCY_SLACK_S: f64 = 1.0;
/// Position noise allowed between two consecutive positions (GNSS noise, an EKF reset), m.
pub const POS_NOISE_M: f64 = 6.0;
/// Velocity noise allowed, m/s.
pub const VEL_NOISE_MPS: f64 = 2.0;
/// Refusals of one identity's positions within [`ALARM_WINDOW_S`] that raise the alarm.
pub const ALARM_REFUSALS: usize = 5;
/// See [`ALARM_REFUSALS`], s.
pub const ALARM_WINDOW_S: f64 = 2.0;
/// The alarm is repeated this often while refusals go on, and ends after this long without
/// one, s.
pub const ALARM_CLEAR_S: f64 = 10.0;
/// Consistent refused positions in a row that make a second stream.
const SECOND_STREAM_FRAMES: u32 = 3;

/// Whether a vehicle at `last` can be at `new` arriving at `now` (agent clock, s),
/// accelerating at most `a_max` m/s^2. `sender_dt` is the sender's own time between the two
/// (`time_boot_ms`), when both are on one of its clocks (`clocks`); it counts for at most
/// our time between their arrivals plus [`LATENCY_SLACK_S`], and without it our time does.
pub fn reachable(last: &Stamped, sender_dt: Option<f64>, new: &Kin, now: f64, a_max: f64) -> bool {
    let ours = (now - last.t).max(0.0);
    let dt = sender_dt.map_or(ours, |s| s.min(ours + LATENCY_SLACK_S));
    let dt_a = dt + 0.2;
    let pos_err = (new.pos - (last.kin.pos + last.kin.vel * dt)).norm();
    let vel_err = (new.vel - last.kin.vel).norm();
    pos_err <= 0.5 * a_max * dt_a * dt_a + POS_NOISE_M + VEL_NOISE_MPS * dt
        && vel_err <= a_max * dt_a + VEL_NOISE_MPS
}

/// The sender's time from `last_tbm` to `tbm`, s (`tbm` follows it).
fn since(last_tbm: u32, tbm: u32) -> Option<f64> {
    Some(f64::from(tbm.wrapping_sub(last_tbm)) / 1000.0)
}

/// An alarm about one identity, for the companion to announce.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum IdentityAlarm {
    /// Refusals of this identity's positions go on (raised, or said again).
    Raised {
        /// The vehicle.
        id: SwarmId,
        /// Its inputs refused in this alarm so far (for two clocks: positions accepted on
        /// either while it lasts).
        refused: u64,
        /// Distance between the accepted and the refused stream, m, when the refused
        /// positions are consistent with each other (two vehicles under one id).
        apart_m: Option<f64>,
        /// How far apart the two clocks heard under this id are, s, when the alarm is
        /// about two interleaved clocks (`clocks`).
        clocks_apart_s: Option<f64>,
        /// First announcement of this alarm (not a repeat).
        first: bool,
    },
    /// No refusal for [`ALARM_CLEAR_S`]: the alarm is over.
    Cleared {
        /// The vehicle.
        id: SwarmId,
    },
}

impl std::fmt::Display for IdentityAlarm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Self::Raised {
                id,
                clocks_apart_s: Some(dt),
                ..
            } => write!(
                f,
                "ALARM: {} heard on two clocks {:.2} s apart, one forged; \
                 both checked against one track",
                id.address(),
                dt.abs()
            ),
            Self::Raised {
                id,
                refused,
                apart_m: Some(d),
                ..
            } => write!(
                f,
                "ALARM: {} heard as two vehicles {d:.0} m apart, one forged; \
                 {refused} positions refused",
                id.address()
            ),
            Self::Raised { id, refused, .. } => write!(
                f,
                "ALARM: {} sends positions or a leader no formation member could have; \
                 {refused} refused",
                id.address()
            ),
            Self::Cleared { id } => write!(f, "{}: identity alarm over", id.address()),
        }
    }
}

/// The watch over one peer identity's refused positions.
#[derive(Debug, Clone, Default)]
pub(super) struct IdentityWatch {
    /// Arrival times of the latest refusals, oldest first (at most [`ALARM_REFUSALS`]).
    recent: std::collections::VecDeque<f64>,
    /// The latest refused position and its `time_boot_ms`, and how many refused positions
    /// in a row were consistent with the one before.
    other: Option<(Stamped, u32)>,
    consistent: u32,
    /// The alarm in force: (refused in it, when last said, latest refusal).
    alarm: Option<(u64, f64, f64)>,
}

impl IdentityWatch {
    /// An input of this identity was refused at `now`: a position (with its
    /// `time_boot_ms`), or a swarm status (None); `accepted` is its latest accepted state.
    /// Returns the alarm to announce, if one is due.
    pub(super) fn refused(
        &mut self,
        id: SwarmId,
        position: Option<(&Stamped, u32)>,
        accepted: Option<&Stamped>,
        now: f64,
        a_max: f64,
    ) -> Option<IdentityAlarm> {
        let mut apart_m = None;
        if let Some((s, tbm)) = position {
            let chained = self.other.is_some_and(|(o, otbm)| {
                tbm >= otbm && reachable(&o, since(otbm, tbm), &s.kin, now, a_max)
            });
            self.consistent = if chained { self.consistent + 1 } else { 0 };
            self.other = Some((*s, tbm));
            apart_m = (self.consistent >= SECOND_STREAM_FRAMES)
                .then(|| accepted.map(|a| (a.kin.pos - s.kin.pos).norm()))
                .flatten();
        }
        self.note(id, now, apart_m, None)
    }

    /// A second clock of this identity, interleaved with the first, had a position
    /// accepted at `now` (`clocks`): `apart_s` between them. Returns the alarm due.
    pub(super) fn two_clocks(
        &mut self,
        id: SwarmId,
        now: f64,
        apart_s: f64,
    ) -> Option<IdentityAlarm> {
        self.note(id, now, None, Some(apart_s))
    }

    /// One more alarming input at `now`: raises the alarm on a burst, counts it in the
    /// alarm in force, and says it again every [`ALARM_CLEAR_S`].
    fn note(
        &mut self,
        id: SwarmId,
        now: f64,
        apart_m: Option<f64>,
        clocks_apart_s: Option<f64>,
    ) -> Option<IdentityAlarm> {
        if self.recent.len() == ALARM_REFUSALS {
            self.recent.pop_front();
        }
        self.recent.push_back(now);
        match &mut self.alarm {
            Some((n, said, last)) => {
                *n += 1;
                *last = now;
                if now - *said >= ALARM_CLEAR_S {
                    *said = now;
                    return Some(IdentityAlarm::Raised {
                        id,
                        refused: *n,
                        apart_m,
                        clocks_apart_s,
                        first: false,
                    });
                }
                None
            }
            None => {
                // Two clocks are an alarm at once (`clocks` counted their interleaved
                // positions); refusals need a burst.
                let burst = clocks_apart_s.is_some()
                    || self.recent.len() == ALARM_REFUSALS
                        && self
                            .recent
                            .front()
                            .is_some_and(|&t| now - t <= ALARM_WINDOW_S);
                if !burst {
                    return None;
                }
                let n = self.recent.len() as u64;
                self.alarm = Some((n, now, now));
                Some(IdentityAlarm::Raised {
                    id,
                    refused: n,
                    apart_m,
                    clocks_apart_s,
                    first: true,
                })
            }
        }
    }

    /// Ends the alarm after [`ALARM_CLEAR_S`] without a refusal.
    pub(super) fn poll(&mut self, id: SwarmId, now: f64) -> Option<IdentityAlarm> {
        let (_, _, last) = self.alarm?;
        if now - last < ALARM_CLEAR_S {
            return None;
        }
        self.alarm = None;
        self.recent.clear();
        Some(IdentityAlarm::Cleared { id })
    }

    /// Whether `s` (at `tbm`) continues the refused stream of an alarm in force: then a
    /// forged phantom passing close to the genuine track does not take it over.
    pub(super) fn continues_refused(&self, s: &Stamped, tbm: u32, now: f64, a_max: f64) -> bool {
        self.alarm.is_some()
            && self.consistent >= SECOND_STREAM_FRAMES
            && self.continues(s, tbm, now, a_max)
    }

    /// Whether `s` (at `tbm`) is reachable from the latest refused position.
    pub(super) fn continues(&self, s: &Stamped, tbm: u32, now: f64, a_max: f64) -> bool {
        self.other.is_some_and(|(o, otbm)| {
            tbm >= otbm
                && now - o.t <= ALARM_WINDOW_S
                && reachable(&o, since(otbm, tbm), &s.kin, now, a_max)
        })
    }

    /// The identity's track started afresh on the stream refused so far: it is no longer a
    /// second one (the alarm, if any, runs its course).
    pub(super) fn restarted(&mut self) {
        self.other = None;
        self.consistent = 0;
    }

    /// An alarm is in force.
    pub(super) fn alarmed(&self) -> bool {
        self.alarm.is_some()
    }
}

#[cfg(test)]
mod tests;
