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
//! Nothing else the simulator alone writes (`summary.json`, `trace.csv`) is used.
//!
//! Time is `(t_us - base_us) / 1e6` with the earliest sidecar `base_us` (the simulator's
//! t = 0, or the first daemon's start), so every vehicle shares one clock. The formation is
//! sampled on a common 20 Hz grid of that clock, over the span where every vehicle has a
//! position: each vehicle's latest fix at or before the grid time. Connectivity, lambda_2,
//! link ratios, distances and the l_min counts are per grid step: `uav_distance_violations`
//! and `obstacle_clearance_violations` count grid-step pairs, not physics steps as in
//! `cmufc sim`, so the counts of the same flight are smaller (the simulator's physics runs
//! at 40 Hz). R_c is recomputed from the positions with the mission's channel model, except
//! where better is known: a vehicle that sensed the interference (`MAP_N` in its log) counts
//! with its own logged R_c (`RC`), and a simulated run's `world.json` (the world it flew:
//! true interferers, channel and shadowing) gives every vehicle the true R_c; the R_c figure
//! then draws the law's R_c against it, and the map the located sources against the true.

use crate::plot::{register_embedded_font, series_colour, tick_label};
use crate::simcmd::known;
use crate::simlog::Sidecar;
use anyhow::{Context, Result, anyhow, bail};
use cmufc_core::geo::{Ne, ne};
use cmufc_core::graph::algebraic_connectivity;
use cmufc_core::law::LawContext;
use cmufc_core::mavlink::dialects::ardupilotmega::STATUSTEXT_DATA;
use cmufc_core::mission::Mission;
use cmufc_core::proto::{COMP_AUTOPILOT, DecodeStats, MavMessage};
use cmufc_core::tlog::{self, Decision};
use cmufc_sitl::metrics::{
    Announcement, FlightMetrics, OWN_ID_COUNTER, Reassembler, RepairTally, RunFacts, Summary,
};
use cmufc_sitl::radio_load::RadioLoadMeter;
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
    /// Also write the flight as one MCAP file for Foxglove: each vehicle's fixes
    /// (LocationFix) and ticks, the formation's scene (SceneUpdate: vehicles, links, R_c) and
    /// metrics, and the events (Log).
    #[arg(long, value_name = "FILE")]
    pub mcap: Option<PathBuf>,
}

/// Rate of the common review grid, Hz.
pub const GRID_HZ: f64 = 20.0;
/// Period of the review grid, microseconds.
const GRID_US: i64 = 50_000;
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

mod analysis;
mod charts;
mod figures;
mod foxglove;
mod logs;
mod report;
mod table;

use analysis::*;
use charts::*;
use figures::*;
use logs::*;
use report::*;
use table::*;

// ---------------------------------------------------------------------------------------
// The command

/// The simulated world beside the logs (`world.json`, written by `cmufc sim`), if any.
fn read_world(dir: &Path) -> Result<Option<cmufc_sitl::world::World>> {
    let path = dir.join("world.json");
    if !path.exists() {
        return Ok(None);
    }
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let file: cmufc_sitl::world::WorldFile =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    eprintln!("R_c from the simulated world in {}", path.display());
    Ok(Some(file.world()))
}

/// Runs `cmufc review`.
pub fn run_cmd(a: ReviewArgs) -> Result<ExitCode> {
    let started = Instant::now();
    let (found, name, dir) = collect(&a.inputs)?;
    let from_dir = matches!(a.inputs.as_slice(), [d] if d.is_dir());
    let out = a.out.unwrap_or_else(|| dir.clone());
    let vehicles = join_parts(read_all(found)?, from_dir)?;
    let world = read_world(&dir)?;
    let mut rv = analyse(vehicles, name, started, world.as_ref())?;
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
    let mcap = match &a.mcap {
        Some(p) => Some((p, foxglove::write_mcap(&rv, p)?)),
        None => None,
    };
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
    if let Some((p, counts)) = &mcap {
        let total: u64 = counts.values().sum();
        println!(
            "  {} (MCAP for Foxglove: {total} messages on {} topics)",
            p.display(),
            counts.len()
        );
        for (topic, n) in counts {
            println!("    {topic}: {n}");
        }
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
mod tests;
