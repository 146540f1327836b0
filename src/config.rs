//! `cmufc run` configuration: one TOML file per vehicle, validated once at start-up.
//!
//! Unknown keys are errors; every error names the file, the line (for syntax and type
//! errors) and the key. Every key is documented in `docs/config.md`, and a test checks that
//! the document lists every key these types accept.

use cmufc_core::channel::Interferer;
use cmufc_core::formation::{Shape, Topology};
use cmufc_core::geo::{GeoOrigin, ne};
use cmufc_core::mission::{Controller, Mission};
use cmufc_core::params::{ChannelParams, LawParams};
use cmufc_core::sapf::Obstacle;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// The whole file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaemonConfig {
    /// This vehicle's MAVLink system id, [1, 254]; the FC and the companion share it.
    pub sysid: u8,
    /// Link to the flight controller.
    pub fc: FcConfig,
    /// Link to the other vehicles' daemons.
    pub peers: PeerConfig,
    /// What the formation flies.
    pub mission: MissionConfig,
    /// Rates.
    #[serde(default)]
    pub rates: Rates,
    /// Timeouts.
    #[serde(default)]
    pub timeouts: Timeouts,
    /// Failsafe actions.
    #[serde(default)]
    pub failsafe: Failsafe,
    /// Law parameters (defaults: Table 1 and docs/algorithm.md).
    #[serde(default)]
    pub law: LawParams,
    /// Channel parameters.
    #[serde(default)]
    pub channel: ChannelParams,
}

/// `[fc]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FcConfig {
    /// A `mavlink` connection string: `serial:/dev/ttyAMA0:921600`, `udpin:0.0.0.0:14540`,
    /// `udpout:127.0.0.1:14580`, `tcpout:127.0.0.1:5760`, `tcpin:0.0.0.0:5760`,
    /// `udpbcast:192.168.1.255:14550`.
    pub connection: String,
    /// Arm and take off on our own once the FC is ready. Default false: the pilot arms.
    #[serde(default)]
    pub auto_arm: bool,
}

/// `[peers]`: UDP to the other daemons (mesh radio network, or the SITL's radio hub).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PeerConfig {
    /// Local address to receive peer traffic on, e.g. `0.0.0.0:14600`.
    pub bind: SocketAddr,
    /// Where to send our frames: a broadcast address, a multicast group, or a unicast list.
    pub send_to: Vec<SocketAddr>,
    /// Allow sending to broadcast addresses (SO_BROADCAST). Default false.
    #[serde(default)]
    pub broadcast: bool,
}

/// `[mission]`: the formation and the route, the same on every vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionConfig {
    /// Geodetic origin of the shared local NED frame.
    pub origin: GeoOrigin,
    /// System ids of the formation's vehicles in slot order (this vehicle's included).
    pub vehicles: Vec<u8>,
    /// Formation shape: "v", "line" or "wedge".
    #[serde(default = "default_shape")]
    pub shape: Shape,
    /// Designed topology: "string", "ring", "tree" or "star".
    #[serde(default = "default_topology")]
    pub topology: Topology,
    /// Nominal neighbour spacing, metres.
    pub spacing_m: f64,
    /// Smallest spacing adaptive scaling may use, metres (>= law.l_min).
    pub min_spacing_m: f64,
    /// Flight altitude H above the origin, metres.
    pub altitude_m: f64,
    /// Start of the formation centre [north, east], metres.
    pub start: [f64; 2],
    /// Target of the formation centre [north, east], metres.
    pub target: [f64; 2],
    /// Arrival radius around each final slot, metres. Default 10.
    #[serde(default = "default_arrival")]
    pub arrival_radius_m: f64,
    /// "cmufc" (default) or "apf".
    #[serde(default = "default_controller")]
    pub controller: Controller,
    /// Known obstacles.
    #[serde(default)]
    pub obstacles: Vec<ObstacleConfig>,
    /// Known ground interferers.
    #[serde(default)]
    pub interferers: Vec<InterfererConfig>,
}
fn default_shape() -> Shape {
    Shape::V
}
fn default_topology() -> Topology {
    Topology::Tree
}
fn default_arrival() -> f64 {
    10.0
}
fn default_controller() -> Controller {
    Controller::Cmufc
}

