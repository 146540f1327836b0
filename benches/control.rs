//! Control-step and ingest benchmarks (issue: performance). Prints medians; not a test.
//!
//! Run: `cargo bench --bench control`.
//! - one control step (`LawContext::step`) for 5 UAVs, 10 obstacles, 3 interferers;
//! - one control step for a formation of 101 (100 peers);
//! - the ingest path: a GLOBAL_POSITION_INT frame's bytes to a validated peer state;
//! - one refit of the interference map (`radiomap`): 240 samples, warm from the last fit,
//!   and a cold fit with its grid search (what a sensing agent does every 2 s, and at most
//!   every 6 s).

use cmufc_core::agent::{Agent, AgentConfig};
use cmufc_core::channel::Interferer;
use cmufc_core::formation::{Shape, Topology};
use cmufc_core::geo::{GeoOrigin, Ne, ne};
use cmufc_core::law::{Kin, LawContext, LawState, StepInput};
use cmufc_core::mission::{Controller, Mission};
use cmufc_core::params::{ChannelParams, LawParams};
use cmufc_core::proto::{self, MavHeader, MavMessage};
use cmufc_core::sapf::Obstacle;
use mavlink::dialects::ardupilotmega::GLOBAL_POSITION_INT_DATA;
use std::sync::Arc;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn mission(uavs: usize, shape: Shape) -> Mission {
    Mission {
        origin: GeoOrigin::default(),
        altitude_m: 100.0,
        start: ne(0.0, 0.0),
        target: ne(0.0, 3000.0),
        uavs,
        shape,
        topology: Topology::Tree,
        spacing_m: 60.0,
        min_spacing_m: 20.0,
        obstacles: (0..10)
            .map(|k| Obstacle {
                center: ne(
                    if k % 2 == 0 { 260.0 } else { -260.0 },
                    300.0 + 250.0 * k as f64,
                ),
                radius: 40.0,
            })
            .collect(),
        interferers: vec![
            Interferer {
                pos: ne(150.0, 900.0),
                power_dbm: 23.0,
            },
            Interferer {
                pos: ne(-150.0, 1600.0),
                power_dbm: 26.0,
            },
            Interferer {
                pos: ne(0.0, 2400.0),
                power_dbm: 10.0,
            },
        ],
        arrival_radius_m: 10.0,
        controller: Controller::Cmufc,
        law: LawParams::default(),
        channel: ChannelParams::default(),
        homes: Vec::new(),
        sense_interference: false,
    }
}

fn step_bench(label: &str, m: &Mission) {
    let ctx = LawContext::new(m).unwrap();
    let mut st = LawState::new(&ctx);
    let n = ctx.formation.len();
    let mut swarm: Vec<Option<Kin>> = (0..n)
        .map(|k| {
            Some(Kin {
                pos: m.start
                    + ctx
                        .formation
                        .slot_offset_ne(k, 1.0, std::f64::consts::FRAC_PI_2),
                vel: ne(0.0, 5.0),
            })
        })
        .collect();
    let mut per_step = Vec::new();
    for _round in 0..15 {
        let steps = 20_000 / n.max(5) * 5;
        let t0 = Instant::now();
        for i in 0..steps {
            // Move the swarm a little so nothing is cached across steps by accident.
            for s in swarm.iter_mut().flatten() {
                s.pos += s.vel * 0.05;
            }
            let out = ctx.step(
                &mut st,
                &StepInput {
                    dt: 0.05,
                    own_slot: i % n,
                    swarm: &swarm,
                    hold_leader: false,
                    slot_bias: Ne::zeros(),
                    straggler: false,
                    waiting: false,
                    bystanders: &[],
                    swarm_acc: &[],
                    bystander_acc: &[],
                    ghosts: &[],
                    assembly: None,
                },
            );
            std::hint::black_box(out);
        }
        per_step.push(t0.elapsed().as_secs_f64() / steps as f64);
    }
    println!(
        "{label:<44} median {:8.2} us per control step",
        median(per_step) * 1e6
    );
}

