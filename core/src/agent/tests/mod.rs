use super::*;
use crate::formation::{Shape, Topology};
use crate::geo::ne;
use crate::gossip::NO_NEWS;
use crate::mission::{Controller, Mission};
use crate::params::{ChannelParams, LawParams};
use crate::proto::{COMP_AUTOPILOT, COMP_ONBOARD, MavHeader};
use crate::swarm_id::bank0;
use mavlink::dialects::ardupilotmega::{
    HEARTBEAT_DATA, MavAutopilot, MavModeFlag, MavState, MavType,
};

/// A V of `uavs` at `spacing_m`, flying `target_m` east over open ground.
fn open_v(uavs: usize, spacing_m: f64, target_m: f64) -> Arc<LawContext> {
    let m = Mission {
        origin: GeoOrigin::default(),
        altitude_m: 100.0,
        start: ne(0.0, 0.0),
        target: ne(0.0, target_m),
        uavs,
        shape: Shape::V,
        topology: Topology::Tree,
        spacing_m,
        min_spacing_m: 20.0,
        obstacles: vec![],
        interferers: vec![],
        arrival_radius_m: 10.0,
        controller: Controller::Cmufc,
        law: LawParams::default(),
        channel: ChannelParams::default(),
        homes: Vec::new(),
        sense_interference: false,
    };
    Arc::new(LawContext::new(&m).unwrap())
}

pub(super) fn agent() -> Agent {
    Agent::new(
        open_v(3, 40.0, 500.0),
        AgentConfig::new(2.into(), bank0(&[1, 2, 3])),
    )
    .unwrap()
}

fn gpi(a: &Agent, n: f64, e: f64, vx: i16) -> MavMessage {
    let (lat, lon, alt) = a.origin().to_mavlink_int([n, e, -100.0]);
    MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        time_boot_ms: 0,
        lat,
        lon,
        alt,
        relative_alt: 100_000,
        vx,
        vy: 0,
        vz: 0,
        hdg: 0,
    })
}
fn fc() -> MavHeader {
    MavHeader {
        system_id: 2,
        component_id: COMP_AUTOPILOT,
        sequence: 0,
    }
}
/// Our own FC (vehicle 2).
fn fc_own() -> MavHeader {
    fc()
}
pub(super) fn peer(id: u32) -> MavHeader {
    MavHeader {
        system_id: id,
        component_id: COMP_ONBOARD,
        sequence: 0,
    }
}

