//! `cmufc check --config FILE`: the preflight check of one vehicle, run on its companion
//! board before anyone arms.
//!
//! It loads the config exactly as `cmufc run` does, opens the same FC and peer links, and
//! watches them for a bounded time (`--timeout`, default 10 s). Then it prints a readiness
//! table and exits 0 when the vehicle is ready, 1 when it is not, with every failing item
//! and its reason.
//!
//! What it sends, and nothing else:
//! - to the FC: `MAV_CMD_SET_MESSAGE_INTERVAL` for `GLOBAL_POSITION_INT` and
//!   `LOCAL_POSITION_NED` at `rates.fc_position_hz` (what the daemon's FC session asks for),
//!   the same `REQUEST_DATA_STREAM` fallback on ArduPilot if that fails, and one
//!   `MAV_CMD_REQUEST_MESSAGE` for `SYSTEM_TIME` if the FC does not stream it. Never a
//!   mode change, an arm or a take-off;
//! - to the peers: a companion `HEARTBEAT` at 1 Hz, `MAV_STATE_STANDBY` with no slot
//!   ready, which is what a daemon that is not ready sends. It lets the SITL radio hub
//!   learn our address; a running formation ignores it.

use crate::config::DaemonConfig;
use crate::link::{FcLink, PeerLink, Received};
use cmufc_core::agent::{Agent, AgentConfig};
use cmufc_core::commands::{self, Command};
use cmufc_core::law::LawContext;
use cmufc_core::proto::{self, COMP_AUTOPILOT, COMP_ONBOARD, MavMessage};
use mavlink::MessageData;
use mavlink::dialects::ardupilotmega::{
    GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, MavAutopilot, MavCmd,
    MavModeFlag, MavResult, MavState, MavType, SYSTEM_TIME_DATA,
};
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::fmt::Write as _;
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// A stream counts as arriving at the configured rate down to this fraction of it (jitter
/// and the FC's own rate rounding).
pub const RATE_TOLERANCE: f64 = 0.9;
/// Streams are measured over at least this long before the check may end early, s.
const MIN_STREAM_WINDOW_S: f64 = 3.0;
/// Largest accepted offset between the local clock and the FC's Unix time, s.
pub const MAX_CLOCK_OFFSET_S: f64 = 1.0;
/// A local clock before this (2024-01-01) was never set.
const CLOCK_SANE_AFTER_S: u64 = 1_704_067_200;

/// Arguments of `cmufc check`.
#[derive(clap::Args, Debug, Clone)]
pub struct CheckArgs {
    /// Per-vehicle configuration file: the one `cmufc run` will use.
    #[arg(long)]
    pub config: PathBuf,
    /// How long to watch the links, seconds. The check ends earlier once every item is ready.
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
    /// Report formation members not heard on the peer link as a warning, not a failure
    /// (to check one vehicle before the others are up).
    #[arg(long)]
    pub allow_missing_peers: bool,
    /// Least free space in the log folder, MiB.
    #[arg(long, default_value_t = 512)]
    pub min_free_mb: u64,
    /// How long to retry opening the FC link (a TCP server not up yet, a missing serial
    /// device), seconds.
    #[arg(long, default_value_t = 3.0)]
    pub connect_timeout: f64,
}

/// The verdict on one item.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Ready.
    Ok,
    /// Not blocking, but worth knowing.
    Warn,
    /// Not ready.
    Fail,
    /// A feature that is off (signing): not blocking.
    Off,
    /// Not checked, because an item it depends on failed.
    Skip,
}

impl Status {
    fn label(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Warn => "warn",
            Status::Fail => "FAIL",
            Status::Off => "off",
            Status::Skip => "--",
        }
    }
}

/// One row of the readiness table.
#[derive(Debug, Clone, PartialEq)]
pub struct Item {
    /// What was checked.
    pub name: &'static str,
    /// The verdict.
    pub status: Status,
    /// The measurement, or the reason.
    pub detail: String,
}

fn item(name: &'static str, status: Status, detail: impl Into<String>) -> Item {
    Item {
        name,
        status,
        detail: detail.into(),
    }
}

/// Ready when no item failed.
pub fn ready(items: &[Item]) -> bool {
    items.iter().all(|i| i.status != Status::Fail)
}

/// The table as printed.
pub fn render(items: &[Item]) -> String {
    let w = items.iter().map(|i| i.name.len()).max().unwrap_or(4).max(4);
    let mut s = format!("{:<w$}  {:<6}  detail\n", "item", "status");
    for i in items {
        let _ = writeln!(s, "{:<w$}  {:<6}  {}", i.name, i.status.label(), i.detail);
    }
    let failed: Vec<_> = items.iter().filter(|i| i.status == Status::Fail).collect();
    if failed.is_empty() {
        s.push_str("READY\n");
    } else {
        let _ = writeln!(
            s,
            "NOT READY: {} failing item{}",
            failed.len(),
            if failed.len() == 1 { "" } else { "s" }
        );
        for i in failed {
            let _ = writeln!(s, "  {}: {}", i.name, i.detail);
        }
    }
    s
}

// ---------------------------------------------------------------------------------------
// What the links showed.

/// How a command ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CmdOutcome {
    /// Not sent (yet).
    NotSent,
    /// Sent, waiting for its COMMAND_ACK.
    Waiting,
    /// COMMAND_ACK with this result.
    Acked(MavResult),
    /// No COMMAND_ACK after every retry.
    NoAck,
}

impl CmdOutcome {
    fn text(self) -> String {
        match self {
            CmdOutcome::NotSent => "not sent".into(),
            CmdOutcome::Waiting => "no COMMAND_ACK yet".into(),
            CmdOutcome::Acked(MavResult::MAV_RESULT_ACCEPTED) => "accepted".into(),
            CmdOutcome::Acked(r) => format!("refused ({r:?})"),
            CmdOutcome::NoAck => "no COMMAND_ACK".into(),
        }
    }
    fn settled(self) -> bool {
        matches!(self, CmdOutcome::Acked(_) | CmdOutcome::NoAck)
    }
}

/// One requested stream, measured in the FC's own time (`time_boot_ms`), as the daemon
/// paces itself by it.
#[derive(Debug, Clone)]
pub struct StreamObs {
    /// Message name.
    pub name: &'static str,
    /// Message id.
    pub id: u32,
    /// The SET_MESSAGE_INTERVAL request.
    pub request: CmdOutcome,
    /// Messages counted since the measurement started.
    pub count: u64,
    /// (time_boot_ms, arrival) of the first and the latest counted message.
    pub first: Option<(u32, Instant)>,
    /// See `first`.
    pub last: Option<(u32, Instant)>,
}

impl StreamObs {
    fn new(name: &'static str, id: u32) -> Self {
        Self {
            name,
            id,
            request: CmdOutcome::NotSent,
            count: 0,
            first: None,
            last: None,
        }
    }
    /// Starts the measurement over (the request was answered: the rate may change now).
    fn restart(&mut self) {
        self.count = 0;
        self.first = None;
        self.last = None;
    }
    fn on_message(&mut self, boot_ms: u32, at: Instant) {
        if self.last.is_some_and(|(ms, _)| boot_ms < ms) {
            // The FC rebooted (or reordered): measure again.
            self.restart();
        }
        self.count += 1;
        self.first.get_or_insert((boot_ms, at));
        self.last = Some((boot_ms, at));
    }
    /// (rate in FC time, rate in wall time, FC-time span in s), once there are two messages.
    pub fn rates(&self) -> Option<(f64, f64, f64)> {
        let ((f_ms, f_at), (l_ms, l_at)) = (self.first?, self.last?);
        let span = f64::from(l_ms - f_ms) / 1000.0;
        let wall = l_at.saturating_duration_since(f_at).as_secs_f64();
        if self.count < 2 || span <= 0.0 {
            return None;
        }
        let n = (self.count - 1) as f64;
        Some((n / span, if wall > 0.0 { n / wall } else { 0.0 }, span))
    }
    fn wall_window_s(&self) -> f64 {
        match (self.first, self.last) {
            (Some((_, a)), Some((_, b))) => b.saturating_duration_since(a).as_secs_f64(),
            _ => 0.0,
        }
    }
}

