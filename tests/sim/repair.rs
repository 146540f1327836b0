//! Self-repair (paper Sec. 3.3, issue: repair) end to end in the lockstep simulator: every
//! run goes through the real agents, the swarm status they gossip, and encoded MAVLink.

use cmufc_core::mission::Controller;
use cmufc_core::proto::{self, MavMessage};
use cmufc_core::swarm_id::SwarmId;
use cmufc_sitl::personality::Autopilot;
use cmufc_sitl::scenario::Scenario;
use cmufc_sitl::sim::{FrameLog, LogLink, RECONNECT_BOUND_S, SimResult, run, run_logged};
use std::path::{Path, PathBuf};

fn path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("config/scenarios/{name}.toml"))
}

/// The bundled scenario `name`, with `extra` TOML appended (more faults).
fn scenario(name: &str, extra: &str) -> (Scenario, PathBuf) {
    let p = path(name);
    let text = std::fs::read_to_string(&p).unwrap() + extra;
    (Scenario::parse(&text, &p).expect("scenario parses"), p)
}

fn sim(sc: &Scenario, p: &Path) -> SimResult {
    let r = sc.resolve(sc.seed, Controller::Cmufc, p).expect("layout");
    run(sc, r).expect("run")
}

fn assert_repaired(r: &SimResult) {
    assert_repaired_within(r, RECONNECT_BOUND_S);
}

/// [`assert_repaired`] with a bound of `reconnect_s` on the longest disconnection.
fn assert_repaired_within(r: &SimResult, reconnect_s: f64) {
    let s = &r.summary;
    assert!(s.reached_target, "{s:#?}");
    assert_eq!(s.uav_distance_violations, 0, "{s:#?}");
    assert_eq!(s.obstacle_clearance_violations, 0, "{s:#?}");
    assert!(s.max_reconnect_s <= reconnect_s, "{s:#?}");
    // Views may race (counted in repair_disagreements), but they converge: at the end the
    // vehicles still flying hold distinct slots.
    let t_end = r.trace.last().unwrap().t;
    let mut slots: Vec<usize> = r
        .trace
        .iter()
        .filter(|t| t.t == t_end)
        .map(|t| t.slot)
        .collect();
    let k = slots.len();
    slots.sort_unstable();
    slots.dedup();
    assert_eq!(
        slots.len(),
        k,
        "two vehicles in one slot at the end: {s:#?}"
    );
}

#[test]
fn one_of_five_lost_the_four_reconnect_keep_l_min_and_arrive() {
    // Whichever vehicle is lost, at 60 s of paper-complex (beside the interferer).
    for id in 1..=5 {
        let (mut sc, p) = scenario("vehicle-loss", "");
        sc.faults = vec![cmufc_sitl::faults::FaultSpec::Lost {
            vehicle: SwarmId::from(id),
            at_s: 60.0,
        }];
        let r = sim(&sc, &p);
        assert_repaired(&r);
        assert_eq!(r.summary.lost_vehicles, Some(1));
        // Losing a vehicle with a child in the tree moves that child up.
        if id <= 3 {
            assert!(r.summary.repairs >= 1, "lost {id}: {:#?}", r.summary);
        }
    }
}

#[test]
fn the_apex_lost_at_any_point_of_the_flight() {
    // Every 10 s from 40 s to 140 s of paper-complex: turns, obstacles and the
    // interferer's zone, where the candidates' reach times race. The survivors keep clear
    // of where the silent apex can be (agent::ghosts); where that is in the narrow way
    // beside the interferer (lost at 100 s and 110 s), going round it splits the formation
    // for a moment (1.6 to 2.1 s), and a vehicle is taken for lost and back: four repairs.
    // On the fitted PX4 (the default vehicle) that happens lost at 90, 100 and 110 s.
    let mut churned = Vec::new();
    for at in (40..=140).step_by(10) {
        let (mut sc, p) = scenario("vehicle-loss", "");
        sc.faults = vec![cmufc_sitl::faults::FaultSpec::Lost {
            vehicle: SwarmId::from(1u8),
            at_s: f64::from(at),
        }];
        let r = sim(&sc, &p);
        assert_repaired(&r);
        assert!(
            (1..=5).contains(&r.summary.repairs),
            "lost at {at}: {:#?}",
            r.summary
        );
        if r.summary.repairs > 1 {
            churned.push(at);
        }
    }
    assert!(
        churned.len() <= 3,
        "more than one repair when lost at {churned:?}"
    );
}

