//! Which setpoints the FC takes, its failsafes on them, the pilot's switches and LOITER.

use super::*;
use mavlink::dialects::ardupilotmega::{MavParamType, PARAM_REQUEST_READ_DATA};

#[test]
fn setpoints_are_validated_and_counted() {
    // Given a PX4 FC
    let mut fc = FlightController::new(FcConfig::px4(1));
    let local = MavFrame::MAV_FRAME_LOCAL_NED;
    // When setpoints arrive for another system, broadcast, in BODY_NED, with position or
    // velocity bits wrong, and with NaN
    for m in [
        sp_with(1.0, VELOCITY_ONLY_MASK, local, 2),
        sp_with(1.0, VELOCITY_ONLY_MASK, local, 0),
        sp_with(1.0, 0x05C7, MavFrame::MAV_FRAME_BODY_NED, 1),
        sp_with(1.0, 0x0DF8, local, 1),
        sp_with(1.0, 0x0DC0, local, 1),
        sp_with(1.0, 0x0DFF, local, 1),
        sp_with(f32::NAN, VELOCITY_ONLY_MASK, local, 1),
        sp_with(f32::INFINITY, VELOCITY_ONLY_MASK, local, 1),
    ] {
        fc.handle(0.0, &COMPANION, &m);
    }
    // Then none is accepted and each is counted by reason
    let s = fc.setpoints;
    assert_eq!(s.accepted, 0);
    assert_eq!(
        (s.not_for_us, s.bad_frame, s.bad_mask, s.non_finite),
        (2, 1, 3, 2)
    );
    assert_eq!(s.rejected(), 6);
    // When velocity-only masks with either yaw bit arrive, Then they are accepted
    for mask in [0x0DC7, 0x09C7, 0x05C7, 0x01C7] {
        fc.handle(0.0, &COMPANION, &sp_with(1.0, mask, local, 1));
    }
    assert_eq!(fc.setpoints.accepted, 4);
}

/// A PX4 FC of `cfg` armed in OFFBOARD at `pos`, given setpoints of `vx` m/s north at
/// 20 Hz until 2 s, and flown to 2.9 s; with what it emitted.
fn offboard_until_2s(
    cfg: FcConfig,
    pos: &mut [f64; 3],
    vx: f32,
) -> (FlightController, Vec<MavMessage>) {
    let mut fc = FlightController::new(cfg);
    fc.handle(0.0, &COMPANION, &sp(0.0));
    fc.handle(0.0, &COMPANION, &set_mode(1.0, 6.0, 0.0));
    fc.handle(0.0, &COMPANION, &arm(1.0));
    let stream = |fc: &mut FlightController, t: f64| {
        if t <= 2.0 && (t * 100.0).round() as i64 % 5 == 0 {
            fc.handle(t, &COMPANION, &sp(vx));
        }
    };
    let out = fly(&mut fc, pos, 0.0, 2.9, stream);
    (fc, out)
}

#[test]
fn px4_offboard_loss_switches_to_hold_with_a_notice() {
    // Given PX4 armed in OFFBOARD, setpoints streamed at 20 Hz until 2 s
    let mut pos = [0.0, 0.0, -5.0];
    let (mut fc, out) = offboard_until_2s(FcConfig::px4(1), &mut pos, 3.0);
    // Then the vehicle tracks the setpoint while it is fresh
    assert!(texts(&out).is_empty());
    assert_eq!(fc.velocity_demand(2.9), Some([3.0, 0.0, 0.0]));
    assert_eq!(fc.mode_name(), "OFFBOARD");
    // When the stream has been silent for more than COM_OF_LOSS_T
    assert_eq!(fc.velocity_demand(3.01), None);
    let out = fly(&mut fc, &mut pos, 2.91, 3.2, |_, _| {});
    // Then Hold (AUTO.LOITER), one STATUSTEXT, no more velocity
    assert_eq!(fc.mode_name(), "AUTO.LOITER");
    assert_eq!(
        texts(&out),
        ["Failsafe: no offboard signal, activating Hold"]
    );
    // When setpoints resume, Then the mode does not switch back
    fc.handle(3.3, &COMPANION, &sp(3.0));
    assert_eq!(fc.velocity_demand(3.3), None);
    assert!(!fc.in_offboard_or_guided());
}

