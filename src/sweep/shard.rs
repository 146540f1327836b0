//! A sweep split over a cluster: `cmufc sweep ... --shard I/N` runs the seeds S+k with
//! k mod N = I, and writes its runs (`runs.jsonl`) with a manifest (`shard.json`) that
//! says which sweep it is a part of; `cmufc sweep merge DIR...` checks that the folders are
//! shards of one sweep, says which seeds are missing, and rebuilds `sweep.json`, the runs
//! and the table. Each run depends on its seed alone, so the merged `sweep.json` is the
//! one an unsharded sweep writes, whatever N (docs/cluster.md).

use super::{
    Controller, ControllerStats, RUNS_FILE, RunFigures, RunOutcome, aggregate_all, print_table,
    write_runs, write_sweep_json,
};
use anyhow::{Context, bail, ensure};
use cmufc_sitl::scenario::Scenario;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// A shard's manifest, beside its `runs.jsonl`.
pub const MANIFEST: &str = "shard.json";

/// One shard: `index` of `count`, from 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: u64,
    pub count: u64,
}

impl Shard {
    /// The seeds of this shard in a sweep of `runs` seeds from `first`: first + k for
    /// k mod count = index, ascending.
    pub fn seeds(&self, first: u64, runs: u64) -> Vec<u64> {
        (self.index..runs)
            .step_by(self.count as usize)
            .map(|k| first + k)
            .collect()
    }

    /// The shard that runs seed `seed` of a sweep from `first`.
    fn of(seed: u64, first: u64, count: u64) -> u64 {
        (seed - first) % count
    }
}

/// `--shard`: `I/N`, or `auto` (Slurm), or `auto/N` (a Kubernetes Indexed Job, or Slurm).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShardArg {
    Given(Shard),
    /// From the environment, with the count if given.
    Auto(Option<u64>),
}

impl std::str::FromStr for ShardArg {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let count = |n: &str| match n.parse::<u64>() {
            Ok(n) if n >= 1 => Ok(n),
            _ => Err(format!(
                "the shard count {n:?} is not a whole number of at least 1"
            )),
        };
        match s.split_once('/') {
            None if s == "auto" => Ok(ShardArg::Auto(None)),
            Some(("auto", n)) => Ok(ShardArg::Auto(Some(count(n)?))),
            Some((i, n)) => {
                let count = count(n)?;
                let index = i
                    .parse::<u64>()
                    .map_err(|_| format!("the shard index {i:?} is not a whole number"))?;
                if index >= count {
                    return Err(format!(
                        "shard {index}/{count}: the index runs from 0 to {}",
                        count - 1
                    ));
                }
                Ok(ShardArg::Given(Shard { index, count }))
            }
            None => Err(format!("{s:?}: expected I/N (from 0/N), auto or auto/N")),
        }
    }
}

