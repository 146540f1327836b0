//! Vehicles whose companion died in the air (issue 18, docs/algorithm.md §3.22), in the
//! lockstep simulator on the realistic vehicle models: the survivors keep clear of where
//! its FC's failsafe can take it, hold or return home, and arrive.

use cmufc_core::mission::Controller;
use cmufc_sitl::scenario::Scenario;
use cmufc_sitl::sim::{SimResult, run};
use std::path::Path;

/// The bundled scenario `name` with `[vehicle] model = model` (and the matching autopilot).
fn fly(name: &str, model: &str) -> SimResult {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("config/scenarios/{name}.toml"));
    let mut sc = Scenario::load(&p).expect("scenario");
    sc.vehicle.model = serde_json::from_value(serde_json::json!(model)).unwrap();
    if model == "arducopter" {
        sc.sim.autopilot = cmufc_sitl::personality::Autopilot::ArduPilot;
    }
    let r = sc.resolve(sc.seed, Controller::Cmufc, &p).expect("layout");
    run(&sc, r).expect("run")
}

fn assert_kept_clear(r: &SimResult) {
    let s = &r.summary;
    assert!(s.reached_target, "{s:#?}");
    assert_eq!(s.uav_distance_violations, 0, "{s:#?}");
    assert_eq!(s.obstacle_clearance_violations, 0, "{s:#?}");
    let silent = s.silent_vehicles.as_ref().expect("silent_vehicles");
    assert_eq!(silent.len(), 1, "{s:#?}");
    assert_eq!(silent[0].id, 1u8.into(), "{s:#?}");
}

#[test]
fn a_dead_apex_holding_in_front_is_kept_clear_of_on_arducopter_and_px4() {
    // Where it can stop: the last setpoint (about 10 m/s) flown for the FC's setpoint
    // timeout and 0.5 s (ArduPilot's GUID_TIMEOUT 3 s, PX4's COM_OF_LOSS_T 1 s), then a stop
    // of at most 30 m (lag 2.3 s and 8 m/s² from 10 m/s: the survivors' envelope).
    for (model, reach) in [("arducopter", 35.0 + 30.0), ("px4", 15.0 + 30.0)] {
        let r = fly("apex-companion-dead", model);
        assert_kept_clear(&r);
        // It holds: its last position is within a braking distance of where it died.
        let at = r.summary.silent_vehicles.as_ref().unwrap()[0].at_s;
        let apex: Vec<_> = r.trace.iter().filter(|t| t.id == 1u8.into()).collect();
        let died = apex.iter().find(|t| t.t >= at).unwrap();
        let last = apex.last().unwrap();
        let moved = (last.north - died.north).hypot(last.east - died.east);
        eprintln!("{model}: the apex moved {moved:.1} m after dying");
        assert!(moved < reach, "{model}: moved {moved:.1} m after dying");
    }
}

#[test]
fn a_dead_apex_whose_px4_returns_home_through_the_formation_is_kept_clear_of() {
    let r = fly("apex-companion-return", "px4");
    assert_kept_clear(&r);
    // Its FC flew it home (its spawn point), and it crossed the survivors on the way: each
    // was east of it at some moment while it still flew home (beyond 10 m of it).
    let home = r.resolved.spawn[0];
    let at = r.summary.silent_vehicles.as_ref().unwrap()[0].at_s;
    let rows = |id: u8| r.trace.iter().filter(move |t| t.id == id.into());
    let last = rows(1).next_back().unwrap();
    let off = (last.north - home.x).hypot(last.east - home.y);
    assert!(off < 2.0, "the apex ended {off:.1} m from home");
    for id in 2..=5 {
        let passed = rows(id).zip(rows(1)).any(|(s, a)| {
            s.t > at && s.east > a.east && (a.north - home.x).hypot(a.east - home.y) > 10.0
        });
        assert!(passed, "vehicle {id} never passed the returning apex");
    }
}

#[test]
fn a_dead_apex_whose_fc_is_still_forwarded_is_kept_clear_of_where_its_fc_says() {
    // With its FC's positions forwarded to the radio (a router on the companion board,
    // `[sim] forward_fc`), the dead apex (ArduCopter, holding) stays a UAV where its FC
    // says while it is heard: no capsule then, and nobody within l_min of it.
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenarios/apex-companion-dead.toml");
    let mut sc = Scenario::load(&p).expect("scenario");
    sc.vehicle.model = serde_json::from_value(serde_json::json!("arducopter")).unwrap();
    sc.sim.autopilot = cmufc_sitl::personality::Autopilot::ArduPilot;
    sc.sim.forward_fc = true;
    let r = run(
        &sc,
        sc.resolve(sc.seed, Controller::Cmufc, &p).expect("layout"),
    )
    .expect("run");
    let s = &r.summary;
    assert!(s.reached_target, "{s:#?}");
    assert_eq!(s.uav_distance_violations, 0, "{s:#?}");
    let died = s.silent_vehicles.as_ref().expect("silent")[0].at_s;
    // Closest approach to the apex after it died.
    let at = |t: f64, id: u8| r.trace.iter().find(|x| x.t == t && x.id == id.into());
    let closest = r
        .trace
        .iter()
        .filter(|x| x.id == 1u8.into() && x.t >= died)
        .filter_map(|a| {
            (2..=5u8)
                .filter_map(|id| at(a.t, id))
                .map(|b| (a.north - b.north).hypot(a.east - b.east))
                .reduce(f64::min)
        })
        .fold(f64::INFINITY, f64::min);
    eprintln!("closest to the dead apex: {closest:.2} m");
    assert!(closest.is_finite() && closest >= 10.0, "{closest}");
}
