//! `cmufc replay LOG`: run one vehicle's whole [`Companion`] again on its logged inputs, at
//! their logged times, and compare everything it produces with what the log says it
//! produced: every setpoint, command, broadcast and decision, pass by pass.
//!
//! A log (format [`LOG_FORMAT`]) holds, in the order the companion saw them: frames from
//! the vehicle's own FC (our system id, any component but ours), frames from peers (other
//! system ids), a `BOOT` decision where the companion started, a `PASS` decision where each
//! pass ran, and after it everything that pass
//! produced (our system id, component `COMP_ONBOARD`). The companion's clock is
//! `(t_us - base_us) / 1e6`, and its configuration is the sidecar's, whole.
//!
//! The peer link's counters (signatures, CRC, two sources) are an input too: the driver
//! logs them as `LK_*` records where it hands them over, and replay hands them over there
//! again. Two inputs are not in the log: floods (counted, not logged) and, in logs written
//! before the `LK_*` records, the link's counters; the counter records (`RJ_*`, `SIG_OK`,
//! `ID_2SRC`) are then not compared.

use crate::simlog::{LOG_FORMAT, Sidecar, code_version};
use anyhow::{Context, bail};
use cmufc_core::companion::Companion;
use cmufc_core::companion::{Link, LinkCounters};
use cmufc_core::law::LawContext;
use cmufc_core::proto::{DecodeStats, MavMessage};
use cmufc_core::tlog::Decision;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;

/// Arguments of `cmufc replay`.
#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// A vehicle's `.tlog` (its `.json` sidecar must be beside it).
    pub log: PathBuf,
    /// Print the first N differences (logged and replayed frame, companion time).
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub show: usize,
}

/// What a replay found.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct ReplayReport {
    /// Companion starts (`BOOT` records): more than one where the daemon restarted.
    pub boots: u64,
    /// Passes replayed.
    pub passes: u64,
    /// Control ticks (`TICK` records) replayed.
    pub ticks: u64,
    /// Setpoints compared.
    pub compared: u64,
    /// Largest |recomputed - logged| over vx, vy, vz of the setpoints compared, m/s.
    pub max_diff: f64,
    /// Setpoints present on one side only, or in another place of the pass.
    pub mismatched_setpoints: u64,
    /// Other frames (commands, broadcasts, decisions) that differ, or are present on one
    /// side only.
    pub mismatched_frames: u64,
    /// Companion time of the first difference, s.
    pub first_diff_at: Option<f64>,
    /// The code that wrote the log, when it is not this one.
    pub written_by_other_code: Option<String>,
}

impl ReplayReport {
    /// Nothing differed.
    pub fn exact(&self) -> bool {
        self.max_diff == 0.0 && self.mismatched_setpoints == 0 && self.mismatched_frames == 0
    }
}

/// The records made from inputs the log does not hold (see the module documentation):
/// the counter records, unless `counters` (the log holds the link's counters).
fn uncomparable(counters: bool, msg: &MavMessage) -> bool {
    !counters && matches!(Decision::from_msg(msg), Some(Decision::Counter(..)))
}

/// Reads and checks the sidecar of `log`: a log this code cannot replay is refused with
/// the reason.
pub fn read_sidecar(log: &Path) -> anyhow::Result<Sidecar> {
    let side_path = log.with_extension("json");
    let text = std::fs::read_to_string(&side_path)
        .with_context(|| format!("reading the sidecar {}", side_path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", side_path.display()))?;
    let format = v
        .get("format")
        .and_then(serde_json::Value::as_u64)
        .unwrap_or(1);
    if format != u64::from(LOG_FORMAT) {
        bail!(
            "{} is log format {format}; this cmufc replays format {LOG_FORMAT} only. {}",
            side_path.display(),
            if format < u64::from(LOG_FORMAT) {
                "Format 1 logs carry 2 of the companion's configuration fields and no pass \
                 markers, so the flight cannot be reproduced: fly it again with this version"
            } else {
                "It was written by a newer cmufc"
            }
        );
    }
    serde_json::from_value(v).with_context(|| {
        format!(
            "{}: the configuration it records is not one this cmufc can rebuild",
            side_path.display()
        )
    })
}

/// Pass-by-pass comparison of what the replayed companion sends with what was logged.
struct Compare {
    rep: ReplayReport,
    /// The counter records are compared (see [`uncomparable`]).
    counters: bool,
    expected: VecDeque<MavMessage>,
    /// Differences still to print (`--show`).
    show: usize,
}

impl Compare {
    fn print(&mut self, now: f64, logged: Option<&MavMessage>, replayed: Option<&MavMessage>) {
        if self.show > 0 {
            self.show -= 1;
            println!("  at {now:.3} s: logged   {logged:?}\n               replayed {replayed:?}");
        }
    }

    fn differ(&mut self, now: f64, setpoint: bool) {
        if setpoint {
            self.rep.mismatched_setpoints += 1;
        } else {
            self.rep.mismatched_frames += 1;
        }
        self.rep.first_diff_at.get_or_insert(now);
    }

    /// The replayed pass made frames the log does not have.
    fn close_pass(&mut self, now: f64) {
        while let Some(m) = self.expected.pop_front() {
            if !uncomparable(self.counters, &m) {
                self.print(now, None, Some(&m));
                let sp = matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_));
                self.differ(now, sp);
            }
        }
    }

    /// One frame the log says the companion produced.
    fn logged(&mut self, now: f64, got: &MavMessage) {
        // Without the link's counters in the log, counter records are left out on both
        // sides: they reached the logged companion between passes, and the replayed one
        // never.
        if uncomparable(self.counters, got) {
            return;
        }
        while self
            .expected
            .front()
            .is_some_and(|m| uncomparable(self.counters, m))
        {
            self.expected.pop_front();
        }
        let want = self.expected.pop_front();
        match (want, got) {
            (
                Some(MavMessage::SET_POSITION_TARGET_LOCAL_NED(a)),
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(b),
            ) => {
                self.rep.compared += 1;
                let diff = [a.vx - b.vx, a.vy - b.vy, a.vz - b.vz]
                    .iter()
                    .fold(0.0f64, |m, x| m.max(f64::from(x.abs())));
                self.rep.max_diff = self.rep.max_diff.max(diff);
                if a != *b {
                    self.print(
                        now,
                        Some(got),
                        Some(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(a)),
                    );
                    self.rep.first_diff_at.get_or_insert(now);
                    if diff == 0.0 {
                        self.rep.mismatched_setpoints += 1;
                    }
                }
            }
            (Some(w), g) if w == *g => {}
            (w, g) => {
                self.print(now, Some(g), w.as_ref());
                let sp = matches!(g, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_))
                    || matches!(w, Some(MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)));
                self.differ(now, sp);
            }
        }
    }
}

