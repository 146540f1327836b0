//! `cmufc check` as a field team runs it: against the SITL (PX4 and ArduPilot
//! personalities), against a fake FC that records every frame the check sends, and with
//! each kind of fault that must make the vehicle "not ready".
//!
//! Ports: the PX4 SITL runs with `--port-offset 4000 --radio-port 18600` (vehicle k sends
//! from 18580+k to 18540+k), the ArduPilot SITL with `--port-offset 4100 --radio-port
//! 18700` (TCP 9860+10k); the check's peer sockets bind 19000-19050. That keeps clear of
//! tests/e2e/launch.rs (offsets 0 and 1000), tests/e2e/interop.rs (2000-3100) and
//! tests/e2e/failsafe.rs (24540+).

use cmufc_core::proto::{self, COMP_AUTOPILOT, COMP_ONBOARD, DecodeStats, MavHeader, MavMessage};
use mavlink::dialects::ardupilotmega::{
    HEARTBEAT_DATA, MavAutopilot, MavCmd, MavModeFlag, MavState, MavType, SYSTEM_TIME_DATA,
};
use std::io::{BufRead, BufReader};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("check");
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

/// A running `cmufc sitl`, killed on drop.
struct Sitl(Child);
impl Drop for Sitl {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn sitl(autopilot: &str, offset: u16, radio: u16) -> Sitl {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cmufc"))
        .current_dir(repo())
        .args(["sitl", "config/scenarios/paper-interference.toml"])
        .args(["--autopilot", autopilot, "--speedup", "1"])
        .args(["--port-offset", &offset.to_string()])
        .args(["--radio-port", &radio.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let out = c.stdout.take().unwrap();
    let mut lines = BufReader::new(out).lines();
    let mut banner = String::new();
    for l in lines.by_ref() {
        let l = l.unwrap();
        banner.push_str(&l);
        banner.push('\n');
        if l == "ready" {
            break;
        }
    }
    assert!(banner.ends_with("ready\n"), "sitl did not start:\n{banner}");
    // Keep the pipe drained.
    std::thread::spawn(move || for _ in lines {});
    Sitl(c)
}

/// `base` (a config under config/) with `edits` applied (dotted key, TOML value), written
/// to a temporary file.
fn config(name: &str, base: &str, edits: &[(&str, toml::Value)]) -> PathBuf {
    let text = std::fs::read_to_string(repo().join(base)).unwrap();
    let mut t: toml::Table = toml::from_str(&text).unwrap();
    for (key, v) in edits {
        let mut parts: Vec<&str> = key.split('.').collect();
        let last = parts.pop().unwrap();
        let mut tab = &mut t;
        for p in parts {
            tab = tab
                .entry(p)
                .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                .as_table_mut()
                .unwrap();
        }
        tab.insert(last.to_string(), v.clone());
    }
    let p = tmp(&format!("{name}.toml"));
    std::fs::write(&p, toml::to_string(&t).unwrap()).unwrap();
    p
}

fn s(v: &str) -> toml::Value {
    toml::Value::String(v.into())
}

/// The SITL config of vehicle 1 pointed at a SITL with offset 4000 (PX4) and a temp log
/// folder, with `extra` edits.
fn px4_config(name: &str, peer_port: u16, extra: &[(&str, toml::Value)]) -> PathBuf {
    let logs = tmp(&format!("{name}-logs"));
    let mut edits = vec![
        ("fc.connection", s("udpin:127.0.0.1:18540")),
        ("peers.bind", s(&format!("127.0.0.1:{peer_port}"))),
        (
            "peers.send_to",
            toml::Value::Array(vec![s("127.0.0.1:18600")]),
        ),
        ("log.dir", s(logs.to_str().unwrap())),
    ];
    edits.extend(extra.iter().cloned());
    config(
        name,
        "config/sitl/paper-interference/vehicle-1.toml",
        &edits,
    )
}

fn check(cfg: &Path, extra: &[&str]) -> (Output, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_cmufc"))
        .current_dir(repo())
        .arg("check")
        .arg("--config")
        .arg(cfg)
        .args(extra)
        .output()
        .unwrap();
    let text = format!(
        "{}\n--- stderr\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    (o, text)
}

/// The status column of the row `name`.
fn row<'a>(text: &'a str, name: &str) -> (&'a str, &'a str) {
    let line = text
        .lines()
        .find(|l| {
            l.strip_prefix(name)
                .is_some_and(|r| r.starts_with("  ") && !r.trim().is_empty())
        })
        .unwrap_or_else(|| panic!("no row {name:?} in\n{text}"));
    let rest = line[name.len()..].trim_start();
    let (status, detail) = rest.split_once(' ').unwrap_or((rest, ""));
    (status, detail.trim_start())
}

fn assert_ready(o: &Output, text: &str) {
    assert_eq!(o.status.code(), Some(0), "{text}");
    assert!(text.contains("\nREADY\n"), "{text}");
}

fn assert_not_ready(o: &Output, text: &str, failing: &str, why: &str) {
    assert_eq!(o.status.code(), Some(1), "{text}");
    assert!(text.contains("NOT READY"), "{text}");
    let (status, detail) = row(text, failing);
    assert_eq!(status, "FAIL", "{failing}: {text}");
    assert!(detail.contains(why), "{failing}: want {why:?}\n{text}");
    // And the failing item is repeated with its reason under the table.
    assert!(
        text.contains(&format!("  {failing}: ")),
        "{failing} not listed:\n{text}"
    );
}

/// Fake formation members: companion HEARTBEATs from `sysids` into the radio hub at
/// `hub`, 10 Hz, until dropped.
struct FakePeers(Arc<AtomicBool>, Option<std::thread::JoinHandle<()>>);
impl Drop for FakePeers {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
        if let Some(h) = self.1.take() {
            let _ = h.join();
        }
    }
}

fn fake_peers(hub: u16, sysids: &[u8]) -> FakePeers {
    let stop = Arc::new(AtomicBool::new(false));
    let socks: Vec<(u8, UdpSocket)> = sysids
        .iter()
        .map(|&s| (s, UdpSocket::bind("127.0.0.1:0").unwrap()))
        .collect();
    let st = stop.clone();
    let h = std::thread::spawn(move || {
        let mut seq = 0u8;
        while !st.load(Ordering::Relaxed) {
            for (sys, sock) in &socks {
                let mut b = Vec::new();
                let hdr = MavHeader {
                    system_id: u32::from(*sys),
                    component_id: COMP_ONBOARD,
                    sequence: seq,
                };
                let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: 0,
                    mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                    base_mode: MavModeFlag::empty(),
                    system_status: MavState::MAV_STATE_STANDBY,
                    mavlink_version: 3,
                });
                proto::encode(hdr, &hb, &mut b);
                let _ = sock.send_to(&b, ("127.0.0.1", hub));
            }
            seq = seq.wrapping_add(1);
            std::thread::sleep(Duration::from_millis(100));
        }
    });
    FakePeers(stop, Some(h))
}

