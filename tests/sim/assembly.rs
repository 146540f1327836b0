//! Take-off from the ground and assembly into the formation (issue 14 item 3,
//! docs/algorithm.md §3.23), on the fitted ArduCopter model through the ArduPilot
//! personality.

use cmufc_core::geo::ne;
use cmufc_core::law::LawContext;
use cmufc_core::mission::Controller;
use cmufc_sitl::scenario::Scenario;
use cmufc_sitl::sim::run;
use std::path::{Path, PathBuf};

fn scenario(extra_swarm: &str) -> (Scenario, PathBuf) {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenarios/paper-complex.toml");
    let text = std::fs::read_to_string(&p)
        .unwrap()
        .replace("[swarm]\n", &format!("[swarm]\n{extra_swarm}\n"))
        + "\n[vehicle]\nmodel = \"arducopter\"\n[sim]\nautopilot = \"ardupilot\"\n";
    (Scenario::parse(&text, &p).expect("scenario parses"), p)
}

#[test]
fn a_row_takes_off_assembles_clear_of_l_min_and_flies_to_the_target() {
    let (sc, p) = scenario("homes = \"row\"\nhome_spacing_m = 20");
    let r = sc.resolve(sc.seed, Controller::Cmufc, &p).expect("layout");
    let ctx = LawContext::new(&r.mission).unwrap();
    let plan = ctx.assembly.clone().expect("an assembly");
    // Each vehicle spawns on the ground at its own home.
    assert_eq!(r.spawn, plan.homes);
    assert!(
        (plan.clearance_m - 20.0 / 2f64.sqrt()).abs() < 1e-9,
        "{plan:?}"
    );
    let res = run(&sc, r).expect("run");
    let s = &res.summary;
    assert!(s.reached_target, "{s:#?}");
    assert_eq!(s.uav_distance_violations, 0, "{s:#?}");
    assert_eq!(s.obstacle_clearance_violations, 0, "{s:#?}");
    assert_eq!(s.connected_fraction, 1.0, "{s:#?}");
    // Until every vehicle is within 3 m of its start slot (the assembly), no two come
    // closer than the lines' bound, less 2 m for tracking.
    let n = plan.slots.len();
    let mut closest = f64::INFINITY;
    let mut assembled_at = None;
    for rows in res.trace.chunks(n) {
        let p: Vec<_> = rows.iter().map(|t| ne(t.north, t.east)).collect();
        for a in 0..n {
            for b in a + 1..n {
                closest = closest.min((p[a] - p[b]).norm());
            }
        }
        if p.iter().zip(&plan.slots).all(|(q, g)| (q - g).norm() < 3.0) {
            assembled_at = Some(rows[0].t);
            break;
        }
    }
    let t = assembled_at.expect("the vehicles reach their start slots");
    assert!(closest >= plan.clearance_m - 2.0, "closest {closest} m");
    // Climb to H, then the assembly's own duration, with 20 s of slack.
    assert!(
        t < 60.0 + plan.duration_s,
        "assembled at {t} s, plan {plan:?}"
    );
}

#[test]
fn homes_too_close_for_l_min_are_refused_with_the_spacing_needed() {
    let (sc, p) = scenario("homes = \"row\"\nhome_spacing_m = 8");
    let e = sc
        .resolve(sc.seed, Controller::Cmufc, &p)
        .expect_err("refused")
        .to_string();
    assert!(e.contains("swarm.") && e.contains("homes"), "{e}");
    assert!(e.contains("at least 14.1 m apart"), "{e}");
}

#[test]
fn explicit_homes_of_the_wrong_count_are_refused() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenarios/paper-complex.toml");
    let text = std::fs::read_to_string(&p)
        .unwrap()
        .replace("[swarm]\n", "[swarm]\nhomes = [[0, 0], [0, 30]]\n");
    let e = Scenario::parse(&text, &p).expect_err("refused").to_string();
    assert!(e.contains("swarm.homes: 2 points for 5 vehicles"), "{e}");
}
