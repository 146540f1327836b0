//! `cmufc run` configuration: one TOML file per vehicle, validated once at start-up.
//!
//! Unknown keys are errors; every error names the file, the line (for syntax and type
//! errors) and the key. Every key is documented in `docs/config.md`, and a test checks that
//! the document lists every key these types accept.

use cmufc_core::channel::Interferer;
use cmufc_core::fence::{Fence, FenceConfig, MissionShape};
use cmufc_core::formation::{Shape, Topology};
use cmufc_core::geo::{GeoOrigin, ne};
use cmufc_core::mission::{Controller, Mission};
use cmufc_core::params::{ChannelParams, LawParams};
use cmufc_core::sapf::Obstacle;
use cmufc_core::swarm_id::SwarmId;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// The whole file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaemonConfig {
    /// This vehicle's MAVLink system id, [1, 254]; the FC and the companion share it.
    pub sysid: u8,
    /// Its bank of system ids, [0, 3] (docs/deploy.md §7, `cmufc_core::swarm_id`): a
    /// formation of more than 254 vehicles is several MAVLink networks on one radio, told
    /// apart by the companion's component id (191, 194, 195, 196). Default 0. The
    /// vehicle's identity in `mission.vehicles` is 256 x bank + sysid.
    #[serde(default)]
    pub bank: u8,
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
    /// Field log.
    #[serde(default)]
    pub log: LogConfig,
    /// Law parameters (defaults: Table 1 and docs/algorithm.md).
    #[serde(default)]
    pub law: LawParams,
    /// Channel parameters.
    #[serde(default)]
    pub channel: ChannelParams,
    /// The mission geofence (docs/security.md): derived from the mission unless given.
    #[serde(default, skip_serializing_if = "FenceConfig::is_default")]
    pub fence: FenceConfig,
    /// MAVLink 2 signing (docs/security.md). Off unless `key_file` is set; then
    /// `required = false` must say that an unsigned peer link is accepted.
    #[serde(default, skip_serializing_if = "SigningSection::is_off")]
    pub signing: SigningSection,
}

/// `[signing]`: MAVLink 2 signing of the peer link, and optionally the FC link.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SigningSection {
    /// The formation's key file (`cmufc keygen`, mode 0600). Without it signing is off.
    pub key_file: Option<PathBuf>,
    /// Link id in our signatures, [0, 255]. Default: this vehicle's sysid.
    pub link_id: Option<u8>,
    /// Where the latest signing timestamp is kept across restarts. Default:
    /// `signing-timestamp-<sysid>` in `log.dir`.
    pub timestamp_file: Option<PathBuf>,
    /// Sign the FC link too, and drop FC frames without a valid signature (the FC must
    /// hold the same key). Default false.
    pub fc: bool,
    /// The peer link must be signed: without `key_file`, `cmufc check` fails and `cmufc
    /// run` refuses to start. Default true; `false` accepts an unsigned peer link, with a
    /// warning at every start (docs/security.md).
    pub required: bool,
}

impl Default for SigningSection {
    fn default() -> Self {
        Self {
            key_file: None,
            link_id: None,
            timestamp_file: None,
            fc: false,
            required: true,
        }
    }
}

impl SigningSection {
    /// Nothing set: the defaults (the section is then left out when written). Signing is
    /// off then, and required: such a config does not fly.
    pub fn is_off(&self) -> bool {
        *self == Self::default()
    }

    /// A peer link without signing, accepted by `required = false`.
    pub fn unsigned_accepted(&self) -> bool {
        self.key_file.is_none() && !self.required
    }

    /// A peer link without signing that the config does not accept: why, and the fix.
    pub fn refusal(&self) -> Option<String> {
        (self.key_file.is_none() && self.required).then(|| {
            "the peer link is not signed ([signing] key_file not set), and signing.required \
             is true (the default): anyone on the radio network can forge a formation \
             member's frames. Make a formation key (`cmufc keygen --out \
             /etc/cmufc/formation.key`), copy it to every vehicle and set [signing] \
             key_file = \"/etc/cmufc/formation.key\"; or accept the risk with [signing] \
             required = false (docs/security.md)"
                .to_string()
        })
    }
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
    /// Local address on which the vehicle's radio adapter sends its link reports (the
    /// radio's floor and each peer's RSSI; docs/deploy.md). Default: none, and the daemon
    /// measures its radio by sequence numbers only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radio_report_bind: Option<SocketAddr>,
}

impl PeerConfig {
    /// The peer link stays on this machine: it binds a loopback address and sends to
    /// loopback addresses only (a SITL and its daemons on one machine).
    pub fn loopback_only(&self) -> bool {
        self.bind.ip().is_loopback() && self.send_to.iter().all(|a| a.ip().is_loopback())
    }
}

