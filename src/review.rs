//! `cmufc review DIR | LOG.tlog...`: metrics, plots and a self-contained HTML report from
//! the vehicles' MAVLink logs, the same for a `cmufc sim --out DIR` folder and for the
//! onboard daemons' logs (each `.tlog` with its `.json` [`Sidecar`] beside it).
//!
//! What is read from each vehicle's log:
//! - its own FC's `GLOBAL_POSITION_INT` (system = the vehicle, component 1): position,
//!   converted with the mission origin, and horizontal velocity;
//! - its companion's decisions (`NAMED_VALUE_FLOAT`, component 191): `TICK` opens one
//!   control tick, then `SCALE`, `RC`, `SLOT_N`/`SLOT_E`, `ESCAPE`, `SAFETY`, ...; `READY`;
//!   `STATUSTEXT` events of the FC and of the companion;
//! - its outgoing peer frames and the formation's frames it received (radio counts).
//!
//! Nothing the simulator alone writes (`summary.json`, `trace.csv`) is used.
//!
//! Time is `(t_us - base_us) / 1e6` with the earliest sidecar `base_us` (the simulator's
//! t = 0, or the first daemon's start), so every vehicle shares one clock. The formation is
//! sampled on a common 20 Hz grid of that clock, over the span where every vehicle has a
//! position: each vehicle's latest fix at or before the grid time. Connectivity, lambda_2,
//! link ratios, distances and the l_min counts are per grid step: `uav_distance_violations`
//! and `obstacle_clearance_violations` count grid-step pairs, not physics steps as in
//! `cmufc sim`, so the counts of the same flight are smaller (the simulator's physics runs
//! at 40 Hz). R_c is recomputed from the positions with the mission's channel model.

use crate::plot::{register_embedded_font, series_colour, tick_label};
use crate::simcmd::known;
use crate::simlog::Sidecar;
use anyhow::{Context, Result, anyhow, bail};
use cmufc_core::geo::{Ne, ne};
use cmufc_core::graph::algebraic_connectivity;
use cmufc_core::law::LawContext;
use cmufc_core::mavlink::dialects::ardupilotmega::STATUSTEXT_DATA;
use cmufc_core::mission::Mission;
use cmufc_core::proto::{COMP_AUTOPILOT, COMP_ONBOARD, DecodeStats, MavMessage};
use cmufc_core::tlog::Decision;
use cmufc_sitl::metrics::{
    Announcement, FlightMetrics, OWN_ID_COUNTER, Reassembler, RepairTally, RunFacts, Summary,
};
use plotters::chart::MeshStyle;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// Arguments of `cmufc review`.
#[derive(clap::Args, Debug)]
pub struct ReviewArgs {
    /// A run folder (vehicle .tlog files, each with its .json sidecar), or .tlog files.
    #[arg(required = true, value_name = "DIR|TLOG")]
    pub inputs: Vec<PathBuf>,
    /// Output folder (default: the run folder, or the folder of the first log).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Rate of the common review grid, Hz.
pub const GRID_HZ: f64 = 20.0;
/// Period of the review grid, microseconds.
const GRID_US: i64 = 50_000;
/// A vehicle counts as stopped below this horizontal speed, m/s.
const ARRIVAL_SPEED: f64 = 1.0;
/// Runs of ESCAPE / SAFETY / TICK = 0 closer than this merge into one event, microseconds.
const MERGE_GAP_US: u64 = 1_000_000;
/// Largest number of points of one plotted series (longer series are thinned evenly).
const MAX_POINTS: usize = 4000;
/// Most events listed in report.html.
const MAX_LISTED_EVENTS: usize = 500;

const FONT: &str = "sans-serif";
const WIDTH: u32 = 1400;
const LEGEND_W: u32 = 270;
const GOLD: RGBColor = RGBColor(255, 196, 0);
const OBSTACLE: RGBColor = RGBColor(175, 175, 175);
const PLANNED: RGBColor = RGBColor(110, 110, 110);
const SHADE: RGBColor = RGBColor(250, 212, 212);
const ESCAPE_C: RGBColor = RGBColor(150, 90, 200);
const SAFETY_C: RGBColor = RGBColor(240, 140, 30);
const STATUS_C: RGBColor = RGBColor(40, 40, 40);
const READY_C: RGBColor = RGBColor(0, 130, 60);
const STALE_C: RGBColor = RGBColor(214, 39, 40);
const FENCE_C: RGBColor = RGBColor(120, 60, 20);

// ---------------------------------------------------------------------------------------
// Reading the logs

/// One own-FC position fix.
#[derive(Debug, Clone, Copy)]
struct Fix {
    t_us: u64,
    pos: Ne,
    vel: Ne,
}

/// One control tick's decisions.
#[derive(Debug, Clone, Copy)]
struct Tick {
    t_us: u64,
    /// A setpoint was computed (TICK = 1).
    ok: bool,
    /// Opened by a TICK record (not implicitly by a later decision).
    opened: bool,
    scale: Option<f64>,
    slot_n: Option<f64>,
    slot_e: Option<f64>,
    escape: bool,
    safety: bool,
    /// The mission fence changed the setpoint (`FENCE_CUT`).
    fence: bool,
}

impl Tick {
    fn new(t_us: u64, ok: bool) -> Self {
        Self {
            t_us,
            ok,
            opened: false,
            scale: None,
            slot_n: None,
            slot_e: None,
            escape: false,
            safety: false,
            fence: false,
        }
    }
    fn slot(&self) -> Option<Ne> {
        Some(ne(self.slot_n?, self.slot_e?))
    }
}

/// A STATUSTEXT of the vehicle's FC or companion.
#[derive(Debug, Clone)]
struct Status {
    t_us: u64,
    from_fc: bool,
    severity: String,
    text: String,
}

/// One log file (a daemon rotates its log into `<stem>.tlog`, `<stem>-001.tlog`, ...).
struct Part {
    path: PathBuf,
    bytes: u64,
    stats: DecodeStats,
    /// Times of the first and the last record, Unix microseconds.
    span: Option<(u64, u64)>,
    fixes: usize,
    ticks: usize,
    /// The daemon's input counters (`RJ_*`, `SIG_OK`) as last logged in this file: counts
    /// since that daemon started.
    counters: std::collections::BTreeMap<String, f64>,
    /// The daemon run this file belongs to: its sidecar's `base_us`.
    base_us: u64,
}

impl Part {
    /// The refused-input counters that are not zero, as "RJ_FLOOD 12, RJ_CRC 1"; our own
    /// broadcast echo (`RJ_OWNID`) is left out, it counts all the time.
    fn refused(&self) -> String {
        let v: Vec<String> = self
            .counters
            .iter()
            .filter(|(k, x)| k.starts_with("RJ_") && *k != OWN_ID_COUNTER && **x > 0.0)
            .map(|(k, x)| format!("{k} {x}"))
            .collect();
        if v.is_empty() {
            "-".into()
        } else {
            v.join(", ")
        }
    }
}

/// Everything the review takes from one vehicle's log files.
struct Vehicle {
    id: u8,
    side: Sidecar,
    parts: Vec<Part>,
    fixes: Vec<Fix>,
    ticks: Vec<Tick>,
    /// The daemon's `DEBUG_VECT` "SLOT" (slot and scale), used when no tick logs a slot.
    slot_vects: Vec<Tick>,
    /// Times of the `EPOCH` decisions: each one assignment recomputation.
    epochs: Vec<u64>,
    /// `DISAGREE` decisions: a peer's assignment disagreed with ours.
    disagreements: u64,
    /// `FENCE` decisions: a breach of the mission fence began (true) or ended (false).
    fence: Vec<(u64, bool)>,
    /// `FENCE_CUT` decisions outside a formation tick (the climb).
    fence_cuts_outside_ticks: u64,
    ready: Vec<(u64, bool)>,
    texts: Vec<Status>,
    peer_out: u64,
    peer_in: u64,
}

impl Vehicle {
    fn tick_at(&mut self, t_us: u64) -> &mut Tick {
        if self.ticks.last().is_none_or(|t| t.t_us != t_us) {
            self.ticks.push(Tick::new(t_us, true));
        }
        let n = self.ticks.len();
        &mut self.ticks[n - 1]
    }

    fn decision(&mut self, t_us: u64, d: Decision) {
        match d {
            Decision::Tick(computed) => self.ticks.push(Tick {
                opened: true,
                ..Tick::new(t_us, computed)
            }),
            Decision::Ready(r) => self.ready.push((t_us, r)),
            Decision::Scale(x) => self.tick_at(t_us).scale = Some(x),
            Decision::SlotN(x) => self.tick_at(t_us).slot_n = Some(x),
            Decision::SlotE(x) => self.tick_at(t_us).slot_e = Some(x),
            Decision::Escape(b) => self.tick_at(t_us).escape = b,
            Decision::Safety(b) => self.tick_at(t_us).safety = b,
            Decision::Epoch(_) => self.epochs.push(t_us),
            Decision::Disagree(_) => self.disagreements += 1,
            Decision::Fence(b) => self.fence.push((t_us, b)),
            // After its tick's TICK record, or in the climb (no tick): never opens a tick.
            Decision::FenceCut(_) => match self.ticks.last_mut() {
                Some(t) if t.t_us == t_us => t.fence = true,
                _ => self.fence_cuts_outside_ticks += 1,
            },
            Decision::Counter(i, n) => {
                if let Some(p) = self.parts.last_mut() {
                    p.counters
                        .insert(cmufc_core::tlog::COUNTERS[i].to_string(), n as f64);
                }
            }
            _ => {}
        }
    }

    fn text(&mut self, t_us: u64, from_fc: bool, d: &STATUSTEXT_DATA) {
        let s = Status {
            t_us,
            from_fc,
            severity: severity_name(&d.severity),
            text: char_str(&d.text[..]),
        };
        // A daemon logs each event twice: once sent to its FC, once to its peers.
        let same = |p: &Status| p.t_us == t_us && p.from_fc == from_fc && p.text == s.text;
        if !self.texts.last().is_some_and(same) {
            self.texts.push(s);
        }
    }

    /// The first log file's name, for messages.
    fn name(&self) -> String {
        self.parts[0].path.display().to_string()
    }

    /// Appends the next log file of the same vehicle.
    fn absorb(&mut self, next: Vehicle) {
        self.parts.extend(next.parts);
        self.fixes.extend(next.fixes);
        let mut ticks = next.ticks.into_iter().peekable();
        // A file can end between a TICK and the rest of that tick's decisions.
        if let (Some(last), Some(first)) = (self.ticks.last_mut(), ticks.peek())
            && first.t_us == last.t_us
            && !first.opened
        {
            last.scale = last.scale.or(first.scale);
            last.slot_n = last.slot_n.or(first.slot_n);
            last.slot_e = last.slot_e.or(first.slot_e);
            last.escape |= first.escape;
            last.safety |= first.safety;
            last.fence |= first.fence;
            ticks.next();
        }
        self.ticks.extend(ticks);
        self.slot_vects.extend(next.slot_vects);
        self.epochs.extend(next.epochs);
        self.disagreements += next.disagreements;
        self.fence.extend(next.fence);
        self.fence_cuts_outside_ticks += next.fence_cuts_outside_ticks;
        self.ready.extend(next.ready);
        self.texts.extend(next.texts);
        self.peer_out += next.peer_out;
        self.peer_in += next.peer_in;
    }

