use super::*;
use crate::proto::COMP_ONBOARD;
use mavlink::dialects::ardupilotmega::{
    COMMAND_ACK_DATA, COMMAND_LONG_DATA, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, MavAutopilot,
    MavCmd, MavDataStream, MavModeFlag, MavResult, MavSeverity, MavState, MavType,
    REQUEST_DATA_STREAM_DATA, STATUSTEXT_DATA,
};

mod failsafes;

const SYS: u8 = 7;
const DT: f64 = 0.05;
/// PX4 custom_mode of POSCTL.
const POSCTL: u32 = 3 << 16;
/// ArduPilot STABILIZE.
const STABILIZE: u32 = 0;

fn hdr(sys: u8, comp: u8) -> MavHeader {
    MavHeader {
        system_id: u32::from(sys),
        component_id: comp,
        sequence: 0,
    }
}
fn heartbeat(ap: MavAutopilot, ty: MavType, custom_mode: u32, armed: bool) -> MavMessage {
    let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode,
        mavtype: ty,
        autopilot: ap,
        base_mode,
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    })
}
fn gpi(lat: i32, lon: i32, rel_alt_m: f64) -> MavMessage {
    MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        time_boot_ms: 0,
        lat,
        lon,
        alt: 0,
        relative_alt: (rel_alt_m * 1000.0) as i32,
        vx: 0,
        vy: 0,
        vz: 0,
        hdg: 0,
    })
}
fn ack(command: MavCmd, result: MavResult) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA { command, result })
}
/// The COMMAND_LONGs in `msgs`.
fn commands(msgs: &[MavMessage]) -> Vec<COMMAND_LONG_DATA> {
    msgs.iter()
        .filter_map(|m| match m {
            MavMessage::COMMAND_LONG(c) => Some(c.clone()),
            _ => None,
        })
        .collect()
}
fn px4_cfg() -> SessionConfig {
    SessionConfig {
        auto_arm: true,
        ..SessionConfig::new(SYS, 30.0)
    }
}

/// A scripted flight controller: ACKs commands, applies modes, arming and take-off,
/// and climbs while it is told to.
struct SimFc {
    ap: MavAutopilot,
    custom_mode: u32,
    armed: bool,
    rel_alt: f64,
    /// Arming is refused with `arm_refusal` before this time.
    arm_ok_at: f64,
    arm_refusal: MavResult,
    /// Result for SET_MESSAGE_INTERVAL.
    interval_result: MavResult,
    /// At this time the FC falls back to STABILIZE on its own (ArduPilot boot).
    revert_at: Option<f64>,
    /// Take-off target (ArduPilot NAV_TAKEOFF).
    takeoff_to: Option<f64>,
    /// Every COMMAND_LONG received, with its time.
    log: Vec<(f64, COMMAND_LONG_DATA)>,
    /// REQUEST_DATA_STREAM received.
    data_streams: Vec<REQUEST_DATA_STREAM_DATA>,
    /// The FC answers and obeys commands at all.
    acks: bool,
    /// DO_SET_MODE is ACCEPTED but not applied.
    modes_ignored: bool,
}

