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

use crate::geo::{GeoOrigin, Ne};
use crate::gossip::SwarmStatus;
use crate::kin::{AccelEstimate, Kin};
use crate::law::{Assembly, LawContext, LawState, StepInput, StepOutput};
use crate::proto::{COMP_AUTOPILOT, MavMessage};
use crate::repair::Assignment;
use crate::swarm_id::SwarmId;
use mavlink::dialects::ardupilotmega::{
    GLOBAL_POSITION_INT_DATA, MavFrame, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use std::sync::Arc;

mod boundary;
mod clocks;
mod ghosts;
mod identity;
mod news;
mod paging;
mod reassign;
mod sensing;
mod start_gate;

pub use boundary::{Reject, Rejects};
pub use ghosts::{
    GHOST_COAST_S, GHOST_SLACK_M, GhostEvent, RETURN_LOOKAHEAD_S, RETURN_MAX_STARTS,
    RETURN_SLACK_S, RETURN_SLOW_FRACTION, ReturnPlan, capsule_discs, ghost_segment, return_discs,
};
use identity::IdentityWatch;
pub use identity::{ALARM_CLEAR_S, ALARM_WINDOW_S, IdentityAlarm};
use news::News;
pub use reassign::RepairEvent;
use reassign::{RepairState, occupant_list};

/// A sender's clock is forgotten once nothing on it was accepted for this long, s; with no
/// clock left, its next position starts afresh. A `time_boot_ms` that went backwards (a
/// restarted sender, or a second source) is heard sooner, from the second frame that
/// continues it (`clocks`); one older or repeated time alone is refused as out of order or
/// a duplicate.
pub const SENDER_RESTART_S: f64 = 1.0;

/// A peer's word that it is adrift counts for this long, s (ten of its statuses).
pub const ADRIFT_NEWS_S: f64 = 1.0;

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

/// Relayed news arrives later than usual by up to this share of how much older than
/// [`RELAY_ALLOWANCE_S`] it usually arrives: each hop adds its own wait for the next status
/// (and, in a paged status, for the page that holds the vehicle), so the spread grows with
/// the hops. Measured at the far side of a 250-vehicle line, 10 km across at R_c 198 m:
/// news usually 14 s old arrived up to 16.7 s old.
pub const RELAY_SPREAD: f64 = 0.25;

/// The age beyond which news is not relayed (the swarm status's largest age), s. Above
/// [`READY_MASK_MAX`] vehicles, where the start gate opens on news, a vehicle not heard of
/// since the start counts as alive for this long after it: a vehicle that joined the start
/// as it spread may not have heard of the far side yet.
pub const NEWS_HORIZON_S: f64 = (crate::gossip::NO_NEWS - 1) as f64 * 0.1;

/// Largest formation whose start gate opens on the ready mask (slots 0-31 of the
/// companion HEARTBEAT's `custom_mode`); larger ones open on fresh news of every vehicle.
pub const READY_MASK_MAX: usize = 32;

/// A vehicle taken for lost is back when its news is this much younger than the age at
/// which it was lost, s: the relays' 0.1 s rounding lets stale news of a silent vehicle
/// creep fresher by a tenth of a second per hop now and then.
const BACK_MARGIN_S: f64 = 0.5;

/// Weight of one arrival in a vehicle's usual news age.
const USUAL_AGE_GAIN: f64 = 0.05;

/// Weight of one arrival in the deviation of its news age (`news::News::dev`): faster than
/// the mean, as RFC 6298's 1/4 against 1/8.
const DEV_GAIN: f64 = 0.1;

/// Gain with which a copy of the virtual leader follows the one nearer the root, per status
/// received (10 Hz: a time constant of about 1 s).
const FOLLOW_GAIN: f64 = 0.1;

/// A peer's status counts for joining a started formation while younger than this, s.
const STATUS_FRESH_S: f64 = 1.0;

/// Timing and identity of one agent.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentConfig {
    /// This vehicle's identity: its bank and the MAVLink system id it shares with its FC
    /// (`swarm_id`).
    #[serde(alias = "sysid")]
    pub id: SwarmId,
    /// Identity of the vehicle in each formation slot, in slot order.
    pub slots: Vec<SwarmId>,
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
    /// Largest believable horizontal acceleration of a peer, m/s^2: a position outside
    /// the set reachable from the sender's latest is refused (`identity`).
    #[serde(default = "default_peer_max_accel")]
    pub peer_max_accel: f64,
}