#[test]
fn the_bundled_vehicle_loss_scenario_repairs_the_apex() {
    let (sc, p) = scenario("vehicle-loss", "");
    let r = sim(&sc, &p);
    assert_repaired(&r);
    assert_eq!(r.summary.repairs, 1);
    // After the loss, vehicle 2 flies the apex slot and vehicle 4 the left arm.
    let last = |id: u8| {
        r.trace
            .iter()
            .rev()
            .find(|t| t.id == id.into())
            .unwrap()
            .slot
    };
    assert_eq!((last(2), last(4), last(3), last(5)), (0, 1, 2, 4));
    assert!(r.trace.iter().rev().take(4).all(|t| t.id != 1u8.into()));
}

#[test]
fn two_lost() {
    let (sc, p) = scenario(
        "vehicle-loss",
        "\n[[faults]]\nkind = \"lost\"\nvehicle = 3\nat_s = 90.0\n",
    );
    let r = sim(&sc, &p);
    assert_repaired(&r);
    assert_eq!(r.summary.lost_vehicles, Some(2));
    assert!(r.summary.repairs >= 2, "{:#?}", r.summary);
}

/// paper-repair from a row of homes on the ground: the formation takes off and assembles
/// first, so the push comes 19.2 s later, at the same place along the route.
fn from_a_row(sc: &str) -> String {
    sc.replace("[swarm]\n", "[swarm]\nhomes = \"row\"\n")
        .replace("at_s = 65.0", "at_s = 84.2")
}

#[test]
fn a_cut_off_but_alive_uav_is_brought_back_within_10_s() {
    // Issue 14's item 5. Pushed at 12 m/s, UAV 3 goes farther on PX4 (it reaches 12 m/s)
    // than on ArduCopter (10.3). Every copy of the leader waits from its first news of the
    // push (ADRIFT), and UAV 3's copy follows the root's through its relay UAV 5. Seed 1
    // (docs/algorithm.md §3.24), longest disconnection from the slots / from a row: px4
    // 7.9 / 8.75 s, arducopter 0 (the push no longer breaks the formation) / 8.75 s, ideal
    // 9.0 / 12.05 s.
    let ideal = "\n[vehicle]\nmodel = \"ideal\"\n";
    for (autopilot, extra, row, bound) in [
        (Autopilot::Px4, "", false, 10.0),
        (Autopilot::Px4, "", true, 10.0),
        (Autopilot::ArduPilot, "", false, 10.0),
        (Autopilot::ArduPilot, "", true, 10.0),
        (Autopilot::Px4, ideal, false, 10.0),
        (Autopilot::Px4, ideal, true, 13.0),
    ] {
        let p = path("paper-repair");
        let mut text = std::fs::read_to_string(&p).unwrap() + extra;
        if row {
            text = from_a_row(&text);
        }
        let mut sc = Scenario::parse(&text, &p).expect("scenario parses");
        sc.sim.autopilot = autopilot;
        let r = sim(&sc, &p);
        let case = format!("{autopilot:?}{extra} row {row}");
        assert_repaired_within(&r, bound);
        // The push must still break the formation (but for ArduCopter from the slots,
        // which stays connected), so that the reconnection is what is measured.
        if row || autopilot == Autopilot::Px4 {
            assert!(r.summary.max_reconnect_s > 0.0, "{case}: not broken");
        }
        assert_eq!(r.summary.lost_vehicles, Some(0), "{case}");
        for id in 1..=5u8 {
            let t = r.trace.iter().rev().find(|t| t.id == id.into()).unwrap();
            assert_eq!(t.slot, usize::from(id - 1), "{case}: {t:?}");
        }
    }
}

/// paper-repair on the fitted vehicles: UAV 3, pushed south at up to 10.3 m/s and 3 m/s^2,
/// crosses the way of UAV 5. Its companion sees that it does not follow its setpoints and
/// says so; UAV 5 takes its acceleration to last and keeps l_min (before: 3.00 m on
/// ArduCopter, docs/algorithm.md §3.24).
#[test]
fn a_push_across_a_neighbours_way_keeps_l_min_on_the_fitted_vehicles() {
    for (autopilot, model) in [
        (Autopilot::ArduPilot, "arducopter"),
        (Autopilot::Px4, "px4"),
    ] {
        let (mut sc, p) = scenario("paper-repair", "");
        sc.sim.autopilot = autopilot;
        sc.vehicle.model = serde_json::from_value(serde_json::json!(model)).unwrap();
        let s = sim(&sc, &p).summary;
        assert!(s.reached_target, "{model}: {s:#?}");
        assert_eq!(s.uav_distance_violations, 0, "{model}: {s:#?}");
    }
}