#[test]
fn px4_offboard_loss_return_flies_home_at_once_and_lands() {
    // Given PX4 with COM_OBL_RC_ACT = Return, home at the origin, armed in OFFBOARD and
    // flown north at 5 m/s to about 10 m, 12 m up, until its setpoints stop at 2 s
    let mut pos = [0.0, 0.0, -12.0];
    let cfg = FcConfig::px4(1).with_loss_action(LossAction::Return);
    let (mut fc, out) = offboard_until_2s(cfg, &mut pos, 5.0);
    assert!(texts(&out).is_empty());
    // When the stream has been silent for COM_OF_LOSS_T, Then it returns at once (an
    // offboard loss is a mode fallback: COM_FAIL_ACT_T's Hold does not delay it): home at
    // MPC_XY_CRUISE, at its altitude
    let out = fly(&mut fc, &mut pos, 2.91, 3.2, |_, _| {});
    assert_eq!(fc.mode_name(), "AUTO.RTL");
    assert_eq!(
        texts(&out),
        ["Failsafe: no offboard signal, activating Return"]
    );
    let v = fc.velocity_demand(3.2).unwrap();
    assert!(
        (v[0] + PX4_XY_CRUISE).abs() < 1e-9 && v[2] == 0.0,
        "{v:?} at {pos:?}"
    );
    // When it has flown home, Then it descends there, lands and disarms
    let _ = fly(&mut fc, &mut pos, 3.21, 40.0, |_, _| {});
    assert!(pos[0].hypot(pos[1]) <= RTL_HOME_TOLERANCE_M, "{pos:?}");
    assert!(!fc.armed(), "{pos:?} {}", fc.mode_name());
    // And a pilot's RTL only holds, and is no landing.
    let mut fc = FlightController::new(FcConfig::px4(1).with_loss_action(LossAction::Return));
    fc.handle(0.0, &COMPANION, &arm(1.0));
    let mut pos = [30.0, 0.0, -12.0];
    let _ = fly(&mut fc, &mut pos, 0.0, 0.1, |_, _| {});
    assert!(fc.pilot_set_mode(0.2, Mode::Px4(Px4Mode::Rtl)));
    assert_eq!(fc.velocity_demand(0.3), None);
}

#[test]
fn px4_reports_its_failsafe_settings_and_encodes_integers_bytewise() {
    // Given PX4 with COM_OBL_RC_ACT = Land, and ArduPilot
    let px4 = FlightController::new(FcConfig::px4(1).with_loss_action(LossAction::Land));
    let ap = FlightController::new(FcConfig::ardupilot(1));
    let read = |fc: &FlightController, name: &str| {
        let mut id = [0u8; 16];
        id[..name.len()].copy_from_slice(name.as_bytes());
        fc.param_value(&PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 1,
            target_component: 1,
            param_id: id.into(),
        })
        .map(|m| match m {
            MavMessage::PARAM_VALUE(d) => (d.param_value, d.param_type),
            m => panic!("{m:?}"),
        })
    };
    // Then the action is an INT32 in PX4's byte-wise encoding, the times floats
    let (v, t) = read(&px4, "COM_OBL_RC_ACT").unwrap();
    assert_eq!(
        (v.to_bits() as i32, t),
        (4, MavParamType::MAV_PARAM_TYPE_INT32)
    );
    assert_eq!(read(&px4, "MPC_XY_CRUISE").unwrap().0, 5.0);
    assert_eq!(read(&px4, "MPC_XY_VEL_MAX").unwrap().0, 12.0);
    // And ArduPilot reports its GUIDED timeout, not PX4's names
    assert_eq!(read(&ap, "GUID_TIMEOUT").unwrap().0, 3.0);
    assert_eq!(read(&ap, "COM_OBL_RC_ACT"), None);
}