impl SimFc {
    fn new(ap: MavAutopilot, custom_mode: u32) -> Self {
        Self {
            ap,
            custom_mode,
            armed: false,
            rel_alt: 0.0,
            arm_ok_at: 0.0,
            arm_refusal: MavResult::MAV_RESULT_FAILED,
            interval_result: MavResult::MAV_RESULT_ACCEPTED,
            revert_at: None,
            takeoff_to: None,
            log: vec![],
            data_streams: vec![],
            acks: true,
            modes_ignored: false,
        }
    }
    fn px4() -> Self {
        Self::new(MavAutopilot::MAV_AUTOPILOT_PX4, POSCTL)
    }
    fn apm() -> Self {
        Self::new(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, STABILIZE)
    }
    fn heartbeat(&self) -> MavMessage {
        let ty = MavType::MAV_TYPE_QUADROTOR;
        heartbeat(self.ap, ty, self.custom_mode, self.armed)
    }
    /// Applies what the session sent; returns the FC's answers.
    fn receive(&mut self, t: f64, msgs: &[MavMessage]) -> Vec<MavMessage> {
        let mut out = vec![];
        for m in msgs {
            if let MavMessage::REQUEST_DATA_STREAM(d) = m {
                self.data_streams.push(d.clone());
            }
            let MavMessage::COMMAND_LONG(c) = m else {
                continue;
            };
            self.log.push((t, c.clone()));
            if !self.acks {
                continue;
            }
            let result = match c.command {
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => self.interval_result,
                MavCmd::MAV_CMD_DO_SET_MODE if self.modes_ignored => MavResult::MAV_RESULT_ACCEPTED,
                MavCmd::MAV_CMD_DO_SET_MODE => {
                    self.custom_mode = if self.ap == MavAutopilot::MAV_AUTOPILOT_PX4 {
                        (c.param2 as u32) << 16 | (c.param3 as u32) << 24
                    } else {
                        c.param2 as u32
                    };
                    MavResult::MAV_RESULT_ACCEPTED
                }
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM if t < self.arm_ok_at => self.arm_refusal,
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                    self.armed = c.param1 == 1.0;
                    MavResult::MAV_RESULT_ACCEPTED
                }
                MavCmd::MAV_CMD_NAV_TAKEOFF if self.armed => {
                    self.takeoff_to = Some(f64::from(c.param7));
                    MavResult::MAV_RESULT_ACCEPTED
                }
                _ => MavResult::MAV_RESULT_DENIED,
            };
            out.push(ack(c.command, result));
        }
        out
    }
    fn commanded(&self, cmd: MavCmd) -> Vec<&COMMAND_LONG_DATA> {
        self.log
            .iter()
            .map(|(_, c)| c)
            .filter(|c| c.command == cmd)
            .collect()
    }
}

/// The daemon around a session: clock, FC link, and a caller that streams whatever
/// `setpoints` asks for (climbing at 2 m/s on Climb).
struct Bench {
    t: f64,
    tick: u64,
    s: FcSession,
    fc: SimFc,
    events: Vec<Event>,
    /// Caller setpoints of each kind, counted.
    holds: u32,
    formation: u32,
    /// The caller stops streaming setpoints.
    mute: bool,
    /// The FC stops sending anything.
    fc_silent: bool,
    /// GLOBAL_POSITION_INT is sent.
    positions: bool,
}

impl Bench {
    fn new(cfg: SessionConfig, fc: SimFc) -> Self {
        Self {
            t: 0.0,
            tick: 0,
            s: FcSession::new(cfg),
            fc,
            events: vec![],
            holds: 0,
            formation: 0,
            mute: false,
            fc_silent: false,
            positions: true,
        }
    }
    fn feed(&mut self, m: &MavMessage) {
        self.s.handle(self.t, &hdr(SYS, COMP_AUTOPILOT), m);
    }
    fn poll(&mut self) -> Vec<MavMessage> {
        let (out, ev) = self.s.poll(self.t);
        self.events.extend(ev);
        out
    }
    /// One 50 ms step: FC messages (1 Hz heartbeat, 20 Hz position), poll, FC
    /// answers, caller setpoints.
    fn step(&mut self) {
        self.t = self.tick as f64 * DT;
        if let Some(t) = self.fc.revert_at
            && self.t >= t
        {
            self.fc.revert_at = None;
            if !self.fc.armed {
                self.fc.custom_mode = STABILIZE;
            }
        }
        if !self.fc_silent {
            if self.tick.is_multiple_of(20) {
                let hb = self.fc.heartbeat();
                self.feed(&hb);
            }
            if self.positions {
                let p = gpi(473_977_420, 85_455_940, self.fc.rel_alt);
                self.feed(&p);
            }
        }
        let out = self.poll();
        let answers = self.fc.receive(self.t, &out);
        if !self.fc_silent {
            for a in &answers {
                self.feed(a);
            }
        }
        match self.s.setpoints(self.t) {
            _ if self.mute => {}
            Setpoints::None => {}
            k => {
                self.s.note_setpoint_sent(self.t);
                match k {
                    Setpoints::Hold => self.holds += 1,
                    Setpoints::Climb if self.fc.armed => self.fc.rel_alt += 2.0 * DT,
                    Setpoints::Formation => self.formation += 1,
                    _ => {}
                }
            }
        }
        if let Some(h) = self.fc.takeoff_to {
            self.fc.rel_alt = (self.fc.rel_alt + 2.0 * DT).min(h);
        }
        self.tick += 1;
    }
    /// Steps until `until` holds or `secs` pass; returns whether it held.
    fn run_until(&mut self, secs: f64, until: impl Fn(&Self) -> bool) -> bool {
        let end = self.t + secs;
        while self.t < end {
            self.step();
            if until(self) {
                return true;
            }
        }
        false
    }
    fn run(&mut self, secs: f64) {
        self.run_until(secs, |_| false);
    }
    fn reach(&mut self, phase: Phase, secs: f64) {
        let ok = self.run_until(secs, |b| *b.s.phase() == phase);
        assert!(
            ok,
            "never reached {phase:?}; at {:?}\n{:#?}",
            self.s.phase(),
            self.events
        );
    }
    fn warns_containing(&self, pat: &str) -> usize {
        self.events
            .iter()
            .filter(|e| matches!(e, Event::Warn(w) if w.contains(pat)))
            .count()
    }
}

