//! What the agent knows of each vehicle being alive, and the swarm status it gossips:
//! news of every vehicle (direct or relayed, with its usual age), the follow of the
//! virtual leader copy nearest the root, and the check that a peer's assignment agrees.

use super::reassign::{RepairEvent, present};
/// Slack on how far a sender's leader may move between two of its swarm statuses beyond
/// its speed and acceleration, m.
pub const LEADER_STEP_SLACK_M: f64 = 5.0;

use super::{
    Agent, BACK_MARGIN_S, DEV_GAIN, FOLLOW_GAIN, NEWS_HORIZON_S, READY_MASK_MAX, RELAY_ALLOWANCE_S,
    RELAY_SPREAD, STATUS_FRESH_S, USUAL_AGE_GAIN,
};
use crate::gossip::{NO_NEWS, Page, SwarmStatus, WHOLE_SENT_MAX};
use crate::proto::MavMessage;

/// What an agent knows of one vehicle being alive (agent clock, s).
///
/// In a formation many radio hops across, gossip takes a peer period or two per hop, so
/// news of the far end is seconds old on arrival although it is renewed every period.
/// Judged by a fixed age, a 100-vehicle line took its far half for lost on nearly every
/// status. So each vehicle's usual arrival age is learnt, and its timeout allows for it
/// (see [`Agent::news_fresh`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct News {
    /// As of when the latest news is; `-inf`: never heard of.
    pub(super) t: f64,
    /// How old its news usually is when it arrives fresher than what we had (0 for
    /// direct frames), s; NaN before the first. A moving average over arrivals, fed only
    /// with arrivals within half a lost timeout (and [`DEV_K`] deviations) of it: the
    /// last, stale news of a vehicle that fell silent does not teach it.
    pub(super) usual: f64,
    /// The mean absolute deviation of those arrivals' ages from `usual`, s (half the first
    /// age before the second): how much the relays' waits vary (TCP's RTTVAR, RFC 6298).
    pub(super) dev: f64,
}

/// Deviations of the news age a vehicle's lost timeout allows beyond its usual age (RFC
/// 6298's K).
pub const DEV_K: f64 = 4.0;

impl News {
    pub(super) const NONE: Self = Self {
        t: f64::NEG_INFINITY,
        usual: f64::NAN,
        dev: 0.0,
    };

    /// News as of `t`, heard at `now`, under lost timeout `timeout` (s); only fresher
    /// news counts.
    pub(super) fn hear(&mut self, t: f64, now: f64, timeout: f64) {
        if t > self.t {
            self.t = t;
            let age = (now - t).max(0.0);
            if self.usual.is_nan() {
                // RFC 6298's first measurement: a deviation of half of it.
                self.usual = age;
                self.dev = 0.5 * age;
            } else if age <= self.usual + 0.5 * timeout + DEV_K * self.dev {
                let err = age - self.usual;
                self.usual += USUAL_AGE_GAIN * err;
                self.dev += DEV_GAIN * (err.abs() - self.dev);
            }
        }
    }
}

/// Inserts `(weight, vehicle)` into `top`, the two heaviest distinct vehicles, heaviest
/// first (a vehicle already in it is not added again: its weight is its slot's).
pub(super) fn insert_top2(top: &mut [(f64, usize); 2], e: (f64, usize)) {
    if top.iter().any(|&(_, v)| v == e.1) {
        return;
    }
    if e.0 > top[0].0 {
        top[1] = top[0];
        top[0] = e;
    } else if e.0 > top[1].0 {
        top[1] = e;
    }
}

impl Agent {
    /// News of `vehicle` as of `t` (agent clock), heard at `now`.
    pub(super) fn hear(&mut self, vehicle: usize, t: f64, now: f64) {
        if let Some(n) = self.news.get_mut(vehicle) {
            n.hear(t, now, self.cfg.lost_timeout_s);
        }
    }

    /// Whether `vehicle` counts as alive at `now`, given whether it did (`was`): its news
    /// is younger than the lost timeout plus, if its news usually arrives older than
    /// [`RELAY_ALLOWANCE_S`], that excess (and [`RELAY_SPREAD`] of it) and [`DEV_K`] mean
    /// deviations of its age; once lost, [`BACK_MARGIN_S`] younger than that. In a formation whose gate opens on news, a
    /// vehicle never heard of counts as alive within [`NEWS_HORIZON_S`] of the start.
    pub(super) fn news_fresh(&self, vehicle: usize, now: f64, was: bool) -> bool {
        let n = &self.news[vehicle];
        if n.t == f64::NEG_INFINITY
            && self.peers.len() > READY_MASK_MAX
            && self.started_at.is_some_and(|t| now - t <= NEWS_HORIZON_S)
        {
            return true;
        }
        let usual = if n.usual.is_nan() { 0.0 } else { n.usual };
        // News usually this young (a direct link, a hop or two) has the plain timeout,
        // which covers its spread; older news has its excess and its deviations added.
        let relayed = if usual > RELAY_ALLOWANCE_S {
            (usual - RELAY_ALLOWANCE_S) * (1.0 + RELAY_SPREAD) + DEV_K * n.dev
        } else {
            0.0
        };
        let limit = self.cfg.lost_timeout_s + relayed - if was { 0.0 } else { BACK_MARGIN_S };
        now - n.t <= limit
    }