#[test]
fn ardupilot_guided_timeout_stops_but_stays_guided() {
    // Given ArduPilot flying in GUIDED at 5 m with a setpoint at 10 s
    let mut fc = FlightController::new(FcConfig::ardupilot(1));
    fc.handle(0.0, &GCS, &set_mode(1.0, 4.0, 0.0));
    fc.handle(0.0, &GCS, &arm(1.0));
    fc.handle(0.0, &GCS, &takeoff(5.0));
    let mut pos = [0.0; 3];
    fly(&mut fc, &mut pos, 0.0, 10.0, |_, _| {});
    fc.handle(10.0, &COMPANION, &sp(4.0));
    // Then it tracks it for GUID_TIMEOUT = 3 s
    assert_eq!(fc.velocity_demand(12.9), Some([4.0, 0.0, 0.0]));
    // When no setpoint follows, Then it stops but stays in GUIDED, with no notice
    let out = fly(&mut fc, &mut pos, 10.0, 14.0, |_, _| {});
    assert_eq!(fc.velocity_demand(14.0), Some([0.0; 3]));
    assert_eq!(fc.mode_name(), "GUIDED");
    assert!(texts(&out).is_empty());
}

#[test]
fn ardupilot_ignores_setpoints_outside_guided_and_on_the_ground() {
    // Given ArduPilot armed in STABILIZE
    let mut fc = FlightController::new(FcConfig::ardupilot(1));
    fc.handle(0.0, &GCS, &arm(1.0));
    // When a setpoint arrives, Then it is dropped
    fc.handle(0.0, &COMPANION, &sp(1.0));
    assert_eq!(fc.setpoints.ignored_mode, 1);
    // Given GUIDED on the ground, When a setpoint arrives, Then no velocity (landed)
    fc.handle(0.0, &GCS, &set_mode(1.0, 4.0, 0.0));
    fc.handle(0.0, &COMPANION, &sp(1.0));
    assert_eq!(fc.setpoints.accepted, 1);
    assert_eq!(fc.velocity_demand(0.0), None);
}

#[test]
fn pilot_rc_arming_has_the_arm_checks_and_ardupilot_guided_needs_guid_options() {
    let refusal = |r: Result<(), String>| vec![r.unwrap_err()];
    // Given PX4 in OFFBOARD on a setpoint stream
    let mut fc = FlightController::new(FcConfig::px4(1));
    fc.handle(0.0, &COMPANION, &sp(0.0));
    assert!(fc.pilot_set_mode(0.0, Mode::Px4(Px4Mode::Offboard)));
    // When the stream stops and the pilot arms, Then PX4 refuses, as for a command
    assert_eq!(
        refusal(fc.pilot_arm(2.0)),
        ["Arming denied: No offboard signal"]
    );
    assert!(!fc.armed());
    // When the stream is alive, Then the RC arms it
    fc.handle(2.0, &COMPANION, &sp(0.0));
    assert_eq!(fc.pilot_arm(2.0), Ok(()));
    assert!(fc.armed());
    // Given ArduPilot in GUIDED with the default GUID_OPTIONS (0)
    let cfg = FcConfig {
        ekf_ready_after_s: 5.0,
        ..FcConfig::ardupilot(1)
    };
    let mut fc = FlightController::new(cfg.clone());
    fc.handle(0.0, &GCS, &set_mode(1.0, 4.0, 0.0));
    // When the pilot arms with the RC, Then the mode is not armable from the RC, and the
    // FC says so on its links
    assert_eq!(refusal(fc.pilot_arm(10.0)), ["Arm: Mode not armable"]);
    let mut pos = [0.0; 3];
    let out = fly(&mut fc, &mut pos, 10.0, 10.0, |_, _| {});
    assert_eq!(texts(&out), ["Arm: Mode not armable"]);
    // Given GUID_OPTIONS bit 0, Then the EKF check still applies, then it arms
    let mut fc = FlightController::new(FcConfig {
        guided_rc_arming: true,
        ..cfg
    });
    fc.handle(0.0, &GCS, &set_mode(1.0, 4.0, 0.0));
    assert_eq!(
        refusal(fc.pilot_arm(1.0)),
        ["PreArm: Need Position Estimate"]
    );
    assert_eq!(fc.pilot_arm(5.0), Ok(()));
    assert!(fc.armed() && fc.mode_name() == "GUIDED");
}

