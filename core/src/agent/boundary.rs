//! The agent's boundary: every FC and peer frame is checked here (sender, order, rate,
//! value ranges) and validated into domain types; a refusal is a [`Reject`] value and is
//! counted in [`Rejects`].

use super::clocks::{Commit, Fit};
use super::identity::{ALARM_CLEAR_S, reachable};
use super::{Agent, IdentityAlarm, MAX_ALTITUDE_M, SENDER_RESTART_S, Stamped};
use crate::geo::ne;
use crate::gossip::SwarmStatus;
use crate::kin::Kin;
use crate::proto::{COMP_AUTOPILOT, MavHeader, MavMessage};
use crate::swarm_id::SwarmId;
use mavlink::dialects::ardupilotmega::{GLOBAL_POSITION_INT_DATA, MavState, MavType};

/// Why an input was dropped at the boundary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Rejects {
    /// NaN, inf or out-of-range values (lat/lon, distance from origin, speed).
    pub bad_value: u64,
    /// Peer frames from a system id that is not in the formation.
    pub unknown_peer: u64,
    /// Peer frames claiming our own system id.
    pub spoofed_own_id: u64,
    /// Swarm status payloads that do not decode for this formation.
    pub bad_status: u64,
    /// FC frames from another system, or a component other than the autopilot.
    pub foreign_fc: u64,
    /// Positions older than the sender's latest (by `time_boot_ms`).
    pub out_of_order: u64,
    /// Positions with the same `time_boot_ms` as the sender's latest.
    pub duplicate: u64,
    /// Positions whose `time_boot_ms` jumps implausibly far ahead of the sender's latest.
    pub bad_time: u64,
    /// Peer frames beyond the per-sender rate limit (`peer_rate_hz`, `peer_burst`).
    pub flood: u64,
    /// Peer positions outside the set reachable from the sender's latest (`identity`).
    pub implausible: u64,
}

/// Why one input was dropped (each adds one to its counter in [`Rejects`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reject {
    /// See [`Rejects::bad_value`].
    BadValue,
    /// See [`Rejects::unknown_peer`].
    UnknownPeer,
    /// See [`Rejects::spoofed_own_id`].
    SpoofedOwnId,
    /// See [`Rejects::bad_status`].
    BadStatus,
    /// See [`Rejects::foreign_fc`].
    ForeignFc,
    /// See [`Rejects::out_of_order`].
    OutOfOrder,
    /// See [`Rejects::duplicate`].
    Duplicate,
    /// See [`Rejects::bad_time`].
    BadTime,
    /// See [`Rejects::flood`].
    Flood,
    /// See [`Rejects::implausible`].
    Implausible,
}

impl Rejects {
    pub(super) fn count(&mut self, r: Reject) {
        let c = match r {
            Reject::BadValue => &mut self.bad_value,
            Reject::UnknownPeer => &mut self.unknown_peer,
            Reject::SpoofedOwnId => &mut self.spoofed_own_id,
            Reject::BadStatus => &mut self.bad_status,
            Reject::ForeignFc => &mut self.foreign_fc,
            Reject::OutOfOrder => &mut self.out_of_order,
            Reject::Duplicate => &mut self.duplicate,
            Reject::BadTime => &mut self.bad_time,
            Reject::Flood => &mut self.flood,
            Reject::Implausible => &mut self.implausible,
        };
        *c += 1;
    }

    /// Inputs dropped, all reasons.
    pub fn total(&self) -> u64 {
        self.bad_value
            + self.unknown_peer
            + self.spoofed_own_id
            + self.bad_status
            + self.foreign_fc
            + self.out_of_order
            + self.duplicate
            + self.bad_time
            + self.flood
            + self.implausible
    }
}

/// The rate-limit buckets of one peer, each `peer_rate_hz` deep `peer_burst`.
#[derive(Debug, Clone, Copy)]
pub(super) enum Bucket {
    /// Accepted positions.
    Position = 0,
    /// Accepted swarm statuses.
    Status = 1,
    /// Heartbeats.
    Heartbeat = 2,
    /// Everything else (status texts, slot vectors, ...).
    Other = 3,
    /// Accepted FC positions forwarded to the radio (component 1).
    FcPosition = 4,
}

/// How far beyond the position noise an FC position may be from its companion's, heard at
/// the same time, to vouch for the FC track, m (the companion forwards its FC's positions).
pub const FC_AGREE_M: f64 = 4.0;

