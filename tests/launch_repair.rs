//! The repair scenarios end to end over real sockets (issue: repair): `cmufc launch` runs
//! the SITL, which injects the scenario's `[[faults]]`, and one `cmufc run` per vehicle; the
//! daemons detect the fault from what their radios carry and repair the formation.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The reconnect bound of `sitl::sim::RECONNECT_BOUND_S` (docs/algorithm.md §3.19).
const RECONNECT_BOUND_S: f64 = 20.0;

fn launch(scenario: &str, autopilot: &str, port_offset: u16) -> (serde_json::Value, PathBuf) {
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("launch-{scenario}-{autopilot}"));
    let _ = std::fs::remove_dir_all(&out);
    let o = Command::new(env!("CARGO_BIN_EXE_cmufc"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .arg("launch")
        .arg(format!("config/scenarios/{scenario}.toml"))
        .args(["--autopilot", autopilot, "--speedup", "5"])
        .args(["--port-offset", &port_offset.to_string(), "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "launch failed\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let s = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    (serde_json::from_str(&s).unwrap(), out)
}

fn logs(out: &Path) -> Vec<String> {
    (1..=5)
        .map(|k| std::fs::read_to_string(out.join(format!("vehicle-{k}.log"))).unwrap_or_default())
        .collect()
}

fn assert_repaired(s: &serde_json::Value, out: &Path) {
    let all = logs(out).join("\n---\n");
    assert_eq!(s["reached_target"], true, "{s:#}\n{all}");
    assert_eq!(s["uav_distance_violations"], 0, "{s:#}");
    assert_eq!(s["obstacle_clearance_violations"], 0, "{s:#}");
    assert!(
        s["max_reconnect_s"].as_f64().unwrap() <= RECONNECT_BOUND_S,
        "{s:#}"
    );
}

/// The digest in each daemon's last "repair epoch" line.
fn last_digests(out: &Path) -> Vec<Option<String>> {
    logs(out)
        .iter()
        .map(|l| {
            l.lines()
                .rev()
                .find(|x| x.contains("repair epoch"))
                .and_then(|x| x.rsplit("digest ").next().map(str::to_string))
        })
        .collect()
}

#[test]
fn launch_vehicle_loss_the_four_agree_and_arrive() {
    let (s, out) = launch("vehicle-loss", "px4", 1500);
    assert_repaired(&s, &out);
    assert_eq!(s["lost_vehicles"], 1, "{s:#}");
    assert_eq!(s["connected_fraction"], 1.0, "{s:#}");
    // The four survivors announced the same assignment: 2 to the apex, 4 to the left arm.
    let d = last_digests(&out);
    let survivors: Vec<_> = d[1..].iter().collect();
    assert!(
        survivors.iter().all(|x| x.is_some() && *x == survivors[0]),
        "{d:?}"
    );
    let log2 = &logs(&out)[1];
    assert!(
        log2.contains("lost [1], 2 slot 1->0, 4 slot 3->1"),
        "{log2}"
    );
}

#[test]
fn launch_paper_repair_reconnects_and_returns_to_the_design() {
    let (s, out) = launch("paper-repair", "ardupilot", 1700);
    assert_repaired(&s, &out);
    assert!(
        s["max_reconnect_s"].as_f64().unwrap() > 0.0,
        "the push must break connectivity: {s:#}"
    );
    // Every daemon ends on the designed assignment (nobody lost), the same digest.
    let d = last_digests(&out);
    assert!(d.iter().all(|x| x.is_some() && *x == d[0]), "{d:?}");
    assert!(logs(&out)[0].contains("lost []"), "{}", logs(&out)[0]);
}
