use super::*;
use crate::formation::{Shape, Topology};
use crate::geo::ne;
use crate::gossip::NO_NEWS;
use crate::mission::{Controller, Mission};
use crate::params::{ChannelParams, LawParams};
use crate::proto::{COMP_AUTOPILOT, COMP_ONBOARD, MavHeader};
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
    };
    Arc::new(LawContext::new(&m).unwrap())
}

pub(super) fn agent() -> Agent {
    Agent::new(open_v(3, 40.0, 500.0), AgentConfig::new(2, vec![1, 2, 3])).unwrap()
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
fn gpi_at(a: &Agent, n: f64, e: f64, time_boot_ms: u32) -> MavMessage {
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
            epoch: 0,
            sigma,
            speed,
            scale,
            ages_ds: vec![0, 0, 0],
            occupant: vec![0, 1, 2],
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
    let cfg = AgentConfig::new(2, vec![1, 2, 3]);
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
    Agent::new(ctx, AgentConfig::new(sysid, vec![1, 2, 3, 4, 5])).unwrap()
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

#[test]
fn a_vehicle_many_hops_away_is_alive_while_its_old_news_is_renewed() {
    use crate::gossip::SwarmStatus;
    // Vehicle 2 hears of vehicle 5 only through 3's status, 2.5 s old on arrival
    // (a dozen radio hops), renewed every 0.1 s.
    let mut a = agent5(2);
    let status = |age5: u8| {
        SwarmStatus {
            started: false,
            flying: true,
            epoch: 0,
            sigma: 0.0,
            speed: 0.0,
            scale: 1.0,
            ages_ds: vec![NO_NEWS, NO_NEWS, 0, NO_NEWS, age5],
            occupant: vec![0, 1, 2, 3, 4],
        }
        .to_message()
    };
    for step in 1..=100 {
        let t = f64::from(step) * 0.1;
        a.handle_peer(t, &peer(3), &status(25));
        // A fixed 1.5 s age limit would take it for lost on every status.
        assert!(a.news_fresh(4, t, true), "lost at {t} s");
    }
    // It falls silent at 10 s (its last news is as of 7.5 s): 3's news of it only
    // ages, though, rounded, now and then arrives a tenth younger than before. Lost
    // once 1.5 s + (2.5 - 0.5) s have passed since its last news (by then as of
    // 7.6 s), so at 11.2 s, and not back.
    let mut lost_at = None;
    for step in 101..=200 {
        let t = f64::from(step) * 0.1;
        let age = (25 + (step - 100) - (step % 7 == 0) as i32) as u8;
        a.handle_peer(t, &peer(3), &status(age));
        let alive = a.news_fresh(4, t, lost_at.is_none());
        match lost_at {
            None if !alive => lost_at = Some(t),
            Some(_) => assert!(!alive, "back at {t} s"),
            None => {}
        }
    }
    let lost_at = lost_at.expect("lost");
    assert!((11.1..=11.3).contains(&lost_at), "lost at {lost_at} s");
}

#[test]
fn news_of_a_silent_vehicle_dies_out_between_relaying_peers() {
    // Vehicles 2 and 3 relay each other's status every 0.1 s, 7 ms in flight; vehicle 1
    // was heard once, at t = 0, and never again.
    let mut a = agent5(2);
    let mut b = agent5(3);
    let m = gpi(&a, 0.0, 0.0, 0);
    a.handle_peer(0.0, &peer(1), &m);
    for step in 1..400 {
        let t = f64::from(step) * 0.1;
        let sa = a.swarm_status(t).unwrap();
        let sb = b.swarm_status(t + 0.05).unwrap();
        b.handle_peer(t + 0.007, &peer(2), &sa);
        a.handle_peer(t + 0.057, &peer(3), &sb);
    }
    // 40 s later both know it is at least 25 s old (the relay limit), not a few seconds.
    for ag in [&a, &b] {
        let age = 40.0 - ag.news[0].t;
        assert!(age >= 25.0, "news of vehicle 1 is only {age} s old");
    }
}

/// Vehicle 2 (us) and 3 to 5 fly their slots, `alt_m` above the origin; vehicle 1 is
/// heard, hovering in its slot, except from `silent_at` to `back_at` (s). Returns the agent
/// after 6 s and the ghost events.
fn fly_past_a_silent_peer(silent_at: f64, back_at: f64, alt_m: f64) -> (Agent, Vec<GhostEvent>) {
    fly_past_a_silent_peer_with(None, silent_at, back_at, alt_m, 0.0)
}

/// [`fly_past_a_silent_peer`], vehicle 1 also sending `plan` while heard, and its FC's
/// positions forwarded to the radio (component 1) until `fc_until` s, 0.5 m east of its
/// slot.
fn fly_past_a_silent_peer_with(
    plan: Option<crate::gossip::SilentPlan>,
    silent_at: f64,
    back_at: f64,
    alt_m: f64,
    fc_until: f64,
) -> (Agent, Vec<GhostEvent>) {
    let mut a = agent5(2);
    let ctx = a.context().clone();
    let st = a.law_state().clone();
    let slot = |k: usize| ctx.desired_slot(&st, k);
    a.set_ready(0.0, true);
    let me = slot(1);
    let own_hdr = fc();
    let mut events = Vec::new();
    for step in 0..120 {
        let t = f64::from(step) * 0.05;
        a.handle_fc(t, &own_hdr, &gpi_at(&a, me.x, me.y, (t * 1000.0) as u32));
        if step % 2 == 0 {
            if t < fc_until {
                let q = slot(0);
                let mut m = gpi_at(&a, q.x, q.y + 0.5, (t * 1000.0) as u32);
                if let MavMessage::GLOBAL_POSITION_INT(d) = &mut m {
                    d.relative_alt = (alt_m * 1000.0) as i32;
                    d.alt = a.origin().to_mavlink_int([q.x, q.y, -alt_m]).2;
                }
                let fc = MavHeader {
                    component_id: COMP_AUTOPILOT,
                    ..peer(1)
                };
                assert_eq!(a.accept_peer(t, &fc, &m), Ok(()));
            }
            for k in 0usize..5 {
                if k == 1 || (k == 0 && (silent_at..back_at).contains(&t)) {
                    continue;
                }
                let q = slot(k);
                let p = peer(k as u32 + 1);
                let mut m = gpi_at(&a, q.x, q.y, (t * 1000.0) as u32);
                if let MavMessage::GLOBAL_POSITION_INT(d) = &mut m {
                    d.relative_alt = (alt_m * 1000.0) as i32;
                    let (_, _, alt) = a.origin().to_mavlink_int([q.x, q.y, -alt_m]);
                    d.alt = alt;
                }
                a.handle_peer(t, &p, &m);
                if let (0, Some(plan)) = (k, &plan) {
                    assert_eq!(a.accept_peer(t, &p, &plan.to_message()), Ok(()));
                }
            }
        }
        a.tick(t);
        events.extend(a.take_ghost_events());
    }
    (a, events)
}

#[test]
fn a_peer_silent_in_the_air_is_kept_clear_of_until_heard_again() {
    let (a, ev) = fly_past_a_silent_peer(2.0, 100.0, 100.0);
    // Silent after the lost timeout (1.5 s of no news from anyone): once.
    assert!(
        matches!(ev.as_slice(), [GhostEvent::Silent { sysid: 1, half_width, .. }]
            if *half_width >= GHOST_SLACK_M),
        "{ev:?}"
    );
    assert!(!a.ghosts().is_empty());
    // Heard again 2 s later: no longer a hazard of its own.
    let (a, ev) = fly_past_a_silent_peer(1.0, 4.0, 100.0);
    assert!(
        matches!(
            ev.as_slice(),
            [
                GhostEvent::Silent { sysid: 1, .. },
                GhostEvent::Heard { sysid: 1 }
            ]
        ),
        "{ev:?}"
    );
    assert!(a.ghosts().is_empty());
    // Hovering (no velocity, no setpoint heard): a point, widened by a turn it might
    // make at the braking deceleration during the coast.
    let GhostEvent::Silent {
        segment: (p, q),
        half_width,
        ..
    } = fly_past_a_silent_peer(2.0, 100.0, 100.0).1[0]
    else {
        unreachable!()
    };
    assert_eq!(p, q);
    let b = a.law_state().braking;
    let turn = 0.5 * b.brake * GHOST_COAST_S * GHOST_COAST_S;
    assert!(
        (half_width - GHOST_SLACK_M - turn).abs() < 1e-9,
        "{half_width}"
    );
}

#[test]
fn a_peer_whose_fc_returns_home_is_kept_clear_of_along_its_way_home() {
    use crate::fc_session::SilentAction;
    use crate::gossip::SilentPlan;
    let plan = SilentPlan {
        action: Some(SilentAction::Return),
        loss_s: Some(1.0),
        delay_s: Some(0.0),
        return_speed: Some(5.0),
        home: Some(ne(-300.0, 0.0)),
    };
    // Its silent plan said Return: the notice carries it.
    let (_, ev) = fly_past_a_silent_peer_with(Some(plan), 2.0, 100.0, 100.0, 0.0);
    let [
        GhostEvent::Silent {
            returns: Some(r), ..
        },
    ] = ev.as_slice()
    else {
        panic!("{ev:?}")
    };
    assert_eq!((r.home, r.speed, r.depart_s), (ne(-300.0, 0.0), 5.0, 1.0));
    // Hold (an unknown action, or no home): no plan.
    for p in [
        SilentPlan {
            action: Some(SilentAction::Hold),
            ..plan
        },
        SilentPlan { home: None, ..plan },
    ] {
        assert_eq!(ReturnPlan::of(&p), None);
    }
    // Stopped within 5 m of the origin, returning 300 m south.
    let seg = (ne(0.0, 0.0), ne(0.0, 0.0), 5.0);
    let at = |age: f64| {
        let mut d = Vec::new();
        return_discs(seg, r, (age, age), &mut d);
        d
    };
    let covered =
        |d: &[crate::sapf::Obstacle], x: Ne| d.iter().any(|o| (x - o.center).norm() <= o.radius);
    // Before it can have left (1 s): where it stopped, and (within the look-ahead) the
    // way out.
    let d = at(0.5);
    assert!(covered(&d, ne(0.0, 0.0)) && covered(&d, ne(-10.0, 0.0)));
    assert!(!covered(&d, ne(-25.0, 0.0)), "{d:?}");
    // 20 s after its last frame it left 19 s ago at the most, 17 s at the least, at 4 to
    // 5 m/s: 68 to 95 m along, and 15 m more ahead (the look-ahead); not at the start.
    let d = at(20.0);
    for x in [-68.0, -80.0, -109.0] {
        assert!(covered(&d, ne(x, 0.0)), "{x}: {d:?}");
    }
    for x in [0.0, -50.0, -125.0] {
        assert!(!covered(&d, ne(x, 0.0)), "{x}: {d:?}");
    }
    // News of it relayed 5 s after its last frame heard: it may have set off 5 s later,
    // so the rear end stays 20 m (4 m/s for 5 s) further back.
    let mut d = Vec::new();
    return_discs(seg, r, (20.0, 15.0), &mut d);
    assert!(
        covered(&d, ne(-50.0, 0.0)) && !covered(&d, ne(-40.0, 0.0)),
        "{d:?}"
    );
    // A 2 km stop segment (a forged plan's timeout) makes at most RETURN_MAX_STARTS.
    let mut d = Vec::new();
    let long = (ne(0.0, 0.0), ne(0.0, 2000.0), 5.0);
    return_discs(long, r, (20.0, 20.0), &mut d);
    // (each start's capsule is at most 42 m long and at least 10 m wide: 6 discs)
    assert!(d.len() <= RETURN_MAX_STARTS * 6, "{} discs", d.len());
    // Long after: over home, where it descends.
    let d = at(200.0);
    assert!(covered(&d, ne(-300.0, 0.0)) && !covered(&d, ne(-250.0, 0.0)));
}

#[test]
fn a_silent_companions_vehicle_is_kept_clear_of_where_its_forwarded_fc_says() {
    // Vehicle 1's companion falls silent at 2 s; its FC's positions keep coming (a router
    // on its board forwards them) until 4 s.
    let (a, ev) = fly_past_a_silent_peer_with(None, 2.0, 100.0, 100.0, 4.0);
    // Its companion is lost (no news of it)...
    assert!(!a.news_fresh(0, 5.95, true));
    // ...and as soon as its companion is not heard, an obstacle where its FC says (its FC
    // keeps clear of no one): a capsule GHOST_SLACK_M wide from there; the FC silent too, the
    // capsule stays, from the FC's last position.
    let [
        GhostEvent::Silent {
            segment: (p, _),
            half_width,
            ..
        },
    ] = ev.as_slice()
    else {
        panic!("{ev:?}")
    };
    assert_eq!(*half_width, GHOST_SLACK_M);
    let st = a.law_state().clone();
    let slot = a.context().desired_slot(&st, 0);
    assert!(
        (p.y - (slot.y + 0.5)).abs() < 0.05,
        "{p:?} against {slot:?}"
    );
    assert!(!a.ghosts().is_empty());
    // The FC heard to the end: the capsule where it says, and it is no UAV of the safety
    // layer's (neither in the formation nor a bystander).
    let (a, ev) = fly_past_a_silent_peer_with(None, 2.0, 100.0, 100.0, 100.0);
    assert!(
        matches!(ev.as_slice(), [GhostEvent::Silent { sysid: 1, .. }]),
        "{ev:?}"
    );
    assert!(!a.news_fresh(0, 5.95, true));
    let k = a.fc_view(0, 5.95).expect("its FC");
    assert!((k.pos.y - (slot.y + 0.5)).abs() < 0.05, "{k:?}");
    assert!(a.ghosts().iter().any(|o| (o.center - k.pos).norm() < 0.5));
    assert!(a.bystander_buf.iter().all(|b| (b.pos - k.pos).norm() > 1.0));
    // Its FC's frames are not its companion's: they do not keep it from being lost.
    assert!(a.peer_view(0, 5.95).is_none());
    // The report the others get says the same.
    let r: Vec<_> = a.silent_reports().collect();
    assert!(
        r.len() == 1 && (r[0].segment.0 - k.pos).norm() < 0.5,
        "{r:?}"
    );
}

#[test]
fn an_fc_track_that_starts_after_its_companion_fell_silent_is_no_evidence() {
    // FC positions under vehicle 1's id that were never heard beside its companion's (a
    // forger's, or a router started late): the capsule from its companion's last state
    // stays where it was.
    let (a, ev) = fly_past_a_silent_peer_with(None, 2.0, 100.0, 100.0, 0.0);
    let (mut b, _) = fly_past_a_silent_peer_with(None, 2.0, 100.0, 100.0, 0.0);
    let fc = MavHeader {
        component_id: COMP_AUTOPILOT,
        ..peer(1)
    };
    for k in 0..20u32 {
        let t = 6.0 + 0.01 * f64::from(k);
        let m = gpi_at(&b, 300.0, 300.0, 90_000 + 10 * k);
        let _ = b.accept_peer(t, &fc, &m);
    }
    assert!(b.fc_view(0, 6.2).is_none());
    b.handle_fc(6.2, &fc_own(), &gpi_at(&b, 0.0, 0.0, 6200));
    b.tick(6.2);
    let evb = b.take_ghost_events();
    assert!(evb.is_empty(), "{evb:?}");
    let centre = |x: &Agent| x.ghosts()[0].center;
    assert!((centre(&a) - centre(&b)).norm() < 1e-6);
    assert!(matches!(
        ev.as_slice(),
        [GhostEvent::Silent { sysid: 1, .. }]
    ));
}

#[test]
fn every_reporters_capsule_is_kept_and_a_report_not_refreshed_lapses() {
    let (a, _) = fly_past_a_silent_peer(2.0, 100.0, 100.0);
    let genuine = *a.silent_reports().next().expect("a report");
    // From vehicle 3, the genuine report; from "vehicle 5", one 400 m away, sent again and
    // again: both are kept clear of.
    let mut c = agent5(4);
    let own = MavHeader {
        system_id: 4,
        ..fc()
    };
    let mut forged = genuine;
    forged.segment = (ne(400.0, 400.0), ne(400.0, 400.0));
    c.handle_fc(10.0, &own, &gpi_at(&c, 500.0, 500.0, 10_000));
    assert_eq!(c.accept_peer(10.0, &peer(3), &genuine.to_message()), Ok(()));
    for k in 0..10 {
        let t = 10.0 + 0.01 * f64::from(k);
        assert_eq!(c.accept_peer(t, &peer(5), &forged.to_message()), Ok(()));
    }
    c.tick(10.1);
    let covered = |c: &Agent, p: Ne| c.ghosts().iter().any(|o| (o.center - p).norm() <= o.radius);
    assert!(covered(&c, genuine.segment.0) && covered(&c, ne(400.0, 400.0)));
    // Not refreshed for RELAYED_REPORT_TTL_S: gone.
    let t = 10.2 + crate::agent::ghosts::RELAYED_REPORT_TTL_S;
    c.handle_fc(t, &own, &gpi_at(&c, 500.0, 500.0, (t * 1000.0) as u32));
    c.tick(t);
    assert!(c.ghosts().is_empty());
}

#[test]
fn a_vehicle_heard_only_through_relays_is_kept_clear_of_from_the_reports() {
    // Vehicle 2 takes vehicle 1 for silent, and reports where it keeps clear of it.
    let (a, _) = fly_past_a_silent_peer(2.0, 100.0, 100.0);
    let reports: Vec<_> = a.silent_reports().copied().collect();
    let [r] = reports.as_slice() else {
        panic!("{reports:?}")
    };
    assert_eq!(r.sysid, 1);
    assert!((r.since_s - (5.95 - 1.9)).abs() < 0.11, "{r:?}");
    // Vehicle 4 never heard vehicle 1 itself: from the report it keeps clear of the same
    // capsule, and reports it on, older as time goes.
    let mut c = agent5(4);
    let own = MavHeader {
        system_id: 4,
        ..fc()
    };
    let at = |c: &Agent, t: f64| gpi_at(c, 500.0, 500.0, (t * 1000.0) as u32);
    c.handle_fc(10.0, &own, &at(&c, 10.0));
    assert_eq!(c.accept_peer(10.0, &peer(2), &r.to_message()), Ok(()));
    c.tick(10.0);
    let ev = c.take_ghost_events();
    assert!(
        matches!(ev.as_slice(), [GhostEvent::Silent { sysid: 1, segment, half_width, .. }]
            if (segment.0 - r.segment.0).norm() < 1e-3 && (*half_width - r.half_width).abs() < 1e-3),
        "{ev:?}"
    );
    let (p, _) = r.segment;
    assert!(c.ghosts().iter().any(|o| (o.center - p).norm() <= o.radius));
    c.handle_fc(12.0, &own, &at(&c, 12.0));
    c.tick(12.0);
    let on: Vec<_> = c.silent_reports().copied().collect();
    assert!(
        on.len() == 1 && (on[0].since_s - r.since_s - 2.0).abs() < 1e-6,
        "{on:?}"
    );
    // Reports about ourselves or about the sender itself are refused.
    let mut bad = *r;
    bad.sysid = 4;
    assert_eq!(
        c.accept_peer(12.0, &peer(2), &bad.to_message()),
        Err(Reject::BadStatus)
    );
    bad.sysid = 2;
    assert_eq!(
        c.accept_peer(12.0, &peer(2), &bad.to_message()),
        Err(Reject::BadStatus)
    );
    // Vehicle 1 heard again: no longer a hazard of its own, the report dropped.
    c.handle_peer(12.5, &peer(1), &gpi_at(&c, p.x, p.y, 50_000));
    c.handle_fc(12.6, &own, &at(&c, 12.6));
    c.tick(12.6);
    assert_eq!(c.take_ghost_events(), vec![GhostEvent::Heard { sysid: 1 }]);
    assert!(c.ghosts().is_empty() && c.silent_reports().next().is_none());
}

#[test]
fn a_peer_last_heard_on_the_ground_or_never_silent_is_no_hazard() {
    let (a, ev) = fly_past_a_silent_peer(2.0, 100.0, 0.5);
    assert!(ev.is_empty() && a.ghosts().is_empty(), "{ev:?}");
    let (a, ev) = fly_past_a_silent_peer(100.0, 100.0, 100.0);
    assert!(ev.is_empty() && a.ghosts().is_empty(), "{ev:?}");
}

#[test]
fn the_ghost_runs_along_the_last_setpoint_then_the_braking_distance() {
    let k = Kin {
        pos: ne(0.0, 0.0),
        vel: ne(0.0, 10.0),
    };
    let b = crate::braking::Braking {
        brake: 2.5,
        lag_s: 1.0,
    };
    // Flying its setpoint: 10 m/s for 3.5 s, then 1 s of lag and 20 m of braking.
    let (p, q, w) = ghost_segment(&k, Some(ne(0.0, 10.0)), &b, GHOST_COAST_S);
    assert_eq!(p, k.pos);
    assert!((q - ne(0.0, 35.0 + 10.0 + 20.0)).norm() < 1e-9, "{q:?}");
    assert_eq!(w, GHOST_SLACK_M);
    // A setpoint 4 m/s to the north: the end moves with it, widened by the turn to it.
    let (_, q, w) = ghost_segment(&k, Some(ne(4.0, 10.0)), &b, GHOST_COAST_S);
    assert!(q.x > 10.0, "{q:?}");
    assert!((w - GHOST_SLACK_M - 16.0 / 5.0).abs() < 1e-9, "{w}");
    // The discs cover the capsule: every point within w of the segment is in one.
    let mut discs = Vec::new();
    capsule_discs(p, q, w, &mut discs);
    for i in 0..=100 {
        for side in [-1.0, 1.0] {
            let along = p + (q - p) * (f64::from(i) / 100.0);
            let n = crate::geo::rot90((q - p).normalize()) * (side * w * 0.999);
            let x = along + n;
            assert!(
                discs.iter().any(|d| (x - d.center).norm() <= d.radius),
                "{x:?} uncovered"
            );
        }
    }
}