#[test]
fn autopilot_is_detected_from_the_fc_heartbeat_only() {
    // Given a session for system 7
    let mut s = FcSession::new(px4_cfg());
    let gcs = heartbeat(
        MavAutopilot::MAV_AUTOPILOT_INVALID,
        MavType::MAV_TYPE_GCS,
        0,
        false,
    );
    let comp = heartbeat(
        MavAutopilot::MAV_AUTOPILOT_INVALID,
        MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        0,
        false,
    );
    let px4 = heartbeat(
        MavAutopilot::MAV_AUTOPILOT_PX4,
        MavType::MAV_TYPE_QUADROTOR,
        0,
        false,
    );
    let generic = heartbeat(
        MavAutopilot::MAV_AUTOPILOT_GENERIC,
        MavType::MAV_TYPE_QUADROTOR,
        0,
        false,
    );
    // When heartbeats come from a GCS and a companion at the FC's address, a PX4 of
    // another system, a PX4 at component 191, and a generic autopilot
    s.handle(0.0, &hdr(SYS, COMP_AUTOPILOT), &gcs);
    s.handle(0.0, &hdr(SYS, COMP_AUTOPILOT), &comp);
    s.handle(0.0, &hdr(8, COMP_AUTOPILOT), &px4);
    s.handle(0.0, &hdr(SYS, COMP_ONBOARD), &px4);
    s.handle(0.0, &hdr(SYS, COMP_AUTOPILOT), &generic);
    // Then nothing is detected
    assert_eq!(s.autopilot(), None);
    assert_eq!(*s.phase(), Phase::WaitHeartbeat);
    assert_eq!((s.stats.foreign, s.stats.not_fc), (2, 3));
    // When our FC's PX4 heartbeat arrives, then PX4 is detected
    s.handle(0.1, &hdr(SYS, COMP_AUTOPILOT), &px4);
    assert_eq!(s.autopilot(), Some(Autopilot::Px4));
    assert_eq!(*s.phase(), Phase::RequestStreams);
    // And a later ArduPilot heartbeat at the same address is not believed
    let apm = heartbeat(
        MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        MavType::MAV_TYPE_QUADROTOR,
        0,
        false,
    );
    s.handle(0.2, &hdr(SYS, COMP_AUTOPILOT), &apm);
    assert_eq!(s.autopilot(), Some(Autopilot::Px4));
    // Given a fresh session, when an ArduPilot heartbeat arrives, then ArduPilot
    let mut s = FcSession::new(px4_cfg());
    s.handle(0.0, &hdr(SYS, COMP_AUTOPILOT), &apm);
    assert_eq!(s.autopilot(), Some(Autopilot::ArduPilot));
}

#[test]
fn streams_are_requested_one_by_one_with_set_message_interval() {
    // Given a PX4 that has just been detected
    let mut b = Bench::new(px4_cfg(), SimFc::px4());
    let hb = b.fc.heartbeat();
    b.feed(&hb);
    // When the session polls
    let first = commands(&b.poll());
    // Then it asks for GLOBAL_POSITION_INT every 20 ms, addressed to (7, 1)
    assert_eq!(first.len(), 1);
    let c = &first[0];
    assert_eq!(c.command, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL);
    assert_eq!(
        (c.param1, c.target_system, c.target_component),
        (33.0, SYS, 1)
    );
    assert!(c.param2 > 0.0 && c.param2 <= 20_000.0);
    assert_eq!(c.confirmation, 0);
    // And nothing else until the ACK
    assert!(b.poll().is_empty());
    b.feed(&ack(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        MavResult::MAV_RESULT_ACCEPTED,
    ));
    // When acknowledged, then LOCAL_POSITION_NED is next
    let second = commands(&b.poll());
    assert_eq!(second[0].param1, 32.0);
    b.feed(&ack(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        MavResult::MAV_RESULT_ACCEPTED,
    ));
    b.poll();
    // Then the session waits for a position
    assert_eq!(*b.s.phase(), Phase::WaitPosition);
}

