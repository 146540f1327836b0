//! The lockstep simulator: N agents and N vehicles on a virtual clock, exchanging encoded
//! MAVLink 2 frames (bytes, as on a real link) through the FC links and the simulated radio.
//!
//! Per physics step (`physics_dt_s`): every vehicle integrates its dynamics and streams
//! `GLOBAL_POSITION_INT` to its agent. Every control period: R_c of every vehicle is
//! evaluated from the true positions, the peer frames due this period cross the radio
//! (dropped beyond min(R_c,i, R_c,j), lossy as the SINR margin shrinks), every agent ticks
//! and its setpoint crosses the FC link back, and the metrics are sampled.
//!
//! Deterministic: one seed drives the layout and another, derived one, the radio.
//!
//! Scale (docs/scale.md): the pairwise work visits only nearby vehicles through a uniform
//! grid spatial hash ([`crate::spatial::Grid`]) and keeps its results: the radio offers a
//! frame only to the vehicles within the sender's R_c (a receiver beyond it is beyond
//! min(R_c,i, R_c,j) too) and visits them in slot order, so it draws the same random
//! numbers as a loop over everyone; the l_min metric looks only at pairs closer than
//! max(l_min, the smallest distance so far); the usable-link graph is built from pairs
//! within R_c. Each peer frame is encoded once, crosses as bytes, and is decoded once per
//! sender; every receiver in range gets that decoded frame. lambda_2 (a dense eigenproblem)
//! is computed on every control step up to [`LAMBDA2_DENSE_MAX`] live vehicles, above that
//! once per [`LAMBDA2_PERIOD_S`]; a disconnected graph's lambda_2 is 0 without it.

pub use crate::metrics::{LAMBDA2_DENSE_MAX, LAMBDA2_PERIOD_S, Summary};

/// Formations at least this large tick their agents on all cores (rayon's pool: the
/// `RAYON_NUM_THREADS` environment variable sets its size). Below it a tick is a few
/// microseconds per agent and handing work to threads costs more than it saves; a sweep
/// of small formations parallelises over runs instead.
pub const PARALLEL_MIN_VEHICLES: usize = 24;

use crate::faults::Faults;
use crate::metrics::{FlightMetrics, RepairTally, RunFacts};
use crate::scenario::{Resolved, Scenario};
use crate::spatial::Grid;
use crate::vehicle::Vehicle;
use cmufc_core::agent::{Agent, AgentConfig, RepairEvent, TickResult};
use cmufc_core::geo::{Ne, ne};
use cmufc_core::law::LawContext;
use cmufc_core::mission::Controller;
use cmufc_core::proto::{self, COMP_AUTOPILOT, COMP_ONBOARD, MavHeader, MavMessage};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;
use std::sync::Arc;

/// The formation must regain connectivity within this long of losing it after one fault
/// (`max_reconnect_s`), seconds. Detection takes `lost_timeout_s` (1.5 s) plus the relay of
/// the news (a few 0.1 s peer periods); then the repair UAV crosses at most one designed
/// link: from rest under a_formation = 4 m/s^2, accelerating and braking, a 200 m link (the
/// longest in the bundled scenarios, paper-interference) takes 2 sqrt(200 / 4) = 14.1 s.
/// 1.5 + 0.5 + 14.1 = 16.1 s, rounded up to 20 s for the leader's and the scale's settling.
/// A vehicle pushed away (a `forced_away` fault) adds the time it is held away.
pub const RECONNECT_BOUND_S: f64 = 20.0;

/// One row of `trace.csv`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TraceRow {
    /// Sim time, seconds.
    pub t: f64,
    /// System id.
    pub id: u8,
    /// Position north, metres.
    pub north: f64,
    /// Position east, metres.
    pub east: f64,
    /// Velocity north, m/s.
    pub vn: f64,
    /// Velocity east, m/s.
    pub ve: f64,
    /// R_c at the UAV (Eq. 10), metres.
    pub rc: f64,
    /// Formation scale the UAV's agent uses.
    pub scale: f64,
    /// Assigned slot.
    pub slot: usize,
}

/// Everything a run produced.
#[derive(Debug, Clone)]
pub struct SimResult {
    /// The summary.
    pub summary: Summary,
    /// Trace rows, in time order, vehicles in slot order.
    pub trace: Vec<TraceRow>,
    /// The resolved layout.
    pub resolved: Resolved,
    /// The planned route of the leader.
    pub route: Vec<Ne>,
    /// Designed links (slot pairs).
    pub links: Vec<(usize, usize)>,
}