fn default_peer_max_accel() -> f64 {
    PEER_MAX_ACCEL
}

/// Default [`AgentConfig::peer_max_accel`], m/s^2: about 2 g, beyond any multicopter's
/// horizontal acceleration (stock ArduCopter and PX4 accelerate at about 3 m/s^2, a racing
/// quadcopter at about 20).
pub const PEER_MAX_ACCEL: f64 = 20.0;

impl AgentConfig {
    /// Defaults for vehicle `id` in a formation whose slots hold `slots`.
    pub fn new(id: SwarmId, slots: Vec<SwarmId>) -> Self {
        Self {
            id,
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
            peer_max_accel: PEER_MAX_ACCEL,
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
    /// Share of each peer's companion frames that arrived (sequence numbers, over
    /// `linkq::DELIVERY_TAU_S`); None for ourselves and for a peer not yet heard enough.
    pub delivery: Vec<Option<f64>>,
    /// Our noise-plus-interference floor and its spread, dBm and dB, from our radio's
    /// reports of the last `linkq::FLOOR_TAU_S` x 3; None without them.
    pub floor: Option<(f64, f64)>,
    /// The UAV-UAV path-loss exponent fitted to our radio's RSSI against GPS distance
    /// (`linkq::PathLossFit`); None without RSSI over enough distances.
    pub alpha_uav: Option<f64>,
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
    /// Each vehicle's acceleration, from the velocities it reports (own included), by slot.
    accel: Vec<AccelEstimate>,
    /// `accel` of the occupant of each slot, and of each bystander, for the safety layer.
    swarm_acc_buf: Vec<Ne>,
    bystander_acc_buf: Vec<Ne>,
    /// Whether our vehicle follows its setpoints, and whether it did at the latest tick.
    follow: crate::follow::FollowWatch,
    adrift: bool,
    /// When each peer last said it was adrift (its swarm status), agent time.
    peer_adrift: Vec<f64>,
    /// Delivery of each peer's companion stream, from its sequence numbers (issue 15).
    delivery: Vec<crate::linkq::SeqDelivery>,
    /// Our own noise-plus-interference floor, from our radio's link reports (issue 15).
    floor: crate::linkq::FloorEstimate,
    /// The interference map, when the mission senses it (`sensing`).
    sensing: Option<Box<sensing::Sensing>>,
    /// The UAV-UAV path-loss exponent from our radio's RSSI (issue 15).
    pathloss: crate::linkq::PathLossFit,
    /// Fresh states of the vehicles heard that hold no slot, for the safety layer.
    bystander_buf: Vec<Kin>,
    /// Discs of the vehicles silent in the air (`ghosts`), for the safety layer.
    ghost_buf: Vec<crate::sapf::Obstacle>,
    /// Whether each vehicle was silent in the air at the latest tick, by slot.
    ghost_of: Vec<bool>,
    /// Our own position when each peer's latest position was accepted (None: we had
    /// none), by slot: whether it was well within radio range then is judged when it
    /// falls silent (`ghosts::GHOST_RANGE_FRACTION`).
    peer_heard_from: Vec<Option<Ne>>,
    /// Each peer's latest commanded horizontal velocity (its `POSITION_TARGET_LOCAL_NED`),
    /// NED m/s, with its arrival time, by slot.
    peer_cmd: Vec<Option<(Ne, f64)>>,
    /// Each peer's latest silent plan (what its FC does if its companion dies, and its
    /// home), by slot.
    peer_plan: Vec<Option<crate::gossip::SilentPlan>>,
    /// Vehicles taken for silent or heard again, not yet taken by the companion.
    ghost_events: Vec<GhostEvent>,
    /// Each peer's latest position from its own FC (`GLOBAL_POSITION_INT` from the
    /// autopilot component, forwarded to the radio by a router on its companion board), with
    /// its `time_boot_ms`, by slot: where the vehicle is when its companion is silent
    /// (`ghosts`).
    peer_fc: Vec<Option<Stamped>>,
    /// The clocks of each peer's FC positions (`clocks`), and whether its FC track was
    /// vouched for: heard where its companion said it was, while the companion was heard
    /// (only such a track is evidence: `ghosts`).
    peer_fc_clocks: Vec<clocks::Clocks>,
    peer_fc_vouched: Vec<bool>,
    /// Each silent vehicle's capsule as we keep clear of it, at the latest tick, to share
    /// ([`crate::gossip::SilentReport`]), by slot.
    ghost_report: Vec<Option<crate::gossip::SilentReport>>,
    /// The latest silent-vehicle report of each vehicle from each peer that sent one (at
    /// most `ghosts::RELAYED_REPORTERS`): (reporter's slot, report, arrival, agent time s),
    /// by the silent vehicle's slot (`ghosts`).
    relayed_silent: Vec<Vec<(usize, crate::gossip::SilentReport, f64)>>,
    /// This vehicle is ready to fly the formation (in the air at H, commanding).
    ready_since: Option<f64>,
    /// Slots known ready, as a bitmask relayed in our HEARTBEAT's `custom_mode` (slots
    /// 0-31), with the time each peer's mask was last heard (agent clock, s), by slot.
    peer_ready: Vec<Option<(u32, f64)>>,
    /// The start gate has opened: the leader moves.
    started: bool,
    /// When it opened (agent clock, s).
    started_at: Option<f64>,
    /// A started peer said its assignment is frozen at the target (`reassign`).
    heard_arrived: bool,
    /// When the assembly from the homes began, agent time s: the start gate opened with
    /// every vehicle at H above its home (`crate::assembly`). None without homes, before
    /// the gate, and when we joined a formation already started.
    assembly_from: Option<f64>,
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
    /// The paged swarm status's cursors and the peers' occupant lists gathered page by
    /// page (`paging`).
    paging: paging::Paging,
    /// Slot of each identity, by [`SwarmId::index`] (`u16::MAX`: not in the formation).
    slot_of_id: Vec<u16>,
    /// Every member is in bank 0: a forwarded FC frame's system id names one.
    one_bank: bool,
    repair: RepairState,
    /// (time_boot_ms, agent time) of the latest accepted own position.
    own_seen: Option<(u32, f64)>,
    /// (time_boot_ms, agent time) of each peer's latest accepted position, by slot.
    peer_seen: Vec<Option<(u32, f64)>>,
    /// The clocks heard under each peer's system id, for the order check (`clocks`).
    peer_clocks: Vec<clocks::Clocks>,
    /// Each peer's rate-limit buckets (tokens, agent time of the last refill), by slot and
    /// `boundary::Bucket`.
    peer_tokens: Vec<[(f64, f64); 5]>,
    /// The watch over each peer's refused positions, by slot.
    identity: Vec<IdentityWatch>,
    /// Each peer's latest swarm status whose leader moved on continuously from the one
    /// before: (sigma, leader speed, agent time), by slot (`news::leader_continuous`).
    status_seen: Vec<Option<(f64, f64, f64)>>,
    /// Identity alarms not yet taken by the companion.
    alarms: Vec<IdentityAlarm>,
    /// Identity alarms raised so far (episodes, not repeats).
    pub identity_alarms: u64,
}

/// Errors constructing an agent.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// Our identity is not in the slot list.
    #[error("vehicle {0} is not one of the formation's vehicles")]
    NotInFormation(SwarmId),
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
    /// Builds the agent for `cfg.id` over a shared law context.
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
            .position(|&s| s == cfg.id)
            .ok_or(AgentError::NotInFormation(cfg.id))?;
        let n = cfg.slots.len();
        let mut slot_of_id = vec![u16::MAX; crate::swarm_id::TABLE];
        for (slot, &id) in cfg.slots.iter().enumerate() {
            // At most swarm_id::MAX_VEHICLES (1016) slots, so a slot fits below u16::MAX.
            slot_of_id[id.index()] = slot as u16;
        }
        let identity = Assignment::identity(n);
        let occupant = occupant_list(&identity);
        let sensing = ctx
            .mission
            .sense_interference
            .then(|| Box::new(sensing::Sensing::new(&ctx)));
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
            accel: vec![AccelEstimate::default(); n],
            swarm_acc_buf: vec![Ne::zeros(); n],
            bystander_acc_buf: Vec::new(),
            follow: crate::follow::FollowWatch::default(),
            adrift: false,
            peer_adrift: vec![f64::NEG_INFINITY; n],
            delivery: vec![crate::linkq::SeqDelivery::default(); n],
            floor: crate::linkq::FloorEstimate::default(),
            sensing,
            pathloss: crate::linkq::PathLossFit::default(),
            bystander_buf: Vec::new(),
            ghost_buf: Vec::new(),
            ghost_of: vec![false; n],
            peer_heard_from: vec![None; n],
            peer_cmd: vec![None; n],
            peer_plan: vec![None; n],
            ghost_events: Vec::new(),
            peer_fc: vec![None; n],
            peer_fc_clocks: vec![clocks::Clocks::default(); n],
            peer_fc_vouched: vec![false; n],
            ghost_report: vec![None; n],
            relayed_silent: vec![Vec::new(); n],
            ready_since: None,
            peer_ready: vec![None; n],
            started: false,
            started_at: None,
            heard_arrived: false,
            assembly_from: None,
            peer_flying: vec![None; n],
            news: vec![News::NONE; n],
            peer_status: vec![None; n],
            follow_cache: None,
            paging: paging::Paging::default(),
            slot_of_id,
            one_bank: cfg.slots.iter().all(|id| id.bank() == 0),
            repair: RepairState {
                alive: vec![true; n],
                digest: crate::gossip::occupant_digest(&occupant),
                occupant,
                placed: vec![true; n],
                assignment: identity,
                epoch: 0,
                repairs: 0,
                disagreements: 0,
                events: Vec::new(),
            },
            own_seen: None,
            peer_seen: vec![None; n],
            peer_clocks: vec![clocks::Clocks::default(); n],
            peer_tokens: vec![[(cfg.peer_burst, f64::NEG_INFINITY); 5]; n],
            identity: vec![IdentityWatch::default(); n],
            status_seen: vec![None; n],
            alarms: Vec::new(),
            identity_alarms: 0,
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

    /// The braking envelope the safety layer assumes from now on.
    pub fn set_braking(&mut self, b: crate::braking::Braking) {
        self.law.braking = b;
    }

    /// Latest validated own state.
    pub fn own_state(&self) -> Option<Stamped> {
        self.own
    }

    fn origin(&self) -> &GeoOrigin {
        &self.ctx.mission.origin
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
        let delivery = self
            .delivery
            .iter()
            .map(|d| {
                d.ratio().filter(|_| {
                    d.last_heard()
                        .is_some_and(|t| now - t <= crate::linkq::DELIVERY_TAU_S)
                })
            })
            .collect();
        let floor = self.floor.get().filter(|_| {
            self.floor
                .last()
                .is_some_and(|t| now - t <= 3.0 * crate::linkq::FLOOR_TAU_S)
        });
        NetworkView {
            rc,
            usable_links: links.len(),
            known: known.len(),
            lambda2,
            delivery,
            floor,
            alpha_uav: self.pathloss.get().map(|(a, _)| a),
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

    /// The acceleration of vehicle `v` the safety layer takes to last, m/s^2: its estimate
    /// while it says it is adrift (within [`ADRIFT_NEWS_S`]), otherwise zero: one that flies
    /// the formation answers its own safety layer, and its manoeuvres are not threats.
    fn drift_accel(&self, v: usize, now: f64) -> Ne {
        if now - self.peer_adrift[v] <= ADRIFT_NEWS_S {
            self.accel[v].get()
        } else {
            Ne::zeros()
        }
    }

    /// A horizontal velocity setpoint `v` (NED, m/s) went to the FC at `t`: whatever sent
    /// it (the law's, fenced or not, a hold, a brake), what the vehicle should follow.
    pub fn note_setpoint(&mut self, t: f64, v: Ne) {
        self.follow.sent(t, v);
    }

    /// Whether our vehicle did not follow its setpoints at the latest tick (`follow`).
    pub fn adrift(&self) -> bool {
        self.adrift
    }

    /// Whether the virtual leader waits for a vehicle at `now` (`StepInput::waiting`): once
    /// started, while a vehicle is cut off with news younger than `relay_window_s`, or one
    /// says it is adrift (we or a peer, within [`ADRIFT_NEWS_S`]). The adrift vehicle is
    /// waited for from its first news, 1 to 2 s into its push, before it is cut off: on
    /// paper-repair the formation otherwise flew on 5 s more at 6 to 9 m/s, its leader
    /// slowing at 1 m/s² for the lag (docs/algorithm.md §3.24).
    pub(super) fn leader_waits(&self, now: f64) -> bool {
        let window = self.cfg.relay_window_s;
        self.started
            && (self.adrift
                || (0..self.peers.len()).any(|v| {
                    now - self.peer_adrift[v] <= ADRIFT_NEWS_S
                        || (!self.repair.alive[v]
                            && (0.0..=window).contains(&(now - self.news[v].t)))
                }))
    }

    /// One control tick at `now`.
    pub fn tick(&mut self, now: f64) -> TickResult {
        for (slot, w) in self.identity.iter_mut().enumerate() {
            if let Some(a) = w.poll(self.cfg.slots[slot], now) {
                self.alarms.push(a);
            }
        }
        let own = match self.own {
            Some(o) if now - o.t <= self.cfg.own_timeout_s && now >= o.t => o,
            _ => {
                self.last_tick = Some(now);
                return TickResult::NoOwnState;
            }
        };
        let dt = self.last_tick.map_or(0.05, |t| now - t).clamp(1e-3, 0.5);
        self.last_tick = Some(now);
        self.adrift = self
            .follow
            .observe(now, own.kin.vel, self.accel[self.own_slot].get());
        let gate_open = self.update_start_gate(now);
        let assembly = self.assembly_progress(now);
        let hold_leader = !gate_open || assembly.is_some();
        self.update_assignment(now);
        for s in 0..self.swarm_buf.len() {
            let occupant = self.repair.assignment.occupant[s];
            self.swarm_acc_buf[s] = occupant.map_or(Ne::zeros(), |v| self.drift_accel(v, now));
            self.swarm_buf[s] = match occupant {
                Some(v) if v == self.own_slot => Some(own.kin),
                Some(v) => self.peer_view(v, now),
                None => None,
            };
        }
        self.update_ghosts(now);
        // A vehicle repaired around (lost to us, or no longer flying the formation) may
        // still be in the air, held by its FC or flown by its pilot: while we hear it, the
        // safety layer keeps clear of it.
        self.bystander_buf.clear();
        self.bystander_acc_buf.clear();
        for v in 0..self.peers.len() {
            if v == self.own_slot {
                continue;
            }
            if self.repair.assignment.slot_of[v].is_none()
                && let Some(k) = self.peer_view(v, now)
            {
                self.bystander_buf.push(k);
                self.bystander_acc_buf.push(self.drift_accel(v, now));
            } else if self.fc_view(v, now).is_some() {
                // Its companion not heard, its FC heard: kept clear of as an obstacle where
                // its FC says (`ghosts`).
            } else if let Some(k) = self.fading(v, now) {
                // Fallen silent, not yet for the lost timeout (`ghosts`).
                self.bystander_buf.push(k);
                self.bystander_acc_buf.push(self.drift_accel(v, now));
            }
        }
        let slot = self.assigned_slot();
        let slot_bias = self.relay_bias(now, slot);
        let straggler = self.started && self.is_straggler();
        let waiting = self.leader_waits(now);
        self.update_map(now);
        let out = self.ctx.step(
            &mut self.law,
            &StepInput {
                dt,
                own_slot: slot,
                swarm: &self.swarm_buf,
                hold_leader,
                slot_bias,
                straggler,
                waiting,
                bystanders: &self.bystander_buf,
                swarm_acc: &self.swarm_acc_buf,
                bystander_acc: &self.bystander_acc_buf,
                ghosts: &self.ghost_buf,
                assembly,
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
            target_system: self.cfg.id.sysid(),
            target_component: COMP_AUTOPILOT,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        };
        TickResult::Setpoint(sp, out)
    }

    /// Where the assembly from the homes is at `now`: beta = 0 (above the home) until the
    /// start gate opens, then the shared fraction of the way to the start slot, and None
    /// once it is done, without homes, or after joining a started formation.
    fn assembly_progress(&self, now: f64) -> Option<Assembly> {
        let plan = self.ctx.assembly.as_ref()?;
        let (beta, rate) = match (self.started, self.assembly_from) {
            (false, _) => (0.0, 0.0),
            (true, Some(t0)) => crate::assembly::beta(now - t0, plan.duration_s),
            (true, None) => return None,
        };
        (beta < 1.0).then_some(Assembly { beta, rate })
    }

    /// How far this vehicle is from its home in the mission, and how far it may be for the
    /// assembly's lines to keep l_min, metres: half the bound's margin over l_min, so that
    /// two vehicles both that far off still keep it. None without homes or own position.
    pub fn home_offset(&self) -> Option<(f64, f64)> {
        let plan = self.ctx.assembly.as_ref()?;
        let own = self.own?;
        let home = *plan.homes.get(self.own_slot)?;
        let tol = (plan.clearance_m - self.ctx.mission.law.l_min).max(0.0) / 2.0;
        Some(((own.kin.pos - home).norm(), tol))
    }

    /// True while the formation assembles from its homes (the leader waits).
    pub fn assembling(&self, now: f64) -> bool {
        self.assembly_progress(now).is_some()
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

    /// The identity alarms raised or ended since the last call.
    pub fn take_alarms(&mut self) -> Vec<IdentityAlarm> {
        std::mem::take(&mut self.alarms)
    }

    /// Vehicles under an identity alarm now.
    pub fn alarmed_peers(&self) -> impl Iterator<Item = SwarmId> + '_ {
        self.identity
            .iter()
            .zip(&self.cfg.slots)
            .filter(|(w, _)| w.alarmed())
            .map(|(_, &id)| id)
    }

    /// Our own MAVLink system id (our FC's).
    pub fn sysid(&self) -> u8 {
        self.cfg.id.sysid()
    }

    /// Our own identity in the formation.
    pub fn id(&self) -> SwarmId {
        self.cfg.id
    }

    /// Direct access to the velocity reference, for tests.
    pub fn velocity_reference(&self) -> Option<Ne> {
        self.law.v_ref
    }
}

#[cfg(test)]
mod tests;
