//! The repair scenarios end to end over real sockets (issue: repair): `cmufc launch` runs
//! the SITL, which injects the scenario's `[[faults]]`, and one `cmufc run` per vehicle; the
//! daemons detect the fault from what their radios carry and repair the formation.
//!
//! (paper-repair flies in the lockstep simulator on both personalities: tests/sim/repair.rs.)
//!
//! Port offsets 1500, 1550 and 1700: every port family (FC 14540+, SITL 14580+, radio
//! 14600, peers 15000+, link reports 16800+, GCS 18570+) stays clear of the other tests' offsets; two offsets
//! 400, 420 or 460 apart would put one run's radio or FC ports on another's peer ports.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The reconnect bound of `sitl::sim::RECONNECT_BOUND_S` (docs/algorithm.md §3.19).
const RECONNECT_BOUND_S: f64 = 20.0;

fn launch(scenario: &str, autopilot: &str, port_offset: u16) -> (serde_json::Value, PathBuf) {
    let _cpu = crate::cpu(1);
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("launch-{scenario}-{autopilot}"));
    let _ = std::fs::remove_dir_all(&out);
    let o = Command::new(env!("CARGO_BIN_EXE_cmufc"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .arg("launch")
        .arg(format!("config/scenarios/{scenario}.toml"))
        .args([
            "--autopilot",
            autopilot,
            "--speedup",
            &crate::SPEEDUP.to_string(),
        ])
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
    // PX4's start-up, the formation shrinking through the obstacles, the arrival, and
    // every daemon's field log replaying exactly through the companion.
    assert!(
        log2.contains("OFFBOARD") && log2.contains("target reached"),
        "{log2}"
    );
    assert!(s["min_scale"].as_f64().unwrap() < 0.9, "{s:#}");
    crate::launch::replays_exactly(&out);
    // The lockstep simulator runs the same companions on the same PX4 personality: its
    // summary.json agrees with the UDP SITL's on the repair.
    let sim_out = out.join("sim");
    let _cpu = crate::cpu(1);
    let o = Command::new(env!("CARGO_BIN_EXE_cmufc"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "sim",
            "config/scenarios/vehicle-loss.toml",
            "--no-plots",
            "--out",
        ])
        .arg(&sim_out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let sim: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sim_out.join("summary.json")).unwrap())
            .unwrap();
    for k in [
        "repairs",
        "reassignments",
        "lost_vehicles",
        "reached_target",
    ] {
        assert_eq!(s[k], sim[k], "{k}: sitl {s:#}\nsim {sim:#}");
    }
}

#[test]
fn launch_a_formation_across_two_banks_repairs_with_real_daemons() {
    // banks-vehicle-loss over UDP: ids 252-254 (bank 0) and 257-258 (bank 1, component 194)
    // as five daemon processes and the SITL's radio hub. The four survivors repair around
    // the lost apex (252) and arrive; each daemon logs under its own id.
    let (s, out) = launch("banks-vehicle-loss", "px4", 1600);
    assert_repaired(&s, &out);
    assert_eq!(s["lost_vehicles"], 1, "{s:#}");
    for id in [252, 253, 254, 257, 258] {
        assert!(
            out.join(format!("vehicle-{id}.log")).is_file(),
            "vehicle-{id}.log"
        );
    }
    // Bank 1's system id 1 (id 257) refills the left arm: the slot 253 left for the apex.
    let log = std::fs::read_to_string(out.join("vehicle-257.log")).unwrap();
    assert!(log.contains("repair epoch"), "{log}");
}

