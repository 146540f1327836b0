//! Drift tests: `docs/config.md` lists every key these types accept, the example
//! configs under `config/` load, and errors name the file, the line and the key.

use super::*;
use std::collections::{BTreeMap, BTreeSet};

/// The reference page, checked against the types.
const DOC: &str = include_str!("../../docs/config.md");
/// A key no table has, to make serde list the keys a table accepts.
const PROBE: &str = "zz_not_a_key";

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The words between backticks in `s`, in order.
fn backticked(s: &str) -> Vec<String> {
    s.split('`')
        .skip(1)
        .step_by(2)
        .map(str::to_string)
        .collect()
}

/// A config with every part present, all defaults filled in: the example file, plus
/// one obstacle and one interferer if it has none (an empty array of tables would hide
/// their keys).
fn full_config() -> DaemonConfig {
    let mut c = DaemonConfig::load(&repo().join("config/vehicle.example.toml"))
        .unwrap_or_else(|e| panic!("{e}"));
    if c.mission.obstacles.is_empty() {
        c.mission.obstacles.push(ObstacleConfig {
            north_m: 300.0,
            east_m: 900.0,
            radius_m: 40.0,
        });
    }
    if c.mission.interferers.is_empty() {
        c.mission.interferers.push(InterfererConfig {
            north_m: 0.0,
            east_m: 500.0,
            power_dbm: 20.0,
        });
    }
    if c.mission.homes.is_empty() {
        c.mission.homes = (0..c.mission.vehicles.len())
            .map(|k| [20.0 * k as f64, -100.0])
            .collect();
    }
    // The radio adapter's port, so that it is written.
    c.peers.radio_report_bind = Some("127.0.0.1:14601".parse().unwrap());
    // Every [signing] key, so that each is written.
    c.signing = SigningSection {
        key_file: Some("/etc/cmufc/formation.key".into()),
        link_id: Some(1),
        timestamp_file: Some("/var/lib/cmufc/signing-timestamp".into()),
        fc: false,
        required: true,
    };
    // An explicit polygon and ceiling, so that every [fence] key is written.
    c.fence.polygon = vec![
        [-500.0, -500.0],
        [-500.0, 2300.0],
        [500.0, 2300.0],
        [500.0, -500.0],
    ];
    c.fence.ceiling_m = Some(150.0);
    c
}

/// The keys of one table: plain values, and sub-tables (tables and arrays of tables).
#[derive(Debug, Default)]
struct Keys {
    leaves: BTreeSet<String>,
    tables: BTreeSet<String>,
}

impl Keys {
    fn all(&self) -> BTreeSet<String> {
        self.leaves.union(&self.tables).cloned().collect()
    }
}

/// Walks a serialized config: every table by dotted path ("" is the top level, an
/// array of tables is its first element).
fn walk(path: &str, t: &toml::Table, out: &mut BTreeMap<String, Keys>) {
    out.entry(path.to_string()).or_default();
    for (k, v) in t {
        let sub = if path.is_empty() {
            k.clone()
        } else {
            format!("{path}.{k}")
        };
        if let toml::Value::Array(a) = v {
            assert!(!a.is_empty(), "{sub}: empty array hides its element's keys");
        }
        let table = match v {
            toml::Value::Table(t) => Some(t),
            toml::Value::Array(a) => a.first().and_then(toml::Value::as_table),
            _ => None,
        };
        match table {
            Some(t) => {
                out.get_mut(path).unwrap().tables.insert(k.clone());
                walk(&sub, t, out);
            }
            None => {
                out.get_mut(path).unwrap().leaves.insert(k.clone());
            }
        }
    }
}

/// Every table of `DaemonConfig` and its keys, derived from the types.
fn type_keys() -> (toml::Value, BTreeMap<String, Keys>) {
    let v = toml::Value::try_from(full_config()).unwrap();
    let mut out = BTreeMap::new();
    walk("", v.as_table().unwrap(), &mut out);
    (v, out)
}

/// The keys serde accepts in the table at `path`, read from the error an unknown key
/// gives ("unknown field `x`, expected one of `a`, `b`"). This also sees fields that
/// serialization leaves out (a `None`, a skipped field).
fn accepted(root: &toml::Value, path: &str) -> BTreeSet<String> {
    let mut v = root.clone();
    let mut t: &mut toml::Value = &mut v;
    for part in path.split('.').filter(|p| !p.is_empty()) {
        t = match t.get_mut(part).unwrap() {
            toml::Value::Array(a) => &mut a[0],
            other => other,
        };
    }
    t.as_table_mut()
        .unwrap()
        .insert(PROBE.into(), toml::Value::Integer(1));
    let text = toml::to_string(&v).unwrap();
    let err = DaemonConfig::parse(&text, Path::new("probe.toml"))
        .unwrap_err()
        .to_string();
    assert!(err.contains(PROBE), "{path}: {err}");
    let (_, expected) = err
        .split_once(", expected")
        .unwrap_or_else(|| panic!("{path}: {err}"));
    backticked(expected).into_iter().collect()
}

