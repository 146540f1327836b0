use super::*;
use crate::channel::Interferer;
use crate::formation::{Shape, Topology};
use crate::geo::{GeoOrigin, ne};
use crate::params::{ChannelParams, LawParams};
use crate::sapf::Obstacle;
use proptest::prelude::*;

fn mission(controller: Controller) -> Mission {
    Mission {
        origin: GeoOrigin::default(),
        altitude_m: 100.0,
        start: ne(0.0, 0.0),
        target: ne(0.0, 1000.0),
        uavs: 5,
        shape: Shape::V,
        topology: Topology::Tree,
        spacing_m: 60.0,
        min_spacing_m: 20.0,
        obstacles: vec![Obstacle {
            center: ne(150.0, 500.0),
            radius: 40.0,
        }],
        interferers: vec![Interferer {
            pos: ne(-100.0, 600.0),
            power_dbm: 36.0,
        }],
        arrival_radius_m: 10.0,
        controller,
        law: LawParams::default(),
        channel: ChannelParams::default(),
        homes: Vec::new(),
        sense_interference: false,
    }
}

fn in_slots(ctx: &LawContext, st: &LawState) -> Vec<Option<Kin>> {
    let h = ctx.heading_at(&st.route, st.sigma, st.scale);
    let lp = st.route.point_at(st.sigma);
    (0..ctx.formation.len())
        .map(|k| {
            Some(Kin {
                pos: ctx.slot(lp, k, st.scale, h),
                vel: Ne::zeros(),
            })
        })
        .collect()
}

/// A 0.05 s step's input for the vehicle in `own_slot` beside `swarm`: the leader free, no
/// bias, bystanders, silent vehicles or assembly.
fn input(swarm: &[Option<Kin>], own_slot: usize) -> StepInput<'_> {
    StepInput {
        dt: 0.05,
        own_slot,
        swarm,
        hold_leader: false,
        slot_bias: Ne::zeros(),
        straggler: false,
        waiting: false,
        bystanders: &[],
        swarm_acc: &[],
        bystander_acc: &[],
        ghosts: &[],
        assembly: None,
    }
}

/// One 0.05 s step of UAV 1 (slot 0) with the leader held, beside `bystanders` and the
/// silent vehicles' discs `ghosts`.
fn held_leader_step(
    ctx: &LawContext,
    st: &mut LawState,
    swarm: &[Option<Kin>],
    bystanders: &[Kin],
    ghosts: &[Obstacle],
) -> StepOutput {
    let inp = StepInput {
        hold_leader: true,
        bystanders,
        ghosts,
        ..input(swarm, 0)
    };
    ctx.step(st, &inp)
}

#[test]
fn in_formation_at_rest_the_leader_starts_and_the_command_is_gentle() {
    let ctx = LawContext::new(&mission(Controller::Cmufc)).unwrap();
    let mut st = LawState::new(&ctx);
    let swarm = in_slots(&ctx, &st);
    let out = ctx.step(&mut st, &input(&swarm, 0));
    // One step of at most a_formation from rest.
    assert!(out.vel_cmd.norm() <= 4.0 * 0.05 + 1e-9, "{out:?}");
    assert!(st.sigma > 0.0 && out.lag < 1e-6);
    assert_eq!(out.scale, 1.0);
}

#[test]
fn the_safety_layer_keeps_clear_of_a_bystander() {
    // A vehicle that holds no slot (repaired around, held by its FC) hovers 6 m east
    // of UAV 1, inside l_min: UAV 1 is steered away from it, as from a member.
    let ctx = LawContext::new(&mission(Controller::Cmufc)).unwrap();
    let swarm = in_slots(&ctx, &LawState::new(&ctx));
    let me = swarm[0].unwrap().pos;
    let bystander = [Kin {
        pos: me + ne(0.0, 6.0),
        vel: Ne::zeros(),
    }];
    let step = |bystanders: &[Kin]| {
        held_leader_step(&ctx, &mut LawState::new(&ctx), &swarm, bystanders, &[])
    };
    let (alone, near) = (step(&[]), step(&bystander));
    assert!(!alone.safety_active, "{alone:?}");
    assert!(near.safety_active, "{near:?}");
    // Away from it: west.
    assert!(
        near.vel_cmd.y < alone.vel_cmd.y - 0.1,
        "{near:?} vs {alone:?}"
    );
}

