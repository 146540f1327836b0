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

mod observed;
mod probes;
mod verdicts;
mod watch;

pub use observed::*;
pub use probes::*;
pub use verdicts::*;
use watch::*;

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
                AgentConfig::new(cfg.id(), cfg.mission.vehicles.clone()),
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
                "link quality",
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
        id: cfg.id(),
        vehicles: cfg.mission.vehicles.clone(),
        obs: PeerObs::default(),
        sent: VecDeque::new(),
        buf: Vec::with_capacity(300),
        t0: std::time::Instant::now(),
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
mod tests;
