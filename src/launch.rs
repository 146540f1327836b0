//! `cmufc launch`: the whole formation, one OS process per vehicle, like ArduPilot's
//! `sim_vehicle.py`. It writes one daemon config per vehicle from the scenario, starts
//! `cmufc sitl` and one `cmufc run` per vehicle, waits for the mission to end, stops
//! everything, and leaves `DIR/summary.json` (the SITL's observations) and the logs.
//!
//! With `--configs DIR` the daemons run the vehicles' own config files instead (the field
//! files with the SITL's connection strings, `config/sitl/field-5/`), and the SITL takes its
//! world from them ([`crate::fleet`]). Launch runs copies in `OUT/<folder name>/` that differ
//! from the files only in the log folder (OUT) and, with `--port-offset`, every port of
//! `fc.connection` and `[peers]`. `--pilot` gives every vehicle a simulated safety pilot,
//! who arms when its daemon asks (the field files have `fc.auto_arm = false`).
//!
//! Signing: the generated configs leave the loopback peer link unsigned (with
//! `signing.required = false`). `--sign` signs every peer link instead: launch makes a
//! formation key (`OUT/formation.key`, as `cmufc keygen` does) and points every daemon's
//! `[signing] key_file` at it. With `--configs`, a copy whose file signs (`key_file` set,
//! like the field files) gets that run key too, so the field files fly as they are.

use crate::config::{
    Action, DaemonConfig, Failsafe, FcConfig, InterfererConfig, MissionConfig, ObstacleConfig,
    PeerConfig, Rates, SigningSection, Timeouts,
};
use crate::fleet::{Fleet, launch_copy};
use crate::sitlcmd::{AutopilotArg, fc_connection};
use anyhow::Context;
use cmufc_core::mission::Controller;
use cmufc_core::swarm_id::SwarmId;
use cmufc_sitl::scenario::Scenario;
use std::io::{BufRead, BufReader};
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

/// Arguments of `cmufc launch`.
#[derive(clap::Args, Debug)]
#[group(skip)]
#[command(group(clap::ArgGroup::new("world").required(true).args(["scenario", "configs"])))]
pub struct LaunchArgs {
    /// Scenario file (or --configs).
    pub scenario: Option<PathBuf>,
    /// A folder of per-vehicle daemon configs to fly instead of a scenario (e.g.
    /// config/sitl/field-5: the field files with the SITL's connection strings); the SITL's
    /// world is their [mission].
    #[arg(long, value_name = "DIR")]
    pub configs: Option<PathBuf>,
    /// Simulate each vehicle's safety pilot, who arms (and selects OFFBOARD/GUIDED) when its
    /// daemon asks: needed for configs with fc.auto_arm = false, like the field files.
    #[arg(long)]
    pub pilot: bool,
    /// Autopilot personality of the SITL vehicles.
    #[arg(long, value_enum, default_value_t = AutopilotArg::Px4)]
    pub autopilot: AutopilotArg,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    pub speedup: f64,
    /// Seed (default: the scenario's; with --configs 0, for the radio's losses).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output folder (default runs/<scenario or folder name>-launch-<autopilot>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Offset added to every port, to run several launches side by side (with --configs,
    /// to every port of the configs' fc.connection and [peers] as well).
    #[arg(long, default_value_t = 0)]
    pub port_offset: u16,
    /// ArduPilot's EKF delay before arming is allowed, simulated seconds (`cmufc sitl
    /// --ekf-delay-s`).
    #[arg(long, default_value_t = 5.0)]
    pub ekf_delay_s: f64,
    /// Sign every peer link (MAVLink 2 signing): launch makes a formation key in the
    /// output folder (formation.key) and gives it to every daemon.
    #[arg(long)]
    pub sign: bool,
    /// GCS address the SITL's vehicles stream to (default the SITL's, 127.0.0.1:14550,
    /// where QGroundControl and MAVProxy listen).
    #[arg(long)]
    pub gcs: Option<SocketAddr>,
    /// What the daemons are told of the world's interferers (default: the scenario's
    /// [sim] interference); `sensed` has them locate the unknown ones from their radios'
    /// link reports.
    #[arg(long, value_enum, conflicts_with = "configs")]
    pub interference: Option<crate::sweep::InterferenceArg>,
}

/// Port where vehicle 0's daemon reads its radio's link reports in a scenario launch
/// (`[peers] radio_report_bind`); vehicle k's is this + k, plus `--port-offset`. Clear of
/// the other families (FC 14540+k, SITL 14580+k, hub 14600, peers 15000+k, GCS 18570+k) up
/// to 250 vehicles, and of the offsets the tests/e2e launches use.
pub const REPORT_PORT: u16 = 16800;