#[test]
fn without_own_state_the_law_holds() {
    let ctx = LawContext::new(&mission(Controller::Cmufc)).unwrap();
    let mut st = LawState::new(&ctx);
    let mut swarm = in_slots(&ctx, &st);
    swarm[2] = None;
    let out = ctx.step(&mut st, &input(&swarm, 2));
    assert_eq!(out.vel_cmd, Ne::zeros());
}

#[test]
fn scale_shrinks_near_the_interferer_at_the_rate_limit() {
    // Given the formation parked next to the 36 dBm source
    let mut m = mission(Controller::Cmufc);
    m.obstacles.clear();
    m.start = ne(-100.0, 550.0);
    let ctx = LawContext::new(&m).unwrap();
    let mut st = LawState::new(&ctx);
    let swarm = in_slots(&ctx, &st);
    // When the law steps for 1 s
    let mut last = None;
    for _ in 0..20 {
        last = Some(ctx.step(&mut st, &input(&swarm, 0)));
    }
    let out = last.unwrap();
    // Then it aims below nominal and shrank at most shrink_rate / longest link per second.
    assert!(out.scale_target < 1.0, "{out:?}");
    let max_drop = 12.0 / 60.0;
    assert!(
        out.scale >= 1.0 - max_drop - 1e-9 && out.scale < 1.0,
        "{out:?}"
    );
}

#[test]
fn baseline_keeps_scale_one_and_a_straight_route() {
    let ctx = LawContext::new(&mission(Controller::Apf)).unwrap();
    assert_eq!(ctx.route.points.len(), 2);
    let mut st = LawState::new(&ctx);
    let swarm = in_slots(&ctx, &st);
    let out = ctx.step(&mut st, &input(&swarm, 1));
    assert_eq!(out.scale, 1.0);
    assert!(!out.safety_active);
}

#[test]
fn escapes_down_the_interference_gradient_when_even_the_smallest_formation_does_not_fit() {
    // Given a 60 dBm source right under the formation: R_c is a few metres.
    let mut m = mission(Controller::Cmufc);
    m.obstacles.clear();
    m.interferers = vec![Interferer {
        pos: ne(30.0, 0.0),
        power_dbm: 60.0,
    }];
    m.start = ne(0.0, 0.0);
    let ctx = LawContext::new(&m).unwrap();
    let mut st = LawState::new(&ctx);
    let swarm = in_slots(&ctx, &st);
    let out = ctx.step(&mut st, &input(&swarm, 0));
    // Then the leader leaves the route, away from the source (which is to the north).
    assert!(out.escaping);
    let lp = st.escape.unwrap();
    assert!(lp.x < 0.0, "{lp:?}");
}

