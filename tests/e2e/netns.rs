//! Network faults across real host boundaries (issue: reliability, item 4). Each vehicle's
//! daemon runs in its own network namespace, as on its own companion board, joined to the
//! SITL's namespace by a veth pair on a bridge. The SITL's radio hub is the impairment
//! relay between them: this kernel has no netem qdisc, so loss, delay and reordering are
//! added in user space (`cmufc sitl --radio-loss --radio-delay-ms --radio-jitter-ms`).
//!
//! Needs root (namespaces, veth, bridge) and `ip` from iproute2; without them the test says
//! so and passes without running. `.ci/run` runs as root and sets `CMUFC_REQUIRE_NETNS`, so
//! there a test that cannot run fails.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Namespaces, links and processes of one run; torn down on drop.
struct Net {
    tag: String,
    vehicles: usize,
    procs: Vec<Child>,
}

fn ip(args: &[&str]) -> Result<(), String> {
    let o = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip: {e}"))?;
    if o.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&o.stderr).trim()
        ))
    }
}

impl Net {
    fn hub(&self) -> String {
        format!("{}h", self.tag)
    }
    fn ns(&self, k: usize) -> String {
        format!("{}v{k}", self.tag)
    }

    /// Hub namespace with bridge 10.77.0.1/24; vehicle k in its own namespace at
    /// 10.77.0.(10+k), on a veth pair whose other end is on the bridge.
    fn up(tag: &str, vehicles: usize) -> Result<Self, String> {
        let n = Net {
            tag: tag.to_string(),
            vehicles,
            procs: Vec::new(),
        };
        let hub = n.hub();
        ip(&["netns", "add", &hub])?;
        ip(&["-n", &hub, "link", "set", "lo", "up"])?;
        ip(&["-n", &hub, "link", "add", "br0", "type", "bridge"])?;
        ip(&["-n", &hub, "addr", "add", "10.77.0.1/24", "dev", "br0"])?;
        ip(&["-n", &hub, "link", "set", "br0", "up"])?;
        for k in 1..=vehicles {
            let ns = n.ns(k);
            let (a, b) = (format!("{tag}a{k}"), format!("{tag}b{k}"));
            ip(&["netns", "add", &ns])?;
            ip(&["-n", &ns, "link", "set", "lo", "up"])?;
            ip(&["link", "add", &a, "type", "veth", "peer", "name", &b])?;
            ip(&["link", "set", &a, "netns", &ns])?;
            ip(&["link", "set", &b, "netns", &hub])?;
            ip(&["-n", &hub, "link", "set", &b, "master", "br0"])?;
            ip(&["-n", &hub, "link", "set", &b, "up"])?;
            let addr = format!("10.77.0.{}/24", 10 + k);
            ip(&["-n", &ns, "addr", "add", &addr, "dev", &a])?;
            ip(&["-n", &ns, "link", "set", &a, "up"])?;
        }
        Ok(n)
    }

    fn spawn(&mut self, ns: &str, args: &[&std::ffi::OsStr], log: &Path) -> usize {
        let child = Command::new("ip")
            .args(["netns", "exec", ns])
            .arg(env!("CARGO_BIN_EXE_cmufc"))
            .args(args)
            .env("RUST_LOG", "info")
            .stdout(std::fs::File::create(log.with_extension("out")).unwrap())
            .stderr(std::fs::File::create(log).unwrap())
            .stdin(Stdio::null())
            .spawn()
            .unwrap();
        self.procs.push(child);
        self.procs.len() - 1
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        for p in &mut self.procs {
            let _ = p.kill();
            let _ = p.wait();
        }
        for k in 1..=self.vehicles {
            let _ = ip(&["netns", "del", &self.ns(k)]);
        }
        let _ = ip(&["netns", "del", &self.hub()]);
    }
}

fn can_run(tag: &str) -> Result<(), String> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Err("not root".into());
    }
    let probe = format!("{tag}probe{}", std::process::id());
    ip(&["netns", "add", &probe])?;
    ip(&["netns", "del", &probe])
}

/// The field files' SITL copies (config/sitl/field-5), with the links moved onto the
/// namespaces: the FC over `udpout` to the SITL's address (the daemon speaks first), the
/// peer link unicast to the radio hub, the log in `out`.
fn configs(dir: &Path, out: &Path) -> Vec<PathBuf> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sitl/field-5");
    // The copies sign, as the field files do: one formation key, made as deploy.md says.
    let key = dir.join("formation.key");
    let o = Command::new(env!("CARGO_BIN_EXE_cmufc"))
        .args(["keygen", "--out"])
        .arg(&key)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    (1..=5)
        .map(|k| {
            let t = std::fs::read_to_string(src.join(format!("vehicle-{k}.toml"))).unwrap();
            let t = t
                .replace(
                    &format!("connection = \"udpin:127.0.0.1:{}\"", 14539 + k),
                    &format!("connection = \"udpout:10.77.0.1:{}\"", 14579 + k),
                )
                .replace(
                    &format!("bind = \"127.0.0.1:{}\"", 14999 + k),
                    &format!("bind = \"10.77.0.{}:{}\"", 10 + k, 14999 + k),
                )
                .replace(
                    "send_to = [\"127.0.0.1:14600\"]",
                    "send_to = [\"10.77.0.1:14600\"]",
                )
                .replace("broadcast = true", "broadcast = false")
                .replace(
                    "dir = \"logs\"",
                    &format!("dir = {:?}", out.display().to_string()),
                )
                .replace(
                    "key_file = \"formation.key\"",
                    &format!("key_file = {:?}", key.display().to_string()),
                );
            assert!(
                t.contains("udpout:10.77.0.1")
                    && t.contains("10.77.0.1:14600")
                    && t.contains(&key.display().to_string()),
                "{t}"
            );
            let p = dir.join(format!("vehicle-{k}.toml"));
            std::fs::write(&p, t).unwrap();
            p
        })
        .collect()
}

