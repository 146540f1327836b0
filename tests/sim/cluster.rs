//! docs/cluster.md's recipes (Slurm array, Kubernetes Indexed Job, GNU parallel) run as
//! written, with 4 seeds: each gives the `sweep.json` and `runs.jsonl` of one unsharded
//! sweep. And `cmufc sweep merge` refuses what is not one whole sweep.

use crate::{cmufc, tempdir};
use std::path::{Path, PathBuf};
use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const SEEDS: &str = "4";

/// The fenced block after `<!-- cluster-test: NAME -->` in docs/cluster.md.
fn recipe(name: &str) -> String {
    let doc = std::fs::read_to_string(Path::new(ROOT).join("docs/cluster.md")).unwrap();
    let marker = format!("<!-- cluster-test: {name} -->");
    let at = doc.find(&marker).unwrap_or_else(|| panic!("no {marker}"));
    let rest = &doc[at + marker.len()..];
    let open = rest.find("```").unwrap();
    let body = &rest[open..];
    let body = &body[body.find('\n').unwrap() + 1..];
    body[..body.find("```").unwrap()].to_string()
}

/// A shell command in the repository with the test's `cmufc` first on the PATH.
fn shell(prog: &str, script: &str, env: &[(&str, String)]) -> std::process::Output {
    let bin = Path::new(env!("CARGO_BIN_EXE_cmufc")).parent().unwrap();
    let path = format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let mut c = Command::new(prog);
    c.current_dir(ROOT).arg("-c").arg(script).env("PATH", path);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().unwrap()
}