#[test]
fn launch_a_dead_companion_whose_px4_returns_home_is_kept_clear_of_through_the_formation() {
    // The apex's daemon is killed 60 s into the flight and never restarted (issue 18); its
    // PX4 is set to return on offboard loss (COM_OBL_RC_ACT = 3, `[vehicle] failsafe`):
    // after COM_OF_LOSS_T it flies home, back through the
    // formation. The survivors read that from the silent plan its companion sent while
    // alive (its FC's parameters and HOME_POSITION, over UDP and the radio hub), take it
    // for lost, repair, keep clear of its way home, and arrive.
    let (s, out) = launch("apex-companion-return", "px4", 1700);
    let stdout_summary = format!("{s:#}");
    assert_eq!(s["reached_target"], true, "{stdout_summary}");
    assert_eq!(s["uav_distance_violations"], 0, "{stdout_summary}");
    assert_eq!(s["obstacle_clearance_violations"], 0, "{stdout_summary}");
    let silent = s["silent_vehicles"].as_array().expect("silent_vehicles");
    assert_eq!(silent.len(), 1, "{stdout_summary}");
    assert_eq!(silent[0]["id"], 1, "{stdout_summary}");
    let died = silent[0]["at_s"].as_f64().unwrap();
    // Its FC flies it home: in AUTO.RTL (or landed there) at the end, and more than
    // 100 m west of where its companion died.
    let finals: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("final.json")).unwrap()).unwrap();
    let v1 = &finals[0];
    assert_eq!(v1["sysid"], 1, "{finals:#}");
    assert!(
        v1["mode"] == "AUTO.RTL" || v1["armed"] == false,
        "{finals:#}"
    );
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let apex: Vec<(f64, f64)> = trace
        .lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f.get(1) == Some(&"1")).then(|| (f[0].parse().unwrap(), f[3].parse().unwrap()))
        })
        .collect();
    let at_death = apex
        .iter()
        .find(|(t, _)| *t >= died)
        .expect("apex traced")
        .1;
    let at_end = apex.last().unwrap().1;
    assert!(
        at_end < at_death - 100.0,
        "east {at_death:.0} m -> {at_end:.0} m"
    );
    // The survivors said so, and repaired around it.
    let all = logs(&out);
    for (k, log) in all.iter().enumerate().skip(1) {
        assert!(
            log.contains("vehicle 1 silent in the air: keeping clear"),
            "vehicle {}: {log}",
            k + 1
        );
        assert!(
            log.contains("its FC returns home"),
            "vehicle {}: {log}",
            k + 1
        );
        assert!(log.contains("lost [1]"), "vehicle {}: {log}", k + 1);
    }
    crate::launch::replays_exactly(&out);
}

