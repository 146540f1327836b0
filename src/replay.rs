//! `cmufc replay LOG`: feed one vehicle's logged inputs back through the agent and the law,
//! and report the largest difference between the recomputed and the logged setpoints.
//!
//! Inputs, in log order: frames from the vehicle's own FC (system = ours, component 1),
//! frames from peers (other systems), `READY` decisions, and `TICK` decisions (one per
//! control tick). The agent's clock is `(t_us - base_us) / 1e6` from the sidecar JSON.

use crate::simlog::Sidecar;
use anyhow::Context;
use cmufc_core::agent::{Agent, AgentConfig, TickResult};
use cmufc_core::law::LawContext;
use cmufc_core::proto::{COMP_AUTOPILOT, DecodeStats, MavMessage};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;

/// Arguments of `cmufc replay`.
#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// A vehicle's `.tlog` (its `.json` sidecar must be beside it).
    pub log: PathBuf,
}

/// What a replay found.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct ReplayReport {
    /// Control ticks replayed.
    pub ticks: u64,
    /// Setpoints compared.
    pub compared: u64,
    /// Largest |recomputed - logged| over vx, vy, vz, m/s.
    pub max_diff: f64,
    /// Ticks where one side produced a setpoint and the other did not.
    pub mismatched_ticks: u64,
    /// Agent time of the first tick that differed, s.
    pub first_diff_at: Option<f64>,
}

fn name_of(d: &mavlink::dialects::ardupilotmega::NAMED_VALUE_FLOAT_DATA) -> String {
    d.name
        .to_str()
        .unwrap_or("")
        .trim_end_matches('\0')
        .to_string()
}

/// Replays `log`.
pub fn replay(log: &Path) -> anyhow::Result<ReplayReport> {
    let side_path = log.with_extension("json");
    let side: Sidecar = serde_json::from_str(
        &std::fs::read_to_string(&side_path)
            .with_context(|| format!("reading the sidecar {}", side_path.display()))?,
    )
    .with_context(|| format!("parsing {}", side_path.display()))?;
    let bytes = std::fs::read(log).with_context(|| format!("reading {}", log.display()))?;
    let mut stats = DecodeStats::default();
    let records = cmufc_core::tlog::read(&bytes, &mut stats);
    let ctx = Arc::new(LawContext::new(&side.mission)?);
    let mut cfg = AgentConfig::new(side.sysid, side.slots.clone());
    cfg.extrapolate_max_s = side.extrapolate_max_s;
    cfg.own_timeout_s = side.own_timeout_s;
    let mut agent = Agent::new(ctx, cfg)?;
    let own = u32::from(side.sysid);
    let mut rep = ReplayReport::default();
    let mut last_sp: Option<(u64, [f32; 3])> = None;
    for r in &records {
        let now = r.t_us.saturating_sub(side.base_us) as f64 / 1e6;
        let h = &r.frame.header;
        if h.system_id == own && h.component_id == COMP_AUTOPILOT {
            agent.handle_fc(now, h, &r.frame.msg);
        } else if h.system_id != own {
            agent.handle_peer(now, h, &r.frame.msg);
        } else {
            match &r.frame.msg {
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => {
                    last_sp = Some((r.t_us, [sp.vx, sp.vy, sp.vz]));
                }
                MavMessage::NAMED_VALUE_FLOAT(d) => match name_of(d).as_str() {
                    "READY" => agent.set_ready(now, d.value > 0.5),
                    "TICK" => {
                        rep.ticks += 1;
                        let logged = last_sp.filter(|(t, _)| *t == r.t_us && d.value > 0.5);
                        match (agent.tick(now), logged) {
                            (TickResult::Setpoint(sp, _), Some((_, v))) => {
                                rep.compared += 1;
                                let diff = [sp.vx - v[0], sp.vy - v[1], sp.vz - v[2]]
                                    .iter()
                                    .fold(0.0f64, |m, x| m.max(f64::from(x.abs())));
                                if diff > 0.0 && rep.first_diff_at.is_none() {
                                    rep.first_diff_at = Some(now);
                                }
                                rep.max_diff = rep.max_diff.max(diff);
                            }
                            (TickResult::NoOwnState, None) => {}
                            _ => rep.mismatched_ticks += 1,
                        }
                    }
                    _ => {}
                },
                _ => {}
            }
        }
    }
    Ok(rep)
}

/// Runs `cmufc replay`.
pub fn run_cmd(a: ReplayArgs) -> anyhow::Result<ExitCode> {
    let rep = replay(&a.log)?;
    println!("replayed {}", a.log.display());
    println!("  control ticks          {}", rep.ticks);
    println!("  setpoints compared     {}", rep.compared);
    println!("  mismatched ticks       {}", rep.mismatched_ticks);
    println!("  max |setpoint diff|    {:e} m/s", rep.max_diff);
    if let Some(t) = rep.first_diff_at {
        println!("  first difference at    {t:.3} s");
    }
    Ok(if rep.max_diff == 0.0 && rep.mismatched_ticks == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
