//! The whole vehicle's companion, sans IO: the FC session ([`crate::fc_session`]), the
//! agent and its law ([`crate::agent`]), and the supervisor policy between them (climb,
//! arrival, the stale-position brake, the all-peers-lost failsafe, mission end, and the
//! pilot's override, which the session makes final).
//!
//! One state machine serves every driver: the daemon (`cmufc run`, a select loop over two
//! sockets and the FC-paced clock), the lockstep simulator (one companion per vehicle, fed
//! encoded MAVLink from the SITL's FC personality on a virtual clock) and `cmufc replay`
//! (the logged inputs, at their logged times). Modelled on a sans-IO protocol machine:
//!
//! - [`Companion::handle`]: a decoded frame from a link, at `now`;
//! - [`Companion::poll`]: one control pass at `now` (the session's commands and timeouts,
//!   the control tick when due, the peer and heartbeat periods);
//! - [`Companion::poll_transmit`]: what that produced, in order: frames for the FC, frames
//!   for the peers, and decision records for the field log;
//! - [`Companion::poll_timeout`]: when the next pass is due.
//!
//! Time is an input: `now` is the companion's monotonic clock, seconds. Nothing here reads
//! a clock, a socket or a file.

use crate::agent::{
    Agent, AgentConfig, AgentError, GhostEvent, IdentityAlarm, NetworkView, Reject, Rejects,
    TickResult,
};
use crate::braking::{self, Braking, ResponseMonitor};
use crate::fc_session::{EndAction, Event, FcSession, Phase, SessionConfig, Setpoints};
use crate::fence::{Fence, FenceConfig, FenceError, Limited, MissionShape};
use crate::geo::Ne;
use crate::gossip::SilentPlan;
use crate::law::{LawContext, StepOutput};
use crate::proto::{COMP_AUTOPILOT, MavHeader, MavMessage};
use crate::signing::AuthStats;
use crate::tlog::{self, Decision};
use mavlink::dialects::ardupilotmega::{
    DEBUG_VECT_DATA, HOME_POSITION_DATA, MavFrame, MavSeverity, POSITION_TARGET_LOCAL_NED_DATA,
    PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::sync::Arc;

mod alarms;
mod brakes;
mod config;
mod counters;
mod peer_period;

pub use config::{CompanionConfig, CompanionError};
use counters::Counters;
pub use counters::{CompanionStats, LinkCounters};

/// A control tick falls due when an own FC position arrives this early before its scheduled
/// time, as a fraction of the control period. A position stream at the control rate lands on
/// the tick grid give or take jitter and the rounding of the grid's running sum; a position
/// a hair before its tick would otherwise leave that tick to the watchdog, with a position
/// up to a watchdog period old. The schedule still advances by whole periods: the rate holds.
pub const TICK_EARLY_FRACTION: f64 = 0.1;

/// Without a triggering position (the watchdog), a control tick falls due this late
/// after its scheduled time, as a fraction of the control period: a position due about now,
/// even one delayed by a busy machine, gets to trigger it first; without positions the ticks
/// keep their rate, half a period behind the grid.
pub const WATCHDOG_LATE_FRACTION: f64 = 0.5;

/// A pass is due at least this often, companion seconds: the FC session's timeouts and
/// retries are judged then.
pub const MAX_PASS_INTERVAL_S: f64 = 0.05;

/// Refusal counters are logged (decisions, and a notice) at most this often, when they
/// changed, s.
pub const REJECTS_EVERY_S: f64 = 1.0;

/// Chunks of an event's text sent to the peers (50 characters each; the FC and the log get
/// it whole). On the shared radio a repair's text, which names every problem vehicle and
/// every move, would otherwise cost O(N) frames per reassignment: a 250-vehicle repair put
/// 480 STATUSTEXT a second per vehicle on the radio. Every text of a 5-vehicle flight fits
/// (the longest, the FC's parameters, is 5 chunks).
pub const PEER_TEXT_CHUNKS: usize = 8;

/// The agent's refusals go to the GCS (STATUSTEXT WARNING) at most this often, when they
/// moved, s.
pub const REFUSALS_TEXT_EVERY_S: f64 = 10.0;
/// Peer frames of one identity from a second source address, within
/// [`crate::agent::ALARM_WINDOW_S`], that raise the two-sources alarm.
pub const TWO_SOURCES_FRAMES: u64 = 5;

/// The climb law: vz = -clamp(gain (H - h), min, max), m/s per m and m/s.
pub const CLIMB_GAIN: f64 = 0.8;
/// Slowest climb setpoint, m/s.
pub const CLIMB_MIN_MPS: f64 = 0.5;
/// Fastest climb setpoint, m/s.
pub const CLIMB_MAX_MPS: f64 = 2.5;

/// True when the control tick scheduled at `next` is due at `now` (seconds), with ticks
/// `period` apart; `position` says an own FC position arrived since the last pass.
pub fn tick_due(now: f64, next: f64, period: f64, position: bool) -> bool {
    if position {
        now >= next - TICK_EARLY_FRACTION * period
    } else {
        now >= next + WATCHDOG_LATE_FRACTION * period
    }
}

/// The link a frame came in on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Link {
    /// The vehicle's own flight controller.
    Fc,
    /// The radio network shared with the other companions.
    Peers,
    /// The vehicle's own radio, reporting on itself (`linkq::LinkReport`).
    Radio,
}