    /// A peer's swarm status: relayed news, the root's leader copy, and a check that the
    /// peer's assignment agrees with ours.
    /// Whether `st`'s leader follows on from `from`'s previous continuous one: at most the
    /// sender's leader speed times the time between them, plus what `peer_max_accel` and
    /// [`LEADER_STEP_SLACK_M`] allow. A sender silent for `SENDER_RESTART_S` starts afresh.
    /// Only continuous statuses are followed: a forged status interleaved with the genuine
    /// ones cannot drag our copy of the leader along the route.
    fn leader_continuous(&mut self, now: f64, from: usize, st: &SwarmStatus) -> bool {
        let (sigma, speed) = (f64::from(st.sigma), f64::from(st.speed));
        let ok = match self.status_seen[from] {
            Some((s0, v0, t0)) if now - t0 <= super::SENDER_RESTART_S && now >= t0 => {
                let dt = now - t0 + 0.2;
                (sigma - (s0 + v0 * (now - t0))).abs()
                    <= 0.5 * self.cfg.peer_max_accel * dt * dt + LEADER_STEP_SLACK_M
            }
            _ => true,
        };
        if ok {
            self.status_seen[from] = Some((sigma, speed, now));
        }
        ok
    }

    pub(super) fn handle_status(&mut self, now: f64, from: usize, st: SwarmStatus) {
        if st.flying {
            self.hear(from, now, now);
        }
        // The sender's own entry is not news: its `flying` flag decides (above); nor is
        // ours. Both are put back after a branch-free merge over the status's vehicles (this
        // loop runs once per status received: over every vehicle of a whole status, over at
        // most `PAGE_AGES` of a paged one).
        let keep = [self.own_slot, from].map(|v| (v, self.news.get(v).copied()));
        let timeout = self.cfg.lost_timeout_s;
        let from_v = st.ages_from();
        for (n, &age) in self.news[from_v..].iter_mut().zip(&st.ages_ds) {
            if age != NO_NEWS {
                n.hear(now - f64::from(age) * 0.1, now, timeout);
            }
        }
        for (v, old) in keep {
            if let Some(old) = old {
                self.news[v] = old;
            }
        }
        // The baseline (ALGORITHM.md item 12) has neither the repair nor this follow.
        let cmufc = self.ctx.mission.controller == crate::mission::Controller::Cmufc;
        if self.started && st.started && cmufc {
            self.heard_arrived |= st.arrived;
            // Follow the copy of the virtual leader of the vehicle nearest the root that we
            // hear: each follows one closer to the root, so every copy converges on the
            // root's, hop by hop, also where the root is out of direct range. Where we hear
            // none closer to the root than we are, follow one that has fresh news of a
            // vehicle closer to the root than any we hear: it follows that one's copy, hop by
            // hop. A relay that holds a lower slot than ours is then still our way to the
            // root's copy (paper-repair: the pushed UAV 3, slot 2, hears only UAV 5, slot 4,
            // which hears the root; before, UAV 3's copy stood still for its own lag while
            // the others' ran on, and the two groups flew on side by side out of range).
            let [first, second] = self.heaviest_fresh(now);
            let weight = |v: usize| {
                self.repair.assignment.slot_of[v]
                    .map_or(f64::NEG_INFINITY, |s| self.ctx.layering.weight[s])
            };
            let ours = weight(self.own_slot);
            let best_other = if first.1 == from { second.0 } else { first.0 };
            let w = weight(from);
            let direct = w > ours && w >= best_other;
            // Only when no direct rule applies: this runs on every status received.
            let via = !direct && {
                let fresh_ds = (STATUS_FRESH_S * 10.0) as u8;
                let relayed = (from_v..)
                    .zip(&st.ages_ds)
                    .filter(|&(v, &age)| v < self.peers.len() && age <= fresh_ds)
                    .map(|(v, _)| weight(v))
                    .fold(f64::NEG_INFINITY, f64::max);
                relayed > ours.max(w).max(best_other)
            };
            if (direct || via) && self.leader_continuous(now, from, &st) {
                self.law.follow(
                    f64::from(st.sigma),
                    f64::from(st.speed),
                    f64::from(st.scale),
                    FOLLOW_GAIN,
                    &self.ctx,
                );
            }
            // A whole status carries the sender's occupant list; a paged one its digest,
            // and pages of the list while the two differ (`paging`).
            match st.page {
                None if self.repair.occupant != st.occupant => {
                    self.disagree(from, &st.occupant, st.epoch);
                }
                None => {}
                Some(page) if page.digest == self.repair.digest => {}
                Some(page) => {
                    if let Some((list, epoch)) = self.gather(page, &st.occupant, st.epoch, now) {
                        self.disagree(from, &list, epoch);
                    }
                }
            }
        }
        // Keep the follow cache exact: `from` now holds a fresh status.
        if let Some((at, top)) = &mut self.follow_cache
            && *at == now
        {
            let in_top = top.iter().any(|&(_, v)| v == from);
            if !st.started && in_top {
                self.follow_cache = None;
            } else if st.started && !in_top && from != self.own_slot {
                let w = self.repair.assignment.slot_of[from]
                    .map_or(f64::NEG_INFINITY, |s| self.ctx.layering.weight[s]);
                insert_top2(top, (w, from));
            }
        }
        self.peer_status[from] = Some((st, now));
    }