#[test]
fn launch_a_killed_daemon_restarts_resumes_and_its_setpoints_do_not_jump() {
    let _cpu = crate::cpu(1);
    // paper-complex on ArduPilot; vehicle 4's daemon is killed 30 s into the flight and
    // restarted 1 s later. ArduPilot keeps the vehicle in GUIDED (it stops after
    // GUID_TIMEOUT), so the new daemon finds it armed in its mode and resumes. (PX4's
    // offboard-loss action switches mode after COM_OF_LOSS_T = 1 s, and the new daemon
    // then leaves the vehicle to the pilot: docs/deploy.md, "Restarts in flight".)
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenarios/paper-complex.toml"),
    )
    .unwrap()
    .replace("name = \"paper-complex\"", "name = \"restart\"")
        + "\n[[faults]]\nkind = \"daemon_restart\"\nvehicle = 4\nat_s = 30.0\nduration_s = 1.0\n";
    let sc = dir.join("restart.toml");
    std::fs::write(&sc, text).unwrap();
    let out = dir.join("launch-restart");
    let _ = std::fs::remove_dir_all(&out);
    let o = Command::new(env!("CARGO_BIN_EXE_cmufc"))
        .arg("launch")
        .arg(&sc)
        .args([
            "--autopilot",
            "ardupilot",
            "--speedup",
            &crate::SPEEDUP.to_string(),
        ])
        .args(["--port-offset", "1550", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("daemon 4 killed"), "{stdout}");
    assert!(stdout.contains("daemon 4 restarted"), "{stdout}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_repaired(&s, &out);
    let log4 = &logs(&out)[3];
    assert!(log4.contains("resuming the formation"), "{log4}");
    assert!(!log4.contains("PilotOverride"), "{log4}");
    // The restarted daemon's own log: its first setpoint is within 1 m/s of the velocity
    // its FC reports: one control step of a_formation (4 m/s^2 at 20 Hz), 0.3 m/s for the
    // FC's own response, and 0.5 m/s for the age of the sample at 10x (a frame 20 ms of
    // wall time late is 0.2 s of flight at 2.5 m/s^2). 0.72 m/s was seen once in three
    // runs on a loaded machine; a stale leader would jump by several m/s. The vehicle was flying when its daemon died; by the time the
    // new one is up it may still be flying, or have stopped at GUID_TIMEOUT (3 s) if the
    // harness took that long (a debug build on a loaded machine, at 10x): either way the
    // new daemon takes over from what the vehicle does, without a jump.
    let mut tlogs: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("vehicle-4-")
                && p.extension().is_some_and(|x| x == "tlog")
        })
        .collect();
    tlogs.sort();
    assert_eq!(tlogs.len(), 2, "{tlogs:?}");
    let before = fc_velocities(&tlogs[0]);
    let after = fc_velocities(&tlogs[1]);
    let &(t_kill, v_kill, _) = before.last().expect("the first daemon heard its FC");
    assert!(
        v_kill[0].hypot(v_kill[1]) > 3.0,
        "the vehicle was flying when its daemon died: {v_kill:?}"
    );
    let &(t, v, sp) = after
        .iter()
        .find(|r| r.2.is_some())
        .expect("the restarted daemon sent setpoints");
    let sp = sp.unwrap();
    let jump = (sp[0] - v[0]).hypot(sp[1] - v[1]);
    // Unless its safety layer changed it (a `SAFETY` 1 record for the first setpoint:
    // the vehicle flew on unled and may have closed on a neighbour), and then it only
    // slows down, as in the lockstep test (tests/sim/repair.rs).
    let slower = sp[0].hypot(sp[1]) < v[0].hypot(v[1]);
    assert!(
        jump <= 1.0 || (slower && safety_first(&tlogs[1])),
        "setpoint {sp:?} vs velocity {v:?}: a jump of {jump} m/s, {:.2} s (FC time) after \
         the last position the dead daemon heard, at {v_kill:?}\n{log4}",
        f64::from(t - t_kill) * 1e-3
    );
}

/// Whether the daemon of `tlog` recorded `SAFETY` 1 (its safety layer changed the command)
/// for its first velocity setpoint, or before it.
fn safety_first(tlog: &Path) -> bool {
    use cmufc_core::proto::{DecodeStats, MavMessage};
    use cmufc_core::tlog::Decision;
    let bytes = std::fs::read(tlog).unwrap();
    // A tick's decisions are logged after its setpoint: the first setpoint's own `SAFETY`
    // record follows it, before the next pass.
    let mut sent = false;
    for r in cmufc_core::tlog::read(&bytes, &mut DecodeStats::default()) {
        match Decision::from_msg(&r.frame.msg) {
            Some(Decision::Safety(true)) => return true,
            Some(Decision::Pass) if sent => return false,
            _ if matches!(r.frame.msg, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)) => {
                if sent {
                    return false;
                }
                sent = true;
            }
            _ => {}
        }
    }
    false
}

/// Per FC position heard by vehicle 4's daemon (a field log): its FC time (ms), its
/// velocity (m/s, north and east), and the first setpoint sent after it, if any before the
/// next position.
fn fc_velocities(tlog: &Path) -> Vec<(u32, [f32; 2], Option<[f32; 2]>)> {
    use cmufc_core::proto::{DecodeStats, MavMessage};
    let bytes = std::fs::read(tlog).unwrap();
    let mut v: Vec<(u32, [f32; 2], Option<[f32; 2]>)> = Vec::new();
    for r in cmufc_core::tlog::read(&bytes, &mut DecodeStats::default()) {
        match &r.frame.msg {
            MavMessage::GLOBAL_POSITION_INT(d)
                if r.frame.header.system_id == 4 && r.frame.header.component_id == 1 =>
            {
                v.push((
                    d.time_boot_ms,
                    [f32::from(d.vx) * 0.01, f32::from(d.vy) * 0.01],
                    None,
                ));
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => {
                let last = v.last_mut().expect("a position before the setpoint");
                last.2.get_or_insert([sp.vx, sp.vy]);
            }
            _ => {}
        }
    }
    v
}
