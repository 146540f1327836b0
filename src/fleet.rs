//! A formation's daemon configs as the SITL's world (`cmufc sitl --configs DIR`,
//! `cmufc launch --configs DIR`): the files that fly the real vehicles, with only their
//! connection strings and log folder changed, drive the SITL.
//!
//! From the configs: the vehicles and their slots (`mission.vehicles`), the origin, each
//! vehicle's start (its slot of the nominal formation at `mission.start`, facing the
//! target), the obstacles and interferers, the law and the channel; each vehicle's
//! endpoint from its `fc.connection`, and the radio hub from `peers.send_to`. The SITL's
//! world is exactly the mission's: no obstacle or interferer the vehicles do not know of
//! (a scenario file with `cmufc launch SCENARIO` tests those). What the configs do not
//! carry takes the scenario defaults (`docs/scenarios.md`): the airframe (`[vehicle]`), the
//! radio's fade margin and the time limit (`[sim]`, 600 s).
//!
//! Every check names the file, the line and the key, like the daemon's own.

use crate::config::{ConfigError, DaemonConfig};
use crate::endpoint::Endpoint;
use cmufc_core::formation::Formation;
use cmufc_core::geo::Ne;
use cmufc_core::swarm_id::SwarmId;
use cmufc_sitl::scenario::{
    Homes, InterfererSpec, ObstacleSpec, Resolved, Sample, Scenario, SimSpec, SwarmSpec,
    VehicleSpec,
};
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// One vehicle's config file.
#[derive(Debug, Clone)]
pub struct Member {
    /// The file, for errors.
    pub path: PathBuf,
    /// Its text, to find the line of a key.
    pub text: String,
    /// The parsed, validated config.
    pub cfg: DaemonConfig,
}

impl Member {
    /// Reads and validates one file.
    pub fn load(path: &Path) -> Result<Self, FleetError> {
        let text =
            std::fs::read_to_string(path).map_err(|e| ConfigError::Io(path.to_path_buf(), e))?;
        let cfg = DaemonConfig::parse(&text, path)?;
        Ok(Self {
            path: path.to_path_buf(),
            text,
            cfg,
        })
    }

    /// `file: line N: key: reason` (the line when the key is in the file).
    fn error(&self, key: &str, reason: impl std::fmt::Display) -> FleetError {
        let p = self.path.display();
        FleetError::Invalid(match cmufc_core::params::locate_key(&self.text, key) {
            Some(l) => format!("{p}: line {l}: {key}: {reason}"),
            None => format!("{p}: {key}: {reason}"),
        })
    }
}