/// One `[[mission.obstacles]]` disc.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleConfig {
    /// Centre north, metres.
    pub north_m: f64,
    /// Centre east, metres.
    pub east_m: f64,
    /// Radius, metres.
    pub radius_m: f64,
}

/// One `[[mission.interferers]]` ground source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InterfererConfig {
    /// North, metres.
    pub north_m: f64,
    /// East, metres.
    pub east_m: f64,
    /// Transmit power, dBm.
    pub power_dbm: f64,
}

/// `[rates]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Rates {
    /// Control (setpoint) rate, Hz, in the FC's time. Default 20. Range [5, 100].
    pub control_hz: f64,
    /// Peer position rate, Hz. Default 10. Range [1, 50].
    pub peer_hz: f64,
    /// Heartbeat rate to the FC and the peers, Hz. Default 1. Range [0.2, 10].
    pub heartbeat_hz: f64,
    /// Position stream requested from the FC, Hz. Default 50. Range [10, 100].
    pub fc_position_hz: f64,
}
impl Default for Rates {
    fn default() -> Self {
        Self {
            control_hz: 20.0,
            peer_hz: 10.0,
            heartbeat_hz: 1.0,
            fc_position_hz: 50.0,
        }
    }
}

/// `[timeouts]`, seconds (of the FC's clock where the daemon paces from it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Timeouts {
    /// No FC heartbeat for this long: the FC link is lost. Default 3.
    pub fc_heartbeat_s: f64,
    /// Own position older than this is stale: no setpoint is computed from it. Default 0.3.
    pub own_position_s: f64,
    /// A peer state is extrapolated at most this long, then its links are unused. Default 0.5.
    pub peer_extrapolate_s: f64,
    /// A peer not heard for this long is lost. Default 3.
    pub peer_lost_s: f64,
    /// COMMAND_ACK wait before a retry. Default 1.
    pub command_s: f64,
    /// Retries of a command before giving up. Default 5.
    pub command_retries: u32,
    /// ArduPilot refuses to arm until its EKF has a position (tens of seconds): keep retrying
    /// this long. Default 90.
    pub arm_retry_window_s: f64,
}
impl Default for Timeouts {
    fn default() -> Self {
        Self {
            fc_heartbeat_s: 3.0,
            own_position_s: 0.3,
            peer_extrapolate_s: 0.5,
            peer_lost_s: 3.0,
            command_s: 1.0,
            command_retries: 5,
            arm_retry_window_s: 90.0,
        }
    }
}

/// What to do when.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Action {
    /// Stop and hover in place.
    Hold,
    /// Land where it is.
    Land,
}

/// `[failsafe]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Failsafe {
    /// Every peer lost while flying the formation: "hold" (default) or "land".
    pub all_peers_lost: Action,
    /// At the end of the mission: "hold" (default) or "land".
    pub mission_end: Action,
}
impl Default for Failsafe {
    fn default() -> Self {
        Self {
            all_peers_lost: Action::Hold,
            mission_end: Action::Hold,
        }
    }
}

/// A configuration error: the file, and what is wrong where.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Cannot read the file.
    #[error("{0}: cannot read")]
    Io(PathBuf, #[source] std::io::Error),
    /// Syntax, unknown key, wrong type (the message has the line, column and key).
    #[error("{0}: {1}")]
    Parse(PathBuf, String),
    /// A value out of range.
    #[error("{0}: {1}")]
    Invalid(PathBuf, String),
}

