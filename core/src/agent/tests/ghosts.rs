//! The vehicles silent in the air (`ghosts`): capsules, returns, the forwarded FC, and the
//! shared reports.

use super::*;

const ID1: crate::swarm_id::SwarmId = crate::swarm_id::sysid0(1);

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
        matches!(ev.as_slice(), [GhostEvent::Silent { id: ID1, half_width, .. }]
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
                GhostEvent::Silent { id: ID1, .. },
                GhostEvent::Heard { id: ID1 }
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
        matches!(ev.as_slice(), [GhostEvent::Silent { id: ID1, .. }]),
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
        [GhostEvent::Silent { id: ID1, .. }]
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
    assert_eq!(r.id, 1u8.into());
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
        matches!(ev.as_slice(), [GhostEvent::Silent { id: ID1, segment, half_width, .. }]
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
    bad.id = 4u8.into();
    assert_eq!(
        c.accept_peer(12.0, &peer(2), &bad.to_message()),
        Err(Reject::BadStatus)
    );
    bad.id = 2u8.into();
    assert_eq!(
        c.accept_peer(12.0, &peer(2), &bad.to_message()),
        Err(Reject::BadStatus)
    );
    // Vehicle 1 heard again: no longer a hazard of its own, the report dropped.
    c.handle_peer(12.5, &peer(1), &gpi_at(&c, p.x, p.y, 50_000));
    c.handle_fc(12.6, &own, &at(&c, 12.6));
    c.tick(12.6);
    assert_eq!(c.take_ghost_events(), vec![GhostEvent::Heard { id: ID1 }]);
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
