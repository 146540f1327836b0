//! The per-vehicle agent: decoded MAVLink in, a `SET_POSITION_TARGET_LOCAL_NED` velocity
//! setpoint out. Transport-free and clock-free: every entry point takes `now`, the agent's
//! own monotonic time in seconds. The daemon (sockets, FC session) and the lockstep
//! simulator both drive this same type.
//!
//! Boundary rules (STYLE.md, "IO at the edges"):
//! - every value from a link is validated here, into domain types, and rejects are counted;
//! - peer states are used only while fresh; short gaps are bridged by extrapolation with a
//!   bound (`extrapolate_max_s`), after which the peer's links are not used;
//! - no setpoint is ever computed from a stale own state.

use crate::geo::{GeoOrigin, Ne, ne};
use crate::gossip::{MAX_VEHICLES, NO_NEWS, SwarmStatus, VACANT};
use crate::law::{Kin, LawContext, LawState, StepInput, StepOutput};
use crate::proto::{COMP_AUTOPILOT, MavHeader, MavMessage};
use crate::repair::{Assignment, Reach, assign};
use mavlink::dialects::ardupilotmega::{
    GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, MavAutopilot, MavFrame, MavModeFlag, MavState,
    MavType, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use std::sync::Arc;

/// A sender whose `time_boot_ms` went backwards is believed (it restarted) once nothing
/// from it was accepted for this long, s. Before that, older and repeated times are
/// refused as out of order and duplicates.
pub const SENDER_RESTART_S: f64 = 1.0;
/// Largest believable distance below or above the mission origin, metres.
pub const MAX_ALTITUDE_M: f64 = 20_000.0;

/// `SET_POSITION_TARGET_LOCAL_NED.type_mask` for velocity only (0x0DC7: ignore position,
/// acceleration, yaw and yaw rate).
pub const VELOCITY_ONLY_MASK: u16 = 0x0DC7;

/// Default [`AgentConfig::lost_timeout_s`], s: fifteen peer periods at 10 Hz, three
/// times the extrapolation bound, so a few lost frames never start a repair.
pub const LOST_TIMEOUT_S: f64 = 1.5;
/// News of a vehicle that usually arrives up to this old (a direct link, or a hop or two
/// of relays: five peer periods) gets the plain lost timeout, s. A vehicle whose news
/// usually arrives older, many radio hops away in a large formation, has the excess added.
pub const RELAY_ALLOWANCE_S: f64 = 0.5;
/// A vehicle taken for lost is back when its news is this much younger than the age at
/// which it was lost, s: the relays' 0.1 s rounding lets stale news of a silent vehicle
/// creep fresher by a tenth of a second per hop now and then.
const BACK_MARGIN_S: f64 = 0.5;
/// Weight of one arrival in a vehicle's usual news age.
const USUAL_AGE_GAIN: f64 = 0.05;
/// Gain with which a copy of the virtual leader follows the one nearer the root, per status
/// received (10 Hz: a time constant of about 1 s).
const FOLLOW_GAIN: f64 = 0.1;
/// A peer's status counts for joining a started formation while younger than this, s.
const STATUS_FRESH_S: f64 = 1.0;

/// Timing and identity of one agent.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentConfig {
    /// This vehicle's MAVLink system id (shared by its FC and its companion).
    pub sysid: u8,
    /// System id of the vehicle in each formation slot, in slot order.
    pub slots: Vec<u8>,
    /// A peer state older than this is extrapolated no more and its links are unused, s.
    pub extrapolate_max_s: f64,
    /// Own position older than this is stale: no setpoint is computed from it, s.
    pub own_timeout_s: f64,
    /// Largest believable distance from the mission origin, metres.
    pub max_range_m: f64,
    /// Largest believable horizontal speed, m/s.
    pub max_speed: f64,
    /// The virtual leader starts once this vehicle and every peer report ready (HEARTBEAT
    /// `system_status` ACTIVE); if a peer never does, it starts this long after we are
    /// ready, without it, s.
    pub start_gate_timeout_s: f64,
    /// A vehicle whose news (direct or relayed) has not advanced for longer than this is a
    /// problem vehicle, and the formation repairs around it (Sec. 3.3), s.
    pub lost_timeout_s: f64,
    /// For this long after its last news, the repair UAV and its child reach toward a
    /// problem vehicle as a relay, s.
    pub relay_window_s: f64,
    /// Frames per second accepted from one peer, on the agent's clock (a daemon sends
    /// about 40: position, heartbeat, swarm status and slot at 10 Hz, plus status texts);
    /// more is a flood and is dropped. The margin covers a SITL at 5x speed during the
    /// first second, before the daemon's clock has measured the FC's rate.
    pub peer_rate_hz: f64,
    /// Frames a peer may send at once above `peer_rate_hz` (the token bucket's depth).
    pub peer_burst: f64,
}

impl AgentConfig {
    /// Defaults for vehicle `sysid` in a formation whose slots hold `slots`.
    pub fn new(sysid: u8, slots: Vec<u8>) -> Self {
        Self {
            sysid,
            slots,
            extrapolate_max_s: 0.5,
            own_timeout_s: 0.3,
            max_range_m: 50_000.0,
            max_speed: 100.0,
            start_gate_timeout_s: 120.0,
            lost_timeout_s: LOST_TIMEOUT_S,
            relay_window_s: 20.0,
            peer_rate_hz: 250.0,
            peer_burst: 100.0,
        }
    }
}

/// A validated state with its time of arrival (agent clock, s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamped {
    /// Position and velocity, shared local NED.
    pub kin: Kin,
    /// Down coordinate, metres (negative above the origin).
    pub down: f64,
    /// Arrival time, seconds (agent clock).
    pub t: f64,
}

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
}

impl Rejects {
    fn count(&mut self, r: Reject) {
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
    }
}

/// The ordering check of one sender's `time_boot_ms`: `prev` is the (time_boot_ms, agent
/// time) of its latest accepted position.
fn check_order(prev: Option<(u32, f64)>, time_boot_ms: u32, now: f64) -> Result<(), Reject> {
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
    // Its clock may run at most twice as fast as ours, plus 10 s of slack.
    if f64::from(time_boot_ms - last) > 1000.0 * (2.0 * quiet.max(0.0) + 10.0) {
        return Err(Reject::BadTime);
    }
    Ok(())
}

/// One vehicle's picture of the network (see [`Agent::network_view`]).
#[derive(Debug, Clone, PartialEq)]
pub struct NetworkView {
    /// R_c of each slot it knows, metres.
    pub rc: Vec<Option<f64>>,
    /// Usable links among the known slots.
    pub usable_links: usize,
    /// Slots known (own included).
    pub known: usize,
    /// lambda_2 of the usable-link graph of the known slots.
    pub lambda2: f64,
}

/// A self-repair decision or a disagreement, for the logs (see [`Agent::take_events`]).
#[derive(Debug, Clone, PartialEq)]
pub enum RepairEvent {
    /// The set of problem vehicles changed and the assignment was recomputed.
    Reassigned {
        /// New epoch.
        epoch: u16,
        /// System ids of the problem vehicles.
        problems: Vec<u8>,
        /// Refills: (system id, from slot, to slot).
        moves: Vec<(u8, usize, usize)>,
        /// Our slot now.
        own_slot: usize,
        /// Digest of the assignment.
        digest: u16,
    },
    /// A peer with the same problem vehicles published a different assignment.
    Disagreement {
        /// The peer's system id.
        peer: u8,
        /// Our epoch and digest.
        epoch: u16,
        /// Our digest.
        digest: u16,
        /// The peer's epoch.
        peer_epoch: u16,
    },
}