    /// The companion's repair decisions: each `EPOCH` decision is one reassignment, and
    /// it moved a vehicle when the announcement logged with it (the STATUSTEXT "repair
    /// epoch ...", its chunks joined) lists a refill ("<id> slot <from>-><to>"), as
    /// `Agent::repairs` counts them. The decision records do not say whether a vehicle
    /// moved; the announcement does.
    fn tally_repairs(&self, k: usize, tally: &mut RepairTally) {
        let mut joined = Reassembler::default();
        let mut moved_at = Vec::new();
        let mut last_t = 0;
        let mut take = |text: Option<String>, t: u64| {
            if let Some(Announcement::Reassigned { moved: true }) =
                text.as_deref().and_then(Announcement::parse)
            {
                moved_at.push(t);
            }
        };
        for s in self.texts.iter().filter(|s| !s.from_fc) {
            take(joined.push(&s.text), last_t);
            if !s.text.starts_with("..") {
                last_t = s.t_us;
            }
        }
        take(joined.flush(), last_t);
        for t in &self.epochs {
            tally.reassigned(k, moved_at.contains(t));
        }
        for _ in 0..self.disagreements {
            tally.disagreed(k);
        }
    }

    /// Inputs this vehicle's daemons refused ([`Summary::rejected_inputs`]): the last
    /// logged `RJ_*` counters of each daemon run (they count since it started), summed,
    /// without the own-id echo; None when no file logged a counter.
    fn refused_inputs(&self) -> Option<u64> {
        let mut runs: std::collections::BTreeMap<u64, &Part> = Default::default();
        for p in self.parts.iter().filter(|p| !p.counters.is_empty()) {
            runs.insert(p.base_us, p);
        }
        if runs.is_empty() {
            return None;
        }
        let refused = |p: &Part| -> u64 {
            (p.counters.iter())
                .filter(|(k, _)| k.starts_with("RJ_") && *k != OWN_ID_COUNTER)
                .map(|(_, &x)| x.max(0.0) as u64)
                .sum()
        };
        Some(runs.values().map(|p| refused(p)).sum())
    }
}

fn char_str(b: &[u8]) -> String {
    let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).trim().to_string()
}

fn severity_name(s: &impl std::fmt::Debug) -> String {
    let d = format!("{s:?}");
    d.trim_start_matches("MAV_SEVERITY_").to_lowercase()
}

/// Decodes one log file.
fn parse(path: PathBuf, side: Sidecar, bytes: &[u8]) -> Vehicle {
    let mut stats = DecodeStats::default();
    let records = cmufc_core::tlog::read(bytes, &mut stats);
    let own = u32::from(side.sysid);
    let base_us = side.base_us;
    let formation: Vec<u32> = side.slots.iter().map(|&s| u32::from(s)).collect();
    let origin = side.mission.origin;
    let span = span_of(records.iter().map(|r| r.t_us));
    let mut v = Vehicle {
        id: side.sysid,
        side,
        parts: vec![Part {
            path,
            bytes: bytes.len() as u64,
            stats,
            span,
            fixes: 0,
            ticks: 0,
            counters: Default::default(),
            base_us,
        }],
        fixes: Vec::new(),
        ticks: Vec::new(),
        slot_vects: Vec::new(),
        epochs: Vec::new(),
        disagreements: 0,
        fence: Vec::new(),
        fence_cuts_outside_ticks: 0,
        ready: Vec::new(),
        texts: Vec::new(),
        peer_out: 0,
        peer_in: 0,
    };
    // Frames the companion sent to its peers. The log does not say which link a frame of
    // ours left on, but the companion's order does: position, swarm status and slot go to
    // the peers only; every status text goes to both links (counted once); of the
    // heartbeats, the one to the FC is the last frame of its pass (the next frame of ours
    // is the next pass marker), the one to the peers is followed by the rest of the peer
    // period. (Logs without pass markers count every heartbeat.)
    let mut hb_pending = false;
    let mut own_texts = 0u64;
    for r in &records {
        let h = &r.frame.header;
        let t_us = r.t_us;
        if h.system_id == own && h.component_id == COMP_AUTOPILOT {
            match &r.frame.msg {
                // lat = lon = 0: no position estimate yet (PX4 streams zeros before a fix).
                MavMessage::GLOBAL_POSITION_INT(d) if d.lat != 0 || d.lon != 0 => {
                    let p = origin.from_mavlink_int(d.lat, d.lon, d.alt);
                    if p[0].is_finite() && p[1].is_finite() && ne(p[0], p[1]).norm() < 1e6 {
                        let vel = ne(f64::from(d.vx), f64::from(d.vy)) / 100.0;
                        v.fixes.push(Fix {
                            t_us,
                            pos: ne(p[0], p[1]),
                            vel,
                        });
                    }
                }
                MavMessage::STATUSTEXT(d) => v.text(t_us, true, d),
                _ => {}
            }
        } else if h.system_id == own {
            if std::mem::take(&mut hb_pending)
                && !Decision::from_msg(&r.frame.msg).is_some_and(|d| d.is_marker())
            {
                v.peer_out += 1;
            }
            match &r.frame.msg {
                MavMessage::NAMED_VALUE_FLOAT(_) => {
                    if let Some(d) = Decision::from_msg(&r.frame.msg) {
                        v.decision(t_us, d);
                    }
                }
                // The daemon's slot vector: x, y = slot north, east; z = scale.
                MavMessage::DEBUG_VECT(d) if char_str(&d.name[..]) == "SLOT" => {
                    v.peer_out += 1;
                    let mut t = Tick::new(t_us, true);
                    t.slot_n = Some(f64::from(d.x));
                    t.slot_e = Some(f64::from(d.y));
                    t.scale = Some(f64::from(d.z));
                    v.slot_vects.push(t);
                }
                MavMessage::STATUSTEXT(d) => {
                    own_texts += u64::from(h.component_id == COMP_ONBOARD);
                    v.text(t_us, false, d)
                }
                MavMessage::HEARTBEAT(_) if h.component_id == COMP_ONBOARD => hb_pending = true,
                MavMessage::GLOBAL_POSITION_INT(_) | MavMessage::V2_EXTENSION(_)
                    if h.component_id == COMP_ONBOARD =>
                {
                    v.peer_out += 1
                }
                _ => {}
            }
        } else if formation.contains(&h.system_id) && h.component_id == COMP_ONBOARD {
            // Everything a formation peer's companion broadcast that reached us.
            v.peer_in += 1;
        }
    }
    v.peer_out += own_texts / 2;
    v.parts[0].fixes = v.fixes.len();
    v.parts[0].ticks = v.ticks.len();
    v
}

fn span_of(t: impl Iterator<Item = u64>) -> Option<(u64, u64)> {
    t.fold(None, |acc, t| {
        Some(acc.map_or((t, t), |(a, b): (u64, u64)| (a.min(t), b.max(t))))
    })
}

/// Joins the log files of each vehicle: consecutive files of one daemon run (rotation), or,
/// given explicitly, of several runs; overlapping files of one vehicle are refused.
fn join_parts(mut files: Vec<Vehicle>, from_dir: bool) -> Result<Vec<Vehicle>> {
    files.retain(|f| {
        let empty = f.parts[0].span.is_none();
        if empty {
            eprintln!("skipping {}: no MAVLink records", f.name());
        }
        !empty
    });
    files.sort_by_key(|f| (f.id, f.parts[0].span.map_or(0, |s| s.0)));
    let mut out: Vec<Vehicle> = Vec::new();
    for f in files {
        let Some(prev) = out.last_mut().filter(|p| p.id == f.id) else {
            out.push(f);
            continue;
        };
        let (last, next) = (&prev.parts[prev.parts.len() - 1], &f.parts[0]);
        let (end, start) = (last.span.map_or(0, |s| s.1), next.span.map_or(0, |s| s.0));
        if from_dir && prev.side.base_us != f.side.base_us {
            bail!(
                "vehicle {} has logs of more than one daemon run here ({} and {}); pass the logs of one flight explicitly",
                f.id,
                prev.name(),
                next.path.display()
            );
        }
        // Records at the cut may share a timestamp.
        if start < end {
            bail!(
                "two overlapping logs of vehicle {}: {} and {}; pass the logs of one flight explicitly",
                f.id,
                last.path.display(),
                next.path.display()
            );
        }
        if prev.side.mission != f.side.mission {
            eprintln!(
                "warning: {} has another mission than {}",
                next.path.display(),
                prev.name()
            );
        }
        prev.absorb(f);
    }
    for v in &mut out {
        if !v.ticks.iter().any(|t| t.slot().is_some()) {
            v.ticks.append(&mut v.slot_vects);
        }
        v.fixes.sort_by_key(|f| f.t_us);
        v.ticks.sort_by_key(|t| t.t_us);
    }
    Ok(out)
}

/// The seed a log's sidecar records under the key `seed`, if any (the simulator's sidecars,
/// `crate::simlog::Sidecar`, do not carry one yet).
fn logged_seed(log: &Path) -> Option<u64> {
    #[derive(serde::Deserialize)]
    struct Seed {
        seed: Option<u64>,
    }
    let text = std::fs::read_to_string(log.with_extension("json")).ok()?;
    serde_json::from_str::<Seed>(&text).ok()?.seed
}

fn read_sidecar(log: &Path) -> Result<Sidecar> {
    let p = log.with_extension("json");
    let text = std::fs::read_to_string(&p)
        .with_context(|| format!("reading the sidecar {}", p.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))
}

/// Logs with their sidecars.
type Logs = Vec<(PathBuf, Sidecar)>;

/// The logs to review with their sidecars, the run's name and the default output folder.
fn collect(inputs: &[PathBuf]) -> Result<(Logs, String, PathBuf)> {
    let mut found = Vec::new();
    let dir = if let [dir] = inputs
        && dir.is_dir()
    {
        let entries =
            std::fs::read_dir(dir).with_context(|| format!("listing {}", dir.display()))?;
        let mut logs: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "tlog"))
            .collect();
        logs.sort();
        for log in logs {
            match read_sidecar(&log) {
                Ok(side) => found.push((log, side)),
                Err(e) => eprintln!("skipping {}: {e:#}", log.display()),
            }
        }
        if found.is_empty() {
            bail!(
                "no vehicle logs (.tlog with a .json sidecar beside it) in {}",
                dir.display()
            );
        }
        dir.clone()
    } else {
        for p in inputs {
            if p.is_dir() {
                bail!(
                    "{} is a folder: pass one run folder, or .tlog files",
                    p.display()
                );
            }
            let side = read_sidecar(p)?;
            found.push((p.clone(), side));
        }
        let parent = inputs[0].parent().filter(|p| !p.as_os_str().is_empty());
        parent.unwrap_or(Path::new(".")).to_path_buf()
    };
    let abs = std::fs::canonicalize(&dir).unwrap_or_else(|_| dir.clone());
    let name = abs
        .file_name()
        .map_or("run".into(), |n| n.to_string_lossy().into_owned());
    Ok((found, name, dir))
}

fn human_size(b: u64) -> String {
    match b {
        b if b >= 1 << 30 => format!("{:.1} GB", b as f64 / 1e9),
        b if b >= 1 << 20 => format!("{:.1} MB", b as f64 / 1e6),
        b if b >= 1 << 10 => format!("{:.1} kB", b as f64 / 1e3),
        b => format!("{b} B"),
    }
}

