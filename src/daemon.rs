//! `cmufc run`: one daemon for one vehicle. It wires the FC link, the peer link, the FC
//! session (modes, arming) and the agent (the law) together on a clock paced by the FC.
//!
//! Time: the daemon's `now` follows the FC's own `time_boot_ms` (continuous, monotonic,
//! offset to start at the daemon's start), extrapolated between messages at the FC clock's
//! measured rate. Beside a sped-up SITL, control and peer rates therefore stay in the
//! vehicle's simulated time; beside a real FC the rate is 1.

use crate::config::DaemonConfig;
use crate::link::{FcLink, PeerLink};
use crate::logfile::TlogFile;
use crate::simlog::Sidecar;
use cmufc_core::agent::{Agent, AgentConfig, Reject, TickResult, VELOCITY_ONLY_MASK};
use cmufc_core::fc_session::{EndAction, Event, FcSession, Phase, Setpoints};
use cmufc_core::law::LawContext;
use cmufc_core::proto::{self, COMP_AUTOPILOT, COMP_ONBOARD, MavHeader, MavMessage};
use mavlink::dialects::ardupilotmega::{
    DEBUG_VECT_DATA, MavFrame, MavSeverity, PositionTargetTypemask,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// After the own position goes stale, zero-velocity setpoints are sent this long before
/// the daemon stops commanding, seconds.
pub const STALE_HOLD_S: f64 = 1.0;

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

/// True when the control tick scheduled at `next` is due at `now` (seconds), with ticks
/// `period` apart; `position` says an own FC position just arrived.
/// The watchdog wakes the control loop at least this often, seconds: the FC session's
/// timeouts and retries are polled then, and without positions the loop waits no longer.
pub const WATCHDOG_MAX_S: f64 = 0.05;

/// How long the watchdog sleeps after a control pass at `now`: until the next control tick
/// would fall due without a position (`next` + the late fraction of `period`), at most
/// [`WATCHDOG_MAX_S`], at least 1 ms; daemon seconds turned into wall seconds at the FC
/// clock's `rate`. While positions come at the control rate it never fires.
fn watchdog_wait(now: f64, next: f64, period: f64, rate: f64) -> Duration {
    let s = (next + WATCHDOG_LATE_FRACTION * period - now) / rate.max(1e-3);
    Duration::from_secs_f64(s.clamp(0.001, WATCHDOG_MAX_S))
}

fn tick_due(now: f64, next: f64, period: f64, position: bool) -> bool {
    if position {
        now >= next - TICK_EARLY_FRACTION * period
    } else {
        now >= next + WATCHDOG_LATE_FRACTION * period
    }
}

/// The daemon's clock, paced by the FC's `time_boot_ms`.
#[derive(Debug, Clone)]
pub struct FcClock {
    start: Instant,
    /// (FC time s, wall instant) of the latest FC timestamp.
    anchor: Option<(f64, Instant)>,
    /// (FC time s, wall instant) at which the rate estimate started.
    first: Option<(f64, Instant)>,
    /// Daemon time minus FC time, s.
    offset: f64,
    /// FC seconds per wall second.
    rate: f64,
    last_now: f64,
}

impl FcClock {
    /// A clock that runs at wall rate until the FC's first timestamp.
    pub fn new(start: Instant) -> Self {
        Self {
            start,
            anchor: None,
            first: None,
            offset: 0.0,
            rate: 1.0,
            last_now: 0.0,
        }
    }

    /// Daemon time at wall instant `at`, seconds. Never goes backwards.
    pub fn now(&mut self, at: Instant) -> f64 {
        let t = match self.anchor {
            None => at.saturating_duration_since(self.start).as_secs_f64(),
            Some((fc, w)) => {
                self.offset + fc + at.saturating_duration_since(w).as_secs_f64() * self.rate
            }
        };
        self.last_now = self.last_now.max(t);
        // Whole microseconds: the field log stores times in µs, and a replay must see the
        // same clock the law saw.
        (self.last_now * 1e6).round() / 1e6
    }

    /// Feeds an FC timestamp (`time_boot_ms` / 1000) that arrived at `at`. A jump ahead of
    /// more than twice the elapsed time (at the measured rate) plus 10 s is ignored: one
    /// corrupted but CRC-valid frame must not throw the clock hours ahead. A real jump
    /// is believed once that much time has passed.
    pub fn on_fc_time(&mut self, fc_s: f64, at: Instant) {
        if !fc_s.is_finite() {
            return;
        }
        if let Some((prev, w)) = self.anchor {
            let wall = at.saturating_duration_since(w).as_secs_f64();
            if fc_s > prev + 10.0 + 2.0 * wall * self.rate.max(1.0) {
                tracing::debug!(fc_s, prev, "implausible FC time jump ignored");
                return;
            }
        }
        let now = self.now(at);
        let reboot = self.anchor.is_some_and(|(prev, _)| fc_s < prev - 1.0);
        if self.anchor.is_none() || reboot {
            self.offset = now - fc_s;
            self.first = Some((fc_s, at));
            self.rate = 1.0;
        } else if let Some((f0, w0)) = self.first {
            let wall = at.saturating_duration_since(w0).as_secs_f64();
            if wall >= 1.0 {
                self.rate = ((fc_s - f0) / wall).clamp(0.05, 100.0);
            }
        }
        self.anchor = Some((fc_s, at));
    }

    /// FC seconds per wall second, as measured.
    pub fn rate(&self) -> f64 {
        self.rate
    }
}

/// Counters reported when the daemon stops.
#[derive(Debug, Default, Clone)]
pub struct Report {
    /// Formation setpoints sent.
    pub setpoints: u64,
    /// Hold or climb setpoints sent.
    pub other_setpoints: u64,
    /// Control ticks without a fresh own state (nothing sent).
    pub stale_ticks: u64,
    /// The final session phase.
    pub phase: String,
    /// What the FC link's decoder saw.
    pub fc_decode: cmufc_core::proto::DecodeStats,
    /// What the peer link's decoder saw.
    pub peer_decode: cmufc_core::proto::DecodeStats,
    /// Inputs the agent rejected at its boundary.
    pub rejects: cmufc_core::agent::Rejects,
    /// Whether the peer link signs and verifies (docs/security.md).
    pub signing: bool,
    /// What the peer link's signature checks decided (zeros with signing off).
    pub peer_auth: cmufc_core::signing::AuthStats,
    /// Records written to the field log.
    pub log_records: u64,
    /// Bytes of log lost to write errors.
    pub log_dropped_bytes: u64,
    /// FC position to formation setpoint latency, and the formation setpoint rate.
    pub timing: crate::latency::SetpointTiming,
}

fn end_action(a: crate::config::Action) -> EndAction {
    match a {
        crate::config::Action::Hold => EndAction::Hold,
        crate::config::Action::Land => EndAction::Land,
    }
}

fn slot_vect(now: f64, o: &cmufc_core::law::StepOutput) -> MavMessage {
    let mut name = [0u8; 10];
    name[..4].copy_from_slice(b"SLOT");
    MavMessage::DEBUG_VECT(DEBUG_VECT_DATA {
        time_usec: (now * 1e6) as u64,
        x: o.slot_pos.x as f32,
        y: o.slot_pos.y as f32,
        z: o.scale as f32,
        name: name.into(),
    })
}

fn velocity(sysid: u8, now: f64, v: [f64; 3]) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: (now * 1000.0) as u32,
        vx: v[0] as f32,
        vy: v[1] as f32,
        vz: v[2] as f32,
        type_mask: PositionTargetTypemask::from_bits_truncate(VELOCITY_ONLY_MASK),
        target_system: sysid,
        target_component: COMP_AUTOPILOT,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        ..Default::default()
    })
}

