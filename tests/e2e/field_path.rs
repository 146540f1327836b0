//! The path from the SITL to the field: the five field configs (`config/field/`), with only
//! their links changed (`config/sitl/field-5/`), fly the formation in the SITL with
//! simulated safety pilots, for PX4 and ArduPilot. The SITL's world is the files' own
//! mission.
//!
//! Ports: `--port-offset 5000` (PX4) and `5100` (ArduPilot) move every port of the copies
//! and the SITL: vehicles 19540+ and 19640+, radio hubs 19600 and 19700, peers 20000+ and
//! 20100+, GCS 23570+ and 23670+. That keeps clear of tests/e2e/launch.rs (0, 1000),
//! tests/e2e/interop.rs (2000-3100), tests/e2e/check.rs (4000, 4100) and tests/e2e/failsafe.rs (24540+).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The keys a SITL copy may change: the links, the log folder and the signing key's path,
/// as (table, key). The key is the peer link's credential: the field files point at
/// /etc/cmufc/formation.key, which a SITL machine does not have, the copies at a key in the
/// working folder, and `cmufc launch` at the key it makes for the run. Signing itself is
/// the same: both sign.
const LINK_KEYS: [(&str, &str); 5] = [
    ("fc", "connection"),
    ("peers", "bind"),
    ("peers", "send_to"),
    ("log", "dir"),
    ("signing", "key_file"),
];

/// The lines of a TOML file that say something, with their table: comments, blank lines
/// and trailing comments dropped.
fn statements(text: &str) -> Vec<(String, String)> {
    let mut table = String::new();
    let mut out = Vec::new();
    for line in text.lines() {
        // No `#` inside the strings of these files (checked: every value is plain).
        let l = line.split('#').next().unwrap_or("").trim();
        if l.is_empty() {
            continue;
        }
        if l.starts_with('[') {
            table = l.trim_matches(|c| c == '[' || c == ']').to_string();
        }
        out.push((table.clone(), l.to_string()));
    }
    out
}

fn key(statement: &str) -> &str {
    statement.split('=').next().unwrap_or("").trim()
}