#[test]
fn setpoint_is_velocity_only_in_local_ned_for_our_fc() {
    let mut a = agent();
    let m = gpi(&a, -20.0, -20.0, 0);
    a.handle_fc(0.0, &fc(), &m);
    let TickResult::Setpoint(sp, _) = a.tick(0.05) else {
        panic!("no setpoint");
    };
    assert_eq!(sp.type_mask.bits(), 0x0DC7);
    assert_eq!(sp.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
    assert_eq!((sp.target_system, sp.target_component), (2, 1));
    assert!(sp.vx.is_finite() && sp.vy.is_finite() && sp.vz.abs() < 0.1);
}

#[test]
fn no_setpoint_from_a_stale_or_missing_own_state() {
    let mut a = agent();
    assert_eq!(a.tick(0.0), TickResult::NoOwnState);
    let m = gpi(&a, 0.0, 0.0, 0);
    a.handle_fc(1.0, &fc(), &m);
    assert!(matches!(a.tick(1.2), TickResult::Setpoint(..)));
    assert_eq!(a.tick(1.31), TickResult::NoOwnState);
    assert!(a.peer_position(1.31).is_none());
}

#[test]
fn peer_states_are_extrapolated_within_the_bound_only() {
    let mut a = agent();
    let m = gpi(&a, 0.0, 100.0, 1000); // 10 m/s north
    a.handle_peer(5.0, &peer(3), &m);
    let v = a.peer_view(2, 5.4).unwrap();
    assert!((v.pos.x - 4.0).abs() < 0.05, "{v:?}");
    assert!(a.peer_view(2, 5.51).is_none());
}

#[test]
fn boundary_rejects_are_counted() {
    let mut a = agent();
    let good = gpi(&a, 0.0, 0.0, 0);
    // A peer that claims our id, one that is not in the formation, a foreign FC.
    a.handle_peer(0.0, &peer(2), &good);
    a.handle_peer(0.0, &peer(9), &good);
    a.handle_fc(0.0, &peer(2), &good);
    // Absurd values: null island, 10 000 km away, and 300 m/s.
    let mut bad = gpi(&a, 0.0, 0.0, 0);
    if let MavMessage::GLOBAL_POSITION_INT(d) = &mut bad {
        d.lat = 0;
        d.lon = 0;
    }
    a.handle_peer(0.0, &peer(1), &bad);
    let far = gpi(&a, 1.0e7, 0.0, 0);
    a.handle_fc(0.0, &fc(), &far);
    let fast = gpi(&a, 0.0, 0.0, 30000);
    a.handle_fc(0.0, &fc(), &fast);
    assert_eq!(a.rejects.spoofed_own_id, 1);
    assert_eq!(a.rejects.unknown_peer, 1);
    assert_eq!(a.rejects.foreign_fc, 1);
    assert_eq!(a.rejects.bad_value, 3);
    assert!(a.own_state().is_none());
    assert!(a.peer_view(0, 0.0).is_none());
}

/// `gpi` with its `time_boot_ms`.
pub(super) fn gpi_at(a: &Agent, n: f64, e: f64, time_boot_ms: u32) -> MavMessage {
    let mut m = gpi(a, n, e, 0);
    if let MavMessage::GLOBAL_POSITION_INT(d) = &mut m {
        d.time_boot_ms = time_boot_ms;
    }
    m
}

#[test]
fn a_peer_claiming_our_id_is_refused_and_changes_nothing() {
    // Given agent 2 with a fresh own state.
    let mut a = agent();
    a.handle_fc(0.0, &fc(), &gpi_at(&a, 5.0, 5.0, 100));
    let before = a.own_state();
    // When a peer frame claims system id 2, from the FC's component or ours.
    for comp in [COMP_ONBOARD, COMP_AUTOPILOT] {
        let h = MavHeader {
            system_id: 2,
            component_id: comp,
            sequence: 0,
        };
        let m = gpi_at(&a, 900.0, 0.0, 200);
        assert_eq!(a.accept_peer(0.01, &h, &m), Err(Reject::SpoofedOwnId));
    }
    // Then it is counted and neither our state nor any peer's moved.
    assert_eq!(a.rejects.spoofed_own_id, 2);
    assert_eq!(a.own_state(), before);
    assert!((0..3).all(|k| a.peer_view(k, 0.01).is_none() || k == 1));
}

#[test]
fn duplicated_and_out_of_order_positions_are_refused_per_sender() {
    let mut a = agent();
    let p = peer(3);
    assert_eq!(a.accept_peer(1.0, &p, &gpi_at(&a, 10.0, 0.0, 5000)), Ok(()));
    // The same time again (a duplicate), and an older one (reordered).
    let dup = gpi_at(&a, 99.0, 0.0, 5000);
    let old = gpi_at(&a, 98.0, 0.0, 4900);
    assert_eq!(a.accept_peer(1.05, &p, &dup), Err(Reject::Duplicate));
    assert_eq!(a.accept_peer(1.06, &p, &old), Err(Reject::OutOfOrder));
    // Another sender's clock is its own.
    assert_eq!(a.accept_peer(1.07, &peer(1), &old), Ok(()));
    // Newer passes; the state is the newer one.
    assert_eq!(a.accept_peer(1.1, &p, &gpi_at(&a, 11.0, 0.0, 5100)), Ok(()));
    assert!((a.peer_view(2, 1.1).unwrap().pos.x - 11.0).abs() < 0.01);
    // The FC's stream is checked the same way.
    assert_eq!(a.accept_fc(1.0, &fc(), &gpi_at(&a, 0.0, 0.0, 700)), Ok(()));
    assert_eq!(
        a.accept_fc(1.02, &fc(), &gpi_at(&a, 0.0, 0.0, 700)),
        Err(Reject::Duplicate)
    );
    assert_eq!(
        a.accept_fc(1.04, &fc(), &gpi_at(&a, 0.0, 0.0, 600)),
        Err(Reject::OutOfOrder)
    );
    assert_eq!(a.rejects.duplicate, 2);
    assert_eq!(a.rejects.out_of_order, 2);
}

#[test]
fn a_restarted_sender_is_believed_after_a_silence() {
    // Given a peer heard at time_boot_ms 60 000.
    let mut a = agent();
    let p = peer(3);
    a.accept_peer(10.0, &p, &gpi_at(&a, 0.0, 0.0, 60_000))
        .unwrap();
    // When it restarts and talks from 500 ms again: refused until it has been
    // unheard (nothing accepted) for SENDER_RESTART_S, then believed.
    let m = gpi_at(&a, 1.0, 0.0, 500);
    assert_eq!(a.accept_peer(10.5, &p, &m), Err(Reject::OutOfOrder));
    assert_eq!(
        a.accept_peer(10.0 + SENDER_RESTART_S + 0.01, &p, &m),
        Ok(())
    );
}

#[test]
fn absurd_times_and_values_are_refused() {
    let mut a = agent();
    let p = peer(3);
    a.accept_peer(1.0, &p, &gpi_at(&a, 0.0, 0.0, 1000)).unwrap();
    // 1000 s ahead after 0.1 s: implausible.
    let m = gpi_at(&a, 0.0, 0.0, 1_001_000);
    assert_eq!(a.accept_peer(1.1, &p, &m), Err(Reject::BadTime));
    let m = gpi_at(&a, 0.0, 0.0, u32::MAX);
    assert_eq!(a.accept_peer(1.2, &p, &m), Err(Reject::BadTime));
    // Altitude 100 km, a vertical speed of 300 m/s, extremes of every field.
    let mut high = gpi_at(&a, 0.0, 0.0, 1100);
    if let MavMessage::GLOBAL_POSITION_INT(d) = &mut high {
        d.alt = 100_000_000;
    }
    assert_eq!(a.accept_peer(1.3, &p, &high), Err(Reject::BadValue));
    let mut climb = gpi_at(&a, 0.0, 0.0, 1200);
    if let MavMessage::GLOBAL_POSITION_INT(d) = &mut climb {
        d.vz = 30_000;
    }
    assert_eq!(a.accept_peer(1.4, &p, &climb), Err(Reject::BadValue));
    for (lat, lon, alt) in [
        (i32::MAX, i32::MAX, i32::MAX),
        (i32::MIN, i32::MIN, i32::MIN),
        (900_000_000, 1_800_000_000, 0),
        (-900_000_000, -1_800_000_000, -1),
    ] {
        let m = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: 1300,
            lat,
            lon,
            alt,
            relative_alt: i32::MIN,
            vx: i16::MIN,
            vy: i16::MAX,
            vz: i16::MIN,
            hdg: u16::MAX,
        });
        assert!(a.accept_peer(1.5, &p, &m).is_err());
        assert!(a.accept_fc(1.5, &fc(), &m).is_err());
    }
    assert_eq!(a.rejects.bad_time, 2);
    assert!(a.rejects.bad_value >= 10, "{:?}", a.rejects);
    // The agent still ticks without a panic and holds no state from any of it.
    assert_eq!(a.tick(1.6), TickResult::NoOwnState);
    assert!((a.peer_view(2, 1.45).unwrap().pos.norm()) < 0.01);
}