/// A run: the namespaces, the SITL (index 0 of `procs`) with `extra` arguments in the hub
/// namespace, and the five daemons; returns the network, the run folder and when it began.
fn start(name: &str, tag: &str, extra: &[&str]) -> Option<(Net, PathBuf, Instant)> {
    if let Err(why) = can_run(tag) {
        // .ci/run sets CMUFC_REQUIRE_NETNS: there, not running is a failure.
        assert!(
            std::env::var_os("CMUFC_REQUIRE_NETNS").is_none(),
            "netns fault test {name} cannot run: {why}"
        );
        eprintln!(
            "SKIPPED netns fault test {name}: {why} (needs root and ip netns; .ci/run runs it)"
        );
        return None;
    }
    let tmp = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&tmp);
    let cfg_dir = tmp.join("field-5");
    std::fs::create_dir_all(&cfg_dir).unwrap();
    let out = tmp.join("run");
    std::fs::create_dir_all(&out).unwrap();
    let cfgs = configs(&cfg_dir, &out);
    let mut net = Net::up(&format!("{tag}{}", std::process::id() % 100_000), 5).unwrap();
    let hub = net.hub();
    let sitl_log = out.join("sitl.log");
    let mut sitl_args: Vec<std::ffi::OsString> = vec![
        "sitl".into(),
        "--configs".into(),
        cfg_dir.clone().into(),
        "--pilot".into(),
        "--speedup".into(),
        crate::SPEEDUP.to_string().into(),
        "--out".into(),
        out.clone().into(),
    ];
    sitl_args.extend(extra.iter().map(|&e| e.into()));
    let args: Vec<&std::ffi::OsStr> = sitl_args.iter().map(|a| a.as_os_str()).collect();
    net.spawn(&hub, &args, &sitl_log);
    // Wait for its "ready".
    let t0 = Instant::now();
    while !std::fs::read_to_string(sitl_log.with_extension("out"))
        .unwrap_or_default()
        .contains("ready")
    {
        assert!(t0.elapsed() < Duration::from_secs(30), "SITL did not start");
        std::thread::sleep(Duration::from_millis(100));
    }
    for (k, c) in cfgs.iter().enumerate() {
        let ns = net.ns(k + 1);
        let log = out.join(format!("vehicle-{}.log", k + 1));
        let args: Vec<&std::ffi::OsStr> = vec!["run".as_ref(), "--config".as_ref(), c.as_os_str()];
        net.spawn(&ns, &args, &log);
    }
    Some((net, out, t0))
}