fn ok(o: &std::process::Output, what: &str) {
    assert!(
        o.status.success(),
        "{what}: {}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// `sweep.json` and `runs.jsonl` of the unsharded sweep the recipes run (4 seeds).
fn reference() -> (String, String) {
    let out = tempdir("cluster-ref");
    let o = cmufc(&[
        "sweep",
        "config/scenarios/paper-complex.toml",
        "--runs",
        SEEDS,
        "--seed",
        "1",
        "--controller",
        "cmufc",
        "--out",
        out.to_str().unwrap(),
    ]);
    ok(&o, "unsharded sweep");
    read_merged(&out)
}

fn read_merged(dir: &Path) -> (String, String) {
    let r = |f: &str| {
        std::fs::read_to_string(dir.join(f))
            .unwrap_or_else(|e| panic!("{f} in {}: {e}", dir.display()))
    };
    (r("sweep.json"), r("runs.jsonl"))
}

fn merge(dirs: &[PathBuf], out: &Path) -> std::process::Output {
    let mut args = vec!["sweep".to_string(), "merge".to_string()];
    args.extend(dirs.iter().map(|d| d.display().to_string()));
    args.extend(["--out".to_string(), out.display().to_string()]);
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    cmufc(&a)
}

#[test]
fn the_slurm_array_script_gives_the_unsharded_sweep() {
    let script = recipe("slurm");
    let array = script
        .lines()
        .find_map(|l| l.strip_prefix("#SBATCH --array="))
        .expect("an --array line");
    let (lo, hi) = array.split_once('-').unwrap();
    let (lo, hi): (u64, u64) = (lo.parse().unwrap(), hi.parse().unwrap());
    let out = tempdir("cluster-slurm");
    for id in lo..=hi {
        let env = [
            ("SLURM_ARRAY_TASK_ID", id.to_string()),
            ("SLURM_ARRAY_TASK_MIN", lo.to_string()),
            ("SLURM_ARRAY_TASK_COUNT", (hi - lo + 1).to_string()),
            ("RUNS", SEEDS.to_string()),
            ("OUT", out.display().to_string()),
        ];
        ok(&shell("bash", &script, &env), &format!("array task {id}"));
    }
    let shards: Vec<PathBuf> = (lo..=hi)
        .map(|id| out.join(format!("shard-{id}")))
        .collect();
    ok(&merge(&shards, &out), "merge");
    assert_eq!(read_merged(&out), reference());
}

#[test]
fn the_kubernetes_indexed_job_gives_the_unsharded_sweep() {
    let manifest = recipe("kubernetes");
    // The manifest as YAML, by PyYAML when the tests' Python has it.
    let python = std::env::var("CMUFC_PYTHON").unwrap_or_else(|_| "python3".into());
    let parsed = Command::new(&python)
        .args([
            "-c",
            "import json, sys, yaml; print(json.dumps(yaml.safe_load(sys.stdin)))",
        ])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .ok()
        .and_then(|mut c| {
            use std::io::Write;
            c.stdin.take()?.write_all(manifest.as_bytes()).ok()?;
            let o = c.wait_with_output().ok()?;
            o.status
                .success()
                .then(|| serde_json::from_slice::<serde_json::Value>(&o.stdout).ok())?
        });
    let Some(job) = parsed else {
        if std::env::var("CMUFC_REQUIRE_YAML").is_ok() {
            panic!("no Python with PyYAML at {python}, and CMUFC_REQUIRE_YAML is set");
        }
        println!("SKIPPED: no Python with PyYAML ({python}) to read the manifest");
        return;
    };
    assert_eq!(job["kind"], "Job");
    let spec = &job["spec"];
    assert_eq!(spec["completionMode"], "Indexed");
    let n = spec["completions"].as_u64().unwrap();
    assert!(spec["parallelism"].as_u64().unwrap() <= n);
    let pod = &spec["template"]["spec"];
    assert_eq!(pod["restartPolicy"], "Never");
    let c = &pod["containers"][0];
    assert_eq!(c["command"], serde_json::json!(["sh", "-c"]));
    let line = c["args"][0].as_str().unwrap();
    assert!(line.contains(&format!("--shard auto/{n}")), "{line}");
    let out = tempdir("cluster-k8s");
    for index in 0..n {
        let env = [
            ("JOB_COMPLETION_INDEX", index.to_string()),
            ("RUNS", SEEDS.to_string()),
            ("RESULTS", out.display().to_string()),
        ];
        ok(
            &shell("sh", line, &env),
            &format!("completion index {index}"),
        );
    }
    let shards: Vec<PathBuf> = (0..n).map(|i| out.join(format!("shard-{i}"))).collect();
    ok(&merge(&shards, &out), "merge");
    assert_eq!(read_merged(&out), reference());
}

#[test]
fn the_gnu_parallel_line_gives_the_unsharded_sweep() {
    let have = Command::new("parallel")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !have {
        if std::env::var("CMUFC_REQUIRE_PARALLEL").is_ok() {
            panic!("GNU parallel is not installed, and CMUFC_REQUIRE_PARALLEL is set");
        }
        println!("SKIPPED: GNU parallel is not installed");
        return;
    }
    let out = tempdir("cluster-parallel");
    let line = recipe("parallel")
        .trim()
        .replace("--runs 1000", &format!("--runs {SEEDS}"))
        .replace("runs/pc-parallel", &out.display().to_string());
    // `--will-cite`: the first run of GNU parallel asks for a citation notice otherwise.
    let line = line.replacen("parallel ", "parallel --will-cite ", 1);
    ok(&shell("bash", &line, &[]), "the parallel line");
    // The merge wrote into the folder that holds the shards.
    assert_eq!(read_merged(&out), reference());
}

#[test]
fn merge_refuses_missing_seeds_other_sweeps_and_bad_lines_and_says_what_to_run() {
    let out = tempdir("cluster-merge");
    let shard = |spec: &str, seed: &str, dir: &str| {
        let d = out.join(dir);
        let o = cmufc(&[
            "sweep",
            "config/scenarios/paper-complex.toml",
            "--runs",
            "3",
            "--seed",
            seed,
            "--controller",
            "cmufc",
            "--shard",
            spec,
            "--out",
            d.to_str().unwrap(),
        ]);
        ok(&o, spec);
        assert!(
            !d.join("sweep.json").exists(),
            "a shard writes no sweep.json"
        );
        d
    };
    let a = shard("0/2", "1", "a");
    let b = shard("1/2", "1", "b");
    let merged = out.join("merged");
    // Shard 0 alone: seed 2 is missing, and the merge says how to run it.
    let o = merge(std::slice::from_ref(&a), &merged);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("1 of 3 seeds are missing"), "{err}");
    assert!(
        err.contains("shard 1/2: 1 seeds missing (2)") && err.contains("--shard 1/2"),
        "{err}"
    );
    assert!(!merged.join("sweep.json").exists());
    // A shard of another seed range is another sweep.
    let other = shard("1/2", "7", "other");
    let o = merge(&[a.clone(), other], &merged);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("shards of different sweeps"));
    // A line that is not one of its shard's runs, named by file and line.
    let runs = std::fs::read_to_string(b.join("runs.jsonl")).unwrap();
    let bad = out.join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::copy(b.join("shard.json"), bad.join("shard.json")).unwrap();
    std::fs::write(
        bad.join("runs.jsonl"),
        runs.replace("\"seed\":2", "\"seed\":3"),
    )
    .unwrap();
    let o = merge(&[a.clone(), bad.clone()], &merged);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("runs.jsonl, line 1") && err.contains("seed 3"),
        "{err}"
    );
    std::fs::write(bad.join("runs.jsonl"), "{not json\n").unwrap();
    let o = merge(&[a.clone(), bad], &merged);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("line 1"), "{err}");
    // Both shards, one of them twice: the whole sweep.
    ok(&merge(&[a.clone(), b.clone(), b], &merged), "merge");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(merged.join("sweep.json")).unwrap()).unwrap();
    assert_eq!(v["cmufc"]["runs"], 3);
    assert_eq!(v["cmufc"]["first_seed"], 1);
}