#[test]
fn link_cut_packet_loss_fc_drop_and_gps_noise_are_survived() {
    // ArduPilot: a 2 s FC link drop is shorter than GUID_TIMEOUT (3 s) and the FC heartbeat
    // timeout (3 s), so the companion resumes. On PX4 it is longer than COM_OF_LOSS_T
    // (1 s): the FC leaves OFFBOARD, and the companion leaves the vehicle to its pilot.
    let (sc, p) = scenario(
        "paper-complex",
        r#"
[sim]
autopilot = "ardupilot"

[[faults]]
kind = "link_cut"
between = [1, 2]
at_s = 30.0
duration_s = 20.0

[[faults]]
kind = "packet_loss"
p = 0.2

[[faults]]
kind = "fc_link_drop"
vehicle = 2
at_s = 40.0
duration_s = 2.0

[[faults]]
kind = "gps_noise"
sigma_m = 1.0
"#,
    );
    let r = sim(&sc, &p);
    assert_repaired(&r);
    // 20% of the peer frames were lost on top of the radio's own losses.
    let s = &r.summary;
    assert!(
        (s.radio_frames_delivered as f64) < 0.85 * s.radio_frames_sent as f64,
        "{s:#?}"
    );
}

/// Records the restarted vehicle's setpoints and reported velocities.
struct Watch {
    k: usize,
    setpoints: Vec<(u64, [f32; 2])>,
    velocity: Vec<(u64, [f32; 2])>,
    /// When the companion (re)started (`BOOT` records), µs.
    boots: Vec<u64>,
    /// Ticks at which the safety layer changed the command (`SAFETY` 1), µs.
    safety: Vec<u64>,
}
impl FrameLog for Watch {
    fn enabled(&self) -> bool {
        true
    }
    fn record(&mut self, vehicle: usize, t_us: u64, link: LogLink, frame: &[u8]) {
        if vehicle != self.k {
            return;
        }
        let Ok((f, _)) = proto::decode(frame) else {
            return;
        };
        match (link, f.msg) {
            (LogLink::FcOut, MavMessage::SET_POSITION_TARGET_LOCAL_NED(d)) => {
                self.setpoints.push((t_us, [d.vx, d.vy]));
            }
            (LogLink::FcIn, MavMessage::GLOBAL_POSITION_INT(d)) => self
                .velocity
                .push((t_us, [f32::from(d.vx) * 0.01, f32::from(d.vy) * 0.01])),
            (LogLink::Decision, MavMessage::NAMED_VALUE_FLOAT(d))
                if d.name.to_str().unwrap_or("").starts_with("BOOT") =>
            {
                self.boots.push(t_us)
            }
            (LogLink::Decision, MavMessage::NAMED_VALUE_FLOAT(d))
                if d.name
                    .to_str()
                    .unwrap_or("")
                    .trim_end_matches(char::from(0))
                    == "SAFETY"
                    && d.value > 0.5 =>
            {
                self.safety.push(t_us)
            }
            _ => {}
        }
    }
}

#[test]
fn a_restarted_daemon_rejoins_without_a_jump_in_its_setpoints() {
    // ArduPilot: GUIDED holds the vehicle while its daemon is down, and the new daemon
    // resumes. (PX4 leaves OFFBOARD after COM_OF_LOSS_T = 1 s, and the restarted daemon then
    // leaves the vehicle to its pilot: docs/deploy.md.)
    let (sc, p) = scenario(
        "paper-complex",
        "\n[sim]\nautopilot = \"ardupilot\"\n[[faults]]\nkind = \"daemon_restart\"\nvehicle = 4\nat_s = 70.0\nduration_s = 1.0\n",
    );
    let r = sc.resolve(sc.seed, Controller::Cmufc, &p).unwrap();
    let mut w = Watch {
        k: 3,
        setpoints: Vec::new(),
        velocity: Vec::new(),
        boots: Vec::new(),
        safety: Vec::new(),
    };
    let res = run_logged(&sc, r, &mut w).unwrap();
    assert_repaired(&res);
    // The first setpoint after the restart is within one step of a_formation (4 m/s^2,
    // 20 Hz) of the velocity the vehicle reports; so is every later change the safety
    // layer did not make (it brakes at once where it must: `SAFETY` records).
    // Faults count from the moment every vehicle is at altitude: the second BOOT is the
    // restart, 1 s after the daemon went down.
    assert_eq!(w.boots.len(), 2, "{:?}", w.boots);
    let restart_us = w.boots[1];
    let after: Vec<_> = w.setpoints.iter().filter(|s| s.0 >= restart_us).collect();
    assert!(!after.is_empty());
    let (t0, sp0) = after[0];
    let (_, v0) = w.velocity.iter().rev().find(|v| v.0 <= *t0).unwrap();
    let step = |a: [f32; 2], b: [f32; 2]| f64::from((a[0] - b[0]).hypot(a[1] - b[1]));
    let bound = 4.0 * 0.05 + 1e-3;
    // Unless the safety layer changed it (safety wins over smoothness): the vehicle flew
    // on for 1 s unled and may have closed on the one ahead; then it only slows down.
    let speed = |a: [f32; 2]| a[0].hypot(a[1]);
    if w.safety.contains(t0) {
        assert!(speed(*sp0) < speed(*v0), "{sp0:?} vs {v0:?}");
    } else {
        assert!(step(*sp0, *v0) <= bound, "{sp0:?} vs {v0:?}");
    }
    let mut smooth = 0;
    for pair in after.windows(2) {
        if !w.safety.contains(&pair[1].0) {
            assert!(step(pair[0].1, pair[1].1) <= bound + 0.05, "{pair:?}");
            smooth += 1;
        }
    }
    // On the fitted ArduCopter (2.5 m/s^2, 2 s of lag) the safety layer trims about two
    // ticks in three of this flight; the rest are checked.
    assert!(smooth > after.len() / 4, "{smooth} of {}", after.len());
    // And no setpoint went out while it was down.
    assert!(
        !w.setpoints
            .iter()
            .any(|s| (restart_us - 1_000_000..restart_us).contains(&s.0))
    );
}