#[test]
fn a_swarm_status_with_an_absurd_leader_is_refused() {
    // Found by the ingest harness (core/src/ingest.rs): one finite but absurd status
    // (speed 1e29 m/s) sent the virtual leader to the end of the route.
    use crate::gossip::SwarmStatus;
    let mut a = agent();
    let st = |sigma: f32, speed: f32, scale: f32| {
        SwarmStatus {
            started: true,
            flying: true,
            adrift: false,
            arrived: false,
            epoch: 0,
            sigma,
            speed,
            scale,
            ages_ds: vec![0, 0, 0],
            occupant: vec![0, 1, 2],
            page: None,
        }
        .to_message()
    };
    for (sigma, speed, scale) in [
        (10.0, 1.0e29, 1.0),
        (10.0, -5.0, 1.0),
        (1.0e9, 5.0, 1.0),
        (-1.0, 5.0, 1.0),
        (10.0, 5.0, 0.0),
        (10.0, 5.0, 7.0),
    ] {
        assert_eq!(
            a.accept_peer(1.0, &peer(1), &st(sigma, speed, scale)),
            Err(Reject::BadStatus),
            "{sigma} {speed} {scale}"
        );
    }
    assert_eq!(a.rejects.bad_status, 6);
    assert_eq!(a.accept_peer(1.1, &peer(1), &st(10.0, 5.0, 0.8)), Ok(()));
}

