//! End to end over real sockets on loopback: `cmufc launch` starts the SITL (one MAVLink
//! endpoint per vehicle, with a PX4-like or ArduPilot-like personality) and one `cmufc run`
//! process per vehicle; the daemons arm, take off and fly paper-interference-unknown at 10x
//! on the ArduPilot personality, every peer link signed (`launch --sign`), while the
//! issue's spoofer (tests/e2e/spoof.rs) sends vehicle 1's daemon unsigned forgeries of
//! vehicle 3. Nobody tells the daemons of the three interferers (`--interference sensed`):
//! they locate them from the link reports the SITL's radio sends each of them.
//! (PX4 flies end to end in launch_repair.rs, field_path.rs and netns.rs; every daemon log
//! of both replays exactly through the companion.)

use std::path::{Path, PathBuf};
use std::process::Command;

/// The launch's summary, its folder, and the frames the spoofer sent.
fn launch(autopilot: &str, port_offset: u16) -> (serde_json::Value, PathBuf, u64) {
    let _cpu = crate::cpu(1);
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("launch-{autopilot}"));
    let _ = std::fs::remove_dir_all(&out);
    let gcs = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let gcs_addr = gcs.local_addr().unwrap();
    let daemon1 = std::net::SocketAddr::from(([127, 0, 0, 1], 15000 + port_offset));
    let spoofer = crate::spoof::Spoofer::start(gcs, daemon1, 1, 3);
    let o = Command::new(env!("CARGO_BIN_EXE_cmufc"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "launch",
            "config/scenarios/paper-interference-unknown.toml",
            "--interference",
            "sensed",
            "--autopilot",
            autopilot,
        ])
        .args([
            "--speedup",
            &crate::SPEEDUP.to_string(),
            "--port-offset",
            &port_offset.to_string(),
            // Long enough that a daemon started at 10x still meets ArduPilot's EKF refusal.
            "--ekf-delay-s",
            "20",
            // Every peer link signed with a formation key launch makes (the field's way).
            "--sign",
            "--gcs",
            &gcs_addr.to_string(),
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    let (sent, _) = spoofer.stop();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "launch failed\n{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let s = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    (serde_json::from_str(&s).unwrap(), out, sent)
}

fn assert_flew(s: &serde_json::Value, out: &Path) {
    let logs = || {
        (1..=5)
            .map(|k| {
                std::fs::read_to_string(out.join(format!("vehicle-{k}.log"))).unwrap_or_default()
            })
            .collect::<Vec<_>>()
            .join("\n---\n")
    };
    assert_eq!(s["reached_target"], true, "{s:#}\n{}", logs());
    assert_eq!(s["connected_fraction"], 1.0, "{s:#}");
    assert_eq!(s["uav_distance_violations"], 0, "{s:#}");
    assert_eq!(s["obstacle_clearance_violations"], 0, "{s:#}");
    assert!(s["min_uav_distance_m"].as_f64().unwrap() >= 10.0);
    // The formation really adapted: it shrank past the interferers.
    assert!(s["min_scale"].as_f64().unwrap() < 0.9, "{s:#}");
    // The daemons' logs show the autopilot-specific start-up.
    let log1 = std::fs::read_to_string(out.join("vehicle-1.log")).unwrap();
    assert!(log1.contains("target reached"), "{log1}");
}

/// Every daemon located the two strong interferers of the world (`world.json`) within
/// 30 m, by its last console line of the interference map.
fn assert_located(out: &Path) {
    let w: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("world.json")).unwrap()).unwrap();
    let truth: Vec<(f64, f64, f64)> = w["interferers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| {
            let p = &i["truth"]["pos"];
            let (n, e) = (p[0].as_f64().unwrap(), p[1].as_f64().unwrap());
            (n, e, i["truth"]["power_dbm"].as_f64().unwrap())
        })
        .collect();
    for id in 1..=5 {
        let log = std::fs::read_to_string(out.join(format!("vehicle-{id}.log"))).unwrap();
        let line = log
            .lines()
            .rev()
            .find_map(|l| l.split("interference map: ").nth(1))
            .unwrap_or_else(|| panic!("vehicle {id} located nothing: {log}"));
        let list = line.split('[').nth(1).and_then(|l| l.split(']').next());
        let located: Vec<(f64, f64)> = list
            .unwrap_or("")
            .split("; ")
            .filter_map(|s| {
                let w: Vec<&str> = s.split_whitespace().collect();
                Some((w.get(1)?.parse().ok()?, w.get(3)?.parse().ok()?))
            })
            .collect();
        for &(n, e, p) in truth.iter().filter(|t| t.2 > 20.0) {
            let err = located
                .iter()
                .map(|&(ln, le)| (ln - n).hypot(le - e))
                .fold(f64::INFINITY, f64::min);
            assert!(
                err < 30.0,
                "vehicle {id}: the {p} dBm source at N {n:.0} E {e:.0} off by {err:.1} m: {line}"
            );
        }
    }
}

