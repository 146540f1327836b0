//! [`CompanionConfig`]: everything that decides what one companion does, and the errors of a
//! companion that cannot be built.

use super::*;
use crate::swarm_id::SwarmId;

/// Everything that decides what one companion does: the agent's and the session's
/// parameters and the supervisor's. Serialised whole into every field log, so a replay
/// runs the configuration that flew.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CompanionConfig {
    /// The agent (identity, slots, timeouts of its inputs, repair).
    pub agent: AgentConfig,
    /// The FC session (modes, arming, climb target H, end action).
    pub session: SessionConfig,
    /// Control ticks per second, Hz.
    pub control_hz: f64,
    /// Peer broadcasts (position, heartbeat, swarm status, slot) per second, Hz.
    pub peer_hz: f64,
    /// Heartbeats to the FC per second, Hz.
    pub heartbeat_hz: f64,
    /// No frame from any formation peer for this long, while flying a started formation,
    /// ends the mission with `all_peers_lost`, s (default 20: the repair's reconnect
    /// bound, docs/algorithm.md §3.19, so that a vehicle cut off during a repair keeps
    /// following its leader copy while the relay comes back for it).
    pub peer_lost_s: f64,
    /// What the all-peers-lost failsafe does.
    pub all_peers_lost: EndAction,
    /// The formation has arrived when the leader is done and the own vehicle is within
    /// this of its slot, metres.
    pub arrival_radius_m: f64,
    /// ... for this long without a break, s; then the mission ends (`session.end_action`).
    pub arrival_hold_s: f64,
    /// After the own position goes stale, zero-velocity setpoints are sent this long
    /// before the companion stops commanding and leaves the vehicle to the FC's own
    /// setpoint timeout, s.
    pub stale_hold_s: f64,
    /// Build decision records (`TICK`, `SCALE`, `EPOCH`, `RJ_*`, ... and the pass markers
    /// replay needs). Off in sweeps that log nothing: it saves their work only.
    pub decisions: bool,
    /// The mission geofence ([`crate::fence`]): no setpoint leaves it. A log written
    /// before the fence existed has none here, and replays without one, as it flew.
    #[serde(default = "FenceConfig::absent")]
    pub fence: FenceConfig,
    /// A warning the GCS must see at every start (an unsigned peer link): sent as
    /// STATUSTEXT to the FC in the first pass after the FC's first HEARTBEAT (before it,
    /// a reply has nowhere to go on a `udpin` link).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_warning: Option<String>,
    /// Size the safety layer's braking from the vehicle ([`crate::braking`]): the more
    /// conservative of `[law] safety_brake`/`safety_lag_s`, the FC's limits
    /// (`session.read_limits`) and what the vehicle is seen to do. A log written before
    /// this existed has none here, and replays with the `[law]` figures, as it flew.
    #[serde(default)]
    pub learn_braking: bool,
}

impl CompanionConfig {
    /// Defaults for vehicle `id` in a formation whose slots hold `slots`, flying at
    /// `altitude_m` above home.
    pub fn new(id: SwarmId, slots: Vec<SwarmId>, altitude_m: f64) -> Self {
        Self {
            agent: AgentConfig::new(id, slots),
            session: SessionConfig::new(id.sysid(), altitude_m),
            control_hz: 20.0,
            peer_hz: 10.0,
            heartbeat_hz: 1.0,
            peer_lost_s: 20.0,
            all_peers_lost: EndAction::Hold,
            arrival_radius_m: 5.0,
            arrival_hold_s: 3.0,
            stale_hold_s: 1.0,
            decisions: true,
            fence: FenceConfig::default(),
            start_warning: None,
            learn_braking: true,
        }
    }

    /// This vehicle's system id (its FC's).
    pub fn sysid(&self) -> u8 {
        self.agent.id.sysid()
    }

    /// This vehicle's identity in the formation.
    pub fn id(&self) -> SwarmId {
        self.agent.id
    }
}

/// A companion that cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum CompanionError {
    /// The agent refused its configuration.
    #[error(transparent)]
    Agent(#[from] AgentError),
    /// A rate is not a positive finite number.
    #[error("companion config: {0} must be a positive rate, is {1}")]
    Rate(&'static str, f64),
    /// The fence cannot be built.
    #[error(transparent)]
    Fence(#[from] FenceError),
}
