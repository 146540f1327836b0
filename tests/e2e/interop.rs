//! MAVLink interoperability with pymavlink, an implementation that is not ours.
//!
//! - `cmufc sitl` streams to a pymavlink ground station (tests/interop/gcs_decode.py): every
//!   frame must decode with pymavlink's strict parser, re-encode byte for byte and carry
//!   plausible values; pymavlink-encoded commands must be answered.
//! - A real `cmufc run` daemon flies a strict PX4-like flight controller written with
//!   pymavlink (tests/interop/px4_strict_fc.py) through the offboard start-up: streams,
//!   proof-of-life setpoints, OFFBOARD (refused once in one run), arming, climb, formation;
//!   a pymavlink listener decodes what the daemon sends its peers (the radio hub's input).
//!
//! Python with pymavlink comes from `CMUFC_PYTHON` (.ci/run creates .venv and sets it), or
//! `.venv/bin/python` here. Without either the tests print SKIPPED and pass.
//! Port offsets 2000, 2500, 3000 and 3100 keep clear of tests/e2e/launch.rs (0 and 1000).

use serde_json::Value;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex, OnceLock, mpsc};
use std::time::{Duration, Instant};

const SCENARIO: &str = "config/scenarios/paper-interference.toml";
const ORIGIN: &str = "47.397742,8.545594,488";
const SYSIDS: [u64; 5] = [1, 2, 3, 4, 5];

/// The Python interpreter that can import pymavlink, if any.
pub(crate) fn python() -> Option<PathBuf> {
    static PY: OnceLock<Option<PathBuf>> = OnceLock::new();
    PY.get_or_init(|| {
        let imports = |p: &Path| {
            Command::new(p)
                .args(["-c", "import pymavlink"])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        };
        if let Some(p) = std::env::var_os("CMUFC_PYTHON").filter(|p| !p.is_empty()) {
            let p = PathBuf::from(p);
            // Set on purpose (CI): a broken interpreter is a failure, not a skip.
            assert!(
                imports(&p),
                "CMUFC_PYTHON={} cannot import pymavlink",
                p.display()
            );
            return Some(p);
        }
        let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
        (venv.exists() && imports(&venv)).then_some(venv)
    })
    .clone()
}

pub(crate) fn python_or_skip(test: &str) -> Option<PathBuf> {
    let p = python();
    if p.is_none() {
        // Straight to the stderr handle: libtest does not capture it, so the skip shows.
        let _ = writeln!(
            std::io::stderr(),
            "SKIPPED: pymavlink not available (run .ci/run or create .venv) [{test}]"
        );
    }
    p
}

pub(crate) fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/interop")
        .join(name)
}

/// A child process with its stdout lines on a channel and its stderr collected; killed
/// on drop, so that no test leaves anything running.
struct Proc {
    name: String,
    child: Child,
    lines: mpsc::Receiver<String>,
    stdout: Vec<String>,
    stderr: Arc<Mutex<String>>,
}