    /// `from` holds the assignment `occupant` (the whole list, validated: every vehicle
    /// in it is one of ours), epoch `peer_epoch`, while ours differs. With the same problem
    /// vehicles, that is a disagreement.
    fn disagree(&mut self, from: usize, occupant: &[u16], peer_epoch: u16) {
        if present(occupant, self.peers.len()).is_none_or(|p| p != self.repair.placed) {
            return;
        }
        // Views raced (two repair candidates within a hair of each other): the
        // lexicographically smallest occupant list wins. Min is order-independent and every
        // vehicle republishes what it holds, so the group converges on one list within a
        // few peer periods, with no negotiation round.
        self.repair.disagreements += 1;
        self.repair.events.push(RepairEvent::Disagreement {
            peer: self.cfg.slots[from],
            epoch: self.repair.epoch,
            digest: self.repair.assignment.digest(),
            peer_epoch,
        });
        if occupant < self.repair.occupant.as_slice() {
            self.adopt(occupant, peer_epoch);
        }
    }

    /// The two heaviest peers (weight of the slot each holds, vehicle) whose latest status
    /// says started and is at most [`STATUS_FRESH_S`] old at `now`; `(-inf, usize::MAX)`
    /// fills the missing. One pass per agent time and assignment instead of one per status
    /// received: with N peers that is O(N) per tick, not O(N^2).
    pub(super) fn heaviest_fresh(&mut self, now: f64) -> [(f64, usize); 2] {
        if let Some((at, top)) = self.follow_cache
            && at == now
        {
            return top;
        }
        let mut top = [(f64::NEG_INFINITY, usize::MAX); 2];
        for (v, entry) in self.peer_status.iter().enumerate() {
            if v != self.own_slot
                && entry
                    .as_ref()
                    .is_some_and(|(p, t)| p.started && now - t <= STATUS_FRESH_S)
            {
                let w = self.repair.assignment.slot_of[v]
                    .map_or(f64::NEG_INFINITY, |s| self.ctx.layering.weight[s]);
                insert_top2(&mut top, (w, v));
            }
        }
        self.follow_cache = Some((now, top));
        top
    }

    /// This vehicle's swarm status for its peers: whole up to [`WHOLE_SENT_MAX`] vehicles, the
    /// next page beyond (`paging`). Always some (an Option for the callers that send it).
    pub fn swarm_status(&mut self, now: f64) -> Option<MavMessage> {
        let n = self.peers.len();
        let (ages, slots) = if n <= WHOLE_SENT_MAX {
            (0..n, 0..n)
        } else {
            self.next_page(now)
        };
        let page = (n > WHOLE_SENT_MAX).then_some(Page {
            n,
            ages_from: ages.start,
            occupant_from: slots.start,
            digest: self.repair.digest,
        });
        let ages_ds = ages
            .map(|v| {
                if v == self.own_slot {
                    return if self.ready_since.is_some() {
                        0
                    } else {
                        NO_NEWS
                    };
                }
                // Rounded up, plus one unit for the time in flight: along any loop of
                // relays an age only grows, so news of a silent vehicle dies out instead
                // of circulating (rounded to nearest, it stayed a few seconds old for ever
                // on real links). News older than 25 s is not relayed.
                let t = self.news[v].t;
                let age = ((now - t).max(0.0) * 10.0).ceil() + 1.0;
                if age < f64::from(NO_NEWS) {
                    age as u8
                } else {
                    NO_NEWS
                }
            })
            .collect();
        let occupant = self.repair.occupant[slots].to_vec();
        Some(
            SwarmStatus {
                started: self.started,
                flying: self.ready_since.is_some(),
                adrift: self.adrift,
                arrived: self.frozen_at_target(),
                epoch: self.repair.epoch,
                sigma: self.law.sigma as f32,
                speed: self.law.leader_speed as f32,
                scale: self.law.scale as f32,
                ages_ds,
                occupant,
                page,
            }
            .to_message(),
        )
    }
}