/// What the FC link showed.
#[derive(Debug, Clone)]
pub struct FcObs {
    /// The link opened (Err: why not).
    pub open: Result<(), String>,
    /// Frames received (any sender).
    pub frames: u64,
    /// Of them, signed.
    pub signed: u64,
    /// Reads the decoder could not make sense of (CRC errors: a wrong baud rate shows here).
    pub undecodable: u64,
    /// HEARTBEATs from our autopilot (sysid, component 1).
    pub heartbeats: u64,
    /// The latest of them.
    pub last_hb: Option<(Instant, HEARTBEAT_DATA)>,
    /// Autopilot heartbeats from other (system, component) pairs.
    pub other_autopilots: BTreeSet<(u8, u8)>,
    /// Our FC's heartbeat names an autopilot cmufc does not support.
    pub unsupported: Option<MavAutopilot>,
    /// The latest GLOBAL_POSITION_INT with a fix.
    pub fix: Option<(Instant, GLOBAL_POSITION_INT_DATA)>,
    /// GLOBAL_POSITION_INT without a fix.
    pub no_fix: u64,
    /// The requested streams (GLOBAL_POSITION_INT, LOCAL_POSITION_NED).
    pub streams: Vec<StreamObs>,
    /// REQUEST_DATA_STREAM fallback sent (ArduPilot, SET_MESSAGE_INTERVAL failed).
    pub fallback_sent: bool,
    /// The latest SYSTEM_TIME, with the local Unix time it arrived at (µs).
    pub system_time: Option<(SYSTEM_TIME_DATA, u64)>,
    /// MAV_CMD_REQUEST_MESSAGE for SYSTEM_TIME.
    pub time_request: CmdOutcome,
}

impl Default for FcObs {
    fn default() -> Self {
        Self {
            open: Err("not opened".into()),
            frames: 0,
            signed: 0,
            undecodable: 0,
            heartbeats: 0,
            last_hb: None,
            other_autopilots: BTreeSet::new(),
            unsupported: None,
            fix: None,
            no_fix: 0,
            streams: vec![
                StreamObs::new("GLOBAL_POSITION_INT", GLOBAL_POSITION_INT_DATA::ID),
                StreamObs::new("LOCAL_POSITION_NED", LOCAL_POSITION_NED_DATA::ID),
            ],
            fallback_sent: false,
            system_time: None,
            time_request: CmdOutcome::NotSent,
        }
    }
}

/// Who was heard on the peer link.
#[derive(Debug, Clone, Default)]
pub struct PeerObs {
    /// The socket is bound (Err: why not).
    pub open: Option<Result<(), String>>,
    /// Whether each `send_to` address can be sent to (a route exists, broadcast allowed),
    /// with the local address the kernel would send from.
    pub routes: Vec<(SocketAddr, Result<std::net::IpAddr, String>)>,
    /// Frames received.
    pub frames: u64,
    /// Of them, signed.
    pub signed: u64,
    /// Frames per formation member heard (not us).
    pub heard: BTreeMap<u8, u64>,
    /// Frames from system ids outside the formation.
    pub strangers: BTreeMap<u8, u64>,
    /// Our own frames coming back (broadcast or multicast loopback).
    pub own_echo: u64,
    /// Frames with our system id that we did not send: another node uses it.
    pub own_impostor: u64,
}

/// The log folder.
#[derive(Debug, Clone)]
pub struct LogObs {
    /// The folder as configured.
    pub dir: PathBuf,
    /// Absolute, for the report.
    pub abs: PathBuf,
    /// `log.enabled`.
    pub enabled: bool,
    /// A test file could be created, written, synced and removed (Err: why not).
    pub writable: Result<(), String>,
    /// Free space for an unprivileged user, bytes.
    pub free_bytes: Option<u64>,
}

/// MAVLink 2 signing as configured, and what the peer link's signature checks decided.
#[derive(Debug, Clone, Default)]
pub struct SigningObs {
    /// `[signing] key_file`, if set (signing on).
    pub key_file: Option<PathBuf>,
    /// The key loaded: its key id (Err: why not).
    pub key: Option<Result<String, String>>,
    /// Link id in our signatures.
    pub link_id: u8,
    /// `[signing] fc`: the FC link is signed too.
    pub fc: bool,
    /// `[signing] required`: an unsigned peer link fails the check.
    pub required: bool,
    /// The timestamp file, the timestamp stored in it, and whether its folder is writable.
    pub timestamp: Option<(PathBuf, u64, Result<(), String>)>,
    /// The peer link's signature checks.
    pub auth: cmufc_core::signing::AuthStats,
}

/// The local clock.
#[derive(Debug, Clone, Copy)]
pub struct ClockObs {
    /// Unix time now, s.
    pub unix_s: f64,
    /// The kernel says the clock is synchronised (adjtimex: an NTP/chrony discipline).
    pub kernel_synced: Option<bool>,
}

// ---------------------------------------------------------------------------------------
// The verdicts.

/// Everything the table is made from.
pub struct Observed<'a> {
    /// The loaded config.
    pub cfg: &'a DaemonConfig,
    /// Route length and whether it is the straight-line fallback, from the law context.
    pub route: (f64, bool),
    /// The mission fence the companion builds (None: off; Err: why not).
    pub fence: Result<Option<cmufc_core::fence::Fence>, String>,
    /// The command line.
    pub args: &'a CheckArgs,
    /// FC link.
    pub fc: &'a FcObs,
    /// Peer link.
    pub peers: &'a PeerObs,
    /// Log folder.
    pub log: &'a LogObs,
    /// Signing.
    pub signing: &'a SigningObs,
    /// Local clock.
    pub clock: ClockObs,
    /// When the table is made.
    pub now: Instant,
    /// Seconds watched so far.
    pub watched_s: f64,
}

fn age(now: Instant, t: Instant) -> f64 {
    now.saturating_duration_since(t).as_secs_f64()
}