/// Reads and decodes every log file, one thread per file.
fn read_all(found: Logs) -> Result<Vec<Vehicle>> {
    std::thread::scope(|s| {
        let jobs: Vec<_> = found
            .into_iter()
            .map(|(log, side)| {
                let size = std::fs::metadata(&log).map(|m| m.len()).unwrap_or(0);
                let name = log.file_name().map_or(log.display().to_string(), |n| {
                    n.to_string_lossy().into_owned()
                });
                eprintln!("reading {name} ({})", human_size(size));
                s.spawn(move || -> Result<Vehicle> {
                    let bytes = std::fs::read(&log)
                        .with_context(|| format!("reading {}", log.display()))?;
                    Ok(parse(log, side, &bytes))
                })
            })
            .collect();
        jobs.into_iter()
            .map(|j| j.join().map_err(|_| anyhow!("a log reader panicked"))?)
            .collect()
    })
}

// ---------------------------------------------------------------------------------------
// The review grid and the metrics

/// The formation on the common grid, `[step * n + vehicle]`.
struct Grid {
    n: usize,
    t: Vec<f64>,
    pos: Vec<Ne>,
    speed: Vec<f64>,
    rc: Vec<f64>,
}

impl Grid {
    fn steps(&self) -> usize {
        self.t.len()
    }
    fn at(&self, s: usize, k: usize) -> usize {
        s * self.n + k
    }
}

/// What happened when: an instant, or an interval with `end`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Kind {
    Ready,
    Status,
    FcStatus,
    Repair,
    Escape,
    Safety,
    Stale,
    Fence,
}

impl Kind {
    fn label(self) -> &'static str {
        match self {
            Kind::Ready => "ready",
            Kind::Status => "status",
            Kind::FcStatus => "FC status",
            Kind::Repair => "repair",
            Kind::Escape => "escape",
            Kind::Safety => "safety layer",
            Kind::Stale => "no own state",
            Kind::Fence => "mission fence",
        }
    }
}

#[derive(Debug, Clone)]
struct Event {
    t: f64,
    end: Option<f64>,
    id: u8,
    kind: Kind,
    what: String,
}

/// Everything the outputs are made of.
struct Review {
    name: String,
    mission: Mission,
    ctx: LawContext,
    vehicles: Vec<Vehicle>,
    zero_us: u64,
    grid: Grid,
    /// Designed links as vehicle indices.
    links: Vec<(usize, usize)>,
    link_len: Vec<Vec<f64>>,
    link_range: Vec<Vec<f64>>,
    lambda2: Vec<f64>,
    max_speed: Vec<f64>,
    events: Vec<Event>,
    /// Grid steps of the R_c circles on the map: start, smallest R_c, end.
    circle_steps: [usize; 3],
    summary: Summary,
}

impl Review {
    fn secs(&self, t_us: u64) -> f64 {
        (t_us as i64 - self.zero_us as i64) as f64 / 1e6
    }
}

/// Runs of ticks where `on` holds, merged across gaps up to [`MERGE_GAP_US`]:
/// (first tick, last tick, ticks on).
fn runs(ticks: &[Tick], on: impl Fn(&Tick) -> bool) -> Vec<(u64, u64, usize)> {
    let mut out: Vec<(u64, u64, usize)> = Vec::new();
    for t in ticks.iter().filter(|t| on(t)) {
        match out.last_mut() {
            Some(r) if t.t_us.saturating_sub(r.1) <= MERGE_GAP_US => {
                r.1 = t.t_us;
                r.2 += 1;
            }
            _ => out.push((t.t_us, t.t_us, 1)),
        }
    }
    out
}

fn events_of(v: &Vehicle, secs: impl Fn(u64) -> f64) -> Vec<Event> {
    let mut ev = Vec::new();
    let mut last_ready = None;
    for &(t, r) in &v.ready {
        if last_ready != Some(r) {
            let what = if r { "ready" } else { "not ready" };
            ev.push(Event {
                t: secs(t),
                end: None,
                id: v.id,
                kind: Kind::Ready,
                what: what.into(),
            });
            last_ready = Some(r);
        }
    }
    for s in &v.texts {
        let repair = !s.from_fc && s.text.to_lowercase().contains("repair");
        let kind = match (s.from_fc, repair) {
            (true, _) => Kind::FcStatus,
            (false, true) => Kind::Repair,
            (false, false) => Kind::Status,
        };
        ev.push(Event {
            t: secs(s.t_us),
            end: None,
            id: v.id,
            kind,
            what: format!("[{}] {}", s.severity, s.text),
        });
    }
    // Breaches: from each FENCE 1 to the next FENCE 0 (or the end of the log).
    let mut since = None;
    for &(t, on) in &v.fence {
        match (on, since) {
            (true, None) => since = Some(t),
            (false, Some(a)) => {
                let (ta, tb) = (secs(a), secs(t));
                ev.push(Event {
                    t: ta,
                    end: Some(tb),
                    id: v.id,
                    kind: Kind::Fence,
                    what: format!("outside the mission fence for {:.1} s", tb - ta),
                });
                since = None;
            }
            _ => {}
        }
    }
    if let Some(a) = since {
        let end = v.ticks.last().map_or(a, |t| t.t_us.max(a));
        ev.push(Event {
            t: secs(a),
            end: Some(secs(end)),
            id: v.id,
            kind: Kind::Fence,
            what: "outside the mission fence to the end of the log".into(),
        });
    }
    type On = fn(&Tick) -> bool;
    let kinds: [(Kind, On, &str); 4] = [
        (Kind::Escape, |t| t.escape, "escaping interference"),
        (
            Kind::Safety,
            |t| t.safety,
            "safety layer changed the command",
        ),
        (Kind::Stale, |t| !t.ok, "no fresh own position, no setpoint"),
        (
            Kind::Fence,
            |t| t.fence,
            "the mission fence changed the command",
        ),
    ];
    for (kind, on, what) in kinds {
        for (a, b, n) in runs(&v.ticks, on) {
            let (ta, tb) = (secs(a), secs(b));
            ev.push(Event {
                t: ta,
                end: Some(tb),
                id: v.id,
                kind,
                what: format!("{what}: {n} ticks over {:.1} s", tb - ta),
            });
        }
    }
    ev
}

/// Builds the grid, computes every metric and collects the events.
fn analyse(mut vehicles: Vec<Vehicle>, name: String, started: Instant) -> Result<Review> {
    let mission = vehicles[0].side.mission.clone();
    let slots = vehicles[0].side.slots.clone();
    for v in &vehicles[1..] {
        if v.side.mission != mission || v.side.slots != slots {
            eprintln!(
                "warning: {} has another mission or formation than {}; reviewing with the first",
                v.name(),
                vehicles[0].name()
            );
        }
    }
    for v in &vehicles {
        if v.fixes.is_empty() {
            bail!(
                "{}: no GLOBAL_POSITION_INT from vehicle {}'s own FC (component 1)",
                v.name(),
                v.id
            );
        }
        for p in v.parts.iter().filter(|p| p.stats.skipped_bytes > 0) {
            eprintln!(
                "warning: {}: {} bytes could not be decoded and were skipped",
                p.path.display(),
                p.stats.skipped_bytes
            );
        }
    }
    // Slot order, then any vehicle the formation does not list.
    let rank = |id: u8| {
        slots
            .iter()
            .position(|&s| s == id)
            .unwrap_or(256 + usize::from(id))
    };
    vehicles.sort_by_key(|v| rank(v.id));
    let missing: Vec<String> = (slots.iter())
        .filter(|&&s| !vehicles.iter().any(|v| v.id == s))
        .map(|s| s.to_string())
        .collect();
    if !missing.is_empty() {
        eprintln!(
            "warning: no log for vehicle(s) {}: the metrics cover the {} vehicles given",
            missing.join(", "),
            vehicles.len()
        );
    }
    let ctx = LawContext::new(&mission).context("the sidecar's mission")?;
    let n = vehicles.len();
    let index_of = |slot: usize| {
        let id = *slots.get(slot)?;
        vehicles.iter().position(|v| v.id == id)
    };
    let links: Vec<(usize, usize)> = (ctx.formation.links().iter())
        .filter_map(|&(a, b)| Some((index_of(a)?, index_of(b)?)))
        .collect();

    eprintln!("computing metrics");
    // The common grid: the span where every vehicle has a fix.
    let zero_us = vehicles.iter().map(|v| v.side.base_us).min().unwrap_or(0);
    let rel = |t: u64| t as i64 - zero_us as i64;
    let first = vehicles
        .iter()
        .map(|v| rel(v.fixes[0].t_us))
        .max()
        .unwrap_or(0);
    let last = (vehicles.iter())
        .map(|v| rel(v.fixes[v.fixes.len() - 1].t_us))
        .min()
        .unwrap_or(0);
    let (k0, k1) = (
        first.div_euclid(GRID_US) + i64::from(first.rem_euclid(GRID_US) != 0),
        last.div_euclid(GRID_US),
    );
    if k1 < k0 {
        bail!("the vehicles' logs do not overlap in time: no common grid step");
    }
    let steps = usize::try_from(k1 - k0 + 1)?;
    let mut grid = Grid {
        n,
        t: Vec::with_capacity(steps),
        pos: Vec::with_capacity(steps * n),
        speed: Vec::with_capacity(steps * n),
        rc: Vec::with_capacity(steps * n),
    };
    let mut idx = vec![0usize; n];
    for k in k0..=k1 {
        let g = k * GRID_US;
        grid.t.push(g as f64 / 1e6);
        for (i, v) in vehicles.iter().enumerate() {
            while idx[i] + 1 < v.fixes.len() && rel(v.fixes[idx[i] + 1].t_us) <= g {
                idx[i] += 1;
            }
            let f = &v.fixes[idx[i]];
            grid.pos.push(f.pos);
            grid.speed.push(f.vel.norm());
            grid.rc.push(ctx.comm_range(f.pos));
        }
    }

    // Per grid step: the usable-link graph, designed links, distances
    // (cmufc_sitl::metrics, as the simulator computes them).
    let mut metrics = FlightMetrics::new(&mission, ctx.route.length());
    let flying = vec![false; n];
    let mut lambda2 = Vec::with_capacity(steps);
    let mut max_speed = Vec::with_capacity(steps);
    let mut link_len = vec![Vec::with_capacity(steps); links.len()];
    let mut link_range = vec![Vec::with_capacity(steps); links.len()];
    let mut min_rc = (f64::INFINITY, 0usize);
    for s in 0..steps {
        let at = grid.at(s, 0)..grid.at(s, 0) + n;
        let (pos, rc) = (&grid.pos[at.clone()], &grid.rc[at.clone()]);
        metrics.safety(pos, &flying);
        let c = metrics.connectivity(grid.t[s], pos, rc, &flying, links.iter().copied());
        lambda2.push(
            c.lambda2.unwrap_or_else(|| {
                algebraic_connectivity(n, metrics.usable_links().iter().copied())
            }),
        );
        for &r in rc {
            if r < min_rc.0 {
                min_rc = (r, s);
            }
        }
        for (l, &(a, b)) in links.iter().enumerate() {
            link_len[l].push((pos[a] - pos[b]).norm());
            link_range[l].push(rc[a].min(rc[b]));
        }
        max_speed.push(grid.speed[at].iter().copied().fold(0.0, f64::max));
    }

    // Formation error: each tick's slot against the latest own fix at or before it.
    for v in &vehicles {
        let mut i = 0usize;
        for t in &v.ticks {
            if let Some(s) = t.scale {
                metrics.scale(s);
            }
            let Some(slot) = t.slot() else { continue };
            while i + 1 < v.fixes.len() && v.fixes[i + 1].t_us <= t.t_us {
                i += 1;
            }
            if v.fixes[i].t_us <= t.t_us {
                metrics.slot_error(v.fixes[i].pos, slot);
            }
        }
    }

    // Arrival: a "target reached" from every companion, or else (logs of companions that
    // announce nothing) every vehicle within the arrival radius of its last slot and slower
    // than ARRIVAL_SPEED from some grid step on. A companion that ended its mission in a
    // failsafe ("all peers lost") holds wherever it was: that is not an arrival.
    let secs = |t_us: u64| rel(t_us) as f64 / 1e6;
    let failsafe_end = vehicles.iter().any(|v| {
        v.texts
            .iter()
            .any(|s| !s.from_fc && s.text.starts_with("all peers lost"))
    });
    let said: Vec<Option<u64>> = (vehicles.iter())
        .map(|v| {
            let mut r = v.texts.iter().filter(|s| !s.from_fc);
            r.find(|s| s.text.to_lowercase().contains("target reached"))
                .map(|s| s.t_us)
        })
        .collect();
    let time_to_target = if said.iter().all(Option::is_some) {
        said.iter().flatten().max().map(|&t| secs(t))
    } else if failsafe_end {
        None
    } else {
        let finals: Option<Vec<Ne>> = (vehicles.iter())
            .map(|v| v.ticks.iter().rev().find_map(Tick::slot))
            .collect();
        finals.and_then(|finals| {
            let r = mission.arrival_radius_m;
            let holds = |s: usize| {
                (0..n).all(|k| {
                    let i = grid.at(s, k);
                    (grid.pos[i] - finals[k]).norm() <= r && grid.speed[i] < ARRIVAL_SPEED
                })
            };
            let from = (0..steps).rev().find(|&s| !holds(s)).map_or(0, |s| s + 1);
            (from < steps).then(|| grid.t[from])
        })
    };

    let mut events: Vec<Event> = vehicles.iter().flat_map(|v| events_of(v, secs)).collect();
    events.sort_by(|a, b| {
        a.t.total_cmp(&b.t)
            .then(a.kind.cmp(&b.kind))
            .then(a.id.cmp(&b.id))
    });
    let mut tally = RepairTally::new(n);
    for (k, v) in vehicles.iter().enumerate() {
        v.tally_repairs(k, &mut tally);
    }
    // Refused inputs: known when some vehicle's log carries the counters.
    let refused: Vec<Option<u64>> = vehicles.iter().map(Vehicle::refused_inputs).collect();
    let rejected_inputs = refused
        .iter()
        .any(Option::is_some)
        .then(|| refused.iter().flatten().sum());
    // The seed, when every sidecar records the same one.
    let seeds: Vec<Option<u64>> = vehicles
        .iter()
        .map(|v| logged_seed(&v.parts[0].path))
        .collect();
    let seed = seeds[0].filter(|_| seeds.iter().all(|s| *s == seeds[0]));
    let summary = metrics.summary(
        RunFacts {
            scenario: name.clone(),
            seed,
            uavs: n,
            sim_time_s: grid.t[steps - 1],
            wall_time_s: started.elapsed().as_secs_f64(),
            time_to_target_s: time_to_target,
            // A log that ends does not say whether its vehicle was lost.
            lost_vehicles: None,
            radio_frames: (
                vehicles.iter().map(|v| v.peer_out).sum::<u64>() * (n.saturating_sub(1) as u64),
                vehicles.iter().map(|v| v.peer_in).sum(),
            ),
            rejected_inputs,
        },
        &tally,
    );
    Ok(Review {
        name,
        mission,
        ctx,
        vehicles,
        zero_us,
        grid,
        links,
        link_len,
        link_range,
        lambda2,
        max_speed,
        events,
        circle_steps: [0, min_rc.1, steps - 1],
        summary,
    })
}