/// Where a frame the companion produced goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dest {
    /// To the FC.
    Fc,
    /// Broadcast to the peers.
    Peers,
    /// Nowhere: a decision record for the field log only.
    Log,
}

/// One frame out, in the order the pass made it.
#[derive(Debug, Clone, PartialEq)]
pub struct Transmit {
    /// Where it goes.
    pub dest: Dest,
    /// The message (the driver's link assigns header and sequence).
    pub msg: MavMessage,
}

/// A line for the operator's console (the daemon's `tracing`); the same words also went
/// out as STATUSTEXT where the field needs them.
#[derive(Debug, Clone, PartialEq)]
pub enum Notice {
    /// Progress.
    Info(String),
    /// Refusals, failsafes, overrides.
    Warn(String),
}

/// The supervisor's own state: the schedule and the policy's memory.
#[derive(Debug, Clone, Default)]
struct Supervisor {
    /// The own FC's HEARTBEAT has been heard, and the start warning is still to send.
    start_warning_due: bool,
    /// The start warning went out.
    start_warning_sent: bool,
    next_control: f64,
    next_peer: f64,
    next_hb: f64,
    next_rejects: f64,
    /// An own FC position arrived since the last pass.
    position_pending: bool,
    last_pass: Option<f64>,
    was_ready: bool,
    /// The own position was compared with the configured home (`[mission] homes`).
    home_checked: bool,
    /// The formation was assembling from its homes at the last pass (after the gate).
    was_assembling: bool,
    arrived_since: Option<f64>,
    arrival_announced: bool,
    last_peer_heard: Option<f64>,
    all_lost_reported: bool,
    last_out: Option<StepOutput>,
    last_fresh_tick: Option<f64>,
    last_counters: Counters,
    last_phase: Option<Phase>,
    /// The own position is outside the fence (since the last setpoint checked).
    breached: bool,
    /// The last breach announcement, s.
    last_breach_alarm: Option<f64>,
    /// The last announcement of a command the fence cut, s.
    last_cut_alarm: Option<f64>,
    /// Held by the bound on the safety layer's push (`crate::push`), and when that was
    /// last announced.
    push_held: bool,
    /// Whether the agent said at the latest tick that our vehicle is adrift.
    was_adrift: bool,
    /// Sources in the interference map's latest fit (for the console line on a change).
    map_sources: usize,
    last_push_alarm: Option<f64>,
    /// When the refusals last went to the GCS, and what they were then.
    last_refusal_text: Option<f64>,
    refusals_texted: Counters,
    /// The two-sources alarm (`alarms::two_sources_alarm`): the window counting its
    /// frames (start, count then), and the alarm in force (when said, when the count last
    /// rose, the count then).
    two_src_window: Option<(f64, u64)>,
    two_src_alarm: Option<(f64, f64, u64)>,
    /// The latest velocity setpoint sent to the FC (north, east, down m/s) and when, s.
    last_cmd: Option<([f32; 3], f64)>,
    /// The setpoint last shared with the peers, and when, s.
    shared_cmd: Option<([f32; 3], f64)>,
    /// Our FC's home (its HOME_POSITION), local NED of the mission origin, m.
    home: Option<Ne>,
    /// When the silent plan last went to the peers, s.
    plan_shared: Option<f64>,
    /// When the silent-vehicle reports last went to the peers, s.
    silent_shared: Option<f64>,
    /// What our last peer HEARTBEAT said (`custom_mode`, `system_status`), since when it
    /// says so, s, and when the last went out, s (`peer_period::heartbeat_due`).
    hb_said: Option<(u32, u8)>,
    hb_changed: f64,
    hb_shared: Option<f64>,
}

