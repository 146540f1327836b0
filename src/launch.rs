//! `cmufc launch`: the whole formation, one OS process per vehicle, like ArduPilot's
//! `sim_vehicle.py`. It writes one daemon config per vehicle from the scenario, starts
//! `cmufc sitl` and one `cmufc run` per vehicle, waits for the mission to end, stops
//! everything, and leaves `DIR/summary.json` (the SITL's observations) and the logs.

use crate::config::{
    Action, DaemonConfig, Failsafe, FcConfig, InterfererConfig, MissionConfig, ObstacleConfig,
    PeerConfig, Rates, Timeouts,
};
use crate::sitlcmd::{AutopilotArg, fc_connection};
use anyhow::Context;
use cmufc_core::mission::Controller;
use cmufc_sitl::scenario::Scenario;
use std::io::{BufRead, BufReader};
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

/// Arguments of `cmufc launch`.
#[derive(clap::Args, Debug)]
pub struct LaunchArgs {
    /// Scenario file.
    pub scenario: PathBuf,
    /// Autopilot personality of the SITL vehicles.
    #[arg(long, value_enum, default_value_t = AutopilotArg::Px4)]
    pub autopilot: AutopilotArg,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    pub speedup: f64,
    /// Seed (default: the scenario's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output folder (default runs/<scenario>-launch-<autopilot>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Offset added to every port, to run several launches side by side.
    #[arg(long, default_value_t = 0)]
    pub port_offset: u16,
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
            sysid: r.sysids[k],
            fc: FcConfig {
                connection: fc_connection(ap, lo, k, port_offset),
                auto_arm: true,
            },
            peers: PeerConfig {
                bind: SocketAddr::new(lo, 15000 + port_offset + k as u16),
                send_to: vec![radio],
                broadcast: false,
            },
            mission: MissionConfig {
                origin: m.origin,
                vehicles: r.sysids.clone(),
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

/// Runs `cmufc launch`.
pub fn run_cmd(a: LaunchArgs) -> anyhow::Result<ExitCode> {
    let sc = Scenario::load(&a.scenario)?;
    let seed = a.seed.unwrap_or(sc.seed);
    let apname = match a.autopilot {
        AutopilotArg::Px4 => "px4",
        AutopilotArg::Ardupilot => "ardupilot",
    };
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/{}-launch-{apname}", sc.name)));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let cfgs = sitl_configs(&sc, &a.scenario, seed, a.autopilot, a.port_offset, &out)?;
    let exe = std::env::current_exe()?;
    let mut children = Children(Vec::new());

    let mut sitl = Command::new(&exe)
        .arg("sitl")
        .arg(&a.scenario)
        .args([
            "--autopilot",
            apname,
            "--speedup",
            &a.speedup.to_string(),
            "--seed",
            &seed.to_string(),
        ])
        .args([
            "--port-offset",
            &a.port_offset.to_string(),
            "--radio-port",
            &(14600 + a.port_offset).to_string(),
        ])
        .arg("--out")
        .arg(&out)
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

    for c in &cfgs {
        let cpath = out.join(format!("vehicle-{}.toml", c.sysid));
        std::fs::write(&cpath, toml::to_string_pretty(c)?)?;
        let log = std::fs::File::create(out.join(format!("vehicle-{}.log", c.sysid)))?;
        let child = Command::new(&exe)
            .arg("run")
            .arg("--config")
            .arg(&cpath)
            .env(
                "RUST_LOG",
                std::env::var("RUST_LOG").unwrap_or_else(|_| "info".into()),
            )
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .context("starting cmufc run")?;
        println!("  daemon {} started: {}", c.sysid, cpath.display());
        children.0.push((format!("daemon {}", c.sysid), child));
    }

    // The SITL ends the mission (all arrived, or its time limit): relay its table.
    let mut rest = Vec::new();
    for l in lines {
        let l = l?;
        println!("{l}");
        rest.push(l);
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