/// Slack on how far a swarm status may put the leader from its sender, m.
pub const LEADER_SLACK_M: f64 = 100.0;

/// Whether a sender's clock ran `sender_dt` s while ours ran `quiet` s: at most twice as
/// fast, plus 10 s of slack.
pub(super) fn too_far_ahead(sender_dt: f64, quiet: f64) -> bool {
    sender_dt > 2.0 * quiet.max(0.0) + 10.0
}

/// The ordering check of the own FC's `time_boot_ms` (a peer's has one per clock,
/// `clocks`): `prev` is the (time_boot_ms, agent time) of its latest accepted position.
pub(super) fn check_order(
    prev: Option<(u32, f64)>,
    time_boot_ms: u32,
    now: f64,
) -> Result<(), Reject> {
    let Some((last, t)) = prev else {
        return Ok(());
    };
    let quiet = now - t;
    if quiet > SENDER_RESTART_S {
        // Silent long enough: a restarted sender starts its clock again.
        return Ok(());
    }
    if time_boot_ms == last {
        return Err(Reject::Duplicate);
    }
    if time_boot_ms < last {
        return Err(Reject::OutOfOrder);
    }
    if too_far_ahead(f64::from(time_boot_ms - last) / 1000.0, quiet) {
        return Err(Reject::BadTime);
    }
    Ok(())
}

impl Agent {
    /// The order and plausibility checks of a peer's position against its latest accepted
    /// one (a sender silent for [`SENDER_RESTART_S`] starts afresh): the clock it fits
    /// (`clocks`), to commit once every other check passed.
    fn check_peer_position(
        &mut self,
        slot: usize,
        s: &Stamped,
        time_boot_ms: u32,
        now: f64,
    ) -> Result<Fit, Reject> {
        let seen = self.peer_seen[slot];
        // A position that continues the refused stream of an alarm is the forger, passing
        // close to the genuine vehicle or waiting for it to fall silent: refused, until the
        // genuine track has been silent for ALARM_CLEAR_S (then the sender starts afresh,
        // whatever it is: a vehicle whose position jumped is believed again).
        let recent = seen.is_some_and(|(_, t)| now - t <= ALARM_CLEAR_S);
        if recent
            && self.identity[slot].continues_refused(s, time_boot_ms, now, self.cfg.peer_max_accel)
        {
            return Err(Reject::Implausible);
        }
        let fit = self.peer_clocks[slot].classify(time_boot_ms, now)?;
        // The sender's own time only between two positions of one clock.
        let sender_dt = fit
            .sender_dt
            .filter(|_| self.peer_clocks[slot].on_track(&fit));
        if let (Some(last), Some((_, t))) = (self.peers[slot], seen)
            && now - t <= SENDER_RESTART_S
            && !reachable(&last, sender_dt, &s.kin, now, self.cfg.peer_max_accel)
        {
            return Err(Reject::Implausible);
        }
        Ok(fit)
    }

    /// The order and plausibility checks of a peer's FC position (`clocks`, `identity`)
    /// against its FC's latest.
    fn check_fc_position(
        &mut self,
        slot: usize,
        s: &Stamped,
        time_boot_ms: u32,
        now: f64,
    ) -> Result<Fit, Reject> {
        let fit = self.peer_fc_clocks[slot].classify(time_boot_ms, now)?;
        let sender_dt = fit
            .sender_dt
            .filter(|_| self.peer_fc_clocks[slot].on_track(&fit));
        if let Some(last) = self.peer_fc[slot]
            && fit.sender_dt.is_some()
            && !reachable(&last, sender_dt, &s.kin, now, self.cfg.peer_max_accel)
        {
            return Err(Reject::Implausible);
        }
        Ok(fit)
    }

    /// Takes one token from `slot`'s bucket `which`, or refuses the frame as a flood.
    fn take_token(&mut self, slot: usize, which: Bucket, now: f64) -> Result<(), Reject> {
        let which = which as usize;
        let (tokens, t) = self.peer_tokens[slot][which];
        let refill = if now > t {
            (now - t) * self.cfg.peer_rate_hz
        } else {
            0.0
        };
        let tokens = (tokens + refill).min(self.cfg.peer_burst);
        let t = if now > t { now } else { t };
        if tokens.is_nan() || tokens < 1.0 {
            self.peer_tokens[slot][which] = (tokens, t);
            return Err(Reject::Flood);
        }
        self.peer_tokens[slot][which] = (tokens - 1.0, t);
        Ok(())
    }