#[test]
fn check_against_the_px4_sitl() {
    let _sitl = sitl("px4", 4000, 18600);

    // Peers missing, no flag: not ready, and the missing ones are named.
    let cfg = px4_config("px4-alone", 19000, &[]);
    let (o, text) = check(&cfg, &["--timeout", "4"]);
    assert_not_ready(&o, &text, "peers", "missing 2, 3, 4, 5");
    assert!(text.contains("NOT READY: 1 failing item"), "{text}");
    // Everything else about the FC is fine.
    assert!(
        row(&text, "FC heartbeat").1.starts_with("PX4 (QUADROTOR)"),
        "{text}"
    );
    assert_eq!(row(&text, "position").0, "ok", "{text}");
    assert_eq!(row(&text, "streams").0, "ok", "{text}");
    assert!(
        row(&text, "streams").1.starts_with("GLOBAL_POSITION_INT 4")
            || row(&text, "streams").1.starts_with("GLOBAL_POSITION_INT 5"),
        "{text}"
    );
    // The SITL config accepts its unsigned loopback link (signing.required = false): a
    // warning that says so, not a failure.
    assert_eq!(row(&text, "signing").0, "warn", "{text}");
    assert!(
        row(&text, "signing")
            .1
            .starts_with("off ([signing] key_file not set; accepted by signing.required = false)"),
        "{text}"
    );
    // The mission fence is shown: the route corridor and the ceiling.
    assert_eq!(row(&text, "fence").0, "ok", "{text}");
    assert!(
        row(&text, "fence").1.starts_with("route corridor ")
            && row(&text, "fence").1.contains("ceiling 130 m"),
        "{text}"
    );
    let (t_status, t_detail) = row(&text, "time sync");
    assert_eq!(t_status, "warn", "{text}");
    assert!(t_detail.starts_with("unknown"), "{text}");

    // The same with --allow-missing-peers: ready, the peers a warning.
    let (o, text) = check(&cfg, &["--timeout", "4", "--allow-missing-peers"]);
    assert_ready(&o, &text);
    assert_eq!(row(&text, "peers").0, "warn", "{text}");
    assert!(row(&text, "log folder").1.contains("writable"), "{text}");

    // Fake peers 2-5 talking through the SITL's radio hub: ready without the flag, and it
    // ends as soon as everything is seen.
    {
        let _p = fake_peers(18600, &[2, 3, 4, 5]);
        let t0 = Instant::now();
        let (o, text) = check(&cfg, &["--timeout", "20"]);
        assert_ready(&o, &text);
        assert!(
            row(&text, "peers").1.starts_with("heard all 4: 2, 3, 4, 5"),
            "{text}"
        );
        assert!(t0.elapsed() < Duration::from_secs(15), "{text}");
    }

    // One peer missing: not ready, that one named.
    {
        let _p = fake_peers(18600, &[2, 3, 4]);
        let (o, text) = check(&cfg, &["--timeout", "4"]);
        assert_not_ready(&o, &text, "peers", "heard 2, 3, 4; missing 5");
    }

    // A log folder that cannot be written.
    let bad_log = px4_config("px4-nolog", 19001, &[("log.dir", s("/proc/cmufc-nope"))]);
    let (o, text) = check(&bad_log, &["--timeout", "3", "--allow-missing-peers"]);
    assert_not_ready(&o, &text, "log folder", "/proc/cmufc-nope: not writable");
    assert!(text.contains("NOT READY: 1 failing item"), "{text}");

    // A wrong sysid: the FC is heard, but as another system.
    let wrong = px4_config("px4-sysid", 19002, &[("sysid", toml::Value::Integer(2))]);
    let (o, text) = check(&wrong, &["--timeout", "3", "--allow-missing-peers"]);
    assert_not_ready(
        &o,
        &text,
        "FC heartbeat",
        "heard an autopilot at system 1 component 1",
    );

    // The field config, with only the connection strings, the log folder and the key's
    // path changed, checks ready against the SITL too: the same files fly both.
    let logs = tmp("field-logs");
    let key = tmp("field-formation.key");
    let _ = std::fs::remove_file(&key);
    let k = Command::new(env!("CARGO_BIN_EXE_cmufc"))
        .args(["keygen", "--out"])
        .arg(&key)
        .output()
        .unwrap();
    assert!(k.status.success(), "{k:?}");
    let field_edits = |key_file: Option<&Path>| {
        let mut e = vec![
            ("fc.connection", s("udpin:127.0.0.1:18540")),
            ("peers.bind", s("127.0.0.1:19003")),
            (
                "peers.send_to",
                toml::Value::Array(vec![s("127.0.0.1:18600")]),
            ),
            ("peers.broadcast", toml::Value::Boolean(false)),
            ("log.dir", s(logs.to_str().unwrap())),
        ];
        if let Some(k) = key_file {
            e.push(("signing.key_file", s(k.to_str().unwrap())));
        }
        e
    };
    let field = config(
        "field-1",
        "config/field/vehicle-1.toml",
        &field_edits(Some(&key)),
    );
    let (o, text) = check(&field, &["--timeout", "4", "--allow-missing-peers"]);
    assert_ready(&o, &text);
    assert_eq!(row(&text, "signing").0, "ok", "{text}");
    // Without its key_file, the field config is not ready: an unsigned peer link is
    // refused unless the file says signing.required = false.
    let unsigned = config(
        "field-1-unsigned",
        "config/field/vehicle-1.toml",
        &field_edits(None),
    );
    let text = std::fs::read_to_string(&unsigned).unwrap();
    let mut t: toml::Table = toml::from_str(&text).unwrap();
    t.remove("signing");
    std::fs::write(&unsigned, toml::to_string(&t).unwrap()).unwrap();
    let (o, text) = check(&unsigned, &["--timeout", "3", "--allow-missing-peers"]);
    assert_not_ready(
        &o,
        &text,
        "signing",
        "cmufc keygen --out /etc/cmufc/formation.key",
    );
    assert!(text.contains("required = false"), "{text}");
}

