//! `cmufc sim`: one lockstep run, its metrics table, and its four outputs.

use crate::plot::{
    LinksFigure, MapFigure, PlotInterferer, PlotLink, PlotObstacle, PlotTrack, draw_links, draw_map,
};
use anyhow::Context;
use cmufc_core::mission::Controller;
use cmufc_core::swarm_id::SwarmId;
use cmufc_sitl::scenario::Scenario;
use cmufc_sitl::sim::{self, SimResult, Summary};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Arguments of `cmufc sim`.
#[derive(clap::Args, Debug)]
pub struct SimArgs {
    /// Scenario file.
    #[arg(default_value = "config/scenarios/paper-complex.toml")]
    pub scenario: PathBuf,
    /// Control law.
    #[arg(long, value_enum, default_value_t = ControllerArg::Cmufc)]
    pub controller: ControllerArg,
    /// Seed for the scenario's random ranges and the radio (default: the scenario's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output folder (default: runs/<scenario>-<controller>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Skip the PNG plots (faster for sweeps).
    #[arg(long)]
    pub no_plots: bool,
    /// Skip the per-vehicle field logs (`vehicle-<id>.tlog` and `.json`): a formation of
    /// hundreds of vehicles writes gigabytes of them, held in memory until the end.
    #[arg(long)]
    pub no_logs: bool,
    /// Keep the field logs of these vehicles only (ids, comma-separated): the logs of a
    /// formation of hundreds, held in memory until the end, outgrow the machine.
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "ID,...",
        conflicts_with = "no_logs"
    )]
    pub logs_of: Vec<u16>,
    /// What the daemons are told of the world's interferers (default: the scenario's
    /// `[sim] interference`, `configured`).
    #[arg(long, value_enum)]
    pub interference: Option<crate::sweep::InterferenceArg>,
}

/// Controller names on the command line.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ControllerArg {
    /// CMUFC (the paper's algorithm).
    Cmufc,
    /// The traditional APF formation baseline.
    Apf,
}

impl From<ControllerArg> for Controller {
    fn from(c: ControllerArg) -> Self {
        match c {
            ControllerArg::Cmufc => Controller::Cmufc,
            ControllerArg::Apf => Controller::Apf,
        }
    }
}

