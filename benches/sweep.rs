//! Sweep throughput: runs per second of `cmufc sweep`'s own code (`cmufc::sweep`), with 1
//! job and with every core, over the same seeds.
//!
//! Run: `cargo bench --bench sweep` (prints medians; not a pass/fail test).
//! `CMUFC_BENCH_RUNS` sets the repetitions (default 5), `CMUFC_BENCH_SEEDS` the seeds per
//! repetition (default 8). On a shared machine the all-jobs figure depends on what else runs.

use cmufc::sweep;
use cmufc_core::mission::Controller;
use cmufc_sitl::scenario::Scenario;
use std::path::Path;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// CPU time of this process (user + system, all threads), seconds.
fn cpu_s() -> f64 {
    // SAFETY: getrusage only writes the struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(u.ru_utime) + tv(u.ru_stime)
}

fn env(key: &str, default: u64) -> u64 {
    std::env::var(key)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let reps = env("CMUFC_BENCH_RUNS", 5);
    let seeds = env("CMUFC_BENCH_SEEDS", 8);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    for (name, ctrl) in [
        ("paper-complex", Controller::Cmufc),
        ("paper-complex", Controller::Apf),
        ("paper-interference", Controller::Cmufc),
    ] {
        let p = root.join(format!("config/scenarios/{name}.toml"));
        let sc = Scenario::load(&p).expect("scenario");
        let (mut rates, mut per_cpu) = (Vec::new(), Vec::new());
        for jobs in [1, cores] {
            let (mut r, mut c) = (Vec::new(), Vec::new());
            for _ in 0..reps {
                let (t0, c0) = (Instant::now(), cpu_s());
                let all: Vec<u64> = (1..1 + seeds).collect();
                let out = sweep::sweep(&sc, &p, &[ctrl], &all, jobs, &|| {});
                let (wall, cpu) = (t0.elapsed().as_secs_f64(), cpu_s() - c0);
                assert_eq!(out[0].1.len() as u64, seeds);
                std::hint::black_box(out);
                r.push(seeds as f64 / wall);
                c.push(seeds as f64 / cpu);
            }
            rates.push(median(r));
            per_cpu.push(median(c));
        }
        println!(
            "sweep {name:<18} {:<5} {seeds} seeds: median {:5.2} runs/s with 1 job, {:5.2} runs/s with {cores} jobs ({:.2}x); {:5.2} / {:5.2} runs per CPU-second; {reps} repetitions",
            ctrl.name(),
            rates[0],
            rates[1],
            rates[1] / rates[0],
            per_cpu[0],
            per_cpu[1],
        );
    }
}