#[test]
fn check_against_the_ardupilot_sitl() {
    let _sitl = sitl("ardupilot", 4100, 18700);
    let logs = tmp("apm-logs");
    let cfg = config(
        "apm",
        "config/sitl/paper-interference/vehicle-1.toml",
        &[
            ("fc.connection", s("tcpout:127.0.0.1:9860")),
            ("peers.bind", s("127.0.0.1:19010")),
            (
                "peers.send_to",
                toml::Value::Array(vec![s("127.0.0.1:18700")]),
            ),
            ("log.dir", s(logs.to_str().unwrap())),
        ],
    );
    // ArduPilot streams no position until asked: the check's SET_MESSAGE_INTERVAL does it.
    let (o, text) = check(&cfg, &["--timeout", "5", "--allow-missing-peers"]);
    assert_ready(&o, &text);
    assert!(
        row(&text, "FC heartbeat")
            .1
            .starts_with("ArduPilot (QUADROTOR)"),
        "{text}"
    );
    assert!(
        row(&text, "streams").1.contains("request accepted"),
        "{text}"
    );
}

#[test]
fn check_without_an_fc_is_not_ready() {
    // Nothing sends to this port.
    let logs = tmp("nofc-logs");
    let base = "config/sitl/paper-interference/vehicle-1.toml";
    let edits = |conn: &str, port: u16| {
        vec![
            ("fc.connection", s(conn)),
            ("peers.bind", s(&format!("127.0.0.1:{port}"))),
            (
                "peers.send_to",
                toml::Value::Array(vec![s("127.0.0.1:19049")]),
            ),
            ("log.dir", s(logs.to_str().unwrap())),
        ]
    };
    let cfg = config("nofc-udp", base, &edits("udpin:127.0.0.1:18590", 19020));
    let (o, text) = check(&cfg, &["--timeout", "2", "--allow-missing-peers"]);
    assert_not_ready(
        &o,
        &text,
        "FC heartbeat",
        "no HEARTBEAT from system 1 component 1",
    );
    assert!(
        row(&text, "FC heartbeat")
            .1
            .contains("nothing at all arrived"),
        "{text}"
    );
    assert_eq!(row(&text, "position").0, "--", "{text}");
    assert_eq!(row(&text, "streams").0, "--", "{text}");

    // A TCP FC that is not there: the link does not open.
    let cfg = config("nofc-tcp", base, &edits("tcpout:127.0.0.1:18591", 19021));
    let (o, text) = check(
        &cfg,
        &[
            "--timeout",
            "2",
            "--connect-timeout",
            "0.5",
            "--allow-missing-peers",
        ],
    );
    assert_not_ready(
        &o,
        &text,
        "FC link",
        "cannot open FC link tcpout:127.0.0.1:18591",
    );

    // A tcpin link with no client: the check still ends, in bounded time.
    let cfg = config("nofc-tcpin", base, &edits("tcpin:127.0.0.1:18593", 19023));
    let t0 = Instant::now();
    let (o, text) = check(&cfg, &["--timeout", "1", "--allow-missing-peers"]);
    assert_not_ready(&o, &text, "FC link", "no client connected");
    assert!(t0.elapsed() < Duration::from_secs(10), "{text}");

    // Our peer port taken by another process (a running daemon): the peer link fails.
    let _busy = UdpSocket::bind("127.0.0.1:19022").unwrap();
    let cfg = config("busy-peer", base, &edits("udpin:127.0.0.1:18592", 19022));
    let (o, text) = check(&cfg, &["--timeout", "1", "--allow-missing-peers"]);
    assert_not_ready(&o, &text, "peer link", "cmufc run` already running");
}

