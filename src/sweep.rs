//! `cmufc sweep`: a Monte Carlo sweep of one scenario over seeds S..S+N, for one or both
//! controllers, in parallel, into `sweep.json` and a table.
//!
//! Each seed resolves the scenario's random ranges (obstacle and interferer placement,
//! interferer power, start jitter) and runs the lockstep simulator without field logs or
//! plots. Runs are independent, so the results depend only on the seeds, never on the
//! number of jobs or on which thread ran what: `sweep.json` holds no wall times.
//! `runs.jsonl` beside it holds one line per run, in controller and seed order, so that a
//! single seed (say, one that lost a link) can be found and flown again with `cmufc sim`.
//!
//! `--shard I/N` runs one N-th of the seeds, for a cluster; `cmufc sweep merge` rebuilds
//! `sweep.json` from the shards ([`shard`], docs/cluster.md).

mod shard;
pub use shard::{Manifest, MergeArgs, Shard, ShardArg};

use anyhow::Context;
use cmufc_core::mission::Controller;
use cmufc_sitl::scenario::Scenario;
pub use cmufc_sitl::sim::RECONNECT_BOUND_S;
use cmufc_sitl::sim::{self, SimResult};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Arguments of `cmufc sweep`.
#[derive(clap::Args, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SweepArgs {
    /// `merge`: rebuild sweep.json from the shards of a sweep.
    #[command(subcommand)]
    pub cmd: Option<SweepCmd>,
    /// Scenario file.
    #[arg(required = true)]
    pub scenario: Option<PathBuf>,
    /// Number of seeds per controller (S..S+N).
    #[arg(long, required = true)]
    pub runs: Option<u64>,
    /// First seed S (default: the scenario's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Control law(s) to sweep.
    #[arg(long, value_enum, default_value_t = SweepController::Both)]
    pub controller: SweepController,
    /// Parallel runs (default: every core).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Output folder for sweep.json (default: runs/<scenario>-sweep/, with
    /// -oracle or -blind after it for those).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// What the daemons are told of the world's interferers (default: the scenario's
    /// `[sim] interference`, `configured`).
    #[arg(long, value_enum)]
    pub interference: Option<InterferenceArg>,
    /// Run only shard I of N (I from 0): the seeds S+k with k mod N = I. `auto` takes I and
    /// N from a Slurm job array, or I from a Kubernetes Indexed Job with `auto/N`. The
    /// shard writes runs.jsonl and shard.json (default folder: shard-I-of-N in the sweep's);
    /// `cmufc sweep merge` joins them (docs/cluster.md).
    #[arg(long)]
    pub shard: Option<ShardArg>,
}

/// The subcommands of `cmufc sweep`.
#[derive(clap::Subcommand, Debug)]
pub enum SweepCmd {
    /// Rebuild sweep.json, runs.jsonl and the table from the folders of a sharded sweep
    /// (`--shard`), checking that they are shards of one sweep and that no seed is missing.
    Merge(MergeArgs),
}

/// What the daemons are told of the world's interference (docs/algorithm.md §3.26).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum InterferenceArg {
    /// Every interferer of the world at its true power, and the true path-loss exponent.
    Oracle,
    /// The interferers the scenario marks `known`, at the power it tells the mission.
    Configured,
    /// No interferer at all.
    Blind,
    /// The configured interferers as a prior; the daemons locate the others from their
    /// radios' floors (docs/algorithm.md §3.26).
    Sensed,
}

impl From<InterferenceArg> for cmufc_sitl::world::Knowledge {
    fn from(k: InterferenceArg) -> Self {
        match k {
            InterferenceArg::Oracle => Self::Oracle,
            InterferenceArg::Configured => Self::Configured,
            InterferenceArg::Blind => Self::Blind,
            InterferenceArg::Sensed => Self::Sensed,
        }
    }
}

/// `-<knowledge>` for an output folder's name, empty for `configured` (the default).
pub fn knowledge_suffix(k: cmufc_sitl::world::Knowledge) -> String {
    if k == cmufc_sitl::world::Knowledge::Configured {
        String::new()
    } else {
        format!("-{}", k.name())
    }
}