// ---------------------------------------------------------------------------------------
// The metrics table

/// One row of the metrics table: label, value, how it is measured.
struct Row {
    label: &'static str,
    value: String,
    how: String,
}

fn opt(v: Option<f64>, unit: &str) -> String {
    v.map_or("-".to_string(), |x| format!("{x:.2}{unit}"))
}

fn table(rv: &Review) -> Vec<Row> {
    let s = &rv.summary;
    let m = &rv.mission;
    let row = |label, value: String, how: &str| Row {
        label,
        value,
        how: how.to_string(),
    };
    let l_min = m.law.l_min;
    let grid = format!("{GRID_HZ:.0} Hz review grid");
    vec![
        row("scenario", s.scenario.clone(), "the run folder's name"),
        row(
            "controller",
            s.controller.clone(),
            "from the mission in the sidecars",
        ),
        row(
            "seed",
            known(s.seed),
            "the sidecars' seed key (\"-\", null: the logs do not record it)",
        ),
        row("uavs", s.uavs.to_string(), "vehicle logs reviewed"),
        row(
            "flight time",
            format!("{:.2} s", s.sim_time_s),
            "last common grid step, from the earliest base_us",
        ),
        row(
            "review wall time",
            format!("{:.3} s", s.wall_time_s),
            "this review's own run time",
        ),
        row(
            "reached target",
            s.reached_target.to_string(),
            "\"target reached\" from every vehicle, or every UAV within arrival_radius_m of its last slot and below 1 m/s to the end",
        ),
        row(
            "time to target",
            opt(s.time_to_target_s, " s"),
            "the latest \"target reached\", or the first grid time from which the arrival condition holds",
        ),
        row(
            "min UAV distance",
            format!("{:.2} m", s.min_uav_distance_m),
            &format!("over the {grid}"),
        ),
        row(
            "min obstacle clearance",
            opt(s.min_obstacle_clearance_m, " m"),
            "to the obstacle edges",
        ),
        row(
            "UAV distance violations",
            s.uav_distance_violations.to_string(),
            &format!(
                "UAV pairs closer than l_min = {l_min} m, counted per grid step (not per physics step)"
            ),
        ),
        row(
            "obstacle violations",
            s.obstacle_clearance_violations.to_string(),
            &format!("UAV-obstacle pairs closer than l_min = {l_min} m to the edge, per grid step"),
        ),
        row(
            "connected fraction",
            format!("{:.4}", s.connected_fraction),
            "grid steps with a connected usable-link graph (d <= min(R_c,i, R_c,j))",
        ),
        row(
            "designed links usable",
            format!("{:.4}", s.designed_links_usable_fraction),
            "grid steps with every designed link usable",
        ),
        row(
            "min lambda_2",
            format!("{:.3}", s.min_lambda2),
            "of the usable-link graph",
        ),
        row(
            "max link / range",
            format!("{:.2}", s.max_designed_link_ratio),
            "largest designed link length / min(R_c,i, R_c,j)",
        ),
        row(
            "min formation scale",
            s.min_scale.map_or("-".into(), |x| format!("{x:.3}")),
            "smallest logged SCALE (or SLOT vector scale)",
        ),
        row(
            "formation RMS error",
            format!("{:.2} m", s.formation_rms_error_m),
            "position vs logged SLOT_N/SLOT_E, every tick",
        ),
        row(
            "repairs",
            s.repairs.to_string(),
            "EPOCH decisions whose announcement lists a refill, the most any vehicle logged",
        ),
        row(
            "reassignments",
            s.reassignments.to_string(),
            "EPOCH decisions in the logs, summed over vehicles",
        ),
        row(
            "repair disagreements",
            s.repair_disagreements.to_string(),
            "DISAGREE decisions in the logs, summed over vehicles",
        ),
        row(
            "mission fence",
            {
                let breaches: usize = (rv.vehicles.iter())
                    .map(|v| v.fence.iter().filter(|f| f.1).count())
                    .sum();
                let cuts: u64 = (rv.vehicles.iter())
                    .map(|v| {
                        v.ticks.iter().filter(|t| t.fence).count() as u64
                            + v.fence_cuts_outside_ticks
                    })
                    .sum();
                let closest = (rv.vehicles.iter())
                    .filter_map(|v| {
                        let f = cmufc_core::fence::Fence::new(
                            &v.side.companion.fence,
                            cmufc_core::fence::MissionShape {
                                route: &rv.ctx.route.points,
                                extent_m: rv.ctx.formation.radius(),
                                altitude_m: rv.mission.altitude_m,
                            },
                        )
                        .ok()??;
                        let d = (v.fixes.iter())
                            .map(|x| f.signed_distance(x.pos))
                            .fold(f64::INFINITY, f64::min);
                        Some((d, v.id))
                    })
                    .min_by(|a, b| a.0.total_cmp(&b.0));
                let closest = match closest {
                    Some((d, id)) if d.is_finite() => {
                        format!("; closest to its edge {d:.1} m (vehicle {id})")
                    }
                    _ => "; no fence".into(),
                };
                format!("{breaches} breaches, {cuts} setpoints changed{closest}")
            },
            "FENCE 1 and FENCE_CUT decisions in the logs, summed over vehicles; the least horizontal distance of a logged position inside the edge of the vehicle's fence (negative: outside)",
        ),
        row(
            "rejected inputs",
            known(s.rejected_inputs),
            "the last logged RJ_* counters of each daemon run without RJ_OWNID (our own echo), summed (\"-\": none logged)",
        ),
        row(
            "route length",
            format!("{:.1} m", s.route_length_m),
            "the leader's route, re-planned from the mission",
        ),
        row(
            "radio frames",
            format!(
                "{} sent, {} delivered",
                s.radio_frames_sent, s.radio_frames_delivered
            ),
            "peer GLOBAL_POSITION_INT and HEARTBEAT frames sent x receivers, and received",
        ),
        row(
            "events",
            rv.events.len().to_string(),
            "status texts, escapes, safety-layer activations, readiness",
        ),
    ]
}

fn print_table(rows: &[Row]) {
    let w = rows.iter().map(|r| r.label.len()).max().unwrap_or(0);
    for r in rows {
        println!("  {:<w$}  {}", r.label, r.value);
    }
}

// ---------------------------------------------------------------------------------------
// Figures (PNG and SVG from the same drawing code)

/// What a figure drew, written into its SVG as comments: `<!-- series: N -->`, one
/// `<!-- series-item: ... -->` per series and `<!-- axes: ... -->` per chart.
#[derive(Default, Debug, Clone)]
struct Notes {
    items: Vec<String>,
    axes: Vec<String>,
}

impl Notes {
    fn series(&mut self, s: impl Into<String>) {
        self.items.push(s.into());
    }
    fn axes(&mut self, name: &str, x: (f64, f64), y: (f64, f64)) {
        self.axes.push(format!(
            "{name} x={:.3}..{:.3} y={:.3}..{:.3}",
            x.0, x.1, y.0, y.1
        ));
    }
    fn comments(&self, stem: &str) -> String {
        let clean = |s: &str| s.replace("--", "-");
        let mut c = format!(
            "<!-- cmufc review figure: {stem} -->\n<!-- series: {} -->\n",
            self.items.len()
        );
        for i in &self.items {
            let _ = writeln!(c, "<!-- series-item: {} -->", clean(i));
        }
        for a in &self.axes {
            let _ = writeln!(c, "<!-- axes: {} -->", clean(a));
        }
        c
    }
}

fn pe<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("plotting failed: {e}")
}