impl Proc {
    fn spawn(name: &str, mut cmd: Command) -> Self {
        if cmd.get_current_dir().is_none() {
            cmd.current_dir(env!("CARGO_MANIFEST_DIR"));
        }
        cmd.stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        let (tx, lines) = mpsc::channel();
        let out = child.stdout.take().expect("stdout");
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines() {
                let Ok(l) = l else { break };
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        let stderr = Arc::new(Mutex::new(String::new()));
        let (err, sink) = (child.stderr.take().expect("stderr"), stderr.clone());
        std::thread::spawn(move || {
            for l in BufReader::new(err).lines() {
                let Ok(l) = l else { break };
                if let Ok(mut s) = sink.lock() {
                    s.push_str(&l);
                    s.push('\n');
                }
            }
        });
        Self {
            name: name.into(),
            child,
            lines,
            stdout: Vec::new(),
            stderr,
        }
    }

    /// Waits up to `timeout` for the stdout line `want`.
    fn wait_line(&mut self, want: &str, timeout: Duration) -> bool {
        let end = Instant::now() + timeout;
        while let Some(left) = end.checked_duration_since(Instant::now()) {
            match self.lines.recv_timeout(left) {
                Ok(l) => {
                    let hit = l.trim() == want;
                    self.stdout.push(l);
                    if hit {
                        return true;
                    }
                }
                Err(_) => return false,
            }
        }
        false
    }

    /// Waits up to `timeout` for the process to exit (killing it then), and collects the
    /// rest of its stdout. None if it had to be killed.
    fn finish(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let end = Instant::now() + timeout;
        let status = loop {
            match self.child.try_wait() {
                Ok(Some(s)) => break Some(s),
                Ok(None) if Instant::now() < end => std::thread::sleep(Duration::from_millis(50)),
                _ => {
                    let _ = self.child.kill();
                    let _ = self.child.wait();
                    break None;
                }
            }
        };
        while let Ok(l) = self.lines.recv_timeout(Duration::from_secs(5)) {
            self.stdout.push(l);
        }
        status
    }

    /// SIGTERM (a clean stop: the daemon logs its report), then SIGKILL after 5 s.
    fn terminate(&mut self) -> Option<ExitStatus> {
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(self.child.id().to_string())
            .status();
        self.finish(Duration::from_secs(5))
    }

    fn stderr(&self) -> String {
        self.stderr.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// The last stdout line that parses as a JSON object.
    fn json(&self) -> Option<Value> {
        self.stdout
            .iter()
            .rev()
            .filter(|l| l.starts_with('{'))
            .find_map(|l| serde_json::from_str(l).ok())
    }

    fn diag(&self) -> String {
        format!(
            "--- {} stdout\n{}\n--- {} stderr\n{}",
            self.name,
            self.stdout.join("\n"),
            self.name,
            self.stderr()
        )
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn count(v: &Value) -> u64 {
    v["count"].as_u64().unwrap_or(u64::MAX)
}

/// Checks that hold for any summary of gcs_decode.py: no decode error of any kind, every
/// vehicle heard, every frame MAVLink 2 and re-encoded identically by pymavlink.
fn assert_clean_gcs(s: &Value, sysids: &[u64], diag: &str) {
    assert_eq!(
        count(&s["errors"]),
        0,
        "pymavlink decode errors\n{s:#}\n{diag}"
    );
    assert_eq!(s["total_receive_errors"], 0, "{s:#}");
    assert_eq!(count(&s["framing"]), 0, "framing\n{s:#}");
    assert_eq!(
        count(&s["repack_mismatches"]),
        0,
        "pymavlink re-encodes differently\n{s:#}"
    );
    assert_eq!(count(&s["implausible"]), 0, "implausible fields\n{s:#}");
    let heard: Vec<u64> = s["sysids"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_u64)
        .collect();
    assert_eq!(heard, sysids, "{s:#}");
}

/// Every system in `sysids` sent every one of `types`, and nothing else was received.
fn assert_types(s: &Value, sysids: &[u64], types: &[&str]) {
    for &id in sysids {
        let per = &s["per_sysid"][id.to_string()];
        for t in types {
            assert!(
                per[*t].as_u64().unwrap_or(0) > 0,
                "system {id} sent no {t}\n{s:#}"
            );
        }
    }
    for t in s["counts"].as_object().unwrap().keys() {
        assert!(types.contains(&t.as_str()), "unexpected {t}\n{s:#}");
    }
}

/// The mean rate of `t` in the vehicles' clock (time_boot_ms) is within 25 % of `hz`.
fn assert_rate(s: &Value, t: &str, hz: f64) {
    let r = s["rates_sim_hz"][t]
        .as_f64()
        .unwrap_or_else(|| panic!("no rate for {t}\n{s:#}"));
    assert!(
        (r - hz).abs() <= 0.25 * hz,
        "{t} at {r} Hz, expected {hz}\n{s:#}"
    );
}

/// Runs gcs_decode.py on `gcs_port` and `cmufc sitl` streaming to it; returns the summary.
fn gcs_run(py: &Path, autopilot: &str, offset: u16, gcs_port: u16, extra: &[&str]) -> Value {
    let mut gcs = Command::new(py);
    gcs.arg(script("gcs_decode.py"))
        .args(["--port", &gcs_port.to_string(), "--autopilot", autopilot])
        .args(["--origin", ORIGIN, "--seconds", "6", "--timeout", "30"])
        .args(extra);
    let mut gcs = Proc::spawn("gcs_decode.py", gcs);
    assert!(
        gcs.wait_line("listening", Duration::from_secs(30)),
        "gcs_decode.py did not start\n{}",
        gcs.diag()
    );
    let mut sitl = Command::new(env!("CARGO_BIN_EXE_cmufc"));
    sitl.args(["sitl", SCENARIO, "--autopilot", autopilot, "--speedup", "5"])
        .args(["--port-offset", &offset.to_string()])
        .args(["--radio-port", &(14600 + offset).to_string()])
        .args(["--gcs", &format!("127.0.0.1:{gcs_port}")])
        // A safety net: the SITL stops by itself after 30 s of wall time.
        .args(["--duration-s", "150"]);
    let sitl = Proc::spawn("cmufc sitl", sitl);
    let status = gcs.finish(Duration::from_secs(60));
    let diag = format!("{}\n{}", gcs.diag(), sitl.diag());
    assert!(
        status.is_some_and(|s| s.success()),
        "gcs_decode.py failed ({status:?})\n{diag}"
    );
    let s = gcs.json().unwrap_or_else(|| panic!("no summary\n{diag}"));
    eprintln!(
        "gcs_decode ({autopilot}): pymavlink {} decoded {} at {}x; seq gaps {}",
        s["pymavlink"], s["counts"], s["sim_speed"], s["seq_gaps"]
    );
    drop(sitl);
    assert_clean_gcs(&s, &SYSIDS, &diag);
    s
}

#[test]
fn pymavlink_gcs_decodes_px4_sitl_streams() {
    let Some(py) = python_or_skip("pymavlink_gcs_decodes_px4_sitl_streams") else {
        return;
    };
    let s = gcs_run(&py, "px4", 2000, 16650, &["--probe-arm"]);
    // The PX4 personality's default streams, and the probe's ACK and notice.
    assert_types(
        &s,
        &SYSIDS,
        &[
            "HEARTBEAT",
            "GLOBAL_POSITION_INT",
            "LOCAL_POSITION_NED",
            "SYS_STATUS",
            "EXTENDED_SYS_STATE",
            "HOME_POSITION",
            "COMMAND_ACK",
            "STATUSTEXT",
        ],
    );
    for (t, hz) in [
        ("GLOBAL_POSITION_INT", 50.0),
        ("LOCAL_POSITION_NED", 30.0),
        ("SYS_STATUS", 5.0),
        ("EXTENDED_SYS_STATE", 5.0),
        ("HEARTBEAT", 1.0),
        ("HOME_POSITION", 0.5),
    ] {
        assert_rate(&s, t, hz);
    }
    for id in SYSIDS {
        let k = id.to_string();
        // pymavlink names the custom_mode encoding: PX4 boots in AUTO.LOITER ("Hold").
        assert_eq!(s["modes"][&k], serde_json::json!(["LOITER"]), "{s:#}");
        // pymavlink's COMPONENT_ARM_DISARM was accepted; the preflight disarm followed.
        assert_eq!(
            s["armed_transitions"][&k],
            serde_json::json!([false, true, false]),
            "{s:#}"
        );
        let acks: Vec<&Value> = s["acks"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|a| a["sysid"] == id)
            .collect();
        assert_eq!(acks.len(), 1, "{s:#}");
        assert_eq!(acks[0]["command"], 400, "{s:#}");
        assert_eq!(acks[0]["result"], 0, "MAV_RESULT_ACCEPTED\n{s:#}");
        assert!(
            s["statustexts"]
                .as_array()
                .unwrap()
                .iter()
                .any(|t| t["sysid"] == id && t["text"] == "Disarmed by auto preflight disarming"),
            "{s:#}"
        );
    }
}

#[test]
fn pymavlink_gcs_decodes_ardupilot_sitl_streams() {
    let Some(py) = python_or_skip("pymavlink_gcs_decodes_ardupilot_sitl_streams") else {
        return;
    };
    // Like MAVProxy: REQUEST_DATA_STREAM(ALL, 10 Hz), then an arm attempt.
    let extra = ["--probe-arm", "--request-streams", "10"];
    let s = gcs_run(&py, "ardupilot", 2500, 17150, &extra);
    assert_types(
        &s,
        &SYSIDS,
        &[
            "HEARTBEAT",
            "GLOBAL_POSITION_INT",
            "LOCAL_POSITION_NED",
            "SYS_STATUS",
            "EXTENDED_SYS_STATE",
            "HOME_POSITION",
            "COMMAND_ACK",
            "STATUSTEXT",
        ],
    );
    assert_rate(&s, "HEARTBEAT", 1.0);
    for t in [
        "GLOBAL_POSITION_INT",
        "LOCAL_POSITION_NED",
        "SYS_STATUS",
        "EXTENDED_SYS_STATE",
        "HOME_POSITION",
    ] {
        assert_rate(&s, t, 10.0);
    }
    for id in SYSIDS {
        let k = id.to_string();
        // pymavlink's ArduCopter mode table names mode 0.
        assert_eq!(s["modes"][&k], serde_json::json!(["STABILIZE"]), "{s:#}");
        assert_eq!(s["armed_transitions"][&k], serde_json::json!([false]));
        // Arming before the EKF has a position: FAILED, with ArduPilot's PreArm text.
        let ack = s["acks"]
            .as_array()
            .unwrap()
            .iter()
            .find(|a| a["sysid"] == id);
        let ack = ack.unwrap_or_else(|| panic!("no ACK from {id}\n{s:#}"));
        assert_eq!(ack["command"], 400, "{s:#}");
        assert_eq!(ack["result"], 4, "MAV_RESULT_FAILED\n{s:#}");
        assert!(
            s["statustexts"]
                .as_array()
                .unwrap()
                .iter()
                .any(|t| t["sysid"] == id
                    && t["severity"] == 2
                    && t["text"] == "PreArm: Need Position Estimate"),
            "{s:#}"
        );
    }
}

/// The daemon's config for a one-vehicle formation on the strict FC; its peer frames go
/// to `hub_port`, where pymavlink listens.
fn daemon_config(fc_port: u16, peer_port: u16, hub_port: u16, altitude_m: f64) -> String {
    let radio_port = peer_port + 1;
    format!(
        r#"sysid = 1

[fc]
connection = "udpin:127.0.0.1:{fc_port}"
auto_arm = true

[peers]
bind = "127.0.0.1:{peer_port}"
send_to = ["127.0.0.1:{hub_port}"]
broadcast = false
radio_report_bind = "127.0.0.1:{radio_port}"

[mission]
vehicles = [1]
shape = "v"
topology = "tree"
spacing_m = 50.0
min_spacing_m = 25.0
altitude_m = {altitude_m:.1}
start = [0.0, 0.0]
target = [0.0, 300.0]
arrival_radius_m = 10.0
controller = "cmufc"

[mission.origin]
lat_deg = 47.397742
lon_deg = 8.545594
alt_m = 488.0

[rates]
control_hz = 20.0
fc_position_hz = 50.0
"#
    )
}

/// Runs `cmufc run` against px4_strict_fc.py, with gcs_decode.py listening to its peer
/// link; returns the FC's report and the daemon's log after checking both links.
fn strict_fc_run(py: &Path, name: &str, offset: u16, extra: &[&str]) -> (Value, String) {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("interop-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (fc_port, peer_port, hub_port) = (14540 + offset, 15000 + offset, 14600 + offset);
    let altitude = 5.0;
    let cfg = dir.join("vehicle-1.toml");
    std::fs::write(&cfg, daemon_config(fc_port, peer_port, hub_port, altitude)).unwrap();
    let mut hub = Command::new(py);
    hub.arg(script("gcs_decode.py"))
        .args(["--role", "peer", "--until-signal", "--sysids", "1"])
        .args(["--port", &hub_port.to_string(), "--origin", ORIGIN])
        .args(["--timeout", "120"]);
    let mut hub = Proc::spawn("gcs_decode.py --role peer", hub);
    assert!(
        hub.wait_line("listening", Duration::from_secs(30)),
        "gcs_decode.py did not start\n{}",
        hub.diag()
    );
    let mut daemon = Command::new(env!("CARGO_BIN_EXE_cmufc"));
    // In its own folder: whatever it writes by default (a field log) stays out of the tree.
    daemon
        .arg("run")
        .arg("--config")
        .arg(&cfg)
        .current_dir(&dir)
        .env("RUST_LOG", "info");
    let mut daemon = Proc::spawn("cmufc run", daemon);
    let mut fc = Command::new(py);
    fc.arg(script("px4_strict_fc.py"))
        .args(["--port", &fc_port.to_string(), "--sysid", "1"])
        .args(["--origin", ORIGIN, "--altitude-m", &altitude.to_string()])
        .args(["--cruise", "20", "--timeout", "60"])
        .args(extra);
    let mut fc = Proc::spawn("px4_strict_fc.py", fc);
    // The vehicle's radio adapter, in pymavlink: link reports of a -87.5 dBm floor.
    let mut radio = Command::new(py);
    radio
        .arg(script("radio_report.py"))
        .args(["--port", &(peer_port + 1).to_string(), "--sysid", "1"])
        .args(["--floor-dbm", "-87.5", "--duration", "20"]);
    let mut radio = Proc::spawn("radio_report.py", radio);
    let status = fc.finish(Duration::from_secs(90));
    let _ = radio.finish(Duration::from_secs(30));
    let stopped = daemon.terminate();
    let hub_status = hub.terminate();
    let log = daemon.stderr();
    let diag = format!("{}\n{}\n{}", fc.diag(), daemon.diag(), hub.diag());
    std::fs::write(dir.join("daemon.log"), &log).unwrap();
    std::fs::write(dir.join("fc.txt"), &diag).unwrap();
    let r = fc.json().unwrap_or_else(|| panic!("no report\n{diag}"));
    assert!(
        status.is_some_and(|s| s.success()) && r["result"] == "ok",
        "strict FC: {} ({status:?})\n{r:#}\n{diag}",
        r["reason"]
    );
    assert!(
        stopped.is_some(),
        "the daemon did not stop on SIGTERM\n{diag}"
    );
    // Nothing the daemon sent upset pymavlink, and its frames re-encode identically.
    assert_eq!(count(&r["errors"]), 0, "{r:#}");
    assert_eq!(r["total_receive_errors"], 0, "{r:#}");
    assert_eq!(count(&r["framing"]), 0, "{r:#}");
    assert_eq!(count(&r["repack_mismatches"]), 0, "{r:#}");
    assert_eq!(r["unexpected_types"], serde_json::json!({}), "{r:#}");
    // It read PX4's horizontal limits and failsafe by name, each at least once, and
    // logged them: the integer action decoded byte-wise, as PX4 sends it.
    for name in [
        "MPC_TILTMAX_AIR",
        "MPC_XY_VEL_P_ACC",
        "MPC_XY_VEL_MAX",
        "MPC_XY_VEL_I_ACC",
        "COM_OBL_RC_ACT",
        "COM_OF_LOSS_T",
        "MPC_XY_CRUISE",
    ] {
        assert!(r["param_reads"][name].as_u64() >= Some(1), "{name}: {r:#}");
    }
    // And the daemon decoded every pymavlink frame (truncated payloads, MAVLink 2
    // extension fields in COMMAND_ACK and STATUSTEXT) without a CRC or unknown-id error.
    assert!(
        log.contains(
            "FC parameters: MPC_TILTMAX_AIR 45°, MPC_XY_VEL_P_ACC 1.80 1/s, MPC_XY_VEL_MAX \
             12.0 m/s, MPC_XY_VEL_I_ACC 0.40 1/s², COM_OBL_RC_ACT 3 (Return), COM_OF_LOSS_T \
             1.0 s, MPC_XY_CRUISE 5.0 m/s"
        ),
        "{diag}"
    );
    let report = log
        .lines()
        .find(|l| l.contains("daemon stopped"))
        .unwrap_or_else(|| panic!("no daemon report\n{diag}"));
    let fc_decode = report
        .split("fc_decode: DecodeStats {")
        .nth(1)
        .and_then(|s| s.split('}').next())
        .unwrap_or_else(|| panic!("no fc_decode in {report}"));
    assert!(
        fc_decode.contains("skipped_bytes: 0, crc_errors: 0, unknown: 0"),
        "{report}"
    );
    let frames: u64 = fc_decode
        .split("frames: ")
        .nth(1)
        .and_then(|s| s.split(',').next())
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(0);
    let sent = r["frames_sent"].as_u64().unwrap();
    // All but possibly the first few (sent before the daemon's socket was bound).
    assert!(
        frames <= sent && frames + 5 >= sent,
        "daemon decoded {frames} of {sent} frames\n{report}"
    );
    assert!(report.contains("bad_value: 0"), "{report}");
    assert!(report.contains("foreign_fc: 0"), "{report}");
    // pymavlink decoded the peer link too: what the radio hub and the other daemons get.
    assert!(
        hub_status.is_some_and(|s| s.success()),
        "peer listener: {hub_status:?}\n{diag}"
    );
    let p = hub
        .json()
        .unwrap_or_else(|| panic!("no peer summary\n{diag}"));
    assert_clean_gcs(&p, &[1], &diag);
    // V2_EXTENSION: the swarm status of the self-repair (core/src/gossip.rs);
    // POSITION_TARGET_LOCAL_NED: the last setpoint (docs/algorithm.md §3.22).
    let peer_types = [
        "HEARTBEAT",
        "GLOBAL_POSITION_INT",
        "DEBUG_VECT",
        "STATUSTEXT",
        "V2_EXTENSION",
        "POSITION_TARGET_LOCAL_NED",
    ];
    assert_types(&p, &[1], &peer_types);
    // The silent plan (core/src/gossip.rs SilentPlan), checked field by field by the
    // listener: the strict PX4's COM_OBL_RC_ACT = 3 is a Return (action 2).
    assert_eq!(p["silent_plans"]["1"][0], 2, "silent plan: {p:#}");
    eprintln!(
        "peer link ({name}): pymavlink decoded {}, silent plan {}",
        p["counts"], p["silent_plans"]["1"]
    );
    // The radio adapter's link reports reached the companion: its floor estimate is the
    // -87.5 dBm reported (the daemon said it reads them), logged as FLOOR.
    assert!(
        log.contains("the radio's link reports on 127.0.0.1:"),
        "{diag}"
    );
    let floors = floor_records(&dir);
    eprintln!(
        "radio link reports ({name}): {} FLOOR records",
        floors.len()
    );
    assert!(floors.len() >= 5, "{} FLOOR records\n{diag}", floors.len());
    assert!(
        floors.iter().all(|f| (f + 87.5).abs() < 0.05),
        "FLOOR {floors:?}"
    );
    (r, log)
}

/// The `FLOOR` decisions of every field log under `dir`, dBm.
fn floor_records(dir: &Path) -> Vec<f64> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "tlog") {
                let bytes = std::fs::read(&p).unwrap();
                let recs = cmufc_core::tlog::read(&bytes, &mut Default::default());
                for r in recs {
                    if let Some(cmufc_core::tlog::Decision::Floor(x)) =
                        cmufc_core::tlog::Decision::from_msg(&r.frame.msg)
                    {
                        out.push(x);
                    }
                }
            }
        }
    }
    out
}

fn events(r: &Value) -> Vec<String> {
    r["milestones"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["event"].as_str().unwrap().to_string())
        .collect()
}

/// (name, params[0..3], confirmation, result) of every command the FC received.
fn commands(r: &Value) -> Vec<(String, Vec<f64>, u64, u64)> {
    r["commands"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let p = c["params"].as_array().unwrap();
            (
                c["name"].as_str().unwrap().to_string(),
                p.iter()
                    .take(3)
                    .map(|x| x.as_f64().unwrap_or(f64::NAN))
                    .collect(),
                c["confirmation"].as_u64().unwrap(),
                c["result"].as_u64().unwrap(),
            )
        })
        .collect()
}