#[test]
fn pilot_mode_change_stops_setpoints_for_good() {
    for cfg in [FcConfig::px4(1), FcConfig::ardupilot(1)] {
        // Given a vehicle flying on setpoints in OFFBOARD / GUIDED
        let px4 = cfg.autopilot == Autopilot::Px4;
        let mut fc = FlightController::new(cfg);
        let mut pos = [0.0; 3];
        fc.handle(0.0, &COMPANION, &sp(0.0));
        fc.handle(0.0, &GCS, &set_mode(1.0, if px4 { 6.0 } else { 4.0 }, 0.0));
        fc.handle(0.0, &GCS, &arm(1.0));
        if !px4 {
            fc.handle(0.0, &GCS, &takeoff(5.0));
        }
        // (ArduPilot: a setpoint would end the takeoff, so none is sent during the climb.)
        fly(&mut fc, &mut pos, 0.0, 4.0, |fc, t| {
            if px4 || t > 3.0 {
                fc.handle(t, &COMPANION, &sp(0.0));
            }
        });
        fc.handle(4.0, &COMPANION, &sp(2.0));
        assert_eq!(fc.velocity_demand(4.0), Some([2.0, 0.0, 0.0]));
        // When the pilot switches to POSCTL / LOITER
        let hold = if px4 {
            Mode::Px4(Px4Mode::Posctl)
        } else {
            Mode::Ap(ApMode::Loiter)
        };
        assert!(fc.pilot_set_mode(4.0, hold));
        // Then setpoints are no longer honoured, and later ones do not switch back
        fc.handle(4.1, &COMPANION, &sp(2.0));
        assert_eq!(fc.velocity_demand(4.1), None);
        assert_eq!(fc.mode(), hold);
    }
    // And a mode of the other autopilot is refused
    let mut fc = FlightController::new(FcConfig::px4(1));
    assert!(!fc.pilot_set_mode(0.0, Mode::Ap(ApMode::Guided)));
}