type Mesh<'a, 'b, DB> = MeshStyle<'a, 'b, RangedCoordf64, RangedCoordf64, DB>;

fn style_mesh<'m, 'a, 'b, DB: DrawingBackend>(
    mesh: &'m mut Mesh<'a, 'b, DB>,
    font: u32,
) -> &'m mut Mesh<'a, 'b, DB> {
    mesh.x_label_formatter(&tick_label)
        .y_label_formatter(&tick_label)
        .max_light_lines(1);
    mesh.label_style((FONT, font))
        .axis_desc_style((FONT, font + 2));
    mesh.light_line_style(RGBColor(245, 245, 245))
        .bold_line_style(RGBColor(225, 225, 225))
}

fn text_style(size: u32, h: HPos) -> TextStyle<'static> {
    TextStyle::from((FONT, size).into_font()).pos(Pos::new(h, VPos::Center))
}

/// Legend swatches.
enum Key {
    Line(RGBColor),
    Thin(RGBColor),
    Dashed(RGBColor),
    Dot(RGBColor),
    Ring(RGBColor),
    Star,
    Triangle,
    Disc,
    Band(RGBColor),
}

fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    top: i32,
    entries: &[(Key, String)],
) -> Result<()> {
    for (i, (key, label)) in entries.iter().enumerate() {
        let (y, x0, x1, xc) = (top + 26 * i as i32, 12, 42, 27);
        let line = vec![(x0, y), (x1, y)];
        match key {
            Key::Line(c) => area.draw(&PathElement::new(line, c.stroke_width(3))),
            Key::Thin(c) => area.draw(&PathElement::new(line, c.stroke_width(1))),
            Key::Dashed(c) => area.draw(&DashedPathElement::new(line, 7, 4, c.stroke_width(2))),
            Key::Dot(c) => area.draw(&Circle::new((xc, y), 7, c.filled())),
            Key::Ring(c) => area.draw(&Circle::new((xc, y), 9, c.stroke_width(1))),
            Key::Star => area.draw(&Polygon::new(star((xc, y), 10.0), GOLD.filled())),
            Key::Triangle => area.draw(&TriangleMarker::new((xc, y), 8, RED.filled())),
            Key::Disc => area.draw(&Circle::new((xc, y), 9, OBSTACLE.filled())),
            Key::Band(c) => area.draw(&Rectangle::new([(x0, y - 8), (x1, y + 8)], c.filled())),
        }
        .map_err(pe)?;
        let text = Text::new(label.as_str(), (x1 + 10, y), text_style(16, HPos::Left));
        area.draw(&text).map_err(pe)?;
    }
    Ok(())
}

/// `c` at opacity `a` over white, opaque.
fn light(c: RGBColor, a: f64) -> RGBColor {
    let m = |v: u8| (a * f64::from(v) + (1.0 - a) * 255.0).round() as u8;
    RGBColor(m(c.0), m(c.1), m(c.2))
}

fn star(c: (i32, i32), r: f64) -> Vec<(i32, i32)> {
    let pt = |k: u32| {
        let (sin, cos) = (std::f64::consts::PI * (k as f64 / 5.0 - 0.5)).sin_cos();
        let rk = if k.is_multiple_of(2) { r } else { 0.42 * r };
        (
            c.0 + (rk * cos).round() as i32,
            c.1 + (rk * sin).round() as i32,
        )
    };
    (0..10).map(pt).collect()
}

fn span(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    let merge =
        |acc: Option<(f64, f64)>, v: f64| Some(acc.map_or((v, v), |(l, h)| (v.min(l), v.max(h))));
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(None, merge)
}

fn widen((lo, hi): (f64, f64), min_width: f64) -> (f64, f64) {
    let (c, h) = (0.5 * (lo + hi), 0.5 * (hi - lo).max(min_width));
    (c - h, c + h)
}

/// Every `k`-th index of `0..n` (and the last) so that at most [`MAX_POINTS`] remain.
fn thin(n: usize) -> impl Iterator<Item = usize> {
    let k = n.div_ceil(MAX_POINTS).max(1);
    (0..n).filter(move |&i| i % k == 0 || i + 1 == n)
}

/// A point in chart coordinates.
type Pt = (f64, f64);

/// The part of segment a-b inside the box, with whether it was cut at a and at b
/// (Liang-Barsky).
fn clip_segment(a: Pt, b: Pt, bx: (f64, f64, f64, f64)) -> Option<(Pt, Pt, bool, bool)> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-dx, a.0 - bx.0),
        (dx, bx.1 - a.0),
        (-dy, a.1 - bx.2),
        (dy, bx.3 - a.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    (t0 <= t1).then(|| {
        let at = |t: f64| (a.0 + t * dx, a.1 + t * dy);
        (at(t0), at(t1), t0 > 0.0, t1 < 1.0)
    })
}

/// The pieces of a polyline inside the box `(x0, x1, y0, y1)`.
pub(crate) fn clip_polyline(pts: &[(f64, f64)], bx: (f64, f64, f64, f64)) -> Vec<Vec<(f64, f64)>> {
    let mut out = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    for w in pts.windows(2) {
        match clip_segment(w[0], w[1], bx) {
            Some((p, q, cut_a, cut_b)) => {
                if cut_a || cur.is_empty() {
                    if cur.len() > 1 {
                        out.push(std::mem::take(&mut cur));
                    }
                    cur = vec![p];
                }
                cur.push(q);
                if cut_b {
                    out.push(std::mem::take(&mut cur));
                }
            }
            None => {
                if cur.len() > 1 {
                    out.push(std::mem::take(&mut cur));
                }
                cur.clear();
            }
        }
    }
    if cur.len() > 1 {
        out.push(cur);
    }
    out
}

/// A circle as a closed polyline in chart coordinates (x = east, y = north).
fn ring(c: (f64, f64), r: f64, segments: u32) -> Vec<(f64, f64)> {
    (0..=segments)
        .map(|k| {
            let (s, co) = (k as f64 * std::f64::consts::TAU / segments as f64).sin_cos();
            (c.0 + r * s, c.1 + r * co)
        })
        .collect()
}

/// The (east, north) extent the map must show: trajectories, obstacles (whole discs),
/// interferers, start, target and the route, before the equal-aspect widening.
pub(crate) fn map_extent(
    m: &Mission,
    route: &[Ne],
    tracks: &[Vec<(f64, f64)>],
) -> ((f64, f64), (f64, f64)) {
    let mut pts: Vec<(f64, f64)> = vec![(m.start.y, m.start.x), (m.target.y, m.target.x)];
    pts.extend(route.iter().map(|p| (p.y, p.x)));
    pts.extend(tracks.iter().flatten().copied());
    pts.extend(m.interferers.iter().map(|i| (i.pos.y, i.pos.x)));
    for o in &m.obstacles {
        let (e, n, r) = (o.center.y, o.center.x, o.radius);
        pts.extend([(e - r, n - r), (e + r, n + r)]);
    }
    (
        widen(span(pts.iter().map(|p| p.0)).unwrap_or((-50.0, 50.0)), 10.0),
        widen(span(pts.iter().map(|p| p.1)).unwrap_or((-50.0, 50.0)), 10.0),
    )
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fig {
    Map,
    Links,
    Range,
    Timeline,
}

impl Fig {
    const ALL: [Fig; 4] = [Fig::Map, Fig::Links, Fig::Range, Fig::Timeline];
    fn stem(self) -> &'static str {
        match self {
            Fig::Map => "map",
            Fig::Links => "links",
            Fig::Range => "rc",
            Fig::Timeline => "timeline",
        }
    }
    fn what(self) -> &'static str {
        match self {
            Fig::Map => "map",
            Fig::Links => "link ranges",
            Fig::Range => "R_c",
            Fig::Timeline => "scale, speed and lambda_2",
        }
    }
    fn size(self, rv: &Review) -> (u32, u32) {
        match self {
            Fig::Map => (WIDTH, 900),
            Fig::Links => (WIDTH, 230 * rv.links.len().max(1) as u32 + 100),
            Fig::Range => (WIDTH, 650),
            Fig::Timeline => (WIDTH, 1000),
        }
    }
}

fn title(rv: &Review) -> String {
    format!(
        "{} - {} review, {} UAVs",
        rv.name,
        rv.mission.controller.name().to_uppercase(),
        rv.vehicles.len()
    )
}

/// White canvas with a title; returns the area below it.
fn canvas<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
) -> Result<DrawingArea<DB, Shift>> {
    root.fill(&WHITE).map_err(pe)?;
    root.margin(6, 0, 0, 0)
        .titled(title, (FONT, 26))
        .map_err(pe)
}

fn draw<DB: DrawingBackend>(
    rv: &Review,
    fig: Fig,
    root: &DrawingArea<DB, Shift>,
    notes: &mut Notes,
) -> Result<()> {
    match fig {
        Fig::Map => draw_map(rv, root, notes),
        Fig::Links => draw_links(rv, root, notes),
        Fig::Range => draw_range(rv, root, notes),
        Fig::Timeline => draw_timeline(rv, root, notes),
    }
}

fn circle_labels(rv: &Review) -> [String; 3] {
    let t = |k: usize| rv.grid.t[rv.circle_steps[k]];
    [
        format!("start, {:.1} s", t(0)),
        format!("min R_c, {:.1} s", t(1)),
        format!("end, {:.1} s", t(2)),
    ]
}