impl std::fmt::Display for RepairEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Reassigned {
                epoch,
                problems,
                moves,
                own_slot,
                digest,
            } => {
                write!(f, "repair epoch {epoch}: lost {problems:?}")?;
                for (v, from, to) in moves {
                    write!(f, ", {v} slot {from}->{to}")?;
                }
                write!(f, "; own slot {own_slot}, digest {digest:04x}")
            }
            Self::Disagreement {
                peer,
                epoch,
                digest,
                peer_epoch,
            } => write!(
                f,
                "repair disagreement with {peer}: ours epoch {epoch} digest {digest:04x}, theirs epoch {peer_epoch}"
            ),
        }
    }
}

/// The self-repair's memory (Sec. 3.3).
#[derive(Debug, Clone)]
struct RepairState {
    /// Alive set the assignment was computed from.
    alive: Vec<bool>,
    assignment: Assignment,
    /// `assignment` as the swarm status's occupant list, and the vehicles it places: kept
    /// with the assignment, so a received status is compared without rebuilding them.
    occupant: Vec<u8>,
    placed: [bool; MAX_VEHICLES],
    epoch: u16,
    repairs: u64,
    disagreements: u64,
    events: Vec<RepairEvent>,
}

/// What a control tick produced.
#[derive(Debug, Clone, PartialEq)]
pub enum TickResult {
    /// A velocity setpoint for the FC, and the law's decisions behind it.
    Setpoint(SET_POSITION_TARGET_LOCAL_NED_DATA, StepOutput),
    /// No fresh own state: nothing is sent (the FC's own setpoint timeout takes over).
    NoOwnState,
}

/// One vehicle's agent.
#[derive(Debug, Clone)]
pub struct Agent {
    cfg: AgentConfig,
    ctx: Arc<LawContext>,
    law: LawState,
    own_slot: usize,
    own: Option<Stamped>,
    peers: Vec<Option<Stamped>>,
    last_tick: Option<f64>,
    /// Counters of rejected inputs.
    pub rejects: Rejects,
    /// The most recent own GLOBAL_POSITION_INT as received (for re-publishing to peers).
    last_gpi: Option<GLOBAL_POSITION_INT_DATA>,
    swarm_buf: Vec<Option<Kin>>,
    /// Fresh states of the vehicles heard that hold no slot, for the safety layer.
    bystander_buf: Vec<Kin>,
    /// This vehicle is ready to fly the formation (in the air at H, commanding).
    ready_since: Option<f64>,
    /// Slots known ready, as a bitmask relayed in our HEARTBEAT's `custom_mode` (slots
    /// 0-31), with the time each peer's mask was last heard (agent clock, s), by slot.
    peer_ready: Vec<Option<(u32, f64)>>,
    /// The start gate has opened: the leader moves.
    started: bool,
    /// Whether each peer's own latest companion HEARTBEAT said ACTIVE (it flies the
    /// formation), by slot; None before its first.
    peer_flying: Vec<Option<bool>>,
    /// News of each vehicle: direct frames, or the ages relayed in the peers' swarm
    /// status. Indexed by vehicle (its designed slot).
    news: Vec<News>,
    /// Latest swarm status of each peer, with its arrival time.
    peer_status: Vec<Option<(SwarmStatus, f64)>>,
    /// The two heaviest peers with a fresh started status at one agent time, for the
    /// leader follow (see [`Agent::heaviest_fresh`]).
    follow_cache: Option<(f64, [(f64, usize); 2])>,
    /// Slot of each system id (`u8::MAX`: not in the formation).
    slot_of_sysid: [u8; 256],
    repair: RepairState,
    /// (time_boot_ms, agent time) of the latest accepted own position.
    own_seen: Option<(u32, f64)>,
    /// (time_boot_ms, agent time) of each peer's latest accepted position, by slot.
    peer_seen: Vec<Option<(u32, f64)>>,
    /// Each peer's rate-limit bucket (tokens, agent time of the last refill), by slot.
    peer_tokens: Vec<(f64, f64)>,
}

/// Errors constructing an agent.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// Our system id is not in the slot list.
    #[error("system id {0} is not one of the formation's vehicles")]
    NotInFormation(u8),
    /// The slot list does not match the mission's UAV count.
    #[error("formation has {slots} vehicles but the mission has {uavs} UAVs")]
    SlotCount {
        /// Slots listed.
        slots: usize,
        /// UAVs in the mission.
        uavs: usize,
    },
}

impl Agent {
    /// Builds the agent for `cfg.sysid` over a shared law context.
    pub fn new(ctx: Arc<LawContext>, cfg: AgentConfig) -> Result<Self, AgentError> {
        if cfg.slots.len() != ctx.formation.len() {
            return Err(AgentError::SlotCount {
                slots: cfg.slots.len(),
                uavs: ctx.formation.len(),
            });
        }
        let own_slot = cfg
            .slots
            .iter()
            .position(|&s| s == cfg.sysid)
            .ok_or(AgentError::NotInFormation(cfg.sysid))?;
        let n = cfg.slots.len();
        let mut slot_of_sysid = [u8::MAX; 256];
        for (slot, &id) in cfg.slots.iter().enumerate() {
            // At most 255 vehicles (one per system id), so a slot fits below u8::MAX.
            slot_of_sysid[usize::from(id)] = slot as u8;
        }
        let identity = Assignment::identity(n);
        Ok(Self {
            law: LawState::new(&ctx),
            ctx,
            own_slot,
            own: None,
            peers: vec![None; n],
            last_tick: None,
            rejects: Rejects::default(),
            last_gpi: None,
            swarm_buf: vec![None; n],
            bystander_buf: Vec::new(),
            ready_since: None,
            peer_ready: vec![None; n],
            started: false,
            peer_flying: vec![None; n],
            news: vec![News::NONE; n],
            peer_status: vec![None; n],
            follow_cache: None,
            slot_of_sysid,
            repair: RepairState {
                alive: vec![true; n],
                occupant: occupant_bytes(&identity),
                placed: present(&occupant_bytes(&identity)),
                assignment: identity,
                epoch: 0,
                repairs: 0,
                disagreements: 0,
                events: Vec::new(),
            },
            own_seen: None,
            peer_seen: vec![None; n],
            peer_tokens: vec![(cfg.peer_burst, f64::NEG_INFINITY); n],
            cfg,
        })
    }

    /// This agent's slot.
    pub fn own_slot(&self) -> usize {
        self.own_slot
    }

    /// The shared law context.
    pub fn context(&self) -> &Arc<LawContext> {
        &self.ctx
    }

    /// The law's state (leader progress, scale, ...).
    pub fn law_state(&self) -> &LawState {
        &self.law
    }

    /// Latest validated own state.
    pub fn own_state(&self) -> Option<Stamped> {
        self.own
    }

    fn origin(&self) -> &GeoOrigin {
        &self.ctx.mission.origin
    }