/// Refusal counters are logged (decisions, and a warning) at most this often, when they
/// changed, s.
pub const REJECTS_EVERY_S: f64 = 1.0;

/// Every refusal counter of the daemon's inputs: the agent's boundary checks, the peer
/// link's signature checks and decoder.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Counters {
    rejects: cmufc_core::agent::Rejects,
    auth: cmufc_core::signing::AuthStats,
    peer_crc: u64,
}

impl Counters {
    fn read(agent: &Agent, peers: &PeerLink) -> Self {
        Self {
            rejects: agent.rejects,
            auth: peers.auth.lock().map(|a| *a).unwrap_or_default(),
            peer_crc: peers.stats.lock().map(|s| s.crc_errors).unwrap_or(0),
        }
    }

    /// (decision name in the field log, name in the log line, count).
    fn named(&self) -> [(&'static str, &'static str, u64); 14] {
        let (r, a) = (&self.rejects, &self.auth);
        [
            ("RJ_VALUE", "bad value", r.bad_value),
            ("RJ_UNKPEER", "unknown peer", r.unknown_peer),
            ("RJ_OWNID", "own id", r.spoofed_own_id),
            ("RJ_STATUS", "bad status", r.bad_status),
            ("RJ_FOREIGN", "foreign fc", r.foreign_fc),
            ("RJ_ORDER", "out of order", r.out_of_order),
            ("RJ_DUP", "duplicate", r.duplicate),
            ("RJ_TIME", "bad time", r.bad_time),
            ("RJ_FLOOD", "flood", r.flood),
            ("RJ_UNSIGND", "unsigned", a.unsigned),
            ("RJ_BADSIG", "bad signature", a.bad_signature),
            ("RJ_REPLAY", "replayed", a.replayed),
            ("RJ_CRC", "crc", self.peer_crc),
            ("SIG_OK", "verified", a.verified),
        ]
    }

