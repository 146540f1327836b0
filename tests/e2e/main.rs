//! End to end: the real `cmufc` binary over real sockets on loopback (and in network
//! namespaces), in real time, against our SITL and against pymavlink.
//!
//! One test binary, so that libtest runs these mostly-waiting tests side by side (one per
//! core) instead of one binary after another. Each module keeps to its own ports (see its
//! header); everything that can run on virtual time runs in process instead
//! (sitl/tests/companion.rs, tests/sim/repair.rs, tests/sim/paper_scenarios.rs).

mod check;
mod failsafe;
mod field_path;
mod interop;
mod launch;
mod launch_repair;
mod netns;
mod signing;
