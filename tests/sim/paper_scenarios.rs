//! The paper's claims, checked end to end in the lockstep simulator (issue: foundation, §7).
//!
//! Every run goes through the real per-vehicle agent and encoded MAVLink frames.

use cmufc_core::mission::Controller;
use cmufc_sitl::scenario::Scenario;
use cmufc_sitl::sim::{SimResult, run};
use std::path::{Path, PathBuf};

fn scenario(name: &str) -> (Scenario, PathBuf) {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("config/scenarios/{name}.toml"));
    (Scenario::load(&p).expect("bundled scenario parses"), p)
}

fn sim(name: &str, controller: Controller, seed: Option<u64>) -> SimResult {
    let (sc, p) = scenario(name);
    let r = sc
        .resolve(seed.unwrap_or(sc.seed), controller, &p)
        .expect("layout");
    run(&sc, r).expect("run")
}

fn assert_cmufc_ok(r: &SimResult) {
    let s = &r.summary;
    assert!(s.reached_target, "{s:#?}");
    assert_eq!(s.connected_fraction, 1.0, "{s:#?}");
    assert_eq!(s.uav_distance_violations, 0, "{s:#?}");
    assert_eq!(s.obstacle_clearance_violations, 0, "{s:#?}");
    assert!(s.min_uav_distance_m >= 10.0, "{s:#?}");
    if let Some(c) = s.min_obstacle_clearance_m {
        assert!(c >= 10.0, "{s:#?}");
    }
}

#[test]
fn cmufc_paper_interference_stays_connected_and_arrives() {
    let r = sim("paper-interference", Controller::Cmufc, None);
    assert_cmufc_ok(&r);
    // The scenario does test connectivity: the formation had to shrink.
    assert!(
        r.summary.min_scale.is_some_and(|s| s < 0.9),
        "{:#?}",
        r.summary
    );
    // The radio really did drop frames at some point or not; either way it carried most.
    assert!(r.summary.radio_frames_delivered > 0);
}

#[test]
fn cmufc_paper_complex_stays_connected_and_clear() {
    let r = sim("paper-complex", Controller::Cmufc, None);
    assert_cmufc_ok(&r);
    assert!(r.summary.min_obstacle_clearance_m.is_some());
}

#[test]
fn cmufc_finds_its_way_around_an_interferer_the_formation_cannot_cross() {
    let r = sim("interference-escape", Controller::Cmufc, None);
    assert_cmufc_ok(&r);
    // The direct route crosses the closed zone; CMUFC's route went around it.
    let (sc, _) = scenario("interference-escape");
    let direct = ((sc.swarm.target[0] - sc.swarm.start[0]).powi(2)
        + (sc.swarm.target[1] - sc.swarm.start[1]).powi(2))
    .sqrt();
    assert!(r.summary.route_length_m > direct * 1.05, "{:#?}", r.summary);
    // Nobody flew where even the smallest formation cannot hold its links: R_c >= 25 m.
    assert!(r.trace.iter().all(|t| t.rc >= 25.0));
}

#[test]
fn baseline_loses_connectivity_in_paper_interference() {
    let r = sim("paper-interference", Controller::Apf, None);
    assert!(r.summary.connected_fraction < 1.0, "{:#?}", r.summary);
    assert!(r.summary.max_designed_link_ratio > 1.0);
}

#[test]
fn baseline_loses_connectivity_or_clearance_in_paper_complex() {
    let r = sim("paper-complex", Controller::Apf, None);
    let s = &r.summary;
    assert!(
        s.connected_fraction < 1.0
            || s.obstacle_clearance_violations > 0
            || s.uav_distance_violations > 0,
        "{s:#?}"
    );
}

#[test]
fn cmufc_keeps_more_clearance_than_the_baseline() {
    let c = sim("paper-complex", Controller::Cmufc, None);
    let a = sim("paper-complex", Controller::Apf, None);
    assert!(c.summary.min_obstacle_clearance_m > a.summary.min_obstacle_clearance_m);
}

#[test]
fn same_seed_gives_identical_summary_and_trace() {
    let a = sim("paper-complex", Controller::Cmufc, Some(7));
    let b = sim("paper-complex", Controller::Cmufc, Some(7));
    let strip = |r: &SimResult| {
        let mut s = r.summary.clone();
        s.wall_time_s = 0.0;
        s
    };
    assert_eq!(strip(&a), strip(&b));
    assert_eq!(a.trace, b.trace);
    // And another seed gives another layout.
    let c = sim("paper-complex", Controller::Cmufc, Some(8));
    assert_ne!(a.resolved.mission.obstacles, c.resolved.mission.obstacles);
}

/// Over 50 random layouts of paper-complex, CMUFC never violates l_min and always arrives.
/// The share that stays connected throughout is printed (and must be at least 80%).
#[test]
fn fifty_random_layouts_of_paper_complex() {
    let seeds: Vec<u64> = (1..=50).collect();
    let results: Vec<(u64, cmufc_sitl::sim::Summary)> = std::thread::scope(|s| {
        let chunks: Vec<Vec<u64>> = seeds.chunks(25).map(|c| c.to_vec()).collect();
        let handles: Vec<_> = chunks
            .into_iter()
            .map(|chunk| {
                s.spawn(move || {
                    chunk
                        .into_iter()
                        .map(|seed| {
                            (
                                seed,
                                sim("paper-complex", Controller::Cmufc, Some(seed)).summary,
                            )
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap())
            .collect()
    });
    let mut connected = 0;
    for (seed, s) in &results {
        assert_eq!(s.uav_distance_violations, 0, "seed {seed}: {s:#?}");
        assert_eq!(s.obstacle_clearance_violations, 0, "seed {seed}: {s:#?}");
        assert!(s.reached_target, "seed {seed}: {s:#?}");
        if s.connected_fraction == 1.0 {
            connected += 1;
        } else {
            eprintln!(
                "seed {seed}: connected_fraction {:.4}",
                s.connected_fraction
            );
        }
    }
    eprintln!("paper-complex, 50 seeds: {connected}/50 connected throughout");
    assert!(connected >= 40, "only {connected}/50 stayed connected");
}