proptest! {
    /// Whatever the swarm looks like, the command respects v_max, and the change of the
    /// velocity reference in one step respects a_formation (before the safety layer,
    /// which only ever slows the approach to a hazard).
    #[test]
    fn command_is_always_saturated(
        ps in prop::collection::vec((-300.0..300.0f64, -100.0..1100.0f64, -40.0..40.0f64, -40.0..40.0f64), 5),
        own in 0usize..5,
        dt in 0.01..0.2f64,
    ) {
        let ctx = LawContext::new(&mission(Controller::Apf)).unwrap();
        let mut st = LawState::new(&ctx);
        let swarm: Vec<Option<Kin>> = ps.iter().map(|&(n, e, vn, ve)| Some(Kin { pos: ne(n, e), vel: ne(vn, ve) })).collect();
        let v0 = swarm[own].unwrap().vel;
        let out = ctx.step(&mut st, &StepInput { dt, own_slot: own, swarm: &swarm, hold_leader: false, slot_bias: Ne::zeros(), straggler: false, waiting: false, bystanders: &[], swarm_acc: &[], bystander_acc: &[], ghosts: &[], assembly: None });
        prop_assert!(out.vel_cmd.norm() <= 30.0 + 1e-9);
        prop_assert!(out.vel_cmd.x.is_finite() && out.vel_cmd.y.is_finite());
        // Eq. 3 / item 9: from the measured velocity, one step adds at most
        // a_formation * dt, plus what the v_max projection removes.
        let bound = 4.0 * dt + (v0.norm() + 4.0 * dt - 30.0).max(0.0);
        prop_assert!((out.vel_cmd - v0).norm() <= bound + 1e-9);

        let ctx = LawContext::new(&mission(Controller::Cmufc)).unwrap();
        let mut st = LawState::new(&ctx);
        let out = ctx.step(&mut st, &StepInput { dt, own_slot: own, swarm: &swarm, hold_leader: false, slot_bias: Ne::zeros(), straggler: false, waiting: false, bystanders: &[], swarm_acc: &[], bystander_acc: &[], ghosts: &[], assembly: None });
        prop_assert!(out.vel_cmd.norm() <= 30.0 + 1e-9);
        prop_assert!(out.scale >= ctx.s_min - 1e-12 && out.scale <= 1.0);
    }
}

#[test]
fn a_way_past_a_silent_vehicles_disc_is_blocked_within_the_margin() {
    let disc = [Obstacle {
        center: ne(0.0, 50.0),
        radius: 7.0,
    }];
    // Straight through it, and passing 20 m to the side with a 14 m margin: blocked.
    assert!(blocked(ne(0.0, 0.0), ne(0.0, 100.0), &disc, 14.0));
    assert!(blocked(ne(20.0, 0.0), ne(20.0, 100.0), &disc, 14.0));
    // 22 m to the side, or stopping 30 m short of it: clear.
    assert!(!blocked(ne(22.0, 0.0), ne(22.0, 100.0), &disc, 14.0));
    assert!(!blocked(ne(0.0, 0.0), ne(0.0, 20.0), &disc, 14.0));
    // A zero-length way is a point.
    assert!(blocked(ne(0.0, 40.0), ne(0.0, 40.0), &disc, 14.0));
}

#[test]
fn a_held_vehicle_stays_but_flies_back_toward_its_slot_and_clear_of_a_silent_disc() {
    // UAV 1 is held by the push bound 150 m west of its slot (the slot is east of it).
    let ctx = LawContext::new(&mission(Controller::Cmufc)).unwrap();
    let mut swarm = in_slots(&ctx, &LawState::new(&ctx));
    let me = swarm[0].unwrap().pos + ne(0.0, -150.0);
    swarm[0] = Some(Kin {
        pos: me,
        vel: Ne::zeros(),
    });
    let step = |bystanders: &[Kin], ghosts: &[Obstacle]| {
        let mut st = LawState::new(&ctx);
        st.push.holding = true;
        st.push.pushed_m = 200.0;
        held_leader_step(&ctx, &mut st, &swarm, bystanders, ghosts)
    };
    let at = |east: f64| Kin {
        pos: me + ne(0.0, east),
        vel: Ne::zeros(),
    };
    // A vehicle 6 m east, between it and its slot, would push it farther west: it holds.
    let out = step(&[at(6.0)], &[]);
    assert_eq!(out.vel_cmd, Ne::zeros(), "{out:?}");
    // One 6 m west pushes it back toward its slot: that is no push, it goes.
    let out = step(&[at(-6.0)], &[]);
    assert!(out.vel_cmd.y > 0.1, "{out:?}");
    // A silent vehicle's disc 8 m east does not keep clear of it: held, it still gives way.
    let disc = Obstacle {
        center: me + ne(0.0, 8.0),
        radius: 2.0,
    };
    let out = step(&[], &[disc]);
    assert!(out.vel_cmd.y < -0.1, "{out:?}");
}