    /// Validates a `GLOBAL_POSITION_INT` into the shared local frame.
    fn validate_gpi(&self, d: &GLOBAL_POSITION_INT_DATA, now: f64) -> Option<Stamped> {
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
    fn counted(&mut self, r: Result<(), Reject>) -> Result<(), Reject> {
        if let Err(e) = r {
            self.rejects.count(e);
        }
        r
    }

    fn fc_input(&mut self, now: f64, header: &MavHeader, msg: &MavMessage) -> Result<(), Reject> {
        if header.system_id != u32::from(self.cfg.sysid) || header.component_id != COMP_AUTOPILOT {
            return Err(Reject::ForeignFc);
        }
        if let MavMessage::GLOBAL_POSITION_INT(d) = msg {
            let s = self.validate_gpi(d, now).ok_or(Reject::BadValue)?;
            check_order(self.own_seen, d.time_boot_ms, now)?;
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
        self.counted(r)
    }

    fn peer_input(&mut self, now: f64, header: &MavHeader, msg: &MavMessage) -> Result<(), Reject> {
        let sys = header.system_id;
        if sys == u32::from(self.cfg.sysid) {
            return Err(Reject::SpoofedOwnId);
        }
        let slot = u8::try_from(sys)
            .ok()
            .map(|id| self.slot_of_sysid[usize::from(id)])
            .filter(|&s| s != u8::MAX)
            .map(usize::from)
            .ok_or(Reject::UnknownPeer)?;
        // Per-sender token bucket on the agent's clock.
        let (tokens, t) = self.peer_tokens[slot];
        let refill = if now > t {
            (now - t) * self.cfg.peer_rate_hz
        } else {
            0.0
        };
        let tokens = (tokens + refill).min(self.cfg.peer_burst);
        let t = if now > t { now } else { t };
        if tokens.is_nan() || tokens < 1.0 {
            self.peer_tokens[slot] = (tokens, t);
            return Err(Reject::Flood);
        }
        self.peer_tokens[slot] = (tokens - 1.0, t);
        match msg {
            MavMessage::GLOBAL_POSITION_INT(d) => {
                let s = self.validate_gpi(d, now).ok_or(Reject::BadValue)?;
                check_order(self.peer_seen[slot], d.time_boot_ms, now)?;
                self.peers[slot] = Some(s);
                self.peer_seen[slot] = Some((d.time_boot_ms, now));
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
                self.handle_status(now, slot, st);
            }
            _ => {}
        }
        Ok(())
    }

    /// News of `vehicle` as of `t` (agent clock), heard at `now`.
    fn hear(&mut self, vehicle: usize, t: f64, now: f64) {
        if let Some(n) = self.news.get_mut(vehicle) {
            n.hear(t, now, self.cfg.lost_timeout_s);
        }
    }

    /// Whether `vehicle` counts as alive at `now`, given whether it did (`was`): its news
    /// is younger than the lost timeout plus however much its news usually arrives older
    /// than [`RELAY_ALLOWANCE_S`]; once lost, [`BACK_MARGIN_S`] younger than that.
    fn news_fresh(&self, vehicle: usize, now: f64, was: bool) -> bool {
        let n = &self.news[vehicle];
        let usual = if n.usual.is_nan() { 0.0 } else { n.usual };
        let limit = self.cfg.lost_timeout_s + (usual - RELAY_ALLOWANCE_S).max(0.0)
            - if was { 0.0 } else { BACK_MARGIN_S };
        now - n.t <= limit
    }

    /// A peer's swarm status: relayed news, the root's leader copy, and a check that the
    /// peer's assignment agrees with ours.
    fn handle_status(&mut self, now: f64, from: usize, st: SwarmStatus) {
        if st.flying {
            self.hear(from, now, now);
        }
        // The sender's own entry is not news: its `flying` flag decides (above); nor is
        // ours. Both are put back after a branch-free merge over all vehicles (this loop
        // runs once per status received, over every vehicle: the gossip's O(N)).
        let keep = [self.own_slot, from].map(|v| (v, self.news.get(v).copied()));
        let timeout = self.cfg.lost_timeout_s;
        for (n, &age) in self.news.iter_mut().zip(&st.ages_ds) {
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
            // Follow the copy of the virtual leader of the vehicle nearest the root that we
            // hear: each follows one closer to the root, so every copy converges on the
            // root's, hop by hop, also where the root is out of direct range.
            let [first, second] = self.heaviest_fresh(now);
            let weight = |v: usize| {
                self.repair.assignment.slot_of[v]
                    .map_or(f64::NEG_INFINITY, |s| self.ctx.layering.weight[s])
            };
            let ours = weight(self.own_slot);
            let best_other = if first.1 == from { second.0 } else { first.0 };
            let w = weight(from);
            if w > ours && w >= best_other {
                self.law.follow(
                    f64::from(st.sigma),
                    f64::from(st.speed),
                    f64::from(st.scale),
                    FOLLOW_GAIN,
                    &self.ctx,
                );
            }
            // Same problem vehicles, different assignment: a disagreement.
            if self.repair.occupant != st.occupant && self.repair.placed == present(&st.occupant) {
                // Views raced (two repair candidates within a hair of each other): the
                // lexicographically smallest occupant list wins. Min is order-independent
                // and every vehicle republishes what it holds, so the group converges on
                // one list within a few peer periods, with no negotiation round.
                self.repair.disagreements += 1;
                self.repair.events.push(RepairEvent::Disagreement {
                    peer: self.cfg.slots[from],
                    epoch: self.repair.epoch,
                    digest: self.repair.assignment.digest(),
                    peer_epoch: st.epoch,
                });
                if st.occupant < self.repair.occupant {
                    self.adopt(&st.occupant, st.epoch);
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

    /// The two heaviest peers (weight of the slot each holds, vehicle) whose latest status
    /// says started and is at most [`STATUS_FRESH_S`] old at `now`; `(-inf, usize::MAX)`
    /// fills the missing. One pass per agent time and assignment instead of one per status
    /// received: with N peers that is O(N) per tick, not O(N^2).
    fn heaviest_fresh(&mut self, now: f64) -> [(f64, usize); 2] {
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

    /// Replaces the assignment, keeping what is derived from it in step.
    fn set_assignment(&mut self, a: Assignment) {
        self.repair.occupant = occupant_bytes(&a);
        self.repair.placed = present(&self.repair.occupant);
        self.repair.assignment = a;
        self.follow_cache = None;
    }

    /// Takes `occupant` (a peer's list, validated: same vehicles as ours) as our assignment.
    fn adopt(&mut self, occupant: &[u8], peer_epoch: u16) {
        let n = occupant.len();
        let mut a = Assignment {
            occupant: occupant
                .iter()
                .map(|&v| (v != VACANT).then_some(usize::from(v)))
                .collect(),
            slot_of: vec![None; n],
            moves: Vec::new(),
        };
        for (s, o) in a.occupant.iter().enumerate() {
            if let Some(v) = *o {
                a.slot_of[v] = Some(s);
                if v != s {
                    // Every vehicle moves at most once, from its designed slot.
                    a.moves.push(crate::repair::Move {
                        vehicle: v,
                        from: v,
                        to: s,
                    });
                }
            }
        }
        self.repair.epoch = self.repair.epoch.max(peer_epoch);
        self.set_assignment(a);
    }

    /// This vehicle's swarm status for its peers (None for formations larger than
    /// [`MAX_VEHICLES`], which fly without the self-repair).
    pub fn swarm_status(&self, now: f64) -> Option<MavMessage> {
        let n = self.peers.len();
        if n > MAX_VEHICLES {
            return None;
        }
        let ages_ds = (0..n)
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
        let occupant = self.repair.occupant.clone();
        Some(
            SwarmStatus {
                started: self.started,
                flying: self.ready_since.is_some(),
                epoch: self.repair.epoch,
                sigma: self.law.sigma as f32,
                speed: self.law.leader_speed as f32,
                scale: self.law.scale as f32,
                ages_ds,
                occupant,
            }
            .to_message(),
        )
    }

    /// Recomputes the assignment when the set of problem vehicles changed (after the
    /// start only: before it, a vehicle not heard yet is still booting).
    fn update_assignment(&mut self, now: f64) {
        let n = self.peers.len();
        // The baseline (ALGORITHM.md item 12) does not repair.
        let baseline = self.ctx.mission.controller != crate::mission::Controller::Cmufc;
        // At the target the assignment is frozen: vehicles that end their mission one by
        // one (and so stop flying the formation) are not repaired around.
        let arrived = self.law.escape.is_none() && self.law.sigma >= self.law.route.length() - 0.5;
        if !self.started || n > MAX_VEHICLES || baseline || arrived {
            return;
        }
        let is_alive =
            |v: usize| v == self.own_slot || self.news_fresh(v, now, self.repair.alive[v]);
        if (0..n).all(|v| is_alive(v) == self.repair.alive[v]) {
            return;
        }
        let alive: Vec<bool> = (0..n).map(is_alive).collect();
        let own = self.own.map(|o| o.kin);
        let states: Vec<Option<Kin>> = (0..n)
            .map(|v| {
                if v == self.own_slot {
                    own
                } else {
                    self.peer_view(v, now).or(self.peers[v].map(|s| s.kin))
                }
            })
            .collect();
        let law = &self.ctx.mission.law;
        let reach = Reach {
            v_max: law.v_max,
            a_max: law.a_formation.min(law.a_max),
        };
        let a = assign(
            &self.ctx.layering,
            &alive,
            &states,
            |s| self.ctx.desired_slot(&self.law, s),
            reach,
        );
        self.repair.alive = alive;
        if a == self.repair.assignment {
            return;
        }
        self.repair.epoch = self.repair.epoch.wrapping_add(1);
        if !a.moves.is_empty() {
            self.repair.repairs += 1;
        }
        let problems = (0..n)
            .filter(|&v| !self.repair.alive[v])
            .map(|v| self.cfg.slots[v])
            .collect();
        let moves = a
            .moves
            .iter()
            .map(|m| (self.cfg.slots[m.vehicle], m.from, m.to))
            .collect();
        self.repair.events.push(RepairEvent::Reassigned {
            epoch: self.repair.epoch,
            problems,
            moves,
            own_slot: a.slot_of[self.own_slot].unwrap_or(self.own_slot),
            digest: a.digest(),
        });
        self.set_assignment(a);
    }

    /// Relay (Sec. 3.3): the repair UAV that took a problem vehicle's slot, and the one
    /// that took its slot in turn, reach toward where the problem vehicle was last heard
    /// going, within `relay_window_s` of its last news, by at most one designed link and
    /// no further than their own R_c leaves spare over their longest link.
    fn relay_bias(&self, now: f64, slot: usize) -> Ne {
        let moves = &self.repair.assignment.moves;
        let Some(mut i) = moves.iter().position(|m| m.vehicle == self.own_slot) else {
            return Ne::zeros();
        };
        let mut depth = 0;
        while let Some(j) = moves.iter().position(|m| m.from == moves[i].to) {
            i = j;
            depth += 1;
            if depth > 1 {
                return Ne::zeros();
            }
        }
        // The head of the chain filled the designed slot of problem vehicle p.
        let p = moves[i].to;
        let heard = self.news[p].t;
        let Some(last) = self.peers[p].filter(|_| heard.is_finite()) else {
            return Ne::zeros();
        };
        let age = now - heard;
        if self.repair.alive[p] || !(0.0..=self.cfg.relay_window_s).contains(&age) {
            return Ne::zeros();
        }
        let toward = last.kin.pos + last.kin.vel * (now - last.t).clamp(0.0, 3.0);
        let here = self.ctx.desired_slot(&self.law, slot);
        let d = toward - here;
        let dist = d.norm();
        if dist < 1e-6 {
            return Ne::zeros();
        }
        let scale = self.law.scale;
        let f = &self.ctx.formation;
        let longest = f
            .links()
            .iter()
            .zip(f.link_lengths())
            .filter(|((a, b), _)| *a == slot || *b == slot)
            .map(|(_, &l)| l * scale)
            .fold(0.0, f64::max);
        let spare = self.ctx.mission.law.scale_margin * self.ctx.comm_range(here) - longest;
        let reach = dist.min(f.longest_link() * scale).min(spare.max(0.0));
        d * (reach / dist)
    }

    /// True when this vehicle's group (itself and the vehicles it has news of) is no
    /// majority of the formation: it is the one cut off.
    fn is_straggler(&self) -> bool {
        let n = self.repair.alive.len();
        n > 1 && 2 * self.repair.alive.iter().filter(|&&a| a).count() <= n
    }

    /// Repair decisions and disagreements since the last call, oldest first.
    pub fn take_events(&mut self) -> Vec<RepairEvent> {
        std::mem::take(&mut self.repair.events)
    }

    /// The slot this vehicle flies now (its designed slot unless a repair moved it).
    pub fn assigned_slot(&self) -> usize {
        self.repair.assignment.slot_of[self.own_slot].unwrap_or(self.own_slot)
    }

    /// The current assignment.
    pub fn assignment(&self) -> &Assignment {
        &self.repair.assignment
    }

    /// Assignment epoch.
    pub fn epoch(&self) -> u16 {
        self.repair.epoch
    }

    /// Reassignments that moved at least one vehicle.
    pub fn repairs(&self) -> u64 {
        self.repair.repairs
    }

    /// Peer assignments seen that disagreed with ours.
    pub fn disagreements(&self) -> u64 {
        self.repair.disagreements
    }

    /// This vehicle's picture of the network at `now`, from its own state and the fresh
    /// peer states: R_c (Eq. 10) of every slot it knows (None = unknown), the usable links
    /// (d <= min(R_c,i, R_c,j)), and lambda_2 of that graph over the known slots.
    pub fn network_view(&self, now: f64) -> NetworkView {
        let n = self.peers.len();
        let states: Vec<Option<Kin>> = (0..n)
            .map(|k| {
                if k == self.own_slot {
                    self.own.map(|o| o.kin)
                } else {
                    self.peer_view(k, now)
                }
            })
            .collect();
        let rc: Vec<Option<f64>> = states
            .iter()
            .map(|s| s.map(|s| self.ctx.comm_range(s.pos)))
            .collect();
        let known: Vec<usize> = (0..n).filter(|&k| states[k].is_some()).collect();
        let mut links = Vec::new();
        for (ai, &a) in known.iter().enumerate() {
            for (bi, &b) in known.iter().enumerate().skip(ai + 1) {
                let (Some(sa), Some(sb), Some(ra), Some(rb)) = (states[a], states[b], rc[a], rc[b])
                else {
                    continue;
                };
                if (sa.pos - sb.pos).norm() <= ra.min(rb) {
                    links.push((ai, bi));
                }
            }
        }
        let lambda2 = crate::graph::algebraic_connectivity(known.len(), links.iter().copied());
        NetworkView {
            rc,
            usable_links: links.len(),
            known: known.len(),
            lambda2,
        }
    }

    /// The peer state of `slot` as the law will see it at `now`: extrapolated over gaps of
    /// at most `extrapolate_max_s`, otherwise None.
    pub fn peer_view(&self, slot: usize, now: f64) -> Option<Kin> {
        let s = self.peers.get(slot).copied().flatten()?;
        let age = now - s.t;
        if !(0.0..=self.cfg.extrapolate_max_s).contains(&age) {
            return None;
        }
        Some(Kin {
            pos: s.kin.pos + s.kin.vel * age,
            vel: s.kin.vel,
        })
    }

    /// One control tick at `now`.
    pub fn tick(&mut self, now: f64) -> TickResult {
        let own = match self.own {
            Some(o) if now - o.t <= self.cfg.own_timeout_s && now >= o.t => o,
            _ => {
                self.last_tick = Some(now);
                return TickResult::NoOwnState;
            }
        };
        let dt = self.last_tick.map_or(0.05, |t| now - t).clamp(1e-3, 0.5);
        self.last_tick = Some(now);
        let hold_leader = !self.update_start_gate(now);
        self.update_assignment(now);
        for s in 0..self.swarm_buf.len() {
            self.swarm_buf[s] = match self.repair.assignment.occupant[s] {
                Some(v) if v == self.own_slot => Some(own.kin),
                Some(v) => self.peer_view(v, now),
                None => None,
            };
        }
        // A vehicle repaired around (lost to us, or no longer flying the formation) may
        // still be in the air, held by its FC or flown by its pilot: while we hear it, the
        // safety layer keeps clear of it.
        self.bystander_buf.clear();
        for v in 0..self.peers.len() {
            if v != self.own_slot
                && self.repair.assignment.slot_of[v].is_none()
                && let Some(k) = self.peer_view(v, now)
            {
                self.bystander_buf.push(k);
            }
        }
        let slot = self.assigned_slot();
        let slot_bias = self.relay_bias(now, slot);
        let straggler = self.started && self.is_straggler();
        let out = self.ctx.step(
            &mut self.law,
            &StepInput {
                dt,
                own_slot: slot,
                swarm: &self.swarm_buf,
                hold_leader,
                slot_bias,
                straggler,
                bystanders: &self.bystander_buf,
            },
        );
        // Altitude hold at H: NED down target = -H (origin altitude is the ground datum).
        let down_target = -self.ctx.mission.altitude_m;
        let vz = (0.8 * (down_target - own.down)).clamp(-3.0, 3.0);
        let sp = SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: (now * 1000.0) as u32,
            x: 0.0,
            y: 0.0,
            z: 0.0,
            vx: out.vel_cmd.x as f32,
            vy: out.vel_cmd.y as f32,
            vz: vz as f32,
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw: 0.0,
            yaw_rate: 0.0,
            type_mask: PositionTargetTypemask::from_bits_truncate(VELOCITY_ONLY_MASK),
            target_system: self.cfg.sysid,
            target_component: COMP_AUTOPILOT,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        };
        TickResult::Setpoint(sp, out)
    }

    /// What the agent publishes to its peers: its own position, as `GLOBAL_POSITION_INT`
    /// (component 191), while its own state is fresh. `time_boot_ms` is the agent's clock.
    pub fn peer_position(&self, now: f64) -> Option<MavMessage> {
        let own = self.own?;
        if now - own.t > self.cfg.own_timeout_s {
            return None;
        }
        let mut d = self.last_gpi.clone()?;
        d.time_boot_ms = (now * 1000.0) as u32;
        Some(MavMessage::GLOBAL_POSITION_INT(d))
    }

    /// Marks this vehicle ready (or not) to fly the formation at `now`.
    pub fn set_ready(&mut self, now: f64, ready: bool) {
        match (ready, self.ready_since) {
            (true, None) => self.ready_since = Some(now),
            (false, _) => self.ready_since = None,
            _ => {}
        }
    }

    /// True once the virtual leader has started.
    pub fn started(&self) -> bool {
        self.started
    }

    /// Slots known ready: ours, and what every peer heard in the last 3 s relayed (so
    /// readiness crosses the formation hop by hop, also to peers out of direct range).
    pub fn ready_mask(&self, now: f64) -> u32 {
        let mut mask = 0u32;
        if self.ready_since.is_some() && self.own_slot < 32 {
            mask |= 1 << self.own_slot;
        }
        for (m, t) in self.peer_ready.iter().flatten() {
            if now - t <= 3.0 {
                mask |= m;
            }
        }
        mask
    }

    /// Opens the start gate when every slot is known ready, or when we have waited
    /// `start_gate_timeout_s` since we became ready. Latched. Up to 32 vehicles, "known
    /// ready" is the relayed ready mask; beyond, it is fresh news of every vehicle (before
    /// the start, news comes only from vehicles that say they are ready: see
    /// [`Agent::accept_peer`]), so a large formation does not sit out the timeout.
    fn update_start_gate(&mut self, now: f64) -> bool {
        if self.started {
            return true;
        }
        let Some(since) = self.ready_since else {
            return false;
        };
        // Joining a formation that has already started (a restarted daemon): take the
        // freshest started peer's leader copy as ours, then open the gate.
        let joined = self
            .peer_status
            .iter()
            .flatten()
            .filter(|(st, t)| st.started && now - t <= STATUS_FRESH_S)
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(st, _)| st.clone());
        if let Some(st) = joined {
            self.law.follow(
                f64::from(st.sigma),
                f64::from(st.speed),
                f64::from(st.scale),
                1.0,
                &self.ctx,
            );
            self.started = true;
            return true;
        }
        let n = self.peer_ready.len();
        let full = if n >= 32 { u32::MAX } else { (1u32 << n) - 1 };
        let all = if n <= 32 {
            self.ready_mask(now) & full == full
        } else {
            (0..n).all(|v| v == self.own_slot || self.news_fresh(v, now, true))
        };
        if all || now - since >= self.cfg.start_gate_timeout_s {
            self.started = true;
        }
        self.started
    }

    /// The companion's `HEARTBEAT`: an onboard controller, no autopilot; `system_status`
    /// ACTIVE once ready to fly the formation, STANDBY before.
    /// `custom_mode` carries the slots known ready (see [`Agent::ready_mask`]).
    pub fn heartbeat(&self, now: f64) -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self.ready_mask(now),
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: if self.ready_since.is_some() {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        })
    }

    /// Our own system id.
    pub fn sysid(&self) -> u8 {
        self.cfg.sysid
    }

    /// Direct access to the velocity reference, for tests.
    pub fn velocity_reference(&self) -> Option<Ne> {
        self.law.v_ref
    }
}

/// The swarm status's occupant list of `a`: the vehicle in each slot, [`VACANT`] if none.
fn occupant_bytes(a: &Assignment) -> Vec<u8> {
    a.occupant
        .iter()
        .map(|o| o.map_or(VACANT, |v| v as u8))
        .collect()
}

/// What an agent knows of one vehicle being alive (agent clock, s).
///
/// In a formation many radio hops across, gossip takes a peer period or two per hop, so
/// news of the far end is seconds old on arrival although it is renewed every period.
/// Judged by a fixed age, a 100-vehicle line took its far half for lost on nearly every
/// status. So each vehicle's usual arrival age is learnt, and its timeout allows for it
/// (see [`Agent::news_fresh`]).
#[derive(Debug, Clone, Copy, PartialEq)]
struct News {
    /// As of when the latest news is; `-inf`: never heard of.
    t: f64,
    /// How old its news usually is when it arrives fresher than what we had (0 for
    /// direct frames), s; NaN before the first. A moving average over arrivals, fed only
    /// with arrivals within half a lost timeout of it: the last, stale news of a vehicle
    /// that fell silent does not teach it.
    usual: f64,
}

impl News {
    const NONE: Self = Self {
        t: f64::NEG_INFINITY,
        usual: f64::NAN,
    };

    /// News as of `t`, heard at `now`, under lost timeout `timeout` (s); only fresher
    /// news counts.
    fn hear(&mut self, t: f64, now: f64, timeout: f64) {
        if t > self.t {
            self.t = t;
            let age = (now - t).max(0.0);
            if self.usual.is_nan() {
                self.usual = age;
            } else if age <= self.usual + 0.5 * timeout {
                self.usual += USUAL_AGE_GAIN * (age - self.usual);
            }
        }
    }
}

/// Inserts `(weight, vehicle)` into `top`, the two heaviest distinct vehicles, heaviest
/// first (a vehicle already in it is not added again: its weight is its slot's).
fn insert_top2(top: &mut [(f64, usize); 2], e: (f64, usize)) {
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

/// Which vehicles an occupant list places (one pass; lists are at most
/// [`MAX_VEHICLES`] long).
fn present(occupant: &[u8]) -> [bool; MAX_VEHICLES] {
    let mut p = [false; MAX_VEHICLES];
    for &v in occupant {
        if let Some(x) = p.get_mut(usize::from(v)) {
            *x = true;
        }
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formation::{Shape, Topology};
    use crate::mission::{Controller, Mission};
    use crate::params::{ChannelParams, LawParams};
    use crate::proto::COMP_ONBOARD;

    /// A V of `uavs` at `spacing_m`, flying `target_m` east over open ground.
    fn open_v(uavs: usize, spacing_m: f64, target_m: f64) -> Arc<LawContext> {
        let m = Mission {
            origin: GeoOrigin::default(),
            altitude_m: 100.0,
            start: ne(0.0, 0.0),
            target: ne(0.0, target_m),
            uavs,
            shape: Shape::V,
            topology: Topology::Tree,
            spacing_m,
            min_spacing_m: 20.0,
            obstacles: vec![],
            interferers: vec![],
            arrival_radius_m: 10.0,
            controller: Controller::Cmufc,
            law: LawParams::default(),
            channel: ChannelParams::default(),
        };
        Arc::new(LawContext::new(&m).unwrap())
    }

    fn agent() -> Agent {
        Agent::new(open_v(3, 40.0, 500.0), AgentConfig::new(2, vec![1, 2, 3])).unwrap()
    }

    fn gpi(a: &Agent, n: f64, e: f64, vx: i16) -> MavMessage {
        let (lat, lon, alt) = a.origin().to_mavlink_int([n, e, -100.0]);
        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: 0,
            lat,
            lon,
            alt,
            relative_alt: 100_000,
            vx,
            vy: 0,
            vz: 0,
            hdg: 0,
        })
    }
    fn fc() -> MavHeader {
        MavHeader {
            system_id: 2,
            component_id: COMP_AUTOPILOT,
            sequence: 0,
        }
    }
    fn peer(id: u32) -> MavHeader {
        MavHeader {
            system_id: id,
            component_id: COMP_ONBOARD,
            sequence: 0,
        }
    }

    #[test]
    fn setpoint_is_velocity_only_in_local_ned_for_our_fc() {
        let mut a = agent();
        let m = gpi(&a, -20.0, -20.0, 0);
        a.handle_fc(0.0, &fc(), &m);
        let TickResult::Setpoint(sp, _) = a.tick(0.05) else {
            panic!("no setpoint");
        };
        assert_eq!(sp.type_mask.bits(), 0x0DC7);
        assert_eq!(sp.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!((sp.target_system, sp.target_component), (2, 1));
        assert!(sp.vx.is_finite() && sp.vy.is_finite() && sp.vz.abs() < 0.1);
    }

    #[test]
    fn no_setpoint_from_a_stale_or_missing_own_state() {
        let mut a = agent();
        assert_eq!(a.tick(0.0), TickResult::NoOwnState);
        let m = gpi(&a, 0.0, 0.0, 0);
        a.handle_fc(1.0, &fc(), &m);
        assert!(matches!(a.tick(1.2), TickResult::Setpoint(..)));
        assert_eq!(a.tick(1.31), TickResult::NoOwnState);
        assert!(a.peer_position(1.31).is_none());
    }

    #[test]
    fn peer_states_are_extrapolated_within_the_bound_only() {
        let mut a = agent();
        let m = gpi(&a, 0.0, 100.0, 1000); // 10 m/s north
        a.handle_peer(5.0, &peer(3), &m);
        let v = a.peer_view(2, 5.4).unwrap();
        assert!((v.pos.x - 4.0).abs() < 0.05, "{v:?}");
        assert!(a.peer_view(2, 5.51).is_none());
    }

    #[test]
    fn boundary_rejects_are_counted() {
        let mut a = agent();
        let good = gpi(&a, 0.0, 0.0, 0);
        // A peer that claims our id, one that is not in the formation, a foreign FC.
        a.handle_peer(0.0, &peer(2), &good);
        a.handle_peer(0.0, &peer(9), &good);
        a.handle_fc(0.0, &peer(2), &good);
        // Absurd values: null island, 10 000 km away, and 300 m/s.
        let mut bad = gpi(&a, 0.0, 0.0, 0);
        if let MavMessage::GLOBAL_POSITION_INT(d) = &mut bad {
            d.lat = 0;
            d.lon = 0;
        }
        a.handle_peer(0.0, &peer(1), &bad);
        let far = gpi(&a, 1.0e7, 0.0, 0);
        a.handle_fc(0.0, &fc(), &far);
        let fast = gpi(&a, 0.0, 0.0, 30000);
        a.handle_fc(0.0, &fc(), &fast);
        assert_eq!(a.rejects.spoofed_own_id, 1);
        assert_eq!(a.rejects.unknown_peer, 1);
        assert_eq!(a.rejects.foreign_fc, 1);
        assert_eq!(a.rejects.bad_value, 3);
        assert!(a.own_state().is_none());
        assert!(a.peer_view(0, 0.0).is_none());
    }

    /// `gpi` with its `time_boot_ms`.
    fn gpi_at(a: &Agent, n: f64, e: f64, time_boot_ms: u32) -> MavMessage {
        let mut m = gpi(a, n, e, 0);
        if let MavMessage::GLOBAL_POSITION_INT(d) = &mut m {
            d.time_boot_ms = time_boot_ms;
        }
        m
    }

    #[test]
    fn a_peer_claiming_our_id_is_refused_and_changes_nothing() {
        // Given agent 2 with a fresh own state.
        let mut a = agent();
        a.handle_fc(0.0, &fc(), &gpi_at(&a, 5.0, 5.0, 100));
        let before = a.own_state();
        // When a peer frame claims system id 2, from the FC's component or ours.
        for comp in [COMP_ONBOARD, COMP_AUTOPILOT] {
            let h = MavHeader {
                system_id: 2,
                component_id: comp,
                sequence: 0,
            };
            let m = gpi_at(&a, 900.0, 0.0, 200);
            assert_eq!(a.accept_peer(0.01, &h, &m), Err(Reject::SpoofedOwnId));
        }
        // Then it is counted and neither our state nor any peer's moved.
        assert_eq!(a.rejects.spoofed_own_id, 2);
        assert_eq!(a.own_state(), before);
        assert!((0..3).all(|k| a.peer_view(k, 0.01).is_none() || k == 1));
    }

    #[test]
    fn duplicated_and_out_of_order_positions_are_refused_per_sender() {
        let mut a = agent();
        let p = peer(3);
        assert_eq!(a.accept_peer(1.0, &p, &gpi_at(&a, 10.0, 0.0, 5000)), Ok(()));
        // The same time again (a duplicate), and an older one (reordered).
        let dup = gpi_at(&a, 99.0, 0.0, 5000);
        let old = gpi_at(&a, 98.0, 0.0, 4900);
        assert_eq!(a.accept_peer(1.05, &p, &dup), Err(Reject::Duplicate));
        assert_eq!(a.accept_peer(1.06, &p, &old), Err(Reject::OutOfOrder));
        // Another sender's clock is its own.
        assert_eq!(a.accept_peer(1.07, &peer(1), &old), Ok(()));
        // Newer passes; the state is the newer one.
        assert_eq!(a.accept_peer(1.1, &p, &gpi_at(&a, 11.0, 0.0, 5100)), Ok(()));
        assert!((a.peer_view(2, 1.1).unwrap().pos.x - 11.0).abs() < 0.01);
        // The FC's stream is checked the same way.
        assert_eq!(a.accept_fc(1.0, &fc(), &gpi_at(&a, 0.0, 0.0, 700)), Ok(()));
        assert_eq!(
            a.accept_fc(1.02, &fc(), &gpi_at(&a, 0.0, 0.0, 700)),
            Err(Reject::Duplicate)
        );
        assert_eq!(
            a.accept_fc(1.04, &fc(), &gpi_at(&a, 0.0, 0.0, 600)),
            Err(Reject::OutOfOrder)
        );
        assert_eq!(a.rejects.duplicate, 2);
        assert_eq!(a.rejects.out_of_order, 2);
    }

    #[test]
    fn a_restarted_sender_is_believed_after_a_silence() {
        // Given a peer heard at time_boot_ms 60 000.
        let mut a = agent();
        let p = peer(3);
        a.accept_peer(10.0, &p, &gpi_at(&a, 0.0, 0.0, 60_000))
            .unwrap();
        // When it restarts and talks from 500 ms again: refused until it has been
        // unheard (nothing accepted) for SENDER_RESTART_S, then believed.
        let m = gpi_at(&a, 1.0, 0.0, 500);
        assert_eq!(a.accept_peer(10.5, &p, &m), Err(Reject::OutOfOrder));
        assert_eq!(
            a.accept_peer(10.0 + SENDER_RESTART_S + 0.01, &p, &m),
            Ok(())
        );
    }

    #[test]
    fn absurd_times_and_values_are_refused() {
        let mut a = agent();
        let p = peer(3);
        a.accept_peer(1.0, &p, &gpi_at(&a, 0.0, 0.0, 1000)).unwrap();
        // 1000 s ahead after 0.1 s: implausible.
        let m = gpi_at(&a, 0.0, 0.0, 1_001_000);
        assert_eq!(a.accept_peer(1.1, &p, &m), Err(Reject::BadTime));
        let m = gpi_at(&a, 0.0, 0.0, u32::MAX);
        assert_eq!(a.accept_peer(1.2, &p, &m), Err(Reject::BadTime));
        // Altitude 100 km, a vertical speed of 300 m/s, extremes of every field.
        let mut high = gpi_at(&a, 0.0, 0.0, 1100);
        if let MavMessage::GLOBAL_POSITION_INT(d) = &mut high {
            d.alt = 100_000_000;
        }
        assert_eq!(a.accept_peer(1.3, &p, &high), Err(Reject::BadValue));
        let mut climb = gpi_at(&a, 0.0, 0.0, 1200);
        if let MavMessage::GLOBAL_POSITION_INT(d) = &mut climb {
            d.vz = 30_000;
        }
        assert_eq!(a.accept_peer(1.4, &p, &climb), Err(Reject::BadValue));
        for (lat, lon, alt) in [
            (i32::MAX, i32::MAX, i32::MAX),
            (i32::MIN, i32::MIN, i32::MIN),
            (900_000_000, 1_800_000_000, 0),
            (-900_000_000, -1_800_000_000, -1),
        ] {
            let m = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: 1300,
                lat,
                lon,
                alt,
                relative_alt: i32::MIN,
                vx: i16::MIN,
                vy: i16::MAX,
                vz: i16::MIN,
                hdg: u16::MAX,
            });
            assert!(a.accept_peer(1.5, &p, &m).is_err());
            assert!(a.accept_fc(1.5, &fc(), &m).is_err());
        }
        assert_eq!(a.rejects.bad_time, 2);
        assert!(a.rejects.bad_value >= 10, "{:?}", a.rejects);
        // The agent still ticks without a panic and holds no state from any of it.
        assert_eq!(a.tick(1.6), TickResult::NoOwnState);
        assert!((a.peer_view(2, 1.45).unwrap().pos.norm()) < 0.01);
    }

    #[test]
    fn a_swarm_status_with_an_absurd_leader_is_refused() {
        // Found by the ingest harness (core/src/ingest.rs): one finite but absurd status
        // (speed 1e29 m/s) sent the virtual leader to the end of the route.
        use crate::gossip::SwarmStatus;
        let mut a = agent();
        let st = |sigma: f32, speed: f32, scale: f32| {
            SwarmStatus {
                started: true,
                flying: true,
                epoch: 0,
                sigma,
                speed,
                scale,
                ages_ds: vec![0, 0, 0],
                occupant: vec![0, 1, 2],
            }
            .to_message()
        };
        for (sigma, speed, scale) in [
            (10.0, 1.0e29, 1.0),
            (10.0, -5.0, 1.0),
            (1.0e9, 5.0, 1.0),
            (-1.0, 5.0, 1.0),
            (10.0, 5.0, 0.0),
            (10.0, 5.0, 7.0),
        ] {
            assert_eq!(
                a.accept_peer(1.0, &peer(1), &st(sigma, speed, scale)),
                Err(Reject::BadStatus),
                "{sigma} {speed} {scale}"
            );
        }
        assert_eq!(a.rejects.bad_status, 6);
        assert_eq!(a.accept_peer(1.1, &peer(1), &st(10.0, 5.0, 0.8)), Ok(()));
    }

    #[test]
    fn a_flooding_peer_is_rate_limited_and_others_are_not() {
        // Given peer 3 sending 1000 heartbeats within 10 ms, and peer 1 at its normal rate.
        let mut a = agent();
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        let mut passed = 0;
        for i in 0..1000 {
            if a.accept_peer(2.0 + i as f64 * 1e-5, &peer(3), &hb).is_ok() {
                passed += 1;
            }
        }
        // Then only the burst (plus the trickle refilled meanwhile) passes.
        let cfg = AgentConfig::new(2, vec![1, 2, 3]);
        assert!(passed <= cfg.peer_burst as usize + 2, "{passed}");
        assert_eq!(a.rejects.flood, 1000 - passed as u64);
        // Peer 1 is unaffected, and peer 3 is heard again once it slows down.
        assert_eq!(a.accept_peer(2.01, &peer(1), &hb), Ok(()));
        assert_eq!(a.accept_peer(2.1, &peer(3), &hb), Ok(()));
        // A normal stream (30 frames/s for 10 s) is never limited.
        let mut b = agent();
        for i in 0..300 {
            assert_eq!(b.accept_peer(i as f64 / 30.0, &peer(3), &hb), Ok(()));
        }
    }

    #[test]
    fn leader_waits_for_every_slot_and_readiness_relays_across_hops() {
        // Given agent 2 of {1, 2, 3}, ready, hearing only vehicle 1.
        let mut a = agent();
        let m = gpi(&a, 0.0, 0.0, 0);
        a.handle_fc(0.0, &fc(), &m);
        a.set_ready(0.0, true);
        assert!(matches!(a.tick(0.05), TickResult::Setpoint(..)));
        assert!(!a.started());
        // When 1 says it is ready, 3 is still unknown: the leader waits.
        let hb = |mask: u32, active: bool| {
            MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: mask,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: if active {
                    MavState::MAV_STATE_ACTIVE
                } else {
                    MavState::MAV_STATE_STANDBY
                },
                mavlink_version: 3,
            })
        };
        a.handle_peer(0.06, &peer(1), &hb(0b001, true));
        a.handle_fc(0.09, &fc(), &m);
        a.tick(0.1);
        assert!(!a.started());
        // Then 1 relays that 3 (slot 2) is ready too: the gate opens.
        a.handle_peer(0.11, &peer(1), &hb(0b101, true));
        a.handle_fc(0.14, &fc(), &m);
        a.tick(0.15);
        assert!(a.started());
        // Our own heartbeat relays all three.
        let MavMessage::HEARTBEAT(h) = a.heartbeat(0.15) else {
            panic!()
        };
        assert_eq!(h.custom_mode, 0b111);
        assert_eq!(h.system_status, MavState::MAV_STATE_ACTIVE);
    }