#[test]
fn check_a_broken_config_is_not_ready_and_names_file_line_and_key() {
    let p = tmp("broken.toml");
    let text = std::fs::read_to_string(repo().join("config/field/vehicle-1.toml")).unwrap();
    std::fs::write(&p, text.replace("control_hz = ", "control_hzz = ")).unwrap();
    let (o, out) = check(&p, &[]);
    assert_eq!(o.status.code(), Some(1), "{out}");
    let (status, detail) = row(&out, "config");
    assert_eq!(status, "FAIL", "{out}");
    assert!(detail.contains("broken.toml"), "{out}");
    assert!(out.contains("line "), "{out}");
    assert!(out.contains("control_hzz"), "{out}");
    assert_eq!(row(&out, "FC link").0, "--", "{out}");
}

/// A fake PX4 FC on UDP (the SITL personality, standing still) that streams SYSTEM_TIME
/// with `clock_offset_s` and records every frame the check sends it.
fn fake_fc_run(daemon_port: u16, clock_offset_s: f64, run: impl FnOnce()) -> Vec<MavMessage> {
    use cmufc_sitl::personality::{FcConfig, FlightController};
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_nonblocking(true).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let st = stop.clone();
    let h = std::thread::spawn(move || {
        let mut fc = FlightController::new(FcConfig::px4(1));
        let origin = cmufc_core::geo::GeoOrigin {
            lat_deg: 47.397742,
            lon_deg: 8.545594,
            alt_m: 488.0,
        };
        let (t0, mut seq, mut next, mut next_time) = (Instant::now(), 0u8, 0.0, 0.0);
        let mut got = Vec::new();
        let mut stats = DecodeStats::default();
        let mut buf = [0u8; 2048];
        let send = |m: &MavMessage, seq: &mut u8| {
            let mut b = Vec::new();
            let hdr = MavHeader {
                system_id: 1,
                component_id: COMP_AUTOPILOT,
                sequence: *seq,
            };
            *seq = seq.wrapping_add(1);
            proto::encode(hdr, m, &mut b);
            let _ = sock.send_to(&b, ("127.0.0.1", daemon_port));
        };
        while !st.load(Ordering::Relaxed) {
            let now = t0.elapsed().as_secs_f64();
            while let Ok((n, _)) = sock.recv_from(&mut buf) {
                let mut frames = Vec::new();
                proto::decode_all(&buf[..n], &mut stats, |f| frames.push(f));
                for f in frames {
                    for r in fc.handle(now, &f.header, &f.msg) {
                        send(&r, &mut seq);
                    }
                    got.push(f.msg);
                }
            }
            if now >= next {
                next += 0.01;
                for m in fc.poll(now, [0.0; 3], [0.0; 3], &origin) {
                    send(&m, &mut seq);
                }
            }
            if now >= next_time {
                next_time += 1.0;
                let unix = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .unwrap()
                    .as_secs_f64()
                    + clock_offset_s;
                let st = MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                    time_unix_usec: (unix * 1e6) as u64,
                    time_boot_ms: (now * 1000.0) as u32,
                });
                send(&st, &mut seq);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        assert!(!fc.armed(), "the check armed the vehicle");
        got
    });
    run();
    stop.store(true, Ordering::Relaxed);
    h.join().unwrap()
}