fn main() {
    step_bench(
        "control step, 5 UAVs, 10 obstacles, 3 intf",
        &mission(5, Shape::V),
    );
    step_bench(
        "control step, 101 UAVs (100 peers), wedge",
        &mission(101, Shape::Wedge),
    );

    // Ingest: bytes -> decoded frame -> validated peer state.
    let m = mission(5, Shape::V);
    let ctx = Arc::new(LawContext::new(&m).unwrap());
    // No flood limit here (400 000 frames in 0.4 s of agent time); each frame is still
    // fully validated, and after its sender's first it is refused as a duplicate, the
    // last check.
    let mut acfg = AgentConfig::new(1u8.into(), cmufc_core::swarm_id::bank0(&[1, 2, 3, 4, 5]));
    acfg.peer_rate_hz = f64::INFINITY;
    acfg.peer_burst = f64::INFINITY;
    let mut agent = Agent::new(ctx, acfg).unwrap();
    let (lat, lon, alt) = m.origin.to_mavlink_int([120.0, 340.0, -100.0]);
    let mut frames = Vec::new();
    for sys in 2..=5u32 {
        let mut b = Vec::new();
        let msg = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: 1000,
            lat: lat + sys as i32,
            lon,
            alt,
            relative_alt: 100_000,
            vx: 500,
            vy: 20,
            vz: 0,
            hdg: 9000,
        });
        proto::encode(
            MavHeader {
                system_id: sys,
                component_id: 191,
                sequence: 0,
            },
            &msg,
            &mut b,
        );
        frames.push(b);
    }
    let mut rates = Vec::new();
    for _ in 0..9 {
        let n = 400_000;
        let t0 = Instant::now();
        for i in 0..n {
            let b = &frames[i % frames.len()];
            if let Ok((f, _)) = proto::decode(std::hint::black_box(b)) {
                agent.handle_peer(i as f64 * 1e-6, &f.header, &f.msg);
            }
        }
        rates.push(n as f64 / t0.elapsed().as_secs_f64());
        std::hint::black_box(agent.peer_view(1, 0.0));
    }
    println!(
        "{:<44} median {:8.2} M messages/s",
        "ingest: bytes -> validated peer state",
        median(rates) / 1e6
    );
    map_bench();
}

/// A V formation's floor samples along 480 m of track past two sources (23 and 26 dBm).
fn flown_map() -> cmufc_core::radiomap::RadioMap {
    use cmufc_core::channel::{Channel, dbm_to_mw, mw_to_dbm};
    use cmufc_core::radiomap::{FloorSample, RadioMap};
    let ch = Channel::new(&ChannelParams::default());
    let sources = [(ne(-100.0, 550.0), 23.0), (ne(100.0, 1100.0), 26.0)];
    let mut map = RadioMap::new(ch.clone(), 100.0, Vec::new());
    let mut east = 500.0;
    while east < 980.0 {
        for v in 0..5 {
            let p = ne(
                -200.0 + 100.0 * v as f64,
                east - 50.0 * (v as f64 - 2.0).abs(),
            );
            let floor = ch.noise_mw()
                + sources
                    .iter()
                    .map(|&(q, dbm)| ch.interference_mw((p - q).norm(), 100.0, dbm_to_mw(dbm)))
                    .sum::<f64>();
            map.add(FloorSample {
                from: v,
                pos: p,
                floor_dbm: mw_to_dbm(floor).round(),
                t: east / 10.0,
            });
        }
        east += 10.0;
    }
    map
}

fn map_bench() {
    let (mut cold, mut warm) = (Vec::new(), Vec::new());
    for _ in 0..9 {
        let mut m = flown_map();
        let t0 = Instant::now();
        // Cold: from nothing, so the first refits search the grid.
        for k in 0..3 {
            m.refit(100.0 + 6.0 * k as f64);
        }
        cold.push(t0.elapsed().as_secs_f64() * 1e3 / 3.0);
        let t0 = Instant::now();
        for k in 0..20 {
            std::hint::black_box(m.refit(119.0 + 0.1 * k as f64));
        }
        warm.push(t0.elapsed().as_secs_f64() * 1e3 / 20.0);
        assert_eq!(m.fit().map(|f| f.sources.len()), Some(2));
    }
    println!(
        "{:<44} median {:8.3} ms",
        "map refit, 240 samples, warm",
        median(warm)
    );
    println!(
        "{:<44} median {:8.3} ms",
        "map refit, 240 samples, cold (grid search)",
        median(cold)
    );
}