/// `[mission]`: the formation and the route, the same on every vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionConfig {
    /// Geodetic origin of the shared local NED frame.
    pub origin: GeoOrigin,
    /// The formation's vehicles in slot order (this vehicle's included): their system
    /// ids, or above 254 vehicles 256 x bank + system id (`cmufc_core::swarm_id`).
    pub vehicles: Vec<SwarmId>,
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
    /// Where each vehicle takes off, [north, east] metres, in the order of `vehicles`;
    /// they then assemble into the formation at H (docs/algorithm.md §3.23). Empty
    /// (default): each takes off beneath its start slot.
    #[serde(default)]
    pub homes: Vec<[f64; 2]>,
    /// Sense the interference (docs/algorithm.md §3.26): share the radio's floor with the
    /// formation and take R_c from the sources located in the floors, `interferers` being
    /// the prior. Needs link reports (`[peers] radio_report_bind`). Default false.
    #[serde(default)]
    pub sense_interference: bool,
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
    /// Heartbeat rate to the FC, Hz (peers get theirs at `peer_hz`). Default 1. Range [0.2, 10].
    pub heartbeat_hz: f64,
    /// Rate of GLOBAL_POSITION_INT and LOCAL_POSITION_NED requested from the FC, Hz.
    /// Default 50. Range [10, 100].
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
    /// Nothing heard from any formation member for this long: every peer is lost and
    /// `failsafe.all_peers_lost` runs. Default 3.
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
            peer_lost_s: 20.0,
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
    /// Stop and hover in place, without the sticks (ArduPilot: in GUIDED).
    Hold,
    /// Land where it is.
    Land,
    /// The autopilot's loiter mode (ArduPilot LOITER needs the throttle stick at mid).
    Loiter,
}

impl Action {
    /// The session's end action.
    pub fn end_action(self) -> cmufc_core::fc_session::EndAction {
        use cmufc_core::fc_session::EndAction;
        match self {
            Action::Hold => EndAction::Hold,
            Action::Land => EndAction::Land,
            Action::Loiter => EndAction::Loiter,
        }
    }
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

/// `[log]`: the field log (`.tlog` + JSON sidecar per vehicle, see docs/review.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogConfig {
    /// Write the log. Default true.
    pub enabled: bool,
    /// Folder of the log files (created if missing). Default "logs".
    pub dir: PathBuf,
    /// Start a new file after this many MiB. Default 64. Range [1, 4096].
    pub max_file_mb: f64,
}
impl Default for LogConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            dir: PathBuf::from("logs"),
            max_file_mb: 64.0,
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

/// Checks an FC connection string: a form the `mavlink` crate accepts, with an IP
/// `address:port` for UDP and TCP and a `device:baud` for serial. `file:` is refused (it
/// cannot command a vehicle).
fn check_connection(c: &str) -> Result<(), String> {
    mavlink::ConnectionAddress::parse_address(c).map_err(|e| format!("{c:?}: {e}"))?;
    let (proto, rest) = c.split_once(':').unwrap_or((c, ""));
    match proto {
        "udpin" | "udpout" | "udpbcast" | "tcpin" | "tcpout" => rest
            .parse::<SocketAddr>()
            .map(|_| ())
            .map_err(|_| format!("{c:?}: expected {proto}:<ip address>:<port>")),
        "serial" => match rest.rsplit_once(':') {
            Some((dev, baud)) if !dev.is_empty() && baud.parse::<u32>().is_ok_and(|b| b > 0) => {
                Ok(())
            }
            _ => Err(format!("{c:?}: expected serial:<device>:<baud>")),
        },
        _ => Err(format!(
            "{c:?}: {proto}: is not a link to a flight controller"
        )),
    }
}

/// Prefixes a `key: reason` message with the key's line in `text`, when it can be found.
fn with_line(text: &str, m: String) -> String {
    let key = m.split(": ").next().unwrap_or("");
    match cmufc_core::params::locate_key(text, key) {
        Some(line) if !key.contains(' ') => format!("line {line}: {m}"),
        _ => m,
    }
}

impl DaemonConfig {
    /// The signing timestamp file (`signing.timestamp_file`, or its default).
    pub fn signing_timestamp_file(&self) -> PathBuf {
        self.signing.timestamp_file.clone().unwrap_or_else(|| {
            self.log
                .dir
                .join(format!("signing-timestamp-{}", self.sysid))
        })
    }

