//! Per-vehicle `.tlog` files for the lockstep simulator, and the sidecar that lets
//! `cmufc replay` rebuild a vehicle's agent.

use anyhow::Context;
use cmufc_core::companion::CompanionConfig;
use cmufc_core::mission::Mission;
use cmufc_core::swarm_id::SwarmId;
use cmufc_sitl::sim::{FrameLog, LogLink};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Unix time of the simulator's t = 0, microseconds (2026-01-01T00:00:00Z): sim logs are
/// deterministic and still carry plausible absolute times for pymavlink and MAVExplorer.
pub const SIM_EPOCH_US: u64 = 1_767_225_600_000_000;

/// The sidecar's format. 2: the whole companion configuration, the code version and pass
/// markers in the log (1, before: the agent's two timeouts only, no passes).
pub const LOG_FORMAT: u32 = 2;

/// The code that wrote a log: the package version and the git revision it was built from.
pub fn code_version() -> String {
    format!("{} ({})", env!("CARGO_PKG_VERSION"), env!("CMUFC_GIT_REV"))
}

/// What `cmufc replay` needs besides the frames: the format, the code, the clock base,
/// and the complete configuration of the companion that flew.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sidecar {
    /// [`LOG_FORMAT`] of the writer.
    pub format: u32,
    /// [`code_version`] of the writer.
    pub version: String,
    /// The vehicle's system id.
    pub sysid: u8,
    /// The formation's vehicles, in slot order (`swarm_id`: 256 x bank + system id; the
    /// system ids alone in a formation of at most 254).
    pub slots: Vec<SwarmId>,
    /// Unix time of the companion clock's zero, microseconds: companion time =
    /// (t_us - base_us) / 1e6.
    pub base_us: u64,
    /// The companion's whole configuration (agent, FC session, supervisor).
    pub companion: CompanionConfig,
    /// The mission.
    pub mission: Mission,
    /// The scenario seed of a simulated run (absent in a daemon's log).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
}

impl Sidecar {
    /// The vehicle's identity in the formation.
    pub fn id(&self) -> SwarmId {
        self.companion.agent.id
    }

    /// The sidecar of a companion configured by `companion`, flying `mission`, whose clock
    /// starts at `base_us`.
    pub fn new(base_us: u64, companion: CompanionConfig, mission: Mission) -> Self {
        Self {
            format: LOG_FORMAT,
            version: code_version(),
            sysid: companion.sysid(),
            slots: companion.agent.slots.clone(),
            base_us,
            companion,
            mission,
            seed: None,
        }
    }
}

/// Collects the vehicles' logs in memory (deterministic), written at the end.
pub struct MemLogs {
    /// One buffer per slot, `None` for a vehicle whose log is not kept.
    pub logs: Vec<Option<Vec<u8>>>,
}

impl FrameLog for MemLogs {
    fn enabled(&self) -> bool {
        self.logs.iter().any(Option::is_some)
    }
    fn record(&mut self, vehicle: usize, t_us: u64, _link: LogLink, frame: &[u8]) {
        if let Some(Some(l)) = self.logs.get_mut(vehicle) {
            cmufc_core::tlog::append(l, SIM_EPOCH_US + t_us, frame);
        }
    }
}

impl MemLogs {
    /// Empty logs, by slot: kept where `keep` is true.
    pub fn new(keep: Vec<bool>) -> Self {
        Self {
            logs: keep.into_iter().map(|k| k.then(Vec::new)).collect(),
        }
    }

    /// Writes `vehicle-<id>.tlog` and `vehicle-<id>.json` of every vehicle kept into `dir`.
    pub fn write(
        &self,
        dir: &Path,
        ids: &[SwarmId],
        configs: &[CompanionConfig],
        mission: &Mission,
        seed: u64,
    ) -> anyhow::Result<()> {
        for (k, log) in self.logs.iter().enumerate() {
            let Some(log) = log else { continue };
            let id = ids[k];
            let p = dir.join(format!("vehicle-{id}.tlog"));
            std::fs::write(&p, log).with_context(|| format!("writing {}", p.display()))?;
            let mut side = Sidecar::new(SIM_EPOCH_US, configs[k].clone(), mission.clone());
            side.seed = Some(seed);
            let p = dir.join(format!("vehicle-{id}.json"));
            std::fs::write(&p, serde_json::to_string_pretty(&side)? + "\n")
                .with_context(|| format!("writing {}", p.display()))?;
        }
        Ok(())
    }
}