fn list(ids: impl IntoIterator<Item = u8>) -> String {
    ids.into_iter()
        .map(|i| i.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// A readable name of HEARTBEAT.custom_mode ([`cmufc_core::modes`]).
pub fn mode_name(ap: MavAutopilot, custom_mode: u32) -> String {
    use cmufc_core::modes::Autopilot;
    let ap = match ap {
        MavAutopilot::MAV_AUTOPILOT_PX4 => Some(Autopilot::Px4),
        MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Some(Autopilot::ArduPilot),
        _ => None,
    };
    cmufc_core::modes::mode_name(ap, custom_mode)
}

fn autopilot_name(ap: MavAutopilot) -> &'static str {
    match ap {
        MavAutopilot::MAV_AUTOPILOT_PX4 => "PX4",
        MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => "ArduPilot",
        _ => "unsupported",
    }
}

fn trim_prefix<T: std::fmt::Debug>(v: T, prefix: &str) -> String {
    let s = format!("{v:?}");
    s.strip_prefix(prefix).map(str::to_string).unwrap_or(s)
}

/// The readiness table.
pub fn evaluate(o: &Observed) -> Vec<Item> {
    let mut items = Vec::new();
    let cfg = o.cfg;
    let (route_m, fallback) = o.route;
    let slot = cfg
        .mission
        .vehicles
        .iter()
        .position(|&v| v == cfg.sysid)
        .unwrap_or(0);
    items.push(item(
        "config",
        if fallback { Status::Warn } else { Status::Ok },
        format!(
            "{}: valid; sysid {} in slot {slot} of {:?}; route {:.0} m{}",
            o.args.config.display(),
            cfg.sysid,
            cfg.mission.vehicles,
            route_m,
            if fallback {
                " (no route around the known obstacles: the straight line)"
            } else {
                ""
            }
        ),
    ));
    items.extend(fc_items(o));
    items.extend(peer_items(o));
    items.push(signing_item(o));
    items.push(fence_item(o));
    items.push(time_item(o));
    items.push(log_item(o));
    items
}

fn fc_items(o: &Observed) -> Vec<Item> {
    let (cfg, fc, now) = (o.cfg, o.fc, o.now);
    let conn = &cfg.fc.connection;
    let mut out = Vec::new();
    if let Err(e) = &fc.open {
        out.push(item("FC link", Status::Fail, e.clone()));
        for n in ["FC heartbeat", "position", "streams"] {
            out.push(item(n, Status::Skip, "no FC link"));
        }
        return out;
    }
    out.push(item(
        "FC link",
        Status::Ok,
        format!(
            "{conn} open; {} frames received{}",
            fc.frames,
            if fc.undecodable > 0 {
                format!(", {} undecodable reads", fc.undecodable)
            } else {
                String::new()
            }
        ),
    ));

    // Heartbeat, autopilot type and mode.
    let hb_ok = match &fc.last_hb {
        None => {
            let mut why = format!(
                "no HEARTBEAT from system {} component 1 in {:.0} s",
                cfg.sysid, o.watched_s
            );
            if let Some(ap) = fc.unsupported {
                let _ = write!(
                    why,
                    ": its autopilot is {}, cmufc flies PX4 and ArduPilot only",
                    trim_prefix(ap, "MAV_AUTOPILOT_")
                );
            } else if !fc.other_autopilots.is_empty() {
                let others: Vec<String> = fc
                    .other_autopilots
                    .iter()
                    .map(|(s, c)| format!("system {s} component {c}"))
                    .collect();
                let _ = write!(
                    why,
                    "; heard an autopilot at {}: the FC's MAV_SYS_ID (PX4) or SYSID_THISMAV \
                     (ArduPilot) must equal sysid = {}",
                    others.join(", "),
                    cfg.sysid
                );
            } else if fc.frames == 0 && fc.undecodable > 0 {
                let _ = write!(
                    why,
                    "; {} reads did not decode: wrong baud rate, or the port is not MAVLink 2",
                    fc.undecodable
                );
            } else if fc.frames == 0 {
                why.push_str(&format!(
                    "; nothing at all arrived on {conn}: check the wiring, the port and baud \
                     (serial), or where the FC or router sends (UDP)"
                ));
            } else {
                let _ = write!(why, " ({} other frames arrived)", fc.frames);
            }
            out.push(item("FC heartbeat", Status::Fail, why));
            false
        }
        Some((t, hb)) => {
            let armed = hb
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
            let a = age(now, *t);
            let mut d = format!(
                "{} ({}), mode {}, {}, {} heartbeats, last {:.1} s ago",
                autopilot_name(hb.autopilot),
                trim_prefix(hb.mavtype, "MAV_TYPE_"),
                mode_name(hb.autopilot, hb.custom_mode),
                if armed { "ARMED" } else { "disarmed" },
                fc.heartbeats,
                a
            );
            let status = if a > cfg.timeouts.fc_heartbeat_s {
                let _ = write!(
                    d,
                    ": older than timeouts.fc_heartbeat_s = {} s, the FC link is lost",
                    cfg.timeouts.fc_heartbeat_s
                );
                Status::Fail
            } else if armed {
                d.push_str(
                    ": armed already; the daemon will wait for the pilot to select OFFBOARD/GUIDED",
                );
                Status::Warn
            } else if matches!(
                hb.system_status,
                MavState::MAV_STATE_CRITICAL | MavState::MAV_STATE_EMERGENCY
            ) {
                let _ = write!(
                    d,
                    "; system_status {}",
                    trim_prefix(hb.system_status, "MAV_STATE_")
                );
                Status::Warn
            } else {
                Status::Ok
            };
            out.push(item("FC heartbeat", status, d));
            status != Status::Fail
        }
    };
    if !hb_ok && fc.last_hb.is_none() {
        out.push(item("position", Status::Skip, "no FC heartbeat"));
        out.push(item("streams", Status::Skip, "no FC heartbeat"));
        return out;
    }

    // Position estimate.
    let max_range = AgentConfig::new(cfg.sysid, cfg.mission.vehicles.clone()).max_range_m;
    out.push(match &fc.fix {
        None if fc.no_fix > 0 => item(
            "position",
            Status::Fail,
            format!(
                "{} GLOBAL_POSITION_INT without a fix (lat/lon 0): no GPS fix or EKF origin yet",
                fc.no_fix
            ),
        ),
        None => item(
            "position",
            Status::Fail,
            "no GLOBAL_POSITION_INT from the FC".to_string(),
        ),
        Some((t, d)) => {
            let ned = cfg.mission.origin.from_mavlink_int(d.lat, d.lon, d.alt);
            let dist = ned[0].hypot(ned[1]);
            let a = age(now, *t);
            let mut s = format!(
                "fix {:.7}, {:.7}, {:.1} m above home; {:.0} m from [mission.origin] (N {:.0}, E {:.0}); {:.2} s old",
                f64::from(d.lat) * 1e-7,
                f64::from(d.lon) * 1e-7,
                f64::from(d.relative_alt) * 1e-3,
                dist,
                ned[0],
                ned[1],
                a
            );
            let status = if !dist.is_finite() || dist > max_range {
                let _ = write!(
                    s,
                    ": more than {:.0} km from the origin, the daemon rejects it: wrong \
                     [mission.origin]?",
                    max_range / 1000.0
                );
                Status::Fail
            } else if a > cfg.timeouts.own_position_s {
                let _ = write!(
                    s,
                    ": older than timeouts.own_position_s = {} s",
                    cfg.timeouts.own_position_s
                );
                Status::Fail
            } else {
                Status::Ok
            };
            item("position", status, s)
        }
    });

    // Streams at the configured rate.
    let want = cfg.rates.fc_position_hz;
    let pass = want * RATE_TOLERANCE;
    let mut parts = Vec::new();
    let mut failing = Vec::new();
    for s in &fc.streams {
        match s.rates() {
            Some((hz, wall_hz, span)) => {
                let mut p = format!("{} {hz:.1} Hz", s.name);
                if (wall_hz - hz).abs() > 0.1 * hz {
                    let _ = write!(p, " ({wall_hz:.1} Hz wall clock)");
                }
                if span < 1.0 {
                    failing.push(format!(
                        "{}: measured over only {span:.2} s of FC time",
                        s.name
                    ));
                } else if hz < pass {
                    failing.push(format!("{} at {hz:.1} Hz < {pass:.0} Hz", s.name));
                }
                let _ = write!(p, " (request {})", s.request.text());
                parts.push(p);
            }
            None => {
                failing.push(format!(
                    "{}: {} received since the request ({})",
                    s.name,
                    s.count,
                    s.request.text()
                ));
                parts.push(format!("{} not measured", s.name));
            }
        }
    }
    let mut d = format!(
        "{}; want >= {want} Hz (rates.fc_position_hz, pass >= {pass:.0} Hz, FC time)",
        parts.join(", ")
    );
    if fc.fallback_sent {
        d.push_str("; REQUEST_DATA_STREAM fallback sent");
    }
    if failing.is_empty() {
        out.push(item("streams", Status::Ok, d));
    } else {
        let refused = fc.streams.iter().any(
            |s| matches!(s.request, CmdOutcome::Acked(r) if r != MavResult::MAV_RESULT_ACCEPTED),
        );
        let mut why = failing.join("; ");
        if refused {
            why.push_str(
                "; the FC refused SET_MESSAGE_INTERVAL (ArduPilot: set SRn_POSITION, see docs/deploy.md)",
            );
        } else {
            why.push_str("; a slow serial link scales streams down: raise the baud rate (921600)");
        }
        let _ = write!(why, " [{d}]");
        out.push(item("streams", Status::Fail, why));
    }
    out
}

fn peer_items(o: &Observed) -> Vec<Item> {
    let (cfg, p) = (o.cfg, o.peers);
    let mut out = Vec::new();
    let pc = &cfg.peers;
    match &p.open {
        Some(Ok(())) => {
            let bad: Vec<String> = p
                .routes
                .iter()
                .filter_map(|(a, r)| r.as_ref().err().map(|e| format!("{a}: {e}")))
                .collect();
            let to: Vec<String> = p
                .routes
                .iter()
                .map(|(a, r)| match r {
                    Ok(src) => format!("{a} from {src}"),
                    Err(_) => a.to_string(),
                })
                .collect();
            if bad.is_empty() {
                out.push(item(
                    "peer link",
                    Status::Ok,
                    format!(
                        "bound {}; sending to {}{}",
                        pc.bind,
                        to.join(", "),
                        if pc.broadcast { " (broadcast)" } else { "" }
                    ),
                ));
            } else {
                out.push(item(
                    "peer link",
                    Status::Fail,
                    format!("bound {}; cannot send to {}", pc.bind, bad.join("; ")),
                ));
            }
        }
        Some(Err(e)) => {
            out.push(item("peer link", Status::Fail, e.clone()));
            out.push(item("peers", Status::Skip, "no peer link"));
            return out;
        }
        None => {
            out.push(item("peer link", Status::Skip, "not opened"));
            out.push(item("peers", Status::Skip, "no peer link"));
            return out;
        }
    }
    let others: Vec<u8> = cfg
        .mission
        .vehicles
        .iter()
        .copied()
        .filter(|&v| v != cfg.sysid)
        .collect();
    let heard: Vec<u8> = others
        .iter()
        .copied()
        .filter(|v| p.heard.contains_key(v))
        .collect();
    let missing: Vec<u8> = others
        .iter()
        .copied()
        .filter(|v| !p.heard.contains_key(v))
        .collect();
    let mut d = if others.is_empty() {
        "formation of one: no peers to hear".to_string()
    } else if missing.is_empty() {
        format!(
            "heard all {}: {}",
            others.len(),
            list(heard.iter().copied())
        )
    } else if heard.is_empty() {
        format!(
            "heard none of {}; missing {}",
            others.len(),
            list(missing.iter().copied())
        )
    } else {
        format!(
            "heard {}; missing {}",
            list(heard.iter().copied()),
            list(missing.iter().copied())
        )
    };
    if !p.strangers.is_empty() {
        let _ = write!(
            d,
            "; also heard systems outside the formation: {}",
            list(p.strangers.keys().copied())
        );
    }
    let mut status = Status::Ok;
    if p.own_impostor > 0 {
        let _ = write!(
            d,
            "; {} frames with our system id {} that this check did not send: another node \
             uses it, system ids must be unique",
            p.own_impostor, cfg.sysid
        );
        status = Status::Fail;
    }
    if !missing.is_empty() {
        if o.args.allow_missing_peers {
            d.push_str(" (allowed by --allow-missing-peers)");
            if status == Status::Ok {
                status = Status::Warn;
            }
        } else {
            let _ = write!(
                d,
                " within {:.0} s: are their daemons running, in radio range, on the same \
                 network and port? (--allow-missing-peers to check this vehicle alone)",
                o.watched_s
            );
            status = Status::Fail;
        }
    }
    out.push(item("peers", status, d));
    out
}

fn signing_item(o: &Observed) -> Item {
    let s = o.signing;
    let Some(key_file) = &s.key_file else {
        let mut d = if s.required {
            // The same words as `cmufc run` refusing to start.
            let why = crate::config::SigningSection::default()
                .refusal()
                .unwrap_or_default();
            format!("off: {why}; signed frames seen")
        } else {
            "off ([signing] key_file not set; accepted by signing.required = false): frames \
             are neither signed nor verified, and any node on the radio network can forge a \
             formation member's frames; signed frames seen"
                .to_string()
        };
        let _ = write!(
            d,
            ": FC {} of {}, peers {} of {}",
            o.fc.signed, o.fc.frames, o.peers.signed, o.peers.frames
        );
        if o.peers.signed > 0 {
            d.push_str("; peers sign: give this vehicle the formation key (docs/security.md)");
        }
        if o.fc.signed > 0 {
            d.push_str(
                "; the FC signs: if it also requires signed input it ignores the daemon's commands",
            );
        }
        let status = if s.required {
            Status::Fail
        } else {
            Status::Warn
        };
        return item("signing", status, d);
    };
    let key_id = match &s.key {
        Some(Ok(id)) => id.clone(),
        Some(Err(e)) => return item("signing", Status::Fail, e.clone()),
        None => return item("signing", Status::Skip, "key not loaded"),
    };
    let a = &s.auth;
    let mut d = format!(
        "on: key {} (id {key_id}), link id {}; peer frames verified {}, refused: unsigned {}, \
         bad signature {}, replayed {}",
        key_file.display(),
        s.link_id,
        a.verified,
        a.unsigned,
        a.bad_signature,
        a.replayed
    );
    let mut status = Status::Ok;
    if let Some((p, stored, writable)) = &s.timestamp {
        let _ = write!(d, "; timestamp file {} (stored {stored})", p.display());
        if let Err(e) = writable {
            let _ = write!(
                d,
                ": its folder is not writable ({e}): timestamps cannot be kept across restarts"
            );
            status = Status::Fail;
        }
    }
    if s.fc {
        let _ = write!(
            d,
            "; FC link signed too ({} of {} FC frames arrived signed)",
            o.fc.signed, o.fc.frames
        );
    }
    if a.rejected() > 0 && status == Status::Ok {
        status = Status::Warn;
        let from = a.refused_sysids();
        let members: Vec<u8> = from
            .iter()
            .copied()
            .filter(|v| o.cfg.mission.vehicles.contains(v))
            .collect();
        let _ = write!(d, "; refused frames from system ids {}", list(from));
        if !members.is_empty() {
            let _ = write!(
                d,
                " (formation members {}: same key file and signing on there? their key id must be {key_id})",
                list(members)
            );
        }
    }
    item("signing", status, d)
}

fn fence_item(o: &Observed) -> Item {
    match &o.fence {
        Ok(Some(f)) => item(
            "fence",
            Status::Ok,
            format!(
                "{}; look-ahead {:.1} s at {:.0} m/s (fence.brake_mps2 = {}, reaction_s = {})",
                f.describe(),
                f.lookahead_s(o.cfg.law.cruise_speed),
                o.cfg.law.cruise_speed,
                o.cfg.fence.brake_mps2,
                o.cfg.fence.reaction_s
            ),
        ),
        Ok(None) => item(
            "fence",
            Status::Warn,
            "off (fence.enabled = false): nothing keeps the vehicle near its mission but the \
             FC's own geofence",
        ),
        Err(e) => item("fence", Status::Fail, e.clone()),
    }
}

fn time_item(o: &Observed) -> Item {
    let clock = o.clock;
    let kernel = match clock.kernel_synced {
        Some(true) => "; kernel: clock synchronised (NTP/chrony)",
        Some(false) => "; kernel: clock not synchronised (no NTP/chrony discipline)",
        None => "",
    };
    if clock.unix_s < CLOCK_SANE_AFTER_S as f64 {
        return item(
            "time sync",
            Status::Fail,
            format!(
                "the local clock reads {:.0} s after 1970, before 2024: it was never set; \
                 set it (chrony with a GPS or network source) so the logs carry real times{kernel}",
                clock.unix_s
            ),
        );
    }
    match &o.fc.system_time {
        Some((st, local_us)) if st.time_unix_usec > CLOCK_SANE_AFTER_S * 1_000_000 => {
            let off = (*local_us as f64 - st.time_unix_usec as f64) * 1e-6;
            let d = format!(
                "local clock {} the FC's Unix time (SYSTEM_TIME) by {:.3} s (limit {} s){kernel}",
                if off >= 0.0 { "ahead of" } else { "behind" },
                off.abs(),
                MAX_CLOCK_OFFSET_S
            );
            if off.abs() <= MAX_CLOCK_OFFSET_S {
                item("time sync", Status::Ok, d)
            } else {
                item(
                    "time sync",
                    Status::Fail,
                    format!(
                        "{d}: sync the companion's clock (chrony) so the vehicles' logs line up"
                    ),
                )
            }
        }
        Some(_) => item(
            "time sync",
            Status::Warn,
            format!(
                "unknown: the FC's SYSTEM_TIME has no Unix time yet (no GPS time); the \
                 local clock's offset cannot be checked{kernel}"
            ),
        ),
        None => item(
            "time sync",
            Status::Warn,
            format!(
                "unknown: the FC sent no SYSTEM_TIME (MAV_CMD_REQUEST_MESSAGE: {}); the \
                 local clock's offset cannot be checked{kernel}",
                o.fc.time_request.text()
            ),
        ),
    }
}

fn log_item(o: &Observed) -> Item {
    let (l, min) = (o.log, o.args.min_free_mb);
    let shown = if l.dir.is_absolute() {
        l.dir.display().to_string()
    } else {
        format!(
            "{} (= {}, relative to the working folder)",
            l.dir.display(),
            l.abs.display()
        )
    };
    if let Err(e) = &l.writable {
        return item(
            "log folder",
            if l.enabled {
                Status::Fail
            } else {
                Status::Warn
            },
            format!(
                "{shown}: not writable: {e}{}",
                if l.enabled {
                    ""
                } else {
                    " (log.enabled = false)"
                }
            ),
        );
    }
    let free = l.free_bytes.map(|b| b as f64 / (1024.0 * 1024.0));
    let free_s = free.map_or("free space unknown".into(), |mb| {
        if mb >= 10240.0 {
            format!("{:.1} GiB free", mb / 1024.0)
        } else {
            format!("{mb:.0} MiB free")
        }
    });
    if !l.enabled {
        return item(
            "log folder",
            Status::Warn,
            format!("log.enabled = false: no field log will be written ({shown}, {free_s})"),
        );
    }
    match free {
        Some(mb) if mb < min as f64 => item(
            "log folder",
            Status::Fail,
            format!("{shown}: writable, but only {free_s} (< {min} MiB, --min-free-mb)"),
        ),
        _ => item(
            "log folder",
            Status::Ok,
            format!("{shown}: writable, {free_s} (>= {min} MiB)"),
        ),
    }
}

// ---------------------------------------------------------------------------------------
// Probes.

/// Creates the folder if missing, then writes, syncs and removes a small file in it.
pub fn probe_writable(dir: &Path) -> Result<(), String> {
    use std::io::Write;
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create it: {e}"))?;
    let f = dir.join(format!(".cmufc-check-{}", std::process::id()));
    let res = (|| -> std::io::Result<()> {
        let mut h = std::fs::File::create(&f)?;
        h.write_all(&[0u8; 4096])?;
        h.sync_all()
    })();
    let _ = std::fs::remove_file(&f);
    res.map_err(|e| format!("cannot write a file in it: {e}"))
}

/// Free space for an unprivileged user (statvfs f_bavail * f_frsize), bytes.
pub fn free_bytes(dir: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(dir.as_os_str().as_bytes()).ok()?;
    let mut st = std::mem::MaybeUninit::<libc::statvfs>::zeroed();
    // SAFETY: `c` is a valid NUL-terminated path and `st` points to writable memory of
    // the right type; statvfs only writes into it.
    let rc = unsafe { libc::statvfs(c.as_ptr(), st.as_mut_ptr()) };
    if rc != 0 {
        return None;
    }
    // SAFETY: statvfs returned 0, so it filled the struct.
    let st = unsafe { st.assume_init() };
    // The field types differ between targets (u32 on 32-bit ARM): widen them all.
    #[allow(clippy::useless_conversion)]
    let (avail, frsize) = (u64::from(st.f_bavail), u64::from(st.f_frsize));
    Some(avail.saturating_mul(frsize))
}

/// Whether the kernel considers the clock synchronised (adjtimex without changes).
pub fn kernel_clock_synced() -> Option<bool> {
    let mut tx = std::mem::MaybeUninit::<libc::timex>::zeroed();
    // SAFETY: a zeroed timex has modes = 0: adjtimex only reads the clock state into it.
    let state = unsafe { libc::adjtimex(tx.as_mut_ptr()) };
    if state < 0 {
        return None;
    }
    Some(state != libc::TIME_ERROR)
}

/// Whether the kernel would let us send to `to` (a route exists; broadcast needs
/// SO_BROADCAST), and from which local address. A UDP `connect` checks both and sends
/// nothing. A default route satisfies it: the source address shows which interface.
pub fn probe_route(
    bind: SocketAddr,
    to: SocketAddr,
    broadcast: bool,
) -> Result<std::net::IpAddr, String> {
    let local: SocketAddr = match (bind, to) {
        (SocketAddr::V4(_), SocketAddr::V4(_)) => (std::net::Ipv4Addr::UNSPECIFIED, 0).into(),
        _ => (std::net::Ipv6Addr::UNSPECIFIED, 0).into(),
    };
    let s = UdpSocket::bind(local).map_err(|e| e.to_string())?;
    s.set_broadcast(broadcast).map_err(|e| e.to_string())?;
    s.connect(to).map_err(|e| {
        if e.kind() == std::io::ErrorKind::PermissionDenied && !broadcast {
            format!("{e}: a broadcast address needs peers.broadcast = true")
        } else if e.raw_os_error() == Some(libc::ENETUNREACH) {
            format!(
                "{e}: no route; is the mesh radio's interface up with an address on that subnet?"
            )
        } else {
            e.to_string()
        }
    })?;
    s.local_addr().map(|a| a.ip()).map_err(|e| e.to_string())
}

fn unix_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

// ---------------------------------------------------------------------------------------
// The watch loop.

/// One command in flight, with its retries.
struct Pending {
    cmd: MavCmd,
    params: [f32; 7],
    sent_at: Instant,
    sends: u32,
    /// Which stream (index) or None for the SYSTEM_TIME request.
    stream: Option<usize>,
}

fn peer_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    })
}