/// Controllers on the command line of `cmufc sweep`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SweepController {
    /// CMUFC (the paper's algorithm).
    Cmufc,
    /// The traditional APF formation baseline.
    Apf,
    /// Both, on the same seeds.
    Both,
}

impl SweepController {
    fn controllers(self) -> Vec<Controller> {
        match self {
            SweepController::Cmufc => vec![Controller::Cmufc],
            SweepController::Apf => vec![Controller::Apf],
            SweepController::Both => vec![Controller::Cmufc, Controller::Apf],
        }
    }
}

/// What one run contributes to the sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOutcome {
    /// The seed of the layout and the radio.
    pub seed: u64,
    /// The run's figures; `None` when the seed gave no feasible layout or the run failed
    /// to start (the reason is in `error`).
    pub figures: Option<RunFigures>,
    /// Why there are no figures.
    pub error: Option<String>,
}

/// The figures of one simulated run that the sweep aggregates.
#[derive(Debug, Clone, PartialEq)]
pub struct RunFigures {
    /// Every UAV arrived in its final slot at the target.
    pub reached_target: bool,
    /// UAV-UAV plus UAV-obstacle l_min violations (physics-step pairs).
    pub violations: u64,
    /// Smallest UAV-UAV distance, metres.
    pub min_uav_distance_m: f64,
    /// Smallest UAV-obstacle-edge distance, metres (None without obstacles).
    pub min_obstacle_clearance_m: Option<f64>,
    /// Fraction of control steps with a connected usable-link graph.
    pub connected_fraction: f64,
    /// Longest stretch with a disconnected usable-link graph, seconds.
    pub max_reconnect_s: f64,
    /// Identity alarms raised and safety-push holds begun, summed over vehicles.
    pub alarms: (u64, u64),
    /// Each interferer passed within 300 m, when the daemons sensed: whether every vehicle
    /// located it, the median position error (m) and power error (dB) over the vehicles
    /// (`cmufc_sitl::localise`).
    pub localisation: Vec<(bool, Option<f64>, Option<f64>)>,
}

impl RunOutcome {
    /// One line of `runs.jsonl`: the seed, the controller and the figures, or the error.
    pub fn json_line(&self, controller: Controller) -> serde_json::Value {
        let mut v = serde_json::json!({ "controller": controller.name(), "seed": self.seed });
        if let Some(f) = &self.figures {
            v["reached_target"] = f.reached_target.into();
            v["violations"] = f.violations.into();
            v["min_uav_distance_m"] = f.min_uav_distance_m.into();
            v["min_obstacle_clearance_m"] = f.min_obstacle_clearance_m.into();
            v["connected_fraction"] = f.connected_fraction.into();
            v["max_reconnect_s"] = f.max_reconnect_s.into();
            v["identity_alarms"] = f.alarms.0.into();
            v["push_holds"] = f.alarms.1.into();
            v["failure"] = f.failure().into();
            if !f.localisation.is_empty() {
                v["localisation"] = (f.localisation.iter())
                    .map(|&(all, pos, power)| {
                        serde_json::json!({
                            "located_by_all": all,
                            "position_error_m": pos,
                            "power_error_db": power,
                        })
                    })
                    .collect::<Vec<_>>()
                    .into();
            }
        } else {
            v["failure"] = self.error.clone().into();
        }
        v
    }
}

impl RunFigures {
    /// From a finished run.
    pub fn of(res: &SimResult) -> Self {
        let s = &res.summary;
        Self {
            reached_target: s.reached_target,
            violations: s.uav_distance_violations + s.obstacle_clearance_violations,
            min_uav_distance_m: s.min_uav_distance_m,
            min_obstacle_clearance_m: s.min_obstacle_clearance_m,
            connected_fraction: s.connected_fraction,
            max_reconnect_s: max_reconnect_s(res),
            alarms: (s.identity_alarms.unwrap_or(0), s.push_holds.unwrap_or(0)),
            localisation: (s.localisation.iter())
                .map(|l| {
                    (
                        l.located_by == l.vehicles,
                        l.position_error_m,
                        l.power_error_db,
                    )
                })
                .collect(),
        }
    }

