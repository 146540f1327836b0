//! `cmufc`: connectivity-maintenance UAV formation control.
//!
//! The binary is thin: it parses the command line and hands over to a subcommand module of
//! the `cmufc` library (src/lib.rs).

use clap::{Parser, Subcommand};
use cmufc::{
    check, config, daemon, init_tracing, keys, launch, link, radio_iw, replay, review, simcmd,
    sitlcmd, sweep,
};
use std::process::ExitCode;

/// `cmufc --version`: the crate version and the git revision it was built from (build.rs).
const VERSION: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (git ",
    env!("CMUFC_GIT_REV"),
    ")"
);

#[derive(Parser)]
#[command(
    name = "cmufc",
    version = VERSION,
    about = "Connectivity-maintenance UAV formation control (CMUFC): daemon, SITL and review tools",
    long_about = None
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a scenario in the fast lockstep simulator and write summary, trace and plots.
    #[command(
        after_help = "Examples:\n  cmufc sim\n  cmufc sim config/scenarios/paper-interference.toml --controller apf\n  cmufc sim config/scenarios/paper-complex.toml --seed 42 --out runs/pc42"
    )]
    Sim(simcmd::SimArgs),
    /// Monte Carlo sweep: run a scenario over seeds S..S+N in parallel, write sweep.json.
    #[command(
        after_help = "Each seed resolves the scenario's random ranges (obstacles, interferers and their power, start jitter). A run succeeds when it reaches the target with no l_min violation and no disconnection longer than 20 s. sweep.json depends only on the seeds, not on --jobs.\n\nExamples:\n  cmufc sweep config/scenarios/paper-complex.toml --runs 100\n  cmufc sweep config/scenarios/paper-interference.toml --runs 20 --seed 100 --controller apf --jobs 1\n  cmufc sweep config/scenarios/paper-complex.toml --runs 50 --controller cmufc --out runs/pc-sweep\n\nOn a cluster (docs/cluster.md): each shard runs every N-th seed, and the merge gives the sweep.json of one unsharded run:\n  cmufc sweep config/scenarios/paper-complex.toml --runs 1000 --shard 2/4 --out runs/pc/shard-2\n  cmufc sweep merge runs/pc/shard-*"
    )]
    Sweep(sweep::SweepArgs),
    /// Run the onboard daemon for one vehicle (PX4 offboard or ArduPilot GUIDED).
    #[command(
        after_help = "Examples:\n  cmufc run --config config/field/vehicle-1.toml\n  RUST_LOG=debug cmufc run --config /etc/cmufc/vehicle.toml"
    )]
    Run(RunArgs),
    /// Serve the SITL vehicles of a scenario or of a folder of daemon configs on UDP/TCP (PX4-like or ArduPilot-like), a GCS port and the radio hub.
    #[command(
        after_help = "Examples:\n  cmufc sitl config/scenarios/paper-interference.toml\n  cmufc sitl config/scenarios/paper-interference.toml --autopilot ardupilot --speedup 5\n  cmufc sitl --configs config/sitl/field-5 --pilot     # the field configs' mission; simulated pilots arm"
    )]
    Sitl(sitlcmd::SitlArgs),
    /// Fly the whole formation: the SITL plus one daemon process per vehicle, from a scenario or from the vehicles' own config files.
    #[command(
        after_help = "Examples:\n  cmufc launch config/scenarios/paper-interference.toml --autopilot px4 --speedup 5\n  cmufc launch config/scenarios/paper-interference.toml --autopilot ardupilot --speedup 5 --out runs/pi-apm\n  cmufc launch --configs config/sitl/field-5 --pilot --speedup 5     # the field files, SITL connection strings"
    )]
    Launch(launch::LaunchArgs),
    /// Feed one vehicle's logged inputs back through the law and compare the setpoints.
    #[command(
        after_help = "Examples:\n  cmufc sim --out runs/pc && cmufc replay runs/pc/vehicle-1.tlog"
    )]
    Replay(replay::ReplayArgs),
    /// Review a run from its vehicle logs: metrics, plots (PNG and SVG) and report.html.
    #[command(
        after_help = "Examples:\n  cmufc sim --out runs/pc && cmufc review runs/pc\n  cmufc review runs/pc/vehicle-1.tlog runs/pc/vehicle-2.tlog --out runs/pc-review"
    )]
    Review(review::ReviewArgs),
    /// Preflight check of one vehicle: config, FC link, position, streams, peers, clock, log folder.
    #[command(
        after_help = "Exit status: 0 ready, 1 not ready (every failing item is listed with its reason).\n\nExamples:\n  cmufc check --config /etc/cmufc/vehicle-1.toml\n  cmufc check --config config/sitl/paper-interference/vehicle-1.toml --allow-missing-peers --timeout 5"
    )]
    Check(check::CheckArgs),
    /// Link reports from a Linux Wi-Fi radio (iw station and survey dumps) to the daemon.
    #[command(
        after_help = "Run beside the daemon on each companion board (docs/deploy.md §6.1).\n\nExamples:\n  cmufc radio-iw --interface mesh0 --sysid 1 --peer 02:1a:11:f0:3c:02=2 --peer 02:1a:11:f0:3c:03=3\n  cmufc radio-iw --interface wlan0 --sysid 2 --peer aa:bb:cc:dd:ee:01=1 --to 127.0.0.1:14601 --once"
    )]
    RadioIw(radio_iw::RadioIwArgs),
    /// Write a new MAVLink 2 signing key for a formation (32 random bytes, mode 0600).
    #[command(
        after_help = "Copy the file to every vehicle and set [signing] key_file (docs/security.md).\n\nExamples:\n  cmufc keygen --out /etc/cmufc/formation.key\n  cmufc keygen --out /etc/cmufc/formation.key --force"
    )]
    Keygen(keys::KeygenArgs),
    /// Print a shell completion script (bash, zsh, fish, elvish, powershell) to stdout.
    #[command(
        after_help = "Examples:\n  cmufc completions bash > /etc/bash_completion.d/cmufc\n  cmufc completions zsh > ~/.zfunc/_cmufc\n  cmufc completions fish > ~/.config/fish/completions/cmufc.fish"
    )]
    Completions(CompletionsArgs),
}