#[test]
fn a_flooding_peer_is_rate_limited_and_others_are_not() {
    // Given peer 3 sending 1000 heartbeats within 10 ms, and peer 1 at its normal rate.
    let mut a = agent();
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
    let mut passed = 0;
    for i in 0..1000 {
        if a.accept_peer(2.0 + i as f64 * 1e-5, &peer(3), &hb).is_ok() {
            passed += 1;
        }
    }
    // Then only the burst (plus the trickle refilled meanwhile) passes.
    let cfg = AgentConfig::new(2.into(), bank0(&[1, 2, 3]));
    assert!(passed <= cfg.peer_burst as usize + 2, "{passed}");
    assert_eq!(a.rejects.flood, 1000 - passed as u64);
    // Peer 1 is unaffected, and peer 3 is heard again once it slows down.
    assert_eq!(a.accept_peer(2.01, &peer(1), &hb), Ok(()));
    assert_eq!(a.accept_peer(2.1, &peer(3), &hb), Ok(()));
    // A normal stream (30 frames/s for 10 s) is never limited.
    let mut b = agent();
    for i in 0..300 {
        assert_eq!(b.accept_peer(i as f64 / 30.0, &peer(3), &hb), Ok(()));
    }
}

#[test]
fn leader_waits_for_every_slot_and_readiness_relays_across_hops() {
    // Given agent 2 of {1, 2, 3}, ready, hearing only vehicle 1.
    let mut a = agent();
    let m = gpi(&a, 0.0, 0.0, 0);
    a.handle_fc(0.0, &fc(), &m);
    a.set_ready(0.0, true);
    assert!(matches!(a.tick(0.05), TickResult::Setpoint(..)));
    assert!(!a.started());
    // When 1 says it is ready, 3 is still unknown: the leader waits.
    let hb = |mask: u32, active: bool| {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: mask,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: if active {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        })
    };
    a.handle_peer(0.06, &peer(1), &hb(0b001, true));
    a.handle_fc(0.09, &fc(), &m);
    a.tick(0.1);
    assert!(!a.started());
    // Then 1 relays that 3 (slot 2) is ready too: the gate opens.
    a.handle_peer(0.11, &peer(1), &hb(0b101, true));
    a.handle_fc(0.14, &fc(), &m);
    a.tick(0.15);
    assert!(a.started());
    // Our own heartbeat relays all three.
    let MavMessage::HEARTBEAT(h) = a.heartbeat(0.15) else {
        panic!()
    };
    assert_eq!(h.custom_mode, 0b111);
    assert_eq!(h.system_status, MavState::MAV_STATE_ACTIVE);
}

#[test]
fn leader_starts_without_a_silent_peer_after_the_gate_timeout() {
    let mut a = agent();
    a.set_ready(0.0, true);
    let m = gpi(&a, 0.0, 0.0, 0);
    a.handle_fc(119.9, &fc(), &m);
    a.tick(119.95);
    assert!(!a.started());
    a.handle_fc(120.0, &fc(), &m);
    a.tick(120.05);
    assert!(a.started());
}

fn agent5(sysid: u8) -> Agent {
    let ctx = open_v(5, 60.0, 1000.0);
    Agent::new(ctx, AgentConfig::new(sysid.into(), bank0(&[1, 2, 3, 4, 5]))).unwrap()
}

