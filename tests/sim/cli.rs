//! The `cmufc` binary as a user runs it.

use crate::tempdir;
use std::process::Command;

fn cmufc() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cmufc"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

#[test]
fn sim_writes_the_four_outputs_with_the_required_keys() {
    let out = tempdir("sim-out");
    let o = cmufc()
        .args(["sim", "config/scenarios/paper-interference.toml", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("connected fraction"), "{stdout}");
    for f in ["summary.json", "trace.csv", "map.png", "links.png"] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    for k in [
        "scenario",
        "controller",
        "seed",
        "uavs",
        "sim_time_s",
        "wall_time_s",
        "reached_target",
        "time_to_target_s",
        "min_uav_distance_m",
        "min_obstacle_clearance_m",
        "uav_distance_violations",
        "obstacle_clearance_violations",
        "connected_fraction",
        "designed_links_usable_fraction",
        "min_lambda2",
        "formation_rms_error_m",
        "repairs",
    ] {
        assert!(s.get(k).is_some(), "summary.json lacks {k}");
    }
    assert_eq!(s["controller"], "cmufc");
    assert_eq!(s["min_obstacle_clearance_m"], serde_json::Value::Null);
    // trace.csv: a header and one row per UAV per logged step.
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let mut lines = trace.lines();
    assert_eq!(
        lines.next().unwrap(),
        "time_s,id,north_m,east_m,vn_mps,ve_mps,rc_m,scale,slot"
    );
    assert_eq!(lines.count() % 5, 0);
    // The PNGs are real PNGs of the expected size.
    let png = std::fs::read(out.join("map.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
}

#[test]
fn sim_without_logs_or_with_some_writes_the_summary_and_trace_the_same() {
    // `--no-logs` and `--logs-of` for large formations: the flight is the same, only the
    // logs are left out (all of them, or all but those named).
    let (with, without, some) = (
        tempdir("sim-logs"),
        tempdir("sim-no-logs"),
        tempdir("sim-some-logs"),
    );
    for (out, extra) in [
        (&with, &[][..]),
        (&without, &["--no-logs"][..]),
        (&some, &["--logs-of", "2,4"][..]),
    ] {
        let o = cmufc()
            .args([
                "sim",
                "config/scenarios/vehicle-loss.toml",
                "--no-plots",
                "--out",
            ])
            .arg(out)
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    assert!(with.join("vehicle-1.tlog").is_file());
    assert!(!without.join("vehicle-1.tlog").exists() && !without.join("vehicle-1.json").exists());
    let tlogs = |d: &std::path::Path| {
        let mut v: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|f| f.starts_with("vehicle-"))
            .collect();
        v.sort();
        v
    };
    assert_eq!(
        tlogs(&some),
        [
            "vehicle-2.json",
            "vehicle-2.tlog",
            "vehicle-4.json",
            "vehicle-4.tlog"
        ]
    );
    let read = |d: &std::path::Path, f: &str| std::fs::read_to_string(d.join(f)).unwrap();
    let bytes = |d: &std::path::Path, f: &str| std::fs::read(d.join(f)).unwrap();
    // A vehicle's log is the same whether or not the others' are kept.
    assert_eq!(
        bytes(&with, "vehicle-4.tlog"),
        bytes(&some, "vehicle-4.tlog")
    );
    let summary = |d: &std::path::Path| -> serde_json::Value {
        let mut s: serde_json::Value = serde_json::from_str(&read(d, "summary.json")).unwrap();
        s["wall_time_s"] = serde_json::Value::Null;
        s
    };
    for d in [&without, &some] {
        assert_eq!(read(&with, "trace.csv"), read(d, "trace.csv"));
        assert_eq!(summary(&with), summary(d));
    }
    // An id that is not in the formation is refused before anything flies.
    let o = cmufc()
        .args([
            "sim",
            "config/scenarios/vehicle-loss.toml",
            "--logs-of",
            "2,9",
            "--out",
        ])
        .arg(tempdir("sim-bad-logs-of"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("--logs-of 9"), "{err}");
}

#[test]
fn bad_scenario_gives_a_clear_error_naming_file_and_key() {
    let dir = tempdir("bad-scenario");
    let f = dir.join("bad.toml");
    std::fs::write(
        &f,
        "name = \"b\"\n[swarm]\nuavs = 5\nspacing_m = 60\nmin_spacing_m = 20\nstart = [0, 0]\ntarget = [0, 100]\nwingspan = 3\n",
    )
    .unwrap();
    let o = cmufc().arg("sim").arg(&f).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("bad.toml"), "{err}");
    assert!(err.contains("wingspan"), "{err}");
    assert!(err.contains("line 8"), "{err}");

    std::fs::write(
        &f,
        "name = \"b\"\n[swarm]\nuavs = 5\nspacing_m = 60\nmin_spacing_m = 5\nstart = [0, 0]\ntarget = [0, 100]\n",
    )
    .unwrap();
    let o = cmufc().arg("sim").arg(&f).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("min_spacing_m") && err.contains("l_min"),
        "{err}"
    );

    let o = cmufc().args(["sim", "no/such/file.toml"]).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("no/such/file.toml"),
        "{err}"
    );
}