    /// Feeds a refusal of `slot`'s input to its identity watch, and queues the alarm due.
    fn watch_refusal(&mut self, slot: usize, position: Option<(&Stamped, u32)>, now: f64) {
        let accepted = self.peers[slot];
        let a = self.identity[slot].refused(
            self.cfg.slots[slot],
            position,
            accepted.as_ref(),
            now,
            self.cfg.peer_max_accel,
        );
        self.queue_alarm(a);
    }

    /// A position check's result, its refusals (but duplicates) fed to `slot`'s identity
    /// watch with the `position` refused, if any.
    fn watched(
        &mut self,
        slot: usize,
        r: Result<Fit, Reject>,
        position: Option<(&Stamped, u32)>,
        now: f64,
    ) -> Result<Fit, Reject> {
        if let Err(e) = r
            && e != Reject::Duplicate
        {
            self.watch_refusal(slot, position, now);
        }
        r
    }

    /// Two interleaved clocks under `slot`'s identity (`clocks`) raise its alarm.
    fn watch_commit(&mut self, slot: usize, c: Commit, now: f64) {
        if let Commit::TwoClocks { apart_s } = c {
            let a = self.identity[slot].two_clocks(self.cfg.slots[slot], now, apart_s);
            self.queue_alarm(a);
        }
    }

    /// Queues an identity alarm for the companion, counting the new ones.
    fn queue_alarm(&mut self, a: Option<IdentityAlarm>) {
        if let Some(a) = a {
            if matches!(a, IdentityAlarm::Raised { first: true, .. }) {
                self.identity_alarms += 1;
            }
            self.alarms.push(a);
        }
    }

    /// Whether a swarm status from `slot` that puts the leader at progress `sigma` does so
    /// farther from its sender's latest position (accepted within `SENDER_RESTART_S`) than
    /// a formation around it could reach: the formation's radius at scale 1, plus the lag
    /// at which the leader stops, plus [`LEADER_SLACK_M`]. Not judged while we escape
    /// interference (the leader is off the route then) or without a fresh position.
    fn leader_implausible(&self, slot: usize, sigma: f32, now: f64) -> bool {
        let Some(p) = self.peers[slot].filter(|p| now - p.t <= SENDER_RESTART_S) else {
            return false;
        };
        if self.law.escape.is_some() {
            return false;
        }
        let leader = self.law.route.point_at(f64::from(sigma));
        let reach = self.ctx.formation.radius() + self.ctx.mission.law.lag_stop_m + LEADER_SLACK_M;
        (leader - p.kin.pos).norm() > reach
    }

    /// Validates a `GLOBAL_POSITION_INT` into the shared local frame.
    pub(super) fn validate_gpi(&self, d: &GLOBAL_POSITION_INT_DATA, now: f64) -> Option<Stamped> {
        if !(-900_000_000..=900_000_000).contains(&d.lat)
            || !(-1_800_000_000..=1_800_000_000).contains(&d.lon)
            || (d.lat == 0 && d.lon == 0)
        {
            return None;
        }
        let p = self.origin().from_mavlink_int(d.lat, d.lon, d.alt);
        if !p.iter().all(|x| x.is_finite())
            || ne(p[0], p[1]).norm() > self.cfg.max_range_m
            || p[2].abs() > MAX_ALTITUDE_M
        {
            return None;
        }
        let v = ne(f64::from(d.vx) * 0.01, f64::from(d.vy) * 0.01);
        if v.norm() > self.cfg.max_speed || f64::from(d.vz).abs() * 0.01 > self.cfg.max_speed {
            return None;
        }
        Some(Stamped {
            kin: Kin {
                pos: ne(p[0], p[1]),
                vel: v,
            },
            down: p[2],
            t: now,
        })
    }

    /// A message from our own flight controller (dropped and counted if it fails the
    /// boundary checks; see [`Agent::accept_fc`]).
    pub fn handle_fc(&mut self, now: f64, header: &MavHeader, msg: &MavMessage) {
        let _ = self.accept_fc(now, header, msg);
    }