/// Which link a logged frame crossed, seen from the vehicle whose log it goes into.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogLink {
    /// From the vehicle's FC to its agent.
    FcIn,
    /// From the agent to its FC.
    FcOut,
    /// Delivered to the agent by the radio.
    PeerIn,
    /// Sent by the agent to its peers.
    PeerOut,
    /// The agent's decisions (`NAMED_VALUE_FLOAT`, logged only).
    Decision,
}

/// Where a run's frames go, per vehicle (slot index), with their time in microseconds of
/// simulated time.
pub trait FrameLog {
    /// False to skip the work of building decision records.
    fn enabled(&self) -> bool;
    /// One frame.
    fn record(&mut self, vehicle: usize, t_us: u64, link: LogLink, frame: &[u8]);
}

/// Logs nothing.
pub struct NoLog;
impl FrameLog for NoLog {
    fn enabled(&self) -> bool {
        false
    }
    fn record(&mut self, _: usize, _: u64, _: LogLink, _: &[u8]) {}
}

/// Errors setting up a run.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The mission is invalid.
    #[error(transparent)]
    Law(#[from] cmufc_core::law::LawError),
    /// An agent could not be built.
    #[error(transparent)]
    Agent(#[from] cmufc_core::agent::AgentError),
}

/// Runs one scenario with one controller. `resolved` comes from [`Scenario::resolve`].
pub fn run(sc: &Scenario, resolved: Resolved) -> Result<SimResult, SimError> {
    run_logged(sc, resolved, &mut NoLog)
}

/// [`run`], sending every frame in and out of every agent to `log`. The agents' clock is
/// `t_us / 1e6` exactly, so a replay from the log reproduces it bit for bit.
pub fn run_logged(
    sc: &Scenario,
    resolved: Resolved,
    log: &mut dyn FrameLog,
) -> Result<SimResult, SimError> {
    let wall = std::time::Instant::now();
    let m = &resolved.mission;
    let ctx = Arc::new(LawContext::new(m)?);
    let n = m.uavs;
    let spec = &sc.sim;
    let dt_us = (spec.physics_dt_s * 1e6).round() as u64;
    let dt = dt_us as f64 / 1e6;
    let logging = log.enabled();
    let control_every = (1.0 / (dt * spec.control_hz)).round().max(1.0) as u64;
    let peer_every = (1.0 / (dt * spec.peer_hz)).round().max(1.0) as u64;
    let trace_every = (1.0 / (dt * spec.trace_hz)).round().max(1.0) as u64;
    let alt = m.altitude_m;
    let mut rng = ChaCha8Rng::seed_from_u64(resolved.seed ^ 0x005E_ED0F_7AD1);
    // Fault noise has its own stream, so a run without faults draws the same radio.
    let mut fault_rng = ChaCha8Rng::seed_from_u64(resolved.seed ^ 0x0FA0_17ED);
    let faults = Faults(sc.faults.clone());
    let new_agent = |k: usize, t: f64| -> Result<Agent, SimError> {
        let mut a = Agent::new(
            ctx.clone(),
            AgentConfig::new(resolved.sysids[k], resolved.sysids.clone()),
        )?;
        // The simulated vehicles start in the air at H: ready at once.
        a.set_ready(t, true);
        Ok(a)
    };

    let mut vehicles: Vec<Vehicle> = (0..n)
        .map(|k| {
            let p = resolved.spawn[k];
            Vehicle::new(resolved.sysids[k], [p.x, p.y, -alt], sc.vehicle.clone())
        })
        .collect();
    let mut agents = Vec::with_capacity(n);
    for k in 0..n {
        let a = new_agent(k, 0.0)?;
        if logging {
            let mut b = Vec::new();
            let mut seq = 0u8;
            let ready = cmufc_core::tlog::named(0, "READY", 1.0);
            encode_into(&mut b, resolved.sysids[k], COMP_ONBOARD, &mut seq, &ready);
            log.record(k, 0, LogLink::Decision, &b);
        }
        agents.push(a);
    }
    let mut seq_fc = vec![0u8; n];
    let mut seq_peer = vec![0u8; n];
    let mut seq_sp = vec![0u8; n];
    let mut buf = Vec::with_capacity(512);
    let mut rc = vec![f64::INFINITY; n];
    let links = ctx.formation.links().to_vec();
    let fade = spec.radio_fade_margin_db;
    let alpha = m.channel.alpha_uav;

    // Metrics (crate::metrics). Every agent starts at scale 1.
    let mut metrics = FlightMetrics::new(m, ctx.route.length());
    metrics.scale(1.0);
    let mut tally = RepairTally::new(n);
    let mut phys_pos = vec![Ne::zeros(); n];
    let (mut sent, mut delivered) = (0u64, 0u64);
    let mut trace = Vec::new();
    let mut slot_pos = vec![Ne::zeros(); n];
    let mut scales = vec![1.0; n];
    let mut done = vec![false; n];
    let mut reached_at = None;
    // The radio's spatial hash, rebuilt every control step.
    let mut radio_grid = Grid::new();
    let mut near: Vec<usize> = Vec::new();
    let mut bad_frames = 0u64;
    // Faults: vehicles lost for good, daemons down, and the refusals of agents that a
    // restart replaced.
    let mut dead = vec![false; n];
    let mut down = vec![false; n];
    let mut rejects_before = 0u64;

    let max_steps = (spec.duration_s / dt).ceil() as u64;
    let mut step = 0u64;
    let mut t = 0.0;
    while step < max_steps {
        step += 1;
        let t_us = step * dt_us;
        t = t_us as f64 / 1e6;
        // Faults that change who flies and who talks.
        for k in 0..n {
            let id = resolved.sysids[k];
            if !dead[k] && faults.lost(id, t) {
                dead[k] = true;
            }
            vehicles[k].push = faults.push(id, t);
            let is_down = faults.daemon_down(id, t);
            if down[k] && !is_down {
                // The daemon starts afresh.
                let old = std::mem::replace(&mut agents[k], new_agent(k, t)?);
                rejects_before += rejects_of(&old);
            }
            down[k] = is_down;
        }
        // Physics, then the FC's position stream to its agent.
        for k in 0..n {
            if dead[k] {
                continue;
            }
            vehicles[k].step(t, dt);
            let id = resolved.sysids[k];
            if down[k] || faults.fc_down(id, t) {
                continue;
            }
            let sigma = faults.gps_sigma(id, t);
            let error = if sigma > 0.0 {
                [
                    crate::faults::standard_normal(&mut fault_rng) * sigma,
                    crate::faults::standard_normal(&mut fault_rng) * sigma,
                ]
            } else {
                [0.0, 0.0]
            };
            let gpi = vehicles[k].global_position_offset(t, &m.origin, error);
            encode_into(
                &mut buf,
                vehicles[k].sysid,
                COMP_AUTOPILOT,
                &mut seq_fc[k],
                &gpi,
            );
            log.record(k, t_us, LogLink::FcIn, &buf);
            match proto::decode(&buf) {
                Ok((f, _)) => agents[k].handle_fc(t, &f.header, &f.msg),
                Err(_) => bad_frames += 1,
            }
        }
        // Safety metrics on every physics step, over the vehicles not lost.
        for (p, v) in phys_pos.iter_mut().zip(&vehicles) {
            *p = ne(v.pos[0], v.pos[1]);
        }
        metrics.safety(&phys_pos, &dead);
        if !step.is_multiple_of(control_every) {
            continue;
        }
        let pos: Vec<Ne> = vehicles.iter().map(|v| ne(v.pos[0], v.pos[1])).collect();
        for k in 0..n {
            rc[k] = ctx.comm_range(pos[k]);
        }
        let rc_max = (0..n)
            .filter(|&k| !dead[k])
            .map(|k| rc[k])
            .fold(0.0, f64::max);
        radio_grid.rebuild((0..n).filter(|&k| !dead[k]).map(|k| (k, pos[k])), rc_max);
        // Peer radio: frames due this period, from every agent to every other.
        if step.is_multiple_of(peer_every) {
            if logging {
                for i in 0..n {
                    if dead[i] || down[i] {
                        continue;
                    }
                    let view = agents[i].network_view(t);
                    log_decisions(
                        log,
                        &mut buf,
                        agents[i].sysid(),
                        &mut seq_sp[i],
                        i,
                        t_us,
                        cmufc_core::tlog::network((t * 1000.0) as u32, &view, &resolved.sysids),
                    );
                }
            }
            let loss = faults.packet_loss(t);
            for i in 0..n {
                if dead[i] || down[i] {
                    continue;
                }
                let mut frames = Vec::new();
                if let Some(msg) = agents[i].peer_position(t) {
                    frames.push(msg);
                }
                // Heartbeats go to the peers at the peer rate: they carry readiness.
                frames.push(agents[i].heartbeat(t));
                // The swarm status carries news of everyone, the assignment and the leader.
                if let Some(msg) = agents[i].swarm_status(t) {
                    frames.push(msg);
                }
                for msg in frames {
                    encode_into(
                        &mut buf,
                        agents[i].sysid(),
                        COMP_ONBOARD,
                        &mut seq_peer[i],
                        &msg,
                    );
                    log.record(i, t_us, LogLink::PeerOut, &buf);
                    // Decoded once; every receiver gets the same frame, as it would decode
                    // the same bytes.
                    let frame = proto::decode(&buf).map(|(f, _)| f).ok();
                    sent += (n - 1) as u64;
                    // Receivers in slot order. With packet loss every other vehicle draws
                    // its loss first, as before; without it only those within R_c,i can
                    // receive.
                    near.clear();
                    if loss > 0.0 {
                        near.extend(0..n);
                    } else {
                        radio_grid.for_each_near(pos[i], rc[i], |j| near.push(j));
                        near.sort_unstable();
                    }
                    for &j in &near {
                        if j == i {
                            continue;
                        }
                        if dead[j]
                            || down[j]
                            || faults.cut(resolved.sysids[i], resolved.sysids[j], t)
                            || (loss > 0.0 && fault_rng.random::<f64>() < loss)
                        {
                            continue;
                        }
                        let d = (pos[i] - pos[j]).norm();
                        let range = rc[i].min(rc[j]);
                        if d > range {
                            continue;
                        }
                        // SINR margin over the threshold, dB: 10 alpha log10(range / d).
                        let margin = 10.0 * alpha * (range / d.max(1e-3)).log10();
                        if margin < fade {
                            let p_loss = 0.5 * (1.0 - margin / fade);
                            if rng.random::<f64>() < p_loss {
                                continue;
                            }
                        }
                        delivered += 1;
                        log.record(j, t_us, LogLink::PeerIn, &buf);
                        match &frame {
                            Some(f) => agents[j].handle_peer(t, &f.header, &f.msg),
                            None => bad_frames += 1,
                        }
                    }
                }
            }
        }
        // Control: every agent ticks (independently: on all cores for large formations,
        // with the same result), then its setpoint crosses the FC link, in slot order.
        let tick_one = |(k, a): (usize, &mut Agent)| {
            (!dead[k] && !down[k]).then(|| (a.tick(t), a.take_events()))
        };
        let ticks: Vec<_> = if n >= PARALLEL_MIN_VEHICLES {
            agents.par_iter_mut().enumerate().map(tick_one).collect()
        } else {
            agents.iter_mut().enumerate().map(tick_one).collect()
        };
        for (k, tick) in ticks.into_iter().enumerate() {
            let Some((tick, events)) = tick else {
                continue;
            };
            for e in &events {
                match e {
                    RepairEvent::Reassigned { moves, .. } => tally.reassigned(k, !moves.is_empty()),
                    RepairEvent::Disagreement { .. } => tally.disagreed(k),
                }
            }
            if logging {
                for e in &events {
                    log_decisions(
                        log,
                        &mut buf,
                        agents[k].sysid(),
                        &mut seq_sp[k],
                        k,
                        t_us,
                        repair_records((t * 1000.0) as u32, e),
                    );
                }
            }
            let fc_up = !faults.fc_down(resolved.sysids[k], t);
            if let TickResult::Setpoint(sp, out) = tick {
                let msg = MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp);
                encode_into(
                    &mut buf,
                    agents[k].sysid(),
                    COMP_ONBOARD,
                    &mut seq_sp[k],
                    &msg,
                );
                if fc_up {
                    log.record(k, t_us, LogLink::FcOut, &buf);
                    match proto::decode(&buf) {
                        Ok((f, _)) => vehicles[k].handle(t, &f.msg),
                        Err(_) => bad_frames += 1,
                    }
                }
                slot_pos[k] = out.slot_pos;
                scales[k] = out.scale;
                done[k] = out.leader_done;
                metrics.scale(out.scale);
                metrics.slot_error(pos[k], out.slot_pos);
                if logging {
                    log_decisions(
                        log,
                        &mut buf,
                        agents[k].sysid(),
                        &mut seq_sp[k],
                        k,
                        t_us,
                        cmufc_core::tlog::decisions((t * 1000.0) as u32, Some(&out)),
                    );
                }
            } else if logging {
                log_decisions(
                    log,
                    &mut buf,
                    agents[k].sysid(),
                    &mut seq_sp[k],
                    k,
                    t_us,
                    cmufc_core::tlog::decisions((t * 1000.0) as u32, None),
                );
            }
        }
        // Connectivity metrics, over the vehicles not lost. Designed links between the
        // slots' current occupants (as the first vehicle still flying sees them) count; a
        // vacant slot's links do not.
        let first_live = (0..n).find(|&k| !dead[k]).unwrap_or(0);
        let occupant = &agents[first_live].assignment().occupant;
        metrics.connectivity(
            t,
            &pos,
            &rc,
            &dead,
            links
                .iter()
                .filter_map(|&(a, b)| Some((occupant[a]?, occupant[b]?))),
        );
        if step.is_multiple_of(trace_every) {
            for k in 0..n {
                if dead[k] {
                    continue;
                }
                let v = &vehicles[k];
                trace.push(TraceRow {
                    t,
                    id: v.sysid,
                    north: v.pos[0],
                    east: v.pos[1],
                    vn: v.vel[0],
                    ve: v.vel[1],
                    rc: rc[k],
                    scale: scales[k],
                    slot: agents[k].assigned_slot(),
                });
            }
        }
        // Arrival: every leader copy at the end, every UAV within the radius of its slot.
        let arrived = (0..n)
            .all(|k| dead[k] || (done[k] && (pos[k] - slot_pos[k]).norm() <= m.arrival_radius_m));
        if arrived {
            reached_at = Some(t);
            break;
        }
    }
    let wall_time_s = wall.elapsed().as_secs_f64();
    let rejected: u64 = rejects_before
        + agents.iter().map(rejects_of).sum::<u64>()
        + vehicles.iter().map(|v| v.rejected_setpoints).sum::<u64>()
        + bad_frames;
    let summary = metrics.summary(
        RunFacts {
            scenario: sc.name.clone(),
            seed: Some(resolved.seed),
            uavs: n,
            sim_time_s: t,
            wall_time_s,
            time_to_target_s: reached_at,
            lost_vehicles: Some(dead.iter().filter(|&&d| d).count()),
            radio_frames: (sent, delivered),
            rejected_inputs: Some(rejected),
        },
        &tally,
    );
    Ok(SimResult {
        summary,
        trace,
        route: ctx.route.points.clone(),
        links,
        resolved,
    })
}

