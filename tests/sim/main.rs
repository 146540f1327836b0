//! The `cmufc` binary and library on the lockstep simulator: the paper's claims, the
//! repair, replay, review, sweeps and the command line. Everything here runs on virtual
//! time (seconds of wall time per flight); the real-time tests are in tests/e2e/.
//!
//! One test binary: one link of the crate instead of seven.

mod cli;
mod cli_polish;
mod paper_scenarios;
mod repair;
mod replay;
mod review;
mod sweep;