fn is_supported(ap: MavAutopilot) -> bool {
    matches!(
        ap,
        MavAutopilot::MAV_AUTOPILOT_PX4 | MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
    )
}

/// The FC side of the check: observations, and the stream requests.
struct FcWatch {
    sysid: u8,
    interval_us: f32,
    command_s: f64,
    retries: u32,
    obs: FcObs,
    pending: Option<Pending>,
    time_asked: bool,
}

impl FcWatch {
    fn on_frame(&mut self, (f, at): Received) {
        self.obs.frames += 1;
        if f.signed {
            self.obs.signed += 1;
        }
        let ours =
            f.header.system_id == u32::from(self.sysid) && f.header.component_id == COMP_AUTOPILOT;
        match &f.msg {
            MavMessage::HEARTBEAT(h)
                if !matches!(
                    h.mavtype,
                    MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER
                ) =>
            {
                if ours && is_supported(h.autopilot) {
                    self.obs.heartbeats += 1;
                    self.obs.last_hb = Some((at, h.clone()));
                } else if ours {
                    self.obs.unsupported = Some(h.autopilot);
                } else if is_supported(h.autopilot) {
                    let sys = u8::try_from(f.header.system_id).unwrap_or(0);
                    self.obs
                        .other_autopilots
                        .insert((sys, f.header.component_id));
                }
            }
            _ if !ours => {}
            MavMessage::GLOBAL_POSITION_INT(d) => {
                let fix = (-900_000_000..=900_000_000).contains(&d.lat)
                    && (-1_800_000_000..=1_800_000_000).contains(&d.lon)
                    && !(d.lat == 0 && d.lon == 0);
                if fix {
                    self.obs.fix = Some((at, d.clone()));
                } else {
                    self.obs.no_fix += 1;
                }
                self.count(GLOBAL_POSITION_INT_DATA::ID, d.time_boot_ms, at);
            }
            MavMessage::LOCAL_POSITION_NED(d) => {
                self.count(LOCAL_POSITION_NED_DATA::ID, d.time_boot_ms, at);
            }
            MavMessage::SYSTEM_TIME(d) => self.obs.system_time = Some((d.clone(), unix_us())),
            MavMessage::COMMAND_ACK(a) => {
                let Some(p) = self.pending.as_mut().filter(|p| p.cmd == a.command) else {
                    return;
                };
                if a.result == MavResult::MAV_RESULT_IN_PROGRESS {
                    p.sent_at = at;
                    return;
                }
                let outcome = CmdOutcome::Acked(a.result);
                match p.stream {
                    Some(i) => {
                        self.obs.streams[i].request = outcome;
                        self.obs.streams[i].restart();
                    }
                    None => self.obs.time_request = outcome,
                }
                self.pending = None;
            }
            _ => {}
        }
    }