/// The run's formation key: a new one at `OUT/formation.key` (mode 0600), replacing the
/// key of an earlier run there. Returns its absolute path.
fn run_key(out: &Path) -> anyhow::Result<PathBuf> {
    let path = std::path::absolute(out.join("formation.key"))?;
    let key = crate::keys::write_new_key(&path, true)?;
    println!(
        "  signing: formation key {} (id {})",
        path.display(),
        key.key_id()
    );
    Ok(path)
}

/// Per-vehicle daemon configs for the SITL, from the scenario.
pub fn sitl_configs(
    sc: &Scenario,
    path: &Path,
    seed: u64,
    ap: AutopilotArg,
    port_offset: u16,
    log_dir: &Path,
) -> anyhow::Result<Vec<DaemonConfig>> {
    let r = sc.resolve(seed, Controller::Cmufc, path)?;
    let m = &r.mission;
    let lo = IpAddr::V4(Ipv4Addr::LOCALHOST);
    let radio = SocketAddr::new(lo, 14600 + port_offset);
    Ok((0..m.uavs)
        .map(|k| DaemonConfig {
            sysid: r.ids[k].sysid(),
            bank: r.ids[k].bank(),
            fc: FcConfig {
                connection: fc_connection(ap, lo, k, port_offset),
                auto_arm: true,
            },
            peers: PeerConfig {
                bind: SocketAddr::new(lo, 15000 + port_offset + k as u16),
                send_to: vec![radio],
                broadcast: false,
                radio_report_bind: Some(SocketAddr::new(lo, REPORT_PORT + port_offset + k as u16)),
            },
            mission: MissionConfig {
                origin: m.origin,
                vehicles: r.ids.clone(),
                shape: m.shape,
                topology: m.topology,
                spacing_m: m.spacing_m,
                min_spacing_m: m.min_spacing_m,
                altitude_m: m.altitude_m,
                start: [m.start.x, m.start.y],
                target: [m.target.x, m.target.y],
                arrival_radius_m: m.arrival_radius_m,
                controller: m.controller,
                obstacles: m
                    .obstacles
                    .iter()
                    .map(|o| ObstacleConfig {
                        north_m: o.center.x,
                        east_m: o.center.y,
                        radius_m: o.radius,
                    })
                    .collect(),
                interferers: m
                    .interferers
                    .iter()
                    .map(|i| InterfererConfig {
                        north_m: i.pos.x,
                        east_m: i.pos.y,
                        power_dbm: i.power_dbm,
                    })
                    .collect(),
                homes: m.homes.iter().map(|h| [h.x, h.y]).collect(),
                sense_interference: m.sense_interference,
            },
            rates: Rates::default(),
            timeouts: Timeouts::default(),
            failsafe: Failsafe {
                all_peers_lost: Action::Hold,
                mission_end: Action::Hold,
            },
            log: crate::config::LogConfig {
                enabled: true,
                dir: log_dir.to_path_buf(),
                max_file_mb: 64.0,
            },
            fence: Default::default(),
            // Loopback: unsigned unless `--sign`, and said so.
            signing: SigningSection {
                required: false,
                ..SigningSection::default()
            },
            law: m.law.clone(),
            channel: m.channel.clone(),
        })
        .collect())
}