/// What is assumed of an FC whose limits are not (yet) read: about ArduCopter's stock
/// envelope with the shaping delay unknown ([`braking::FALLBACK_RAMP_S`]). The vehicle is
/// on the ground while its parameters are read.
pub const UNREAD_FC: Braking = Braking {
    brake: 2.5,
    lag_s: braking::FALLBACK_RAMP_S + braking::FC_LATENCY_S,
};

/// One vehicle's companion. See the module documentation.
pub struct Companion {
    cfg: CompanionConfig,
    session: FcSession,
    agent: Agent,
    fence: Option<Fence>,
    sup: Supervisor,
    link: LinkCounters,
    /// What the vehicle is seen to brake with.
    response: ResponseMonitor,
    /// The envelope the safety layer assumes now.
    braking: Braking,
    /// The FC's speed limit was passed to `response`.
    speed_cap_set: bool,
    out: VecDeque<Transmit>,
    notices: VecDeque<Notice>,
    stats: CompanionStats,
}

fn positive(name: &'static str, v: f64) -> Result<f64, CompanionError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(CompanionError::Rate(name, v))
    }
}

/// A velocity-only setpoint in the local NED frame, m/s.
pub fn velocity_setpoint(sysid: u8, now: f64, v: [f64; 3]) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: ms(now),
        vx: v[0] as f32,
        vy: v[1] as f32,
        vz: v[2] as f32,
        type_mask: PositionTargetTypemask::from_bits_truncate(crate::agent::VELOCITY_ONLY_MASK),
        target_system: sysid,
        target_component: COMP_AUTOPILOT,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        ..Default::default()
    })
}

/// `time_boot_ms` of companion time `now`, s.
fn ms(now: f64) -> u32 {
    (now * 1000.0) as u32
}

impl Companion {
    /// A companion on the ground, waiting for its FC's first heartbeat.
    pub fn new(ctx: Arc<LawContext>, cfg: CompanionConfig) -> Result<Self, CompanionError> {
        positive("control_hz", cfg.control_hz)?;
        positive("peer_hz", cfg.peer_hz)?;
        positive("heartbeat_hz", cfg.heartbeat_hz)?;
        let fence = Fence::new(
            &cfg.fence,
            MissionShape {
                route: &ctx.route.points,
                extent_m: ctx.formation.radius(),
                altitude_m: ctx.mission.altitude_m,
            },
        )?;
        let law = &ctx.mission.law;
        let response = ResponseMonitor::new(law.cruise_speed, law.v_max);
        let mut braking = Braking {
            brake: law.safety_brake,
            lag_s: law.safety_lag_s,
        };
        if cfg.learn_braking {
            // Until the FC's limits are read: what an unread FC is assumed to do.
            braking = braking.min(UNREAD_FC);
        }
        let mut agent = Agent::new(ctx, cfg.agent.clone())?;
        agent.set_braking(braking);
        let mut fence = fence;
        if let Some(f) = fence.as_mut() {
            f.assume(braking.brake, braking.lag_s);
        }
        let session = FcSession::new(cfg.session.clone());
        Ok(Self {
            cfg,
            session,
            agent,
            fence,
            sup: Supervisor::default(),
            link: LinkCounters::default(),
            response,
            braking,
            speed_cap_set: false,
            out: VecDeque::new(),
            notices: VecDeque::new(),
            stats: CompanionStats::default(),
        })
    }