    fn count(&mut self, id: u32, boot_ms: u32, at: Instant) {
        if let Some(s) = self.obs.streams.iter_mut().find(|s| s.id == id)
            && s.request.settled()
        {
            s.on_message(boot_ms, at);
        }
    }

    /// Commands due now.
    fn poll(&mut self, now: Instant) -> Vec<MavMessage> {
        let mut out = Vec::new();
        let Some((_, hb)) = &self.obs.last_hb else {
            return out;
        };
        let autopilot = hb.autopilot;
        if let Some(p) = self.pending.as_mut() {
            if age(now, p.sent_at) < self.command_s {
                return out;
            }
            if p.sends <= self.retries {
                let conf = u8::try_from(p.sends).unwrap_or(u8::MAX);
                out.push(commands::command_long(self.sysid, p.cmd, p.params, conf));
                p.sends += 1;
                p.sent_at = now;
                return out;
            }
            match p.stream {
                Some(i) => {
                    self.obs.streams[i].request = CmdOutcome::NoAck;
                    self.obs.streams[i].restart();
                }
                None => self.obs.time_request = CmdOutcome::NoAck,
            }
            self.pending = None;
        }
        if let Some(i) = self
            .obs
            .streams
            .iter()
            .position(|s| s.request == CmdOutcome::NotSent)
        {
            let id = self.obs.streams[i].id;
            let c = Command::set_message_interval(id, self.interval_us);
            self.send(now, &mut out, c.cmd, c.params, Some(i));
            self.obs.streams[i].request = CmdOutcome::Waiting;
            return out;
        }
        let failed = self
            .obs
            .streams
            .iter()
            .any(|s| s.request != CmdOutcome::Acked(MavResult::MAV_RESULT_ACCEPTED));
        if failed
            && autopilot == MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
            && !self.obs.fallback_sent
        {
            self.obs.fallback_sent = true;
            out.push(fallback_stream(self.sysid, self.interval_us));
            for s in &mut self.obs.streams {
                s.restart();
            }
        }
        if !self.time_asked && self.obs.system_time.is_none() {
            self.time_asked = true;
            let c = Command::request_message(SYSTEM_TIME_DATA::ID);
            self.send(now, &mut out, c.cmd, c.params, None);
            self.obs.time_request = CmdOutcome::Waiting;
        }
        out
    }