#[test]
fn launch_ardupilot_senses_the_unknown_interferers_signed_and_spoofed() {
    let (s, out, forged) = launch("ardupilot", 1000);
    assert_flew(&s, &out);
    assert_located(&out);
    // Signed: the spoofer's frames were all refused as unsigned before the agent saw them
    // (no identity alarm, nothing implausible), and the formation flew (above).
    let log1 = std::fs::read_to_string(out.join("vehicle-1.log")).unwrap();
    let unsigned = log1
        .lines()
        .filter_map(|l| l.split("unsigned ").nth(1))
        .filter_map(|t| {
            t.split(|c: char| !c.is_ascii_digit())
                .next()?
                .parse::<u64>()
                .ok()
        })
        .max()
        .unwrap_or(0);
    eprintln!("forged {forged}, refused unsigned {unsigned}; {s:#}");
    assert!(forged > 200, "the spoofer sent {forged} frames");
    assert!(
        unsigned + 50 >= forged,
        "{forged} forged, {unsigned} refused\n{log1}"
    );
    assert!(!log1.contains("ALARM:"), "{log1}");
    assert!(log1.contains("implausible: 0 }"), "{log1}");
    let log = std::fs::read_to_string(out.join("vehicle-1.log")).unwrap();
    // ArduPilot refuses to arm until its EKF has a position; the daemon retried.
    assert!(log.contains("Need Position Estimate"), "{log}");
    assert!(log.contains("GUIDED"), "{log}");
    // Signed: every daemon signed its peer link with the run's key, none warned of an
    // unsigned one, and the formation flew as it does unsigned (the asserts above).
    assert!(out.join("formation.key").exists());
    for id in 1..=5 {
        let log = std::fs::read_to_string(out.join(format!("vehicle-{id}.log"))).unwrap();
        assert!(log.contains("signing: true"), "vehicle {id}: {log}");
        assert!(!log.contains("peer link UNSIGNED"), "vehicle {id}: {log}");
    }
    // The mission ended hovering at H in GUIDED, with nobody on the sticks (the SITL's
    // LOITER would have sunk without RC), watched for 15 s after the last arrival.
    let finals: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("final.json")).unwrap()).unwrap();
    for f in finals.as_array().unwrap() {
        assert_eq!(f["mode"], "GUIDED", "{finals:#}");
        assert_eq!(f["armed"], true, "{finals:#}");
        assert!(
            (f["alt_m"].as_f64().unwrap() - 100.0).abs() < 2.0,
            "{finals:#}"
        );
    }
    for id in 1..=5 {
        let log = std::fs::read_to_string(out.join(format!("vehicle-{id}.log"))).unwrap();
        assert!(log.contains("holding in GUIDED"), "vehicle {id}: {log}");
    }
    replays_exactly(&out);
}

/// Every daemon's field log replays through the whole companion (session, agent and
/// supervisor) to the same frames, pass by pass: every setpoint bit for bit, every command,
/// broadcast and decision.
pub(crate) fn replays_exactly(out: &Path) {
    let tlogs: Vec<_> = std::fs::read_dir(out)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "tlog"))
        .collect();
    assert_eq!(tlogs.len(), 5, "{tlogs:?}");
    for t in tlogs {
        let o = Command::new(env!("CARGO_BIN_EXE_cmufc"))
            .arg("replay")
            .arg(&t)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&o.stdout);
        let field = |name: &str| -> u64 {
            text.lines()
                .find(|l| l.trim_start().starts_with(name))
                .and_then(|l| l.split_whitespace().last())
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("no {name} in {text}"))
        };
        assert!(o.status.success(), "{}: {text}", t.display());
        assert!(text.contains("max |setpoint diff|    0e0 m/s"), "{text}");
        assert_eq!(field("mismatched setpoints"), 0, "{text}");
        assert_eq!(field("mismatched frames"), 0, "{text}");
        // The whole flight: take-off and formation at 20 Hz (a vehicle lost at 60 s still
        // has about 2000).
        assert!(field("setpoints compared") > 1500, "{text}");
    }
}