    #[test]
    fn leader_starts_without_a_silent_peer_after_the_gate_timeout() {
        let mut a = agent();
        a.set_ready(0.0, true);
        let m = gpi(&a, 0.0, 0.0, 0);
        a.handle_fc(119.9, &fc(), &m);
        a.tick(119.95);
        assert!(!a.started());
        a.handle_fc(120.0, &fc(), &m);
        a.tick(120.05);
        assert!(a.started());
    }

    fn agent5(sysid: u8) -> Agent {
        let ctx = open_v(5, 60.0, 1000.0);
        Agent::new(ctx, AgentConfig::new(sysid, vec![1, 2, 3, 4, 5])).unwrap()
    }

    /// Runs agent `sysid` of five for 4 s: everyone in its slot and ready; vehicle 1 goes
    /// silent at 1 s. Each peer period's frames arrive in the order `perm` gives.
    fn fly_with_a_loss(sysid: u8, perm: &[usize]) -> Assignment {
        let mut a = agent5(sysid);
        let ctx = a.context().clone();
        let st = a.law_state().clone();
        let slot = |k: usize| ctx.desired_slot(&st, k);
        let ready = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        a.set_ready(0.0, true);
        let me = usize::from(sysid - 1);
        for step in 0..80 {
            let t = f64::from(step) * 0.05;
            let p = slot(me);
            let own = gpi(&a, p.x, p.y, 0);
            let h = MavHeader {
                system_id: u32::from(sysid),
                component_id: COMP_AUTOPILOT,
                sequence: 0,
            };
            a.handle_fc(t, &h, &own);
            if step % 2 == 0 {
                for &k in perm {
                    if k == me || (k == 0 && t >= 1.0) {
                        continue;
                    }
                    let q = slot(k);
                    let m = gpi(&a, q.x, q.y, 0);
                    a.handle_peer(t, &peer(k as u32 + 1), &m);
                    a.handle_peer(t, &peer(k as u32 + 1), &ready);
                }
            }
            a.tick(t);
        }
        a.assignment().clone()
    }