impl ShardArg {
    /// The shard, reading the scheduler's variables through `env` for `auto`:
    /// - Slurm job arrays: `SLURM_ARRAY_TASK_ID` less `SLURM_ARRAY_TASK_MIN` (0 if unset)
    ///   of `SLURM_ARRAY_TASK_COUNT` (or the N of `auto/N`); the array ids must be
    ///   contiguous (`--array=0-3`, not `0-6:2`).
    /// - Kubernetes Indexed Jobs: `JOB_COMPLETION_INDEX` of the N of `auto/N` (the Job's
    ///   `completions`).
    pub fn resolve(&self, env: impl Fn(&str) -> Option<String>) -> anyhow::Result<Shard> {
        let auto_count = match *self {
            ShardArg::Given(s) => return Ok(s),
            ShardArg::Auto(n) => n,
        };
        let num = |k: &str| -> anyhow::Result<Option<u64>> {
            env(k)
                .map(|v| {
                    v.trim()
                        .parse::<u64>()
                        .with_context(|| format!("{k}={v:?} is not a whole number"))
                })
                .transpose()
        };
        let (index, count) = if let Some(id) = num("SLURM_ARRAY_TASK_ID")? {
            let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let slurm = num("SLURM_ARRAY_TASK_COUNT")?;
            let count = match (auto_count, slurm) {
                (Some(n), Some(m)) if n != m => bail!(
                    "--shard auto/{n}, but SLURM_ARRAY_TASK_COUNT={m}: the job array and the shard count must agree"
                ),
                (Some(n), _) | (None, Some(n)) => n,
                (None, None) => bail!(
                    "SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is not: give --shard auto/N"
                ),
            };
            let index = id
                .checked_sub(min)
                .context("SLURM_ARRAY_TASK_ID is below SLURM_ARRAY_TASK_MIN")?;
            (index, count)
        } else if let Some(index) = num("JOB_COMPLETION_INDEX")? {
            let Some(count) = auto_count else {
                bail!(
                    "JOB_COMPLETION_INDEX={index} is set but not the count: give --shard auto/N, N the Job's completions"
                );
            };
            (index, count)
        } else {
            bail!(
                "--shard auto: neither SLURM_ARRAY_TASK_ID (a Slurm job array) nor JOB_COMPLETION_INDEX (a Kubernetes Indexed Job) is set; give --shard I/N"
            );
        };
        ensure!(count >= 1, "a shard count of 0");
        ensure!(
            index < count,
            "shard index {index} is not below the count {count}: the array's ids must run 0..N-1 (or from SLURM_ARRAY_TASK_MIN, contiguous)"
        );
        Ok(Shard { index, count })
    }
}

/// What a shard's folder is a part of: the sweep it belongs to and which shard it is. Two
/// shards merge only when everything but `shard` agrees.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// The scenario's name, and the SHA-256 of its file (hex): the same name with other
    /// contents is another sweep.
    pub scenario: String,
    pub scenario_sha256: String,
    /// The scenario file as given on the command line (for the command that runs a missing
    /// shard again).
    pub scenario_path: PathBuf,
    pub first_seed: u64,
    pub runs: u64,
    pub controllers: Vec<Controller>,
    /// What the daemons were told of the interferers (`--interference`).
    pub interference: String,
    pub shard: Shard,
    /// The cmufc that ran it: a merge of different versions is refused.
    pub cmufc_version: String,
}

impl Manifest {
    pub(super) fn new(
        sc: &Scenario,
        path: &Path,
        first_seed: u64,
        runs: u64,
        controllers: &[Controller],
        shard: Shard,
    ) -> anyhow::Result<Self> {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        Ok(Self {
            scenario: sc.name.clone(),
            scenario_sha256: hex(&Sha256::digest(&bytes)),
            scenario_path: path.to_path_buf(),
            first_seed,
            runs,
            controllers: controllers.to_vec(),
            interference: sc.sim.interference.name().to_string(),
            shard,
            cmufc_version: env!("CARGO_PKG_VERSION").to_string(),
        })
    }

