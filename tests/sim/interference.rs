//! Interference that nobody configured (issue 15, docs/algorithm.md §3.26): the world's
//! interferers and channel apart from what the daemons are told, and the three ways to run
//! one world (`--interference oracle|configured|blind`).

use cmufc_core::mission::Controller;
use cmufc_sitl::scenario::Scenario;
use cmufc_sitl::sim::{SimResult, run};
use cmufc_sitl::world::Knowledge;
use std::path::{Path, PathBuf};

fn path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("config/scenarios/{name}.toml"))
}

fn fly(name: &str, k: Knowledge) -> SimResult {
    let p = path(name);
    let mut sc = Scenario::load(&p).unwrap();
    sc.sim.interference = k;
    let r = sc.resolve(sc.seed, Controller::Cmufc, &p).unwrap();
    run(&sc, r).unwrap()
}

#[test]
fn unknown_interferers_are_in_the_world_and_only_the_oracle_is_told_of_them() {
    // Told everything, the daemons fly paper-interference itself, sample for sample.
    let paper = fly("paper-interference", Knowledge::Configured);
    let oracle = fly("paper-interference-unknown", Knowledge::Oracle);
    assert_eq!(oracle.resolved.mission.interferers.len(), 3);
    assert_eq!(oracle.trace, paper.trace);
    assert!(oracle.summary.reached_target && oracle.summary.connected_fraction == 1.0);
    // Told nothing (configured: the file lists none as known; blind), they fly the full
    // 200 m formation into the interference, and the world's radio breaks its links. Seed
    // 1: connected 0.18 of the time, the target never reached.
    for k in [Knowledge::Configured, Knowledge::Blind] {
        let r = fly("paper-interference-unknown", k);
        assert!(r.resolved.mission.interferers.is_empty());
        assert_eq!(r.resolved.world.interferers.len(), 3);
        let s = &r.summary;
        assert!(s.connected_fraction < 0.5, "{k:?}: {s:#?}");
        assert!(s.max_designed_link_ratio > 1.0, "{k:?}: {s:#?}");
        assert_eq!(s.uav_distance_violations, 0, "{k:?}: {s:#?}");
    }
}

#[test]
fn a_misspecified_model_is_the_worlds_not_the_missions() {
    // Each source 6 dB stronger than the daemons are told, and shadowed: the world's R_c
    // (the trace's) is below the one the daemons' model gives where they fly.
    let r = fly("paper-interference-misspecified", Knowledge::Configured);
    assert_eq!(r.resolved.mission.interferers[0].power_dbm + 6.0, {
        r.resolved.world.interferers[0].truth.power_dbm
    });
    assert!(r.resolved.world.has_shadowing());
    let ctx = cmufc_core::law::LawContext::new(&r.resolved.mission).unwrap();
    let world = &r.resolved.world;
    // The trace's R_c is the world's where each vehicle was.
    for t in r.trace.iter().step_by(97) {
        let p = cmufc_core::geo::ne(t.north, t.east);
        assert!((t.rc - world.comm_range(p)).abs() < 0.01, "{t:?}");
    }
    // Over the mission area along the route (every 20 m, 300 m either side), not only where
    // this flight went (it changes with every change of the law; at seed 1, 71 % of its
    // samples were below after the news-age change): shadowing lifts the world's R_c above
    // the model in places, the 6 dB stronger sources keep it below in 97 % of them.
    let route = &ctx.route;
    let (mut below, mut n) = (0, 0);
    let mut s = 0.0;
    while s <= route.length() {
        let (p, dir) = (route.point_at(s), route.tangent_at(s));
        let side = cmufc_core::geo::ne(-dir.y, dir.x);
        for k in -15..=15 {
            let q = p + side * (20.0 * f64::from(k));
            n += 1;
            below += usize::from(world.comm_range(q) < ctx.comm_range(q));
        }
        s += 20.0;
    }
    assert!(below * 10 > n * 9, "{below} of {n} places below the model");
}

#[test]
fn world_keys_are_checked_and_unknown_ones_refused() {
    let p = path("paper-interference");
    let base = std::fs::read_to_string(&p).unwrap();
    let bad = |extra: &str| {
        let e = Scenario::parse(&format!("{base}\n{extra}\n"), &p).unwrap_err();
        e.to_string()
    };
    assert!(bad("[world]\nshadowing_db = 40").contains("world.shadowing_db"));
    assert!(bad("[world]\nalpha_ground = 0.5").contains("world.alpha_ground"));
    assert!(bad("[world]\nshadow_db = 4").contains("shadow_db"));
    assert!(bad("[sim]\ninterference = \"psychic\"").contains("interference"));
}

