use super::*;
use cmufc_core::agent::VELOCITY_ONLY_MASK;
use cmufc_core::commands::{self, Command};
use cmufc_core::proto::MavHeader;
use mavlink::dialects::ardupilotmega::{
    MavCmd, MavFrame, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use proptest::prelude::*;

const GCS: MavHeader = MavHeader {
    system_id: 255,
    component_id: 190,
    sequence: 0,
};
const COMPANION: MavHeader = MavHeader {
    system_id: 1,
    component_id: 191,
    sequence: 0,
};

/// A COMMAND_LONG to system 1's autopilot, as a GCS sends it (parameters as given, even
/// ones no builder makes).
fn cmd(command: MavCmd, p: [f32; 7]) -> MavMessage {
    commands::command_long(1, command, p, 0)
}
fn set_mode(p1: f32, p2: f32, p3: f32) -> MavMessage {
    cmd(
        MavCmd::MAV_CMD_DO_SET_MODE,
        [p1, p2, p3, 0.0, 0.0, 0.0, 0.0],
    )
}
fn arm(p1: f32) -> MavMessage {
    cmd(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [p1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}
fn takeoff(alt: f32) -> MavMessage {
    Command::takeoff(alt).to_message(1, 0)
}
fn interval(id: u32, us: f32) -> MavMessage {
    Command::set_message_interval(id, us).to_message(1, 0)
}
fn sp_with(vx: f32, mask: u16, frame: MavFrame, target: u8) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        vx,
        type_mask: PositionTargetTypemask::from_bits_truncate(mask),
        target_system: target,
        target_component: 1,
        coordinate_frame: frame,
        ..Default::default()
    })
}
fn sp(vx: f32) -> MavMessage {
    sp_with(vx, VELOCITY_ONLY_MASK, MavFrame::MAV_FRAME_LOCAL_NED, 1)
}
fn result(out: &[MavMessage], command: MavCmd) -> Option<MavResult> {
    out.iter().find_map(|m| match m {
        MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
        _ => None,
    })
}
fn texts(out: &[MavMessage]) -> Vec<String> {
    out.iter()
        .filter_map(|m| match m {
            MavMessage::STATUSTEXT(s) => Some(s.text.to_str().unwrap_or("").to_owned()),
            _ => None,
        })
        .collect()
}
fn count(out: &[MavMessage], id: u32) -> usize {
    use mavlink::Message;
    out.iter().filter(|m| m.message_id() == id).count()
}
fn origin() -> GeoOrigin {
    GeoOrigin::default()
}

/// A vehicle that tracks the demand exactly (None = stop), stepped by `dt` from `t0` to
/// `t1`, with the FC polled every step. Returns everything the FC emitted.
fn fly(
    fc: &mut FlightController,
    pos: &mut [f64; 3],
    t0: f64,
    t1: f64,
    mut each: impl FnMut(&mut FlightController, f64),
) -> Vec<MavMessage> {
    let dt = 0.01;
    let mut out = Vec::new();
    let mut k = 0;
    loop {
        let t = t0 + k as f64 * dt;
        if t > t1 + 1e-9 {
            return out;
        }
        each(fc, t);
        let v = fc.velocity_demand(t).unwrap_or([0.0; 3]);
        for i in 0..3 {
            pos[i] += v[i] * dt;
        }
        out.extend(fc.poll(t, *pos, v, &origin()));
        k += 1;
    }
}