impl DaemonConfig {
    /// Reads and validates a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text =
            std::fs::read_to_string(path).map_err(|e| ConfigError::Io(path.to_path_buf(), e))?;
        Self::parse(&text, path)
    }

    /// Parses and validates text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let c: DaemonConfig = toml::from_str(text)
            .map_err(|e| ConfigError::Parse(path.to_path_buf(), e.to_string().trim_end().into()))?;
        c.validate()
            .map_err(|m| ConfigError::Invalid(path.to_path_buf(), m))?;
        Ok(c)
    }

    fn validate(&self) -> Result<(), String> {
        if self.sysid == 0 || self.sysid == 255 {
            return Err(format!("sysid: {} is reserved; use 1-254", self.sysid));
        }
        mavlink::ConnectionAddress::parse_address(&self.fc.connection)
            .map_err(|e| format!("fc.connection: {:?}: {e}", self.fc.connection))?;
        if self.peers.send_to.is_empty() {
            return Err("peers.send_to: needs at least one address".into());
        }
        let m = &self.mission;
        if !m.vehicles.contains(&self.sysid) {
            return Err(format!(
                "mission.vehicles: this vehicle's sysid {} is not in {:?}",
                self.sysid, m.vehicles
            ));
        }
        let mut sorted = m.vehicles.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() != m.vehicles.len() || sorted.contains(&0) || sorted.contains(&255) {
            return Err("mission.vehicles: system ids must be unique, 1-254".into());
        }
        let r = &self.rates;
        for (k, v, lo, hi) in [
            ("rates.control_hz", r.control_hz, 5.0, 100.0),
            ("rates.peer_hz", r.peer_hz, 1.0, 50.0),
            ("rates.heartbeat_hz", r.heartbeat_hz, 0.2, 10.0),
            ("rates.fc_position_hz", r.fc_position_hz, 10.0, 100.0),
            (
                "timeouts.fc_heartbeat_s",
                self.timeouts.fc_heartbeat_s,
                0.5,
                60.0,
            ),
            (
                "timeouts.own_position_s",
                self.timeouts.own_position_s,
                0.02,
                5.0,
            ),
            (
                "timeouts.peer_extrapolate_s",
                self.timeouts.peer_extrapolate_s,
                0.0,
                5.0,
            ),
            ("timeouts.peer_lost_s", self.timeouts.peer_lost_s, 0.1, 60.0),
            ("timeouts.command_s", self.timeouts.command_s, 0.05, 30.0),
            (
                "timeouts.arm_retry_window_s",
                self.timeouts.arm_retry_window_s,
                1.0,
                600.0,
            ),
        ] {
            if !(v.is_finite() && v >= lo && v <= hi) {
                return Err(format!("{k}: {v} is outside the valid range [{lo}, {hi}]"));
            }
        }
        self.mission().validate().map_err(|e| {
            let key = match e.key.as_str() {
                k if k.starts_with("law.") || k.starts_with("channel.") => k.to_string(),
                k => format!("mission.{k}"),
            };
            format!("{key}: {}", e.reason)
        })
    }

    /// The law's mission.
    pub fn mission(&self) -> Mission {
        let m = &self.mission;
        Mission {
            origin: m.origin,
            altitude_m: m.altitude_m,
            start: ne(m.start[0], m.start[1]),
            target: ne(m.target[0], m.target[1]),
            uavs: m.vehicles.len(),
            shape: m.shape,
            topology: m.topology,
            spacing_m: m.spacing_m,
            min_spacing_m: m.min_spacing_m,
            obstacles: m
                .obstacles
                .iter()
                .map(|o| Obstacle {
                    center: ne(o.north_m, o.east_m),
                    radius: o.radius_m,
                })
                .collect(),
            interferers: m
                .interferers
                .iter()
                .map(|i| Interferer {
                    pos: ne(i.north_m, i.east_m),
                    power_dbm: i.power_dbm,
                })
                .collect(),
            arrival_radius_m: m.arrival_radius_m,
            controller: m.controller,
            law: self.law.clone(),
            channel: self.channel.clone(),
        }
    }
}