#[test]
fn ardupilot_falls_back_to_request_data_stream_when_interval_is_unsupported() {
    // Given an ArduPilot that refuses SET_MESSAGE_INTERVAL as unsupported
    let mut fc = SimFc::apm();
    fc.interval_result = MavResult::MAV_RESULT_UNSUPPORTED;
    let mut b = Bench::new(px4_cfg(), fc);
    b.positions = false;
    // When the streams are requested
    b.reach(Phase::WaitPosition, 2.0);
    // Then each refusal is a warning naming the command and the result
    assert_eq!(
        b.warns_containing(
            "MAV_CMD_SET_MESSAGE_INTERVAL (511) refused: MAV_RESULT_UNSUPPORTED (3)"
        ),
        2
    );
    // And the POSITION group is requested at the configured position rate (50 Hz)
    let d = &b.fc.data_streams[0];
    assert_eq!(d.req_stream_id, MavDataStream::MAV_DATA_STREAM_POSITION);
    assert_eq!(
        (d.req_message_rate, d.start_stop, d.target_system),
        (50, 1, SYS)
    );
}

#[test]
fn ardupilot_falls_back_when_no_position_arrives() {
    // Given an ArduPilot that accepts SET_MESSAGE_INTERVAL but sends no position
    let mut b = Bench::new(px4_cfg(), SimFc::apm());
    b.positions = false;
    b.reach(Phase::WaitPosition, 2.0);
    assert!(b.fc.data_streams.is_empty());
    // When more than stream_fallback_s pass without position
    b.run(3.2);
    // Then REQUEST_DATA_STREAM is sent, with a warning, and repeated while waiting
    assert_eq!(b.fc.data_streams.len(), 1);
    assert_eq!(b.warns_containing("REQUEST_DATA_STREAM"), 1);
    b.run(3.0);
    assert_eq!(b.fc.data_streams.len(), 2);
    // When the position arrives, then the session goes on to GUIDED
    b.positions = true;
    b.reach(Phase::SetMode, 0.2);
}

#[test]
fn only_a_fresh_fix_counts_as_a_position_estimate() {
    // Given a session waiting for position
    let mut b = Bench::new(px4_cfg(), SimFc::px4());
    b.positions = false;
    b.reach(Phase::WaitPosition, 1.0);
    // When GLOBAL_POSITION_INT says lat = lon = 0 (no fix), or is out of range
    b.feed(&gpi(0, 0, 0.0));
    b.feed(&gpi(950_000_000, 1, 0.0));
    b.poll();
    // Then the session keeps waiting
    assert_eq!(*b.s.phase(), Phase::WaitPosition);
    assert_eq!(b.s.stats.bad_position, 2);
    // When a fix arrives but is already stale when polled
    b.feed(&gpi(1, 0, 0.0));
    b.t += 0.6;
    b.poll();
    // Then it still waits; and a fresh fix (lat 0 on the equator is fine) moves on
    assert_eq!(*b.s.phase(), Phase::WaitPosition);
    b.feed(&gpi(0, 85_455_940, 0.0));
    b.poll();
    assert_eq!(*b.s.phase(), Phase::PreStream);
}

#[test]
fn px4_offboard_is_requested_only_after_a_second_of_setpoints() {
    // Given a PX4 with a position, in PreStream
    let mut b = Bench::new(px4_cfg(), SimFc::px4());
    b.reach(Phase::PreStream, 2.0);
    assert!(b.s.wants_hold_setpoints());
    // When the caller streams for 0.6 s, pauses 0.6 s, then streams again
    b.run(0.6);
    b.mute = true;
    b.run(0.6);
    b.mute = false;
    let restart = b.t;
    // Then no DO_SET_MODE goes out before a full second of unbroken stream
    b.reach(Phase::SetMode, 2.0);
    b.run(0.1);
    let modes = b.fc.commanded(MavCmd::MAV_CMD_DO_SET_MODE);
    assert_eq!(modes.len(), 1);
    let at =
        b.fc.log
            .iter()
            .find(|(_, c)| c.command == MavCmd::MAV_CMD_DO_SET_MODE);
    assert!(at.unwrap().0 - restart >= 1.0);
    // And it asks for custom mode OFFBOARD
    assert_eq!((modes[0].param1, modes[0].param2), (1.0, 6.0));
}

