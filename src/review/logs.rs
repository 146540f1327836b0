//! Reading the logs: each vehicle's `.tlog` and sidecar into a [`Vehicle`].

use super::*;
use cmufc_core::swarm_id::SwarmId;

/// One own-FC position fix.
#[derive(Debug, Clone, Copy)]
pub(super) struct Fix {
    pub(super) t_us: u64,
    pub(super) pos: Ne,
    /// Down of the mission origin, m (NED).
    pub(super) down: f64,
    pub(super) vel: Ne,
}

/// One control tick's decisions.
#[derive(Debug, Clone, Copy)]
pub(super) struct Tick {
    pub(super) t_us: u64,
    /// A setpoint was computed (TICK = 1).
    pub(super) ok: bool,
    /// Opened by a TICK record (not implicitly by a later decision).
    pub(super) opened: bool,
    pub(super) scale: Option<f64>,
    pub(super) slot_n: Option<f64>,
    pub(super) slot_e: Option<f64>,
    pub(super) escape: bool,
    pub(super) safety: bool,
    /// The mission fence changed the setpoint (`FENCE_CUT`).
    pub(super) fence: bool,
}

impl Tick {
    pub(super) fn new(t_us: u64, ok: bool) -> Self {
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
    pub(super) fn slot(&self) -> Option<Ne> {
        Some(ne(self.slot_n?, self.slot_e?))
    }
}

/// A STATUSTEXT of the vehicle's FC or companion.
#[derive(Debug, Clone)]
pub(super) struct Status {
    pub(super) t_us: u64,
    pub(super) from_fc: bool,
    pub(super) severity: String,
    pub(super) text: String,
}

/// One log file (a daemon rotates its log into `<stem>.tlog`, `<stem>-001.tlog`, ...).
pub(super) struct Part {
    pub(super) path: PathBuf,
    pub(super) bytes: u64,
    pub(super) stats: DecodeStats,
    /// Times of the first and the last record, Unix microseconds.
    pub(super) span: Option<(u64, u64)>,
    pub(super) fixes: usize,
    pub(super) ticks: usize,
    /// The daemon's input counters (`RJ_*`, `SIG_OK`) as last logged in this file: counts
    /// since that daemon started.
    pub(super) counters: std::collections::BTreeMap<String, f64>,
    /// The daemon run this file belongs to: its sidecar's `base_us`.
    pub(super) base_us: u64,
}

impl Part {
    /// The refused-input counters that are not zero, as "RJ_FLOOD 12, RJ_CRC 1"; our own
    /// broadcast echo (`RJ_OWNID`) is left out, it counts all the time.
    pub(super) fn refused(&self) -> String {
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
pub(super) struct Vehicle {
    pub(super) id: SwarmId,
    pub(super) side: Sidecar,
    pub(super) parts: Vec<Part>,
    pub(super) fixes: Vec<Fix>,
    pub(super) ticks: Vec<Tick>,
    /// The daemon's `DEBUG_VECT` "SLOT" (slot and scale), used when no tick logs a slot.
    pub(super) slot_vects: Vec<Tick>,
    /// Times of the `EPOCH` decisions: each one assignment recomputation.
    pub(super) epochs: Vec<u64>,
    /// `ASSIGNED` decisions: the vehicle's own slot from then on (time, slot index).
    pub(super) assigned: Vec<(u64, usize)>,
    /// `DISAGREE` decisions: a peer's assignment disagreed with ours.
    pub(super) disagreements: u64,
    /// `FENCE` decisions: a breach of the mission fence began (true) or ended (false).
    pub(super) fence: Vec<(u64, bool)>,
    /// `FENCE_CUT` decisions outside a formation tick (the climb).
    pub(super) fence_cuts_outside_ticks: u64,
    /// `BRAKE` / `BRAKE_LAG` decisions: the braking the safety layer assumed from then on
    /// (time, m/s², s; a field not logged yet is NaN).
    pub(super) braking: Vec<(u64, f64, f64)>,
    /// `ID_ALARM` decisions: the system ids an identity alarm was raised about.
    pub(super) id_alarms: Vec<SwarmId>,
    /// `PUSH_HOLD` 1 decisions: holds by the bound on the safety layer's push.
    pub(super) push_holds: u64,
    pub(super) ready: Vec<(u64, bool)>,
    pub(super) texts: Vec<Status>,
    pub(super) peer_out: u64,
    pub(super) peer_in: u64,
    /// The frames counted in `peer_out`, their bytes and times (vehicle 0 of its own).
    pub(super) radio: RadioLoadMeter,
    /// The law's own R_c (`RC`), and the interference map when the daemon sensed it.
    pub(super) sensing: SensingLog,
}

/// What a vehicle's log says of its R_c and its interference map (docs/algorithm.md §3.26).
#[derive(Debug, Clone, Default)]
pub(super) struct SensingLog {
    /// `RC` decisions: (time us, the law's own R_c m), sensed or modelled.
    pub(super) law_rc: Vec<(u64, f64)>,
    /// A `MAP_N` was logged: the daemon sensed the interference.
    pub(super) sensed: bool,
    /// The sources of its latest map fit: (north m, east m, power dBm).
    pub(super) located: Vec<[f64; 3]>,
}

impl SensingLog {
    fn decision(&mut self, t_us: u64, d: Decision) {
        let mut set = |k: u8, i: usize, x: f64| {
            let k = usize::from(k);
            if self.located.len() <= k {
                self.located.resize(k + 1, [f64::NAN; 3]);
            }
            self.located[k][i] = x;
        };
        match d {
            Decision::Rc(x) => self.law_rc.push((t_us, x)),
            Decision::MapSources(n) => {
                self.sensed = true;
                self.located.clear();
                self.located.reserve(n);
            }
            Decision::LocN(k, x) => set(k, 0, x),
            Decision::LocE(k, x) => set(k, 1, x),
            Decision::LocDbm(k, x) => set(k, 2, x),
            _ => {}
        }
    }

    fn absorb(&mut self, next: SensingLog) {
        self.law_rc.extend(next.law_rc);
        self.sensed |= next.sensed;
        if next.sensed {
            self.located = next.located;
        }
    }
}

impl Vehicle {
    pub(super) fn tick_at(&mut self, t_us: u64) -> &mut Tick {
        if self.ticks.last().is_none_or(|t| t.t_us != t_us) {
            self.ticks.push(Tick::new(t_us, true));
        }
        let n = self.ticks.len();
        &mut self.ticks[n - 1]
    }

    pub(super) fn decision(&mut self, t_us: u64, d: Decision) {
        self.sensing.decision(t_us, d);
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
            Decision::Assigned(slot) => self.assigned.push((t_us, slot)),
            Decision::Disagree(_) => self.disagreements += 1,
            Decision::Fence(b) => self.fence.push((t_us, b)),
            Decision::IdAlarm(id) => self.id_alarms.push(id),
            Decision::PushHold(b) => self.push_holds += u64::from(b),
            Decision::Brake(a) => self.braking.push((t_us, a, f64::NAN)),
            Decision::BrakeLag(l) => match self.braking.last_mut() {
                Some(b) if b.0 == t_us => b.2 = l,
                _ => self.braking.push((t_us, f64::NAN, l)),
            },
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

    pub(super) fn text(&mut self, t_us: u64, from_fc: bool, d: &STATUSTEXT_DATA) {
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
    pub(super) fn name(&self) -> String {
        self.parts[0].path.display().to_string()
    }

    /// Appends the next log file of the same vehicle.
    pub(super) fn absorb(&mut self, next: Vehicle) {
        self.parts.extend(next.parts);
        self.fixes.extend(next.fixes);
        self.sensing.absorb(next.sensing);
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
        self.assigned.extend(next.assigned);
        self.disagreements += next.disagreements;
        self.fence.extend(next.fence);
        self.fence_cuts_outside_ticks += next.fence_cuts_outside_ticks;
        self.ready.extend(next.ready);
        self.texts.extend(next.texts);
        self.peer_out += next.peer_out;
        self.peer_in += next.peer_in;
        self.radio.absorb(0, &next.radio, 0);
    }

    /// The companion's repair decisions: each `EPOCH` decision is one reassignment, and
    /// it moved a vehicle when the announcement logged with it (the STATUSTEXT "repair
    /// epoch ...", its chunks joined) lists a refill ("<id> slot <from>-><to>"), as
    /// `Agent::repairs` counts them. The decision records do not say whether a vehicle
    /// moved; the announcement does.
    pub(super) fn tally_repairs(&self, k: usize, tally: &mut RepairTally) {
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
    pub(super) fn refused_inputs(&self) -> Option<u64> {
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

pub(super) fn char_str(b: &[u8]) -> String {
    let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).trim().to_string()
}

pub(super) fn severity_name(s: &impl std::fmt::Debug) -> String {
    let d = format!("{s:?}");
    d.trim_start_matches("MAV_SEVERITY_").to_lowercase()
}

/// Decodes one log file.
pub(super) fn parse(path: PathBuf, side: Sidecar, bytes: &[u8]) -> Vehicle {
    let mut stats = DecodeStats::default();
    let records = cmufc_core::tlog::read(bytes, &mut stats);
    let own = u32::from(side.sysid);
    // Our companion's component (`swarm_id`: its bank's); a frame with our system id from
    // another bank's companion is a peer's.
    let own_comp = side.id().component();
    let peer_of =
        |h: &cmufc_core::proto::MavHeader| SwarmId::of_companion(h.system_id, h.component_id);
    let base_us = side.base_us;
    let formation = side.slots.clone();
    let side_id = side.id();
    let origin = side.mission.origin;
    let span = span_of(records.iter().map(|r| r.t_us));
    let mut v = Vehicle {
        id: side.id(),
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
        assigned: Vec::new(),
        disagreements: 0,
        fence: Vec::new(),
        fence_cuts_outside_ticks: 0,
        braking: Vec::new(),
        id_alarms: Vec::new(),
        push_holds: 0,
        ready: Vec::new(),
        texts: Vec::new(),
        peer_out: 0,
        peer_in: 0,
        radio: RadioLoadMeter::new(1),
        sensing: SensingLog::default(),
    };
    // Frames the companion sent to its peers. The log does not say which link a frame of
    // ours left on, but the companion's order does: position, swarm status and slot go to
    // the peers only; every status text goes to both links (counted once); of the
    // heartbeats, the one to the FC is the last frame of its pass (the next frame of ours
    // is the next pass marker), the one to the peers is followed by the rest of the peer
    // period. (Logs without pass markers count every heartbeat.)
    let mut hb_pending: Option<&tlog::Record> = None;
    let mut own_texts = 0u64;
    let out = |v: &mut Vehicle, r: &tlog::Record| {
        v.peer_out += 1;
        let name = mavlink::Message::message_name(&r.frame.msg);
        v.radio.sent_message(0, r.t_us as f64 / 1e6, r.len, name);
    };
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
                            down: p[2],
                            vel,
                        });
                    }
                }
                MavMessage::STATUSTEXT(d) => v.text(t_us, true, d),
                _ => {}
            }
        } else if h.system_id == own && peer_of(h).is_none_or(|id| id == side_id) {
            if let Some(hb) = hb_pending.take()
                && !Decision::from_msg(&r.frame.msg).is_some_and(|d| d.is_marker())
            {
                out(&mut v, hb);
            }
            match &r.frame.msg {
                MavMessage::NAMED_VALUE_FLOAT(_) => {
                    if let Some(d) = Decision::from_msg(&r.frame.msg) {
                        v.decision(t_us, d);
                    }
                }
                // The daemon's slot vector: x, y = slot north, east; z = scale.
                MavMessage::DEBUG_VECT(d) if char_str(&d.name[..]) == "SLOT" => {
                    out(&mut v, r);
                    let mut t = Tick::new(t_us, true);
                    t.slot_n = Some(f64::from(d.x));
                    t.slot_e = Some(f64::from(d.y));
                    t.scale = Some(f64::from(d.z));
                    v.slot_vects.push(t);
                }
                MavMessage::STATUSTEXT(d) => {
                    if h.component_id == own_comp {
                        own_texts += 1;
                        // Each text goes to the FC, then to the peers.
                        if own_texts.is_multiple_of(2) {
                            v.radio
                                .sent_message(0, t_us as f64 / 1e6, r.len, "STATUSTEXT");
                        }
                    }
                    v.text(t_us, false, d)
                }
                MavMessage::HEARTBEAT(_) if h.component_id == own_comp => hb_pending = Some(r),
                MavMessage::GLOBAL_POSITION_INT(_)
                | MavMessage::V2_EXTENSION(_)
                | MavMessage::POSITION_TARGET_LOCAL_NED(_)
                    if h.component_id == own_comp =>
                {
                    out(&mut v, r)
                }
                _ => {}
            }
        } else if peer_of(h).is_some_and(|id| formation.contains(&id)) {
            // Everything a formation peer's companion broadcast that reached us.
            v.peer_in += 1;
        }
    }
    v.peer_out += own_texts / 2;
    v.parts[0].fixes = v.fixes.len();
    v.parts[0].ticks = v.ticks.len();
    v
}