    #[test]
    fn a_vehicle_repaired_around_but_still_heard_is_kept_clear_of() {
        // Vehicle 1's companion says STANDBY from 1 s on (its pilot took over) but its
        // position is still heard: 6 m east of vehicle 2, hovering.
        let mut a = agent5(2);
        let ctx = a.context().clone();
        let st = a.law_state().clone();
        let slot = |k: usize| ctx.desired_slot(&st, k);
        let hb = |active: bool| {
            MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: if active {
                    MavState::MAV_STATE_ACTIVE
                } else {
                    MavState::MAV_STATE_STANDBY
                },
                mavlink_version: 3,
            })
        };
        a.set_ready(0.0, true);
        let me = slot(1);
        let own_hdr = MavHeader {
            system_id: 2,
            component_id: COMP_AUTOPILOT,
            sequence: 0,
        };
        let mut last = None;
        for step in 0..80 {
            let t = f64::from(step) * 0.05;
            a.handle_fc(t, &own_hdr, &gpi_at(&a, me.x, me.y, (t * 1000.0) as u32));
            if step % 2 == 0 {
                for k in [0usize, 2, 3, 4] {
                    let q = if k == 0 && t >= 1.0 {
                        me + ne(0.0, 6.0)
                    } else {
                        slot(k)
                    };
                    let p = peer(k as u32 + 1);
                    a.handle_peer(t, &p, &gpi_at(&a, q.x, q.y, (t * 1000.0) as u32));
                    a.handle_peer(t, &p, &hb(k != 0 || t < 1.0));
                }
            }
            last = Some(a.tick(t));
        }
        // Repaired around: it holds no slot, but the safety layer still sees it.
        assert_eq!(a.assignment().slot_of[0], None);
        let Some(TickResult::Setpoint(_, out)) = last else {
            panic!("{last:?}")
        };
        assert!(out.safety_active, "{out:?}");
    }

    use proptest::prelude::*;

    proptest! {
        /// Every daemon computes the same assignment whatever order the peer states arrive
        /// in, and every daemon computes the same one as the others.
        #[test]
        fn every_daemon_agrees_whatever_the_arrival_order(
            perm in Just((0..5usize).collect::<Vec<_>>()).prop_shuffle(),
        ) {
            let reference = fly_with_a_loss(2, &[0, 1, 2, 3, 4]);
            prop_assert!(!reference.moves.is_empty());
            prop_assert_eq!(reference.occupant[0], Some(1));
            for sysid in 2..=5 {
                prop_assert_eq!(&fly_with_a_loss(sysid, &perm), &reference);
            }
        }
    }

    #[test]
    fn a_vehicle_many_hops_away_is_alive_while_its_old_news_is_renewed() {
        use crate::gossip::SwarmStatus;
        // Vehicle 2 hears of vehicle 5 only through 3's status, 2.5 s old on arrival
        // (a dozen radio hops), renewed every 0.1 s.
        let mut a = agent5(2);
        let status = |age5: u8| {
            SwarmStatus {
                started: false,
                flying: true,
                epoch: 0,
                sigma: 0.0,
                speed: 0.0,
                scale: 1.0,
                ages_ds: vec![NO_NEWS, NO_NEWS, 0, NO_NEWS, age5],
                occupant: vec![0, 1, 2, 3, 4],
            }
            .to_message()
        };
        for step in 1..=100 {
            let t = f64::from(step) * 0.1;
            a.handle_peer(t, &peer(3), &status(25));
            // A fixed 1.5 s age limit would take it for lost on every status.
            assert!(a.news_fresh(4, t, true), "lost at {t} s");
        }
        // It falls silent at 10 s (its last news is as of 7.5 s): 3's news of it only
        // ages, though, rounded, now and then arrives a tenth younger than before. Lost
        // once 1.5 s + (2.5 - 0.5) s have passed since its last news (by then as of
        // 7.6 s), so at 11.2 s, and not back.
        let mut lost_at = None;
        for step in 101..=200 {
            let t = f64::from(step) * 0.1;
            let age = (25 + (step - 100) - (step % 7 == 0) as i32) as u8;
            a.handle_peer(t, &peer(3), &status(age));
            let alive = a.news_fresh(4, t, lost_at.is_none());
            match lost_at {
                None if !alive => lost_at = Some(t),
                Some(_) => assert!(!alive, "back at {t} s"),
                None => {}
            }
        }
        let lost_at = lost_at.expect("lost");
        assert!((11.1..=11.3).contains(&lost_at), "lost at {lost_at} s");
    }

    #[test]
    fn news_of_a_silent_vehicle_dies_out_between_relaying_peers() {
        // Vehicles 2 and 3 relay each other's status every 0.1 s, 7 ms in flight; vehicle 1
        // was heard once, at t = 0, and never again.
        let mut a = agent5(2);
        let mut b = agent5(3);
        let m = gpi(&a, 0.0, 0.0, 0);
        a.handle_peer(0.0, &peer(1), &m);
        for step in 1..400 {
            let t = f64::from(step) * 0.1;
            let sa = a.swarm_status(t).unwrap();
            let sb = b.swarm_status(t + 0.05).unwrap();
            b.handle_peer(t + 0.007, &peer(2), &sa);
            a.handle_peer(t + 0.057, &peer(3), &sb);
        }
        // 40 s later both know it is at least 25 s old (the relay limit), not a few seconds.
        for ag in [&a, &b] {
            let age = 40.0 - ag.news[0].t;
            assert!(age >= 25.0, "news of vehicle 1 is only {age} s old");
        }
    }
}