#[test]
fn the_leader_slows_ahead_of_a_turn_so_that_the_slots_can_follow() {
    let mut m = mission(Controller::Cmufc);
    m.obstacles.clear();
    m.interferers.clear();
    let ctx = LawContext::new(&m).unwrap();
    let a = m.law.turn_accel;
    // A straight route: no limit anywhere.
    let straight = Route::new(vec![ne(0.0, 0.0), ne(0.0, 1000.0)]);
    assert!(ctx.turn_speed(&straight, 100.0, 1.0).is_infinite());
    // A right-angle corner 500 m down the route.
    let corner = Route::new(vec![ne(0.0, 0.0), ne(0.0, 500.0), ne(500.0, 500.0)]);
    let far = ctx.turn_speed(&corner, 0.0, 1.0);
    assert!(far > m.law.cruise_speed, "{far}");
    let at = (300..520)
        .map(|s| ctx.turn_speed(&corner, s as f64, 1.0))
        .fold(f64::INFINITY, f64::min);
    // The slowest is the formula's at the fastest turn of the heading: towards a route
    // point one chord c = 1.5 r ahead (r the formation radius), across a right angle
    // theta = atan((c - x) / x), which turns fastest at x = c / 2, by 2 / c rad/m.
    let r = ctx.formation.radius();
    let kappa = 2.0 / (1.5 * r).max(30.0);
    let v_floor = (a / (kappa * (1.0 + kappa * r))).sqrt();
    assert!(at < m.law.cruise_speed, "{at}");
    assert!(
        (at - v_floor).abs() < 0.15 * v_floor,
        "{at} against {v_floor}"
    );
}

#[test]
fn a_link_stretched_to_its_range_stops_the_leader() {
    let mut m = mission(Controller::Cmufc);
    m.obstacles.clear();
    // The moved vehicle is also off its slot: let the lag not slow the leader here.
    m.law.lag_slow_m = 1e4 - 1.0;
    m.law.lag_stop_m = 1e4;
    let ctx = LawContext::new(&m).unwrap();
    let run = |stretch_to: Option<f64>| {
        let mut st = LawState::new(&ctx);
        let mut swarm = in_slots(&ctx, &st);
        if let Some(f) = stretch_to {
            // Slot 3 (on link 1-3) moved straight away from slot 1 until the link is
            // f times min(R_c).
            let (a, b) = (swarm[1].unwrap().pos, swarm[3].unwrap().pos);
            let rc = ctx.comm_range(a).min(ctx.comm_range(b));
            swarm[3].as_mut().unwrap().pos = a + (b - a) / (b - a).norm() * (f * rc);
        }
        let mut inp = input(&swarm, 0);
        for _ in 0..300 {
            ctx.step(&mut st, &inp);
            inp.swarm = &swarm;
        }
        st.leader_speed
    };
    let free = run(None);
    assert!(free > 9.0, "{free}");
    assert!(run(Some(1.02)) < 1e-9);
    let slowed = run(Some(0.5 * (1.0 + m.law.stretch_slow)));
    assert!(slowed > 0.0 && slowed < free, "{slowed} vs {free}");
}