    /// The link id in our signatures (`signing.link_id`, or the sysid).
    pub fn signing_link_id(&self) -> u8 {
        self.signing.link_id.unwrap_or(self.sysid)
    }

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
            .map_err(|m| ConfigError::Invalid(path.to_path_buf(), with_line(text, m)))?;
        Ok(c)
    }

    fn validate(&self) -> Result<(), String> {
        if self.sysid == 0 || self.sysid == 255 {
            return Err(format!("sysid: {} is reserved; use 1-254", self.sysid));
        }
        if usize::from(self.bank) >= cmufc_core::swarm_id::BANKS {
            return Err(format!("bank: {} is not one of the banks 0-3", self.bank));
        }
        check_connection(&self.fc.connection).map_err(|e| format!("fc.connection: {e}"))?;
        let s = &self.signing;
        if s.key_file.is_none() && (s.fc || s.link_id.is_some() || s.timestamp_file.is_some()) {
            return Err(
                "signing.key_file: needed by the other [signing] keys (signing is off without it)"
                    .into(),
            );
        }
        if s.key_file
            .as_ref()
            .is_some_and(|p| p.as_os_str().is_empty())
        {
            return Err("signing.key_file: empty path".into());
        }
        if self.peers.send_to.is_empty() {
            return Err("peers.send_to: needs at least one address".into());
        }
        let m = &self.mission;
        if !m.vehicles.contains(&self.id()) {
            return Err(format!(
                "mission.vehicles: this vehicle's {} is not in {:?}",
                self.id().address(),
                m.vehicles
            ));
        }
        let mut sorted = m.vehicles.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() != m.vehicles.len() {
            return Err("mission.vehicles: each vehicle once".into());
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
                1.5,
                30.0,
            ),
            (
                "timeouts.own_position_s",
                self.timeouts.own_position_s,
                0.05,
                5.0,
            ),
            (
                "timeouts.peer_extrapolate_s",
                self.timeouts.peer_extrapolate_s,
                0.0,
                5.0,
            ),
            ("timeouts.peer_lost_s", self.timeouts.peer_lost_s, 0.1, 60.0),
            ("timeouts.command_s", self.timeouts.command_s, 0.05, 10.0),
            (
                "timeouts.command_retries",
                f64::from(self.timeouts.command_retries),
                0.0,
                50.0,
            ),
            ("mission.altitude_m", self.mission.altitude_m, 2.0, 1000.0),
            ("log.max_file_mb", self.log.max_file_mb, 1.0, 4096.0),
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
        self.session_config()
            .validate()
            .map_err(|e| format!("FC session: {}: {}", e.key, e.reason))?;
        self.mission().validate().map_err(|e| {
            let key = match e.key.as_str() {
                k if k.starts_with("law.") || k.starts_with("channel.") => k.to_string(),
                k => format!("mission.{k}"),
            };
            format!("{key}: {}", e.reason)
        })?;
        // The fence on the straight route (the companion builds it on the planned one;
        // both start at the start and end at the target).
        let mission = self.mission();
        let extent = cmufc_core::formation::Formation::new(
            mission.shape,
            mission.topology,
            mission.uavs,
            mission.spacing_m,
        )
        .radius();
        Fence::new(
            &self.fence,
            MissionShape {
                route: &[mission.start, mission.target],
                extent_m: extent,
                altitude_m: mission.altitude_m,
            },
        )
        .map(|_| ())
        .map_err(|e| e.to_string())
    }

    /// This vehicle's identity in the formation: its bank and system id.
    pub fn id(&self) -> SwarmId {
        // Both checked by `validate`; a bank out of range falls back to bank 0.
        SwarmId::new(self.bank, self.sysid).unwrap_or(cmufc_core::swarm_id::sysid0(1))
    }

    /// The FC session's configuration.
    pub fn session_config(&self) -> cmufc_core::fc_session::SessionConfig {
        use cmufc_core::fc_session::SessionConfig;
        let mut s = SessionConfig::new(self.sysid, self.mission.altitude_m);
        s.auto_arm = self.fc.auto_arm;
        s.command_timeout_s = self.timeouts.command_s;
        s.command_retries = self.timeouts.command_retries;
        s.arm_retry_window_s = self.timeouts.arm_retry_window_s;
        s.fc_heartbeat_timeout_s = self.timeouts.fc_heartbeat_s;
        s.position_timeout_s = self.timeouts.own_position_s;
        s.position_hz = self.rates.fc_position_hz;
        s.end_action = self.failsafe.mission_end.end_action();
        s
    }

    /// The whole companion's configuration: agent, session and supervisor.
    pub fn companion_config(&self) -> cmufc_core::companion::CompanionConfig {
        let mut c = cmufc_core::companion::CompanionConfig::new(
            self.id(),
            self.mission.vehicles.clone(),
            self.mission.altitude_m,
        );
        c.agent.own_timeout_s = self.timeouts.own_position_s;
        c.agent.extrapolate_max_s = self.timeouts.peer_extrapolate_s;
        c.session = self.session_config();
        c.control_hz = self.rates.control_hz;
        c.peer_hz = self.rates.peer_hz;
        c.heartbeat_hz = self.rates.heartbeat_hz;
        c.peer_lost_s = self.timeouts.peer_lost_s;
        c.all_peers_lost = self.failsafe.all_peers_lost.end_action();
        c.arrival_radius_m = self.mission.arrival_radius_m;
        c.fence = self.fence.clone();
        c.start_warning = self
            .signing
            .key_file
            .is_none()
            .then(|| crate::daemon::UNSIGNED_WARNING.to_string());
        c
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
            homes: m.homes.iter().map(|h| ne(h[0], h[1])).collect(),
            sense_interference: m.sense_interference,
        }
    }
}

#[cfg(test)]
mod tests;