/// Why a folder of configs cannot drive the SITL.
#[derive(Debug, thiserror::Error)]
pub enum FleetError {
    /// The folder cannot be listed.
    #[error("{0}: cannot read the folder")]
    Dir(PathBuf, #[source] std::io::Error),
    /// One file does not load (its own file, line and key).
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The files do not make one formation, or cannot be served by the SITL.
    #[error("{0}")]
    Invalid(String),
}

/// The configs of one formation, validated together.
#[derive(Debug, Clone)]
pub struct Fleet {
    /// The folder (names the run).
    pub dir: PathBuf,
    /// One per vehicle, in slot order (`mission.vehicles`).
    pub members: Vec<Member>,
    /// The SITL side of each member's FC link, in slot order.
    pub endpoints: Vec<Endpoint>,
    /// The radio hub every daemon sends its peer frames to (`peers.send_to`).
    pub hub: SocketAddr,
    /// Where each member's radio reports go (`peers.radio_report_bind`), in slot order:
    /// the SITL's radio reports there as a field radio adapter would.
    pub reports: Vec<Option<SocketAddr>>,
}

/// The first dotted key where `a` and `b` differ (`mission.spacing_m`,
/// `mission.interferers[1].power_dbm`), or None when they are equal.
fn first_difference(key: &str, a: &toml::Value, b: &toml::Value) -> Option<String> {
    use toml::Value::{Array, Table};
    match (a, b) {
        (Table(x), Table(y)) => x.keys().chain(y.keys()).find_map(|k| {
            let sub = format!("{key}.{k}");
            match (x.get(k), y.get(k)) {
                (Some(p), Some(q)) => first_difference(&sub, p, q),
                _ => Some(sub),
            }
        }),
        (Array(x), Array(y)) if x.len() == y.len() && x.iter().all(toml::Value::is_table) => x
            .iter()
            .zip(y)
            .enumerate()
            .find_map(|(i, (p, q))| first_difference(&format!("{key}[{i}]"), p, q)),
        _ => (a != b).then(|| key.to_string()),
    }
}

/// A folder's name as a scenario name (letters, digits, '-', '_').
fn run_name(dir: &Path) -> String {
    let raw = dir
        .canonicalize()
        .ok()
        .and_then(|d| d.file_name().map(|n| n.to_string_lossy().into_owned()))
        .unwrap_or_default();
    let name: String = raw
        .chars()
        .map(|c| match c.is_ascii_alphanumeric() || "-_".contains(c) {
            true => c,
            false => '-',
        })
        .collect();
    if name.is_empty() {
        "configs".into()
    } else {
        name
    }
}

impl Fleet {
    /// Loads every `*.toml` in `dir` (one per vehicle) and checks them together.
    pub fn load(dir: &Path) -> Result<Self, FleetError> {
        let entries = std::fs::read_dir(dir).map_err(|e| FleetError::Dir(dir.to_path_buf(), e))?;
        let mut paths: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "toml"))
            .collect();
        paths.sort();
        let members = paths
            .iter()
            .map(|p| Member::load(p))
            .collect::<Result<Vec<_>, _>>()?;
        Self::new(dir, members)
    }

    /// Checks that `members` make one formation the SITL can serve: one config per
    /// `mission.vehicles` id; the same `[mission]`, `[law]` and `[channel]` in every file;
    /// FC links the SITL can serve (UDP or TCP, one per vehicle); one radio hub that every
    /// daemon sends to; a peer port of its own for every daemon.
    pub fn new(dir: &Path, mut members: Vec<Member>) -> Result<Self, FleetError> {
        let d = dir.display();
        let Some(first) = members.first().cloned() else {
            return Err(FleetError::Invalid(format!(
                "{d}: no vehicle configs (*.toml) in the folder"
            )));
        };
        let value = |m: &Member, part: &str| -> toml::Value {
            let v = toml::Value::try_from(&m.cfg).unwrap_or(toml::Value::Boolean(false));
            v.get(part).cloned().unwrap_or(toml::Value::Boolean(false))
        };
        let mut by_id: BTreeMap<SwarmId, &Member> = BTreeMap::new();
        for m in &members {
            if let Some(other) = by_id.insert(m.cfg.id(), m) {
                let why = format!(
                    "{} is also the sysid of {}",
                    m.cfg
                        .id()
                        .address()
                        .to_string()
                        .trim_start_matches("sysid "),
                    other.path.display()
                );
                return Err(m.error("sysid", why));
            }
            for part in ["mission", "law", "channel"] {
                if let Some(key) = first_difference(part, &value(&first, part), &value(m, part)) {
                    let why = format!(
                        "differs from {}: every vehicle of a formation flies the same [{part}]",
                        first.path.display()
                    );
                    return Err(m.error(&key, why));
                }
            }
        }
        let vehicles = &first.cfg.mission.vehicles;
        for v in vehicles {
            if !by_id.contains_key(v) {
                return Err(first.error(
                    "mission.vehicles",
                    format!("vehicle {v} has no config in {d} (no file with sysid = {v})"),
                ));
            }
        }
        // Slot order; every member's sysid is in the list (the config's own check).
        members.sort_by_key(|m| vehicles.iter().position(|&v| v == m.cfg.id()));

        let hub = match first.cfg.peers.send_to.as_slice() {
            [h] if !h.ip().is_unspecified() => *h,
            _ => {
                return Err(first.error(
                    "peers.send_to",
                    "the SITL's radio hub is one address that every daemon sends to (e.g. [\"127.0.0.1:14600\"])",
                ));
            }
        };
        let mut endpoints = Vec::new();
        let mut fc_ports: BTreeMap<SocketAddr, &Member> = BTreeMap::new();
        let mut peer_ports: BTreeMap<u16, &Member> = BTreeMap::new();
        let mut reports = Vec::new();
        for m in &members {
            let e = Endpoint::for_connection(&m.cfg.fc.connection)
                .map_err(|why| m.error("fc.connection", why))?;
            if let Some(other) = fc_ports.insert(e.sitl_addr(), m) {
                let why = format!("the same SITL endpoint as {}", other.path.display());
                return Err(m.error("fc.connection", why));
            }
            endpoints.push(e);
            if m.cfg.peers.send_to != [hub] {
                let why = format!(
                    "{:?}: every daemon must send to the one radio hub, {hub} (as {} does)",
                    m.cfg.peers.send_to,
                    first.path.display()
                );
                return Err(m.error("peers.send_to", why));
            }
            let bind = m.cfg.peers.bind;
            if bind.port() == hub.port() {
                let why = format!("{bind}: the radio hub's port; each daemon needs its own");
                return Err(m.error("peers.bind", why));
            }
            if let Some(other) = peer_ports.insert(bind.port(), m) {
                let why = format!(
                    "{bind}: port {} is also {}'s; on one machine each daemon needs its own",
                    bind.port(),
                    other.path.display()
                );
                return Err(m.error("peers.bind", why));
            }
            reports.push(m.cfg.peers.radio_report_bind);
        }
        // A report port is a daemon's own: not the hub's, nor another daemon's peer or
        // report port.
        for (m, r) in members.iter().zip(&reports) {
            let Some(r) = r else { continue };
            let taken = r.port() == hub.port()
                || peer_ports.contains_key(&r.port())
                || reports
                    .iter()
                    .flatten()
                    .filter(|o| o.port() == r.port())
                    .count()
                    > 1;
            if taken {
                let why = format!(
                    "{r}: port {} is also the radio hub's or another daemon's peer or report port",
                    r.port()
                );
                return Err(m.error("peers.radio_report_bind", why));
            }
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            members,
            endpoints,
            hub,
            reports,
        })
    }

    /// The formation's mission config (the same in every file).
    fn mission(&self) -> &crate::config::MissionConfig {
        &self.members[0].cfg.mission
    }

    /// The SITL's scenario for this fleet: the configs' mission, and the defaults for what
    /// configs do not carry ([vehicle], [sim]; `duration_s` if given). The SITL takes its
    /// name, [vehicle] and [sim] from it; the layout is [`Fleet::resolved`].
    pub fn scenario(&self, duration_s: Option<f64>) -> Scenario {
        let m = self.mission();
        let c = &self.members[0].cfg;
        let fixed = Sample::Fixed;
        Scenario {
            name: run_name(&self.dir),
            description: format!("the daemon configs in {}", self.dir.display()),
            seed: 0,
            origin: m.origin,
            swarm: SwarmSpec {
                uavs: m.vehicles.len(),
                shape: m.shape,
                topology: m.topology,
                spacing_m: m.spacing_m,
                min_spacing_m: m.min_spacing_m,
                altitude_m: m.altitude_m,
                start: m.start,
                target: m.target,
                arrival_radius_m: m.arrival_radius_m,
                first_sysid: m.vehicles[0].sysid(),
                start_jitter_m: 0.0,
                homes: if m.homes.is_empty() {
                    Homes::default()
                } else {
                    Homes::Points(m.homes.clone())
                },
                home_spacing_m: 20.0,
            },
            obstacles: m
                .obstacles
                .iter()
                .map(|o| ObstacleSpec {
                    count: 1,
                    north_m: fixed(o.north_m),
                    east_m: fixed(o.east_m),
                    radius_m: fixed(o.radius_m),
                })
                .collect(),
            interferers: m
                .interferers
                .iter()
                .map(|i| InterfererSpec {
                    count: 1,
                    north_m: fixed(i.north_m),
                    east_m: fixed(i.east_m),
                    power_dbm: fixed(i.power_dbm),
                    known: true,
                    mission_power_dbm: None,
                })
                .collect(),
            world: cmufc_sitl::world::WorldSpec::default(),
            law: c.law.clone(),
            channel: c.channel.clone(),
            vehicle: VehicleSpec::default(),
            sim: SimSpec {
                duration_s: duration_s.unwrap_or(SimSpec::default().duration_s),
                ..SimSpec::default()
            },
            // The field has no injected faults.
            faults: Vec::new(),
        }
    }

    /// The layout: the mission as the daemons fly it, and each vehicle on the ground in its
    /// slot of the nominal formation (scale 1) at `mission.start`, facing the target.
    pub fn resolved(&self, seed: u64) -> Resolved {
        let c = &self.members[0].cfg;
        let mission = c.mission();
        let f = Formation::new(
            mission.shape,
            mission.topology,
            mission.uavs,
            mission.spacing_m,
        );
        let d = mission.target - mission.start;
        let heading0 = d.y.atan2(d.x);
        let spawn: Vec<Ne> = if mission.homes.is_empty() {
            (0..mission.uavs)
                .map(|k| mission.start + f.slot_offset_ne(k, 1.0, heading0))
                .collect()
        } else {
            mission.homes.clone()
        };
        Resolved {
            world: cmufc_sitl::world::World::of_mission(&mission),
            mission,
            spawn,
            ids: c.mission.vehicles.clone(),
            seed,
        }
    }
}