/// The agent's refusals that count in `rejected_inputs`: every reason but the own-id
/// echo ([`crate::metrics::refused_inputs`]).
fn rejects_of(a: &Agent) -> u64 {
    crate::metrics::refused_inputs(&a.rejects)
}

/// A repair event as log records: the values of [`cmufc_core::tlog::repair`] and the
/// event as `STATUSTEXT`, as the daemon logs and announces it.
fn repair_records(time_boot_ms: u32, e: &cmufc_core::agent::RepairEvent) -> Vec<MavMessage> {
    let mut v = cmufc_core::tlog::repair(time_boot_ms, e);
    v.extend(cmufc_core::tlog::texts(
        mavlink::dialects::ardupilotmega::MavSeverity::MAV_SEVERITY_NOTICE,
        &e.to_string(),
    ));
    v
}

/// Logs decision frames (`NAMED_VALUE_FLOAT`s, never sent) of vehicle `k` at `t_us`.
fn log_decisions(
    log: &mut dyn FrameLog,
    buf: &mut Vec<u8>,
    sysid: u8,
    seq: &mut u8,
    k: usize,
    t_us: u64,
    msgs: Vec<MavMessage>,
) {
    for d in msgs {
        encode_into(buf, sysid, COMP_ONBOARD, seq, &d);
        log.record(k, t_us, LogLink::Decision, buf);
    }
}

/// Replaces `buf` with one MAVLink 2 frame of `msg` from (`sysid`, `comp`), and advances
/// that sender's sequence number.
fn encode_into(buf: &mut Vec<u8>, sysid: u8, comp: u8, seq: &mut u8, msg: &MavMessage) {
    buf.clear();
    let h = MavHeader {
        system_id: u32::from(sysid),
        component_id: comp,
        sequence: *seq,
    };
    *seq = seq.wrapping_add(1);
    proto::encode(h, msg, buf);
}

/// Convenience: load nothing, resolve `sc` with `seed` for `controller`, and run it.
pub fn run_scenario(
    sc: &Scenario,
    seed: u64,
    controller: Controller,
    path: &std::path::Path,
) -> Result<SimResult, Box<dyn std::error::Error + Send + Sync>> {
    let r = sc.resolve(seed, controller, path)?;
    Ok(run(sc, r)?)
}