fn draw_map<DB: DrawingBackend>(
    rv: &Review,
    root: &DrawingArea<DB, Shift>,
    notes: &mut Notes,
) -> Result<()> {
    let m = &rv.mission;
    let g = &rv.grid;
    let body = canvas(root, &format!("{}: map", title(rv)))?;
    let (plot_area, legend_area) = body.split_horizontally(WIDTH - LEGEND_W);
    let tracks: Vec<Vec<(f64, f64)>> = (0..g.n)
        .map(|k| {
            thin(g.steps())
                .map(|s| g.pos[g.at(s, k)])
                .map(|p| (p.y, p.x))
                .collect()
        })
        .collect();
    let route = &rv.ctx.route.points;
    let ((x0, x1), (y0, y1)) = map_extent(m, route, &tracks);
    let build = |xr: std::ops::Range<f64>, yr: std::ops::Range<f64>| {
        let mut b = ChartBuilder::on(&plot_area);
        b.margin(15).x_label_area_size(50).y_label_area_size(75);
        b.build_cartesian_2d(xr, yr).map_err(pe)
    };
    let (w, h) = build(0.0..1.0, 0.0..1.0)?.plotting_area().dim_in_pixel();
    let (w, h) = (w.max(1) as f64, h.max(1) as f64);
    let mpp = 1.1 * ((x1 - x0) / w).max((y1 - y0) / h);
    let (xr, yr) = (widen((x0, x1), mpp * w), widen((y0, y1), mpp * h));
    if !(xr.1 - xr.0 + yr.1 - yr.0).is_finite() {
        return Err(anyhow!("map extent is not finite"));
    }
    notes.axes("map", xr, yr);
    let mut chart = build(xr.0..xr.1, yr.0..yr.1)?;
    let mut mesh = chart.configure_mesh();
    (mesh.x_desc("East (m)").y_desc("North (m)"))
        .x_labels(14)
        .y_labels(10);
    style_mesh(&mut mesh, 16).draw().map_err(pe)?;
    let bx = (xr.0, xr.1, yr.0, yr.1);

    // Obstacles.
    let discs: Vec<Vec<(f64, f64)>> = (m.obstacles.iter())
        .map(|o| ring((o.center.y, o.center.x), o.radius, 72))
        .collect();
    let fills = discs
        .iter()
        .map(|d| Polygon::new(d.clone(), OBSTACLE.filled()));
    chart.draw_series(fills).map_err(pe)?;
    let edge = RGBColor(95, 95, 95).stroke_width(2);
    chart
        .draw_series(discs.iter().map(|d| PathElement::new(d.clone(), edge)))
        .map_err(pe)?;
    if !discs.is_empty() {
        notes.series(format!("obstacles ({})", discs.len()));
    }

    // R_c circles at the three chosen times, clipped to the map.
    let labels = circle_labels(rv);
    let px_per_m = w / (xr.1 - xr.0);
    for (set, &s) in rv.circle_steps.iter().enumerate() {
        for (k, v) in rv.vehicles.iter().enumerate() {
            let i = g.at(s, k);
            // Segments of about 4 px: much shorter ones render as dots in the bitmap.
            let around = std::f64::consts::TAU * g.rc[i] * px_per_m;
            let segments = (around / 4.0).clamp(24.0, 720.0) as u32;
            let c = ring((g.pos[i].y, g.pos[i].x), g.rc[i], segments);
            // Opaque (blended with white): translucent joints of short segments look dotted.
            let style = light(series_colour(k), 0.75).stroke_width(1);
            let pieces = clip_polyline(&c, bx)
                .into_iter()
                .map(|p| PathElement::new(p, style));
            chart.draw_series(pieces).map_err(pe)?;
            notes.series(format!("R_c circle UAV {} at {}", v.id, labels[set]));
        }
    }

    // Planned route, trajectories, marks.
    if route.len() > 1 {
        let pts = route.iter().map(|p| (p.y, p.x));
        let dashes = DashedLineSeries::new(pts, 10, 6, PLANNED.stroke_width(2));
        chart.draw_series(dashes).map_err(pe)?;
        notes.series("planned route");
    }
    for (k, t) in tracks.iter().enumerate() {
        let line = LineSeries::new(t.iter().copied(), series_colour(k).stroke_width(2));
        chart.draw_series(line).map_err(pe)?;
        notes.series(format!("trajectory UAV {}", rv.vehicles[k].id));
    }
    let dot = |p: (f64, f64), c: RGBColor, r: i32| {
        EmptyElement::at(p) + Circle::new((0, 0), r, c.filled()) + Circle::new((0, 0), r, BLACK)
    };
    // Positions at the circle times (hollow), then the final positions.
    for &s in &rv.circle_steps[..2] {
        let marks = (0..g.n).map(|k| {
            let p = g.pos[g.at(s, k)];
            EmptyElement::at((p.y, p.x))
                + Circle::new((0, 0), 5, WHITE.filled())
                + Circle::new((0, 0), 5, series_colour(k).stroke_width(2))
        });
        chart.draw_series(marks).map_err(pe)?;
    }
    let finals = tracks
        .iter()
        .enumerate()
        .filter_map(|(k, t)| Some(dot(*t.last()?, series_colour(k), 6)));
    chart.draw_series(finals).map_err(pe)?;
    let jammers = m.interferers.iter().map(|i| {
        let label = Text::new(
            format!("{:.0} dBm", i.power_dbm),
            (10, -14),
            text_style(16, HPos::Left),
        );
        EmptyElement::at((i.pos.y, i.pos.x)) + TriangleMarker::new((0, 0), 9, RED.filled()) + label
    });
    chart.draw_series(jammers).map_err(pe)?;
    chart
        .draw_series([dot((m.start.y, m.start.x), GREEN, 8)])
        .map_err(pe)?;
    let pts = star((0, 0), 13.0);
    let outline = PathElement::new([pts.as_slice(), &pts[..1]].concat(), RGBColor(120, 90, 0));
    let target = EmptyElement::at((m.target.y, m.target.x))
        + Polygon::new(pts.clone(), GOLD.filled())
        + outline;
    chart.draw_series([target]).map_err(pe)?;

    // Labels of the circle times, on a white box beside the formation, clamped to the map.
    let style = text_style(16, HPos::Left);
    let (pw, ph) = chart.plotting_area().dim_in_pixel();
    let (ppx, ppy) = (pw as f64 / (xr.1 - xr.0), ph as f64 / (yr.1 - yr.0));
    for (set, &s) in rv.circle_steps.iter().enumerate() {
        let label = &labels[set];
        let (tw, th) = root.estimate_text_size(label, &style).map_err(pe)?;
        let (tw, th) = (tw as i32, th as i32);
        let c = (0..g.n).map(|k| g.pos[g.at(s, k)]).sum::<Ne>() / g.n as f64;
        let south = (0..g.n)
            .map(|k| g.pos[g.at(s, k)].x)
            .fold(f64::INFINITY, f64::min);
        // Below the formation's southernmost UAV, centred on the formation.
        let mut px = (c.y - xr.0) * ppx - tw as f64 / 2.0;
        let mut py = (yr.1 - south) * ppy + 14.0;
        px = px.clamp(4.0, pw as f64 - tw as f64 - 8.0);
        py = py.clamp(th as f64, ph as f64 - th as f64);
        let at = (xr.0 + px / ppx, yr.1 - py / ppy);
        let boxed = EmptyElement::at(at)
            + Rectangle::new(
                [(-4, -th / 2 - 3), (tw + 4, th / 2 + 3)],
                WHITE.mix(0.85).filled(),
            )
            + Rectangle::new(
                [(-4, -th / 2 - 3), (tw + 4, th / 2 + 3)],
                RGBColor(90, 90, 90),
            )
            + Text::new(label.clone(), (0, 0), style.clone());
        chart.draw_series([boxed]).map_err(pe)?;
    }

    let mut legend: Vec<(Key, String)> = [
        (!m.obstacles.is_empty()).then_some((Key::Disc, "obstacle".into())),
        (!m.interferers.is_empty()).then_some((Key::Triangle, "interferer (power)".into())),
        Some((Key::Dot(GREEN), "start".into())),
        Some((Key::Star, "target".into())),
        (route.len() > 1).then_some((Key::Dashed(PLANNED), "planned route".into())),
    ]
    .into_iter()
    .flatten()
    .collect();
    for (k, v) in rv.vehicles.iter().enumerate() {
        legend.push((Key::Line(series_colour(k)), format!("UAV {}", v.id)));
    }
    legend.push((Key::Dot(RGBColor(60, 60, 60)), "final position".into()));
    legend.push((
        Key::Ring(RGBColor(60, 60, 60)),
        "position at a labelled time".into(),
    ));
    legend.push((Key::Thin(RGBColor(60, 60, 60)), "R_c circle at:".into()));
    for l in &labels {
        legend.push((Key::Thin(WHITE), format!("  {l}")));
    }
    draw_legend(&legend_area, 30, &legend)
}

/// Time axis of the grid from the whole second before it, widened when it is one instant.
fn time_range(rv: &Review) -> (f64, f64) {
    let t = &rv.grid.t;
    let (a, b) = (t[0].floor(), t[t.len() - 1]);
    if b > a { (a, b) } else { widen((a, b), 1.0) }
}

/// Merged intervals where `bad` holds for a sample or its successor.
fn bad_intervals(t: &[f64], bad: impl Fn(usize) -> bool) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::new();
    for i in 0..t.len().saturating_sub(1) {
        if bad(i) || bad(i + 1) {
            match out.last_mut() {
                Some(last) if last.1 >= t[i] => last.1 = t[i + 1],
                _ => out.push((t[i], t[i + 1])),
            }
        }
    }
    out
}

fn draw_links<DB: DrawingBackend>(
    rv: &Review,
    root: &DrawingArea<DB, Shift>,
    notes: &mut Notes,
) -> Result<()> {
    let body = canvas(
        root,
        &format!(
            "{}: designed link length vs usable range min(R_c,i, R_c,j)",
            title(rv)
        ),
    )?;
    if rv.links.is_empty() {
        let (w, h) = body.dim_in_pixel();
        let at = (w as i32 / 2, h as i32 / 2);
        let note = Text::new("no designed links", at, text_style(20, HPos::Center));
        body.draw(&note).map_err(pe)?;
        return Ok(());
    }
    let (t0, t1) = time_range(rv);
    let t = &rv.grid.t;
    let n = rv.links.len();
    for (l, panel) in body.split_evenly((n, 1)).iter().enumerate() {
        let (a, b) = rv.links[l];
        let (ia, ib) = (rv.vehicles[a].id, rv.vehicles[b].id);
        let (len, range) = (&rv.link_len[l], &rv.link_range[l]);
        let (plot_area, legend_area) = panel.split_horizontally(WIDTH - LEGEND_W);
        let max_len = span(len.iter().copied()).map_or(0.0, |s| s.1.max(0.0));
        let max_range = span(range.iter().copied()).map_or(0.0, |s| s.1);
        // Clip at 3x the longest length, so that a huge range leaves the lengths readable.
        let cap = if max_len > 0.0 { 3.0 * max_len } else { 200.0 };
        let top = (1.1 * max_len.max(max_range)).min(cap).max(1.0);
        let last = l + 1 == n;
        let mut chart = ChartBuilder::on(&plot_area)
            .caption(format!("link {ia}-{ib}"), (FONT, 18))
            .margin(8)
            .x_label_area_size(if last { 45 } else { 28 })
            .y_label_area_size(75)
            .build_cartesian_2d(t0..t1, 0.0..top)
            .map_err(pe)?;
        notes.axes(&format!("link {ia}-{ib}"), (t0, t1), (0.0, top));
        let mut mesh = chart.configure_mesh();
        mesh.y_desc("m").x_labels(15).y_labels(5);
        if last {
            mesh.x_desc("time (s)");
        }
        style_mesh(&mut mesh, 15).draw().map_err(pe)?;
        let shades = bad_intervals(t, |i| len[i] > range[i])
            .into_iter()
            .map(|(x0, x1)| Rectangle::new([(x0, 0.0), (x1, top)], SHADE.filled()));
        chart.draw_series(shades).map_err(pe)?;
        let pts = |v: &[f64]| -> Vec<(f64, f64)> {
            thin(t.len())
                .map(|i| (t[i], v[i].clamp(0.0, top)))
                .collect()
        };
        let lengths = LineSeries::new(pts(len), series_colour(l).stroke_width(2));
        chart.draw_series(lengths).map_err(pe)?;
        notes.series(format!("link {ia}-{ib} length"));
        let ranges = DashedLineSeries::new(pts(range), 8, 5, BLACK.stroke_width(2));
        chart.draw_series(ranges).map_err(pe)?;
        notes.series(format!("link {ia}-{ib} usable range"));
        let clip = if max_range > top { " (clipped)" } else { "" };
        let legend = [
            (Key::Line(series_colour(l)), format!("length d({ia},{ib})")),
            (Key::Dashed(BLACK), format!("usable range{clip}")),
            (Key::Band(SHADE), "not usable (d > range)".into()),
        ];
        draw_legend(&legend_area, 45, &legend)?;
    }
    Ok(())
}

