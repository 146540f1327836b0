//! The attack suite in the lockstep simulator (`spoof` faults, `cmufc_sitl::spoofer`), each
//! attack against another vehicle of the paper-interference flight, with signing off and
//! on. Unsigned: five forgers at once are refused, counted and alarmed, and the flight is
//! the clean one within metres; a flood is bounded. Signed (`[sim] signing`): every forged
//! frame, the flood's and a replay of genuine signed frames too, is refused by the
//! receiver's signature check before its companion, and the flight is the clean signed
//! one, sample for sample. (Against real daemons: `tests/e2e/signing.rs`.)

use cmufc_core::mission::Controller;
use cmufc_sitl::scenario::Scenario;
use cmufc_sitl::sim::{SimResult, run};
use std::path::Path;
use std::sync::OnceLock;

/// (target, claimed system id, mode). The flood is apart: see its own test.
const ATTACKS: [(u8, u8, &str); 5] = [
    (1, 3, "beside"),      // the spoofer: a phantom 12 m east, clock 0.5 s ahead
    (2, 4, "clock_ahead"), // the genuine positions, clock 0.5 s ahead: a lock-out attempt
    (3, 5, "replay"),      // the claimed vehicle's frames from 20 s ago
    (4, 1, "teleport"),    // up to 500 m off, each frame
    (2, 1, "fake_status"), // the root's swarm status: leader at the route's end, slots swapped
];

fn fly(attacks: &[(u8, u8, &str)]) -> SimResult {
    fly_with(attacks, false)
}

fn fly_with(attacks: &[(u8, u8, &str)], signing: bool) -> SimResult {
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
    sc.sim.signing = signing;
    let resolved = sc.resolve(sc.seed, Controller::Cmufc, &p).expect("layout");
    run(&sc, resolved).expect("run")
}

/// The clean flights, unsigned and signed, flown once for every test that needs them.
fn clean(signing: bool) -> &'static SimResult {
    static CLEAN: [OnceLock<SimResult>; 2] = [OnceLock::new(), OnceLock::new()];
    CLEAN[usize::from(signing)].get_or_init(|| fly_with(&[], signing))
}

#[test]
fn five_forgers_at_once_are_refused_alarmed_and_change_nothing() {
    let (clean, attacked) = (clean(false), fly(&ATTACKS));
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
    // And every vehicle flew within a few metres of its clean path, against a formation
    // 88 m apart at its closest: the attacked flight is not the clean one to the bit. 9.48 m
    // at most measured (7.98 m across the track), since the leader also slows for the links'
    // stretch and so answers a frame refused or a position extrapolated a little later
    // (docs/algorithm.md §3.13); 5.76 m before that. On the fitted PX4, the default vehicle
    // since, which answers late and slowly: 12.01 m.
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
        worst < 15.0,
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

/// The first trace sample where two flights differ, if any.
fn first_difference(a: &SimResult, b: &SimResult) -> Option<String> {
    if a.trace.len() != b.trace.len() {
        return Some(format!(
            "{} samples against {}",
            a.trace.len(),
            b.trace.len()
        ));
    }
    a.trace
        .iter()
        .zip(&b.trace)
        .find(|(x, y)| x != y)
        .map(|(x, y)| format!("{x:?}\nagainst {y:?}"))
}

/// Flies `attacks` on a signed network and checks that nothing moved: the trace is the
/// clean signed flight's, sample for sample, no alarm went off, nothing held, and every
/// forged frame was refused by a signature check (as unsigned, or as replayed for a
/// replay of genuine signed frames), none by anything else.
fn signed_attack_changes_nothing(attacks: &[(u8, u8, &str)]) {
    let (clean, attacked) = (clean(true), fly_with(attacks, true));
    let (c, a) = (&clean.summary, &attacked.summary);
    let (cl, al) = (&clean.link, &attacked.link);
    eprintln!(
        "{attacks:?}, signed: {} forged, {:?}; {:.2} s to target, closest {:.2} m",
        al.forged_frames,
        al.auth,
        a.time_to_target_s.unwrap_or(f64::NAN),
        a.min_uav_distance_m
    );
    assert_eq!(cl.forged_frames, 0);
    assert_eq!(cl.auth.rejected(), 0, "{cl:?}");
    assert!(al.forged_frames > 1_000, "{al:?}");
    let replays = attacks.iter().any(|(_, _, m)| *m == "replay");
    let unsigned = attacks.iter().any(|(_, _, m)| *m != "replay");
    assert_eq!(al.auth.rejected(), al.forged_frames, "{al:?}");
    assert_eq!(al.auth.bad_signature, 0, "{al:?}");
    assert_eq!(al.auth.replayed > 0, replays, "{al:?}");
    assert_eq!(al.auth.unsigned > 0, unsigned, "{al:?}");
    // Every genuine frame was verified as in the clean flight.
    assert_eq!(al.auth.verified, cl.auth.verified);
    assert_eq!(cl.auth.verified, c.radio_frames_delivered);
    // The companions saw nothing of it: no refusal of theirs, no alarm, no hold.
    assert_eq!(
        a.rejected_inputs.unwrap(),
        c.rejected_inputs.unwrap() + al.forged_frames,
        "{a:#?}"
    );
    assert_eq!(a.identity_alarms, Some(0), "{a:#?}");
    assert_eq!(a.push_holds, Some(0), "{a:#?}");
    assert!(a.reached_target);
    assert_eq!(a.time_to_target_s, c.time_to_target_s);
    assert_eq!(a.min_uav_distance_m, c.min_uav_distance_m);
    if let Some(d) = first_difference(clean, &attacked) {
        panic!("the signed attacked flight is not the clean one: {d}");
    }
}

#[test]
fn signed_beside_changes_nothing() {
    signed_attack_changes_nothing(&ATTACKS[0..1]);
}

#[test]
fn signed_clock_ahead_changes_nothing() {
    signed_attack_changes_nothing(&ATTACKS[1..2]);
}

#[test]
fn signed_replay_of_genuine_signed_frames_changes_nothing() {
    signed_attack_changes_nothing(&ATTACKS[2..3]);
}

#[test]
fn signed_teleport_changes_nothing() {
    signed_attack_changes_nothing(&ATTACKS[3..4]);
}

#[test]
fn signed_fake_status_changes_nothing() {
    signed_attack_changes_nothing(&ATTACKS[4..5]);
}

#[test]
fn signed_the_five_forgers_at_once_change_nothing() {
    signed_attack_changes_nothing(&ATTACKS);
}

#[test]
fn signed_a_flood_changes_nothing() {
    signed_attack_changes_nothing(&[(5, 2, "flood")]);
}

#[test]
fn signing_changes_nothing_in_a_clean_flight() {
    let (u, s) = (clean(false), clean(true));
    eprintln!(
        "clean: unsigned {:.2} s wall, signed {:.2} s wall",
        u.summary.wall_time_s, s.summary.wall_time_s
    );
    let (a, b) = (&u.summary, &s.summary);
    assert!(a.reached_target && b.reached_target);
    assert_eq!(a.time_to_target_s, b.time_to_target_s);
    assert_eq!(a.min_uav_distance_m, b.min_uav_distance_m);
    assert_eq!(a.rejected_inputs, b.rejected_inputs);
    assert_eq!(s.link.auth.verified, b.radio_frames_delivered);
    if let Some(d) = first_difference(u, s) {
        panic!("the signed clean flight is not the unsigned one: {d}");
    }
}