    /// [`Agent::handle_fc`], saying why a message was dropped.
    pub fn accept_fc(
        &mut self,
        now: f64,
        header: &MavHeader,
        msg: &MavMessage,
    ) -> Result<(), Reject> {
        let r = self.fc_input(now, header, msg);
        self.counted(r)
    }

    /// Counts a refusal, and passes the result on.
    pub(super) fn counted(&mut self, r: Result<(), Reject>) -> Result<(), Reject> {
        if let Err(e) = r {
            self.rejects.count(e);
        }
        r
    }

    pub(super) fn fc_input(
        &mut self,
        now: f64,
        header: &MavHeader,
        msg: &MavMessage,
    ) -> Result<(), Reject> {
        if header.system_id != u32::from(self.cfg.id.sysid())
            || header.component_id != COMP_AUTOPILOT
        {
            return Err(Reject::ForeignFc);
        }
        if let MavMessage::GLOBAL_POSITION_INT(d) = msg {
            let s = self.validate_gpi(d, now).ok_or(Reject::BadValue)?;
            check_order(self.own_seen, d.time_boot_ms, now)?;
            let a_max = self.cfg.peer_max_accel;
            self.accel[self.own_slot].update(s.kin.vel, d.time_boot_ms, a_max);
            self.own = Some(s);
            self.own_seen = Some((d.time_boot_ms, now));
            self.last_gpi = Some(d.clone());
        }
        Ok(())
    }

    /// A message from another vehicle's daemon on the peer network (dropped and counted if
    /// it fails the boundary checks; see [`Agent::accept_peer`]).
    pub fn handle_peer(&mut self, now: f64, header: &MavHeader, msg: &MavMessage) {
        let _ = self.accept_peer(now, header, msg);
    }

    /// [`Agent::handle_peer`], saying why a message was dropped.
    pub fn accept_peer(
        &mut self,
        now: f64,
        header: &MavHeader,
        msg: &MavMessage,
    ) -> Result<(), Reject> {
        let r = self.peer_input(now, header, msg);
        // What the radio delivers of a member's companion stream, whatever the frame says;
        // but not a frame refused as a flood, which the field log leaves out (a replay
        // must see what we saw).
        if r != Err(Reject::Flood)
            && let Some(id) = SwarmId::of_companion(header.system_id, header.component_id)
            && id != self.cfg.id
            && let Some(slot) = self.member_slot(id)
        {
            self.delivery[slot].observe(header.sequence, now);
        }
        self.counted(r)
    }

    /// A frame from the vehicle's own radio (`Link::Radio`): its link report
    /// (`linkq::LinkReport`) updates the floor estimate; anything else is ignored.
    pub fn accept_radio(
        &mut self,
        now: f64,
        header: &MavHeader,
        msg: &MavMessage,
    ) -> Result<(), Reject> {
        let r = if header.system_id != u32::from(self.cfg.id.sysid())
            || header.component_id != crate::linkq::COMP_RADIO
        {
            Err(Reject::UnknownPeer)
        } else if let MavMessage::DATA96(d) = msg {
            match crate::linkq::LinkReport::from_msg(d) {
                Ok(rep) => {
                    if let Some(f) = rep.floor_dbm {
                        self.floor.observe(f, now);
                        self.sense_floor(now, f);
                    }
                    self.observe_rssi(now, &rep.rssi);
                    Ok(())
                }
                Err(crate::linkq::BadReport::NotALinkReport) => Ok(()),
                Err(crate::linkq::BadReport::Malformed) => Err(Reject::BadValue),
            }
        } else {
            Ok(())
        };
        self.counted(r)
    }

    /// The slot of formation member `id`, if it is one.
    pub(super) fn member_slot(&self, id: SwarmId) -> Option<usize> {
        let s = self.slot_of_id[id.index()];
        (s != u16::MAX).then_some(usize::from(s))
    }

    /// The slot of the other member that sent a peer frame, by its header.
    pub fn peer_slot(&self, header: &MavHeader) -> Option<usize> {
        let id = self.sender(header).ok().filter(|&id| id != self.cfg.id)?;
        self.member_slot(id)
    }