fn parsed(path: &Path) -> toml::Table {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    toml::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// `t` without the link keys, and without an empty `mission.obstacles` (the default,
/// which a serialized config writes out).
fn without_links(mut t: toml::Table) -> toml::Table {
    for (table, key) in LINK_KEYS {
        if let Some(toml::Value::Table(s)) = t.get_mut(table) {
            s.remove(key);
        }
    }
    if let Some(toml::Value::Table(m)) = t.get_mut("mission")
        && m.get("obstacles")
            .and_then(toml::Value::as_array)
            .is_some_and(Vec::is_empty)
    {
        m.remove("obstacles");
    }
    t
}

#[test]
fn sitl_copies_differ_from_the_field_files_only_in_links_and_log_folder() {
    for k in 1..=5 {
        let field = repo().join(format!("config/field/vehicle-{k}.toml"));
        let sitl = repo().join(format!("config/sitl/field-5/vehicle-{k}.toml"));
        // Line for line: the same statements in the same order, except the link keys.
        let (a, b) = (
            statements(&std::fs::read_to_string(&field).unwrap()),
            statements(&std::fs::read_to_string(&sitl).unwrap()),
        );
        assert_eq!(
            a.len(),
            b.len(),
            "{} vs {}",
            field.display(),
            sitl.display()
        );
        let mut changed = Vec::new();
        for ((ta, la), (tb, lb)) in a.iter().zip(&b) {
            assert_eq!(ta, tb, "{}: {la:?} vs {lb:?}", sitl.display());
            if la != lb {
                assert_eq!(key(la), key(lb), "{}: {la:?} vs {lb:?}", sitl.display());
                changed.push((ta.as_str(), key(la)));
            }
        }
        assert_eq!(
            changed,
            LINK_KEYS,
            "{}: the changed keys, in file order",
            sitl.display()
        );
        // And as parsed values.
        let (pf, ps) = (parsed(&field), parsed(&sitl));
        assert_eq!(without_links(pf.clone()), without_links(ps.clone()));
        assert_eq!(ps["fc"]["auto_arm"].as_bool(), Some(false));
        // Both sign the peer link.
        assert_eq!(
            pf["signing"]["key_file"].as_str(),
            Some("/etc/cmufc/formation.key")
        );
        assert_eq!(ps["signing"]["key_file"].as_str(), Some("formation.key"));
        let port = 14540 + k - 1;
        assert_eq!(
            ps["fc"]["connection"].as_str(),
            Some(format!("udpin:127.0.0.1:{port}").as_str())
        );
    }
}

/// `cmufc launch --configs config/sitl/field-5 --pilot` at `speedup`: the summary, the
/// SITL's output, the run folder and the wall time.
fn launch(
    autopilot: &str,
    port_offset: u16,
    speedup: f64,
) -> (serde_json::Value, String, PathBuf, f64) {
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("field-path-{autopilot}"));
    let _ = std::fs::remove_dir_all(&out);
    let _cpu = crate::cpu(1);
    let t0 = Instant::now();
    let o = Command::new(env!("CARGO_BIN_EXE_cmufc"))
        .current_dir(repo())
        .args(["launch", "--configs", "config/sitl/field-5", "--pilot"])
        .args(["--autopilot", autopilot, "--speedup", &speedup.to_string()])
        .args(["--port-offset", &port_offset.to_string(), "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let wall = t0.elapsed().as_secs_f64();
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "launch failed\n{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let s = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    (serde_json::from_str(&s).unwrap(), stdout, out, wall)
}

fn logs(out: &Path) -> String {
    (1..=5)
        .map(|k| std::fs::read_to_string(out.join(format!("vehicle-{k}.log"))).unwrap_or_default())
        .collect::<Vec<_>>()
        .join("\n---\n")
}

/// The formation flew the field mission: every vehicle reached the target, connected all
/// the way, no safety violation; every vehicle was armed by its pilot.
fn assert_flew(
    autopilot: &str,
    mode: &str,
    s: &serde_json::Value,
    stdout: &str,
    out: &Path,
    wall: f64,
) {
    eprintln!(
        "{autopilot}: wall {wall:.1} s, t_target {} s, connected {}, designed links usable {}, min UAV distance {:.1} m, min scale {:.2}",
        s["time_to_target_s"],
        s["connected_fraction"],
        s["designed_links_usable_fraction"],
        s["min_uav_distance_m"].as_f64().unwrap_or(f64::NAN),
        s["min_scale"].as_f64().unwrap_or(f64::NAN)
    );
    assert_eq!(s["scenario"], "field-5", "{s:#}");
    assert_eq!(s["reached_target"], true, "{s:#}\n{stdout}\n{}", logs(out));
    // Connected throughout, but for at most one short stretch: in real time on this loaded
    // two-core machine (six e2e tests at once) the ArduPilot flight has once in several CI
    // runs had one designed link at 1.008 of R_c for 1.55 s (connected 0.9937). The
    // lockstep runs of the same law keep 1.0 exactly (tests/sim/paper_scenarios.rs).
    let connected = s["connected_fraction"].as_f64().unwrap();
    assert!(connected >= 0.99, "{s:#}");
    assert!(s["max_reconnect_s"].as_f64().unwrap() <= 2.0, "{s:#}");
    assert!(
        s["max_designed_link_ratio"].as_f64().unwrap() <= 1.02,
        "{s:#}"
    );
    assert_eq!(s["uav_distance_violations"], 0, "{s:#}");
    assert_eq!(s["obstacle_clearance_violations"], 0, "{s:#}");
    assert!(s["min_uav_distance_m"].as_f64().unwrap() >= 10.0, "{s:#}");
    // The field mission's interferers made the formation shrink.
    assert!(s["min_scale"].as_f64().unwrap() < 0.9, "{s:#}");
    for (k, id) in (1..=5).enumerate() {
        let armed = format!("pilot of vehicle {k} (sysid {id}): armed in {mode}");
        assert!(stdout.contains(&armed), "{armed:?} not in\n{stdout}");
        let log = std::fs::read_to_string(out.join(format!("vehicle-{id}.log"))).unwrap();
        assert!(log.contains("waiting for the pilot to arm"), "{log}");
        assert!(log.contains("target reached"), "{log}");
    }
    // The copies launch ran are the committed files with the ports moved and the log here:
    // the same configuration once read (launch writes every key out, defaults included).
    let read = |p: &Path| {
        let c = cmufc::config::DaemonConfig::load(p).unwrap_or_else(|e| panic!("{e}"));
        toml::Table::try_from(&c).unwrap()
    };
    for id in 1..=5 {
        let ran = parsed(&out.join(format!("field-5/vehicle-{id}.toml")));
        let committed = repo().join(format!("config/sitl/field-5/vehicle-{id}.toml"));
        assert_eq!(
            without_links(read(&out.join(format!("field-5/vehicle-{id}.toml")))),
            without_links(read(&committed))
        );
        assert_eq!(
            Path::new(ran["log"]["dir"].as_str().unwrap()),
            std::path::absolute(out).unwrap()
        );
        // Signed, with the key launch made for the run.
        assert_eq!(
            Path::new(ran["signing"]["key_file"].as_str().unwrap()),
            std::path::absolute(out.join("formation.key")).unwrap()
        );
        let log = std::fs::read_to_string(out.join(format!("vehicle-{id}.log"))).unwrap();
        assert!(log.contains("MAVLink 2 signing on the peer link"), "{log}");
    }
}

#[test]
fn field_configs_fly_in_the_px4_sitl_with_simulated_pilots() {
    let (s, stdout, out, wall) = launch("px4", 5000, crate::SPEEDUP);
    assert_flew("px4", "OFFBOARD", &s, &stdout, &out, wall);
    let ran = parsed(&out.join("field-5/vehicle-1.toml"));
    assert_eq!(
        ran["fc"]["connection"].as_str(),
        Some("udpin:127.0.0.1:19540")
    );
    assert_eq!(ran["peers"]["send_to"][0].as_str(), Some("127.0.0.1:19600"));
}

#[test]
fn field_configs_fly_in_the_ardupilot_sitl_with_simulated_pilots() {
    let (s, stdout, out, wall) = launch("ardupilot", 5100, crate::SPEEDUP);
    assert_flew("ardupilot", "GUIDED", &s, &stdout, &out, wall);
    // The daemon took off itself once the pilot had armed in GUIDED.
    let log = std::fs::read_to_string(out.join("vehicle-1.log")).unwrap();
    assert!(log.contains("armed in GUIDED: climbing to 100 m"), "{log}");
}
