//! `cmufc review --mcap` of the bundled vehicle-loss flight, read back with the `mcap`
//! package from PyPI (tests/interop/mcap_read.py; not the crate that wrote it): every
//! channel under its Foxglove schema, and each one's message count as the logs give it.
//! No sockets: virtual time only, but a core's worth of work (`crate::cpu`).

use crate::interop::{python_or_skip, script};
use cmufc_core::proto::{COMP_AUTOPILOT, MavMessage};
use cmufc_core::tlog::{self, Decision};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

/// Own-FC fixes (GLOBAL_POSITION_INT from component 1 with a position) and TICK decisions
/// in one vehicle's tlog, by our reader.
fn counted(log: &Path, own: u32) -> (u64, u64) {
    let bytes = std::fs::read(log).unwrap();
    let mut st = cmufc_core::proto::DecodeStats::default();
    let (mut fixes, mut ticks) = (0, 0);
    for r in tlog::read(&bytes, &mut st) {
        let h = &r.frame.header;
        match &r.frame.msg {
            MavMessage::GLOBAL_POSITION_INT(d)
                if h.system_id == own
                    && h.component_id == COMP_AUTOPILOT
                    && (d.lat != 0 || d.lon != 0) =>
            {
                fixes += 1
            }
            m if h.system_id == own && matches!(Decision::from_msg(m), Some(Decision::Tick(_))) => {
                ticks += 1
            }
            _ => {}
        }
    }
    (fixes, ticks)
}

#[test]
fn the_vehicle_loss_flight_reads_back_from_mcap_with_every_channel_and_count() {
    let Some(py) = python_or_skip("review --mcap") else {
        return;
    };
    let has_mcap = Command::new(&py)
        .args(["-c", "import mcap.reader"])
        .status()
        .is_ok_and(|s| s.success());
    if !has_mcap {
        assert!(
            std::env::var_os("CMUFC_PYTHON").is_none(),
            "CMUFC_PYTHON={} cannot import mcap (the Python package from PyPI)",
            py.display()
        );
        eprintln!("SKIPPED: the Python mcap package is not installed [review --mcap]");
        return;
    }
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("foxglove");
    let _ = std::fs::remove_dir_all(&dir);
    let run = dir.join("run");
    let bin = env!("CARGO_BIN_EXE_cmufc");
    // The simulation, the review and the reader: a core, beside the real-time flights.
    let _cpu = crate::cpu(3);
    let o = Command::new(bin)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "sim",
            "config/scenarios/vehicle-loss.toml",
            "--no-plots",
            "--out",
        ])
        .arg(&run)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let file = dir.join("flight.mcap");
    let o = Command::new(bin)
        .arg("review")
        .arg(&run)
        .arg("--out")
        .arg(dir.join("review"))
        .arg("--mcap")
        .arg(&file)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // What the review says it wrote, per topic ("    /topic: n").
    let said: BTreeMap<String, u64> = stdout
        .lines()
        .filter_map(|l| {
            let (t, n) = l.trim().split_once(": ")?;
            Some((t.strip_prefix('/').map(|_| t.to_string())?, n.parse().ok()?))
        })
        .collect();
    let o = Command::new(&py)
        .arg(script("mcap_read.py"))
        .arg(&file)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: Value = serde_json::from_slice(&o.stdout).unwrap();
    let ch = r["channels"].as_object().unwrap();
    // Every channel, under its schema, JSON throughout; what was read is what was said.
    let mut expected: BTreeMap<String, &str> = BTreeMap::from([
        ("/events".into(), "foxglove.Log"),
        ("/formation/scene".into(), "foxglove.SceneUpdate"),
        ("/formation/metrics".into(), "cmufc.FormationMetrics"),
    ]);
    for id in 1..=5 {
        expected.insert(format!("/vehicle_{id}/fix"), "foxglove.LocationFix");
        expected.insert(format!("/vehicle_{id}/tick"), "cmufc.Tick");
    }
    assert_eq!(
        ch.keys().collect::<Vec<_>>(),
        expected.keys().collect::<Vec<_>>()
    );
    for (topic, schema) in &expected {
        let c = &ch[topic];
        assert_eq!(c["schema"], *schema, "{topic}");
        assert_eq!(c["schema_title"], *schema, "{topic}");
        assert_eq!(c["schema_encoding"], "jsonschema", "{topic}");
        assert_eq!(c["message_encoding"], "json", "{topic}");
        assert_eq!(c["json"], true, "{topic}");
        assert_eq!(c["read"].as_u64(), said.get(topic).copied(), "{topic}");
    }
    // The counts the logs give: one LocationFix per own-FC fix, one Tick per TICK.
    for id in 1..=5u32 {
        let (fixes, ticks) = counted(&run.join(format!("vehicle-{id}.tlog")), id);
        assert!(fixes > 1000 && ticks > 500, "vehicle {id}: {fixes} {ticks}");
        assert_eq!(
            ch[&format!("/vehicle_{id}/fix")]["read"],
            fixes,
            "vehicle {id}"
        );
        assert_eq!(
            ch[&format!("/vehicle_{id}/tick")]["read"],
            ticks,
            "vehicle {id}"
        );
    }
    // Vehicle 1 is lost mid-flight: its log, and its topics, end early.
    assert!(ch["/vehicle_1/fix"]["read"].as_u64() < ch["/vehicle_2/fix"]["read"].as_u64());
    // The scene and metrics at 5 Hz over the review's 20 Hz grid, one of each per step.
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("review/summary.json")).unwrap())
            .unwrap();
    let scenes = ch["/formation/scene"]["read"].as_u64().unwrap();
    assert_eq!(ch["/formation/metrics"]["read"], scenes);
    let flight_s = summary["sim_time_s"].as_f64().unwrap();
    assert!(
        (scenes as f64 - flight_s * 5.0).abs() <= 6.0,
        "{scenes} scenes over {flight_s} s"
    );
    let scene = &r["scene"];
    assert_eq!(scene["ids"], serde_json::json!(["links", "rc", "vehicles"]));
    assert_eq!(scene["spheres"], 5);
    assert_eq!(scene["links"], 4, "the V's designed links");
    // At the end, past the loss: the four others, on the three links of the repaired V.
    let last = &r["last_scene"];
    assert_eq!(
        (&last["spheres"], &last["links"]),
        (&serde_json::json!(4), &serde_json::json!(3)),
        "{last}"
    );
    // Positions near the mission origin (47.397742, 8.545594).
    for id in 1..=5 {
        let f = &r["fix"][format!("/vehicle_{id}/fix")];
        let (lat, lon) = (f[0].as_f64().unwrap(), f[1].as_f64().unwrap());
        assert!(
            (lat - 47.3977).abs() < 0.05 && (lon - 8.5456).abs() < 0.05,
            "{f}"
        );
    }
    // The repair is among the events.
    let events: Vec<&str> = r["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    assert!(
        events.iter().any(|e| e.contains("repair epoch 1")),
        "{events:?}"
    );
}