#[test]
fn px4_heartbeat_encodes_main_and_sub_mode_and_armed_flag() {
    // Given a PX4 FC at boot
    let mut fc = FlightController::new(FcConfig::px4(1));
    // When it is polled
    let out = fc.poll(0.0, [0.0; 3], [0.0; 3], &origin());
    // Then its HEARTBEAT is a PX4 quadrotor in AUTO.LOITER (4, 3), disarmed
    let Some(MavMessage::HEARTBEAT(h)) = out.first() else {
        panic!("no heartbeat: {out:?}");
    };
    assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
    assert_eq!(h.mavtype, MavType::MAV_TYPE_QUADROTOR);
    assert_eq!(h.custom_mode, (4 << 16) | (3 << 24));
    assert!(
        h.base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    );
    assert!(
        !h.base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
    );
    // When armed and switched to OFFBOARD with a setpoint stream
    fc.handle(0.1, &COMPANION, &sp(0.0));
    fc.handle(0.1, &COMPANION, &arm(1.0));
    fc.handle(0.1, &COMPANION, &set_mode(1.0, 6.0, 0.0));
    // Then custom_mode is 6 << 16 and SAFETY_ARMED is set
    let MavMessage::HEARTBEAT(h) = fc.heartbeat() else {
        unreachable!()
    };
    assert_eq!(h.custom_mode, 6 << 16);
    assert!(
        h.base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
    );
    assert_eq!(h.system_status, MavState::MAV_STATE_ACTIVE);
    assert_eq!(fc.mode_name(), "OFFBOARD");
}