fn assert_common_flight(r: &Value) {
    // Setpoints flowed before OFFBOARD was requested: zero velocity, at 20 Hz.
    assert!(r["setpoints"]["prestream"].as_u64().unwrap() >= 10, "{r:#}");
    assert_eq!(r["prestream_max_speed"], 0.0, "{r:#}");
    assert!(r["setpoints"]["climb"].as_u64().unwrap() >= 5, "{r:#}");
    assert!(r["setpoints"]["cruise"].as_u64().unwrap() >= 20, "{r:#}");
    // PX4's COM_OF_LOSS_T is 1 s; the daemon's stream never came close.
    assert!(r["max_offboard_gap_s"].as_f64().unwrap() < 0.5, "{r:#}");
    assert!(r["max_alt_m"].as_f64().unwrap() >= 3.5, "{r:#}");
    assert_eq!(r["final_mode"], "OFFBOARD");
    assert_eq!(r["armed"], true);
    // Both streams were requested at 50 Hz, first of all.
    assert_eq!(
        r["interval_requests"],
        serde_json::json!([
            {"msg_id": 33.0, "interval_us": 20000.0},
            {"msg_id": 32.0, "interval_us": 20000.0}
        ]),
        "{r:#}"
    );
    // pymavlink decoded the daemon's STATUSTEXT.
    let texts = r["statustexts_from_daemon"].as_array().unwrap();
    assert!(
        texts
            .iter()
            .any(|t| t["text"] == "Px4 autopilot on system 1"),
        "{r:#}"
    );
    assert!(r["daemon_heartbeats"].as_u64().unwrap() >= 3, "{r:#}");
}