    /// Who sent a peer frame: a member's companion (`swarm_id`: its system id and its
    /// bank's component), or a member's FC forwarded to the radio (component 1). An FC
    /// carries only its system id, so in a formation of more than one bank its frames
    /// name nobody.
    fn sender(&self, header: &MavHeader) -> Result<SwarmId, Reject> {
        if header.component_id == COMP_AUTOPILOT {
            let id = u8::try_from(header.system_id)
                .ok()
                .and_then(|s| SwarmId::new(0, s))
                .filter(|_| self.one_bank);
            id.ok_or(Reject::UnknownPeer)
        } else {
            SwarmId::of_companion(header.system_id, header.component_id).ok_or(Reject::UnknownPeer)
        }
    }

    pub(super) fn peer_input(
        &mut self,
        now: f64,
        header: &MavHeader,
        msg: &MavMessage,
    ) -> Result<(), Reject> {
        let id = self.sender(header)?;
        if id == self.cfg.id {
            return Err(Reject::SpoofedOwnId);
        }
        let slot = self.member_slot(id).ok_or(Reject::UnknownPeer)?;
        if header.component_id == COMP_AUTOPILOT {
            // The vehicle's own FC, forwarded to the radio (a router on its companion
            // board): its position only, as evidence of where the vehicle is (`ghosts`),
            // with its own clocks, plausibility gate and bucket. Not news of its companion;
            // everything else from it is ignored.
            let MavMessage::GLOBAL_POSITION_INT(d) = msg else {
                return Ok(());
            };
            let s = self.validate_gpi(d, now).ok_or(Reject::BadValue)?;
            let r = self.check_fc_position(slot, &s, d.time_boot_ms, now);
            let fit = self.watched(slot, r, None, now)?;
            self.take_token(slot, Bucket::FcPosition, now)?;
            let c = self.peer_fc_clocks[slot].commit(fit, d.time_boot_ms, now);
            self.watch_commit(slot, c, now);
            // Vouched for when heard where the companion, heard too, says it is; then for as
            // long as the FC track goes on.
            let goes_on = fit.sender_dt.is_some() && self.peer_fc[slot].is_some();
            let agrees = self.peer_view(slot, now).is_some_and(|k| {
                (k.pos - s.kin.pos).norm() <= super::identity::POS_NOISE_M + FC_AGREE_M
            });
            self.peer_fc_vouched[slot] = agrees || (goes_on && self.peer_fc_vouched[slot]);
            self.peer_fc[slot] = Some(s);
            return Ok(());
        }
        // Per-sender token buckets on the agent's clock, one per kind of frame
        // ([`Bucket`]). Positions and swarm statuses are charged only once they pass every
        // other check, so forged ones, refused, cannot starve the genuine ones; a flood of
        // one kind leaves the others alone.
        match msg {
            MavMessage::GLOBAL_POSITION_INT(_) => {}
            MavMessage::V2_EXTENSION(d) if d.message_type == crate::gossip::MESSAGE_TYPE => {}
            MavMessage::HEARTBEAT(_) => self.take_token(slot, Bucket::Heartbeat, now)?,
            _ => self.take_token(slot, Bucket::Other, now)?,
        }
        match msg {
            MavMessage::GLOBAL_POSITION_INT(d) => {
                let s = self.validate_gpi(d, now).ok_or(Reject::BadValue)?;
                let r = self.check_peer_position(slot, &s, d.time_boot_ms, now);
                let fit = self.watched(slot, r, Some((&s, d.time_boot_ms)), now)?;
                self.take_token(slot, Bucket::Position, now)?;
                let c = self.peer_clocks[slot].commit(fit, d.time_boot_ms, now);
                self.watch_commit(slot, c, now);
                let restart = self.peer_seen[slot].is_none_or(|(_, t)| now - t > SENDER_RESTART_S);
                let a_max = self.cfg.peer_max_accel;
                if restart && self.identity[slot].continues(&s, d.time_boot_ms, now, a_max) {
                    // A fresh start on the stream refused so far: it is the track now.
                    self.identity[slot].restarted();
                }
                self.accel[slot].update(s.kin.vel, d.time_boot_ms, a_max);
                self.peers[slot] = Some(s);
                self.peer_seen[slot] = Some((d.time_boot_ms, now));
                self.peer_heard_from[slot] = self.own.map(|o| o.kin.pos);
                // News for the repair only from a vehicle that flies the formation:
                // not from one whose companion last said STANDBY (its pilot took
                // over, its FC link died, its mission ended), nor, before the start
                // (when news opens the gate of a large formation), from one not heard
                // saying ACTIVE yet.
                let flying = self.peer_flying[slot];
                if flying == Some(true) || (flying.is_none() && self.started) {
                    self.hear(slot, now, now);
                }
            }
            MavMessage::HEARTBEAT(h) if h.mavtype == MavType::MAV_TYPE_ONBOARD_CONTROLLER => {
                let mut mask = h.custom_mode;
                if h.system_status == MavState::MAV_STATE_ACTIVE && slot < 32 {
                    mask |= 1 << slot;
                }
                self.peer_ready[slot] = Some((mask, now));
                let active = h.system_status == MavState::MAV_STATE_ACTIVE;
                self.peer_flying[slot] = Some(active);
                if active {
                    self.hear(slot, now, now);
                }
            }
            MavMessage::V2_EXTENSION(d) if d.message_type == crate::gossip::MESSAGE_TYPE => {
                let st = SwarmStatus::from_extension(d, self.peers.len())
                    .map_err(|_| Reject::BadStatus)?;
                // Finite is not enough: the leader copy must be one the law could hold
                // (progress on the route, a speed below max_speed, a scale in (0, 1]),
                // or one frame could send the virtual leader to the end of the route.
                let len = self.ctx.route.length() as f32;
                if !((0.0..=len * 1.001 + 1.0).contains(&st.sigma)
                    && (0.0..=self.cfg.max_speed as f32).contains(&st.speed)
                    && st.scale > 0.0
                    && st.scale <= 1.0)
                {
                    return Err(Reject::BadStatus);
                }
                // Nor may it put the leader where no formation around its sender could be:
                // a forged status would drag our copy of the leader away.
                if self.leader_implausible(slot, st.sigma, now) {
                    self.watch_refusal(slot, None, now);
                    return Err(Reject::Implausible);
                }
                self.take_token(slot, Bucket::Status, now)?;
                if st.adrift {
                    self.peer_adrift[slot] = now;
                }
                self.handle_status(now, slot, st);
            }
            MavMessage::V2_EXTENSION(d) if d.message_type == crate::gossip::SILENT_MESSAGE_TYPE => {
                // A vehicle the sender keeps clear of as silent in the air (`ghosts`):
                // about another member than the sender and us.
                let r = crate::gossip::SilentReport::from_extension(d)
                    .map_err(|_| Reject::BadStatus)?;
                let v = self.member_slot(r.id).unwrap_or(usize::MAX);
                if v >= self.peers.len() || v == slot || v == self.own_slot {
                    return Err(Reject::BadStatus);
                }
                let from = &mut self.relayed_silent[v];
                match from.iter_mut().find(|(w, ..)| *w == slot) {
                    Some(e) => *e = (slot, r, now),
                    None => {
                        if from.len() >= super::ghosts::RELAYED_REPORTERS {
                            // The one heard longest ago makes room.
                            let old = (0..from.len())
                                .min_by(|&a, &b| from[a].2.total_cmp(&from[b].2))
                                .unwrap_or(0);
                            from.remove(old);
                        }
                        from.push((slot, r, now));
                    }
                }
            }
            MavMessage::V2_EXTENSION(d) if d.message_type == crate::gossip::FLOOR_MESSAGE_TYPE => {
                // Its radio's floor where it measured it (`sensing`).
                let share =
                    crate::gossip::FloorShare::from_extension(d).map_err(|_| Reject::BadStatus)?;
                self.heard_floor(slot, now, share);
            }
            MavMessage::V2_EXTENSION(d) if d.message_type == crate::gossip::PLAN_MESSAGE_TYPE => {
                // What its FC does if its companion dies (`ghosts`).
                let plan =
                    crate::gossip::SilentPlan::from_extension(d).map_err(|_| Reject::BadStatus)?;
                self.peer_plan[slot] = Some(plan);
            }
            MavMessage::POSITION_TARGET_LOCAL_NED(d) => {
                // The velocity its FC was last told to fly: what the FC keeps flying, until
                // its setpoint timeout, if the companion dies (`ghosts`).
                let v = ne(f64::from(d.vx), f64::from(d.vy));
                if !(v.x.is_finite() && v.y.is_finite() && v.norm() <= self.cfg.max_speed) {
                    return Err(Reject::BadValue);
                }
                self.peer_cmd[slot] = Some((v, now));
            }
            _ => {}
        }
        Ok(())
    }
}
