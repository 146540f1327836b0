//! `cmufc sweep`: the Monte Carlo sweep as a user runs it (small N).

use crate::{cmufc, tempdir};

fn sweep(extra: &[&str], tag: &str) -> (String, serde_json::Value, String) {
    let out = tempdir(tag);
    let mut args = vec!["sweep", "config/scenarios/paper-interference.toml"];
    args.extend_from_slice(extra);
    args.extend_from_slice(&["--out", out.to_str().unwrap()]);
    let o = cmufc(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(out.join("sweep.json")).unwrap();
    let v = serde_json::from_str(&text).unwrap();
    (text, v, String::from_utf8_lossy(&o.stdout).into_owned())
}

#[test]
fn sweep_json_has_both_controllers_with_every_key_and_does_not_depend_on_jobs() {
    let (one, v, stdout) = sweep(&["--runs", "3", "--seed", "4", "--jobs", "1"], "sweep-j1");
    let (two, _, _) = sweep(&["--runs", "3", "--seed", "4", "--jobs", "2"], "sweep-j2");
    assert_eq!(one, two, "sweep.json differs between --jobs 1 and --jobs 2");
    let obj = v.as_object().unwrap();
    assert_eq!(obj.keys().collect::<Vec<_>>(), ["apf", "cmufc"]);
    for c in ["cmufc", "apf"] {
        let s = &v[c];
        for k in [
            "runs",
            "success_rate",
            "always_connected_rate",
            "violations",
            "worst_min_uav_distance_m",
            "worst_min_obstacle_clearance_m",
            "mean_connected_fraction",
            "worst_connected_fraction",
            "failed",
        ] {
            assert!(s.get(k).is_some(), "{c} lacks {k}");
        }
        assert_eq!(s["runs"], 3);
        assert_eq!(s["first_seed"], 4);
        assert_eq!(s["reconnect_bound_s"], 20.0);
        // No obstacles in paper-interference.
        assert!(s["worst_min_obstacle_clearance_m"].is_null());
        for f in s["failed"].as_array().unwrap() {
            let seed = f["seed"].as_u64().unwrap();
            assert!((4..7).contains(&seed), "{f}");
            assert!(!f["reason"].as_str().unwrap().is_empty());
        }
    }
    // CMUFC stays connected past the 23/26 dBm sources on every layout (docs/algorithm.md).
    assert_eq!(v["cmufc"]["success_rate"], 1.0);
    assert_eq!(v["cmufc"]["always_connected_rate"], 1.0);
    assert_eq!(v["cmufc"]["violations"], 0);
    // The fixed formation does not: it stays disconnected past the 20 s reconnect bound
    // (about 40 s on every seed).
    assert!(v["apf"]["mean_connected_fraction"].as_f64().unwrap() < 1.0);
    assert_eq!(v["apf"]["success_rate"], 0.0);
    for f in v["apf"]["failed"].as_array().unwrap() {
        assert!(
            f["reason"].as_str().unwrap().contains("disconnected for"),
            "{f}"
        );
    }
    assert!(v["apf"]["worst_max_reconnect_s"].as_f64().unwrap() > 20.0);
    // The table shows the same figures.
    for row in [
        "success rate",
        "always connected rate",
        "violations (total)",
        "worst min UAV distance",
        "worst min obstacle clearance",
        "mean connected fraction",
        "worst connected fraction",
    ] {
        assert!(stdout.contains(row), "table lacks {row}:\n{stdout}");
    }
    assert!(
        stdout.contains("cmufc") && stdout.contains("apf"),
        "{stdout}"
    );
}

#[test]
fn one_controller_gives_one_object() {
    let (_, v, _) = sweep(&["--runs", "1", "--controller", "cmufc"], "sweep-one");
    let obj = v.as_object().unwrap();
    assert_eq!(obj.keys().collect::<Vec<_>>(), ["cmufc"]);
    // The default first seed is the scenario's (1).
    assert_eq!(v["cmufc"]["first_seed"], 1);
}

#[test]
fn help_has_examples_and_bad_arguments_are_refused() {
    let o = cmufc(&["sweep", "--help"]);
    assert!(o.status.success());
    let help = String::from_utf8_lossy(&o.stdout);
    assert!(
        help.contains("Examples:") && help.contains("--runs"),
        "{help}"
    );
    assert!(help.contains("[default: both]"), "{help}");
    let o = cmufc(&[
        "sweep",
        "config/scenarios/paper-interference.toml",
        "--runs",
        "0",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--runs"));
    let o = cmufc(&["sweep", "config/scenarios/nope.toml", "--runs", "1"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("nope.toml"));
}