    fn decisions(&self, time_boot_ms: u32) -> Vec<MavMessage> {
        self.named()
            .iter()
            .map(|(n, _, v)| cmufc_core::tlog::named(time_boot_ms, n, *v as f64))
            .collect()
    }

    /// The non-zero refusal counters, for the log line.
    fn describe(&self) -> String {
        let parts: Vec<String> = self
            .named()
            .iter()
            .filter(|(n, _, v)| *v > 0 && *n != "SIG_OK")
            .map(|(_, h, v)| format!("{h} {v}"))
            .collect();
        if parts.is_empty() {
            "none".into()
        } else {
            parts.join(", ")
        }
    }
}

/// The daemon's links and its field log: every frame out goes through here, and every
/// frame in and every decision is logged here.
struct Io {
    sysid: u8,
    fc: FcLink,
    peers: PeerLink,
    tlog: Option<TlogFile>,
    base_us: u64,
    buf: Vec<u8>,
}

impl Io {
    fn t_us(&self, now: f64) -> u64 {
        self.base_us + (now * 1e6).round() as u64
    }
    fn log(&mut self, now: f64, header: MavHeader, msg: &MavMessage) {
        let t = self.t_us(now);
        if let Some(l) = self.tlog.as_mut() {
            self.buf.clear();
            proto::encode(header, msg, &mut self.buf);
            l.record(t, &self.buf);
        }
    }
    fn send_fc(&mut self, now: f64, msg: &MavMessage) {
        let h = self.fc.send(self.sysid, COMP_ONBOARD, msg);
        self.log(now, h, msg);
    }
    fn send_peers(&mut self, now: f64, msg: &MavMessage) {
        let t = self.t_us(now);
        let bytes = self.peers.send(self.sysid, COMP_ONBOARD, msg);
        if let Some(l) = self.tlog.as_mut() {
            l.record(t, bytes);
        }
    }
    /// A decision: logged only, never sent.
    fn decision(&mut self, now: f64, msg: &MavMessage) {
        let h = MavHeader {
            system_id: u32::from(self.sysid),
            component_id: COMP_ONBOARD,
            sequence: 0,
        };
        self.log(now, h, msg);
    }
    fn event(&mut self, now: f64, severity: MavSeverity, s: &str) {
        for t in cmufc_core::tlog::texts(severity, s) {
            self.send_fc(now, &t);
            self.send_peers(now, &t);
        }
    }
}