#[test]
fn check_sends_only_stream_requests_and_compares_the_fc_clock() {
    let logs = tmp("fakefc-logs");
    let cfg = config(
        "fakefc",
        "config/sitl/paper-interference/vehicle-1.toml",
        &[
            ("fc.connection", s("udpin:127.0.0.1:18595")),
            ("peers.bind", s("127.0.0.1:19030")),
            (
                "peers.send_to",
                toml::Value::Array(vec![s("127.0.0.1:19049")]),
            ),
            ("log.dir", s(logs.to_str().unwrap())),
        ],
    );
    let mut text = String::new();
    let got = fake_fc_run(18595, 0.0, || {
        let (o, t) = check(&cfg, &["--timeout", "4", "--allow-missing-peers"]);
        assert_ready(&o, &t);
        text = t;
    });
    let (status, detail) = row(&text, "time sync");
    assert_eq!(status, "ok", "{text}");
    assert!(detail.contains("SYSTEM_TIME"), "{text}");
    // Only SET_MESSAGE_INTERVAL for GLOBAL_POSITION_INT (33) and LOCAL_POSITION_NED (32)
    // at 50 Hz, and perhaps one REQUEST_MESSAGE for SYSTEM_TIME (2) if it had not arrived
    // yet: no mode change, no arming, no take-off, nothing else.
    assert_eq!(only_stream_requests(&got), [33, 32]);

    // An FC clock 5 s off: not ready, with the offset.
    let got = fake_fc_run(18595, -5.0, || {
        let (o, t) = check(&cfg, &["--timeout", "4", "--allow-missing-peers"]);
        assert_not_ready(
            &o,
            &t,
            "time sync",
            "ahead of the FC's Unix time (SYSTEM_TIME) by 5.0",
        );
    });
    assert_eq!(only_stream_requests(&got), [33, 32]);
}

