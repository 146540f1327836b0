use super::*;
use cmufc_core::agent::VELOCITY_ONLY_MASK;
use cmufc_core::commands::{self, Command};
use cmufc_core::proto::MavHeader;
use mavlink::dialects::ardupilotmega::{
    MavCmd, MavFrame, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use proptest::prelude::*;

mod setpoints;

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