/// Waits for the SITL to end; returns its summary and the daemons' logs.
fn finish(net: &mut Net, out: &Path, t0: Instant) -> (serde_json::Value, Vec<String>) {
    let status = loop {
        if let Some(s) = net.procs[0].try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "the flight did not end in 300 s"
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    let logs: Vec<String> = (1..=5)
        .map(|k| std::fs::read_to_string(out.join(format!("vehicle-{k}.log"))).unwrap_or_default())
        .collect();
    assert!(status.success(), "sitl: {status}\n{}", logs.join("\n---\n"));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    (s, logs)
}

#[test]
fn formation_flies_paper_interference_across_namespaces_with_20_percent_loss_and_100_ms_delay() {
    let _cpu = crate::cpu(1);
    let extra = [
        "--radio-loss",
        "0.2",
        "--radio-delay-ms",
        "100",
        "--radio-jitter-ms",
        "50",
    ];
    let Some((mut net, out, t0)) = start("netns-impaired", "cm", &extra) else {
        return;
    };
    // The vehicle in namespace 5 cannot reach the one in namespace 1 except through the
    // hub: the namespaces really are separate hosts.
    let own = Command::new("ip")
        .args(["-n", &net.ns(5), "-4", "addr", "show"])
        .output()
        .unwrap();
    let own = String::from_utf8_lossy(&own.stdout);
    assert!(
        own.contains("10.77.0.15") && !own.contains("10.77.0.11"),
        "{own}"
    );

    // The SITL ends when every vehicle has arrived (or at its time limit).
    let (s, logs) = finish(&mut net, &out, t0);
    let logs = logs.join("\n---\n");
    eprintln!("netns run: {s:#}");
    assert_eq!(s["reached_target"], true, "{s:#}\n{logs}");
    assert_eq!(s["uav_distance_violations"], 0, "{s:#}");
    assert_eq!(s["obstacle_clearance_violations"], 0, "{s:#}");
    // The impairment really took its share: at least 20% of the frames were lost.
    let sent = s["radio_frames_sent"].as_f64().unwrap();
    let delivered = s["radio_frames_delivered"].as_f64().unwrap();
    assert!(delivered <= 0.8 * sent + 1.0, "{s:#}");
    assert!(logs.matches("target reached").count() >= 5, "{logs}");
}

/// Waits for the SITL's "airborne" line, then `sim_s` simulated seconds more (at `SPEEDUP`).
fn after_airborne(out: &Path, t0: Instant, sim_s: f64) {
    let stdout = out.join("sitl.out");
    while !std::fs::read_to_string(&stdout)
        .unwrap_or_default()
        .contains("airborne at")
    {
        assert!(t0.elapsed() < Duration::from_secs(120), "never airborne");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_secs_f64(sim_s / crate::SPEEDUP));
}

/// Waits until vehicle `k`'s daemon log contains `needle`.
fn wait_log(out: &Path, k: usize, needle: &str, t0: Instant) {
    let log = out.join(format!("vehicle-{k}.log"));
    while !std::fs::read_to_string(&log)
        .unwrap_or_default()
        .contains(needle)
    {
        assert!(
            t0.elapsed() < Duration::from_secs(200),
            "vehicle {k} never logged {needle:?}: {}",
            std::fs::read_to_string(&log).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn a_cut_link_and_a_killed_daemon_give_the_documented_behaviour() {
    let _cpu = crate::cpu(1);
    // Stop at 300 s: vehicles 4 and 5 never arrive (the others arrive at about 245 s).
    let Some((mut net, out, t0)) = start("netns-faults", "ck", &["--duration-s", "300"]) else {
        return;
    };
    // 15 s into the flight, vehicle 5's companion loses its network (both links: its FC
    // and the radio) until its daemon has declared the FC lost (3 s without an FC
    // HEARTBEAT; waiting on the log, not a wall-clock time, keeps the cut longer than the
    // timeout on a loaded machine, where simulated time runs slow). Its daemon stops
    // commanding (own position stale), PX4's offboard loss (1 s) holds the vehicle, and
    // FcLost is final once armed: when the link is back the daemon does not command
    // again. Its companion HEARTBEAT says STANDBY, so the others repair around it and do
    // not wait for it.
    after_airborne(&out, t0, 15.0);
    // "Airborne" is every vehicle above 0.8 H; on a loaded machine 15 s of SITL time can be
    // too few for vehicle 5 to finish its climb, and the cut must find it flying.
    wait_log(&out, 5, "Climb -> Flying", t0);
    let a5 = format!("{}a5", net.tag);
    ip(&["-n", &net.ns(5), "link", "set", &a5, "down"]).unwrap();
    wait_log(&out, 5, "Flying -> FcLost", t0);
    ip(&["-n", &net.ns(5), "link", "set", &a5, "up"]).unwrap();
    // Once the others have repaired around vehicle 5, vehicle 4's daemon is killed
    // (SIGKILL) and not restarted: PX4 holds the vehicle after 1 s; the three left (a
    // majority) repair again and fly on.
    for k in 1..=3 {
        wait_log(&out, k, "lost [5]", t0);
    }
    let _ = net.procs[4].kill();
    let (s, logs) = finish(&mut net, &out, t0);
    eprintln!("netns faults: {s:#}");
    let all = logs.join("\n---\n");
    assert!(
        logs[4].contains("Flying -> FcLost"),
        "vehicle 5: {}",
        logs[4]
    );
    assert!(logs[4].contains("FcLost stays"), "vehicle 5: {}", logs[4]);
    assert!(
        !logs[4].contains("requesting OFFBOARD\n")
            || logs[4].matches("requesting OFFBOARD").count() == 1,
        "{}",
        logs[4]
    );
    for (k, log) in logs.iter().enumerate().take(3) {
        let id = k + 1;
        assert!(log.contains("lost [5]"), "vehicle {id}: {log}");
        assert!(log.contains("lost [4, 5]"), "vehicle {id}: {log}");
        // When its link returns, vehicle 5's daemon may send a few frames from before it
        // notices the FC was gone, and be counted back for a moment; it ends repaired around.
        let last = log
            .lines()
            .rev()
            .find(|l| l.contains("repair epoch"))
            .unwrap_or("");
        assert!(last.contains("lost [4, 5]"), "vehicle {id}: {log}");
        assert!(log.contains("target reached"), "vehicle {id}: {all}");
    }
    assert_eq!(s["uav_distance_violations"], 0, "{s:#}");
    assert_eq!(s["obstacle_clearance_violations"], 0, "{s:#}");
}