fn draw_range<DB: DrawingBackend>(
    rv: &Review,
    root: &DrawingArea<DB, Shift>,
    notes: &mut Notes,
) -> Result<()> {
    let g = &rv.grid;
    let body = canvas(
        root,
        &format!("{}: communication range R_c per UAV", title(rv)),
    )?;
    let (plot_area, legend_area) = body.split_horizontally(WIDTH - LEGEND_W);
    let (t0, t1) = time_range(rv);
    let longest = rv.ctx.formation.longest_link();
    let smallest = longest * rv.ctx.s_min;
    let top = 1.08 * span(g.rc.iter().copied()).map_or(1.0, |s| s.1).max(longest);
    let mut chart = ChartBuilder::on(&plot_area)
        .margin(15)
        .x_label_area_size(50)
        .y_label_area_size(75)
        .build_cartesian_2d(t0..t1, 0.0..top)
        .map_err(pe)?;
    notes.axes("rc", (t0, t1), (0.0, top));
    let mut mesh = chart.configure_mesh();
    mesh.x_desc("time (s)")
        .y_desc("R_c (m)")
        .x_labels(15)
        .y_labels(10);
    style_mesh(&mut mesh, 16).draw().map_err(pe)?;
    let mut legend = Vec::new();
    for (k, v) in rv.vehicles.iter().enumerate() {
        let pts = thin(g.steps()).map(|s| (g.t[s], g.rc[g.at(s, k)]));
        chart
            .draw_series(LineSeries::new(pts, series_colour(k).stroke_width(2)))
            .map_err(pe)?;
        notes.series(format!("R_c UAV {}", v.id));
        legend.push((Key::Line(series_colour(k)), format!("R_c, UAV {}", v.id)));
    }
    for (len, what, c) in [
        (longest, "longest link, scale 1", RGBColor(90, 90, 90)),
        (smallest, "longest link, s_min", RGBColor(160, 160, 160)),
    ] {
        if len > 0.0 {
            let line = DashedLineSeries::new([(t0, len), (t1, len)], 10, 6, c.stroke_width(2));
            chart.draw_series(line).map_err(pe)?;
            notes.series(format!("reference: {what}"));
            legend.push((Key::Dashed(c), format!("{what} ({len:.0} m)")));
        }
    }
    draw_legend(&legend_area, 40, &legend)
}

/// Draws the events onto one panel of the timeline: bands for intervals, lines for instants.
fn draw_events<DB: DrawingBackend>(
    rv: &Review,
    chart: &mut ChartContext<DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    top: f64,
    numbers: bool,
    notes: &mut Notes,
) -> Result<()> {
    let (t0, t1) = time_range(rv);
    let colour = |k: Kind| match k {
        Kind::Escape => ESCAPE_C,
        Kind::Safety => SAFETY_C,
        Kind::Stale => STALE_C,
        Kind::Fence => FENCE_C,
        Kind::Ready => READY_C,
        Kind::Repair => RGBColor(0, 90, 200),
        Kind::Status | Kind::FcStatus => STATUS_C,
    };
    // Bands below the lines.
    // Events outside the time axis are clamped onto it (e.g. READY before the first fix).
    let on_axis = |t: f64| t.clamp(t0, t1);
    let mut bands = 0;
    for e in rv.events.iter().filter(|e| e.end.is_some()) {
        let (a, b) = (on_axis(e.t), on_axis(e.end.unwrap_or(e.t)));
        let c = colour(e.kind);
        if b > a {
            let band = Rectangle::new([(a, 0.0), (b, top)], c.mix(0.25).filled());
            chart.draw_series([band]).map_err(pe)?;
        } else {
            let line = PathElement::new(vec![(a, 0.0), (a, top)], c.mix(0.6).stroke_width(1));
            chart.draw_series([line]).map_err(pe)?;
        }
        bands += 1;
    }
    let instants: Vec<(usize, &Event)> = (rv.events.iter().enumerate())
        .filter(|(_, e)| e.end.is_none())
        .collect();
    if numbers {
        notes.series(format!("event intervals ({bands})"));
        notes.series(format!("event instants ({})", instants.len()));
    }
    for &(_, e) in &instants {
        let pts = vec![(on_axis(e.t), 0.0), (on_axis(e.t), top)];
        let c = colour(e.kind);
        let dashed = DashedPathElement::new(pts, 6, 4, c.stroke_width(1));
        chart.draw_series([dashed]).map_err(pe)?;
    }
    if numbers {
        // Numbers of the listed events, one label per cluster of nearby markers ("6-10"),
        // staggered down when a label would run into the previous one.
        let texts: Vec<(usize, f64)> = (instants.iter())
            .filter(|(_, e)| e.kind != Kind::Ready)
            .map(|&(i, e)| (i + 1, on_axis(e.t)))
            .collect();
        let window = 0.04 * (t1 - t0);
        let mut clusters: Vec<(f64, usize, usize)> = Vec::new();
        for &(i, t) in &texts {
            match clusters.last_mut() {
                Some(c) if t - c.0 <= window => c.2 = i,
                _ => clusters.push((t, i, i)),
            }
        }
        if clusters.len() <= 40 {
            let (pw, _) = chart.plotting_area().dim_in_pixel();
            let px = |t: f64| (t - t0) / (t1 - t0) * f64::from(pw);
            let mut row_end = [f64::NEG_INFINITY; 3];
            for (t, a, b) in clusters {
                let label = if a == b {
                    a.to_string()
                } else {
                    format!("{a}-{b}")
                };
                let width = 8.0 * label.len() as f64 + 8.0;
                // Labels at the right edge go left of their marker.
                let shift = (px(t) + width - f64::from(pw)).max(0.0);
                let x = px(t) - shift;
                let row = (0..3).find(|&r| row_end[r] < x).unwrap_or(2);
                row_end[row] = x + width;
                let dy = 9 + 15 * row as i32;
                let (w, h) = (7 * label.len() as i32 + 6, 8);
                let dx = -(shift as i32);
                let mark = EmptyElement::at((t, top))
                    + Rectangle::new(
                        [(dx + 1, dy - h), (dx + w, dy + h)],
                        WHITE.mix(0.9).filled(),
                    )
                    + Text::new(label, (dx + 3, dy), text_style(13, HPos::Left));
                chart.draw_series([mark]).map_err(pe)?;
            }
        }
    }
    Ok(())
}

fn draw_timeline<DB: DrawingBackend>(
    rv: &Review,
    root: &DrawingArea<DB, Shift>,
    notes: &mut Notes,
) -> Result<()> {
    let g = &rv.grid;
    let body = canvas(
        root,
        &format!("{}: scale, speed, lambda_2 and events", title(rv)),
    )?;
    let (plots, legend_area) = body.split_horizontally(WIDTH - LEGEND_W);
    let panels = plots.split_evenly((3, 1));
    let (t0, t1) = time_range(rv);
    let in_range = |t: f64| t >= t0 && t <= t1;
    let v_max = rv.mission.law.v_max;
    let speed_top = 1.1
        * span(rv.max_speed.iter().copied())
            .map_or(1.0, |s| s.1)
            .max(v_max);
    let l2_top = 1.1
        * span(rv.lambda2.iter().copied())
            .map_or(1.0, |s| s.1)
            .max(1.0);
    let specs = [
        ("scale", "formation scale", 1.1),
        ("speed", "max speed (m/s)", speed_top),
        ("lambda2", "lambda_2", l2_top),
    ];
    for (p, (name, desc, top)) in specs.into_iter().enumerate() {
        let last = p == 2;
        let mut chart = ChartBuilder::on(&panels[p])
            .margin(10)
            .x_label_area_size(if last { 50 } else { 24 })
            .y_label_area_size(75)
            .build_cartesian_2d(t0..t1, 0.0..top)
            .map_err(pe)?;
        notes.axes(name, (t0, t1), (0.0, top));
        let mut mesh = chart.configure_mesh();
        mesh.y_desc(desc).x_labels(15).y_labels(6);
        if last {
            mesh.x_desc("time (s)");
        }
        style_mesh(&mut mesh, 15).draw().map_err(pe)?;
        draw_events(rv, &mut chart, top, p == 0, notes)?;
        match p {
            0 => {
                for (k, v) in rv.vehicles.iter().enumerate() {
                    let pts: Vec<(f64, f64)> = (v.ticks.iter())
                        .filter_map(|t| Some((rv.secs(t.t_us), t.scale?)))
                        .filter(|p| in_range(p.0))
                        .collect();
                    let pts = thin(pts.len()).map(|i| pts[i]);
                    chart
                        .draw_series(LineSeries::new(pts, series_colour(k).stroke_width(2)))
                        .map_err(pe)?;
                    notes.series(format!("scale UAV {}", v.id));
                }
                let s_min = rv.ctx.s_min;
                let line = DashedLineSeries::new(
                    [(t0, s_min), (t1, s_min)],
                    10,
                    6,
                    PLANNED.stroke_width(1),
                );
                chart.draw_series(line).map_err(pe)?;
                notes.series("reference: s_min");
                let style = TextStyle::from((FONT, 14).into_font())
                    .color(&PLANNED)
                    .pos(Pos::new(HPos::Right, VPos::Center));
                let note = EmptyElement::at((t1, 0.0))
                    + Text::new("lines of agreeing UAVs overlap", (-8, -12), style);
                chart.draw_series([note]).map_err(pe)?;
            }
            1 => {
                let pts = thin(g.steps()).map(|s| (g.t[s], rv.max_speed[s]));
                chart
                    .draw_series(LineSeries::new(pts, BLACK.stroke_width(2)))
                    .map_err(pe)?;
                notes.series("max speed over UAVs");
                let line = DashedLineSeries::new(
                    [(t0, v_max), (t1, v_max)],
                    10,
                    6,
                    PLANNED.stroke_width(1),
                );
                chart.draw_series(line).map_err(pe)?;
                notes.series("reference: v_max");
            }
            _ => {
                let pts = thin(g.steps()).map(|s| (g.t[s], rv.lambda2[s]));
                chart
                    .draw_series(LineSeries::new(pts, BLACK.stroke_width(2)))
                    .map_err(pe)?;
                notes.series("lambda_2");
            }
        }
    }
    let mut legend: Vec<(Key, String)> = (rv.vehicles.iter().enumerate())
        .map(|(k, v)| (Key::Line(series_colour(k)), format!("scale, UAV {}", v.id)))
        .collect();
    legend.push((Key::Dashed(PLANNED), "s_min, v_max".into()));
    legend.push((Key::Line(BLACK), "max speed; lambda_2".into()));
    let present = |k: Kind| rv.events.iter().any(|e| e.kind == k);
    let kinds = [
        (
            Kind::Status,
            Key::Dashed(STATUS_C),
            "status text (# in list)",
        ),
        (Kind::Ready, Key::Dashed(READY_C), "ready"),
        (Kind::Escape, Key::Band(light(ESCAPE_C, 0.25)), "escape"),
        (
            Kind::Safety,
            Key::Band(light(SAFETY_C, 0.25)),
            "safety layer active",
        ),
        (Kind::Stale, Key::Band(light(STALE_C, 0.25)), "no own state"),
        (
            Kind::Fence,
            Key::Band(light(FENCE_C, 0.25)),
            "mission fence",
        ),
        (Kind::Repair, Key::Dashed(RGBColor(0, 90, 200)), "repair"),
    ];
    for (kind, key, label) in kinds {
        if present(kind) || (kind == Kind::Status && present(Kind::FcStatus)) {
            legend.push((key, label.into()));
        }
    }
    draw_legend(&legend_area, 40, &legend)
}