/// Every vehicle's `FLOOR` decisions, (vehicle, t s, dBm).
struct Floors(Vec<(usize, f64, f64)>);
impl cmufc_sitl::sim::FrameLog for Floors {
    fn enabled(&self) -> bool {
        true
    }
    fn record(&mut self, k: usize, t_us: u64, link: cmufc_sitl::sim::LogLink, frame: &[u8]) {
        if link != cmufc_sitl::sim::LogLink::Decision {
            return;
        }
        if let Ok((f, _)) = cmufc_core::proto::decode(frame)
            && let Some(cmufc_core::tlog::Decision::Floor(x)) =
                cmufc_core::tlog::Decision::from_msg(&f.msg)
        {
            self.0.push((k, t_us as f64 / 1e6, x));
        }
    }
}

#[test]
fn each_radio_reports_its_floor_and_the_daemon_estimates_the_worlds_not_the_models() {
    // The misspecified world: sources 6 dB above what the daemons are told, shadowed. The
    // radios' reports (1 dB noise, whole dB) reach each companion at 2 Hz; its estimate
    // follows the world's floor where it flies, not the floor of the model it was told.
    let p = path("paper-interference-misspecified");
    let sc = Scenario::load(&p).unwrap();
    let r = sc.resolve(sc.seed, Controller::Cmufc, &p).unwrap();
    let ctx = cmufc_core::law::LawContext::new(&r.mission).unwrap();
    let mut log = Floors(Vec::new());
    let res = cmufc_sitl::sim::run_logged(&sc, r, &mut log).unwrap();
    let at = |k: usize, t: f64| {
        res.trace
            .iter()
            .filter(|x| x.id.index() == k + 1)
            .min_by(|a, b| (a.t - t).abs().total_cmp(&(b.t - t).abs()))
            .map(|x| cmufc_core::geo::ne(x.north, x.east))
            .unwrap()
    };
    let mut err_world = Vec::new();
    let mut err_model = Vec::new();
    for &(k, t, est) in log.0.iter().filter(|x| x.1 > 30.0).step_by(7) {
        let p = at(k, t);
        err_world.push((est - res.resolved.world.floor_dbm(p)).abs());
        let told = ctx
            .channel
            .total_interference_mw(p, 100.0, &ctx.interferers);
        let model = cmufc_core::channel::mw_to_dbm(
            cmufc_core::channel::dbm_to_mw(sc.channel.noise_dbm) + told,
        );
        err_model.push((est - model).abs());
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (w, m) = (median(&mut err_world), median(&mut err_model));
    eprintln!(
        "floor estimate: median error {w:.2} dB to the world, {m:.2} dB to the model, {} samples",
        err_world.len()
    );
    assert!(err_world.len() > 100, "{} samples", err_world.len());
    assert!(w < 1.5, "median |estimate - world floor| {w:.2} dB");
    assert!(m > 3.0, "median |estimate - model floor| {m:.2} dB");
}

#[test]
fn sensing_locates_the_unknown_sources_and_keeps_the_links() {
    // Told nothing, the daemons share their radios' floors and fit the sources to them
    // (docs/algorithm.md §3.26). Seed 1: reached in 242.20 s, connected throughout (blind:
    // 0.18, never reached); every vehicle locates all three sources (medians 3.8, 2.2 and
    // 13.0 m; within 0.2 dB).
    let r = fly("paper-interference-unknown", Knowledge::Sensed);
    let s = &r.summary;
    assert!(r.resolved.mission.interferers.is_empty());
    assert!(r.resolved.mission.sense_interference);
    assert!(s.reached_target, "{s:#?}");
    assert!(s.connected_fraction >= 0.99, "{s:#?}");
    assert!(s.max_designed_link_ratio <= 1.0, "{s:#?}");
    assert_eq!(s.uav_distance_violations, 0, "{s:#?}");
    assert_eq!(s.localisation.len(), 3, "{s:#?}");
    for l in &s.localisation {
        assert_eq!((l.located_by, l.vehicles), (5, 5), "{l:?}");
        assert!(l.position_error_m.unwrap() < 60.0, "{l:?}");
        assert!(l.power_error_db.unwrap().abs() < 3.0, "{l:?}");
    }
    let strongest = s
        .localisation
        .iter()
        .find(|l| l.power_dbm == 26.0)
        .expect("the 26 dBm source");
    assert!(strongest.position_error_m.unwrap() < 15.0, "{strongest:?}");
    // Configured and oracle runs share no floors and locate nothing.
    assert!(
        fly("paper-complex-unknown", Knowledge::Oracle)
            .summary
            .localisation
            .is_empty()
    );
}