/// A 60-vehicle line, 40 m apart, with R_c = 198 m (`scale-100-line`'s world): about a
/// dozen radio hops end to end, so news of the far end arrives seconds old.
fn long_line(lost: Option<(u8, f64)>) -> SimResult {
    let (mut sc, p) = scenario("scale-100-line", "");
    sc.swarm.uavs = 60;
    // 70 s of formation flight after the 40 s take-off to H = 100 m.
    sc.sim.duration_s = 115.0;
    sc.faults = lost
        .map(|(vehicle, at_s)| cmufc_sitl::faults::FaultSpec::Lost {
            vehicle: vehicle.into(),
            at_s,
        })
        .into_iter()
        .collect();
    sim(&sc, &p)
}

#[test]
fn many_hops_across_nobody_is_taken_for_lost_and_a_real_loss_is_seen_by_all() {
    // Before each vehicle's timeout allowed for its usual relay delay, every vehicle took
    // the far half of such a line for lost on nearly every status (a 100-vehicle line
    // logged 1000-2000 "repair epoch" decisions per vehicle).
    let quiet = long_line(None);
    assert_eq!(quiet.summary.reassignments, 0, "{:#?}", quiet.summary);
    // An end vehicle (the last slot, eleven hops from the other end) lost at 40 s: each of
    // the 59 survivors recomputes once or twice (the swarm status settles on one list), and
    // nobody is taken for lost besides it.
    let r = long_line(Some((60, 40.0)));
    let s = &r.summary;
    assert_eq!(s.lost_vehicles, Some(1));
    assert!(
        (59..=2 * 59).contains(&s.reassignments),
        "{} reassignments: {s:#?}",
        s.reassignments
    );
    assert_eq!(s.uav_distance_violations, 0, "{s:#?}");
}

#[test]
fn a_formation_across_two_banks_flies_and_repairs_as_one_bank_does() {
    // banks-vehicle-loss: vehicle-loss with system ids 252-254 of bank 0 and 1-2 of bank 1
    // (ids 257, 258), three vehicles of one bank and two of the next, the apex lost at 60 s.
    let (one, p) = scenario("vehicle-loss", "");
    let (two, q) = scenario("banks-vehicle-loss", "");
    let (a, b) = (sim(&one, &p), sim(&two, &q));
    let ids: Vec<u16> = b.resolved.ids.iter().map(|id| id.get()).collect();
    assert_eq!(ids, [252, 253, 254, 257, 258]);
    assert_repaired(&b);
    // The same flight, vehicle for vehicle: only the names differ (and the bytes of the
    // texts that carry them).
    assert_eq!(a.trace.len(), b.trace.len());
    for (x, y) in a.trace.iter().zip(&b.trace) {
        assert_eq!(
            (x.t, x.north, x.east, x.slot),
            (y.t, y.north, y.east, y.slot)
        );
    }
    let (sa, sb) = (&a.summary, &b.summary);
    assert_eq!(sa.time_to_target_s, sb.time_to_target_s);
    assert_eq!(
        (sa.repairs, sa.reassignments),
        (sb.repairs, sb.reassignments)
    );
    assert_eq!(
        (
            sa.radio_frames_sent,
            sa.radio_frames_delivered,
            sa.min_uav_distance_m
        ),
        (
            sb.radio_frames_sent,
            sb.radio_frames_delivered,
            sb.min_uav_distance_m
        )
    );
    // The forwarded FC names nobody across banks: refused with a reason.
    let text = std::fs::read_to_string(&q).unwrap() + "\n[sim]\nforward_fc = true\n";
    let e = Scenario::parse(&text, &q).unwrap_err();
    assert!(e.to_string().contains("sim.forward_fc"), "{e}");
}