    /// Why this run is not a success (reached the target, no violation, never disconnected
    /// longer than [`RECONNECT_BOUND_S`]); `None` for a success.
    pub fn failure(&self) -> Option<String> {
        let mut why = Vec::new();
        if !self.reached_target {
            why.push("did not reach the target".to_string());
        }
        if self.violations > 0 {
            why.push(format!("{} l_min violations", self.violations));
        }
        if self.max_reconnect_s > RECONNECT_BOUND_S {
            why.push(format!(
                "disconnected for {:.1} s (bound {RECONNECT_BOUND_S} s)",
                self.max_reconnect_s
            ));
        }
        (!why.is_empty()).then(|| why.join("; "))
    }
}

/// The longest time the run's usable-link graph stayed disconnected, seconds: the
/// simulator's `max_reconnect_s` (of the vehicles not lost; a break still open at the end
/// counts to the end). A success stays within [`RECONNECT_BOUND_S`], the simulator's bound.
pub fn max_reconnect_s(res: &SimResult) -> f64 {
    res.summary.max_reconnect_s
}

/// One controller's aggregate: the object under its name in `sweep.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ControllerStats {
    /// Scenario name.
    pub scenario: String,
    /// First seed S; the seeds are S..S+runs.
    pub first_seed: u64,
    /// Runs (seeds).
    pub runs: u64,
    /// Fraction of runs that reached the target with no violation and no disconnected
    /// stretch longer than `reconnect_bound_s`.
    pub success_rate: f64,
    /// Fraction of runs with `connected_fraction == 1.0`.
    pub always_connected_rate: f64,
    /// l_min violations of both kinds, all runs.
    pub violations: u64,
    /// Smallest UAV-UAV distance of any run, metres.
    pub worst_min_uav_distance_m: Option<f64>,
    /// Smallest obstacle clearance of any run, metres (None without obstacles).
    pub worst_min_obstacle_clearance_m: Option<f64>,
    /// Mean connected fraction over the simulated runs.
    pub mean_connected_fraction: Option<f64>,
    /// Smallest connected fraction of any run.
    pub worst_connected_fraction: Option<f64>,
    /// Longest disconnected stretch of any run, seconds.
    pub worst_max_reconnect_s: Option<f64>,
    /// The bound a success stays within, seconds ([`RECONNECT_BOUND_S`]).
    pub reconnect_bound_s: f64,
    /// Identity alarms raised, all runs (docs/security.md): without an attack, none.
    pub identity_alarms: u64,
    /// Holds by the bound on the safety layer's push, all runs.
    pub push_holds: u64,
    /// The runs that failed, in seed order, with the reason.
    pub failed: Vec<FailedRun>,
    /// How well the interferers were located, when the daemons sensed them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub localisation: Option<LocalisationStats>,
}

/// Localisation over a sweep's runs: one entry per (run, interferer passed within 300 m).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LocalisationStats {
    /// Interferers passed within 300 m, summed over runs.
    pub passed: usize,
    /// Of those, the ones every sensing vehicle's map had a source within 300 m of.
    pub located_by_all: usize,
    /// Median and 95th percentile of the per-run median position error, m.
    pub position_error_m: (f64, f64),
    /// Median and 95th percentile of the per-run median |power error|, dB.
    pub power_error_db: (f64, f64),
}

/// The median and 95th percentile of `v` (nearest rank); NaN for none.
fn median_p95(mut v: Vec<f64>) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    (at(0.5), at(0.95))
}

fn localisation_stats(figs: &[&RunFigures]) -> Option<LocalisationStats> {
    let all: Vec<_> = figs.iter().flat_map(|f| f.localisation.iter()).collect();
    if all.is_empty() {
        return None;
    }
    Some(LocalisationStats {
        passed: all.len(),
        located_by_all: all.iter().filter(|l| l.0).count(),
        position_error_m: median_p95(all.iter().filter_map(|l| l.1).collect()),
        power_error_db: median_p95(all.iter().filter_map(|l| l.2.map(f64::abs)).collect()),
    })
}

/// One failed run in `sweep.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FailedRun {
    /// Its seed.
    pub seed: u64,
    /// Why it failed.
    pub reason: String,
}

