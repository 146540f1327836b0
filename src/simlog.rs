//! Per-vehicle `.tlog` files for the lockstep simulator, and the sidecar that lets
//! `cmufc replay` rebuild a vehicle's agent.

use anyhow::Context;
use cmufc_core::mission::Mission;
use cmufc_sitl::sim::{FrameLog, LogLink};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Unix time of the simulator's t = 0, microseconds (2026-01-01T00:00:00Z): sim logs are
/// deterministic and still carry plausible absolute times for pymavlink and MAVExplorer.
pub const SIM_EPOCH_US: u64 = 1_767_225_600_000_000;

/// What `cmufc replay` needs besides the frames: identity, clock base and the mission.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Sidecar {
    /// The vehicle's system id.
    pub sysid: u8,
    /// System ids of the formation, in slot order.
    pub slots: Vec<u8>,
    /// Unix time of the agent clock's zero, microseconds: agent time = (t_us - base_us) / 1e6.
    pub base_us: u64,
    /// Agent bound on peer extrapolation, s.
    pub extrapolate_max_s: f64,
    /// Agent own-state timeout, s.
    pub own_timeout_s: f64,
    /// The mission.
    pub mission: Mission,
}

/// Collects every vehicle's log in memory (deterministic), written at the end.
pub struct MemLogs {
    /// One buffer per slot.
    pub logs: Vec<Vec<u8>>,
}

impl FrameLog for MemLogs {
    fn enabled(&self) -> bool {
        true
    }
    fn record(&mut self, vehicle: usize, t_us: u64, _link: LogLink, frame: &[u8]) {
        if let Some(l) = self.logs.get_mut(vehicle) {
            cmufc_core::tlog::append(l, SIM_EPOCH_US + t_us, frame);
        }
    }
}

impl MemLogs {
    /// Empty logs for `n` vehicles.
    pub fn new(n: usize) -> Self {
        Self {
            logs: vec![Vec::new(); n],
        }
    }

    /// Writes `vehicle-<id>.tlog` and `vehicle-<id>.json` for every vehicle into `dir`.
    pub fn write(&self, dir: &Path, sysids: &[u8], mission: &Mission) -> anyhow::Result<()> {
        for (k, log) in self.logs.iter().enumerate() {
            let id = sysids[k];
            let p = dir.join(format!("vehicle-{id}.tlog"));
            std::fs::write(&p, log).with_context(|| format!("writing {}", p.display()))?;
            let side = Sidecar {
                sysid: id,
                slots: sysids.to_vec(),
                base_us: SIM_EPOCH_US,
                extrapolate_max_s: cmufc_core::agent::AgentConfig::new(id, sysids.to_vec())
                    .extrapolate_max_s,
                own_timeout_s: cmufc_core::agent::AgentConfig::new(id, sysids.to_vec())
                    .own_timeout_s,
                mission: mission.clone(),
            };
            let p = dir.join(format!("vehicle-{id}.json"));
            std::fs::write(&p, serde_json::to_string_pretty(&side)? + "\n")
                .with_context(|| format!("writing {}", p.display()))?;
        }
        Ok(())
    }
}
