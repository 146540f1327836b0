//! The lockstep simulator: N vehicles on a virtual clock, each a vehicle model, its FC
//! personality ([`crate::personality`]) and one [`Companion`] (the same code the daemon
//! runs), exchanging encoded MAVLink 2 frames (bytes, as on a real link) through the FC
//! links and the simulated radio.
//!
//! Per physics step (`physics_dt_s`): every vehicle integrates its dynamics toward what its
//! FC demands, and the FC's streams (heartbeat, position, acks) cross to its companion.
//! Every companion whose pass is due runs it (on all cores for large formations); what the
//! passes produced is logged, then delivered in slot order: setpoints and commands to the
//! FC, peer frames across the radio (dropped beyond min(R_c,i, R_c,j), lossy as the SINR
//! margin shrinks, with R_c of every vehicle evaluated from the true positions once per
//! control period). News therefore crosses one radio hop per pass, as between daemons.
//! The metrics are sampled once per control period.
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
//!
//! Signing (`[sim] signing = true`): the radio carries MAVLink 2 signed frames, as the
//! daemons' peer link does (`src/link.rs`). Every companion's peer frames are signed with
//! one formation key ([`SIM_KEY`]; the link id is the vehicle's system id) on a signing
//! clock that is [`SIGNING_BASE_TS`] plus the sim time, and every receiving vehicle checks
//! each frame with its own [`Verifier`] before its companion sees it: a refused frame is
//! counted, never handed on and never logged (the daemon's log holds only what its
//! companion saw), and each companion reads its receiver's counters before each pass
//! (`link_counters`). The forgers have no key: their frames go out unsigned, and a
//! `replay` forger replays the claimed vehicle's genuine signed frames captured from the
//! air `delay_s` earlier. Off, nothing of this runs and the run is the unsigned one, byte
//! for byte.

pub use crate::metrics::{LAMBDA2_DENSE_MAX, LAMBDA2_PERIOD_S, Summary};

/// Formations at least this large tick their agents on all cores (rayon's pool: the
/// `RAYON_NUM_THREADS` environment variable sets its size). Below it a tick is a few
/// microseconds per agent and handing work to threads costs more than it saves; a sweep
/// of small formations parallelises over runs instead.
pub const PARALLEL_MIN_VEHICLES: usize = 24;

use crate::faults::SpoofMode;
use crate::faults::{FaultSpec, Faults};
use crate::metrics::refused_inputs;
use crate::metrics::{FlightMetrics, RepairTally, RunFacts};
use crate::personality::{Autopilot, FcConfig, FlightController};
use crate::scenario::{Resolved, Scenario};
use crate::spatial::Grid;
use crate::spoofer::{Spoofer, Truth};
use crate::vehicle::Vehicle;
use cmufc_core::companion::{Companion, CompanionConfig, CompanionStats, Dest, Link, Transmit};
use cmufc_core::geo::{Ne, ne};
use cmufc_core::law::LawContext;
use cmufc_core::mission::Controller;
use cmufc_core::proto::{self, COMP_AUTOPILOT, MavMessage};
use cmufc_core::signing::AuthStats;
use cmufc_core::swarm_id::SwarmId;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use signing::{RadioSigning, link_counters, sign_into, signing_ts};
pub use signing::{SIGNING_BASE_TS, SIM_KEY};

mod companions;
mod counts;
mod frames;
mod log;
pub use log::{FrameLog, LogLink, NoLog};
mod radio;
mod signing;
use companions::companion_config;
use counts::count_repairs;
pub use counts::silent_list;
use frames::log_boot;
pub use frames::radio_report;
use frames::{Inbox, Seqs, encode_into, fc_frame, fc_to_companion, forged_to, handle_inboxes};
use radio::{Air, Reach};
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

/// A silent vehicle below this height has landed (its FC's Land or Return): it leaves the
/// safety metrics, m.
pub const LANDED_M: f64 = 1.0;