#[test]
fn px4_auto_arm_climbs_in_offboard_then_flies() {
    // Given a PX4 in POSCTL and a session allowed to arm
    let mut b = Bench::new(px4_cfg(), SimFc::px4());
    // When it runs
    b.reach(Phase::Flying, 40.0);
    // Then it armed (param1 = 1) once OFFBOARD was confirmed, climbed by setpoints
    let arms = b.fc.commanded(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
    assert_eq!(arms.len(), 1);
    assert_eq!(arms[0].param1, 1.0);
    assert!(b.fc.commanded(MavCmd::MAV_CMD_NAV_TAKEOFF).is_empty());
    assert!(b.s.climb_done());
    // And formation setpoints are allowed now
    b.run(0.5);
    assert!(b.s.may_command(b.t));
    assert!(b.formation > 0);
}

#[test]
fn an_accepted_mode_change_counts_only_when_the_heartbeat_shows_it() {
    // Given a PX4 that ACKs DO_SET_MODE but stays in POSCTL
    let mut fc = SimFc::px4();
    fc.modes_ignored = true;
    let mut b = Bench::new(px4_cfg(), fc);
    b.reach(Phase::SetMode, 5.0);
    // When heartbeats keep showing POSCTL for fc_heartbeat_timeout_s after the ACK
    b.run(3.5);
    // Then the session never tried to arm, warned, and asked for OFFBOARD again
    assert_eq!(*b.s.phase(), Phase::SetMode);
    assert!(
        b.fc.commanded(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)
            .is_empty()
    );
    assert_eq!(b.fc.commanded(MavCmd::MAV_CMD_DO_SET_MODE).len(), 2);
    assert_eq!(b.warns_containing("ACCEPTED but no HEARTBEAT confirms"), 1);
    // When the FC finally obeys, then the mode is confirmed and arming follows
    b.fc.modes_ignored = false;
    b.reach(Phase::Climb, 5.0);
}

#[test]
fn ardupilot_sequence_survives_the_boot_reset_and_arming_refusals() {
    // Given an ArduPilot that drops back to STABILIZE at 2.5 s and refuses arming
    // until 35 s (EKF not converged)
    let mut fc = SimFc::apm();
    fc.revert_at = Some(2.5);
    fc.arm_ok_at = 35.0;
    let mut b = Bench::new(px4_cfg(), fc);
    // When the session runs
    b.reach(Phase::Flying, 60.0);
    // Then GUIDED (4) was requested twice: once more after the reset
    let modes = b.fc.commanded(MavCmd::MAV_CMD_DO_SET_MODE);
    assert_eq!(modes.len(), 2);
    assert!(modes.iter().all(|c| c.param2 == 4.0));
    assert_eq!(
        b.warns_containing("mode changed to STABILIZE before arming"),
        1
    );
    // And each arming refusal was logged with its result code, retried until accepted
    let refusals =
        b.warns_containing("MAV_CMD_COMPONENT_ARM_DISARM (400) refused: MAV_RESULT_FAILED (4)");
    assert!(refusals >= 10, "{refusals}");
    let arms = b.fc.commanded(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
    assert_eq!(arms.len(), refusals + 1);
    // And NAV_TAKEOFF carried H in param7; the climb was the FC's, not setpoints
    let takeoff = b.fc.commanded(MavCmd::MAV_CMD_NAV_TAKEOFF);
    assert_eq!(takeoff.len(), 1);
    assert_eq!(takeoff[0].param7, 30.0);
    assert_eq!(b.holds, 0);
    b.run(0.2);
    assert!(b.s.may_command(b.t));
}

#[test]
fn arming_is_given_up_after_the_retry_window() {
    // Given an ArduPilot that refuses arming forever and a 10 s window
    let mut fc = SimFc::apm();
    fc.arm_ok_at = f64::INFINITY;
    fc.arm_refusal = MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
    let cfg = SessionConfig {
        arm_retry_window_s: 10.0,
        ..px4_cfg()
    };
    let mut b = Bench::new(cfg, fc);
    // When it runs for a while
    let failed = b.run_until(30.0, |b| matches!(b.s.phase(), Phase::Failed(_)));
    // Then it failed about 10 s after the first attempt, having logged the refusals
    assert!(failed);
    let (first, _) =
        b.fc.log
            .iter()
            .find(|(_, c)| c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)
            .unwrap();
    assert!((b.t - first - 10.0).abs() < 0.5, "{} {first}", b.t);
    assert!(b.warns_containing("MAV_RESULT_TEMPORARILY_REJECTED (1)") >= 4);
    assert!(!b.fc.armed);
}

#[test]
fn without_auto_arm_the_session_never_arms_and_waits_for_the_pilot() {
    // Given a PX4 and a session that may not arm
    let mut b = Bench::new(SessionConfig::new(SYS, 30.0), SimFc::px4());
    // When it runs for 30 s
    b.reach(Phase::Arm, 10.0);
    b.run(30.0);
    // Then OFFBOARD was set but no arm command was ever sent, and hold setpoints flow
    assert!(
        b.fc.commanded(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)
            .is_empty()
    );
    assert_eq!(*b.s.phase(), Phase::Arm);
    assert!(b.s.wants_hold_setpoints());
    // When the pilot arms
    b.fc.armed = true;
    // Then the climb starts and the session flies
    b.reach(Phase::Flying, 30.0);
    assert!(
        b.fc.commanded(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)
            .is_empty()
    );
}

#[test]
fn a_vehicle_armed_in_another_mode_is_left_to_the_pilot_until_handed_over() {
    // Given an ArduPilot already armed and flying at H in LOITER by the pilot
    let mut fc = SimFc::apm();
    fc.custom_mode = 5;
    fc.armed = true;
    fc.rel_alt = 30.0;
    let mut b = Bench::new(SessionConfig::new(SYS, 30.0), fc);
    // When the session runs
    b.reach(Phase::SetMode, 5.0);
    b.run(10.0);
    // Then it never requests a mode (nor anything else but streams)
    assert!(b.fc.commanded(MavCmd::MAV_CMD_DO_SET_MODE).is_empty());
    assert_eq!(*b.s.phase(), Phase::SetMode);
    // When the pilot selects GUIDED
    b.fc.custom_mode = 4;
    // Then the session flies without a take-off command
    b.reach(Phase::Flying, 5.0);
    assert!(b.fc.commanded(MavCmd::MAV_CMD_NAV_TAKEOFF).is_empty());
}

#[test]
fn mode_names_decode_custom_mode() {
    // Given HEARTBEAT.custom_mode values, when named, then PX4 uses bytes 2 and 3
    let px4 = Some(Autopilot::Px4);
    assert_eq!(mode_name(px4, 6 << 16), "OFFBOARD");
    assert_eq!(mode_name(px4, POSCTL), "POSCTL");
    assert_eq!(mode_name(px4, 4 << 16 | 3 << 24), "AUTO.LOITER");
    assert_eq!(mode_name(px4, 4 << 16 | 6 << 24), "AUTO.LAND");
    assert_eq!(mode_name(px4, 4 << 16 | 99 << 24), "AUTO.99");
    assert_eq!(mode_name(px4, 42 << 16), "PX4 mode 42");
    // And ArduPilot uses the whole value as the Copter mode number
    let apm = Some(Autopilot::ArduPilot);
    assert_eq!(mode_name(apm, 4), "GUIDED");
    assert_eq!(mode_name(apm, 9), "LAND");
    assert_eq!(mode_name(apm, 13), "SPORT");
    assert_eq!(mode_name(apm, 23), "FOLLOW");
    assert_eq!(mode_name(apm, 8), "mode 8");
    assert_eq!(mode_name(apm, u32::MAX), format!("mode {}", u32::MAX));
    // And the DO_SET_MODE parameters match what the HEARTBEAT will show
    for ap in [Autopilot::Px4, Autopilot::ArduPilot] {
        for m in [PX4_OFFBOARD, PX4_LOITER, PX4_LAND, APM_GUIDED, APM_LAND] {
            assert!(m.shown_by(ap, m.custom_mode(ap)));
        }
    }
}

#[test]
fn nothing_panics_on_arbitrary_input() {
    // Given scripted PX4 and ArduPilot sessions disturbed by a deterministic
    // pseudo-random stream of odd inputs: foreign headers, heartbeats of any
    // autopilot, mode and arming, ACKs for commands never sent, positions at the
    // extremes, invalid UTF-8, NaN and backwards clocks, pilot actions, silences
    let mut seed: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut rnd = move |n: u64| {
        seed = seed
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (seed >> 33) % n
    };
    let aps = [
        MavAutopilot::MAV_AUTOPILOT_PX4,
        MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        MavAutopilot::MAV_AUTOPILOT_GENERIC,
        MavAutopilot::MAV_AUTOPILOT_INVALID,
    ];
    let cmds = [
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        MavCmd::MAV_CMD_DO_SET_MODE,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        MavCmd::MAV_CMD_NAV_LAND,
    ];
    let results = [
        MavResult::MAV_RESULT_ACCEPTED,
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        MavResult::MAV_RESULT_DENIED,
        MavResult::MAV_RESULT_UNSUPPORTED,
        MavResult::MAV_RESULT_FAILED,
        MavResult::MAV_RESULT_IN_PROGRESS,
        MavResult::MAV_RESULT_CANCELLED,
    ];
    let modes = [0, 4, 5, 9, POSCTL, 6 << 16, 4 << 16 | 3 << 24, u32::MAX];
    let ints = [0, 1, -1, i32::MAX, i32::MIN, 473_977_420, 30_000];
    let mut seen = std::collections::BTreeSet::new();
    for round in 0..24 {
        let fc = if round % 2 == 0 {
            SimFc::px4()
        } else {
            SimFc::apm()
        };
        let cfg = SessionConfig {
            auto_arm: round % 4 < 2,
            ..SessionConfig::new(SYS, 30.0)
        };
        let mut b = Bench::new(cfg, fc);
        if round % 3 == 0 {
            b.fc.armed = true;
        }
        for _ in 0..3000 {
            b.step();
            let h = hdr(
                if rnd(4) == 0 { 9 } else { SYS },
                if rnd(4) == 0 { 191 } else { 1 },
            );
            let m = match rnd(60) {
                0 => heartbeat(
                    aps[rnd(4) as usize],
                    MavType::MAV_TYPE_QUADROTOR,
                    modes[rnd(8) as usize],
                    rnd(2) == 0,
                ),
                1 | 2 => ack(cmds[rnd(5) as usize], results[rnd(7) as usize]),
                3 => MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: 0,
                    lat: ints[rnd(7) as usize],
                    lon: ints[rnd(7) as usize],
                    alt: ints[rnd(7) as usize],
                    relative_alt: ints[rnd(7) as usize],
                    vx: 0,
                    vy: 0,
                    vz: 0,
                    hdg: 0,
                }),
                4 => MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                    severity: MavSeverity::MAV_SEVERITY_ALERT,
                    text: [0xFFu8; 50].into(),
                }),
                _ => gpi(1, 1, 30.0),
            };
            let now = match rnd(200) {
                0 => f64::NAN,
                1 => b.t - 5.0,
                2 => f64::INFINITY,
                _ => b.t,
            };
            b.s.handle(now, &h, &m);
            match rnd(3000) {
                0 => b.s.mission_complete(now),
                1 => b.fc.custom_mode = modes[rnd(8) as usize],
                2 => b.fc.armed = !b.fc.armed,
                3 => b.fc_silent = !b.fc_silent,
                4 => b.mute = !b.mute,
                5 => b.fc.acks = !b.fc.acks,
                6 => b.s.note_setpoint_sent(now),
                7 => drop(b.s.poll(now)),
                _ => {}
            }
            if *b.s.phase() == Phase::Flying && rnd(300) == 0 {
                b.s.mission_complete(b.t);
            }
            // Then commanding is only ever allowed while Flying
            if b.s.may_command(b.t) {
                assert_eq!(*b.s.phase(), Phase::Flying);
                assert_eq!(b.s.setpoints(b.t), Setpoints::Formation);
            }
            let _ = (
                b.s.wants_hold_setpoints(),
                b.s.climb_done(),
                b.s.autopilot(),
            );
            let p = format!("{:?}", b.s.phase());
            seen.insert(p.split('(').next().unwrap_or("").to_string());
        }
    }
    // And the disturbances still let the sessions visit every phase but
    // WaitHeartbeat-only ones
    for p in [
        "WaitPosition",
        "PreStream",
        "SetMode",
        "Arm",
        "Takeoff",
        "Climb",
        "Flying",
        "Ending",
        "Done",
        "PilotOverride",
        "FcLost",
        "Failed",
    ] {
        assert!(seen.contains(p), "{p} never visited: {seen:?}");
    }
}