pub(super) fn span_of(t: impl Iterator<Item = u64>) -> Option<(u64, u64)> {
    t.fold(None, |acc, t| {
        Some(acc.map_or((t, t), |(a, b): (u64, u64)| (a.min(t), b.max(t))))
    })
}

/// Joins the log files of each vehicle: consecutive files of one daemon run (rotation), or,
/// given explicitly, of several runs; overlapping files of one vehicle are refused.
pub(super) fn join_parts(mut files: Vec<Vehicle>, from_dir: bool) -> Result<Vec<Vehicle>> {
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
pub(super) fn logged_seed(log: &Path) -> Option<u64> {
    #[derive(serde::Deserialize)]
    struct Seed {
        seed: Option<u64>,
    }
    let text = std::fs::read_to_string(log.with_extension("json")).ok()?;
    serde_json::from_str::<Seed>(&text).ok()?.seed
}

pub(super) fn read_sidecar(log: &Path) -> Result<Sidecar> {
    let p = log.with_extension("json");
    let text = std::fs::read_to_string(&p)
        .with_context(|| format!("reading the sidecar {}", p.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))
}

/// Logs with their sidecars.
pub(super) type Logs = Vec<(PathBuf, Sidecar)>;

/// The logs to review with their sidecars, the run's name and the default output folder.
pub(super) fn collect(inputs: &[PathBuf]) -> Result<(Logs, String, PathBuf)> {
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

pub(super) fn human_size(b: u64) -> String {
    match b {
        b if b >= 1 << 30 => format!("{:.1} GB", b as f64 / 1e9),
        b if b >= 1 << 20 => format!("{:.1} MB", b as f64 / 1e6),
        b if b >= 1 << 10 => format!("{:.1} kB", b as f64 / 1e3),
        b => format!("{b} B"),
    }
}

/// Reads and decodes every log file, one thread per file.
pub(super) fn read_all(found: Logs) -> Result<Vec<Vehicle>> {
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