struct Children(Vec<(String, Child)>);
impl Drop for Children {
    fn drop(&mut self) {
        for (_, c) in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn terminate(c: &mut Child) {
    // SIGTERM for a clean stop, then wait up to 3 s.
    let _ = Command::new("kill")
        .arg("-TERM")
        .arg(c.id().to_string())
        .status();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(3) {
        if let Ok(Some(_)) = c.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = c.kill();
    let _ = c.wait();
}

/// What to start: the SITL's arguments and one daemon config file per vehicle.
struct Plan {
    /// The run folder.
    out: PathBuf,
    /// `cmufc sitl` arguments, after `sitl`.
    sitl: Vec<std::ffi::OsString>,
    /// (vehicle id, config file) of each daemon.
    daemons: Vec<(SwarmId, PathBuf)>,
}

fn apname(a: AutopilotArg) -> &'static str {
    match a {
        AutopilotArg::Px4 => "px4",
        AutopilotArg::Ardupilot => "ardupilot",
    }
}

/// A `daemon <id> down|up at ...` line of the SITL: (vehicle id, up).
fn daemon_fault(line: &str) -> Option<(SwarmId, bool)> {
    let mut w = line.strip_prefix("daemon ")?.split_whitespace();
    let id = SwarmId::try_from(w.next()?.parse::<u16>().ok()?).ok()?;
    match w.next()? {
        "down" => Some((id, false)),
        "up" => Some((id, true)),
        _ => None,
    }
}

/// The SITL arguments both kinds of launch share.
fn common_sitl_args(a: &LaunchArgs, out: &Path) -> Vec<std::ffi::OsString> {
    let mut v: Vec<std::ffi::OsString> = vec![
        "--autopilot".into(),
        apname(a.autopilot).into(),
        "--speedup".into(),
        a.speedup.to_string().into(),
        "--port-offset".into(),
        a.port_offset.to_string().into(),
        "--ekf-delay-s".into(),
        a.ekf_delay_s.to_string().into(),
        "--out".into(),
        out.into(),
    ];
    if a.pilot {
        v.push("--pilot".into());
    }
    if let Some(g) = a.gcs {
        v.push("--gcs".into());
        v.push(g.to_string().into());
    }
    v
}

/// A scenario launch: configs generated by [`sitl_configs`], in OUT.
fn scenario_plan(a: &LaunchArgs, path: &Path) -> anyhow::Result<Plan> {
    let mut sc = Scenario::load(path)?;
    if let Some(k) = a.interference {
        sc.sim.interference = k.into();
    }
    let seed = a.seed.unwrap_or(sc.seed);
    let out = a.out.clone().unwrap_or_else(|| {
        PathBuf::from(format!(
            "runs/{}{}-launch-{}",
            sc.name,
            crate::sweep::knowledge_suffix(sc.sim.interference),
            apname(a.autopilot)
        ))
    });
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let mut cfgs = sitl_configs(&sc, path, seed, a.autopilot, a.port_offset, &out)?;
    if a.sign {
        let key = run_key(&out)?;
        for c in &mut cfgs {
            c.signing = SigningSection {
                key_file: Some(key.clone()),
                ..SigningSection::default()
            };
        }
    }
    let mut sitl: Vec<std::ffi::OsString> = vec![path.into()];
    sitl.extend(common_sitl_args(a, &out));
    sitl.extend([
        "--seed".into(),
        seed.to_string().into(),
        "--radio-port".into(),
        (14600 + a.port_offset).to_string().into(),
        "--report-port".into(),
        (REPORT_PORT + a.port_offset).to_string().into(),
        "--interference".into(),
        sc.sim.interference.name().into(),
    ]);
    let mut daemons = Vec::new();
    for c in &cfgs {
        let cpath = out.join(format!("vehicle-{}.toml", c.id()));
        std::fs::write(&cpath, toml::to_string_pretty(c)?)?;
        daemons.push((c.id(), cpath));
    }
    Ok(Plan { out, sitl, daemons })
}

/// A launch of the configs in `dir`: copies in OUT/<folder name> with the log in OUT and
/// the ports moved by `--port-offset`; the SITL serves those copies.
fn configs_plan(a: &LaunchArgs, dir: &Path) -> anyhow::Result<Plan> {
    let fleet = Fleet::load(dir)?;
    let name = fleet.scenario(None).name;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/{name}-launch-{}", apname(a.autopilot))));
    // Named as the source folder, so that the SITL names the run after it too.
    let copies = out.join(&name);
    std::fs::create_dir_all(&copies).with_context(|| format!("creating {}", copies.display()))?;
    // Only this run's copies: the SITL reads every .toml in the folder.
    for e in std::fs::read_dir(&copies)?.filter_map(Result::ok) {
        if e.path().extension().is_some_and(|x| x == "toml") {
            std::fs::remove_file(e.path())?;
        }
    }
    let log_dir = std::path::absolute(&out)?;
    // A run key when asked for, or when a file signs (the field files point at
    // /etc/cmufc/formation.key, which a SITL machine does not have).
    let signs = fleet
        .members
        .iter()
        .any(|m| m.cfg.signing.key_file.is_some());
    let key = if a.sign || signs {
        Some(run_key(&out)?)
    } else {
        None
    };
    let mut daemons = Vec::new();
    for m in &fleet.members {
        let mut c = launch_copy(m, a.port_offset, &log_dir)?;
        if let Some(k) = &key
            && (a.sign || c.signing.key_file.is_some())
        {
            c.signing.key_file = Some(k.clone());
        }
        // As the daemon does on a loopback peer link: said, not refused.
        if let Some(why) = c.signing.refusal() {
            println!(
                "warning: {}: {why}; or launch with --sign, which signs with a key of its own",
                m.path.display()
            );
        }
        if !c.fc.auto_arm && !a.pilot {
            println!(
                "warning: {} has fc.auto_arm = false and there is no --pilot: nobody will arm vehicle {} (arm it from a GCS)",
                m.path.display(),
                c.id()
            );
        }
        let file = m.path.file_name().map_or_else(
            || format!("vehicle-{}.toml", c.id()).into(),
            |f| f.to_os_string(),
        );
        let cpath = copies.join(file);
        let head = format!(
            "# {}, as `cmufc launch --configs` ran it: [log] dir is the run folder{}{}.\n",
            m.path.display(),
            match a.port_offset {
                0 => String::new(),
                n => format!(", and every port of fc.connection and [peers] is {n} higher"),
            },
            match &key {
                Some(k) if c.signing.key_file.as_ref() == Some(k) => {
                    format!(
                        ", and [signing] key_file is this run's key, {}",
                        k.display()
                    )
                }
                _ => String::new(),
            }
        );
        std::fs::write(&cpath, head + &toml::to_string_pretty(&c)?)?;
        daemons.push((c.id(), cpath));
    }
    let mut sitl: Vec<std::ffi::OsString> = vec!["--configs".into(), copies.into()];
    sitl.extend(common_sitl_args(a, &out));
    if let Some(seed) = a.seed {
        sitl.extend(["--seed".into(), seed.to_string().into()]);
    }
    Ok(Plan { out, sitl, daemons })
}

/// Starts `cmufc run --config cpath` with its log in OUT/vehicle-<id>.log (appended to
/// when `append`: a restarted daemon).
fn spawn_daemon(
    exe: &Path,
    out: &Path,
    id: SwarmId,
    cpath: &Path,
    append: bool,
) -> anyhow::Result<Child> {
    let path = out.join(format!("vehicle-{id}.log"));
    let log = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .append(append)
        .truncate(!append)
        .open(&path)
        .with_context(|| format!("opening {}", path.display()))?;
    Command::new(exe)
        .arg("run")
        .arg("--config")
        .arg(cpath)
        .env(
            "RUST_LOG",
            std::env::var("RUST_LOG").unwrap_or_else(|_| "info".into()),
        )
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .context("starting cmufc run")
}

/// Runs `cmufc launch`.
pub fn run_cmd(a: LaunchArgs) -> anyhow::Result<ExitCode> {
    let plan = match (&a.scenario, &a.configs) {
        (Some(path), None) => scenario_plan(&a, path)?,
        (None, Some(dir)) => configs_plan(&a, dir)?,
        _ => anyhow::bail!("give a scenario file or --configs DIR"),
    };
    let Plan { out, sitl, daemons } = plan;
    let exe = std::env::current_exe()?;
    let mut children = Children(Vec::new());

    let mut sitl = Command::new(&exe)
        .arg("sitl")
        .args(&sitl)
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(out.join("sitl.log"))?)
        .spawn()
        .context("starting cmufc sitl")?;
    let stdout = sitl.stdout.take().context("sitl stdout")?;
    let mut lines = BufReader::new(stdout).lines();
    let mut banner = Vec::new();
    for l in lines.by_ref() {
        let l = l?;
        let ready = l.trim() == "ready";
        banner.push(l);
        if ready {
            break;
        }
    }
    for l in &banner {
        println!("{l}");
    }
    anyhow::ensure!(
        banner.last().is_some_and(|l| l == "ready"),
        "cmufc sitl did not start; see {}",
        out.join("sitl.log").display()
    );
    children.0.push(("sitl".into(), sitl));

    for (id, cpath) in &daemons {
        let child = spawn_daemon(&exe, &out, *id, cpath, false)?;
        println!("  daemon {id} started: {}", cpath.display());
        children.0.push((format!("daemon {id}"), child));
    }

    // The SITL ends the mission (all arrived, or its time limit): relay its table. It
    // times the daemon_restart and companion_dead faults on its own clock, which slows
    // down on a loaded machine: on its `daemon <id> down` line the daemon is killed
    // (SIGKILL, a crash), and on `daemon <id> up` started afresh, as systemd would.
    for l in lines {
        let l = l?;
        println!("{l}");
        let Some((id, up)) = daemon_fault(&l) else {
            continue;
        };
        let Some(k) = daemons.iter().position(|d| d.0 == id) else {
            continue;
        };
        let c = &mut children.0[k + 1].1;
        if up {
            *c = spawn_daemon(&exe, &out, id, &daemons[k].1, true)?;
            println!("  daemon {id} restarted");
        } else {
            let _ = c.kill();
            let _ = c.wait();
            println!("  daemon {id} killed");
        }
    }
    let status = children.0[0].1.wait()?;
    for (_, c) in children.0.iter_mut().skip(1) {
        terminate(c);
    }
    children.0.clear();
    anyhow::ensure!(
        status.success(),
        "cmufc sitl failed ({status}); see {}",
        out.join("sitl.log").display()
    );
    println!("logs in {}/ (sitl.log, vehicle-<id>.log)", out.display());
    Ok(ExitCode::SUCCESS)
}