    /// This manifest with another shard: what every shard of the sweep agrees on.
    fn sweep(&self) -> Self {
        Self {
            shard: Shard {
                index: 0,
                count: self.shard.count,
            },
            scenario_path: PathBuf::new(),
            ..self.clone()
        }
    }
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// Arguments of `cmufc sweep merge`.
#[derive(clap::Args, Debug)]
pub struct MergeArgs {
    /// The shards' folders (each with shard.json and runs.jsonl).
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Where sweep.json and runs.jsonl go (default: the folder that holds the shards,
    /// when they share one).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// A number field of a run line: JSON has no NaN or infinity, and serde_json writes them as
/// null, so null reads back as NaN.
fn num(v: &Value, k: &str) -> Result<f64, String> {
    match v.get(k) {
        Some(Value::Null) => Ok(f64::NAN),
        Some(x) => x.as_f64().ok_or_else(|| format!("{k} is not a number")),
        None => Err(format!("no {k}")),
    }
}

fn count(v: &Value, k: &str) -> Result<u64, String> {
    v.get(k)
        .and_then(Value::as_u64)
        .ok_or_else(|| format!("{k} is missing or not a count"))
}

/// One line of `runs.jsonl` back into its controller and outcome: the inverse of
/// [`RunOutcome::json_line`].
pub fn parse_line(v: &Value) -> Result<(Controller, RunOutcome), String> {
    let controller: Controller =
        serde_json::from_value(v.get("controller").cloned().unwrap_or_default())
            .map_err(|_| "no controller, or not cmufc or apf".to_string())?;
    let seed = count(v, "seed")?;
    if v.get("reached_target").is_none() {
        let error = v.get("failure").and_then(Value::as_str).map(str::to_string);
        return Ok((
            controller,
            RunOutcome {
                seed,
                figures: None,
                error: Some(error.unwrap_or_default()),
            },
        ));
    }
    let clearance = match v.get("min_obstacle_clearance_m") {
        None | Some(Value::Null) => None,
        Some(x) => Some(
            x.as_f64()
                .ok_or("min_obstacle_clearance_m is not a number")?,
        ),
    };
    let opt = |x: &Value, k: &str| match x.get(k) {
        None | Some(Value::Null) => Ok(None),
        Some(y) => y
            .as_f64()
            .map(Some)
            .ok_or_else(|| format!("{k} is not a number")),
    };
    let localisation = match v.get("localisation") {
        None => Vec::new(),
        Some(Value::Array(a)) => a
            .iter()
            .map(|l| {
                let all = l
                    .get("located_by_all")
                    .and_then(Value::as_bool)
                    .ok_or("no located_by_all")?;
                Ok((all, opt(l, "position_error_m")?, opt(l, "power_error_db")?))
            })
            .collect::<Result<_, String>>()?,
        Some(_) => return Err("localisation is not a list".into()),
    };
    let figures = RunFigures {
        reached_target: v
            .get("reached_target")
            .and_then(Value::as_bool)
            .ok_or("reached_target is not true or false")?,
        violations: count(v, "violations")?,
        min_uav_distance_m: num(v, "min_uav_distance_m")?,
        min_obstacle_clearance_m: clearance,
        connected_fraction: num(v, "connected_fraction")?,
        max_reconnect_s: num(v, "max_reconnect_s")?,
        alarms: (count(v, "identity_alarms")?, count(v, "push_holds")?),
        localisation,
    };
    Ok((
        controller,
        RunOutcome {
            seed,
            figures: Some(figures),
            error: None,
        },
    ))
}

/// A shard's folder, read.
struct ShardDir {
    dir: PathBuf,
    manifest: Manifest,
    runs: Vec<(Controller, RunOutcome)>,
}

fn read_shard(dir: &Path) -> anyhow::Result<ShardDir> {
    let mpath = dir.join(MANIFEST);
    let text = std::fs::read_to_string(&mpath).with_context(|| {
        format!(
            "{}: no {MANIFEST}; is it the folder of a `cmufc sweep --shard` run?",
            dir.display()
        )
    })?;
    let manifest: Manifest =
        serde_json::from_str(&text).with_context(|| format!("reading {}", mpath.display()))?;
    let rpath = dir.join(RUNS_FILE);
    let text =
        std::fs::read_to_string(&rpath).with_context(|| format!("reading {}", rpath.display()))?;
    let mut runs = Vec::new();
    for (k, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let at = || format!("{}, line {}", rpath.display(), k + 1);
        let v: Value = serde_json::from_str(line).with_context(at)?;
        let run = parse_line(&v)
            .map_err(anyhow::Error::msg)
            .with_context(at)?;
        let m = &manifest;
        ensure!(
            m.controllers.contains(&run.0)
                && run.1.seed >= m.first_seed
                && run.1.seed - m.first_seed < m.runs
                && Shard::of(run.1.seed, m.first_seed, m.shard.count) == m.shard.index,
            "{}: seed {} ({}) is not one of shard {}/{}'s",
            at(),
            run.1.seed,
            run.0.name(),
            m.shard.index,
            m.shard.count
        );
        runs.push(run);
    }
    Ok(ShardDir {
        dir: dir.to_path_buf(),
        manifest,
        runs,
    })
}

/// Runs `cmufc sweep merge`.
pub fn merge_cmd(a: MergeArgs) -> anyhow::Result<ExitCode> {
    let shards = a
        .dirs
        .iter()
        .map(|d| read_shard(d))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let first = &shards[0];
    let sweep = first.manifest.sweep();
    for s in &shards[1..] {
        ensure!(
            s.manifest.sweep() == sweep,
            "{} and {} are shards of different sweeps:\n  {:?}\n  {:?}",
            first.dir.display(),
            s.dir.display(),
            sweep,
            s.manifest.sweep()
        );
    }
    // Every (controller, seed) once; the same run twice (a shard run again) must agree.
    let mut got: BTreeMap<(usize, u64), (RunOutcome, &Path)> = BTreeMap::new();
    for s in &shards {
        for (c, o) in &s.runs {
            let ci = sweep.controllers.iter().position(|x| x == c).unwrap_or(0);
            if let Some((seen, dir)) = got.get(&(ci, o.seed)) {
                ensure!(
                    seen == o,
                    "seed {} ({}) differs between {} and {}",
                    o.seed,
                    c.name(),
                    dir.display(),
                    s.dir.display()
                );
            } else {
                got.insert((ci, o.seed), (o.clone(), &s.dir));
            }
        }
    }
    let (s0, n) = (sweep.first_seed, sweep.runs);
    let missing: Vec<u64> = (s0..s0 + n)
        .filter(|&seed| (0..sweep.controllers.len()).any(|c| !got.contains_key(&(c, seed))))
        .collect();
    if !missing.is_empty() {
        let count = sweep.shard.count;
        eprintln!(
            "{} of {n} seeds are missing; no sweep.json written. Run these shards again:",
            missing.len()
        );
        let mut by_shard: BTreeMap<u64, Vec<u64>> = BTreeMap::new();
        for &m in &missing {
            by_shard.entry(Shard::of(m, s0, count)).or_default().push(m);
        }
        for (i, seeds) in &by_shard {
            let list: Vec<String> = seeds.iter().take(12).map(u64::to_string).collect();
            let more = if seeds.len() > 12 { ", ..." } else { "" };
            eprintln!(
                "  shard {i}/{count}: {} seeds missing ({}{more}): cmufc sweep {} --runs {n} --seed {s0} --controller {} --interference {} --shard {i}/{count}",
                seeds.len(),
                list.join(", "),
                first.manifest.scenario_path.display(),
                controller_arg(&sweep.controllers),
                sweep.interference,
            );
        }
        return Ok(ExitCode::from(1));
    }
    let per: Vec<(Controller, Vec<RunOutcome>)> = sweep
        .controllers
        .iter()
        .enumerate()
        .map(|(ci, &c)| {
            let runs = got
                .range((ci, s0)..(ci, s0 + n))
                .map(|(_, (o, _))| o.clone())
                .collect();
            (c, runs)
        })
        .collect();
    let out = match a.out {
        Some(o) => o,
        None => common_parent(&a.dirs)
            .context("the shards are not in one folder: say where sweep.json goes with --out")?,
    };
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let stats = aggregate_all(&sweep.scenario, s0, &per);
    let path = write_sweep_json(&out, &stats)?;
    let runs_path = write_runs(&out, &per)?;
    println!(
        "{}: seeds {s0}..{} merged from {} shard folder(s) of {}, interference {}",
        sweep.scenario,
        s0 + n,
        shards.len(),
        sweep.shard.count,
        sweep.interference
    );
    let order: Vec<&ControllerStats> = per
        .iter()
        .filter_map(|(c, _)| stats.get(c.name()))
        .collect();
    let names: Vec<&str> = sweep.controllers.iter().map(|c| c.name()).collect();
    print_table(&names, &order);
    println!();
    println!(
        "sweep.json in {}, one line per run in {}",
        path.display(),
        runs_path.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// `--controller`'s value for these controllers.
fn controller_arg(c: &[Controller]) -> &'static str {
    match c {
        [one] => one.name(),
        _ => "both",
    }
}

/// The folder that holds every one of `dirs`, if they share one.
fn common_parent(dirs: &[PathBuf]) -> Option<PathBuf> {
    let parents: Vec<PathBuf> = dirs
        .iter()
        .map(|d| std::path::absolute(d).ok()?.parent().map(Path::to_path_buf))
        .collect::<Option<_>>()?;
    parents
        .iter()
        .all(|p| *p == parents[0])
        .then(|| parents[0].clone())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(vars: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |k| vars.iter().find(|v| v.0 == k).map(|v| v.1.to_string())
    }

    #[test]
    fn a_shard_is_given_or_taken_from_slurm_or_kubernetes() {
        let s = |i, n| Shard { index: i, count: n };
        assert_eq!("2/4".parse(), Ok(ShardArg::Given(s(2, 4))));
        assert_eq!("auto".parse(), Ok(ShardArg::Auto(None)));
        assert_eq!("auto/8".parse(), Ok(ShardArg::Auto(Some(8))));
        for bad in ["4/4", "1/0", "x/2", "2", "auto/0", "-1/3", ""] {
            assert!(bad.parse::<ShardArg>().is_err(), "{bad}");
        }
        let auto = ShardArg::Auto(None);
        // Slurm, `--array=1-4`: ids from SLURM_ARRAY_TASK_MIN.
        let slurm = [
            ("SLURM_ARRAY_TASK_ID", "3"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ];
        assert_eq!(auto.resolve(env(&slurm)).unwrap(), s(2, 4));
        assert!(ShardArg::Auto(Some(5)).resolve(env(&slurm)).is_err());
        // A stepped array (`--array=0-6:2`): id 6 of 4 tasks is refused.
        let stepped = [
            ("SLURM_ARRAY_TASK_ID", "6"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ];
        let e = auto.resolve(env(&stepped)).unwrap_err().to_string();
        assert!(e.contains("not below the count 4"), "{e}");
        // Kubernetes: the index, and the count from auto/N only.
        let k8s = [("JOB_COMPLETION_INDEX", "0")];
        assert_eq!(ShardArg::Auto(Some(4)).resolve(env(&k8s)).unwrap(), s(0, 4));
        let e = auto.resolve(env(&k8s)).unwrap_err().to_string();
        assert!(e.contains("auto/N"), "{e}");
        assert!(auto.resolve(env(&[])).is_err());
        assert!(
            auto.resolve(env(&[("JOB_COMPLETION_INDEX", "one")]))
                .is_err()
        );
        // The seeds, round robin.
        assert_eq!(s(1, 3).seeds(10, 8), [11, 14, 17]);
        assert_eq!(s(0, 1).seeds(1, 3), [1, 2, 3]);
        assert!(s(3, 4).seeds(1, 3).is_empty());
    }

    #[test]
    fn a_run_line_reads_back_as_the_outcome_it_was_written_from() {
        let figures = RunFigures {
            reached_target: false,
            violations: 3,
            min_uav_distance_m: 0.1 + 0.2,
            min_obstacle_clearance_m: None,
            connected_fraction: 1.0 / 3.0,
            max_reconnect_s: 21.05,
            alarms: (1, 2),
            localisation: vec![(true, Some(3.25), None), (false, None, Some(-0.7))],
        };
        for o in [
            RunOutcome {
                seed: 7,
                figures: Some(figures.clone()),
                error: None,
            },
            RunOutcome {
                seed: 8,
                figures: Some(RunFigures {
                    min_obstacle_clearance_m: Some(29.2),
                    localisation: Vec::new(),
                    ..figures
                }),
                error: None,
            },
            RunOutcome {
                seed: 9,
                figures: None,
                error: Some("no layout: the obstacles leave no corridor".into()),
            },
        ] {
            for c in [Controller::Cmufc, Controller::Apf] {
                let line = serde_json::to_string(&o.json_line(c)).unwrap();
                let v: Value = serde_json::from_str(&line).unwrap();
                assert_eq!(parse_line(&v), Ok((c, o.clone())), "{line}");
            }
        }
        let v: Value = serde_json::from_str(r#"{"controller":"pid","seed":1}"#).unwrap();
        assert!(parse_line(&v).is_err());
    }
}