/// The table a heading documents: "Top level" is "", a heading whose first backticked
/// word is `[t]` or `[[t]]` is "t", any other heading none.
fn heading_table(line: &str) -> Option<String> {
    let text = line.trim_start_matches('#').trim();
    if text == "Top level" {
        return Some(String::new());
    }
    let tok = backticked(text).into_iter().next()?;
    let inner = tok
        .strip_prefix("[[")
        .and_then(|s| s.strip_suffix("]]"))
        .or_else(|| tok.strip_prefix('[').and_then(|s| s.strip_suffix(']')))?;
    Some(inner.to_string())
}

/// Keys documented as `` `key` `` in the first cell of a table row, by the table of the
/// heading the row is under. Fenced code blocks are skipped.
fn documented() -> BTreeMap<String, BTreeSet<String>> {
    let mut out: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut table: Option<String> = None;
    let mut fenced = false;
    for line in DOC.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if fenced {
            continue;
        }
        if line.starts_with('#') {
            table = heading_table(line);
            if let Some(t) = &table {
                assert!(
                    !out.contains_key(t),
                    "docs/config.md: two headings for [{t}]"
                );
                out.insert(t.clone(), BTreeSet::new());
            }
        } else if let (Some(t), Some(row)) = (&table, line.strip_prefix('|')) {
            let first = row.split('|').next().unwrap_or("");
            if let Some(k) = backticked(first).into_iter().next() {
                out.get_mut(t).unwrap().insert(k);
            }
        }
    }
    out
}

fn name(t: &str) -> String {
    if t.is_empty() {
        "top level".into()
    } else {
        format!("[{t}]")
    }
}

#[test]
fn config_doc_lists_every_key() {
    let (root, types) = type_keys();
    let doc = documented();
    let mut missing = Vec::new();
    for (t, keys) in &types {
        // The derived keys are all the keys serde accepts.
        assert_eq!(
            accepted(&root, t),
            keys.all(),
            "{}: keys serde accepts (left) vs keys serialized (right)",
            name(t)
        );
        let Some(rows) = doc.get(t) else {
            missing.push(format!("{}: no heading", name(t)));
            continue;
        };
        for k in &keys.leaves {
            if !rows.contains(k) {
                missing.push(format!("{}: `{k}`", name(t)));
            }
        }
    }
    assert!(
        missing.is_empty(),
        "docs/config.md lacks a table row (or a heading) for: {missing:?}"
    );
    // And the page documents no key that does not exist.
    for (t, rows) in &doc {
        let keys = types
            .get(t)
            .unwrap_or_else(|| panic!("docs/config.md documents {}, which is no table", name(t)));
        let all = keys.all();
        let stale: Vec<_> = rows.difference(&all).collect();
        assert!(
            stale.is_empty(),
            "docs/config.md, {}: no such key {stale:?}",
            name(t)
        );
    }
    // Sanity: the walk saw the nested tables.
    for t in [
        "",
        "fc",
        "mission.origin",
        "mission.obstacles",
        "mission.interferers",
        "law",
    ] {
        assert!(types.contains_key(t), "{}", name(t));
    }
}

/// Every `.toml` under `config/` except the scenario files.
fn example_configs() -> Vec<PathBuf> {
    fn visit(dir: &Path, out: &mut Vec<PathBuf>) {
        let mut entries: Vec<_> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        entries.sort();
        for p in entries {
            if p.is_dir() {
                if p.file_name().is_some_and(|n| n != "scenarios") {
                    visit(&p, out);
                }
            } else if p.extension().is_some_and(|e| e == "toml") {
                out.push(p);
            }
        }
    }
    let mut out = Vec::new();
    visit(&repo().join("config"), &mut out);
    out
}

#[test]
fn config_examples_load() {
    let files = example_configs();
    assert!(
        files.len() >= 6,
        "expected vehicle.example.toml and 5 SITL files: {files:?}"
    );
    for f in &files {
        if let Err(e) = DaemonConfig::load(f) {
            panic!("{e}");
        }
    }
}

