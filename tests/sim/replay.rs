//! Field logs of the simulator: every vehicle's `.tlog` replays through the law to the
//! same setpoints, bit for bit; a damaged log does not.

use crate::cmufc;
use std::path::Path;

#[test]
fn sim_logs_replay_to_zero_difference_and_a_damaged_log_does_not() {
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("replay-sim");
    let _ = std::fs::remove_dir_all(&out);
    let o = cmufc(&[
        "sim",
        "config/scenarios/paper-complex.toml",
        "--no-plots",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for id in 1..=5 {
        let log = out.join(format!("vehicle-{id}.tlog"));
        let o = cmufc(&["replay", log.to_str().unwrap()]);
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success(),
            "vehicle {id}: {text}{}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(text.contains("max |setpoint diff|    0e0 m/s"), "{text}");
        assert!(text.contains("mismatched frames      0"), "{text}");
        let ticks: u64 = text
            .lines()
            .find(|l| l.contains("setpoints compared"))
            .and_then(|l| l.split_whitespace().last())
            .and_then(|v| v.parse().ok())
            .unwrap();
        assert!(ticks > 3000, "{text}");
    }
    // Damage: drop every frame from peer 2 in vehicle 1's log (flip their CRC bytes).
    let log = out.join("vehicle-1.tlog");
    let mut b = std::fs::read(&log).unwrap();
    let mut i = 0;
    let mut flipped = 0;
    while i + 8 + 12 < b.len() {
        if b[i + 8] == 0xFD {
            let len = b[i + 9] as usize;
            let total = 12 + len;
            if b[i + 8 + 5] == 2 && i + 8 + total <= b.len() {
                b[i + 8 + total - 1] ^= 0xFF;
                flipped += 1;
            }
            i += 8 + total;
        } else {
            i += 1;
        }
    }
    assert!(flipped > 100);
    let bad = out.join("damaged.tlog");
    std::fs::write(&bad, &b).unwrap();
    std::fs::copy(out.join("vehicle-1.json"), out.join("damaged.json")).unwrap();
    // A log of the old format (the agent's two timeouts, no pass markers) is refused with
    // the reason, and so is a configuration this code cannot rebuild.
    let old = out.join("old.tlog");
    std::fs::copy(out.join("vehicle-1.tlog"), &old).unwrap();
    let mut side: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("vehicle-1.json")).unwrap())
            .unwrap();
    let fields = side.as_object_mut().unwrap();
    fields.remove("format");
    fields.remove("companion");
    fields.insert("own_timeout_s".into(), 0.3.into());
    std::fs::write(out.join("old.json"), side.to_string()).unwrap();
    let o = cmufc(&["replay", old.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("log format 1") && err.contains("cannot be reproduced"),
        "{err}"
    );
    let mut side: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("vehicle-1.json")).unwrap())
            .unwrap();
    side["companion"]["control_hz"] = "fast".into();
    std::fs::write(out.join("old.json"), side.to_string()).unwrap();
    let o = cmufc(&["replay", old.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("not one this cmufc can rebuild"), "{err}");
    let o = cmufc(&["replay", bad.to_str().unwrap()]);
    assert!(
        !o.status.success(),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
}

/// A signed flight with a forger replaying captured frames: the peer link's counters are
/// logged where the companions got them (`LK_*`), so the refusal records and texts built
/// from them replay exactly too.
#[test]
fn a_signed_flight_under_a_replay_attack_replays_exactly_counters_included() {
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("replay-signed");
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out).unwrap();
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenarios/paper-complex.toml");
    let mut sc = std::fs::read_to_string(&base).unwrap();
    sc = if sc.contains("\n[sim]\n") {
        sc.replacen("\n[sim]\n", "\n[sim]\nsigning = true\n", 1)
    } else {
        sc + "\n[sim]\nsigning = true\n"
    };
    sc += "\n[[faults]]\nkind = \"spoof\"\ntarget = 3\nclaim = 5\nmode = \"replay\"\nat_s = 10.0\n";
    let file = out.join("signed-replayed.toml");
    std::fs::write(&file, sc).unwrap();
    let run = out.join("run");
    let o = cmufc(&[
        "sim",
        file.to_str().unwrap(),
        "--no-plots",
        "--out",
        run.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let log = run.join("vehicle-3.tlog");
    let bytes = std::fs::read(&log).unwrap();
    let has = |s: &str| bytes.windows(s.len()).any(|w| w == s.as_bytes());
    assert!(has("LK_REPLAY") && has("inputs refused so far: replay"));
    let o = cmufc(&["replay", log.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{text}");
    assert!(text.contains("mismatched frames      0"), "{text}");
}
