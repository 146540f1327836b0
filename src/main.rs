//! `cmufc`: connectivity-maintenance UAV formation control.
//!
//! The binary is thin: it parses the command line and hands over to a subcommand module.

mod plot;
mod simcmd;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "cmufc",
    version,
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
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let res = match cli.cmd {
        Cmd::Sim(a) => simcmd::run_cmd(a),
    };
    match res {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