fn in_order(ev: &[String], want: &[&str]) -> bool {
    let pos: Vec<Option<usize>> = want
        .iter()
        .map(|w| ev.iter().position(|e| e == w))
        .collect();
    pos.iter().all(Option::is_some) && pos.windows(2).all(|w| w[0] < w[1])
}

#[test]
fn daemon_flies_a_strict_pymavlink_px4() {
    let Some(py) = python_or_skip("daemon_flies_a_strict_pymavlink_px4") else {
        return;
    };
    let (r, _log) = strict_fc_run(&py, "strict-fc", 3000, &[]);
    let ev = events(&r);
    let order = [
        "interval_request",
        "prestream_setpoint",
        "offboard_accepted",
        "arm_accepted",
        "climb_setpoint",
        "cruise_setpoint",
    ];
    assert!(in_order(&ev, &order), "{ev:?}\n{r:#}");
    assert!(!ev.contains(&"offboard_rejected".to_string()), "{r:#}");
    // The first OFFBOARD request came with >= 1 s of setpoints at >= 2 Hz.
    let req = &r["offboard_requests"][0];
    assert!(req["run_s"].as_f64().unwrap() >= 0.9, "{r:#}");
    assert!(req["rate_hz"].as_f64().unwrap() >= 2.0, "{r:#}");
    // Exactly the commands PX4 needs, each ACCEPTED at the first send.
    let want = vec![
        (
            "MAV_CMD_SET_MESSAGE_INTERVAL".into(),
            vec![33.0, 20000.0, 0.0],
            0,
            0,
        ),
        (
            "MAV_CMD_SET_MESSAGE_INTERVAL".into(),
            vec![32.0, 20000.0, 0.0],
            0,
            0,
        ),
        ("MAV_CMD_DO_SET_MODE".into(), vec![1.0, 6.0, 0.0], 0, 0),
        (
            "MAV_CMD_COMPONENT_ARM_DISARM".into(),
            vec![1.0, 0.0, 0.0],
            0,
            0,
        ),
    ];
    assert_eq!(commands(&r), want, "{r:#}");
    assert_common_flight(&r);
}