    fn send(
        &mut self,
        now: Instant,
        out: &mut Vec<MavMessage>,
        cmd: MavCmd,
        params: [f32; 7],
        stream: Option<usize>,
    ) {
        out.push(commands::command_long(self.sysid, cmd, params, 0));
        self.pending = Some(Pending {
            cmd,
            params,
            sent_at: now,
            sends: 1,
            stream,
        });
    }

    /// Nothing more to learn from the FC: streams measured long enough, time settled.
    fn settled(&self) -> bool {
        let streams = self
            .obs
            .streams
            .iter()
            .all(|s| s.request.settled() && s.wall_window_s() >= MIN_STREAM_WINDOW_S);
        let time = self.obs.system_time.is_some() || self.obs.time_request.settled();
        streams && time && self.pending.is_none()
    }
}

fn fallback_stream(sysid: u8, interval_us: f32) -> MavMessage {
    commands::request_position_stream(sysid, (1e6 / interval_us).round() as u16)
}

/// The peer side of the check.
struct PeerWatch {
    sysid: u8,
    vehicles: Vec<u8>,
    obs: PeerObs,
    /// Our recent frames, to tell our own echo from another node using our id.
    sent: VecDeque<Vec<u8>>,
    buf: Vec<u8>,
}

impl PeerWatch {
    fn on_frame(&mut self, (f, _at): Received) {
        self.obs.frames += 1;
        if f.signed {
            self.obs.signed += 1;
        }
        let Ok(sys) = u8::try_from(f.header.system_id) else {
            return;
        };
        if sys == self.sysid {
            self.buf.clear();
            proto::encode(f.header, &f.msg, &mut self.buf);
            if self.sent.iter().any(|s| *s == self.buf) {
                self.obs.own_echo += 1;
            } else {
                self.obs.own_impostor += 1;
            }
        } else if self.vehicles.contains(&sys) {
            *self.obs.heard.entry(sys).or_default() += 1;
        } else {
            *self.obs.strangers.entry(sys).or_default() += 1;
        }
    }
    fn note_sent(&mut self, bytes: &[u8]) {
        // Compared with what comes back re-encoded unsigned (see `on_frame`).
        let plain = match proto::decode(bytes) {
            Ok((f, _)) => {
                let mut b = Vec::new();
                proto::encode(f.header, &f.msg, &mut b);
                b
            }
            Err(_) => bytes.to_vec(),
        };
        self.sent.push_back(plain);
        while self.sent.len() > 64 {
            self.sent.pop_front();
        }
    }
    fn all_heard(&self) -> bool {
        self.vehicles
            .iter()
            .all(|v| *v == self.sysid || self.obs.heard.contains_key(v))
    }
}

fn open_hint(e: &str) -> &'static str {
    if e.contains("in use") {
        " (is `cmufc run` already running for this vehicle? stop it first)"
    } else {
        ""
    }
}