/// Runs agent `sysid` of five for 4 s: everyone in its slot and ready; vehicle 1 goes
/// silent at 1 s. Each peer period's frames arrive in the order `perm` gives.
fn fly_with_a_loss(sysid: u8, perm: &[usize]) -> Assignment {
    let mut a = agent5(sysid);
    let ctx = a.context().clone();
    let st = a.law_state().clone();
    let slot = |k: usize| ctx.desired_slot(&st, k);
    let ready = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    });
    a.set_ready(0.0, true);
    let me = usize::from(sysid - 1);
    for step in 0..80 {
        let t = f64::from(step) * 0.05;
        let p = slot(me);
        let own = gpi(&a, p.x, p.y, 0);
        let h = MavHeader {
            system_id: u32::from(sysid),
            component_id: COMP_AUTOPILOT,
            sequence: 0,
        };
        a.handle_fc(t, &h, &own);
        if step % 2 == 0 {
            for &k in perm {
                if k == me || (k == 0 && t >= 1.0) {
                    continue;
                }
                let q = slot(k);
                let m = gpi(&a, q.x, q.y, 0);
                a.handle_peer(t, &peer(k as u32 + 1), &m);
                a.handle_peer(t, &peer(k as u32 + 1), &ready);
            }
        }
        a.tick(t);
    }
    a.assignment().clone()
}

#[test]
fn a_vehicle_repaired_around_but_still_heard_is_kept_clear_of() {
    // Vehicle 1's companion says STANDBY from 1 s on (its pilot took over) but its
    // position is still heard: 6 m east of vehicle 2, hovering.
    let mut a = agent5(2);
    let ctx = a.context().clone();
    let st = a.law_state().clone();
    let slot = |k: usize| ctx.desired_slot(&st, k);
    let hb = |active: bool| {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: if active {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        })
    };
    a.set_ready(0.0, true);
    let me = slot(1);
    let own_hdr = fc();
    let mut last = None;
    for step in 0..80 {
        let t = f64::from(step) * 0.05;
        a.handle_fc(t, &own_hdr, &gpi_at(&a, me.x, me.y, (t * 1000.0) as u32));
        if step % 2 == 0 {
            for k in [0usize, 2, 3, 4] {
                // (Hovering there from the start: a jump to it would be refused as
                // implausible.)
                let q = if k == 0 { me + ne(0.0, 6.0) } else { slot(k) };
                let p = peer(k as u32 + 1);
                a.handle_peer(t, &p, &gpi_at(&a, q.x, q.y, (t * 1000.0) as u32));
                a.handle_peer(t, &p, &hb(k != 0 || t < 1.0));
            }
        }
        last = Some(a.tick(t));
    }
    // Repaired around: it holds no slot, but the safety layer still sees it.
    assert_eq!(a.assignment().slot_of[0], None);
    let Some(TickResult::Setpoint(_, out)) = last else {
        panic!("{last:?}")
    };
    assert!(out.safety_active, "{out:?}");
}

use proptest::prelude::*;

proptest! {
    /// Every daemon computes the same assignment whatever order the peer states arrive
    /// in, and every daemon computes the same one as the others.
    #[test]
    fn every_daemon_agrees_whatever_the_arrival_order(
        perm in Just((0..5usize).collect::<Vec<_>>()).prop_shuffle(),
    ) {
        let reference = fly_with_a_loss(2, &[0, 1, 2, 3, 4]);
        prop_assert!(!reference.moves.is_empty());
        prop_assert_eq!(reference.occupant[0], Some(1));
        for sysid in 2..=5 {
            prop_assert_eq!(&fly_with_a_loss(sysid, &perm), &reference);
        }
    }
}

mod banks;
mod ghosts;
mod news;
mod paging;