/// Aggregates one controller's outcomes (any order; they are sorted by seed).
pub fn aggregate(scenario: &str, first_seed: u64, outcomes: &[RunOutcome]) -> ControllerStats {
    let mut sorted: Vec<&RunOutcome> = outcomes.iter().collect();
    sorted.sort_by_key(|o| o.seed);
    let figs: Vec<&RunFigures> = sorted.iter().filter_map(|o| o.figures.as_ref()).collect();
    let runs = sorted.len() as u64;
    let rate = |k: usize| {
        if runs == 0 {
            0.0
        } else {
            k as f64 / runs as f64
        }
    };
    let fold_min = |v: Vec<f64>| v.into_iter().reduce(f64::min);
    let failed: Vec<FailedRun> = sorted
        .iter()
        .filter_map(|o| {
            let reason = match (&o.figures, &o.error) {
                (Some(f), _) => f.failure()?,
                (None, Some(e)) => e.clone(),
                (None, None) => "no result".to_string(),
            };
            Some(FailedRun {
                seed: o.seed,
                reason,
            })
        })
        .collect();
    ControllerStats {
        scenario: scenario.to_string(),
        first_seed,
        runs,
        success_rate: rate(sorted.len() - failed.len()),
        always_connected_rate: rate(figs.iter().filter(|f| f.connected_fraction == 1.0).count()),
        violations: figs.iter().map(|f| f.violations).sum(),
        worst_min_uav_distance_m: fold_min(figs.iter().map(|f| f.min_uav_distance_m).collect()),
        worst_min_obstacle_clearance_m: fold_min(
            figs.iter()
                .filter_map(|f| f.min_obstacle_clearance_m)
                .collect(),
        ),
        mean_connected_fraction: (!figs.is_empty())
            .then(|| figs.iter().map(|f| f.connected_fraction).sum::<f64>() / figs.len() as f64),
        worst_connected_fraction: fold_min(figs.iter().map(|f| f.connected_fraction).collect()),
        worst_max_reconnect_s: figs.iter().map(|f| f.max_reconnect_s).reduce(f64::max),
        reconnect_bound_s: RECONNECT_BOUND_S,
        identity_alarms: figs.iter().map(|f| f.alarms.0).sum(),
        push_holds: figs.iter().map(|f| f.alarms.1).sum(),
        localisation: localisation_stats(&figs),
        failed,
    }
}

/// Resolves and runs `seed` with `controller`; a layout or setup error becomes the outcome.
pub fn run_one(sc: &Scenario, path: &Path, controller: Controller, seed: u64) -> RunOutcome {
    let res = sc
        .resolve(seed, controller, path)
        .map_err(|e| format!("no layout: {e}"))
        .and_then(|r| sim::run(sc, r).map_err(|e| format!("run failed: {e}")));
    match res {
        Ok(r) => RunOutcome {
            seed,
            figures: Some(RunFigures::of(&r)),
            error: None,
        },
        Err(e) => RunOutcome {
            seed,
            figures: None,
            error: Some(e),
        },
    }
}

/// Runs every (controller, seed) on `jobs` threads; `progress` is called once per finished
/// run. The outcomes come back per controller in seed order, whatever `jobs` is.
pub fn sweep(
    sc: &Scenario,
    path: &Path,
    controllers: &[Controller],
    seeds: &[u64],
    jobs: usize,
    progress: &(dyn Fn() + Sync),
) -> Vec<(Controller, Vec<RunOutcome>)> {
    let tasks: Vec<(usize, Controller, u64)> = controllers
        .iter()
        .enumerate()
        .flat_map(|(c, &ctrl)| seeds.iter().map(move |&s| (c, ctrl, s)))
        .collect();
    let results: Vec<Mutex<Option<RunOutcome>>> = tasks.iter().map(|_| Mutex::new(None)).collect();
    let next = AtomicUsize::new(0);
    std::thread::scope(|scope| {
        for _ in 0..jobs.clamp(1, tasks.len().max(1)) {
            scope.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(_, ctrl, seed)) = tasks.get(k) else {
                        break;
                    };
                    let o = run_one(sc, path, ctrl, seed);
                    *results[k].lock().unwrap_or_else(|e| e.into_inner()) = Some(o);
                    progress();
                }
            });
        }
    });
    let mut out: Vec<(Controller, Vec<RunOutcome>)> =
        controllers.iter().map(|&c| (c, Vec::new())).collect();
    for ((c, _, _), r) in tasks.iter().zip(results) {
        if let Some(o) = r.into_inner().unwrap_or_else(|e| e.into_inner()) {
            out[*c].1.push(o);
        }
    }
    out
}