#[derive(clap::Args)]
struct CompletionsArgs {
    /// The shell to write the completion script for.
    shell: clap_complete::Shell,
}

fn completions(a: CompletionsArgs) -> anyhow::Result<ExitCode> {
    let mut cmd = <Cli as clap::CommandFactory>::command();
    clap_complete::generate(a.shell, &mut cmd, "cmufc", &mut std::io::stdout());
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args)]
struct RunArgs {
    /// Per-vehicle configuration file (TOML, see docs/config.md).
    #[arg(long)]
    config: std::path::PathBuf,
}

fn run_daemon(a: RunArgs) -> anyhow::Result<ExitCode> {
    init_tracing();
    let cfg = config::DaemonConfig::load(&a.config)?;
    // An unsigned peer link the config does not accept (docs/security.md): refused, the
    // words of `cmufc check`; on a loopback-only link (a SITL on this machine) a warning.
    if let Some(why) = cfg.signing.refusal() {
        if cfg.peers.loopback_only() {
            tracing::warn!(
                "{}: {why}. Starting anyway: the peer link is loopback only (a SITL on this machine)",
                a.config.display()
            );
        } else {
            anyhow::bail!("{}: refusing to start: {why}", a.config.display());
        }
    }
    let peer_signing = keys::peer_signing(&cfg)?;
    let fc = link::FcLink::open_signed(
        &cfg.fc.connection,
        std::time::Duration::from_secs(60),
        keys::fc_signing(&cfg)?,
    )?;
    let peers = link::PeerLink::open_signed(
        cfg.peers.bind,
        cfg.peers.send_to.clone(),
        cfg.peers.broadcast,
        peer_signing,
    )?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async move {
        let (tx, rx) = tokio::sync::watch::channel(false);
        tokio::spawn(async move {
            let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = async { match term.as_mut() { Some(t) => { t.recv().await; } None => std::future::pending::<()>().await } } => {}
            }
            tracing::info!("stop requested");
            let _ = tx.send(true);
        });
        daemon::run(cfg, fc, peers, rx).await
    })?;
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let res = match cli.cmd {
        Cmd::Sim(a) => simcmd::run_cmd(a),
        Cmd::Sweep(a) => sweep::run_cmd(a),
        Cmd::Run(a) => run_daemon(a),
        Cmd::Sitl(a) => sitlcmd::run_cmd(a),
        Cmd::Launch(a) => launch::run_cmd(a),
        Cmd::Replay(a) => replay::run_cmd(a),
        Cmd::Review(a) => review::run_cmd(a),
        Cmd::Check(a) => check::run_cmd(a),
        Cmd::RadioIw(a) => radio_iw::run_cmd(a),
        Cmd::Keygen(a) => keys::run_keygen(a),
        Cmd::Completions(a) => completions(a),
    };
    match res {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