/// Replays `log`.
pub fn replay(log: &Path) -> anyhow::Result<ReplayReport> {
    replay_showing(log, 0)
}

/// Replays `log`, printing its first `show` differences.
pub fn replay_showing(log: &Path, show: usize) -> anyhow::Result<ReplayReport> {
    let side = read_sidecar(log)?;
    let bytes = std::fs::read(log).with_context(|| format!("reading {}", log.display()))?;
    let mut stats = DecodeStats::default();
    let records = cmufc_core::tlog::read(&bytes, &mut stats);
    let ctx = Arc::new(LawContext::new(&side.mission)?);
    let mut comp = Companion::new(ctx, side.companion.clone())?;
    let own = u32::from(side.sysid);
    let own_comp = side.id().component();
    let own_record = |r: &cmufc_core::tlog::Record| {
        r.frame.header.system_id == own && r.frame.header.component_id == own_comp
    };
    let mut link = LinkCounters::default();
    let counters = records
        .iter()
        .any(|r| own_record(r) && link.apply_record(&r.frame.msg));
    link = LinkCounters::default();
    let mut cmp = Compare {
        counters,
        rep: ReplayReport {
            written_by_other_code: (side.version != code_version()).then(|| side.version.clone()),
            ..ReplayReport::default()
        },
        expected: VecDeque::new(),
        show,
    };
    let mut now = 0.0;
    for r in &records {
        now = r.t_us.saturating_sub(side.base_us) as f64 / 1e6;
        let (h, msg) = (&r.frame.header, &r.frame.msg);
        let ours = own_record(r);
        if ours && link.apply_record(msg) {
            // The link's counters, handed over here (between passes).
            cmp.close_pass(now);
            comp.set_link_counters(link);
            continue;
        }
        if !ours {
            cmp.close_pass(now);
            let link = if h.system_id == own && h.component_id == cmufc_core::linkq::COMP_RADIO {
                Link::Radio
            } else if h.system_id == own {
                Link::Fc
            } else {
                Link::Peers
            };
            let _ = comp.handle(now, link, h, msg);
            continue;
        }
        match Decision::from_msg(msg) {
            Some(Decision::Boot) => {
                // The companion (re)started here: a restarted daemon, in the simulator's
                // log of that vehicle.
                cmp.close_pass(now);
                cmp.rep.boots += 1;
                link = LinkCounters::default();
                if cmp.rep.boots > 1 {
                    comp = Companion::new(
                        Arc::new(LawContext::new(&side.mission)?),
                        side.companion.clone(),
                    )?;
                }
            }
            Some(Decision::Pass) => {
                cmp.close_pass(now);
                cmp.rep.passes += 1;
                comp.poll(now);
                while let Some(t) = comp.poll_transmit() {
                    cmp.expected.push_back(t.msg);
                }
                // The pass marker itself is the first frame of the pass.
                cmp.logged(now, msg);
            }
            Some(Decision::Tick(_)) => {
                cmp.rep.ticks += 1;
                cmp.logged(now, msg);
            }
            _ => cmp.logged(now, msg),
        }
    }
    cmp.close_pass(now);
    Ok(cmp.rep)
}

/// Runs `cmufc replay`.
pub fn run_cmd(a: ReplayArgs) -> anyhow::Result<ExitCode> {
    let rep = replay_showing(&a.log, a.show)?;
    println!("replayed {}", a.log.display());
    if let Some(v) = &rep.written_by_other_code {
        println!(
            "  note: written by cmufc {v}, replayed by {}",
            code_version()
        );
    }
    println!("  passes                 {}", rep.passes);
    println!("  control ticks          {}", rep.ticks);
    println!("  setpoints compared     {}", rep.compared);
    println!("  mismatched setpoints   {}", rep.mismatched_setpoints);
    println!("  mismatched frames      {}", rep.mismatched_frames);
    println!("  max |setpoint diff|    {:e} m/s", rep.max_diff);
    if let Some(t) = rep.first_diff_at {
        println!("  first difference at    {t:.3} s");
    }
    Ok(if rep.exact() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