/// Asserts that `got` holds only stream requests; returns the message ids whose interval
/// was set, in order, without repeats.
fn only_stream_requests(got: &[MavMessage]) -> Vec<u32> {
    assert!(!got.is_empty());
    let mut ids = Vec::new();
    for m in got {
        match m {
            MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                assert_eq!(c.param2, 20_000.0, "{c:?}");
                ids.push(c.param1 as u32);
            }
            MavMessage::COMMAND_LONG(c)
                if c.command == MavCmd::MAV_CMD_REQUEST_MESSAGE && c.param1 == 2.0 => {}
            other => panic!("the check sent {other:?} to the FC"),
        }
    }
    ids.dedup();
    ids
}

#[test]
fn field_configs_differ_only_in_sysid() {
    let load = |k: u8| {
        let p = repo().join(format!("config/field/vehicle-{k}.toml"));
        let mut t: toml::Table = toml::from_str(&std::fs::read_to_string(&p).unwrap())
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert_eq!(t.remove("sysid"), Some(toml::Value::Integer(i64::from(k))));
        t
    };
    let one = load(1);
    for k in 2..=5 {
        assert_eq!(
            load(k),
            one,
            "vehicle-{k}.toml differs from vehicle-1.toml beyond sysid"
        );
    }
    // The same mission, law and channel as the commented example (and so as the SITL).
    let ex: toml::Table = toml::from_str(
        &std::fs::read_to_string(repo().join("config/vehicle.example.toml")).unwrap(),
    )
    .unwrap();
    for k in ["mission", "law", "channel"] {
        assert_eq!(
            one.get(k),
            ex.get(k),
            "[{k}] differs from config/vehicle.example.toml"
        );
    }
    assert_eq!(
        one["fc"]["connection"].as_str(),
        Some("serial:/dev/ttyAMA0:921600")
    );
    assert_eq!(one["peers"]["broadcast"].as_bool(), Some(true));
    assert_eq!(
        one["log"]["dir"].as_str(),
        Some("/var/lib/cmufc/logs"),
        "the systemd unit's StateDirectory"
    );
}