/// Runs the daemon until `shutdown` turns true. The links are opened by the caller.
pub async fn run(
    cfg: DaemonConfig,
    mut fc: FcLink,
    mut peers: PeerLink,
    mut shutdown: watch::Receiver<bool>,
) -> anyhow::Result<Report> {
    let sysid = cfg.sysid;
    let ctx = Arc::new(LawContext::new(&cfg.mission())?);
    if ctx.route_fallback {
        tracing::warn!("no route around the known obstacles: flying the straight line");
    }
    let mut acfg = AgentConfig::new(sysid, cfg.mission.vehicles.clone());
    acfg.own_timeout_s = cfg.timeouts.own_position_s;
    acfg.extrapolate_max_s = cfg.timeouts.peer_extrapolate_s;
    let mut agent = Agent::new(ctx.clone(), acfg)?;
    let scfg = cfg.session_config();
    let mut session = FcSession::new(scfg);
    let base_us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64);
    let tlog = if cfg.log.enabled {
        let side = Sidecar {
            sysid,
            slots: cfg.mission.vehicles.clone(),
            base_us,
            extrapolate_max_s: cfg.timeouts.peer_extrapolate_s,
            own_timeout_s: cfg.timeouts.own_position_s,
            mission: cfg.mission(),
        };
        let stem = format!("vehicle-{sysid}-{}", base_us / 1_000_000);
        match TlogFile::open(
            &cfg.log.dir,
            &stem,
            (cfg.log.max_file_mb * 1024.0 * 1024.0) as u64,
            serde_json::to_string_pretty(&side)? + "\n",
        ) {
            Ok(t) => {
                tracing::info!("field log: {}", t.path().display());
                Some(t)
            }
            Err(e) => {
                tracing::warn!("field log disabled: {e:#}");
                None
            }
        }
    } else {
        None
    };
    let mut fc_rx = fc.take_rx();
    let mut peer_rx = peers.take_rx();
    let mut io = Io {
        sysid,
        fc,
        peers,
        tlog,
        base_us,
        buf: Vec::with_capacity(300),
    };
    let mut was_ready = false;
    let mut clock = FcClock::new(Instant::now());
    let mut report = Report::default();
    let control_dt = 1.0 / cfg.rates.control_hz;
    let peer_dt = 1.0 / cfg.rates.peer_hz;
    let hb_dt = 1.0 / cfg.rates.heartbeat_hz;
    let (mut next_control, mut next_peer, mut next_hb) = (0.0, 0.0, 0.0);
    let mut arrived_since: Option<f64> = None;
    let mut last_peer_heard: Option<f64> = None;
    let mut all_lost_reported = false;
    let mut last_phase = session.phase().clone();
    let mut last_out: Option<cmufc_core::law::StepOutput> = None;
    let mut arrival_announced = false;
    let mut last_fresh_tick: Option<f64> = None;
    // Rescheduled after every control pass (see `watchdog_wait`).
    let watchdog = tokio::time::sleep(Duration::from_secs_f64(WATCHDOG_MAX_S));
    tokio::pin!(watchdog);
    let mut next_rejects = 0.0;
    let mut last_counters = Counters::default();
    tracing::info!(sysid, fc = %cfg.fc.connection, peers = ?cfg.peers.send_to, "daemon started");

    loop {
        let mut control_due = false;
        // When the own FC position that made this control pass due arrived, and when this
        // loop took it.
        let mut position_at = None;
        tokio::select! {
            _ = shutdown.changed() => break,
            Some((f, at)) = fc_rx.recv() => {
                if let MavMessage::GLOBAL_POSITION_INT(d) = &f.msg
                    && f.header.system_id == u32::from(sysid)
                    && f.header.component_id == COMP_AUTOPILOT
                {
                    clock.on_fc_time(f64::from(d.time_boot_ms) / 1000.0, at);
                    control_due = true;
                    position_at = Some((at, Instant::now()));
                }
                let now = clock.now(at);
                io.log(now, f.header, &f.msg);
                session.handle(now, &f.header, &f.msg);
                agent.handle_fc(now, &f.header, &f.msg);
            }
            Some((f, at)) = peer_rx.recv() => {
                let now = clock.now(at);
                // Only the formation's own vehicles count as peers heard (not a GCS).
                if f.header.system_id != u32::from(sysid)
                    && cfg.mission.vehicles.iter().any(|&v| u32::from(v) == f.header.system_id)
                {
                    last_peer_heard = Some(now);
                }
                // A flood is counted, not logged (it would fill the disk); every other
                // frame is, refused or not, so the log shows what arrived.
                if agent.accept_peer(now, &f.header, &f.msg) != Err(Reject::Flood) {
                    io.log(now, f.header, &f.msg);
                }
            }
            _ = &mut watchdog => { control_due = true; }
        }
        if !control_due {
            continue;
        }
        let now = clock.now(Instant::now());
        let (cmds, events) = session.poll(now);
        for m in &cmds {
            io.send_fc(now, m);
        }
        for e in events {
            let (sev, s) = match &e {
                Event::Info(s) => (MavSeverity::MAV_SEVERITY_INFO, s),
                Event::Warn(s) => (MavSeverity::MAV_SEVERITY_WARNING, s),
            };
            match e {
                Event::Info(_) => tracing::info!("{s}"),
                Event::Warn(_) => tracing::warn!("{s}"),
            }
            io.event(now, sev, s);
        }
        if *session.phase() != last_phase {
            tracing::debug!(from = ?last_phase, to = ?session.phase(), clock_rate = clock.rate(), "session phase");
            last_phase = session.phase().clone();
        }
        let flying = matches!(session.phase(), Phase::Flying);
        agent.set_ready(now, flying);
        if flying != was_ready {
            was_ready = flying;
            io.decision(
                now,
                &cmufc_core::tlog::named(
                    (now * 1000.0) as u32,
                    "READY",
                    if flying { 1.0 } else { 0.0 },
                ),
            );
        }

        if tick_due(now, next_control, control_dt, position_at.is_some()) {
            next_control = (next_control + control_dt).max(now);
            match session.setpoints(now) {
                Setpoints::None => {}
                Setpoints::Hold => {
                    io.send_fc(now, &velocity(sysid, now, [0.0; 3]));
                    session.note_setpoint_sent(now);
                    report.other_setpoints += 1;
                }
                Setpoints::Climb => {
                    // The climb rate comes from our altitude: never from a stale one. Without
                    // a fresh position nothing is sent, and the FC's own offboard/GUIDED
                    // timeout stops the climb.
                    let fresh = agent
                        .own_state()
                        .is_some_and(|s| now - s.t <= cfg.timeouts.own_position_s);
                    if let (true, Some(h)) = (fresh, session.relative_alt_m()) {
                        let climb = (0.8 * (cfg.mission.altitude_m - h)).clamp(0.5, 2.5);
                        io.send_fc(now, &velocity(sysid, now, [0.0, 0.0, -climb]));
                        session.note_setpoint_sent(now);
                        report.other_setpoints += 1;
                    } else {
                        report.stale_ticks += 1;
                    }
                }
                Setpoints::Formation => {
                    if session.may_command(now) {
                        let tick = agent.tick(now);
                        for e in agent.take_events() {
                            tracing::info!("{e}");
                            io.event(now, MavSeverity::MAV_SEVERITY_NOTICE, &e.to_string());
                            for d in cmufc_core::tlog::repair((now * 1000.0) as u32, &e) {
                                io.decision(now, &d);
                            }
                        }
                        let out = match &tick {
                            TickResult::Setpoint(_, o) => Some(*o),
                            TickResult::NoOwnState => None,
                        };
                        if let TickResult::Setpoint(sp, _) = tick {
                            io.send_fc(now, &MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp));
                            report.timing.record(position_at, Instant::now());
                        }
                        for d in cmufc_core::tlog::decisions((now * 1000.0) as u32, out.as_ref()) {
                            io.decision(now, &d);
                        }
                        match out {
                            Some(out) => {
                                session.note_setpoint_sent(now);
                                report.setpoints += 1;
                                last_out = Some(out);
                                last_fresh_tick = Some(now);
                                let own = agent.own_state().map(|s| s.kin.pos);
                                let arrived = out.leader_done
                                    && own.is_some_and(|p| {
                                        (p - out.slot_pos).norm() <= cfg.mission.arrival_radius_m
                                    });
                                match (arrived, arrived_since) {
                                    (true, None) => arrived_since = Some(now),
                                    (true, Some(t)) if now - t >= 3.0 && !arrival_announced => {
                                        arrival_announced = true;
                                        tracing::info!("target reached: ending the mission");
                                        io.event(
                                            now,
                                            MavSeverity::MAV_SEVERITY_INFO,
                                            "target reached",
                                        );
                                        session.mission_complete(now);
                                    }
                                    (false, _) => arrived_since = None,
                                    _ => {}
                                }
                                // All peers lost while flying the formation.
                                let lost = last_peer_heard
                                    .is_none_or(|t| now - t > cfg.timeouts.peer_lost_s);
                                if agent.started()
                                    && lost
                                    && cfg.mission.vehicles.len() > 1
                                    && !all_lost_reported
                                {
                                    {
                                        all_lost_reported = true;
                                        let s = format!(
                                            "all peers lost: {:?}",
                                            cfg.failsafe.all_peers_lost
                                        );
                                        tracing::warn!("{s}");
                                        io.event(now, MavSeverity::MAV_SEVERITY_WARNING, &s);
                                        session
                                            .end_with(now, end_action(cfg.failsafe.all_peers_lost));
                                    }
                                }
                            }
                            None => report.stale_ticks += 1,
                        }
                    }
                }
            }
            // Own position stale (the session pauses commanding, or the agent finds
            // no fresh state): brake with zero velocity, which is built from no data,
            // for STALE_HOLD_S; then stop, and the FC's own setpoint timeout takes over.
            let fresh_now = last_fresh_tick == Some(now);
            if !fresh_now
                && matches!(session.phase(), Phase::Flying)
                && last_fresh_tick.is_some_and(|t| now - t <= STALE_HOLD_S)
            {
                io.send_fc(now, &velocity(sysid, now, [0.0; 3]));
                report.other_setpoints += 1;
            }
        }
        if now >= next_peer {
            next_peer = (next_peer + peer_dt).max(now);
            if let Some(m) = agent.peer_position(now) {
                io.send_peers(now, &m);
            }
            io.send_peers(now, &agent.heartbeat(now));
            if let Some(m) = agent.swarm_status(now) {
                io.send_peers(now, &m);
            }
            if let Some(o) = last_out {
                // Our slot and scale, for GCS plots and the SITL's formation-error metric.
                io.send_peers(now, &slot_vect(now, &o));
            }
            for d in cmufc_core::tlog::network(
                (now * 1000.0) as u32,
                &agent.network_view(now),
                &cfg.mission.vehicles,
            ) {
                io.decision(now, &d);
            }
            if now >= next_rejects {
                next_rejects = now + REJECTS_EVERY_S;
                let seen = Counters::read(&agent, &io.peers);
                if seen != last_counters {
                    let w = (now * 1000.0) as u32;
                    for d in seen.decisions(w) {
                        io.decision(now, &d);
                    }
                    // Our own broadcast echo counts as own-id frames all the time: a
                    // warning only when another counter moved.
                    let (mut a, mut b) = (seen, last_counters);
                    (a.auth.verified, b.auth.verified) = (0, 0);
                    (a.rejects.spoofed_own_id, b.rejects.spoofed_own_id) = (0, 0);
                    if a != b {
                        tracing::warn!("inputs refused so far: {}", seen.describe());
                    }
                    last_counters = seen;
                }
            }
            if let Some(l) = io.tlog.as_mut() {
                l.tick();
            }
        }
        if now >= next_hb {
            next_hb = (next_hb + hb_dt).max(now);
            io.send_fc(now, &agent.heartbeat(now));
        }
        watchdog.as_mut().reset(
            tokio::time::Instant::now()
                + watchdog_wait(now, next_control, control_dt, clock.rate()),
        );
    }
    report.phase = format!("{:?}", session.phase());
    if let Ok(s) = io.fc.stats.lock() {
        report.fc_decode = *s;
    }
    if let Ok(s) = io.peers.stats.lock() {
        report.peer_decode = *s;
    }
    if let Some(l) = io.tlog.as_mut() {
        l.flush();
        report.log_records = l.records;
        report.log_dropped_bytes = l.dropped_bytes;
    }
    report.rejects = agent.rejects;
    tracing::info!("control timing: {}", report.timing);
    report.signing = io.peers.signing();
    if let Ok(a) = io.peers.auth.lock() {
        report.peer_auth = *a;
    }
    tracing::info!(?report, "daemon stopped");
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_absurd_fc_time_jump_does_not_move_the_clock() {
        let t0 = Instant::now();
        let mut c = FcClock::new(t0);
        c.on_fc_time(100.0, t0);
        let at = t0 + Duration::from_millis(20);
        c.on_fc_time(100.02, at);
        // 49 days ahead in one frame: ignored.
        c.on_fc_time(4_000_000.0, at + Duration::from_millis(20));
        let now = c.now(at + Duration::from_millis(40));
        assert!(now < 1.0, "{now}");
        // A reboot (backwards) is still followed, and the clock never goes back.
        c.on_fc_time(0.5, at + Duration::from_millis(60));
        assert!(c.now(at + Duration::from_millis(80)) >= now);
    }

    fn strs(v: &[MavMessage]) -> Vec<String> {
        v.iter()
            .map(|m| match m {
                MavMessage::STATUSTEXT(t) => t
                    .text
                    .to_str()
                    .unwrap_or("")
                    .trim_end_matches('\0')
                    .to_string(),
                _ => String::new(),
            })
            .collect()
    }

    #[test]
    fn a_position_makes_its_tick_due_a_hair_early_and_the_watchdog_waits_for_it() {
        // Given ticks every 20 ms and positions at exactly 50 Hz, on whole microseconds.
        let dt = 1.0 / 50.0;
        let mut next = 0.0;
        let mut ticks = 0;
        for k in 0..5_000u32 {
            let now = f64::from(k) * 0.02;
            let now = (now * 1e6).round() / 1e6;
            // When each position arrives, its tick is due, even where the running sum of
            // the schedule has drifted above the position's time.
            assert!(
                tick_due(now, next, dt, true),
                "position {k} at {now} s, tick at {next} s"
            );
            // And the watchdog, a few ms before or after, leaves it to the position.
            assert!(!tick_due(now - 0.004, next, dt, false));
            assert!(!tick_due(now + 0.004, next, dt, false));
            next = (next + dt).max(now);
            ticks += 1;
        }
        assert_eq!(ticks, 5_000);
        // And a position half a period early is not: no extra ticks, the rate holds.
        assert!(!tick_due(0.01, 0.02, dt, true));
        // And without positions the watchdog ticks half a period late.
        assert!(!tick_due(0.029, 0.02, dt, false));
        assert!(tick_due(0.03, 0.02, dt, false));
    }

    #[test]
    fn the_watchdog_sleeps_until_a_late_tick_and_never_longer_than_its_cap() {
        let dt = 0.02;
        let late = WATCHDOG_LATE_FRACTION * dt;
        let close = |a: Duration, b: f64| (a.as_secs_f64() - b).abs() < 1e-6;
        // Given a pass at 1.000 s and the next tick at 1.020 s: 20 ms plus the late margin
        // at FC rate 1.
        assert!(close(watchdog_wait(1.0, 1.02, dt, 1.0), 0.02 + late));
        // Beside a SITL at 5x, a fifth of that.
        assert!(close(
            watchdog_wait(1.0, 1.02, dt, 5.0),
            (0.02 + late) / 5.0
        ));
        // An overdue tick wakes it in 1 ms; a 5 Hz control rate in at most the cap.
        assert_eq!(watchdog_wait(2.0, 1.0, dt, 1.0), Duration::from_millis(1));
        assert_eq!(
            watchdog_wait(1.0, 1.2, 0.2, 1.0),
            Duration::from_secs_f64(WATCHDOG_MAX_S)
        );
    }

    #[test]
    fn long_status_texts_are_split_at_spaces_into_50_byte_chunks() {
        let s = "MAV_CMD_DO_SET_MODE (176) refused: MAV_RESULT_TEMPORARILY_REJECTED (1); retrying in 1 s";
        let t = strs(&cmufc_core::tlog::texts(
            MavSeverity::MAV_SEVERITY_WARNING,
            s,
        ));
        assert!(t.len() >= 2, "{t:?}");
        assert!(t.iter().all(|c| c.len() <= 50), "{t:?}");
        assert!(t[1].starts_with(".."));
        let joined = t.join(" ").replace(" ..", " ");
        assert_eq!(joined, s);
        assert_eq!(
            strs(&cmufc_core::tlog::texts(
                MavSeverity::MAV_SEVERITY_INFO,
                "target reached"
            )),
            ["target reached"]
        );
    }
}
