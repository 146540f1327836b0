//! `cmufc`: the binary's library. Every subcommand is a module here, so that tests and
//! benches can drive them in process; `src/main.rs` only parses the command line.
//!
//! - [`daemon`]: `cmufc run`, one vehicle's daemon: a select loop around one
//!   [`cmufc_core::companion::Companion`], with [`link`] and the field log ([`logfile`]);
//! - [`sitlcmd`], [`launch`], [`fleet`], [`endpoint`]: the UDP SITL and the formation launcher;
//! - [`simcmd`], [`sweep`], [`simlog`]: the lockstep simulator's commands and logs;
//! - [`replay`], [`review`], [`plot`]: post-flight tools;
//! - [`check`], [`config`], [`keys`], [`latency`]: pre-flight and configuration.

pub mod check;
pub mod config;
pub mod daemon;
pub mod endpoint;
pub mod fleet;
pub mod keys;
pub mod latency;
pub mod launch;
pub mod link;
pub mod logfile;
pub mod plot;
pub mod radio_iw;
pub mod replay;
pub mod review;
pub mod simcmd;
pub mod simlog;
pub mod sitlcmd;
pub mod sweep;

/// Logs to stderr, filtered by `RUST_LOG` (default `info`), coloured on a terminal. A second
/// call does nothing.
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
}