#[test]
fn set_message_interval_changes_disables_and_restores_streams() {
    // Given PX4 (GLOBAL_POSITION_INT at 50 Hz by default)
    let mut fc = FlightController::new(FcConfig::px4(1));
    let mut pos = [0.0; 3];
    let out = fly(&mut fc, &mut pos, 0.0, 0.999, |_, _| {});
    assert_eq!(count(&out, 33), 50);
    // When set to 10 Hz (100 000 µs), Then 10 per second
    let out = fc.handle(1.0, &GCS, &interval(33, 100_000.0));
    assert_eq!(
        result(&out, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let out = fly(&mut fc, &mut pos, 1.0, 1.999, |_, _| {});
    assert_eq!(count(&out, 33), 10);
    // When disabled (-1), Then none
    fc.handle(2.0, &GCS, &interval(33, -1.0));
    let out = fly(&mut fc, &mut pos, 2.0, 2.999, |_, _| {});
    assert_eq!(count(&out, 33), 0);
    // When reset to default (0), Then 50 Hz again
    fc.handle(3.0, &GCS, &interval(33, 0.0));
    let out = fly(&mut fc, &mut pos, 3.0, 3.999, |_, _| {});
    assert_eq!(count(&out, 33), 50);
    // When the id is not streamed here, or the interval is invalid
    let out = fc.handle(4.0, &GCS, &interval(30, 1000.0));
    assert_eq!(
        result(&out, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL),
        Some(MavResult::MAV_RESULT_FAILED)
    );
    for us in [-5.0, f32::NAN, f32::INFINITY] {
        let out = fc.handle(4.0, &GCS, &interval(33, us));
        assert_eq!(
            result(&out, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL),
            Some(MavResult::MAV_RESULT_DENIED)
        );
    }
}

#[test]
fn px4_default_stream_rates() {
    // Given PX4 polled at 100 Hz for 10 s
    let mut fc = FlightController::new(FcConfig::px4(1));
    let mut pos = [0.0; 3];
    let out = fly(&mut fc, &mut pos, 0.0, 9.999, |_, _| {});
    // Then the onboard-profile rates: GPI 50 Hz, LPN 30 Hz (capped by the 100 Hz
    // poll's phase to within one), SYS_STATUS and EXTENDED_SYS_STATE 5 Hz, HOME 0.5 Hz
    assert_eq!(count(&out, 33), 500);
    assert!(
        (count(&out, 32) as i64 - 300).abs() <= 30,
        "{}",
        count(&out, 32)
    );
    assert_eq!(count(&out, 1), 50);
    assert_eq!(count(&out, 245), 50);
    assert_eq!(count(&out, 242), 5);
}

#[test]
fn ardupilot_streams_no_position_until_requested() {
    // Given ArduPilot polled for 2 s
    let mut fc = FlightController::new(FcConfig::ardupilot(1));
    let mut pos = [0.0; 3];
    let out = fly(&mut fc, &mut pos, 0.0, 1.999, |_, _| {});
    // Then only heartbeats
    assert_eq!(count(&out, 0), out.len());
    // When REQUEST_DATA_STREAM POSITION at 10 Hz
    let req = commands::request_position_stream(1, 10);
    assert!(fc.handle(2.0, &GCS, &req).is_empty());
    let out = fly(&mut fc, &mut pos, 2.0, 2.999, |_, _| {});
    // Then GLOBAL_POSITION_INT and LOCAL_POSITION_NED at 10 Hz, nothing else new
    assert_eq!(
        (count(&out, 33), count(&out, 32), count(&out, 1)),
        (10, 10, 0)
    );
    // When the same request says stop, Then they stop
    let mut stop = req.clone();
    if let MavMessage::REQUEST_DATA_STREAM(d) = &mut stop {
        d.start_stop = 0;
    }
    fc.handle(3.0, &GCS, &stop);
    let out = fly(&mut fc, &mut pos, 3.0, 3.999, |_, _| {});
    assert_eq!((count(&out, 33), count(&out, 32)), (0, 0));
}

#[test]
fn unknown_commands_are_unsupported_and_foreign_ones_ignored() {
    // Given either FC
    for cfg in [FcConfig::px4(1), FcConfig::ardupilot(1)] {
        let mut fc = FlightController::new(cfg);
        // When a command it does not implement arrives
        let out = fc.handle(0.0, &GCS, &cmd(MavCmd::MAV_CMD_DO_SET_SERVO, [0.0; 7]));
        // Then exactly one ACK, UNSUPPORTED, echoing the command id
        assert_eq!(out.len(), 1);
        assert_eq!(
            result(&out, MavCmd::MAV_CMD_DO_SET_SERVO),
            Some(MavResult::MAV_RESULT_UNSUPPORTED)
        );
        // When a command is addressed to system 7, Then no reply at all
        let mut m = arm(1.0);
        if let MavMessage::COMMAND_LONG(d) = &mut m {
            d.target_system = 7;
        }
        assert!(fc.handle(0.0, &GCS, &m).is_empty());
        assert!(!fc.armed());
    }
}

#[test]
fn global_position_int_is_relative_to_home_and_stamped_with_boot_time() {
    // Given PX4 with home 2 m below the frame origin, vehicle 10 m above the origin
    let mut fc = FlightController::new(FcConfig {
        home: [5.0, -3.0, 2.0],
        ..FcConfig::px4(1)
    });
    let pos = [100.0, 50.0, -10.0];
    // When polled at 12.345 s
    let out = fc.poll(12.345, pos, [3.0, 0.0, -1.0], &origin());
    // Then GPI is built with the origin, relative_alt = 12 m, heading north
    let gpi = out
        .iter()
        .find_map(|m| match m {
            MavMessage::GLOBAL_POSITION_INT(d) => Some(d.clone()),
            _ => None,
        })
        .unwrap();
    let (lat, lon, alt) = origin().to_mavlink_int(pos);
    assert_eq!((gpi.lat, gpi.lon, gpi.alt), (lat, lon, alt));
    assert_eq!(gpi.time_boot_ms, 12_345);
    assert_eq!(gpi.relative_alt, 12_000);
    assert_eq!((gpi.vx, gpi.vy, gpi.vz, gpi.hdg), (300, 0, -100, 0));
    // And LOCAL_POSITION_NED is relative to home
    let lpn = out
        .iter()
        .find_map(|m| match m {
            MavMessage::LOCAL_POSITION_NED(d) => Some(d.clone()),
            _ => None,
        })
        .unwrap();
    assert_eq!((lpn.x, lpn.y, lpn.z), (95.0, 53.0, -12.0));
}

#[test]
fn ardupilot_boot_mode_reset_undoes_an_early_guided() {
    // Given ArduPilot that resets its mode at 5 s, set to GUIDED at 1 s
    let mut fc = FlightController::new(FcConfig {
        boot_mode_reset_at_s: Some(5.0),
        ..FcConfig::ardupilot(1)
    });
    fc.handle(1.0, &GCS, &set_mode(1.0, 4.0, 0.0));
    assert_eq!(fc.mode_name(), "GUIDED");
    // When 5 s pass, Then it is in STABILIZE
    let mut pos = [0.0; 3];
    fly(&mut fc, &mut pos, 1.0, 5.5, |_, _| {});
    assert_eq!(fc.mode_name(), "STABILIZE");
    // When GUIDED is set again, Then it sticks
    fc.handle(6.0, &GCS, &set_mode(1.0, 4.0, 0.0));
    fly(&mut fc, &mut pos, 6.0, 20.0, |_, _| {});
    assert_eq!(fc.mode_name(), "GUIDED");
}

#[test]
fn disarm_in_the_air_is_refused_unless_forced_and_land_disarms_at_touchdown() {
    // Given PX4 hovering at 2.5 m after a takeoff
    let mut fc = FlightController::new(FcConfig::px4(1));
    fc.handle(0.0, &GCS, &arm(1.0));
    fc.handle(0.0, &GCS, &takeoff(f32::NAN));
    let mut pos = [0.0; 3];
    fly(&mut fc, &mut pos, 0.0, 4.0, |_, _| {});
    // When disarm is sent, Then TEMPORARILY_REJECTED
    let out = fc.handle(4.0, &GCS, &arm(0.0));
    assert_eq!(
        result(&out, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM),
        Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
    );
    assert!(fc.armed());
    // When NAV_LAND is sent, Then it descends at MPC_LAND_SPEED and disarms on the ground
    fc.handle(4.0, &GCS, &cmd(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]));
    assert_eq!(fc.velocity_demand(4.0), Some([0.0, 0.0, PX4_LAND_SPEED]));
    fly(&mut fc, &mut pos, 4.0, 9.0, |_, _| {});
    assert!(!fc.armed());
    assert!(-pos[2] <= TOUCHDOWN_ALT_M);
    // Given ArduPilot in the air, When a forced disarm is sent, Then it disarms
    let mut fc = FlightController::new(FcConfig::ardupilot(1));
    fc.handle(0.0, &GCS, &set_mode(1.0, 4.0, 0.0));
    fc.handle(0.0, &GCS, &arm(1.0));
    fc.handle(0.0, &GCS, &takeoff(5.0));
    let forced = cmd(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [0.0, FORCE_MAGIC, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(
        result(
            &fc.handle(0.5, &GCS, &arm(0.0)),
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
        ),
        Some(MavResult::MAV_RESULT_FAILED)
    );
    fc.handle(0.5, &GCS, &forced);
    assert!(!fc.armed());
}

#[test]
fn ardupilot_loiter_follows_the_throttle_stick_and_guided_holds_without_it() {
    let hover = |rc_throttle_mid: bool, mode: f32| {
        let mut fc = FlightController::new(FcConfig {
            rc_throttle_mid,
            ..FcConfig::ardupilot(1)
        });
        fc.handle(0.0, &GCS, &set_mode(1.0, 4.0, 0.0));
        fc.handle(0.0, &GCS, &arm(1.0));
        fc.handle(0.0, &GCS, &takeoff(20.0));
        let mut pos = [0.0; 3];
        fly(&mut fc, &mut pos, 0.0, 12.0, |_, _| {});
        assert!((-pos[2] - 20.0).abs() < 0.5, "{pos:?}");
        fc.handle(12.0, &GCS, &set_mode(1.0, mode, 0.0));
        fly(&mut fc, &mut pos, 12.0, 30.0, |_, _| {});
        (fc.armed(), -pos[2])
    };
    // LOITER with no RC input (the stick low): it sinks at PILOT_SPEED_DN and disarms.
    let (armed, alt) = hover(false, 5.0);
    assert!(!armed && alt <= TOUCHDOWN_ALT_M, "{armed} {alt}");
    // LOITER with a pilot holding mid-stick: it holds.
    let (armed, alt) = hover(true, 5.0);
    assert!(armed && (alt - 20.0).abs() < 0.5, "{armed} {alt}");
    // GUIDED with no setpoint (the companion stopped): it stops and holds, no RC needed.
    let (armed, alt) = hover(false, 4.0);
    assert!(armed && (alt - 20.0).abs() < 0.5, "{armed} {alt}");
}