    /// A decoded frame from `link` at `now`. Peer frames the agent refuses return why (the
    /// driver logs every frame but floods, which would fill the disk).
    pub fn handle(
        &mut self,
        now: f64,
        link: Link,
        header: &MavHeader,
        msg: &MavMessage,
    ) -> Result<(), Reject> {
        let own = u32::from(self.cfg.sysid());
        match link {
            Link::Fc => {
                if matches!(msg, MavMessage::GLOBAL_POSITION_INT(_))
                    && header.system_id == own
                    && header.component_id == COMP_AUTOPILOT
                {
                    self.sup.position_pending = true;
                    if let MavMessage::GLOBAL_POSITION_INT(d) = msg {
                        let v = Ne::new(f64::from(d.vx), f64::from(d.vy)) / 100.0;
                        self.response.observed(now, v);
                    }
                }
                if let MavMessage::HOME_POSITION(d) = msg
                    && header.system_id == own
                    && header.component_id == COMP_AUTOPILOT
                {
                    self.on_home(d);
                }
                if matches!(msg, MavMessage::HEARTBEAT(_))
                    && header.system_id == own
                    && header.component_id == COMP_AUTOPILOT
                    && !self.sup.start_warning_sent
                {
                    self.sup.start_warning_due = true;
                }
                self.session.handle(now, header, msg);
                self.agent.accept_fc(now, header, msg)
            }
            Link::Peers => {
                // Only the formation's own vehicles count as peers heard (not a GCS).
                if self.agent.peer_slot(header).is_some() {
                    self.sup.last_peer_heard = Some(now);
                }
                self.agent.accept_peer(now, header, msg)
            }
            Link::Radio => self.agent.accept_radio(now, header, msg),
        }
    }

    /// The driver's peer-link counters, as of now (read into the refusal records).
    pub fn set_link_counters(&mut self, c: LinkCounters) {
        self.link = c;
    }

    /// When the next pass is due, companion seconds: at once after an own position, else
    /// the control watchdog, the peer or heartbeat period, or [`MAX_PASS_INTERVAL_S`] after
    /// the last pass, whichever is first. Before the first pass: 0.
    pub fn poll_timeout(&self) -> f64 {
        let Some(last) = self.sup.last_pass else {
            return 0.0;
        };
        if self.sup.position_pending {
            return last;
        }
        let dt = 1.0 / self.cfg.control_hz;
        (self.sup.next_control + WATCHDOG_LATE_FRACTION * dt)
            .min(self.sup.next_peer)
            .min(self.sup.next_hb)
            .min(last + MAX_PASS_INTERVAL_S)
    }

    /// Whether a pass is due at `now` (see [`Companion::poll_timeout`]).
    pub fn pass_due(&self, now: f64) -> bool {
        self.sup.position_pending || now >= self.poll_timeout()
    }

    /// One pass at `now`; its frames come out of [`Companion::poll_transmit`].
    pub fn poll(&mut self, now: f64) {
        if !now.is_finite() {
            return;
        }
        self.stats.passes += 1;
        if self.cfg.decisions {
            // The pass marker: a replay runs its passes at these times.
            self.decision(Decision::Pass.to_msg(ms(now)));
        }
        if std::mem::take(&mut self.sup.start_warning_due) && !self.sup.start_warning_sent {
            self.sup.start_warning_sent = true;
            if let Some(w) = self.cfg.start_warning.clone() {
                for t in tlog::texts(MavSeverity::MAV_SEVERITY_WARNING, &w) {
                    self.send(Dest::Fc, t);
                }
            }
        }
        let position = std::mem::take(&mut self.sup.position_pending);
        self.sup.last_pass = Some(now);
        self.session_pass(now);
        self.identity_alarms(now);
        self.two_sources_alarm(now);
        self.ghost_report(now);
        self.update_braking(now);
        let dt = 1.0 / self.cfg.control_hz;
        if tick_due(now, self.sup.next_control, dt, position) {
            self.sup.next_control = (self.sup.next_control + dt).max(now);
            self.control(now);
        }
        if now >= self.sup.next_peer {
            self.sup.next_peer = (self.sup.next_peer + 1.0 / self.cfg.peer_hz).max(now);
            self.peer_period(now);
        }
        if now >= self.sup.next_hb {
            self.sup.next_hb = (self.sup.next_hb + 1.0 / self.cfg.heartbeat_hz).max(now);
            let hb = self.agent.heartbeat(now);
            self.send(Dest::Fc, hb);
        }
    }