/// `connection` with its port moved by `offset`.
fn shift_connection(connection: &str, offset: u16) -> Result<String, String> {
    let (proto, addr) = connection
        .split_once(':')
        .ok_or_else(|| format!("{connection:?}: no address"))?;
    let a: SocketAddr = addr
        .parse()
        .map_err(|_| format!("{connection:?}: no IP address and port to shift"))?;
    Ok(format!("{proto}:{}", shift(a, offset)?))
}

fn shift(a: SocketAddr, offset: u16) -> Result<SocketAddr, String> {
    let port = a
        .port()
        .checked_add(offset)
        .ok_or_else(|| format!("{a}: port + {offset} is above 65535"))?;
    Ok(SocketAddr::new(a.ip(), port))
}

/// The copy of `m`'s config that `cmufc launch` runs: every port of `fc.connection`,
/// `peers.bind`, `peers.send_to` and `peers.radio_report_bind` moved by `port_offset`, and the field log in `log_dir`.
/// Nothing else changes.
pub fn launch_copy(
    m: &Member,
    port_offset: u16,
    log_dir: &Path,
) -> Result<DaemonConfig, FleetError> {
    let mut c = m.cfg.clone();
    c.fc.connection =
        shift_connection(&c.fc.connection, port_offset).map_err(|e| m.error("fc.connection", e))?;
    c.peers.bind = shift(c.peers.bind, port_offset).map_err(|e| m.error("peers.bind", e))?;
    c.peers.send_to = c
        .peers
        .send_to
        .iter()
        .map(|&a| shift(a, port_offset))
        .collect::<Result<_, _>>()
        .map_err(|e| m.error("peers.send_to", e))?;
    c.peers.radio_report_bind = c
        .peers
        .radio_report_bind
        .map(|a| shift(a, port_offset))
        .transpose()
        .map_err(|e| m.error("peers.radio_report_bind", e))?;
    c.log.dir = log_dir.to_path_buf();
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo() -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
    }

    /// The committed SITL copies of the field files, with `edit` applied to vehicle `k`'s
    /// text.
    fn members(k: u8, edit: impl Fn(&str) -> String) -> Vec<Member> {
        let dir = repo().join("config/sitl/field-5");
        (1..=5u8)
            .map(|i| {
                let path = dir.join(format!("vehicle-{i}.toml"));
                let mut text = std::fs::read_to_string(&path).unwrap();
                if i == k {
                    text = edit(&text);
                }
                let cfg = DaemonConfig::parse(&text, &path).unwrap_or_else(|e| panic!("{e}"));
                Member { path, text, cfg }
            })
            .collect()
    }

    fn error(k: u8, from: &str, to: &str) -> String {
        let m = members(k, |t| {
            assert!(t.contains(from), "{from:?}");
            t.replacen(from, to, 1)
        });
        Fleet::new(Path::new("field-5"), m).unwrap_err().to_string()
    }

    #[test]
    fn the_field_copies_make_one_formation_in_slot_order() {
        let f = Fleet::load(&repo().join("config/sitl/field-5")).unwrap();
        let ids: Vec<u8> = f.members.iter().map(|m| m.cfg.sysid).collect();
        assert_eq!(ids, [1, 2, 3, 4, 5]);
        assert_eq!(f.hub, "127.0.0.1:14600".parse().unwrap());
        assert_eq!(
            f.endpoints[2],
            Endpoint::Udp {
                bind: "127.0.0.1:14582".parse().unwrap(),
                to: Some("127.0.0.1:14542".parse().unwrap()),
            }
        );
        let sc = f.scenario(None);
        assert_eq!(sc.name, "field-5");
        assert_eq!(sc.sim.duration_s, 600.0);
        // The field mission is paper-interference with seed 1: the same layout, the same
        // start positions (slot k of the nominal V around the start, facing the target).
        let r = f.resolved(1);
        let path = repo().join("config/scenarios/paper-interference.toml");
        let p = Scenario::load(&path)
            .unwrap()
            .resolve(1, cmufc_core::mission::Controller::Cmufc, &path)
            .unwrap();
        assert_eq!(r.ids, p.ids);
        assert_eq!(r.mission.interferers, p.mission.interferers);
        assert_eq!(r.mission.obstacles, p.mission.obstacles);
        for (a, b) in r.spawn.iter().zip(&p.spawn) {
            assert!((a - b).norm() < 1e-9, "{a} vs {b}");
        }
    }

    #[test]
    fn a_config_that_does_not_fit_names_its_file_line_and_key() {
        let e = error(3, "spacing_m = 200.0", "spacing_m = 150.0");
        assert!(
            e.contains("vehicle-3.toml: line ")
                && e.contains(": mission.spacing_m: differs from ")
                && e.contains("vehicle-1.toml"),
            "{e}"
        );
        let e = error(2, "power_dbm = 26.0", "power_dbm = 27.0");
        assert!(
            e.contains("mission.interferers[1].power_dbm: differs"),
            "{e}"
        );
        let e = error(4, "sysid = 4", "sysid = 2");
        assert!(
            e.contains("vehicle-4.toml: line 16: sysid: 2 is also"),
            "{e}"
        );
        let e = error(5, "udpin:127.0.0.1:14544", "udpin:127.0.0.1:14541");
        assert!(
            e.contains("vehicle-5.toml: line ")
                && e.contains("fc.connection: the same SITL endpoint as"),
            "{e}"
        );
        let e = error(5, "udpin:127.0.0.1:14544", "serial:/dev/ttyAMA0:921600");
        assert!(
            e.contains("fc.connection: \"serial:/dev/ttyAMA0:921600\": the SITL"),
            "{e}"
        );
        let e = error(2, "127.0.0.1:15001", "127.0.0.1:15000");
        assert!(
            e.contains("vehicle-2.toml: line ")
                && e.contains("peers.bind: 127.0.0.1:15000: port 15000 is also"),
            "{e}"
        );
        let e = error(
            2,
            "send_to = [\"127.0.0.1:14600\"]",
            "send_to = [\"127.0.0.1:14700\"]",
        );
        assert!(
            e.contains("vehicle-2.toml: line ")
                && e.contains("peers.send_to: [127.0.0.1:14700]: every daemon"),
            "{e}"
        );
        // A vehicle of the mission without a file.
        let mut m = members(0, str::to_string);
        m.pop();
        let e = Fleet::new(Path::new("field-5"), m).unwrap_err().to_string();
        assert!(
            e.contains("mission.vehicles: vehicle 5 has no config in field-5"),
            "{e}"
        );
        let e = Fleet::new(Path::new("empty"), vec![])
            .unwrap_err()
            .to_string();
        assert_eq!(e, "empty: no vehicle configs (*.toml) in the folder");
    }

    #[test]
    fn launch_copies_move_every_port_and_the_log_only() {
        let m = &members(0, str::to_string)[1];
        let c = launch_copy(m, 5000, Path::new("/tmp/run")).unwrap();
        assert_eq!(c.fc.connection, "udpin:127.0.0.1:19541");
        assert_eq!(c.peers.bind, "127.0.0.1:20001".parse().unwrap());
        assert_eq!(c.peers.send_to, ["127.0.0.1:19600".parse().unwrap()]);
        assert_eq!(c.log.dir, Path::new("/tmp/run"));
        let mut back = c.clone();
        back.fc = m.cfg.fc.clone();
        back.peers = m.cfg.peers.clone();
        back.log = m.cfg.log.clone();
        assert_eq!(back, m.cfg);
        let e = launch_copy(m, 60000, Path::new("x"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("fc.connection: 127.0.0.1:14541: port + 60000 is above 65535"),
            "{e}"
        );
    }

    #[test]
    fn radio_report_ports_are_each_daemons_own_and_move_with_the_offset() {
        let with_report = |port: u16| {
            move |t: &str| {
                t.replacen(
                    "broadcast = true",
                    &format!("broadcast = true\nradio_report_bind = \"127.0.0.1:{port}\""),
                    1,
                )
            }
        };
        // Given vehicle 2 with its radio's reports on 16001: the SITL sends them there.
        let m = members(2, with_report(16001));
        let f = Fleet::new(Path::new("field-5"), m.clone()).unwrap();
        assert_eq!(f.reports[1], Some("127.0.0.1:16001".parse().unwrap()));
        assert!(
            f.reports
                .iter()
                .enumerate()
                .all(|(k, r)| k == 1 || r.is_none())
        );
        let c = launch_copy(&m[1], 100, Path::new("x")).unwrap();
        assert_eq!(
            c.peers.radio_report_bind,
            Some("127.0.0.1:16101".parse().unwrap())
        );
        // A report port that is another daemon's peer port, or the hub's, is refused.
        for taken in [15002, 14600] {
            let e = Fleet::new(Path::new("field-5"), members(2, with_report(taken)))
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("vehicle-2.toml") && e.contains("peers.radio_report_bind"),
                "{e}"
            );
        }
    }
}