/// Runs `cmufc sim`.
pub fn run_cmd(a: SimArgs) -> anyhow::Result<ExitCode> {
    let mut sc = Scenario::load(&a.scenario)?;
    if let Some(k) = a.interference {
        sc.sim.interference = k.into();
    }
    let seed = a.seed.unwrap_or(sc.seed);
    let controller: Controller = a.controller.into();
    let resolved = sc.resolve(seed, controller, &a.scenario)?;
    if let Some(w) = resolved.mission.gossip_depth_warning(sc.sim.peer_hz) {
        eprintln!("warning: {w}");
    }
    let told = resolved.mission.interferers.len();
    let world = resolved.world.interferers.len();
    let keep = logs_kept(&a, &resolved.ids)?;
    let mut logs = crate::simlog::MemLogs::new(keep);
    let res = if a.no_logs {
        sim::run_logged(&sc, resolved, &mut Progress::new(&mut sim::NoLog))?
    } else {
        sim::run_logged(&sc, resolved, &mut Progress::new(&mut logs))?
    };
    let out = a.out.unwrap_or_else(|| {
        PathBuf::from(format!(
            "runs/{}-{}{}",
            sc.name,
            controller.name(),
            crate::sweep::knowledge_suffix(sc.sim.interference)
        ))
    });
    write_outputs(&sc, &res, &out, !a.no_plots)?;
    if !a.no_logs {
        logs.write(
            &out,
            &res.resolved.ids,
            &res.companions,
            &res.resolved.mission,
            res.resolved.seed,
        )?;
    }
    let ap = sc.sim.autopilot;
    let ap_name = match ap {
        cmufc_sitl::personality::Autopilot::Px4 => "PX4",
        cmufc_sitl::personality::Autopilot::ArduPilot => "ArduPilot",
    };
    println!(
        "vehicle model {} under the {ap_name} personality ([vehicle] model, [sim] autopilot)",
        sc.vehicle.model.for_autopilot(ap).name()
    );
    if world > 0 || told > 0 {
        println!(
            "interference {}: the daemons are told {told} of the world's {world} interferers{} ([sim] interference, --interference)",
            sc.sim.interference.name(),
            if res
                .resolved
                .world
                .differs_from_told(sc.sim.interference, &sc.channel)
            {
                "; the world's channel differs from what they are told"
            } else {
                ""
            }
        );
        if res.resolved.mission.sense_interference {
            println!(
                "  sensed: the daemons share their radios' floors and locate the sources in them; the told ones are the prior"
            );
        }
    }
    print_table(&res.summary);
    for l in &res.summary.localisation {
        let err = match (l.position_error_m, l.power_error_db) {
            (Some(p), Some(d)) => format!("median error {p:.1} m, {d:+.2} dB"),
            _ => "not located".into(),
        };
        println!(
            "  interferer ({:.0}, {:.0}) m, {:.1} dBm, passed within {:.0} m: located by {} of {} vehicles, {err}",
            l.north_m, l.east_m, l.power_dbm, l.passed_within_m, l.located_by, l.vehicles
        );
    }
    println!();
    println!("outputs in {}/", out.display());
    if !a.no_logs {
        println!(
            "  {}/vehicle-<id>.tlog (MAVLink logs: every frame in and out, and the decisions)",
            out.display()
        );
    }
    for f in ["summary.json", "trace.csv", "map.png", "links.png"] {
        if !(a.no_plots && f.ends_with(".png")) {
            println!("  {}", out.join(f).display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Writes summary.json, trace.csv and (with `plots`) map.png and links.png into `out`.
pub fn write_outputs(
    sc: &Scenario,
    res: &SimResult,
    out: &Path,
    plots_too: bool,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    write_summary(&res.summary, &out.join("summary.json"))?;
    write_trace(res, &out.join("trace.csv"))?;
    // The world the run flew, for `cmufc review` (true R_c and interferers).
    let world = serde_json::to_string_pretty(&res.resolved.world.to_file())?;
    std::fs::write(out.join("world.json"), world + "\n")
        .with_context(|| format!("writing {}", out.join("world.json").display()))?;
    if plots_too {
        plots(sc, res, out)?;
    }
    Ok(())
}

fn write_summary(s: &Summary, path: &Path) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(s)?;
    std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))
}

fn write_trace(res: &SimResult, path: &Path) -> anyhow::Result<()> {
    let f = std::fs::File::create(path).with_context(|| format!("writing {}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    writeln!(w, "time_s,id,north_m,east_m,vn_mps,ve_mps,rc_m,scale,slot")?;
    for r in &res.trace {
        writeln!(
            w,
            "{:.3},{},{:.3},{:.3},{:.3},{:.3},{:.2},{:.4},{}",
            r.t, r.id, r.north, r.east, r.vn, r.ve, r.rc, r.scale, r.slot
        )?;
    }
    w.flush()?;
    Ok(())
}

fn plots(sc: &Scenario, res: &SimResult, out: &Path) -> anyhow::Result<()> {
    let m = &res.resolved.mission;
    let obstacles: Vec<PlotObstacle> = m
        .obstacles
        .iter()
        .map(|o| PlotObstacle {
            north_m: o.center.x,
            east_m: o.center.y,
            radius_m: o.radius,
        })
        .collect();
    let interferers: Vec<PlotInterferer> = m
        .interferers
        .iter()
        .map(|i| PlotInterferer {
            north_m: i.pos.x,
            east_m: i.pos.y,
            power_dbm: i.power_dbm,
        })
        .collect();
    let mut tracks: Vec<PlotTrack> = res
        .resolved
        .ids
        .iter()
        .map(|&id| PlotTrack {
            id,
            samples: Vec::new(),
        })
        .collect();
    for r in &res.trace {
        if let Some(k) = res.resolved.ids.iter().position(|&id| id == r.id) {
            tracks[k].samples.push((r.t, r.north, r.east));
        }
    }
    let route: Vec<(f64, f64)> = res.route.iter().map(|p| (p.x, p.y)).collect();
    let title = format!(
        "{} - {} (seed {})",
        sc.name,
        m.controller.name().to_uppercase(),
        known(res.summary.seed)
    );
    draw_map(
        &MapFigure {
            title: &title,
            obstacles: &obstacles,
            interferers: &interferers,
            start_ne: (m.start.x, m.start.y),
            target_ne: (m.target.x, m.target.y),
            tracks: &tracks,
            planned_path: &route,
        },
        &out.join("map.png"),
    )?;
    // Rows of one time step (a lost vehicle has none after its loss); a designed link
    // joins the vehicles flying its two slots at that time (a repair moves them).
    let mut steps: Vec<&[cmufc_sitl::sim::TraceRow]> = Vec::new();
    let mut rest = &res.trace[..];
    while let Some(first) = rest.first() {
        let k = rest.iter().take_while(|r| r.t == first.t).count();
        steps.push(&rest[..k]);
        rest = &rest[k..];
    }
    let links: Vec<PlotLink> = res
        .links
        .iter()
        .map(|&(a, b)| {
            let mut l = PlotLink {
                a: res.resolved.ids[a],
                b: res.resolved.ids[b],
                t_s: Vec::with_capacity(steps.len()),
                length_m: Vec::with_capacity(steps.len()),
                range_m: Vec::with_capacity(steps.len()),
            };
            for rows in &steps {
                let (Some(ra), Some(rb)) = (
                    rows.iter().find(|r| r.slot == a),
                    rows.iter().find(|r| r.slot == b),
                ) else {
                    continue;
                };
                l.t_s.push(ra.t);
                l.length_m
                    .push((ra.north - rb.north).hypot(ra.east - rb.east));
                l.range_m.push(ra.rc.min(rb.rc));
            }
            l
        })
        .collect();
    draw_links(
        &LinksFigure {
            title: &format!("{title}: designed link length vs usable range min(Rc_i, Rc_j)"),
            links: &links,
        },
        &out.join("links.png"),
    )?;
    Ok(())
}

fn opt(v: Option<f64>, unit: &str) -> String {
    v.map_or("-".to_string(), |x| format!("{x:.2}{unit}"))
}

/// A figure the source may not know (`null` in summary.json), "-" when it does not.
pub fn known<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or("-".to_string(), |x| x.to_string())
}

/// Prints the metrics table.
pub fn print_table(s: &Summary) {
    let mut rows: Vec<(&str, String)> = vec![
        ("scenario", s.scenario.clone()),
        ("controller", s.controller.clone()),
        ("seed", known(s.seed)),
        ("uavs", s.uavs.to_string()),
        ("sim time", format!("{:.1} s", s.sim_time_s)),
        (
            "wall time",
            format!(
                "{:.3} s ({:.0}x real time)",
                s.wall_time_s,
                s.sim_time_s / s.wall_time_s.max(1e-9)
            ),
        ),
        ("reached target", s.reached_target.to_string()),
        ("time to target", opt(s.time_to_target_s, " s")),
        ("min UAV distance", format!("{:.2} m", s.min_uav_distance_m)),
        (
            "min obstacle clearance",
            opt(s.min_obstacle_clearance_m, " m"),
        ),
        (
            "UAV distance violations",
            s.uav_distance_violations.to_string(),
        ),
        (
            "obstacle violations",
            s.obstacle_clearance_violations.to_string(),
        ),
        ("connected fraction", format!("{:.4}", s.connected_fraction)),
        (
            "designed links usable",
            format!("{:.4}", s.designed_links_usable_fraction),
        ),
        ("min lambda_2", format!("{:.3}", s.min_lambda2)),
        (
            "max link / range",
            format!("{:.2}", s.max_designed_link_ratio),
        ),
        (
            "min formation scale",
            s.min_scale.map_or("-".into(), |x| format!("{x:.3}")),
        ),
        (
            "formation RMS error",
            format!("{:.2} m", s.formation_rms_error_m),
        ),
        ("repairs", s.repairs.to_string()),
        ("reassignments", s.reassignments.to_string()),
    ];
    if let Some(l) = &s.radio_load {
        rows.push((
            "radio per vehicle",
            format!(
                "{:.0} B/s, {:.1} frames/s (busiest {:.0} B/s)",
                l.mean_bytes_per_s, l.mean_frames_per_s, l.max_bytes_per_s
            ),
        ));
    }
    let w = rows.iter().map(|r| r.0.len()).max().unwrap_or(0);
    for (k, v) in rows {
        println!("  {k:<w$}  {v}");
    }
}

/// Which slots' field logs `a` keeps: all, none (`--no-logs`) or those of `--logs-of`,
/// every one of which must be a vehicle of the formation `ids`.
fn logs_kept(a: &SimArgs, ids: &[SwarmId]) -> anyhow::Result<Vec<bool>> {
    if a.logs_of.is_empty() {
        return Ok(vec![!a.no_logs; ids.len()]);
    }
    let mut keep = vec![false; ids.len()];
    for &id in &a.logs_of {
        let k = ids.iter().position(|v| v.get() == id).with_context(|| {
            format!(
                "--logs-of {id}: no such vehicle in this formation (ids {} to {})",
                ids[0],
                ids[ids.len() - 1]
            )
        })?;
        keep[k] = true;
    }
    Ok(keep)
}

/// A long run's progress on stderr: one line every [`Progress::EVERY`] of wall time, so a
/// run shorter than that prints nothing. Frames go on to the wrapped log.
struct Progress<'a> {
    log: &'a mut dyn sim::FrameLog,
    start: std::time::Instant,
    shown: std::time::Duration,
}

impl<'a> Progress<'a> {
    const EVERY: std::time::Duration = std::time::Duration::from_secs(30);

    fn new(log: &'a mut dyn sim::FrameLog) -> Self {
        Progress {
            log,
            start: std::time::Instant::now(),
            shown: std::time::Duration::ZERO,
        }
    }
}

impl sim::FrameLog for Progress<'_> {
    fn enabled(&self) -> bool {
        self.log.enabled()
    }
    fn record(&mut self, vehicle: usize, t_us: u64, link: sim::LogLink, frame: &[u8]) {
        self.log.record(vehicle, t_us, link, frame);
    }
    fn progress(&mut self, t: f64, duration: f64) {
        let wall = self.start.elapsed();
        if wall >= self.shown + Self::EVERY {
            self.shown = wall;
            let w = wall.as_secs_f64();
            eprintln!(
                "sim: {t:.0} of {duration:.0} s simulated in {w:.0} s ({:.2}x real time)",
                t / w
            );
        }
    }
}