/// What the radio's signature checks and the forgers did in a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkTally {
    /// Forged frames the `spoof` faults sent to their targets (while those were up).
    pub forged_frames: u64,
    /// The receivers' signature checks, summed over the vehicles and their restarts; all
    /// zero with signing off.
    pub auth: AuthStats,
}

/// One row of `trace.csv`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TraceRow {
    /// Sim time, seconds.
    pub t: f64,
    /// The vehicle (`swarm_id`: its system id in a formation of at most 254).
    pub id: SwarmId,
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
    /// Every vehicle's companion configuration, in slot order.
    pub companions: Vec<CompanionConfig>,
    /// The forgers' frames and the signature checks.
    pub link: LinkTally,
}

/// Errors setting up a run.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The mission is invalid.
    #[error(transparent)]
    Law(#[from] cmufc_core::law::LawError),
    /// An agent could not be built.
    #[error(transparent)]
    Companion(#[from] cmufc_core::companion::CompanionError),
}

/// Runs one scenario with one controller. `resolved` comes from [`Scenario::resolve`].
pub fn run(sc: &Scenario, resolved: Resolved) -> Result<SimResult, SimError> {
    run_logged(sc, resolved, &mut NoLog)
}

/// [`run`], sending every frame in and out of every companion to `log`. The companions'
/// clock is `t_us / 1e6` exactly, so a replay from the log reproduces it bit for bit.
///
/// Every vehicle starts on the ground at its spawn point, disarmed, its FC personality
/// ([`crate::personality`], `[sim] autopilot`) beside one [`Companion`]: the same session,
/// supervisor and law as the daemon, over encoded MAVLink, through streams, mode, arming,
/// take-off and the start gate. Faults are timed from the moment every vehicle is at
/// altitude, as in the UDP SITL.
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
    let trace_every = (1.0 / (dt * spec.trace_hz)).round().max(1.0) as u64;
    let alt = m.altitude_m;
    let mut rng = ChaCha8Rng::seed_from_u64(resolved.seed ^ 0x005E_ED0F_7AD1);
    // Fault noise has its own stream, so a run without faults draws the same radio.
    let mut fault_rng = ChaCha8Rng::seed_from_u64(resolved.seed ^ 0x0FA0_17ED);
    let faults = Faults::drawn(&sc.faults, resolved.seed);
    let companions: Vec<CompanionConfig> = (0..n)
        .map(|k| companion_config(sc, &resolved, k, logging))
        .collect();
    let new_companion = |k: usize| Companion::new(ctx.clone(), companions[k].clone());

    let mut vehicles: Vec<Vehicle> = Vec::with_capacity(n);
    let mut fcs: Vec<FlightController> = Vec::with_capacity(n);
    let mut comps: Vec<Companion> = Vec::with_capacity(n);
    let mut seq = vec![Seqs::default(); n];
    let mut buf = Vec::with_capacity(512);
    for k in 0..n {
        let p = resolved.spawn[k];
        vehicles.push(Vehicle::new(
            resolved.ids[k].sysid(),
            [p.x, p.y, 0.0],
            sc.vehicle.for_autopilot(spec.autopilot),
        ));
        let mut fc = match spec.autopilot {
            Autopilot::Px4 => FcConfig::px4(resolved.ids[k].sysid()),
            Autopilot::ArduPilot => FcConfig::ardupilot(resolved.ids[k].sysid()),
        };
        fc.home = [p.x, p.y, 0.0];
        fc.loss_action = sc.vehicle.failsafe;
        fc.set_params(sc.vehicle.fc_params(spec.autopilot));
        fcs.push(FlightController::new(fc));
        comps.push(new_companion(k)?);
        log_boot(log, &mut buf, resolved.ids[k], k, 0);
    }
    let mut rc = vec![f64::INFINITY; n];
    let mut pos: Vec<Ne> = vehicles.iter().map(|v| ne(v.pos[0], v.pos[1])).collect();
    let links = ctx.formation.links().to_vec();
    let fade = spec.radio_fade_margin_db;
    let alpha = m.channel.alpha_uav;

    // Metrics (crate::metrics), one accumulator for the sim, the UDP SITL and review.
    let mut metrics = FlightMetrics::new(m, ctx.route.length());
    let mut tally = RepairTally::new(n);
    let mut counted = vec![CompanionStats::default(); n];
    let (mut sent, mut delivered) = (0u64, 0u64);
    let mut load = crate::radio_load::RadioLoadMeter::new(n);
    let mut trace = Vec::new();
    let mut reached_at = None;
    let mut arrived_at: Vec<Option<f64>> = vec![None; n];
    // The radio's spatial hash, rebuilt every control step.
    let mut radio_grid = Grid::new();
    let mut near: Vec<usize> = Vec::new();
    let mut reach: Vec<(usize, Reach)> = Vec::new();
    let mut bad_frames = 0u64;
    // Faults: vehicles lost for good, daemons down, and the counters of companions that a
    // restart replaced.
    let mut dead = vec![false; n];
    let mut down = vec![false; n];
    // Vehicles whose companion died for good (`companion_dead`), and when: in the air,
    // flown by their FC's failsafe, they leave the mission metrics (`gone`) and stay in
    // the safety ones.
    let mut silent: Vec<Option<f64>> = vec![None; n];
    let mut gone = vec![false; n];
    let (mut fc_flown, mut off_safety) = (vec![false; n], vec![false; n]);
    let mut rejects_before = 0u64;
    let mut alarms_before = (0u64, 0u64);
    // Fault times count from here (every vehicle at 0.8 H), as in the UDP SITL.
    let mut airborne_at: Option<f64> = None;
    let mut out: Vec<Vec<Transmit>> = vec![Vec::new(); n];
    // FC positions forwarded to the radio ([sim] forward_fc): this step's, when the next is
    // due, and the forwarder's sequence, by slot; how many of `out[k]`'s last transmits
    // they are.
    let mut fwd: Vec<Vec<MavMessage>> = vec![Vec::new(); n];
    let mut fwd_next = vec![0.0f64; n];
    let mut fwd_seq = vec![0u8; n];
    let mut n_fwd = vec![0usize; n];
    let mut wire: Vec<u8> = Vec::new();
    let mut spans: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n];
    // This step's decoded frames to companions, and which reached each (`Inbox`).
    let mut step_frames: Vec<proto::Frame> = Vec::new();
    let mut inbox: Vec<Inbox> = vec![Vec::new(); n];
    // Forgers (`spoof` faults), by fault index, with their own random stream and sequence.
    let mut spoofers = vec![Spoofer::default(); sc.faults.len()];
    let mut spoof_rng = ChaCha8Rng::seed_from_u64(resolved.seed ^ 0x5F00_F3D5);
    // The radios' link reports: their own noise stream, so that the radio's loss draws
    // are those of a run without them.
    let mut report_rng = ChaCha8Rng::seed_from_u64(resolved.seed ^ 0x00AD_10C0);
    let report_every = ((crate::world::REPORT_PERIOD_S / spec.physics_dt_s).round() as u64).max(1);
    let mut radio_seq = vec![0u8; n];
    let mut spoof_seq = 0u8;
    let mut forged_frames = 0u64;
    let mut signing = spec.signing.then(|| RadioSigning::new(&resolved.ids));

    let max_steps = (spec.duration_s / dt).ceil() as u64;
    let mut step = 0u64;
    let mut t = 0.0;
    while step < max_steps {
        step += 1;
        let t_us = step * dt_us;
        t = t_us as f64 / 1e6;
        if airborne_at.is_none() && (0..n).all(|k| dead[k] || -vehicles[k].pos[2] > 0.8 * alt) {
            airborne_at = Some(t);
        }
        let ft = airborne_at.map_or(f64::NEG_INFINITY, |t0| t - t0);
        if t_us % 1_000_000 < dt_us {
            log.progress(t, spec.duration_s);
        }
        // Faults that change who flies and who talks.
        for k in 0..n {
            let id = resolved.ids[k];
            if !dead[k] && faults.lost(id, ft) {
                dead[k] = true;
            }
            if silent[k].is_none() && faults.companion_dead(id, ft) {
                silent[k] = Some(t);
            }
            gone[k] = dead[k] || silent[k].is_some();
            let is_down = faults.daemon_down(id, ft);
            if down[k] && !is_down {
                // The daemon starts afresh; its FC flew on meanwhile.
                let old = std::mem::replace(&mut comps[k], new_companion(k)?);
                counted[k] = CompanionStats::default();
                rejects_before += refused_inputs(&old.agent().rejects);
                let st = old.stats();
                alarms_before.0 += st.identity_alarms;
                alarms_before.1 += st.push_holds;
                if let Some(s) = signing.as_mut() {
                    s.restart(k);
                }
                log_boot(log, &mut buf, id, k, t_us);
            }
            down[k] = is_down;
        }
        // Physics, then the FC's streams to its companion.
        for k in 0..n {
            if dead[k] {
                continue;
            }
            let id = resolved.ids[k];
            let msgs = faults.step_vehicle(
                id,
                t,
                ft,
                dt,
                &mut fcs[k],
                &mut vehicles[k],
                &m.origin,
                &mut fault_rng,
            );
            if faults.fc_down(id, ft) {
                continue;
            }
            if sc.sim.forward_fc && t >= fwd_next[k] {
                let gpi = msgs
                    .iter()
                    .find(|m| matches!(m, MavMessage::GLOBAL_POSITION_INT(_)));
                if let Some(m) = gpi {
                    fwd[k].push(m.clone());
                    fwd_next[k] = t + 1.0 / sc.sim.peer_hz;
                }
            }
            if down[k] {
                continue;
            }
            for msg in msgs {
                fc_to_companion(&mut comps[k], &mut seq[k], log, &mut buf, k, t_us, &msg);
            }
        }
        for k in 0..n {
            pos[k] = ne(vehicles[k].pos[0], vehicles[k].pos[1]);
        }
        // Safety metrics on every physics step, over the vehicles not lost and in the air:
        // a silent one (flown by its FC) counts against the others, until it has landed.
        for k in 0..n {
            fc_flown[k] = silent[k].is_some();
            off_safety[k] = dead[k] || (fc_flown[k] && -vehicles[k].pos[2] < LANDED_M);
        }
        metrics.safety_with(&pos, &off_safety, &fc_flown);
        let control_step = step.is_multiple_of(control_every);
        if control_step || step == 1 {
            for k in 0..n {
                rc[k] = resolved.world.comm_range(pos[k]);
            }
            let rc_max = (0..n)
                .filter(|&k| !dead[k])
                .map(|k| rc[k])
                .fold(0.0, f64::max);
            radio_grid.rebuild((0..n).filter(|&k| !dead[k]).map(|k| (k, pos[k])), rc_max);
        }
        if step.is_multiple_of(report_every) {
            // Each radio reports on itself: its floor, and the peers within range of it.
            for k in (0..n).filter(|&k| !dead[k] && !down[k]) {
                let state = (&pos[..], &rc[..], &dead[..]);
                let (h, msg) = radio_report(
                    &resolved,
                    k,
                    state,
                    &mut report_rng,
                    &mut radio_seq[k],
                    &mut buf,
                );
                log.record(k, t_us, LogLink::PeerIn, &buf);
                let _ = comps[k].handle(t, Link::Radio, &h, &msg);
            }
        }
        // The peer link's counters each companion gets before its pass, logged where it
        // gets them (`LK_*` records, as the daemon logs them): a replay hands them over at
        // the same place.
        if let Some(s) = signing.as_mut() {
            for k in 0..n {
                if dead[k] || down[k] || !comps[k].pass_due(t) {
                    continue;
                }
                let c = link_counters(&s.verifiers[k]);
                if log.enabled() {
                    for m in c.records_since(&s.fed[k], (t_us / 1000) as u32) {
                        let (id, comp) = (resolved.ids[k].sysid(), resolved.ids[k].component());
                        encode_into(&mut buf, id, comp, &mut seq[k].decisions, &m);
                        log.record(k, t_us, LogLink::Decision, &buf);
                    }
                }
                s.fed[k] = c;
            }
        }
        // The companions' passes (independent: on all cores for large formations), then
        // what they produced is logged, then delivered, in slot order.
        let due = |(k, c): (usize, &mut Companion)| {
            if dead[k] || down[k] || !c.pass_due(t) {
                return Vec::new();
            }
            if let Some(s) = &signing {
                c.set_link_counters(s.fed[k]);
            }
            c.poll(t);
            while c.poll_notice().is_some() {} // a daemon's console: the texts are in the frames
            std::iter::from_fn(|| c.poll_transmit()).collect()
        };
        if n >= PARALLEL_MIN_VEHICLES {
            comps
                .par_iter_mut()
                .enumerate()
                .map(due)
                .collect_into_vec(&mut out);
        } else {
            out.clear();
            out.extend(comps.iter_mut().enumerate().map(due));
        }
        // The forwarded FC positions go out after the companion's frames, from its FC's
        // component, unsigned and not in the companion's log (the router is not the daemon).
        for k in 0..n {
            n_fwd[k] = fwd[k].len();
            out[k].extend(fwd[k].drain(..).map(|msg| Transmit {
                dest: Dest::Peers,
                msg,
            }));
        }
        // Every frame that leaves a vehicle this step, encoded once, end to end in `wire`;
        // `spans[k]` holds the byte range of each of vehicle k's transmits (empty for log
        // records).
        wire.clear();
        let now_ts = signing_ts(t_us);
        for k in 0..n {
            spans[k].clear();
            let first_fwd = out[k].len() - n_fwd[k];
            for (x, tx) in out[k].iter().enumerate() {
                if x >= first_fwd {
                    let id = resolved.ids[k].sysid();
                    encode_into(&mut buf, id, COMP_AUTOPILOT, &mut fwd_seq[k], &tx.msg);
                    let start = wire.len();
                    wire.extend_from_slice(&buf);
                    spans[k].push((start, wire.len()));
                    continue;
                }
                let (s, link) = match tx.dest {
                    Dest::Fc => (&mut seq[k].to_fc, LogLink::FcOut),
                    Dest::Peers => (&mut seq[k].to_peers, LogLink::PeerOut),
                    Dest::Log => (&mut seq[k].decisions, LogLink::Decision),
                };
                match (tx.dest, signing.as_mut()) {
                    (Dest::Peers, Some(sg)) => {
                        let id = resolved.ids[k];
                        sign_into(&mut buf, &mut sg.signers[k], id, now_ts, s, &tx.msg);
                    }
                    _ => {
                        let id = resolved.ids[k];
                        encode_into(&mut buf, id.sysid(), id.component(), s, &tx.msg);
                    }
                }
                log.record(k, t_us, link, &buf);
                let start = wire.len();
                if tx.dest != Dest::Log {
                    wire.extend_from_slice(&buf);
                }
                spans[k].push((start, wire.len()));
            }
        }
        let loss = faults.packet_loss(ft);
        step_frames.clear();
        let air = Air {
            pos: &pos,
            rc: &rc,
            grid: &radio_grid,
            alpha,
            fade,
        };
        for i in 0..n {
            let id = resolved.ids[i];
            // Who can hear vehicle i this step, and the chance each loses a frame to fading
            // (1: out of range), worked out at its first peer frame.
            let mut reach_of_i = false;
            for (tx, &(a, b)) in std::mem::take(&mut out[i]).into_iter().zip(&spans[i]) {
                let bytes = &wire[a..b];
                match tx.dest {
                    Dest::Log => {}
                    Dest::Fc => {
                        if faults.fc_down(id, ft) {
                            continue;
                        }
                        let Ok((f, _)) = proto::decode(bytes) else {
                            bad_frames += 1;
                            continue;
                        };
                        for reply in fcs[i].handle(t, &f.header, &f.msg) {
                            if !down[i] {
                                let sysid = comps[i].sysid();
                                let s = &mut seq[i];
                                if let Some(f) = fc_frame(sysid, s, log, &mut buf, i, t_us, &reply)
                                {
                                    step_frames.push(f);
                                    inbox[i].push((Link::Fc, step_frames.len() - 1));
                                }
                            }
                        }
                    }
                    Dest::Peers => {
                        // Decoded once; every receiver gets the same frame, as it would
                        // decode the same bytes.
                        let frame = proto::decode(bytes).map(|(f, _)| f).ok();
                        sent += (n - 1) as u64;
                        load.sent_message(
                            i,
                            t,
                            bytes.len(),
                            mavlink::Message::message_name(&tx.msg),
                        );
                        if signing.is_some()
                            && frame
                                .as_ref()
                                .is_some_and(|f| f.header.component_id == id.component())
                        {
                            for (f, sp) in sc.faults.iter().zip(spoofers.iter_mut()) {
                                sp.capture(f, t, id, &tx.msg, bytes);
                            }
                        }
                        let frame = frame.map(|f| {
                            step_frames.push(f);
                            step_frames.len() - 1
                        });
                        // Receivers in slot order (`reach`, below): with packet loss
                        // each draws its loss first, then one within range and in the
                        // fade margin draws its fade.
                        if !reach_of_i {
                            reach_of_i = true;
                            let skip = |j: usize| {
                                dead[j] || down[j] || faults.cut(id, resolved.ids[j], ft)
                            };
                            air.reach(i, loss > 0.0, skip, &mut near, &mut reach);
                        }
                        for &(j, r) in &reach {
                            if loss > 0.0 && fault_rng.random::<f64>() < loss {
                                continue;
                            }
                            match r {
                                Reach::Out => continue,
                                Reach::Fading(p) if rng.random::<f64>() < p => continue,
                                _ => {}
                            }
                            delivered += 1;
                            if let Some(sg) = signing.as_mut()
                                && sg.verifiers[j].verify(bytes, now_ts).is_err()
                            {
                                continue;
                            }
                            log.record(j, t_us, LogLink::PeerIn, bytes);
                            match frame {
                                Some(x) => inbox[j].push((Link::Peers, x)),
                                None => bad_frames += 1,
                            }
                        }
                    }
                }
            }
        }
        let parallel = n >= PARALLEL_MIN_VEHICLES;
        handle_inboxes(&mut comps, &mut inbox, &step_frames, t, parallel);
        // Forged frames, heard by their targets after this step's genuine ones.
        for (i, f) in sc.faults.iter().enumerate() {
            let (
                FaultSpec::Spoof {
                    target,
                    claim,
                    mode,
                    ..
                },
                true,
            ) = (f, f.active(ft))
            else {
                continue;
            };
            let Some(j) = resolved.ids.iter().position(|s| s == target) else {
                continue;
            };
            let truth = Truth {
                t,
                vehicles: &vehicles,
                origin: &m.origin,
                route_length_m: ctx.route.length(),
                ids: &resolved.ids,
            };
            // On a signed network a replay sends the genuine signed bytes it captured;
            // every other forged frame goes out unsigned (the forger has no key).
            if signing.is_some() && *mode == SpoofMode::Replay {
                for bytes in spoofers[i].signed_replays(f, t) {
                    if dead[j] || down[j] {
                        continue;
                    }
                    forged_frames += 1;
                    let v = signing.as_mut().map(|s| &mut s.verifiers[j]);
                    forged_to(&mut comps[j], v, log, j, t_us, &bytes);
                }
                continue;
            }
            for msg in spoofers[i].frames(f, &truth, &mut spoof_rng) {
                if dead[j] || down[j] {
                    continue;
                }
                encode_into(
                    &mut buf,
                    claim.sysid(),
                    claim.component(),
                    &mut spoof_seq,
                    &msg,
                );
                forged_frames += 1;
                let v = signing.as_mut().map(|s| &mut s.verifiers[j]);
                forged_to(&mut comps[j], v, log, j, t_us, &buf);
            }
        }
        if !control_step {
            continue;
        }
        // Formation metrics, from each companion's latest step, and its repair decisions.
        for k in 0..n {
            count_repairs(&mut tally, k, &mut counted[k], comps[k].stats());
            if gone[k] {
                continue;
            }
            if let Some(o) = comps[k].last_output() {
                metrics.scale(o.scale);
                metrics.slot_error(pos[k], o.slot_pos);
            }
        }
        // Connectivity metrics, over the vehicles not lost or silent. Designed links between
        // the slots' current occupants (as the first vehicle still flying sees them) count;
        // a vacant slot's links do not.
        let first_live = (0..n).find(|&k| !gone[k]).unwrap_or(0);
        let occupant = &comps[first_live].agent().assignment().occupant;
        metrics.connectivity(
            t,
            &pos,
            &rc,
            &gone,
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
                    id: resolved.ids[k],
                    north: v.pos[0],
                    east: v.pos[1],
                    vn: v.vel[0],
                    ve: v.vel[1],
                    rc: rc[k],
                    scale: comps[k].last_output().map_or(1.0, |o| o.scale),
                    slot: comps[k].agent().assigned_slot(),
                });
            }
        }
        // Arrival: every leader copy at the end, every UAV within the radius of its slot.
        // Latched per vehicle, as the UDP SITL counts each companion's "target reached":
        // a companion that arrived ends its mission and holds, and may drift out of the
        // radius while a straggler still flies to its slot.
        for k in (0..n).filter(|&k| !gone[k]) {
            let here = comps[k].last_output().is_some_and(|o| {
                o.leader_done && (pos[k] - o.slot_pos).norm() <= m.arrival_radius_m
            });
            if here {
                arrived_at[k].get_or_insert(t);
            }
        }
        let arrived = (0..n).all(|k| gone[k] || arrived_at[k].is_some());
        if arrived {
            reached_at = Some(t);
            break;
        }
    }
    for k in 0..n {
        count_repairs(&mut tally, k, &mut counted[k], comps[k].stats());
    }
    let wall_time_s = wall.elapsed().as_secs_f64();
    let auth = signing
        .as_ref()
        .map(RadioSigning::total)
        .unwrap_or_default();
    let rejected: u64 = rejects_before
        + auth.rejected()
        + comps
            .iter()
            .map(|c| refused_inputs(&c.agent().rejects))
            .sum::<u64>()
        + fcs.iter().map(|f| f.setpoints.rejected()).sum::<u64>()
        + bad_frames;
    let alarms = comps
        .iter()
        .map(Companion::stats)
        .fold(alarms_before, |a, s| {
            (a.0 + s.identity_alarms, a.1 + s.push_holds)
        });
    let mut summary = metrics.summary(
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
            alarms: Some(alarms),
            silent: Some(silent_list(&resolved.ids, &silent)),
        },
        &tally,
    );
    let fits: Vec<_> = comps
        .iter()
        .map(|c| c.agent().radio_map().and_then(|m| m.fit().cloned()))
        .collect();
    summary.localisation = crate::localise::localisation(&resolved.world, &trace, &fits);
    summary.radio_load = load.summary();
    Ok(SimResult {
        summary,
        trace,
        route: ctx.route.points.clone(),
        links,
        resolved,
        companions,
        link: LinkTally {
            forged_frames,
            auth,
        },
    })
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
