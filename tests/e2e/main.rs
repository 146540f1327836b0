//! End to end: the real `cmufc` binary over real sockets on loopback (and in network
//! namespaces), in real time, against our SITL and against pymavlink.
//!
//! One test binary, so that libtest runs these mostly-waiting tests side by side instead of
//! one binary after another. Each module keeps to its own ports (see its header);
//! everything that can run on virtual time runs in process instead
//! (sitl/tests/companion.rs, tests/sim/repair.rs, tests/sim/paper_scenarios.rs).
//!
//! libtest runs three tests at once here (`RUST_TEST_THREADS` in .cargo/config.toml) on
//! this two-core machine: a flight at [`SPEEDUP`] uses most of a core, so the flights take
//! one of two [`cpu`] slots each, and the tests that mostly wait on timeouts (check,
//! failsafe, signing, most of interop) fill the third thread beside them.

use std::sync::{Condvar, Mutex};

/// How much faster than real time the SITL flies in the launch-style tests. At 10x a launch
/// of five daemons uses about 0.5 of a core here (one datagram per step and per control
/// pass), so two side by side fit on two cores.
pub(crate) const SPEEDUP: f64 = 10.0;

/// CPU slots: two, one per core.
static SLOTS: (Mutex<usize>, Condvar) = (Mutex::new(2), Condvar::new());

/// Held while a test uses `n` cores' worth of CPU (a flight at [`SPEEDUP`]: 1; five
/// pymavlink readers: 2); released on drop.
pub(crate) struct Cpu(usize);

/// Waits for `n` (1 or 2) of the two CPU slots.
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
mod interop;
mod launch;
mod launch_repair;
mod netns;
mod signing;
mod spoof;