#[test]
fn from_homes_the_leader_waits_for_the_assembly_which_starts_at_the_gate() {
    // Three vehicles in a row 20 m apart, 100 m short of the start.
    let mut m = open_v(3, 40.0, 500.0).mission.clone();
    let probe = LawContext::new(&m).unwrap();
    m.homes = crate::assembly::row(3, 20.0, ne(0.0, -100.0), std::f64::consts::FRAC_PI_2);
    crate::assembly::order_homes(&mut m.homes, &probe.start_slots());
    let ctx = Arc::new(LawContext::new(&m).unwrap());
    let plan = ctx.assembly.clone().unwrap();
    let mut a = Agent::new(ctx, AgentConfig::new(2.into(), bank0(&[1, 2, 3]))).unwrap();
    let home = plan.homes[1];
    let own = gpi(&a, home.x, home.y, 0);
    // Before the gate: held above its home.
    a.set_ready(0.0, true);
    a.handle_fc(1.0, &fc(), &own);
    let TickResult::Setpoint(_, out) = a.tick(1.0) else {
        panic!("a setpoint")
    };
    assert!(a.assembling(1.0) && !a.started());
    assert!((out.slot_pos - home).norm() < 1e-9, "{out:?}");
    // Set down at its home; within the tolerance: half of (20 / sqrt 2 - l_min).
    let (off, tol) = a.home_offset().unwrap();
    assert!(off < 0.01 && (tol - (20.0 / 2f64.sqrt() - 10.0) / 2.0).abs() < 1e-9);
    // The gate opens (its timeout: the peers are silent here): the assembly starts there,
    // the leader waits through it, then flies.
    let gate = AgentConfig::new(2.into(), bank0(&[1, 2, 3])).start_gate_timeout_s;
    a.handle_fc(gate, &fc(), &own);
    a.tick(gate);
    assert!(a.started() && a.assembling(gate));
    let t = gate + plan.duration_s / 2.0;
    a.handle_fc(t, &fc(), &own);
    let TickResult::Setpoint(_, out) = a.tick(t) else {
        panic!("a setpoint")
    };
    let half = home + (plan.slots[1] - home) * 0.5;
    assert!((out.slot_pos - half).norm() < 1e-6, "{out:?}");
    assert!(out.leader_pos.norm() < 1e-6, "the leader waits: {out:?}");
    let done = gate + plan.duration_s + 0.1;
    a.handle_fc(done, &fc(), &own);
    a.tick(done);
    assert!(!a.assembling(done));
    // A vehicle set down 5 m from its home is beyond it.
    let mut b = Agent::new(a.ctx.clone(), AgentConfig::new(2.into(), bank0(&[1, 2, 3]))).unwrap();
    let off_home = gpi(&b, home.x + 5.0, home.y, 0);
    b.handle_fc(1.0, &fc(), &off_home);
    let (off, tol) = b.home_offset().unwrap();
    assert!((off - 5.0).abs() < 0.1 && off > tol, "{off} {tol}");
}

#[test]
fn a_vehicle_pushed_off_its_setpoints_says_it_is_adrift_and_a_peer_adrift_counts_its_acceleration()
{
    use crate::gossip::SwarmStatus;
    // Our vehicle, told to hover, accelerates south at 3 m/s^2 (`follow`).
    let mut a = agent();
    let status_adrift = |a: &mut Agent, t: f64| {
        let Some(MavMessage::V2_EXTENSION(d)) = a.swarm_status(t) else {
            panic!("no status")
        };
        SwarmStatus::from_extension(&d, 3).unwrap().adrift
    };
    let mut first = None;
    for step in 0..30 {
        let t = f64::from(step) * 0.05;
        let mut m = gpi_at(&a, -1.5 * t * t, 0.0, (t * 1000.0) as u32);
        if let MavMessage::GLOBAL_POSITION_INT(d) = &mut m {
            d.vx = (-300.0 * t) as i16;
        }
        a.accept_fc(t, &fc_own(), &m).unwrap();
        a.tick(t);
        a.note_setpoint(t, ne(0.0, 0.0));
        if a.adrift() && first.is_none() {
            first = Some(t);
            assert!(status_adrift(&mut a, t));
        }
    }
    assert!(first.is_some_and(|t| t <= 1.0), "{first:?}");

    // A peer (vehicle 1) heard accelerating north at 3 m/s^2 counts in our safety layer only
    // while its status says adrift.
    let mut b = agent();
    let st = |adrift: bool| {
        SwarmStatus {
            started: false,
            flying: true,
            adrift,
            arrived: false,
            epoch: 0,
            sigma: 0.0,
            speed: 0.0,
            scale: 1.0,
            ages_ds: vec![0, 0, 0],
            occupant: vec![0, 1, 2],
            page: None,
        }
        .to_message()
    };
    for step in 0..20 {
        let t = f64::from(step) * 0.1;
        let mut m = gpi_at(&b, 1.5 * t * t, 0.0, (t * 1000.0) as u32);
        if let MavMessage::GLOBAL_POSITION_INT(d) = &mut m {
            d.vx = (300.0 * t) as i16;
        }
        b.accept_peer(t, &peer(1), &m).unwrap();
        b.accept_peer(t, &peer(1), &st(step >= 10)).unwrap();
        if step == 9 {
            assert_eq!(b.drift_accel(0, t), Ne::zeros());
        }
    }
    let acc = b.drift_accel(0, 1.9);
    assert!((acc - ne(3.0, 0.0)).norm() < 0.2, "{acc:?}");
    assert_eq!(
        b.drift_accel(0, 3.0),
        Ne::zeros(),
        "news of it older than 1 s"
    );
}

