//! End to end: the real `cmufc` binary over real sockets on loopback (and in network
//! namespaces), in real time, against our SITL and against pymavlink.
//!
//! One test binary, so that libtest runs these mostly-waiting tests side by side instead of
//! one binary after another. Each module keeps to its own ports (see its header);
//! everything that can run on virtual time runs in process instead
//! (sitl/tests/companion.rs, tests/sim/repair.rs, tests/sim/paper_scenarios.rs).
//!
//! libtest runs six tests at once here (`RUST_TEST_THREADS` in .cargo/config.toml) on this
//! two-core machine: a flight at [`SPEEDUP`] spends most of its time waiting on the SITL's
//! clock, so four take one [`cpu`] unit each, and the tests that mostly wait on timeouts
//! (check, failsafe, signing, most of interop) fill the other threads beside them.

use std::sync::{Condvar, Mutex};

/// How much faster than real time the SITL flies in the launch-style tests. At 10x a launch
/// of five daemons (test profile) used 8.6 s of CPU in a 26.4 s flight of vehicle-loss here:
/// a third of a core.
pub(crate) const SPEEDUP: f64 = 10.0;

/// CPU units: five, a flight at [`SPEEDUP`] taking one (a third of a core), so four flights
/// and the waiting tests share the two cores.
static SLOTS: (Mutex<usize>, Condvar) = (Mutex::new(5), Condvar::new());

/// Held while a test uses `n` CPU units (a flight at [`SPEEDUP`]: 1; five pymavlink
/// readers: 3); released on drop.
pub(crate) struct Cpu(usize);

/// Waits for `n` (1 to 5) of the five CPU units.
pub(crate) fn cpu(n: usize) -> Cpu {
    let (m, cv) = &SLOTS;
    let mut free = m.lock().unwrap_or_else(|e| e.into_inner());
    while *free < n {
        free = cv.wait(free).unwrap_or_else(|e| e.into_inner());
    }
    *free -= n;
    Cpu(n)
}

impl Drop for Cpu {
    fn drop(&mut self) {
        let (m, cv) = &SLOTS;
        *m.lock().unwrap_or_else(|e| e.into_inner()) += self.0;
        cv.notify_all();
    }
}

mod check;
mod failsafe;
mod field_path;
mod foxglove;
mod interop;
mod launch;
mod launch_repair;
mod netns;
mod signing;
mod spoof;