/// Runs `cmufc sweep`.
pub fn run_cmd(a: SweepArgs) -> anyhow::Result<ExitCode> {
    if let Some(SweepCmd::Merge(m)) = a.cmd {
        return shard::merge_cmd(m);
    }
    let (Some(path), Some(runs)) = (a.scenario, a.runs) else {
        anyhow::bail!("a scenario file and --runs are needed (or `cmufc sweep merge DIR...`)");
    };
    anyhow::ensure!(runs >= 1, "--runs must be at least 1");
    let mut sc = Scenario::load(&path)?;
    if let Some(k) = a.interference {
        sc.sim.interference = k.into();
    }
    let first = a.seed.unwrap_or(sc.seed);
    let end = first
        .checked_add(runs)
        .context("--seed + --runs overflows")?;
    let jobs = a
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    anyhow::ensure!(jobs >= 1, "--jobs must be at least 1");
    let shard = a
        .shard
        .map(|s| s.resolve(|k| std::env::var(k).ok()))
        .transpose()?;
    let seeds: Vec<u64> = match shard {
        Some(s) => s.seeds(first, runs),
        None => (first..end).collect(),
    };
    let controllers = a.controller.controllers();
    let total = seeds.len() as u64 * controllers.len() as u64;
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{prefix} {pos}/{len} runs [{wide_bar}] {elapsed} (eta {eta})",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_prefix(format!("sweep {}", sc.name));
    let wall = std::time::Instant::now();
    let per = sweep(&sc, &path, &controllers, &seeds, jobs, &|| bar.inc(1));
    bar.finish_and_clear();
    let elapsed = wall.elapsed().as_secs_f64();

    let out_given = a.out.is_some();
    let mut out = a.out.unwrap_or_else(|| {
        PathBuf::from(format!(
            "runs/{}-sweep{}",
            sc.name,
            knowledge_suffix(sc.sim.interference)
        ))
    });
    if let (Some(s), false) = (shard, out_given) {
        out = out.join(format!("shard-{}-of-{}", s.index, s.count));
    }
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let runs_path = write_runs(&out, &per)?;
    let what = match shard {
        Some(s) => format!(
            "shard {}/{} of seeds {first}..{end}: {} seeds",
            s.index,
            s.count,
            seeds.len()
        ),
        None => format!("seeds {first}..{end}"),
    };
    println!(
        "{}: {what} ({} runs per controller, interference {}), {total} runs on {jobs} jobs in {elapsed:.1} s ({:.1} runs/s)",
        sc.name,
        seeds.len(),
        sc.sim.interference.name(),
        total as f64 / elapsed.max(1e-9)
    );
    let stats = aggregate_all(&sc.name, first, &per);
    let order: Vec<&ControllerStats> = per
        .iter()
        .filter_map(|(c, _)| stats.get(c.name()))
        .collect();
    let names: Vec<&str> = controllers.iter().map(|c| c.name()).collect();
    print_table(&names, &order);
    println!();
    match shard {
        Some(s) => {
            let m = Manifest::new(&sc, &path, first, runs, &controllers, s)?;
            let mpath = out.join(shard::MANIFEST);
            std::fs::write(&mpath, serde_json::to_string_pretty(&m)? + "\n")
                .with_context(|| format!("writing {}", mpath.display()))?;
            println!(
                "one line per run in {}; join the shards with `cmufc sweep merge`",
                runs_path.display()
            );
        }
        None => {
            let path = write_sweep_json(&out, &stats)?;
            println!(
                "sweep.json in {}, one line per run in {}",
                path.display(),
                runs_path.display()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Each controller's aggregate, by name (`sweep.json`'s object).
pub fn aggregate_all<'a>(
    scenario: &str,
    first_seed: u64,
    per: &'a [(Controller, Vec<RunOutcome>)],
) -> BTreeMap<&'a str, ControllerStats> {
    per.iter()
        .map(|(c, o)| (c.name(), aggregate(scenario, first_seed, o)))
        .collect()
}

/// Writes `sweep.json` into `out`; returns its path.
fn write_sweep_json(
    out: &Path,
    stats: &BTreeMap<&str, ControllerStats>,
) -> anyhow::Result<PathBuf> {
    let path = out.join("sweep.json");
    std::fs::write(&path, serde_json::to_string_pretty(stats)? + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// Writes `runs.jsonl` into `out`, one line per run in controller and seed order; returns
/// its path.
fn write_runs(out: &Path, per: &[(Controller, Vec<RunOutcome>)]) -> anyhow::Result<PathBuf> {
    let mut lines = String::new();
    for (c, outcomes) in per {
        for o in outcomes {
            lines += &(serde_json::to_string(&o.json_line(*c))? + "\n");
        }
    }
    let path = out.join(RUNS_FILE);
    std::fs::write(&path, lines).with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// The per-run results beside `sweep.json`, and in each shard's folder.
pub const RUNS_FILE: &str = "runs.jsonl";

/// `v` with `prec` decimals and `unit`, or "-".
fn opt(v: Option<f64>, prec: usize, unit: &str) -> String {
    v.map_or("-".to_string(), |x| format!("{x:.prec$}{unit}"))
}

/// Failed seeds the table lists per controller; sweep.json lists them all.
const TABLE_FAILED_SEEDS: usize = 10;

/// Prints the sweep's figures, one column per controller, then the failed seeds.
pub fn print_table(names: &[&str], stats: &[&ControllerStats]) {
    type Row = (&'static str, fn(&ControllerStats) -> String);
    let rows: [Row; 15] = [
        ("runs", |s| s.runs.to_string()),
        ("success rate", |s| format!("{:.3}", s.success_rate)),
        ("always connected rate", |s| {
            format!("{:.3}", s.always_connected_rate)
        }),
        ("violations (total)", |s| s.violations.to_string()),
        ("worst min UAV distance", |s| {
            opt(s.worst_min_uav_distance_m, 2, " m")
        }),
        ("worst min obstacle clearance", |s| {
            opt(s.worst_min_obstacle_clearance_m, 2, " m")
        }),
        ("mean connected fraction", |s| {
            opt(s.mean_connected_fraction, 4, "")
        }),
        ("worst connected fraction", |s| {
            opt(s.worst_connected_fraction, 4, "")
        }),
        ("longest disconnected", |s| {
            opt(s.worst_max_reconnect_s, 1, " s")
        }),
        ("identity alarms (total)", |s| s.identity_alarms.to_string()),
        ("safety-push holds (total)", |s| s.push_holds.to_string()),
        ("failed runs", |s| s.failed.len().to_string()),
        ("interferers located / passed", |s| {
            s.localisation.as_ref().map_or("-".into(), |l| {
                format!("{} / {}", l.located_by_all, l.passed)
            })
        }),
        ("position error (median, 95%)", |s| {
            s.localisation.as_ref().map_or("-".into(), |l| {
                format!("{:.1}, {:.1} m", l.position_error_m.0, l.position_error_m.1)
            })
        }),
        ("power error (median, 95%)", |s| {
            s.localisation.as_ref().map_or("-".into(), |l| {
                format!("{:.2}, {:.2} dB", l.power_error_db.0, l.power_error_db.1)
            })
        }),
    ];
    let w = rows.iter().map(|r| r.0.len()).max().unwrap_or(0);
    let cells: Vec<Vec<String>> = rows
        .iter()
        .map(|(_, f)| stats.iter().map(|s| f(s)).collect())
        .collect();
    let cw = cells
        .iter()
        .flatten()
        .map(String::len)
        .chain(names.iter().map(|n| n.len()))
        .max()
        .unwrap_or(0);
    let head: String = names.iter().map(|n| format!("  {n:>cw$}")).collect();
    println!("  {:<w$}{head}", "");
    for ((k, _), c) in rows.iter().zip(&cells) {
        let line: String = c.iter().map(|v| format!("  {v:>cw$}")).collect();
        println!("  {k:<w$}{line}");
    }
    for (n, s) in names.iter().zip(stats) {
        if s.failed.is_empty() {
            continue;
        }
        println!();
        println!("  {n}: failed seeds");
        for f in s.failed.iter().take(TABLE_FAILED_SEEDS) {
            println!("    seed {}: {}", f.seed, f.reason);
        }
        if s.failed.len() > TABLE_FAILED_SEEDS {
            println!(
                "    ... and {} more (sweep.json lists every one)",
                s.failed.len() - TABLE_FAILED_SEEDS
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn figs(reached: bool, viol: u64, cf: f64, gap: f64) -> RunFigures {
        RunFigures {
            reached_target: reached,
            violations: viol,
            min_uav_distance_m: 15.0,
            min_obstacle_clearance_m: Some(20.0 - viol as f64),
            connected_fraction: cf,
            max_reconnect_s: gap,
            alarms: (0, 0),
            localisation: Vec::new(),
        }
    }

    #[test]
    fn localisation_is_summarised_by_median_and_95th_percentile() {
        let mut a = figs(true, 0, 1.0, 0.0);
        a.localisation = vec![(true, Some(10.0), Some(-1.0)), (false, None, None)];
        let mut b = figs(true, 0, 1.0, 0.0);
        b.localisation = vec![(true, Some(30.0), Some(2.0))];
        let l = localisation_stats(&[&a, &b]).expect("stats");
        assert_eq!((l.passed, l.located_by_all), (3, 2));
        assert_eq!(l.position_error_m, (10.0, 30.0));
        assert_eq!(l.power_error_db, (1.0, 2.0));
        assert_eq!(localisation_stats(&[&figs(true, 0, 1.0, 0.0)]), None);
    }

    #[test]
    fn success_needs_the_target_no_violation_and_short_disconnections() {
        assert_eq!(figs(true, 0, 0.9, RECONNECT_BOUND_S).failure(), None);
        let f = figs(false, 3, 0.5, RECONNECT_BOUND_S + 1.0)
            .failure()
            .unwrap();
        assert!(f.contains("did not reach"), "{f}");
        assert!(f.contains("3 l_min violations"), "{f}");
        assert!(f.contains("disconnected for 21.0 s"), "{f}");
    }

    #[test]
    fn aggregate_sorts_by_seed_and_counts_layout_errors_as_failures() {
        let o = |seed, f: Option<RunFigures>| RunOutcome {
            seed,
            error: f.is_none().then(|| "no layout: x".to_string()),
            figures: f,
        };
        let s = aggregate(
            "t",
            5,
            &[
                o(7, Some(figs(true, 2, 0.5, 30.0))),
                o(5, Some(figs(true, 0, 1.0, 0.0))),
                o(8, None),
                o(6, Some(figs(true, 0, 0.9, 1.0))),
            ],
        );
        assert_eq!(s.runs, 4);
        assert_eq!(s.success_rate, 0.5);
        assert_eq!(s.always_connected_rate, 0.25);
        assert_eq!(s.violations, 2);
        assert_eq!(s.worst_min_obstacle_clearance_m, Some(18.0));
        assert_eq!(s.worst_connected_fraction, Some(0.5));
        assert!((s.mean_connected_fraction.unwrap() - 0.8).abs() < 1e-12);
        assert_eq!(s.worst_max_reconnect_s, Some(30.0));
        let seeds: Vec<u64> = s.failed.iter().map(|f| f.seed).collect();
        assert_eq!(seeds, [7, 8]);
        assert_eq!(s.failed[1].reason, "no layout: x");
    }

    #[test]
    fn a_run_line_carries_the_seed_and_its_figures_or_its_error() {
        let ok = RunOutcome {
            seed: 9,
            figures: Some(figs(true, 0, 0.97, 2.5)),
            error: None,
        };
        let v = ok.json_line(Controller::Cmufc);
        assert_eq!(v["seed"], 9);
        assert_eq!(v["controller"], "cmufc");
        assert_eq!(v["connected_fraction"], 0.97);
        assert!(v["failure"].is_null());
        let bad = RunOutcome {
            seed: 3,
            figures: None,
            error: Some("no layout: x".into()),
        };
        let v = bad.json_line(Controller::Apf);
        assert_eq!(v["failure"], "no layout: x");
        assert!(v.get("connected_fraction").is_none());
    }
}