#[test]
fn a_link_flown_longer_than_designed_shrinks_the_formation() {
    // No interferer: every link has the same range, so the lagging one decides.
    let mut m = mission(Controller::Cmufc);
    m.interferers.clear();
    let ctx = LawContext::new(&m).unwrap();
    let st = LawState::new(&ctx);
    let mut swarm: Vec<Option<Ne>> = in_slots(&ctx, &st)
        .iter()
        .map(|k| k.map(|k| k.pos))
        .collect();
    let n = swarm.len();
    let exact = ctx.link_fit(n, 1.0, |k| swarm[k]);
    assert!((exact.design - exact.flown).abs() < 1e-9, "{exact:?}");
    // Slot 4 lags 20 m straight behind its place: its link is 20 m long at most.
    let back = -ctx.route.tangent_at(0.0) * 20.0;
    swarm[4] = swarm[4].map(|p| p + back);
    let lagging = ctx.link_fit(n, 1.0, |k| swarm[k]);
    assert_eq!(lagging.design, exact.design);
    assert!(lagging.flown < exact.design, "{lagging:?}");
    assert!(lagging.flown >= exact.design - 20.0 / ctx.formation.longest_link() - 1e-9);
}

#[test]
fn an_assembling_slot_is_on_its_line_from_its_home_and_the_neighbours_agree() {
    let mut m = mission(Controller::Cmufc);
    m.obstacles.clear();
    m.interferers.clear();
    let probe = LawContext::new(&m).unwrap();
    let goals = probe.start_slots();
    m.homes = crate::assembly::row(5, 20.0, ne(-150.0, 0.0), 0.0);
    crate::assembly::order_homes(&mut m.homes, &goals);
    let ctx = LawContext::new(&m).unwrap();
    let plan = ctx.assembly.clone().unwrap();
    for beta in [0.0, 0.5] {
        // Every vehicle on its reference, moving with it.
        let rate = 0.02;
        let swarm: Vec<Option<Kin>> = (0..5)
            .map(|k| {
                let (h, g) = (plan.homes[k], plan.slots[k]);
                Some(Kin {
                    pos: h + (g - h) * beta,
                    vel: (g - h) * rate,
                })
            })
            .collect();
        let mut st = LawState::new(&ctx);
        st.v_ref = swarm[2].map(|k| k.vel);
        let out = ctx.step(
            &mut st,
            &StepInput {
                hold_leader: true,
                assembly: Some(Assembly { beta, rate }),
                ..input(&swarm, 2)
            },
        );
        let want = plan.homes[2] + (plan.slots[2] - plan.homes[2]) * beta;
        assert!((out.slot_pos - want).norm() < 1e-9, "{beta}: {out:?}");
        // On its line at its speed, with the neighbours on theirs: nothing to correct.
        let v = swarm[2].unwrap().vel;
        assert!(
            (out.vel_cmd - v).norm() < 0.05,
            "{beta}: {out:?} against {v:?}"
        );
    }
    // Without the assembly its slot is the start slot, the end of its line.
    let swarm: Vec<Option<Kin>> = plan
        .homes
        .iter()
        .map(|&pos| {
            Some(Kin {
                pos,
                vel: Ne::zeros(),
            })
        })
        .collect();
    let out = held_leader_step(&ctx, &mut LawState::new(&ctx), &swarm, &[], &[]);
    assert!((out.slot_pos - plan.slots[0]).norm() < 1e-6, "{out:?}");
}

#[test]
fn while_a_vehicle_is_cut_off_every_copy_of_the_leader_waits_at_half_the_cruise_speed() {
    let ctx = LawContext::new(&mission(Controller::Cmufc)).unwrap();
    let cruise = ctx.mission.law.cruise_speed;
    for (waiting, straggler) in [(false, false), (true, false), (true, true)] {
        let mut st = LawState::new(&ctx);
        for _ in 0..600 {
            let swarm = in_slots(&ctx, &st);
            let inp = StepInput {
                waiting,
                straggler,
                ..input(&swarm, 0)
            };
            ctx.step(&mut st, &inp);
        }
        let v = st.leader_speed;
        if waiting {
            assert!(
                v <= WAIT_FRACTION * cruise + 1e-9,
                "{waiting} {straggler}: {v}"
            );
            assert!(v > 0.4 * cruise, "{waiting} {straggler}: {v}");
        } else {
            assert!(v > WAIT_FRACTION * cruise + 1.0, "{v}");
        }
    }
}