/// Runs `cmufc check`.
pub fn run_cmd(a: CheckArgs) -> anyhow::Result<ExitCode> {
    crate::init_tracing();
    anyhow::ensure!(
        a.timeout.is_finite() && (1.0..=600.0).contains(&a.timeout),
        "--timeout must be within 1..=600 s"
    );
    anyhow::ensure!(
        a.connect_timeout.is_finite() && (0.0..=600.0).contains(&a.connect_timeout),
        "--connect-timeout must be within 0..=600 s"
    );
    // Config: exactly what `cmufc run` checks before it opens a link.
    let loaded = DaemonConfig::load(&a.config)
        .map_err(|e| format!("{e}"))
        .and_then(|cfg| {
            let ctx = LawContext::new(&cfg.mission())
                .map_err(|e| format!("{}: mission: {e}", a.config.display()))?;
            let ctx = Arc::new(ctx);
            Agent::new(
                ctx.clone(),
                AgentConfig::new(cfg.sysid, cfg.mission.vehicles.clone()),
            )
            .map_err(|e| format!("{}: {e}", a.config.display()))?;
            Ok((cfg, ctx))
        });
    let (cfg, ctx) = match loaded {
        Ok(x) => x,
        Err(e) => {
            let mut items = vec![item("config", Status::Fail, e)];
            for n in [
                "FC link",
                "FC heartbeat",
                "position",
                "streams",
                "peer link",
                "peers",
                "signing",
                "fence",
                "time sync",
                "log folder",
            ] {
                items.push(item(n, Status::Skip, "no valid config"));
            }
            print!("{}", render(&items));
            return Ok(ExitCode::from(1));
        }
    };
    // The fence exactly as the companion builds it, on the planned route.
    let fence = cmufc_core::fence::Fence::new(
        &cfg.fence,
        cmufc_core::fence::MissionShape {
            route: &ctx.route.points,
            extent_m: ctx.formation.radius(),
            altitude_m: ctx.mission.altitude_m,
        },
    )
    .map_err(|e| e.to_string());
    println!(
        "cmufc check: {} (sysid {}): watching the FC and peer links for up to {} s",
        a.config.display(),
        cfg.sysid,
        a.timeout
    );

    // Log folder and clock: local, checked once.
    let abs = std::env::current_dir()
        .map(|d| d.join(&cfg.log.dir))
        .unwrap_or_else(|_| cfg.log.dir.clone());
    let writable = probe_writable(&cfg.log.dir);
    let log = LogObs {
        dir: cfg.log.dir.clone(),
        abs,
        enabled: cfg.log.enabled,
        free_bytes: writable
            .as_ref()
            .ok()
            .and_then(|_| free_bytes(&cfg.log.dir)),
        writable,
    };

    // Links.
    let mut fcw = FcWatch {
        sysid: cfg.sysid,
        interval_us: (1e6 / cfg.rates.fc_position_hz.clamp(10.0, 100.0)) as f32,
        command_s: cfg.timeouts.command_s,
        retries: cfg.timeouts.command_retries,
        obs: FcObs::default(),
        pending: None,
        time_asked: false,
    };
    // Opened on a thread: a `tcpin` link waits for its client without a time limit, and
    // the check must end in bounded time.
    let (otx, orx) = std::sync::mpsc::channel();
    // Signing: the same key, link id and timestamp file `cmufc run` will use.
    let mut sobs = SigningObs {
        key_file: cfg.signing.key_file.clone(),
        link_id: cfg.signing_link_id(),
        fc: cfg.signing.fc,
        required: cfg.signing.required,
        ..SigningObs::default()
    };
    let peer_signing = match crate::keys::peer_signing(&cfg) {
        Ok(Some(ps)) => {
            sobs.key = Some(Ok(ps.key.key_id()));
            let path = cfg.signing_timestamp_file();
            let dir = path
                .parent()
                .filter(|d| !d.as_os_str().is_empty())
                .unwrap_or(Path::new("."))
                .to_path_buf();
            sobs.timestamp = Some((path, ps.stored, probe_writable(&dir)));
            Some(ps)
        }
        Ok(None) => None,
        Err(e) => {
            sobs.key = Some(Err(format!("{e:#}")));
            None
        }
    };
    let fc_signing = crate::keys::fc_signing(&cfg).ok().flatten();
    let (conn, connect) = (cfg.fc.connection.clone(), a.connect_timeout);
    std::thread::spawn(move || {
        let _ = otx.send(FcLink::open_signed(
            &conn,
            Duration::from_secs_f64(connect),
            fc_signing,
        ));
    });
    let wait = if cfg.fc.connection.starts_with("tcpin:") {
        a.timeout
    } else {
        a.connect_timeout + 2.0
    };
    let mut fc = match orx.recv_timeout(Duration::from_secs_f64(wait)) {
        Ok(Ok(l)) => {
            fcw.obs.open = Ok(());
            Some(l)
        }
        Ok(Err(e)) => {
            let e = format!("{e:#}");
            fcw.obs.open = Err(format!(
                "{e}{} (retried for {} s)",
                open_hint(&e),
                a.connect_timeout
            ));
            None
        }
        Err(_) => {
            fcw.obs.open = Err(format!(
                "{}: not open after {wait} s (tcpin: no client connected)",
                cfg.fc.connection
            ));
            None
        }
    };
    let mut pw = PeerWatch {
        sysid: cfg.sysid,
        vehicles: cfg.mission.vehicles.clone(),
        obs: PeerObs::default(),
        sent: VecDeque::new(),
        buf: Vec::with_capacity(300),
    };
    let mut peers = match PeerLink::open_signed(
        cfg.peers.bind,
        cfg.peers.send_to.clone(),
        cfg.peers.broadcast,
        peer_signing,
    ) {
        Ok(l) => {
            pw.obs.open = Some(Ok(()));
            pw.obs.routes = cfg
                .peers
                .send_to
                .iter()
                .map(|&to| (to, probe_route(cfg.peers.bind, to, cfg.peers.broadcast)))
                .collect();
            Some(l)
        }
        Err(e) => {
            let e = format!("{e:#}");
            pw.obs.open = Some(Err(format!("{e}{}", open_hint(&e))));
            None
        }
    };

    // Watch.
    let start = Instant::now();
    let deadline = start + Duration::from_secs_f64(a.timeout);
    let mut next_hb = start;
    let mut next_eval = start + Duration::from_secs(1);
    let early = |fcw: &FcWatch, pw: &PeerWatch, items: &[Item]| {
        ready(items) && fcw.settled() && pw.all_heard()
    };
    loop {
        let now = Instant::now();
        if let Some(l) = fc.as_mut() {
            while let Ok(r) = l.rx.try_recv() {
                fcw.on_frame(r);
            }
            for m in fcw.poll(now) {
                l.send(cfg.sysid, COMP_ONBOARD, &m);
            }
            if let Ok(s) = l.stats.lock() {
                fcw.obs.undecodable = s.crc_errors + s.unknown;
            }
        }
        if let Some(l) = peers.as_mut() {
            while let Ok(r) = l.rx.try_recv() {
                pw.on_frame(r);
            }
            if let Ok(s) = l.auth.lock() {
                sobs.auth = *s;
            }
            if now >= next_hb {
                next_hb += Duration::from_secs(1);
                let bytes = l.send(cfg.sysid, COMP_ONBOARD, &peer_heartbeat()).to_vec();
                pw.note_sent(&bytes);
            }
        }
        let watched_s = age(now, start);
        if now >= deadline || now >= next_eval {
            next_eval = now + Duration::from_millis(100);
            let items = evaluate(&Observed {
                cfg: &cfg,
                route: (ctx.route.length(), ctx.route_fallback),
                fence: fence.clone(),
                args: &a,
                fc: &fcw.obs,
                peers: &pw.obs,
                log: &log,
                signing: &sobs,
                clock: ClockObs {
                    unix_s: unix_us() as f64 * 1e-6,
                    kernel_synced: kernel_clock_synced(),
                },
                now,
                watched_s,
            });
            if now >= deadline || early(&fcw, &pw, &items) {
                print!("{}", render(&items));
                return Ok(if ready(&items) {
                    ExitCode::SUCCESS
                } else {
                    ExitCode::from(1)
                });
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> DaemonConfig {
        let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/vehicle.example.toml");
        DaemonConfig::load(&p).unwrap()
    }

    fn args() -> CheckArgs {
        CheckArgs {
            config: "v.toml".into(),
            timeout: 10.0,
            allow_missing_peers: false,
            min_free_mb: 512,
            connect_timeout: 3.0,
        }
    }

    fn hb(ap: MavAutopilot, custom_mode: u32, armed: bool) -> HEARTBEAT_DATA {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: ap,
            base_mode,
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        }
    }

    /// A vehicle where everything is fine, at `now`.
    fn healthy(cfg: &DaemonConfig, now: Instant) -> (FcObs, PeerObs, LogObs) {
        let mut fc = FcObs {
            open: Ok(()),
            frames: 1000,
            heartbeats: 5,
            last_hb: Some((now, hb(MavAutopilot::MAV_AUTOPILOT_PX4, 3 << 16, false))),
            ..FcObs::default()
        };
        let (lat, lon, alt) = cfg.mission.origin.to_mavlink_int([10.0, 20.0, 0.0]);
        fc.fix = Some((
            now,
            GLOBAL_POSITION_INT_DATA {
                lat,
                lon,
                alt,
                ..Default::default()
            },
        ));
        let t0 = now - Duration::from_secs(4);
        for s in &mut fc.streams {
            s.request = CmdOutcome::Acked(MavResult::MAV_RESULT_ACCEPTED);
            for k in 0..=200u32 {
                s.on_message(1000 + k * 20, t0 + Duration::from_millis(u64::from(k) * 20));
            }
        }
        let mut peers = PeerObs {
            open: Some(Ok(())),
            ..PeerObs::default()
        };
        for v in [2, 3, 4, 5] {
            peers.heard.insert(v, 10);
        }
        let log = LogObs {
            dir: "/var/lib/cmufc/logs".into(),
            abs: "/var/lib/cmufc/logs".into(),
            enabled: true,
            writable: Ok(()),
            free_bytes: Some(10 << 30),
        };
        (fc, peers, log)
    }

    fn eval(
        cfg: &DaemonConfig,
        a: &CheckArgs,
        fc: &FcObs,
        peers: &PeerObs,
        log: &LogObs,
        now: Instant,
    ) -> Vec<Item> {
        evaluate(&Observed {
            cfg,
            route: (1800.0, false),
            fence: Ok(fence_of(cfg)),
            args: a,
            fc,
            peers,
            log,
            signing: &signed(),
            clock: ClockObs {
                unix_s: 1.8e9,
                kernel_synced: Some(true),
            },
            now,
            watched_s: 10.0,
        })
    }

    /// The signing of a vehicle whose formation key loaded and verifies its peers.
    fn signed() -> SigningObs {
        let mut s = SigningObs {
            key_file: Some("/etc/cmufc/formation.key".into()),
            key: Some(Ok("1a2b3c4d".into())),
            link_id: 1,
            required: true,
            timestamp: Some(("/var/lib/cmufc/ts".into(), 42, Ok(()))),
            ..SigningObs::default()
        };
        s.auth.verified = 120;
        s
    }

    /// The fence the companion builds for `cfg`, on the straight route.
    fn fence_of(cfg: &DaemonConfig) -> Option<cmufc_core::fence::Fence> {
        let m = cfg.mission();
        let f = cmufc_core::formation::Formation::new(m.shape, m.topology, m.uavs, m.spacing_m);
        cmufc_core::fence::Fence::new(
            &cfg.fence,
            cmufc_core::fence::MissionShape {
                route: &[m.start, m.target],
                extent_m: f.radius(),
                altitude_m: m.altitude_m,
            },
        )
        .unwrap()
    }

    fn status(items: &[Item], name: &str) -> Status {
        items.iter().find(|i| i.name == name).unwrap().status
    }

    #[test]
    fn check_healthy_vehicle_is_ready() {
        let (c, a, now) = (cfg(), args(), Instant::now());
        let (fc, peers, log) = healthy(&c, now);
        let items = eval(&c, &a, &fc, &peers, &log, now);
        assert!(ready(&items), "{}", render(&items));
        assert_eq!(status(&items, "signing"), Status::Ok);
        assert_eq!(status(&items, "fence"), Status::Ok);
        assert_eq!(status(&items, "time sync"), Status::Warn);
        let text = render(&items);
        // The example's fence: the 1800 m route, the V's extent and 150 m each side.
        assert!(
            text.contains("route corridor 1800 m long (1 segment)")
                && text.contains("ceiling 130 m"),
            "{text}"
        );
        assert!(
            text.contains("PX4 (QUADROTOR), mode POSCTL, disarmed"),
            "{text}"
        );
        assert!(text.contains("GLOBAL_POSITION_INT 50.0 Hz"), "{text}");
        assert!(text.contains("22 m from [mission.origin]"), "{text}");
        assert!(text.ends_with("READY\n"), "{text}");
    }

    #[test]
    fn check_each_fault_fails_its_item_with_a_reason() {
        let (c, a, now) = (cfg(), args(), Instant::now());
        let later = now + Duration::from_secs(5);
        type Fault = fn(&mut FcObs, &mut PeerObs, &mut LogObs);
        let cases: [(&str, &str, Fault); 8] = [
            ("FC heartbeat", "MAV_SYS_ID", |fc, _, _| {
                fc.last_hb = None;
                fc.other_autopilots.insert((2, 1));
            }),
            ("FC heartbeat", "wrong baud", |fc, _, _| {
                fc.last_hb = None;
                fc.frames = 0;
                fc.undecodable = 40;
            }),
            ("position", "without a fix", |fc, _, _| {
                fc.fix = None;
                fc.no_fix = 3;
            }),
            ("position", "wrong [mission.origin]", |fc, _, _| {
                let d = &mut fc.fix.as_mut().unwrap().1;
                d.lat += 10_000_000;
            }),
            ("streams", "LOCAL_POSITION_NED at 25.0 Hz", |fc, _, _| {
                let s = &mut fc.streams[1];
                let t0 = s.first.unwrap().1;
                s.restart();
                for k in 0..=100u32 {
                    s.on_message(k * 40, t0 + Duration::from_millis(u64::from(k) * 40));
                }
            }),
            ("peers", "missing 4, 5", |_, p, _| {
                p.heard.remove(&4);
                p.heard.remove(&5);
            }),
            ("peers", "another node uses it", |_, p, _| {
                p.own_impostor = 3
            }),
            ("log folder", "only 100 MiB", |_, _, l| {
                l.free_bytes = Some(100 << 20)
            }),
        ];
        for (name, why, fault) in cases {
            let (mut fc, mut p, mut l) = healthy(&c, now);
            fault(&mut fc, &mut p, &mut l);
            let items = eval(&c, &a, &fc, &p, &l, now);
            let text = render(&items);
            assert_eq!(status(&items, name), Status::Fail, "{name}: {text}");
            assert!(!ready(&items));
            assert!(text.contains(why), "{name}: want {why:?} in\n{text}");
            assert!(text.contains("NOT READY: 1 failing item\n"), "{text}");
        }
        // Stale heartbeat and position: evaluated later without new data.
        let (fc, p, l) = healthy(&c, now);
        let items = eval(&c, &a, &fc, &p, &l, later);
        assert_eq!(status(&items, "FC heartbeat"), Status::Fail);
        assert_eq!(status(&items, "position"), Status::Fail);
    }

    #[test]
    fn check_missing_peers_are_a_warning_when_allowed() {
        let (c, now) = (cfg(), Instant::now());
        let a = CheckArgs {
            allow_missing_peers: true,
            ..args()
        };
        let (fc, mut p, l) = healthy(&c, now);
        p.heard.clear();
        let items = eval(&c, &a, &fc, &p, &l, now);
        assert_eq!(status(&items, "peers"), Status::Warn);
        assert!(ready(&items));
        assert!(render(&items).contains("heard none of 4; missing 2, 3, 4, 5"));
    }

    #[test]
    fn check_time_sync_compares_the_fc_unix_time() {
        let (c, a, now) = (cfg(), args(), Instant::now());
        let (mut fc, p, l) = healthy(&c, now);
        let local = 1_800_000_000_000_000u64;
        for (fc_us, want) in [
            (local - 200_000, Status::Ok),
            (local - 5_000_000, Status::Fail),
            (0, Status::Warn),
        ] {
            fc.system_time = Some((
                SYSTEM_TIME_DATA {
                    time_unix_usec: fc_us,
                    time_boot_ms: 1,
                },
                local,
            ));
            let items = eval(&c, &a, &fc, &p, &l, now);
            assert_eq!(status(&items, "time sync"), want, "{}", render(&items));
        }
        let items = evaluate(&Observed {
            cfg: &c,
            route: (1.0, false),
            fence: Ok(None),
            args: &a,
            fc: &fc,
            peers: &p,
            log: &l,
            signing: &SigningObs::default(),
            clock: ClockObs {
                unix_s: 1000.0,
                kernel_synced: None,
            },
            now,
            watched_s: 1.0,
        });
        assert_eq!(status(&items, "time sync"), Status::Fail);
    }

    #[test]
    fn check_signing_row_reports_the_real_state() {
        let (c, a, now) = (cfg(), args(), Instant::now());
        let (fc, p, l) = healthy(&c, now);
        let row = |s: &SigningObs| {
            let items = evaluate(&Observed {
                cfg: &c,
                route: (1.0, false),
                fence: Ok(None),
                args: &a,
                fc: &fc,
                peers: &p,
                log: &l,
                signing: s,
                clock: ClockObs {
                    unix_s: 1.8e9,
                    kernel_synced: Some(true),
                },
                now,
                watched_s: 10.0,
            });
            items.into_iter().find(|i| i.name == "signing").unwrap()
        };
        // Off and accepted (signing.required = false): a warning that says so.
        let off = row(&SigningObs::default());
        assert_eq!(off.status, Status::Warn);
        assert!(
            off.detail.starts_with(
                "off ([signing] key_file not set; accepted by signing.required = false)"
            ),
            "{}",
            off.detail
        );
        // Off and required (the default): not ready, and the fix is named.
        let refused = row(&SigningObs {
            required: true,
            ..SigningObs::default()
        });
        assert_eq!(refused.status, Status::Fail);
        for fix in [
            "cmufc keygen --out /etc/cmufc/formation.key",
            "key_file",
            "required = false",
        ] {
            assert!(refused.detail.contains(fix), "{fix}: {}", refused.detail);
        }
        // On, all verified.
        let mut on = SigningObs {
            key_file: Some("/etc/cmufc/formation.key".into()),
            key: Some(Ok("1a2b3c4d".into())),
            link_id: 1,
            timestamp: Some(("/var/lib/cmufc/ts".into(), 42, Ok(()))),
            ..SigningObs::default()
        };
        on.auth.verified = 120;
        let ok = row(&on);
        assert_eq!(ok.status, Status::Ok, "{}", ok.detail);
        assert!(ok.detail.contains("on: key /etc/cmufc/formation.key (id 1a2b3c4d), link id 1; peer frames verified 120"), "{}", ok.detail);
        assert!(ok.detail.contains("(stored 42)"), "{}", ok.detail);
        // Refused frames from a member: a warning that names it.
        on.auth.unsigned = 7;
        on.auth.refused_from[0] |= 1 << 3;
        let warn = row(&on);
        assert_eq!(warn.status, Status::Warn);
        assert!(warn.detail.contains("unsigned 7"), "{}", warn.detail);
        assert!(
            warn.detail.contains("formation members 3"),
            "{}",
            warn.detail
        );
        // A key that does not load, or a timestamp folder that cannot be written: fail.
        let bad = SigningObs {
            key: Some(Err("signing.key_file k: permissions 0o644".into())),
            ..on.clone()
        };
        assert_eq!(row(&bad).status, Status::Fail);
        let ro = SigningObs {
            timestamp: Some(("/ro/ts".into(), 0, Err("read-only".into()))),
            ..on
        };
        assert_eq!(row(&ro).status, Status::Fail);
    }

    #[test]
    fn check_probes_a_real_folder_and_refuses_proc() {
        let d = std::env::temp_dir().join(format!("cmufc-check-unit-{}", std::process::id()));
        assert_eq!(probe_writable(&d), Ok(()));
        assert!(free_bytes(&d).is_some_and(|b| b > 0));
        let _ = std::fs::remove_dir_all(&d);
        assert!(probe_writable(Path::new("/proc/cmufc-nope")).is_err());
    }

    #[test]
    fn check_route_probe_needs_broadcast_for_a_broadcast_address() {
        let bind: SocketAddr = "0.0.0.0:0".parse().unwrap();
        let lo: SocketAddr = "127.0.0.1:14600".parse().unwrap();
        assert_eq!(
            probe_route(bind, lo, false),
            Ok(std::net::Ipv4Addr::LOCALHOST.into())
        );
        let bcast: SocketAddr = "255.255.255.255:14600".parse().unwrap();
        let e = probe_route(bind, bcast, false).unwrap_err();
        // Where no interface routes broadcast at all (a network namespace with only
        // loopback), the kernel says so before it checks SO_BROADCAST.
        assert!(
            e.contains("peers.broadcast = true") || e.contains("no route"),
            "{e}"
        );
    }

    #[test]
    fn check_mode_names() {
        use MavAutopilot::*;
        assert_eq!(mode_name(MAV_AUTOPILOT_PX4, 6 << 16), "OFFBOARD");
        assert_eq!(
            mode_name(MAV_AUTOPILOT_PX4, 4 << 16 | 3 << 24),
            "AUTO.LOITER"
        );
        assert_eq!(mode_name(MAV_AUTOPILOT_ARDUPILOTMEGA, 4), "GUIDED");
        assert_eq!(mode_name(MAV_AUTOPILOT_ARDUPILOTMEGA, 0), "STABILIZE");
    }
}