#[test]
fn daemon_retries_an_offboard_request_the_strict_px4_refused() {
    let Some(py) = python_or_skip("daemon_retries_an_offboard_request_the_strict_px4_refused")
    else {
        return;
    };
    let (r, log) = strict_fc_run(&py, "strict-fc-reject", 3100, &["--reject-first-offboard"]);
    let ev = events(&r);
    let order = [
        "interval_request",
        "prestream_setpoint",
        "offboard_rejected",
        "offboard_accepted",
        "arm_accepted",
        "climb_setpoint",
        "cruise_setpoint",
    ];
    assert!(in_order(&ev, &order), "{ev:?}\n{r:#}");
    // DO_SET_MODE(OFFBOARD): TEMPORARILY_REJECTED (1), then a new command (confirmation 0)
    // ACCEPTED; only then ARM.
    let cmds = commands(&r);
    let modes: Vec<_> = cmds
        .iter()
        .filter(|c| c.0 == "MAV_CMD_DO_SET_MODE")
        .collect();
    assert_eq!(modes.len(), 2, "{cmds:?}");
    assert_eq!(
        (modes[0].1[1], modes[0].2, modes[0].3),
        (6.0, 0, 1),
        "{cmds:?}"
    );
    assert_eq!(
        (modes[1].1[1], modes[1].2, modes[1].3),
        (6.0, 0, 0),
        "{cmds:?}"
    );
    let names: Vec<&str> = cmds.iter().map(|c| c.0.as_str()).collect();
    assert_eq!(
        names,
        [
            "MAV_CMD_SET_MESSAGE_INTERVAL",
            "MAV_CMD_SET_MESSAGE_INTERVAL",
            "MAV_CMD_DO_SET_MODE",
            "MAV_CMD_DO_SET_MODE",
            "MAV_CMD_COMPONENT_ARM_DISARM"
        ],
        "{cmds:?}"
    );
    let reqs = r["offboard_requests"].as_array().unwrap();
    assert_eq!(reqs[0]["result"], 1, "{r:#}");
    assert!(reqs[0]["run_s"].as_f64().unwrap() >= 0.9, "{r:#}");
    assert_eq!(reqs[1]["result"], 0, "{r:#}");
    // The daemon decoded the refusal and pymavlink's STATUSTEXT about it.
    assert!(
        log.contains("MAV_CMD_DO_SET_MODE (176) refused: MAV_RESULT_TEMPORARILY_REJECTED"),
        "{log}"
    );
    assert!(
        log.contains("FC: Offboard rejected once (interop test)"),
        "{log}"
    );
    assert_common_flight(&r);
}

