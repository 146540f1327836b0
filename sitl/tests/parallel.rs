//! The lockstep sim runs the companion passes of large formations on all cores
//! (`sim::PARALLEL_MIN_VEHICLES`). That must not change a result: a 30-vehicle grid with a
//! vehicle lost mid-flight (so the repair runs too) gives the same trace and summary on one
//! thread as on four.

use cmufc_core::formation::Shape;
use cmufc_core::mission::Controller;
use cmufc_sitl::scenario::Scenario;
use cmufc_sitl::sim::{PARALLEL_MIN_VEHICLES, SimResult, run};
use std::path::Path;

fn run_on(threads: usize) -> SimResult {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenarios/scale-100-grid.toml");
    let mut sc = Scenario::load(&p).expect("scenario");
    sc.swarm.uavs = 30;
    sc.swarm.shape = Shape::Grid;
    // 40 s of formation flight after the 40 s take-off to H = 100 m.
    sc.sim.duration_s = 85.0;
    sc.faults = toml::from_str::<Faults>("[[faults]]\nkind = \"lost\"\nvehicle = 3\nat_s = 20.0\n")
        .expect("fault")
        .faults;
    let resolved = sc.resolve(sc.seed, Controller::Cmufc, &p).expect("layout");
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool")
        .install(|| run(&sc, resolved).expect("run"))
}

#[derive(serde::Deserialize)]
struct Faults {
    faults: Vec<cmufc_sitl::faults::FaultSpec>,
}

#[test]
fn one_thread_and_four_give_the_same_run() {
    const { assert!(30 >= PARALLEL_MIN_VEHICLES) };
    let (a, b) = (run_on(1), run_on(4));
    let mut sa = a.summary.clone();
    let mut sb = b.summary.clone();
    sa.wall_time_s = 0.0;
    sb.wall_time_s = 0.0;
    assert_eq!(sa, sb);
    assert!(a.trace == b.trace, "traces differ");
    assert!(
        a.summary.repairs >= 1,
        "the lost vehicle was repaired around"
    );
}