    /// The next frame the last passes produced, in order.
    pub fn poll_transmit(&mut self) -> Option<Transmit> {
        self.out.pop_front()
    }

    /// The next console line.
    pub fn poll_notice(&mut self) -> Option<Notice> {
        self.notices.pop_front()
    }

    /// The session's commands and events, the phase, and readiness.
    fn session_pass(&mut self, now: f64) {
        let (cmds, events) = self.session.poll(now);
        for m in cmds {
            self.send(Dest::Fc, m);
        }
        for e in events {
            match e {
                Event::Info(s) => self.event(MavSeverity::MAV_SEVERITY_INFO, s),
                Event::Warn(s) => self.event(MavSeverity::MAV_SEVERITY_WARNING, s),
            }
        }
        if self.sup.last_phase.as_ref() != Some(self.session.phase()) {
            self.sup.last_phase = Some(self.session.phase().clone());
        }
        let flying = matches!(self.session.phase(), Phase::Flying);
        if !self.sup.home_checked
            && let Some((off, tol)) = self.agent.home_offset()
        {
            // Once, at the first own position: the assembly's bound holds only for vehicles
            // set down at their homes.
            self.sup.home_checked = true;
            if off > tol {
                self.event(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    format!(
                        "set down {off:.1} m from its home in [mission] homes: the assembly keeps l_min only within {tol:.1} m"
                    ),
                );
            }
        }
        self.agent.set_ready(now, flying);
        let assembling = self.agent.started() && self.agent.assembling(now);
        if assembling != self.sup.was_assembling {
            self.sup.was_assembling = assembling;
            let text = match (assembling, self.agent.context().assembly.as_ref()) {
                (true, Some(p)) => format!(
                    "assembling from homes: {:.0} s, >= {:.1} m apart",
                    p.duration_s, p.clearance_m
                ),
                _ => "assembled: the leader starts".to_string(),
            };
            self.event(MavSeverity::MAV_SEVERITY_NOTICE, text);
        }
        if flying != self.sup.was_ready {
            self.sup.was_ready = flying;
            self.decision(Decision::Ready(flying).to_msg(ms(now)));
        }
    }

    /// A control tick: the setpoint the session's phase calls for, then the stale brake.
    fn control(&mut self, now: f64) {
        let sysid = self.cfg.sysid();
        match self.session.setpoints(now) {
            Setpoints::None => {}
            Setpoints::Hold => {
                self.send(Dest::Fc, velocity_setpoint(sysid, now, [0.0; 3]));
                self.session.note_setpoint_sent(now);
                self.stats.other_setpoints += 1;
            }
            Setpoints::Climb => self.climb(now),
            Setpoints::Formation => {
                if self.session.may_command(now) {
                    self.formation(now);
                }
            }
        }
        // Own position stale (the session pauses commanding, or the agent finds no fresh
        // state): brake with zero velocity, which is built from no data, for
        // `stale_hold_s`; then stop, and the FC's own setpoint timeout takes over.
        let fresh_now = self.sup.last_fresh_tick == Some(now);
        if !fresh_now
            && matches!(self.session.phase(), Phase::Flying)
            && self
                .sup
                .last_fresh_tick
                .is_some_and(|t| now - t <= self.cfg.stale_hold_s)
        {
            self.send(Dest::Fc, velocity_setpoint(sysid, now, [0.0; 3]));
            self.stats.other_setpoints += 1;
        }
    }