#[test]
fn config_sitl_examples_are_what_launch_generates() {
    let sc_path = repo().join("config/scenarios/paper-interference.toml");
    let sc = cmufc_sitl::scenario::Scenario::load(&sc_path).unwrap();
    let cfgs = crate::launch::sitl_configs(
        &sc,
        &sc_path,
        sc.seed,
        crate::sitlcmd::AutopilotArg::Px4,
        0,
        std::path::Path::new("logs"),
    )
    .unwrap();
    assert_eq!(cfgs.len(), 5);
    let dir = repo().join("config/sitl/paper-interference");
    for c in &cfgs {
        let f = dir.join(format!("vehicle-{}.toml", c.sysid));
        let got = DaemonConfig::load(&f).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            &got,
            c,
            "{} differs from what launch generates",
            f.display()
        );
    }
    // The field example flies the same mission as SITL vehicle 1.
    let ex = DaemonConfig::load(&repo().join("config/vehicle.example.toml")).unwrap();
    let v1 = &cfgs[0];
    assert_eq!(ex.sysid, v1.sysid);
    assert_eq!(ex.mission, v1.mission);
    assert_eq!((&ex.law, &ex.channel), (&v1.law, &v1.channel));
    assert_eq!(ex.fc.connection, "serial:/dev/ttyAMA0:921600");
    assert!(ex.peers.broadcast);
}

/// The example file with `from` (a whole line) replaced by `to`, written to a temporary
/// file; returns the path and the 1-based line number changed.
fn broken_example(tag: &str, from: &str, to: &str) -> (PathBuf, usize) {
    let text = std::fs::read_to_string(repo().join("config/vehicle.example.toml")).unwrap();
    let mut line_no = 0;
    let out: Vec<String> = text
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if l.split('#').next().unwrap().trim() == from {
                assert_eq!(line_no, 0, "{from:?} occurs twice");
                line_no = i + 1;
                to.to_string()
            } else {
                l.to_string()
            }
        })
        .collect();
    assert_ne!(line_no, 0, "{from:?} not in the example");
    let path = std::env::temp_dir().join(format!(
        "cmufc-config-test-{}-{tag}.toml",
        std::process::id()
    ));
    std::fs::write(&path, out.join("\n")).unwrap();
    (path, line_no)
}

#[test]
fn config_mutations_load_or_are_refused_never_panic() {
    // A bounded, fixed-seed run of what the cargo-fuzz target `config` does without a
    // bound (docs/security.md): mutated copies of the shipped configs.
    use rand::{Rng as _, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x5eed_c0f1_9000_0001);
    let mut next = move || rng.next_u64();
    const TOKENS: [&str; 10] = [
        "0",
        "-1",
        "1e308",
        "nan",
        "inf",
        "[]",
        "\"\"",
        "256",
        "[signing]",
        "=",
    ];
    let files = example_configs();
    let mut loaded = 0;
    for i in 0..1000 {
        let mut b = std::fs::read(&files[i % files.len()]).unwrap();
        for _ in 0..1 + next() % 3 {
            let at = (next() as usize) % b.len();
            match next() % 3 {
                0 => b.truncate(at),
                1 => {
                    let t = TOKENS[(next() as usize) % TOKENS.len()];
                    b.splice(at..at, t.bytes());
                }
                _ => b[at] ^= 1 << (next() % 7),
            }
        }
        let text = String::from_utf8_lossy(&b);
        if let Ok(c) = DaemonConfig::parse(&text, Path::new("m.toml")) {
            loaded += 1;
            let _ = cmufc_core::law::LawContext::new(&c.mission());
        }
    }
    assert!(loaded > 20, "{loaded}");
}

#[test]
fn config_unknown_key_names_file_line_and_key() {
    let (path, line) = broken_example("unknown", "control_hz = 20.0", "control_hzz = 20.0");
    let e = DaemonConfig::load(&path).unwrap_err();
    let _ = std::fs::remove_file(&path);
    assert!(matches!(e, ConfigError::Parse(..)), "{e:?}");
    let msg = e.to_string();
    assert!(msg.starts_with(&format!("{}: ", path.display())), "{msg}");
    assert!(msg.contains(&format!("line {line},")), "{msg}");
    assert!(msg.contains("unknown field `control_hzz`"), "{msg}");
    // The accepted keys are listed.
    assert!(msg.contains("`control_hz`"), "{msg}");
}

#[test]
fn config_bad_value_names_key_and_range() {
    let (path, line) = broken_example("range", "control_hz = 20.0", "control_hz = 1000");
    let e = DaemonConfig::load(&path).unwrap_err();
    let _ = std::fs::remove_file(&path);
    assert!(matches!(e, ConfigError::Invalid(..)), "{e:?}");
    assert_eq!(
        e.to_string(),
        format!(
            "{}: line {line}: rates.control_hz: 1000 is outside the valid range [5, 100]",
            path.display()
        )
    );
    // A law value: the dotted key and the range, with its open end.
    let text = std::fs::read_to_string(repo().join("config/vehicle.example.toml")).unwrap();
    let text = text.replace("scale_margin = 0.8 ", "scale_margin = 1.5 ");
    let e = DaemonConfig::parse(&text, Path::new("v.toml")).unwrap_err();
    let line = text
        .lines()
        .position(|l| l.starts_with("scale_margin = 1.5"))
        .unwrap()
        + 1;
    assert_eq!(
        e.to_string(),
        format!("v.toml: line {line}: law.scale_margin: 1.5 is outside the valid range (0, 1]")
    );
}
