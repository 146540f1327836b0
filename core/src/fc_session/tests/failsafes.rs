//! Retries, pilot override, a lost FC, a stale position, the mission end and the FC's texts.

use super::*;

#[test]
fn unacknowledged_commands_are_resent_with_rising_confirmation_then_fail() {
    // Given an FC that never ACKs, and a session allowed to arm
    let mut fc = SimFc::px4();
    fc.acks = false;
    let mut b = Bench::new(px4_cfg(), fc);
    // When SET_MESSAGE_INTERVAL goes unanswered
    b.reach(Phase::WaitPosition, 20.0);
    // Then each request was sent 1 + 5 times, confirmation 0..=5, a second apart
    let first: Vec<_> = b.fc.log.iter().filter(|(_, c)| c.param1 == 33.0).collect();
    let confs: Vec<u8> = first.iter().map(|(_, c)| c.confirmation).collect();
    assert_eq!(confs, vec![0, 1, 2, 3, 4, 5]);
    assert!((first[1].0 - first[0].0 - 1.0).abs() < 0.06);
    assert_eq!(b.warns_containing("no COMMAND_ACK after 6 sends"), 2);
    // When DO_SET_MODE is not answered either
    let failed = b.run_until(30.0, |b| matches!(b.s.phase(), Phase::Failed(_)));
    // Then the session gives up (auto_arm) after its retries
    assert!(failed);
    assert_eq!(b.fc.commanded(MavCmd::MAV_CMD_DO_SET_MODE).len(), 6);
}

#[test]
fn a_pilot_override_stops_commanding_for_good() {
    for disarm in [false, true] {
        // Given a PX4 flying in the formation
        let mut b = Bench::new(px4_cfg(), SimFc::px4());
        b.reach(Phase::Flying, 40.0);
        b.run(0.2);
        assert!(b.s.may_command(b.t));
        // When the pilot switches to POSCTL (or the vehicle disarms)
        if disarm {
            b.fc.armed = false;
        } else {
            b.fc.custom_mode = POSCTL;
        }
        b.reach(Phase::PilotOverride, 1.1);
        // Then commanding stops, with a warning
        assert!(!b.s.may_command(b.t));
        assert_eq!(b.s.setpoints(b.t), Setpoints::None);
        assert_eq!(b.warns_containing("will not take control back"), 1);
        let why = if disarm {
            "disarmed"
        } else {
            "left OFFBOARD for POSCTL"
        };
        assert_eq!(b.warns_containing(why), 1);
        // And later heartbeats showing OFFBOARD and armed again change nothing
        b.fc.custom_mode = PX4_OFFBOARD.custom_mode(Autopilot::Px4);
        b.fc.armed = true;
        let sent = b.fc.log.len();
        b.run(5.0);
        assert_eq!(*b.s.phase(), Phase::PilotOverride);
        assert!(!b.s.may_command(b.t));
        assert_eq!(b.fc.log.len(), sent);
    }
}

#[test]
fn a_lost_fc_heartbeat_stops_commanding() {
    // Given an ArduPilot flying in the formation
    let mut b = Bench::new(px4_cfg(), SimFc::apm());
    b.reach(Phase::Flying, 60.0);
    b.run(0.1);
    // When the FC goes silent
    b.fc_silent = true;
    // Then may_command drops as soon as the position is stale and the heartbeat is
    // declared lost after fc_heartbeat_timeout_s, with a warning
    b.run(0.6);
    assert!(!b.s.may_command(b.t));
    b.reach(Phase::FcLost, 3.1);
    assert_eq!(b.warns_containing("no FC HEARTBEAT"), 1);
    // When the FC comes back, then the session stays lost (the vehicle was armed)
    b.fc_silent = false;
    b.run(3.0);
    assert_eq!(*b.s.phase(), Phase::FcLost);
    assert!(!b.s.may_command(b.t));
}

#[test]
fn an_fc_outage_that_ends_between_two_polls_still_counts() {
    // Given a PX4 flying in the formation
    let mut b = Bench::new(px4_cfg(), SimFc::px4());
    b.reach(Phase::Flying, 40.0);
    b.run(0.1);
    // When its next heartbeat comes 3.5 s after the last (longer than the 3 s
    // timeout) and no poll ran in between
    let t = b.t + 3.5;
    let hb = b.fc.heartbeat();
    b.s.handle(t, &hdr(SYS, COMP_AUTOPILOT), &hb);
    let _ = b.s.poll(t);
    // Then the session is FcLost, and stays so (the vehicle was armed)
    assert_eq!(*b.s.phase(), Phase::FcLost);
    assert!(!b.s.may_command(t));
}

#[test]
fn a_lost_fc_before_arming_is_set_up_again() {
    // Given a PX4 still on the ground
    let cfg = SessionConfig::new(SYS, 30.0);
    let mut b = Bench::new(cfg, SimFc::px4());
    b.reach(Phase::Arm, 10.0);
    // When its heartbeat stops for 4 s, then FcLost
    b.fc_silent = true;
    b.reach(Phase::FcLost, 4.0);
    // When it comes back, then the set-up restarts with the stream requests
    b.fc_silent = false;
    b.fc.log.clear();
    b.reach(Phase::Arm, 10.0);
    assert_eq!(
        b.fc.commanded(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL).len(),
        2
    );
}