/// pymavlink's log reader (not ours) reads every `.tlog` we write: the simulator's and the
/// daemon's have the same format. Message counts, timestamps and position field values must
/// match what our own reader finds.
#[test]
fn pymavlink_reads_our_tlogs_with_the_same_counts_and_values() {
    let Some(py) = python_or_skip("pymavlink_reads_our_tlogs") else {
        return;
    };
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let out = dir.join("interop-tlog");
    let _ = std::fs::remove_dir_all(&out);
    // paper-interference's first 100 s (take-off, start gate, formation flight): pymavlink
    // reads about 6,000 records a second, and the whole flight's logs would take it 80 s.
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenarios/paper-interference.toml"),
    )
    .unwrap()
        + "\n[sim]\nduration_s = 100.0\n";
    let sc = dir.join("interop-tlog.toml");
    // The simulation, then five pymavlink readers side by side: most of both cores.
    let _cpu = crate::cpu(3);
    std::fs::write(&sc, text).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_cmufc"))
        .args(["sim", "--no-plots", "--out"])
        .arg(&out)
        .arg(&sc)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The five readers side by side.
    let readers: Vec<_> = (1..=5)
        .map(|id| {
            Command::new(&py)
                .arg(script("tlog_read.py"))
                .arg(out.join(format!("vehicle-{id}.tlog")))
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for (id, reader) in (1..=5).zip(readers) {
        let log = out.join(format!("vehicle-{id}.tlog"));
        let o = reader.wait_with_output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let r: Value = serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).unwrap();
        // Ours.
        let bytes = std::fs::read(&log).unwrap();
        let mut st = cmufc_core::proto::DecodeStats::default();
        let recs = cmufc_core::tlog::read(&bytes, &mut st);
        assert_eq!(st.skipped_bytes, 0);
        let mut counts: std::collections::BTreeMap<String, u64> = Default::default();
        let mut gpi: std::collections::BTreeMap<String, [i64; 4]> = Default::default();
        for rec in &recs {
            use mavlink::Message;
            *counts
                .entry(rec.frame.msg.message_name().to_string())
                .or_default() += 1;
            if let cmufc_core::proto::MavMessage::GLOBAL_POSITION_INT(d) = &rec.frame.msg {
                let k = format!(
                    "{}/{}",
                    rec.frame.header.system_id, rec.frame.header.component_id
                );
                let g = gpi.entry(k).or_default();
                g[0] += 1;
                g[1] += i64::from(d.lat);
                g[2] += i64::from(d.lon);
                g[3] += i64::from(d.relative_alt);
            }
        }
        assert_eq!(r["bad"], 0, "vehicle {id}: {r:#}");
        assert_eq!(
            r["records"].as_u64().unwrap(),
            recs.len() as u64,
            "vehicle {id}"
        );
        for (name, n) in &counts {
            assert_eq!(r["counts"][name].as_u64(), Some(*n), "vehicle {id}: {name}");
        }
        for (k, g) in &gpi {
            let p = &r["gpi"][k];
            for (i, v) in g.iter().enumerate() {
                assert_eq!(
                    p[i].as_i64(),
                    Some(*v),
                    "vehicle {id}: GLOBAL_POSITION_INT {k} field {i}"
                );
            }
        }
        let first = recs.first().unwrap().t_us as f64 / 1e6;
        let last = recs.last().unwrap().t_us as f64 / 1e6;
        assert!(
            (r["first_s"].as_f64().unwrap() - first).abs() < 1e-5,
            "{r:#}"
        );
        assert!((r["last_s"].as_f64().unwrap() - last).abs() < 1e-5, "{r:#}");
        // Decisions are there for MAVExplorer to graph.
        assert!(counts.get("NAMED_VALUE_FLOAT").copied().unwrap_or(0) > 10_000);
    }
}

