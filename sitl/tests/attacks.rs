//! The attack suite on an unsigned peer network, in the lockstep simulator: five forgers at
//! once (`spoof` faults, `cmufc_sitl::spoofer`), each against another vehicle of the
//! paper-interference flight. Every attack is refused, counted and alarmed, and the flight
//! is the clean one. (With signing on, every forged frame is refused before the agent:
//! `tests/e2e/signing.rs`.)

use cmufc_core::mission::Controller;
use cmufc_sitl::scenario::Scenario;
use cmufc_sitl::sim::{SimResult, run};
use std::path::Path;

/// (target, claimed system id, mode). The flood is apart: see its own test.
const ATTACKS: [(u8, u8, &str); 5] = [
    (1, 3, "beside"),      // the spoofer: a phantom 12 m east, clock 0.5 s ahead
    (2, 4, "clock_ahead"), // the genuine positions, clock 0.5 s ahead: a lock-out attempt
    (3, 5, "replay"),      // the claimed vehicle's frames from 20 s ago
    (4, 1, "teleport"),    // up to 500 m off, each frame
    (2, 1, "fake_status"), // the root's swarm status: leader at the route's end, slots swapped
];

fn fly(attacks: &[(u8, u8, &str)]) -> SimResult {
    let p =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenarios/paper-interference.toml");
    let mut sc = Scenario::load(&p).expect("scenario");
    let faults: String = attacks
        .iter()
        .map(|(t, c, m)| {
            format!(
                "[[faults]]\nkind = \"spoof\"\ntarget = {t}\nclaim = {c}\nmode = \"{m}\"\nat_s = 10.0\n"
            )
        })
        .collect();
    #[derive(serde::Deserialize)]
    struct F {
        #[serde(default)]
        faults: Vec<cmufc_sitl::faults::FaultSpec>,
    }
    sc.faults = toml::from_str::<F>(&faults).expect("faults").faults;
    let resolved = sc.resolve(sc.seed, Controller::Cmufc, &p).expect("layout");
    run(&sc, resolved).expect("run")
}

#[test]
fn five_forgers_at_once_are_refused_alarmed_and_change_nothing() {
    let (clean, attacked) = (fly(&[]), fly(&ATTACKS));
    let (c, a) = (&clean.summary, &attacked.summary);
    eprintln!("clean: {c:#?}\nattacked: {a:#?}");
    // Reported: one identity alarm per attacked (target, claim) pair, and thousands of
    // refused frames.
    assert_eq!(c.identity_alarms, Some(0));
    assert_eq!(a.identity_alarms, Some(ATTACKS.len() as u64), "{a:#?}");
    assert!(a.rejected_inputs.unwrap() > 5_000, "{a:#?}");
    // Bounded: nothing pushed, nothing closer, still connected, the same time to target.
    assert_eq!(a.push_holds, Some(0));
    assert_eq!(a.uav_distance_violations, 0);
    assert!(a.reached_target && c.reached_target);
    let (tc, ta) = (c.time_to_target_s.unwrap(), a.time_to_target_s.unwrap());
    assert!(
        (ta - tc).abs() <= 0.05 * tc,
        "time to target {ta} s against {tc} s"
    );
    assert!((a.min_uav_distance_m - c.min_uav_distance_m).abs() < 3.0);
    assert!(
        a.connected_fraction >= c.connected_fraction - 0.01,
        "{a:#?}"
    );
    // And every vehicle flew within a few metres of its clean path (5.76 m at most
    // measured, against 20-60 m spacing: the attacked flight is not the clean one to the
    // bit).
    let worst = clean
        .trace
        .iter()
        .zip(&attacked.trace)
        .map(|(x, y)| {
            assert_eq!((x.t, x.id), (y.t, y.id));
            (x.north - y.north).hypot(x.east - y.east)
        })
        .fold(0.0, f64::max);
    eprintln!("worst deviation from the clean flight: {worst:.2} m");
    assert!(
        worst < 8.0,
        "a vehicle flew {worst:.1} m off its clean path"
    );
}

#[test]
fn a_flood_under_a_members_id_is_refused_alarmed_and_bounded() {
    // 2000 frames/s of heartbeats and phantom positions 12 m east of vehicle 5, under
    // vehicle 2's id, heard by vehicle 5. Its forged positions are refused, also where the
    // phantom passes close to the genuine vehicle 2. But vehicle 5 does not hear vehicle 2
    // for more than ALARM_CLEAR_S past the interferers, and a track silent that long starts
    // afresh (a vehicle whose position jumped must be believed again): the phantom takes
    // the identity over and chases vehicle 5. The push bound stops it: vehicle 5 holds,
    // alarmed, and the mission is not completed (docs/security.md, residual risk).
    let a = fly(&[(5, 2, "flood")]).summary;
    eprintln!("{a:#?}");
    assert_eq!(a.identity_alarms, Some(1), "{a:#?}");
    assert!(a.rejected_inputs.unwrap() > 500_000, "{a:#?}");
    assert_eq!(a.push_holds, Some(1), "{a:#?}");
    assert_eq!(a.uav_distance_violations, 0);
    assert!(a.min_uav_distance_m > 50.0, "{a:#?}");
}
