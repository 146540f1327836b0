//! End to end: the real `cmufc` binary over real sockets on loopback (and in network
//! namespaces), in real time, against our SITL and against pymavlink.
//!
//! One test binary, so that libtest runs these mostly-waiting tests side by side (one per
//! core) instead of one binary after another. Each module keeps to its own ports (see its
//! header); everything that can run on virtual time runs in process instead
//! (sitl/tests/companion.rs, tests/sim/repair.rs, tests/sim/paper_scenarios.rs).

/// How much faster than real time the SITL flies in the launch-style tests. At 10x a launch of
/// five daemons uses about 0.7 of a core here, so two side by side fit on two cores.
pub(crate) const SPEEDUP: f64 = 10.0;

mod check;
mod failsafe;
mod field_path;
mod interop;
mod launch;
mod launch_repair;
mod netns;
mod signing;
mod spoof;