/// MAVLink 2 signing against pymavlink's implementation, both ways, with no sockets: frames
/// pymavlink signs with the formation key pass our peer gate (and one signed with another
/// key, an unsigned one and a replay do not); frames we sign verify in pymavlink (and our
/// replay and a frame signed with another key do not).
#[test]
fn signing_interoperates_with_pymavlink_both_ways() {
    use cmufc_core::ingest::PeerGate;
    use cmufc_core::proto::{COMP_ONBOARD, MavHeader, MavMessage};
    use cmufc_core::signing::{Signer, SigningKey, Verifier};
    let Some(py) = python_or_skip("signing_interoperates_with_pymavlink_both_ways") else {
        return;
    };
    let key_hex: String = (0..32u32).map(|i| format!("{:02x}", i * 7 + 3)).collect();
    let key = || SigningKey::parse(&key_hex).unwrap();
    let ts: u64 = 38_000_000_000_000; // 2027, 10 µs units since 2015
    let hex = |s: &str| -> Vec<u8> {
        (0..s.len() / 2)
            .map(|i| u8::from_str_radix(&s[2 * i..2 * i + 2], 16).unwrap())
            .collect()
    };

    // pymavlink signs, we verify.
    let o = Command::new(&py)
        .arg(script("signing.py"))
        .args(["sign", &key_hex, &ts.to_string()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: Value = serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).unwrap();
    let mut gate = PeerGate::new(Some(Verifier::new(key(), ts)));
    let mut got = Vec::new();
    let signed: Vec<Vec<u8>> = r["signed"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| hex(f.as_str().unwrap()))
        .collect();
    assert_eq!(signed.len(), 5);
    for f in &signed {
        gate.admit(f, ts, |fr| got.push(fr));
    }
    for f in [
        hex(r["wrong_key"].as_str().unwrap()),
        hex(r["unsigned"].as_str().unwrap()),
        signed[0].clone(), // replayed
    ] {
        gate.admit(&f, ts, |fr| got.push(fr));
    }
    let times: Vec<u32> = got
        .iter()
        .map(|f| match &f.msg {
            MavMessage::GLOBAL_POSITION_INT(d) => d.time_boot_ms,
            m => panic!("{m:?}"),
        })
        .collect();
    assert_eq!(times, [1000, 1100, 1200, 1300, 1400]);
    assert!(got.iter().all(|f| f.signed && f.header.system_id == 3));
    let st = gate.verifier.as_ref().unwrap().stats;
    assert_eq!(
        (st.verified, st.bad_signature, st.unsigned, st.replayed),
        (5, 1, 1, 1),
        "{st:?}"
    );

    // We sign, pymavlink verifies.
    let mut signer = Signer::new(key(), 4, 0);
    let mut other = Signer::new(SigningKey::from_bytes([0x22; 32]), 4, 0);
    let mut lines = Vec::new();
    let mut first = Vec::new();
    for i in 0..3u32 {
        let mut b = Vec::new();
        let h = MavHeader {
            system_id: 2,
            component_id: COMP_ONBOARD,
            sequence: i as u8,
        };
        let m = MavMessage::GLOBAL_POSITION_INT(
            mavlink::dialects::ardupilotmega::GLOBAL_POSITION_INT_DATA {
                time_boot_ms: 10 + i,
                lat: 473_977_420,
                lon: 85_455_940,
                ..Default::default()
            },
        );
        signer.encode(h, &m, ts + u64::from(i), &mut b);
        if i == 0 {
            first = b.clone();
            let mut w = Vec::new();
            // An older timestamp: pymavlink records a stream's timestamp before it checks
            // the signature, so a newer forged one would lock our stream out there.
            other.encode(h, &m, ts - 100, &mut w);
            lines.push(w);
        }
        lines.push(b);
    }
    lines.push(first); // replayed
    let mut child = Command::new(&py)
        .arg(script("signing.py"))
        .args(["verify", &key_hex])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    {
        let mut stdin = child.stdin.take().unwrap();
        for l in &lines {
            let h: String = l.iter().map(|b| format!("{b:02x}")).collect();
            writeln!(stdin, "{h}").unwrap();
        }
    }
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: Value = serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).unwrap();
    let accepted: Vec<(String, u64, u64)> = r["accepted"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| {
            (
                a[0].as_str().unwrap().to_string(),
                a[1].as_u64().unwrap(),
                a[2].as_u64().unwrap(),
            )
        })
        .collect();
    let want: Vec<(String, u64, u64)> = (10..13)
        .map(|t| ("GLOBAL_POSITION_INT".to_string(), 2, t))
        .collect();
    assert_eq!(accepted, want, "pymavlink: {r}");
    assert_eq!(
        r["bad_data"], 2,
        "the other key's frame and the replay: {r}"
    );
}