    /// The climb to H. Its rate comes from our altitude, never from a stale one: without a
    /// fresh position nothing is sent, and the FC's own offboard/GUIDED timeout stops it.
    fn climb(&mut self, now: f64) {
        let fresh = self
            .agent
            .own_state()
            .is_some_and(|s| now - s.t <= self.cfg.agent.own_timeout_s);
        match (fresh, self.session.relative_alt_m()) {
            (true, Some(h)) => {
                let climb = (CLIMB_GAIN * (self.cfg.session.altitude_m - h))
                    .clamp(CLIMB_MIN_MPS, CLIMB_MAX_MPS);
                let fenced = self.fenced([0.0, 0.0, -climb]);
                let sp = velocity_setpoint(
                    self.cfg.sysid(),
                    now,
                    fenced.as_ref().map_or([0.0, 0.0, -climb], |l| l.v),
                );
                self.send(Dest::Fc, sp);
                self.session.note_setpoint_sent(now);
                self.stats.other_setpoints += 1;
                self.fence_report(now, fenced.as_ref());
            }
            _ => self.stats.stale_ticks += 1,
        }
    }

    /// A formation tick: the law's setpoint, its decisions, arrival and the all-peers-lost
    /// failsafe.
    fn formation(&mut self, now: f64) {
        let tick = self.agent.tick(now);
        for e in self.agent.take_events() {
            let s = e.to_string();
            match &e {
                crate::agent::RepairEvent::Reassigned { moves, .. } => {
                    self.stats.reassignments += 1;
                    self.stats.repairs += u64::from(!moves.is_empty());
                }
                crate::agent::RepairEvent::Disagreement { .. } => self.stats.disagreements += 1,
            }
            if self.cfg.decisions {
                for d in tlog::repair(ms(now), &e) {
                    self.decision(d);
                }
            }
            self.event(MavSeverity::MAV_SEVERITY_NOTICE, s);
        }
        let (out, fenced) = match tick {
            TickResult::Setpoint(mut sp, o) => {
                let fenced = self.fenced([f64::from(sp.vx), f64::from(sp.vy), f64::from(sp.vz)]);
                if let Some(l) = fenced.as_ref().filter(|l| l.cut_mps > 0.0) {
                    (sp.vx, sp.vy, sp.vz) = (l.v[0] as f32, l.v[1] as f32, l.v[2] as f32);
                }
                self.send(Dest::Fc, MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp));
                (Some(o), fenced)
            }
            TickResult::NoOwnState => (None, None),
        };
        if self.cfg.decisions {
            for d in tlog::decisions(ms(now), out.as_ref()) {
                self.decision(d);
            }
        }
        self.fence_report(now, fenced.as_ref());
        let Some(out) = out else {
            self.stats.stale_ticks += 1;
            return;
        };
        self.session.note_setpoint_sent(now);
        self.stats.setpoints += 1;
        self.push_report(now, &out);
        self.adrift_report(now);
        self.sup.last_out = Some(out);
        self.sup.last_fresh_tick = Some(now);
        self.arrival(now, &out);
        // Every peer lost while flying a started formation.
        let lost = self
            .sup
            .last_peer_heard
            .is_none_or(|t| now - t > self.cfg.peer_lost_s);
        if self.agent.started()
            && lost
            && self.cfg.agent.slots.len() > 1
            && !self.sup.all_lost_reported
        {
            self.sup.all_lost_reported = true;
            let action = self.cfg.all_peers_lost;
            self.event(
                MavSeverity::MAV_SEVERITY_WARNING,
                format!("all peers lost: {action:?}"),
            );
            self.session.end_with(now, action);
        }
    }

    /// Arrival: the leader done and the own vehicle within the radius of its slot for
    /// `arrival_hold_s` ends the mission.
    fn arrival(&mut self, now: f64, out: &StepOutput) {
        let own = self.agent.own_state().map(|s| s.kin.pos);
        let arrived = out.leader_done
            && own.is_some_and(|p| (p - out.slot_pos).norm() <= self.cfg.arrival_radius_m);
        match (arrived, self.sup.arrived_since) {
            (true, None) => self.sup.arrived_since = Some(now),
            (true, Some(t))
                if now - t >= self.cfg.arrival_hold_s && !self.sup.arrival_announced =>
            {
                self.sup.arrival_announced = true;
                self.event(MavSeverity::MAV_SEVERITY_INFO, "target reached".into());
                self.session.mission_complete(now);
            }
            (false, _) => self.sup.arrived_since = None,
            _ => {}
        }
    }

    /// Our FC's HOME_POSITION: its home in the mission's local frame (an invalid one is
    /// ignored).
    fn on_home(&mut self, d: &HOME_POSITION_DATA) {
        let valid = (-900_000_000..=900_000_000).contains(&d.latitude)
            && (-1_800_000_000..=1_800_000_000).contains(&d.longitude)
            && !(d.latitude == 0 && d.longitude == 0);
        if !valid {
            return;
        }
        let o = &self.agent.context().mission.origin;
        let ned = o.from_mavlink_int(d.latitude, d.longitude, d.altitude);
        let h = Ne::new(ned[0], ned[1]);
        if h.x.abs() <= 1e5 && h.y.abs() <= 1e5 {
            self.sup.home = Some(h);
        }
    }

    fn send(&mut self, dest: Dest, msg: MavMessage) {
        if let (Dest::Fc, MavMessage::SET_POSITION_TARGET_LOCAL_NED(d)) = (dest, &msg) {
            let t = f64::from(d.time_boot_ms) / 1000.0;
            let v = Ne::new(f64::from(d.vx), f64::from(d.vy));
            self.response.sent(t, v);
            self.agent.note_setpoint(t, v);
            self.sup.last_cmd = Some(([d.vx, d.vy, d.vz], t));
        }
        self.out.push_back(Transmit { dest, msg });
    }

    /// The envelope the safety layer assumes now.
    pub fn braking(&self) -> Braking {
        self.braking
    }

    fn decision(&mut self, msg: MavMessage) {
        self.send(Dest::Log, msg);
    }

    /// An event: a console line, and STATUSTEXT to the FC (a GCS shows it) and the peers.
    /// The peers get its first [`PEER_TEXT_CHUNKS`] chunks only (see there).
    fn event(&mut self, severity: MavSeverity, s: String) {
        for (k, t) in tlog::texts(severity, &s).into_iter().enumerate() {
            self.send(Dest::Fc, t.clone());
            if k < PEER_TEXT_CHUNKS {
                self.send(Dest::Peers, t);
            }
        }
        let warn = (severity as u32) <= (MavSeverity::MAV_SEVERITY_WARNING as u32);
        self.notices.push_back(if warn {
            Notice::Warn(s)
        } else {
            Notice::Info(s)
        });
    }

    // ---- views for drivers, metrics and tests ----

    /// The configuration.
    pub fn config(&self) -> &CompanionConfig {
        &self.cfg
    }
    /// The FC session.
    pub fn session(&self) -> &FcSession {
        &self.session
    }
    /// The agent.
    pub fn agent(&self) -> &Agent {
        &self.agent
    }
    /// The session's phase.
    pub fn phase(&self) -> &Phase {
        self.session.phase()
    }
    /// What was sent.
    pub fn stats(&self) -> CompanionStats {
        self.stats
    }
    /// The mission fence, when there is one.
    pub fn fence(&self) -> Option<&Fence> {
        self.fence.as_ref()
    }
    /// The latest formation step's output (slot, scale, ...).
    pub fn last_output(&self) -> Option<&StepOutput> {
        self.sup.last_out.as_ref()
    }
    /// The agent's picture of the network at `now`.
    pub fn network_view(&self, now: f64) -> NetworkView {
        self.agent.network_view(now)
    }
    /// This vehicle's system id (its FC's).
    pub fn sysid(&self) -> u8 {
        self.cfg.sysid()
    }
    /// This vehicle's identity in the formation.
    pub fn id(&self) -> crate::swarm_id::SwarmId {
        self.cfg.id()
    }
}

impl std::fmt::Debug for Companion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Companion")
            .field("id", &self.cfg.id())
            .field("phase", self.session.phase())
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

#[cfg(test)]
mod tests;