/// One rendered figure: its files, the PNG bytes and what it drew.
struct Rendered {
    fig: Fig,
    png: Vec<u8>,
    notes: Notes,
}

fn render(rv: &Review, fig: Fig, out: &Path) -> Result<Rendered> {
    let size = fig.size(rv);
    let png_path = out.join(format!("{}.png", fig.stem()));
    let svg_path = out.join(format!("{}.svg", fig.stem()));
    eprintln!(
        "drawing {} ({}.png, {}.svg)",
        fig.what(),
        fig.stem(),
        fig.stem()
    );
    {
        let root = BitMapBackend::new(&png_path, size).into_drawing_area();
        draw(rv, fig, &root, &mut Notes::default())?;
        root.present()
            .map_err(pe)
            .with_context(|| format!("writing {}", png_path.display()))?;
    }
    let mut svg = String::new();
    let mut notes = Notes::default();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        draw(rv, fig, &root, &mut notes)?;
        root.present().map_err(pe)?;
    }
    // The comments go right after the opening <svg ...> tag.
    let at = svg.find(">\n").map_or(svg.len(), |i| i + 2);
    svg.insert_str(at, &notes.comments(fig.stem()));
    std::fs::write(&svg_path, svg).with_context(|| format!("writing {}", svg_path.display()))?;
    let png =
        std::fs::read(&png_path).with_context(|| format!("reading {}", png_path.display()))?;
    Ok(Rendered { fig, png, notes })
}

// ---------------------------------------------------------------------------------------
// report.html

fn base64(data: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(data.len().div_ceil(3) * 4);
    for c in data.chunks(3) {
        let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let v = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for (i, shift) in [18, 12, 6, 0].into_iter().enumerate() {
            if i <= c.len() {
                s.push(A[(v >> shift) as usize & 63] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '&' => o.push_str("&amp;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

fn caption(rv: &Review, fig: Fig) -> String {
    match fig {
        Fig::Map => format!(
            "Map (East right, North up, equal scale): trajectories, obstacles, interferers, the planned route and the target; thin circles are each UAV's R_c at the labelled times ({}), clipped at the map's edge.",
            circle_labels(rv).join("; ")
        ),
        Fig::Links => "Each designed link's length (solid) against its usable range min(R_c,i, R_c,j) (dashed); red where the link is longer than its range.".into(),
        Fig::Range => "R_c per UAV, recomputed from the logged positions with the mission's channel model; dashed: the longest designed link at scale 1 and at the smallest scale.".into(),
        Fig::Timeline => "Formation scale per UAV (logged SCALE), the largest UAV speed, and lambda_2 of the usable-link graph; events as vertical markers (numbers refer to the event list).".into(),
    }
}

const CSS: &str = "body{font-family:DejaVu Sans,Helvetica,Arial,sans-serif;color:#222;max-width:1440px;margin:1.5em auto;padding:0 1.2em;line-height:1.4}\
h1{font-size:1.6em;margin-bottom:.2em}h2{font-size:1.25em;margin-top:1.8em;border-bottom:1px solid #ddd;padding-bottom:.2em}\
.sub{color:#555;margin-top:0}table{border-collapse:collapse;font-size:.95em}\
th,td{padding:4px 12px;border-bottom:1px solid #e4e4e4;text-align:left;vertical-align:top}\
th{background:#f4f4f4}td.k{white-space:nowrap}td.v{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap;font-weight:600}\
td.n{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}td.how{color:#555}\
figure{margin:1.2em 0 2em 0}figure img{width:100%;height:auto;border:1px solid #ccc}\
figcaption{color:#444;margin-top:.4em}.files a{color:#245;margin-left:.6em}code{font-size:.95em}";

fn report(rv: &Review, rows: &[Row], figs: &[Rendered], out: &Path) -> String {
    let s = &rv.summary;
    let mut h = String::new();
    let title = format!(
        "cmufc review: {} ({})",
        rv.name,
        rv.mission.controller.name().to_uppercase()
    );
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{}</title>\n<style>{CSS}</style>\n</head>\n<body>\n<h1>{}</h1>\n",
        esc(&title),
        esc(&title)
    );
    let _ = writeln!(
        h,
        "<p class=\"sub\">{} UAVs, {:.1} s of flight from {} log files, sampled on a {GRID_HZ:.0} Hz grid. Reached target: <b>{}</b>. Written by cmufc {} review.</p>",
        s.uavs,
        s.sim_time_s,
        rv.vehicles.iter().map(|v| v.parts.len()).sum::<usize>(),
        if s.reached_target { "yes" } else { "no" },
        env!("CARGO_PKG_VERSION")
    );
    h.push_str("<h2>Metrics</h2>\n<table>\n<tr><th>metric</th><th>value</th><th>how</th></tr>\n");
    for r in rows {
        let _ = writeln!(
            h,
            "<tr><td class=\"k\">{}</td><td class=\"v\">{}</td><td class=\"how\">{}</td></tr>",
            esc(r.label),
            esc(&r.value),
            esc(&r.how)
        );
    }
    h.push_str("</table>\n<h2>Plots</h2>\n");
    for f in figs {
        let stem = f.fig.stem();
        let _ = writeln!(
            h,
            "<figure>\n<img alt=\"{}\" src=\"data:image/png;base64,{}\">\n<figcaption>{} <span class=\"files\"><a href=\"{stem}.png\">{stem}.png</a><a href=\"{stem}.svg\">{stem}.svg</a></span></figcaption>\n</figure>",
            esc(f.fig.what()),
            base64(&f.png),
            esc(&caption(rv, f.fig)),
        );
    }
    let _ = writeln!(h, "<h2>Events ({})</h2>", rv.events.len());
    if rv.events.is_empty() {
        h.push_str("<p>No events in the logs.</p>\n");
    } else {
        h.push_str(
            "<table>\n<tr><th>#</th><th>time (s)</th><th>until (s)</th><th>UAV</th><th>kind</th><th>what</th></tr>\n",
        );
        for (i, e) in rv.events.iter().enumerate().take(MAX_LISTED_EVENTS) {
            let until = e.end.map_or(String::new(), |t| format!("{t:.2}"));
            let _ = writeln!(
                h,
                "<tr><td class=\"n\">{}</td><td class=\"n\">{:.2}</td><td class=\"n\">{until}</td><td class=\"n\">{}</td><td>{}</td><td>{}</td></tr>",
                i + 1,
                e.t,
                e.id,
                esc(e.kind.label()),
                esc(&e.what)
            );
        }
        h.push_str("</table>\n");
        if rv.events.len() > MAX_LISTED_EVENTS {
            let _ = writeln!(
                h,
                "<p>... and {} more events.</p>",
                rv.events.len() - MAX_LISTED_EVENTS
            );
        }
    }
    h.push_str("<h2>Inputs</h2>\n<table>\n<tr><th>log</th><th>UAV</th><th>size</th><th>frames</th><th>undecodable bytes</th><th>position fixes</th><th>control ticks</th><th>span (s)</th><th>inputs refused by the daemon (RJ_*, since it started)</th></tr>\n");
    for v in &rv.vehicles {
        for p in &v.parts {
            let span = p.span.map_or("-".into(), |(a, b)| {
                format!("{:.2} - {:.2}", rv.secs(a), rv.secs(b))
            });
            let _ = writeln!(
                h,
                "<tr><td><code>{}</code></td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{span}</td><td>{}</td></tr>",
                esc(&p.path.display().to_string()),
                v.id,
                human_size(p.bytes),
                p.stats.frames,
                p.stats.skipped_bytes,
                p.fixes,
                p.ticks,
                esc(&p.refused()),
            );
        }
    }
    let _ = writeln!(
        h,
        "</table>\n<p class=\"sub\">Outputs in <code>{}</code>: summary.json, report.html, {}.</p>\n</body>\n</html>",
        esc(&out.display().to_string()),
        Fig::ALL
            .iter()
            .map(|f| format!("{0}.png, {0}.svg", f.stem()))
            .collect::<Vec<_>>()
            .join(", ")
    );
    h
}

// ---------------------------------------------------------------------------------------
// The command

/// Runs `cmufc review`.
pub fn run_cmd(a: ReviewArgs) -> Result<ExitCode> {
    let started = Instant::now();
    let (found, name, dir) = collect(&a.inputs)?;
    let from_dir = matches!(a.inputs.as_slice(), [d] if d.is_dir());
    let out = a.out.unwrap_or(dir);
    let vehicles = join_parts(read_all(found)?, from_dir)?;
    let mut rv = analyse(vehicles, name, started)?;
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    register_embedded_font()?;
    let figs = Fig::ALL
        .iter()
        .map(|&f| render(&rv, f, &out))
        .collect::<Result<Vec<_>>>()?;
    rv.summary.wall_time_s = started.elapsed().as_secs_f64();
    let rows = table(&rv);
    let summary_path = out.join("summary.json");
    if summary_path.exists() {
        eprintln!("replacing {}", summary_path.display());
    }
    let text = serde_json::to_string_pretty(&rv.summary)?;
    std::fs::write(&summary_path, text + "\n")
        .with_context(|| format!("writing {}", summary_path.display()))?;
    eprintln!("writing report.html");
    let html_path = out.join("report.html");
    std::fs::write(&html_path, report(&rv, &rows, &figs, &out))
        .with_context(|| format!("writing {}", html_path.display()))?;
    print_table(&rows);
    for v in &rv.vehicles {
        for p in v.parts.iter().filter(|p| p.refused() != "-") {
            println!(
                "  UAV {} refused inputs ({}): {}",
                v.id,
                p.path
                    .file_name()
                    .map_or_else(String::new, |f| f.to_string_lossy().into()),
                p.refused()
            );
        }
    }
    println!();
    println!("outputs in {}/", out.display());
    for f in ["summary.json", "report.html"] {
        println!("  {}", out.join(f).display());
    }
    for f in &figs {
        println!(
            "  {}  ({} series)",
            out.join(format!("{}.png|svg", f.fig.stem())).display(),
            f.notes.items.len()
        );
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc4648_vectors() {
        for (i, o) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(i.as_bytes()), o);
        }
    }

    #[test]
    fn a_circle_larger_than_the_box_is_cut_at_its_edges() {
        let bx = (0.0, 10.0, 0.0, 10.0);
        let pieces = clip_polyline(&ring((0.0, 0.0), 5.0, 360), bx);
        // Only the quarter in x, y >= 0 is inside; each piece stays within the box.
        let pts: Vec<_> = pieces.iter().flatten().collect();
        assert!(!pts.is_empty());
        for p in &pts {
            assert!(
                p.0 >= -1e-9 && p.0 <= 10.0 && p.1 >= -1e-9 && p.1 <= 10.0,
                "{p:?}"
            );
        }
        let inside = clip_polyline(&ring((5.0, 5.0), 2.0, 36), bx);
        assert_eq!(inside.len(), 1);
        assert_eq!(inside[0].len(), 37);
        assert!(clip_polyline(&ring((50.0, 50.0), 2.0, 36), bx).is_empty());
    }

    #[test]
    fn runs_merge_across_short_gaps() {
        let mut ticks: Vec<Tick> = (0..100).map(|k| Tick::new(k * 50_000, true)).collect();
        for k in [10, 11, 12, 20, 21, 80] {
            ticks[k].safety = true;
        }
        let r = runs(&ticks, |t| t.safety);
        assert_eq!(r, vec![(500_000, 1_050_000, 5), (4_000_000, 4_000_000, 1)]);
    }
}