#[test]
fn ardupilot_heartbeat_uses_plain_mode_numbers() {
    // Given an ArduPilot FC at boot: STABILIZE (0)
    let mut fc = FlightController::new(FcConfig::ardupilot(1));
    assert_eq!(fc.mode().custom_mode(), 0);
    // When GUIDED (4) is requested
    let out = fc.handle(0.0, &GCS, &set_mode(1.0, 4.0, 0.0));
    // Then it is accepted and the HEARTBEAT says ArduPilot, custom_mode 4
    assert_eq!(
        result(&out, MavCmd::MAV_CMD_DO_SET_MODE),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let MavMessage::HEARTBEAT(h) = fc.heartbeat() else {
        unreachable!()
    };
    assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
    assert_eq!(h.custom_mode, 4);
    assert!(fc.in_offboard_or_guided());
    // And the mode tables are in enum order (they are indexed by discriminant)
    for (i, r) in AP_MODES.iter().enumerate() {
        assert_eq!(r.0 as usize, i);
        assert_ne!(Mode::Ap(r.0).name(), "?", "{r:?}");
    }
    for (i, r) in PX4_MODES.iter().enumerate() {
        assert_eq!(r.0 as usize, i);
        assert_ne!(Mode::Px4(r.0).name(), "?", "{r:?}");
    }
    for (i, r) in STREAMS.iter().enumerate() {
        assert_eq!(r.0 as usize, i);
    }
}

#[test]
fn heartbeat_is_one_hertz() {
    // Given a PX4 FC polled at 100 Hz for 10 s
    let mut fc = FlightController::new(FcConfig::px4(1));
    let mut pos = [0.0; 3];
    let out = fly(&mut fc, &mut pos, 0.0, 9.999, |_, _| {});
    // Then it sent 10 heartbeats
    assert_eq!(count(&out, 0), 10);
}

#[test]
fn px4_refuses_offboard_without_a_fresh_setpoint_stream() {
    // Given a PX4 FC that has received no setpoint
    let mut fc = FlightController::new(FcConfig::px4(1));
    // When OFFBOARD is requested
    let out = fc.handle(0.0, &GCS, &set_mode(1.0, 6.0, 0.0));
    // Then it is TEMPORARILY_REJECTED and the mode is unchanged
    assert_eq!(
        result(&out, MavCmd::MAV_CMD_DO_SET_MODE),
        Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
    );
    assert_eq!(fc.mode_name(), "AUTO.LOITER");
    // Given a setpoint 1.5 s ago (older than COM_OF_LOSS_T = 1 s)
    fc.handle(1.0, &COMPANION, &sp(0.0));
    let out = fc.handle(2.5, &COMPANION, &set_mode(1.0, 6.0, 0.0));
    // Then still rejected
    assert_eq!(
        result(&out, MavCmd::MAV_CMD_DO_SET_MODE),
        Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
    );
    assert!(texts(&out).is_empty());
    // When a setpoint arrived 0.5 s before the request
    fc.handle(3.0, &COMPANION, &sp(0.0));
    let out = fc.handle(3.5, &COMPANION, &set_mode(1.0, 6.0, 0.0));
    // Then OFFBOARD is accepted
    assert_eq!(
        result(&out, MavCmd::MAV_CMD_DO_SET_MODE),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(fc.mode(), Mode::Px4(Px4Mode::Offboard));
}

#[test]
fn px4_set_mode_quirks_and_ardupilot_set_mode_failures() {
    // Given PX4: an unknown main mode is ACCEPTED and changes nothing, AUTO.MISSION
    // without a mission and an unknown AUTO sub mode are TEMPORARILY_REJECTED
    let mut fc = FlightController::new(FcConfig::px4(1));
    for (p, want) in [
        ((1.0, 99.0, 0.0), MavResult::MAV_RESULT_ACCEPTED),
        ((1.0, 4.0, 4.0), MavResult::MAV_RESULT_TEMPORARILY_REJECTED),
        ((1.0, 4.0, 77.0), MavResult::MAV_RESULT_TEMPORARILY_REJECTED),
        ((f32::NAN, 3.0, 0.0), MavResult::MAV_RESULT_DENIED),
    ] {
        let out = fc.handle(0.0, &COMPANION, &set_mode(p.0, p.1, p.2));
        assert_eq!(
            result(&out, MavCmd::MAV_CMD_DO_SET_MODE),
            Some(want),
            "{p:?}"
        );
        assert_eq!(fc.mode_name(), "AUTO.LOITER");
    }
    // When POSCTL (3) is requested, Then it is entered
    fc.handle(0.0, &COMPANION, &set_mode(1.0, 3.0, 0.0));
    assert_eq!(fc.mode_name(), "POSCTL");
    // Given ArduPilot: an unknown mode number FAILS, no custom-mode flag is DENIED
    let mut fc = FlightController::new(FcConfig::ardupilot(1));
    let out = fc.handle(0.0, &GCS, &set_mode(1.0, 42.0, 0.0));
    assert_eq!(
        result(&out, MavCmd::MAV_CMD_DO_SET_MODE),
        Some(MavResult::MAV_RESULT_FAILED)
    );
    let out = fc.handle(0.0, &GCS, &set_mode(0.0, 4.0, 0.0));
    assert_eq!(
        result(&out, MavCmd::MAV_CMD_DO_SET_MODE),
        Some(MavResult::MAV_RESULT_DENIED)
    );
    assert_eq!(fc.mode_name(), "STABILIZE");
}

#[test]
fn ardupilot_refuses_arming_until_the_ekf_is_ready() {
    // Given ArduPilot in GUIDED whose EKF converges at 35 s
    let mut fc = FlightController::new(FcConfig {
        ekf_ready_after_s: 35.0,
        ..FcConfig::ardupilot(1)
    });
    fc.handle(1.0, &GCS, &set_mode(1.0, 4.0, 0.0));
    // When arming at 10 s
    let out = fc.handle(10.0, &GCS, &arm(1.0));
    // Then FAILED with "PreArm: Need Position Estimate", still disarmed
    assert_eq!(
        result(&out, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM),
        Some(MavResult::MAV_RESULT_FAILED)
    );
    assert_eq!(texts(&out), ["PreArm: Need Position Estimate"]);
    assert!(!fc.armed());
    // When arming at 36 s, Then it arms
    let out = fc.handle(36.0, &GCS, &arm(1.0));
    assert_eq!(
        result(&out, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert!(fc.armed());
}

#[test]
fn arm_disarm_parameters() {
    // Given either autopilot, When param1 is neither 0 nor 1 (or NaN)
    for cfg in [FcConfig::px4(1), FcConfig::ardupilot(1)] {
        let mut fc = FlightController::new(cfg);
        for p in [2.0, -1.0, f32::NAN, f32::INFINITY] {
            let out = fc.handle(0.0, &GCS, &arm(p));
            // Then UNSUPPORTED, and nothing changes
            assert_eq!(
                result(&out, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM),
                Some(MavResult::MAV_RESULT_UNSUPPORTED)
            );
            assert!(!fc.armed());
        }
    }
    // Given PX4, When param1 = 0.9, Then it rounds to 1 and arms (lroundf)
    let mut fc = FlightController::new(FcConfig::px4(1));
    fc.handle(0.0, &GCS, &arm(0.9));
    assert!(fc.armed());
}

#[test]
fn px4_auto_disarms_when_not_airborne_within_ten_seconds() {
    // Given a PX4 FC armed on the ground at 1 s
    let mut fc = FlightController::new(FcConfig::px4(1));
    let out = fc.handle(1.0, &GCS, &arm(1.0));
    assert_eq!(
        result(&out, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let mut pos = [0.0; 3];
    // When 9.9 s pass, Then still armed
    fly(&mut fc, &mut pos, 1.0, 10.9, |_, _| {});
    assert!(fc.armed());
    // When 10 s have passed, Then disarmed with a notice
    let out = fly(&mut fc, &mut pos, 10.91, 11.1, |_, _| {});
    assert!(!fc.armed());
    assert_eq!(texts(&out), ["Disarmed by auto preflight disarming"]);
    // Given a vehicle that takes off within 10 s, Then it stays armed
    fc.handle(20.0, &GCS, &arm(1.0));
    fc.handle(20.0, &GCS, &takeoff(f32::NAN));
    fly(&mut fc, &mut pos, 20.0, 40.0, |_, _| {});
    assert!(fc.armed());
}

#[test]
fn px4_takeoff_climbs_to_the_default_altitude_then_holds() {
    // Given an armed PX4 FC on the ground
    let mut fc = FlightController::new(FcConfig::px4(1));
    fc.handle(0.0, &GCS, &arm(1.0));
    // When NAV_TAKEOFF is sent
    let out = fc.handle(0.0, &GCS, &takeoff(f32::NAN));
    // Then AUTO.TAKEOFF, climbing at MPC_TKO_SPEED
    assert_eq!(
        result(&out, MavCmd::MAV_CMD_NAV_TAKEOFF),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(fc.mode_name(), "AUTO.TAKEOFF");
    assert_eq!(
        fc.velocity_demand(0.0),
        Some([0.0, 0.0, -PX4_TAKEOFF_SPEED])
    );
    let mut pos = [0.0; 3];
    fly(&mut fc, &mut pos, 0.0, 5.0, |_, _| {});
    // And it ends in AUTO.LOITER at about 2.5 m, holding
    assert_eq!(fc.mode_name(), "AUTO.LOITER");
    assert!(
        (-pos[2] - PX4_TAKEOFF_ALT_M).abs() <= TAKEOFF_TOLERANCE_M,
        "{pos:?}"
    );
    assert_eq!(fc.velocity_demand(5.0), None);
}

#[test]
fn ardupilot_takeoff_needs_armed_guided_and_landed() {
    // Given ArduPilot in STABILIZE, disarmed
    let mut fc = FlightController::new(FcConfig::ardupilot(1));
    let failed = Some(MavResult::MAV_RESULT_FAILED);
    // When takeoff is sent disarmed, or armed but not GUIDED, Then FAILED
    let out = fc.handle(0.0, &GCS, &takeoff(10.0));
    assert_eq!(result(&out, MavCmd::MAV_CMD_NAV_TAKEOFF), failed);
    fc.handle(0.0, &GCS, &arm(1.0));
    let out = fc.handle(0.0, &GCS, &takeoff(10.0));
    assert_eq!(result(&out, MavCmd::MAV_CMD_NAV_TAKEOFF), failed);
    // When in GUIDED with a NaN altitude, Then FAILED
    fc.handle(0.0, &GCS, &set_mode(1.0, 4.0, 0.0));
    let out = fc.handle(0.0, &GCS, &takeoff(f32::NAN));
    assert_eq!(result(&out, MavCmd::MAV_CMD_NAV_TAKEOFF), failed);
    // When in GUIDED, armed, to 10 m, Then it climbs at 2.5 m/s and stops at 10 m
    let out = fc.handle(0.0, &GCS, &takeoff(10.0));
    assert_eq!(
        result(&out, MavCmd::MAV_CMD_NAV_TAKEOFF),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(fc.velocity_demand(0.0), Some([0.0, 0.0, -AP_TAKEOFF_SPEED]));
    let mut pos = [0.0; 3];
    fly(&mut fc, &mut pos, 0.0, 8.0, |_, _| {});
    assert!((-pos[2] - 10.0).abs() <= TAKEOFF_TOLERANCE_M, "{pos:?}");
    assert_eq!(fc.mode_name(), "GUIDED");
    assert_eq!(fc.velocity_demand(8.0), Some([0.0; 3]));
    // When takeoff is sent again in the air, Then FAILED
    let out = fc.handle(8.0, &GCS, &takeoff(20.0));
    assert_eq!(result(&out, MavCmd::MAV_CMD_NAV_TAKEOFF), failed);
}

#[test]
fn ardupilot_setpoint_during_takeoff_ends_the_takeoff() {
    // Given ArduPilot climbing to 10 m in GUIDED
    let mut fc = FlightController::new(FcConfig::ardupilot(1));
    fc.handle(0.0, &GCS, &set_mode(1.0, 4.0, 0.0));
    fc.handle(0.0, &GCS, &arm(1.0));
    fc.handle(0.0, &GCS, &takeoff(10.0));
    let mut pos = [0.0; 3];
    fly(&mut fc, &mut pos, 0.0, 1.0, |_, _| {});
    // When a velocity setpoint arrives at 1 s
    fc.handle(1.0, &COMPANION, &sp(2.0));
    // Then the vehicle tracks it instead of climbing (ModeGuided::set_velaccel)
    assert_eq!(fc.velocity_demand(1.0), Some([2.0, 0.0, 0.0]));
}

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

#[test]
fn px4_offboard_loss_switches_to_hold_with_a_notice() {
    // Given PX4 armed in OFFBOARD, setpoints streamed at 20 Hz until 2 s
    let mut fc = FlightController::new(FcConfig::px4(1));
    fc.handle(0.0, &COMPANION, &sp(0.0));
    fc.handle(0.0, &COMPANION, &set_mode(1.0, 6.0, 0.0));
    fc.handle(0.0, &COMPANION, &arm(1.0));
    let mut pos = [0.0, 0.0, -5.0];
    let stream = |fc: &mut FlightController, t: f64| {
        if t <= 2.0 && (t * 100.0).round() as i64 % 5 == 0 {
            fc.handle(t, &COMPANION, &sp(3.0));
        }
    };
    let out = fly(&mut fc, &mut pos, 0.0, 2.9, stream);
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

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    /// Given any command parameters (NaN and infinities included), any boot time and
    /// any vehicle state, When handled and polled, Then nothing panics and every
    /// command gets exactly one ACK that echoes its id.
    #[test]
    fn nothing_panics_on_any_input(
        ap in any::<bool>(),
        which in 0usize..7,
        p in proptest::array::uniform7(proptest::num::f32::ANY),
        now in proptest::num::f64::ANY,
        pos in proptest::array::uniform3(proptest::num::f64::ANY),
    ) {
        let cfg = if ap { FcConfig::ardupilot(1) } else { FcConfig::px4(1) };
        let mut fc = FlightController::new(cfg);
        let command = [
            MavCmd::MAV_CMD_DO_SET_MODE,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            MavCmd::MAV_CMD_NAV_LAND,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            MavCmd::MAV_CMD_DO_REPOSITION,
        ][which];
        let out = fc.handle(now, &GCS, &cmd(command, p));
        let acks = out.iter().filter(|m| matches!(m, MavMessage::COMMAND_ACK(_))).count();
        prop_assert_eq!(acks, 1);
        prop_assert!(result(&out, command).is_some());
        fc.handle(now, &COMPANION, &sp_with(p[0], VELOCITY_ONLY_MASK, MavFrame::MAV_FRAME_LOCAL_NED, 1));
        let _ = fc.poll(now, pos, pos, &origin());
        let _ = fc.velocity_demand(now);
    }
}
