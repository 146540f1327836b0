//! Simulation speed: simulated seconds per wall second for paper-complex with CMUFC, the
//! MAVLink encode/decode of every FC, setpoint and peer frame included.
//!
//! Run: `cargo bench --bench sim_speed` (prints medians; not a pass/fail test).
//! Target (issue: foundation, §8): >= 2000x real time on one core.

use cmufc_core::mission::Controller;
use cmufc_core::proto::{self, MavHeader, MavMessage};
use cmufc_sitl::scenario::Scenario;
use cmufc_sitl::sim::run;
use mavlink::dialects::ardupilotmega::GLOBAL_POSITION_INT_DATA;
use std::path::Path;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let runs = std::env::var("CMUFC_BENCH_RUNS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(15);
    for (name, ctrl) in [
        ("paper-complex", Controller::Cmufc),
        ("paper-complex", Controller::Apf),
        ("paper-interference", Controller::Cmufc),
    ] {
        let p = root.join(format!("config/scenarios/{name}.toml"));
        let sc = Scenario::load(&p).expect("scenario");
        let mut speed = Vec::new();
        let mut loop_speed = Vec::new();
        let mut sim_s = 0.0;
        for _ in 0..runs {
            let t0 = Instant::now();
            let r = sc.resolve(sc.seed, ctrl, &p).expect("layout");
            let res = run(&sc, r).expect("run");
            let wall = t0.elapsed().as_secs_f64();
            sim_s = res.summary.sim_time_s;
            speed.push(sim_s / wall);
            loop_speed.push(sim_s / res.summary.wall_time_s);
        }
        println!(
            "{name:<20} {:<6} sim {sim_s:6.1} s  median {:7.0}x real time (resolve + sim::run), {:7.0}x (sim::run, as wall_time_s), {runs} runs",
            ctrl.name(),
            median(speed),
            median(loop_speed)
        );
    }

    // MAVLink codec alone: GLOBAL_POSITION_INT encode + decode.
    let msg = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        time_boot_ms: 1,
        lat: 473_977_420,
        lon: 85_455_940,
        alt: 588_000,
        relative_alt: 100_000,
        vx: 100,
        vy: -20,
        vz: 1,
        hdg: 9000,
    });
    let h = MavHeader {
        system_id: 1,
        component_id: 191,
        sequence: 0,
    };
    let mut rates = Vec::new();
    let mut buf = Vec::with_capacity(64);
    for _ in 0..7 {
        let n = 1_000_000;
        let t0 = Instant::now();
        let mut acc = 0usize;
        for _ in 0..n {
            buf.clear();
            proto::encode(h, &msg, &mut buf);
            let (f, used) = proto::decode(std::hint::black_box(&buf)).expect("frame");
            acc += used + f.header.sequence as usize;
        }
        std::hint::black_box(acc);
        rates.push(n as f64 / t0.elapsed().as_secs_f64());
    }
    println!(
        "GLOBAL_POSITION_INT encode+decode: median {:.2} M round trips/s",
        median(rates) / 1e6
    );
}