#[test]
fn a_stale_own_position_pauses_commanding_while_flying() {
    // Given a PX4 flying
    let mut b = Bench::new(px4_cfg(), SimFc::px4());
    b.reach(Phase::Flying, 40.0);
    b.run(0.1);
    // When positions stop for more than position_timeout_s
    b.positions = false;
    b.run(0.6);
    // Then commanding pauses with one warning, still Flying
    assert!(!b.s.may_command(b.t));
    assert_eq!(*b.s.phase(), Phase::Flying);
    assert_eq!(b.warns_containing("own position older"), 1);
    // When positions come back, then commanding resumes
    b.positions = true;
    b.run(0.1);
    assert!(b.s.may_command(b.t));
}

#[test]
fn mission_complete_holds_or_lands_per_autopilot() {
    let cases = [
        (SimFc::px4(), EndAction::Hold, (4.0, 3.0)),
        (SimFc::px4(), EndAction::Land, (4.0, 6.0)),
        (SimFc::px4(), EndAction::Loiter, (4.0, 3.0)),
        (SimFc::apm(), EndAction::Loiter, (5.0, 0.0)),
        (SimFc::apm(), EndAction::Land, (9.0, 0.0)),
    ];
    for (fc, end_action, (p2, p3)) in cases {
        // Given a vehicle flying the formation
        let cfg = SessionConfig {
            end_action,
            ..px4_cfg()
        };
        let mut b = Bench::new(cfg, fc);
        b.reach(Phase::Flying, 60.0);
        let n = b.fc.commanded(MavCmd::MAV_CMD_DO_SET_MODE).len();
        // When the mission is complete
        b.s.mission_complete(b.t);
        // Then hold setpoints continue until the end mode shows, and it is Done
        assert!(b.s.wants_hold_setpoints());
        b.reach(Phase::Done, 2.0);
        let modes = b.fc.commanded(MavCmd::MAV_CMD_DO_SET_MODE);
        assert_eq!(modes.len(), n + 1);
        let last = modes[n];
        assert_eq!(
            (last.param1, last.param2, last.param3),
            (1.0, p2, p3),
            "{end_action:?}"
        );
        assert!(!b.s.may_command(b.t));
    }
}

#[test]
fn ardupilot_holds_in_guided_without_the_sticks() {
    // Given an ArduPilot vehicle flying the formation
    let cfg = SessionConfig {
        end_action: EndAction::Hold,
        ..px4_cfg()
    };
    let mut b = Bench::new(cfg, SimFc::apm());
    b.reach(Phase::Flying, 60.0);
    let n = b.fc.commanded(MavCmd::MAV_CMD_DO_SET_MODE).len();
    // When the mission is complete
    b.s.mission_complete(b.t);
    // Then it asks for no mode (LOITER would take its climb rate from the throttle stick),
    // streams zero velocity for GUIDED_STOP_S, and is Done, still in GUIDED
    let t0 = b.t;
    b.reach(Phase::Done, GUIDED_STOP_S + 1.0);
    assert!(b.t - t0 >= GUIDED_STOP_S - 0.1, "{}", b.t - t0);
    assert_eq!(b.fc.commanded(MavCmd::MAV_CMD_DO_SET_MODE).len(), n);
    assert_eq!(b.fc.custom_mode, 4, "GUIDED");
    // A pilot who takes over while it stops is final, as everywhere.
    let mut b = Bench::new(cfg_hold(), SimFc::apm());
    b.reach(Phase::Flying, 60.0);
    b.s.mission_complete(b.t);
    b.run(1.0);
    b.fc.custom_mode = 5;
    b.reach(Phase::PilotOverride, 3.0);
}

fn cfg_hold() -> SessionConfig {
    SessionConfig {
        end_action: EndAction::Hold,
        ..px4_cfg()
    }
}

#[test]
fn statustext_is_forwarded_as_an_event() {
    // Given a session
    let mut s = FcSession::new(px4_cfg());
    let text = |severity, t: &str| {
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: t.into(),
        })
    };
    // When the FC says "PreArm: Need Position Estimate" (CRITICAL) and an info line
    s.handle(
        0.0,
        &hdr(SYS, 1),
        &text(
            MavSeverity::MAV_SEVERITY_CRITICAL,
            "PreArm: Need Position Estimate",
        ),
    );
    s.handle(
        0.0,
        &hdr(SYS, 1),
        &text(MavSeverity::MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS"),
    );
    // Then they come out of poll as a warning and an info
    let (_, ev) = s.poll(0.0);
    assert_eq!(
        ev,
        vec![
            Event::Warn("FC: PreArm: Need Position Estimate".into()),
            Event::Info("FC: EKF3 IMU0 is using GPS".into())
        ]
    );
}

#[test]
fn an_invalid_config_fails_at_once() {
    // Given NaN altitude, when the session is built, then it is Failed and sends nothing
    let mut s = FcSession::new(SessionConfig::new(SYS, f64::NAN));
    assert!(matches!(s.phase(), Phase::Failed(r) if r.contains("altitude_m")));
    let hb = heartbeat(
        MavAutopilot::MAV_AUTOPILOT_PX4,
        MavType::MAV_TYPE_QUADROTOR,
        0,
        false,
    );
    s.handle(0.0, &hdr(SYS, 1), &hb);
    assert!(s.poll(0.1).0.is_empty());
}