#[test]
fn a_relay_in_a_lower_slot_that_hears_the_root_is_followed() {
    use crate::gossip::SwarmStatus;
    // Vehicle 3 (slot 2) hears only vehicle 5 (slot 4, lower in the layering), whose
    // status says it has fresh news of the root (vehicle 1): 5's copy of the leader
    // follows the root's, so 3's follows 5's. Without news of a vehicle above slot 2 in
    // 5's status, 3 keeps its own copy (paper-repair, docs/algorithm.md §3.24).
    let run = |root_age: u8| {
        let mut a = agent5(3);
        a.set_ready(0.0, true);
        let status = |t: f64| {
            SwarmStatus {
                started: true,
                flying: true,
                adrift: false,
                arrived: false,
                epoch: 0,
                sigma: (50.0 + 8.0 * t) as f32,
                speed: 8.0,
                scale: 1.0,
                ages_ds: vec![root_age, NO_NEWS, 0, NO_NEWS, 0],
                occupant: vec![0, 1, 2, 3, 4],
                page: None,
            }
            .to_message()
        };
        let own = a.context().desired_slot(a.law_state(), 2);
        let fc3 = MavHeader {
            system_id: 3,
            component_id: COMP_AUTOPILOT,
            sequence: 0,
        };
        a.handle_fc(0.0, &fc3, &gpi(&a, own.x, own.y, 0));
        a.handle_peer(0.0, &peer(5), &status(0.0));
        // The gate opens by joining 5's copy (sigma 50 m); one step moves it on.
        let _ = a.tick(0.0);
        let start = a.law_state().sigma;
        assert!((start - 50.0).abs() < 1.0, "{start}");
        for step in 1..=30 {
            let t = f64::from(step) * 0.1;
            a.handle_peer(t, &peer(5), &status(t));
        }
        a.law_state().sigma
    };
    let via = run(0);
    assert!(
        via > 65.0,
        "followed the relay to {via} m (its copy at 74 m)"
    );
    let alone = run(NO_NEWS);
    assert!((alone - 50.0).abs() < 1.0, "kept its own copy: {alone} m");
}

#[test]
fn the_leader_waits_while_a_peer_says_it_is_adrift() {
    use crate::gossip::SwarmStatus;
    let mut a = agent5(2);
    a.set_ready(0.0, true);
    let own = a.context().desired_slot(a.law_state(), 1);
    a.handle_fc(0.0, &fc(), &gpi(&a, own.x, own.y, 0));
    let status = |adrift: bool| {
        SwarmStatus {
            started: true,
            flying: true,
            adrift,
            arrived: false,
            epoch: 0,
            sigma: 10.0,
            speed: 0.0,
            scale: 1.0,
            ages_ds: vec![0, 0, 0, 0, 0],
            occupant: vec![0, 1, 2, 3, 4],
            page: None,
        }
        .to_message()
    };
    a.handle_peer(0.0, &peer(3), &status(false));
    let _ = a.tick(0.0);
    assert!(!a.leader_waits(0.0), "nobody cut off, nobody adrift");
    a.handle_peer(0.1, &peer(3), &status(true));
    assert!(a.leader_waits(0.1));
    assert!(a.leader_waits(0.1 + ADRIFT_NEWS_S));
    assert!(
        !a.leader_waits(0.2 + ADRIFT_NEWS_S),
        "its news of being adrift is old"
    );
}
