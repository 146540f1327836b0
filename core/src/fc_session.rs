//! The companion daemon's session with its own flight controller (FC): detect the
//! autopilot, request position streams, wait for a fix, take the vehicle into OFFBOARD
//! (PX4) or GUIDED (ArduPilot), arm only if allowed, climb to H, then gate the formation
//! setpoints with one predicate ([`FcSession::may_command`]) and end in hold or land.
//!
//! Transport-free and clock-free like [`crate::agent`]: `now` (the daemon's monotonic
//! clock, seconds) is an input, decoded FC messages go in through [`FcSession::handle`],
//! and the messages to send come out of [`FcSession::poll`]. Setpoints are not made here:
//! [`FcSession::setpoints`] tells the caller which kind to stream (hold, climb, formation).
//!
//! ```text
//! WaitHeartbeat -> RequestStreams -> WaitPosition -> [PX4: PreStream] -> SetMode -> Arm
//!   -> [ArduPilot: Takeoff] -> Climb -> Flying -> Ending -> Done
//! active phases -> FcLost (no HEARTBEAT for fc_heartbeat_timeout_s)
//! WaitPosition -> Flying (already armed in our mode at H: a restarted daemon resumes)
//! Takeoff | Climb | Flying | Ending -> PilotOverride (mode changed or disarmed by others)
//! any phase -> Failed(reason) (invalid config, or a command's budget exhausted)
//! ```
//!
//! Rules (sources in /work/shared/MAVLINK.md):
//! - a mode counts only once HEARTBEAT.custom_mode shows it, never on the ACK alone;
//! - the session never arms unless `auto_arm`, and never requests a mode while the
//!   vehicle is armed in another one: the pilot hands over by selecting OFFBOARD/GUIDED;
//! - PilotOverride is final: later heartbeats showing our mode again do not re-enable
//!   commanding. Taking control back needs a new session (an operator's decision);
//! - FcLost is final once the vehicle has been seen armed; before that a returning
//!   heartbeat restarts the set-up from RequestStreams (the FC may have rebooted);
//! - one command is in flight at a time. A missing ACK is re-sent `command_retries`
//!   times with `confirmation` 1, 2, ...; a re-attempt after a refusal is a new command
//!   (`confirmation` 0). Every refusal is an [`Event::Warn`] naming command and result.

use crate::proto::{COMP_AUTOPILOT, MavHeader, MavMessage};
use mavlink::MessageData;
use mavlink::dialects::ardupilotmega::{
    COMMAND_ACK_DATA, COMMAND_LONG_DATA, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA,
    LOCAL_POSITION_NED_DATA, MavAutopilot, MavCmd, MavModeFlag, MavResult, MavSeverity, MavType,
    STATUSTEXT_DATA,
};
// Deprecated in common.xml, but ArduPilot still serves it: the stream fallback.
#[allow(deprecated)]
use mavlink::dialects::ardupilotmega::{MavDataStream, REQUEST_DATA_STREAM_DATA};

/// DO_SET_MODE param1: MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.
const CUSTOM_MODE_ENABLED: f32 = 1.0;
/// Messages requested with SET_MESSAGE_INTERVAL, in order.
const STREAMS: [u32; 2] = [GLOBAL_POSITION_INT_DATA::ID, LOCAL_POSITION_NED_DATA::ID];
/// A longer gap between caller setpoints restarts the PX4 proof-of-life run, s
/// (PX4 wants more than 2 Hz; COM_OF_LOSS_T defaults to 1 s).
pub const MAX_SETPOINT_GAP_S: f64 = 0.5;
/// The climb is done within this distance of H, metres.
pub const CLIMB_TOLERANCE_M: f64 = 1.0;
/// A session that finds its vehicle armed in its mode within this of H resumes the
/// formation instead of setting up (a restarted daemon), metres.
pub const RESUME_TOLERANCE_M: f64 = 10.0;
/// Interval between arm attempts after a refusal, s. ArduPilot refuses until its EKF
/// converges (32-42 s in SITL); 2 s gives about 20 logged refusals instead of 40.
pub const ARM_RETRY_INTERVAL_S: f64 = 2.0;
/// Words of the notice that the session waits for the pilot to arm (vehicle disarmed in
/// OFFBOARD/GUIDED, `auto_arm` off). A GCS shows it; the SITL's simulated pilot acts on it.
pub const PILOT_ARM_NOTICE: &str = "waiting for the pilot to arm";
/// Words of the notice that the session waits for the pilot to select OFFBOARD/GUIDED.
pub const PILOT_MODE_NOTICE: &str = "waiting for the pilot to select";

pub use crate::modes::Autopilot;
use crate::modes::mode_name;

/// What the vehicle does when the mission is complete.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum EndAction {
    /// Hover in place: PX4 AUTO.LOITER, ArduPilot LOITER.
    #[default]
    Hold,
    /// Land in place: PX4 AUTO.LAND, ArduPilot LAND.
    Land,
}

/// Session parameters, with units, defaults and valid ranges ([`SessionConfig::validate`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionConfig {
    /// System id of this vehicle (its FC and its companion share it).
    pub sysid: u8,
    /// H, the formation altitude above home, metres (2-1000): the climb target.
    pub altitude_m: f64,
    /// Arm the vehicle ourselves. Default false: the pilot arms, the session never does.
    pub auto_arm: bool,
    /// Wait for a COMMAND_ACK before re-sending, s (default 1.0, range 0.05-10).
    pub command_timeout_s: f64,
    /// Re-transmissions of an unacknowledged command, and refusals tolerated per goal
    /// before giving up (default 5, range 0-50).
    pub command_retries: u32,
    /// Keep retrying a refused arm this long after the first attempt, s (default 90,
    /// range 0-600): ArduPilot refuses arming ~32-42 s until its EKF converges.
    pub arm_retry_window_s: f64,
    /// No FC HEARTBEAT for this long means the FC is lost, s (default 3.0: ~3 missed 1 Hz
    /// heartbeats; range 1.5-30). Also the time allowed for a HEARTBEAT to confirm an
    /// accepted mode change or arm.
    pub fc_heartbeat_timeout_s: f64,
    /// Own position older than this is stale, s (default 0.5, range 0.05-10).
    pub position_timeout_s: f64,
    /// What `mission_complete` does (default Hold).
    pub end_action: EndAction,
    /// PX4: caller setpoints streamed at least this long before OFFBOARD is requested,
    /// s (default 1.0, range 0-10; the PX4 docs say "more than 1 s" at > 2 Hz).
    pub prestream_s: f64,
    /// ArduPilot: no position for this long triggers the REQUEST_DATA_STREAM fallback,
    /// and repeats it, s (default 3.0, range 0.5-60).
    pub stream_fallback_s: f64,
    /// Rate of GLOBAL_POSITION_INT and LOCAL_POSITION_NED requested with
    /// SET_MESSAGE_INTERVAL, Hz (default 50, range 10-100); the ArduPilot REQUEST_DATA_STREAM
    /// fallback asks for the same rate.
    pub position_hz: f64,
}

impl SessionConfig {
    /// Defaults for vehicle `sysid` flying at `altitude_m` above home.
    pub fn new(sysid: u8, altitude_m: f64) -> Self {
        Self {
            sysid,
            altitude_m,
            auto_arm: false,
            command_timeout_s: 1.0,
            command_retries: 5,
            arm_retry_window_s: 90.0,
            fc_heartbeat_timeout_s: 3.0,
            position_timeout_s: 0.5,
            end_action: EndAction::Hold,
            prestream_s: 1.0,
            stream_fallback_s: 3.0,
            position_hz: 50.0,
        }
    }

    /// Checks every range (NaN and infinities fail).
    pub fn validate(&self) -> Result<(), SessionConfigError> {
        let check = |key: &'static str, v: f64, lo: f64, hi: f64| {
            if (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(SessionConfigError {
                    key,
                    reason: format!("is {v}, must be within {lo}..={hi}"),
                })
            }
        };
        check("altitude_m", self.altitude_m, 2.0, 1000.0)?;
        check("command_timeout_s", self.command_timeout_s, 0.05, 10.0)?;
        check(
            "command_retries",
            f64::from(self.command_retries),
            0.0,
            50.0,
        )?;
        check("arm_retry_window_s", self.arm_retry_window_s, 0.0, 600.0)?;
        check(
            "fc_heartbeat_timeout_s",
            self.fc_heartbeat_timeout_s,
            1.5,
            30.0,
        )?;
        check("position_timeout_s", self.position_timeout_s, 0.05, 10.0)?;
        check("prestream_s", self.prestream_s, 0.0, 10.0)?;
        check("stream_fallback_s", self.stream_fallback_s, 0.5, 60.0)
    }
}

/// A session parameter out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("FC session config: {key} {reason}")]
pub struct SessionConfigError {
    /// The offending field.
    pub key: &'static str,
    /// Why it was refused.
    pub reason: String,
}

/// Where the session is. See the module documentation for the transitions.
#[derive(Debug, Clone, PartialEq)]
pub enum Phase {
    /// No HEARTBEAT from a PX4 or ArduPilot autopilot at (sysid, 1) yet.
    WaitHeartbeat,
    /// SET_MESSAGE_INTERVAL for GLOBAL_POSITION_INT and LOCAL_POSITION_NED.
    RequestStreams,
    /// Waiting for a fresh GLOBAL_POSITION_INT with a fix.
    WaitPosition,
    /// PX4: the caller streams hold setpoints; OFFBOARD is requested after `prestream_s`.
    PreStream,
    /// Requesting OFFBOARD/GUIDED until a HEARTBEAT shows it.
    SetMode,
    /// Arming (auto_arm) or waiting for the pilot to arm.
    Arm,
    /// ArduPilot: NAV_TAKEOFF to H.
    Takeoff,
    /// Climbing to H (PX4 and already-airborne ArduPilot: caller setpoints with vz < 0).
    Climb,
    /// At H, in our mode, armed: formation setpoints while `may_command`.
    Flying,
    /// Mission complete: requesting the hold or land mode.
    Ending,
    /// The end mode is confirmed (or the vehicle disarmed while ending).
    Done,
    /// Someone else changed the mode or disarmed after we took control. Final.
    PilotOverride,
    /// No FC HEARTBEAT for `fc_heartbeat_timeout_s`.
    FcLost,
    /// The session gave up; the reason was also sent as an event.
    Failed(String),
}

/// Something for the caller to log (tracing) or show.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// Progress and FC STATUSTEXT of severity NOTICE and below.
    Info(String),
    /// Refusals, timeouts, overrides, stale data, FC STATUSTEXT of severity WARNING and above.
    Warn(String),
}

/// The kind of setpoint the caller should stream now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Setpoints {
    /// Nothing (not ours to command, or the FC flies its own take-off).
    None,
    /// Zero velocity: PX4's offboard proof of life before arming, and a stop while ending.
    Hold,
    /// Zero horizontal velocity and vz < 0 (NED) towards H; see [`FcSession::climb_done`].
    Climb,
    /// The Agent's formation velocity setpoints.
    Formation,
}

/// Counters of FC inputs the session ignored.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SessionStats {
    /// Messages from another system, or from a component other than the autopilot.
    pub foreign: u64,
    /// Heartbeats of a GCS, a companion or an unsupported autopilot at the FC's address.
    pub not_fc: u64,
    /// GLOBAL_POSITION_INT without a fix (lat and lon zero, or out of range).
    pub bad_position: u64,
    /// COMMAND_ACKs for no command awaiting one.
    pub stray_acks: u64,
    /// Calls with a non-finite `now`.
    pub bad_time: u64,
}

/// A custom mode: PX4 main and sub mode, or ArduPilot's mode number in `main`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Mode {
    /// PX4 main mode (custom_mode byte 2), or the ArduPilot mode number.
    main: u32,
    /// PX4 sub mode (custom_mode byte 3); 0 matches any sub mode. Unused on ArduPilot.
    sub: u32,
}

const PX4_OFFBOARD: Mode = Mode { main: 6, sub: 0 };
const PX4_LOITER: Mode = Mode { main: 4, sub: 3 };
const PX4_LAND: Mode = Mode { main: 4, sub: 6 };
const APM_GUIDED: Mode = Mode { main: 4, sub: 0 };
const APM_LOITER: Mode = Mode { main: 5, sub: 0 };
const APM_LAND: Mode = Mode { main: 9, sub: 0 };

impl Mode {
    /// Whether HEARTBEAT.custom_mode shows this mode.
    fn shown_by(self, ap: Autopilot, custom_mode: u32) -> bool {
        match ap {
            Autopilot::Px4 => {
                (custom_mode >> 16) & 0xFF == self.main
                    && (self.sub == 0 || custom_mode >> 24 == self.sub)
            }
            Autopilot::ArduPilot => custom_mode == self.main,
        }
    }
    /// The HEARTBEAT.custom_mode of this mode.
    fn custom_mode(self, ap: Autopilot) -> u32 {
        match ap {
            Autopilot::Px4 => (self.main & 0xFF) << 16 | (self.sub & 0xFF) << 24,
            Autopilot::ArduPilot => self.main,
        }
    }
    /// DO_SET_MODE parameters.
    fn params(self) -> [f32; 7] {
        let (m, s) = (self.main as f32, self.sub as f32);
        [CUSTOM_MODE_ENABLED, m, s, 0.0, 0.0, 0.0, 0.0]
    }
}

/// "MAV_CMD_X (n)", for events.
fn cmd_name(cmd: MavCmd) -> String {
    format!("{cmd:?} ({})", cmd as u32)
}

/// Refusals that no retry will change.
fn is_permanent(r: MavResult) -> bool {
    matches!(
        r,
        MavResult::MAV_RESULT_UNSUPPORTED
            | MavResult::MAV_RESULT_COMMAND_INT_ONLY
            | MavResult::MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME
    )
}

/// A COMMAND_LONG to the autopilot of `sysid`.
fn command_long(sysid: u8, command: MavCmd, p: [f32; 7], confirmation: u8) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command,
        target_system: sysid,
        target_component: COMP_AUTOPILOT,
        confirmation,
    })
}

/// The latest accepted FC HEARTBEAT.
#[derive(Debug, Clone, Copy)]
struct Beat {
    /// Arrival time, s.
    t: f64,
    /// HEARTBEAT.custom_mode.
    custom_mode: u32,
    /// MAV_MODE_FLAG_SAFETY_ARMED is set.
    armed: bool,
}

/// The latest valid own GLOBAL_POSITION_INT.
#[derive(Debug, Clone, Copy)]
struct Fix {
    /// Arrival time, s.
    t: f64,
    /// Altitude above home, metres.
    relative_alt_m: f64,
}

/// The command awaiting its COMMAND_ACK.
#[derive(Debug, Clone, Copy)]
struct Pending {
    /// Command id (ACKs are matched on it).
    cmd: MavCmd,
    /// Its parameters, for re-transmission.
    params: [f32; 7],
    /// Last transmission, s.
    sent_at: f64,
    /// Transmissions so far (1 + retries).
    sends: u32,
}

/// How the last command of the current phase ended.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Outcome {
    /// MAV_RESULT_ACCEPTED.
    Accepted,
    /// Any other final result.
    Refused(MavResult),
    /// No ACK after `command_retries` re-transmissions.
    NoAck,
}

/// Progress towards the current phase's goal (reset on every phase change).
#[derive(Debug, Clone, Copy)]
struct Goal {
    /// Refusals, timeouts and unconfirmed acceptances so far.
    failures: u32,
    /// Commands issued (not counting re-transmissions).
    rounds: u32,
    /// No new attempt before this time, s.
    next_at: f64,
    /// Accepted: a HEARTBEAT must confirm it before this time, s.
    confirm_by: Option<f64>,
}

const FRESH_GOAL: Goal = Goal {
    failures: 0,
    rounds: 0,
    next_at: f64::NEG_INFINITY,
    confirm_by: None,
};

/// Result of one step towards a goal.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Pursuit {
    /// Still trying.
    Waiting,
    /// ACCEPTED, and the ACK is the confirmation.
    Accepted,
    /// The budget is spent.
    Exhausted,
}

/// An uninterrupted run of caller setpoints (gaps <= MAX_SETPOINT_GAP_S).
#[derive(Debug, Clone, Copy)]
struct Run {
    /// First setpoint of the run, s.
    first: f64,
    /// Latest setpoint, s.
    last: f64,
    /// Setpoints in the run.
    count: u32,
}

/// The session with one flight controller.
#[derive(Debug, Clone)]
pub struct FcSession {
    /// Parameters (validated in `new`; invalid ones put the session in Failed).
    cfg: SessionConfig,
    /// Where the session is.
    phase: Phase,
    /// When the phase was entered, s.
    since: f64,
    /// Detected from the first accepted HEARTBEAT; later heartbeats must agree.
    autopilot: Option<Autopilot>,
    /// Latest accepted FC HEARTBEAT.
    beat: Option<Beat>,
    /// Latest valid own position.
    fix: Option<Fix>,
    /// The command awaiting its ACK (one at a time).
    pending: Option<Pending>,
    /// How the last command of this phase ended, until the phase step consumes it.
    outcome: Option<Outcome>,
    /// Attempts towards the current phase's goal.
    goal: Goal,
    /// Next SET_MESSAGE_INTERVAL to request (index into STREAMS).
    stream_idx: usize,
    /// A SET_MESSAGE_INTERVAL was refused or unanswered.
    interval_failed: bool,
    /// Last REQUEST_DATA_STREAM, s.
    fallback_at: Option<f64>,
    /// Current run of caller setpoints (PX4 proof of life).
    run: Option<Run>,
    /// Times the mode reverted before arming and was requested again.
    reversions: u32,
    /// Mode requests gave up without auto_arm: the pilot must select the mode.
    mode_left_to_pilot: bool,
    /// First arm attempt; the arm retry window runs from it, s.
    arm_first_at: Option<f64>,
    /// The vehicle was seen armed: a lost FC is then never set up again.
    ever_armed: bool,
    /// The climb is flown by caller setpoints (PX4; ArduPilot already airborne).
    climb_by_setpoints: bool,
    /// The mode `mission_complete` asked for.
    end_mode: Option<Mode>,
    /// A once-per-phase notice (waiting for the pilot, no position) was given.
    noticed: bool,
    /// Stale own position was reported while flying (cleared by a fresh fix).
    stale_reported: bool,
    /// Events not yet returned by `poll`.
    events: Vec<Event>,
    /// Counters of ignored inputs.
    pub stats: SessionStats,
}

impl FcSession {
    /// A session waiting for the FC's first HEARTBEAT (Failed if `cfg` is invalid).
    pub fn new(cfg: SessionConfig) -> Self {
        let (phase, events) = match cfg.validate() {
            Ok(()) => (Phase::WaitHeartbeat, vec![]),
            Err(e) => (
                Phase::Failed(e.to_string()),
                vec![Event::Warn(e.to_string())],
            ),
        };
        Self {
            cfg,
            phase,
            since: 0.0,
            autopilot: None,
            beat: None,
            fix: None,
            pending: None,
            outcome: None,
            goal: FRESH_GOAL,
            stream_idx: 0,
            interval_failed: false,
            fallback_at: None,
            run: None,
            reversions: 0,
            mode_left_to_pilot: false,
            arm_first_at: None,
            ever_armed: false,
            climb_by_setpoints: false,
            end_mode: None,
            noticed: false,
            stale_reported: false,
            events,
            stats: SessionStats::default(),
        }
    }

    /// A decoded message from the FC link. Only (sysid, component 1) is listened to.
    pub fn handle(&mut self, now: f64, header: &MavHeader, msg: &MavMessage) {
        if !now.is_finite() {
            self.stats.bad_time += 1;
            return;
        }
        if header.system_id != u32::from(self.cfg.sysid) || header.component_id != COMP_AUTOPILOT {
            self.stats.foreign += 1;
            return;
        }
        // Judge the gap before taking the message: an outage longer than the heartbeat
        // timeout that ends between two polls must still count (it would be hidden by
        // the heartbeat that ends it).
        self.watch_fc(now);
        match msg {
            MavMessage::HEARTBEAT(d) => self.on_heartbeat(now, d),
            MavMessage::GLOBAL_POSITION_INT(d) => self.on_position(now, d),
            MavMessage::COMMAND_ACK(d) => self.on_ack(now, d),
            MavMessage::STATUSTEXT(d) => self.on_statustext(d),
            _ => {}
        }
    }

    /// Messages to send to the FC now (commands, retries) and events to report.
    pub fn poll(&mut self, now: f64) -> (Vec<MavMessage>, Vec<Event>) {
        let mut out = Vec::new();
        if now.is_finite() {
            self.watch_fc(now);
            self.watch_position(now);
            self.service_pending(now, &mut out);
            self.step(now, &mut out);
        } else {
            self.stats.bad_time += 1;
        }
        (out, std::mem::take(&mut self.events))
    }

    /// True when formation velocity setpoints may be sent now: Flying, FC heartbeat
    /// fresh, the latest HEARTBEAT shows our mode (OFFBOARD/GUIDED) and armed, and the
    /// own position is fresh.
    pub fn may_command(&self, now: f64) -> bool {
        self.phase == Phase::Flying
            && self.fc_alive(now)
            && self.position_fresh(now)
            && self
                .beat
                .is_some_and(|b| b.armed && self.shows(self.flight_mode(), b.custom_mode))
    }

    /// What the caller should stream now (None whenever the FC heartbeat is stale).
    pub fn setpoints(&self, now: f64) -> Setpoints {
        match self.phase_setpoints() {
            _ if !self.fc_alive(now) => Setpoints::None,
            Setpoints::Formation if !self.may_command(now) => Setpoints::None,
            s => s,
        }
    }

    /// The phase wants zero-velocity setpoints: PX4 PreStream, and PX4 SetMode/Arm (the
    /// stream must not stop before arming), and Ending until the end mode shows.
    pub fn wants_hold_setpoints(&self) -> bool {
        self.phase_setpoints() == Setpoints::Hold
    }

    /// Records one setpoint sent to the FC (any kind). Counts PX4's proof of life.
    pub fn note_setpoint_sent(&mut self, now: f64) {
        if !now.is_finite() {
            self.stats.bad_time += 1;
            return;
        }
        self.run = match self.run {
            Some(r) if now >= r.last && now - r.last <= MAX_SETPOINT_GAP_S => Some(Run {
                last: now,
                count: r.count.saturating_add(1),
                ..r
            }),
            _ => Some(Run {
                first: now,
                last: now,
                count: 1,
            }),
        };
    }

    /// The latest relative altitude is within CLIMB_TOLERANCE_M of H.
    pub fn climb_done(&self) -> bool {
        self.fix
            .is_some_and(|f| (f.relative_alt_m - self.cfg.altitude_m).abs() <= CLIMB_TOLERANCE_M)
    }

    /// Latest altitude above home from GLOBAL_POSITION_INT.relative_alt, metres.
    pub fn relative_alt_m(&self) -> Option<f64> {
        self.fix.map(|f| f.relative_alt_m)
    }

    /// Where the session is.
    pub fn phase(&self) -> &Phase {
        &self.phase
    }

    /// The detected autopilot.
    pub fn autopilot(&self) -> Option<Autopilot> {
        self.autopilot
    }

    /// The session's parameters.
    pub fn config(&self) -> &SessionConfig {
        &self.cfg
    }

    /// Begins Ending (hold or land per `end_action`) from Takeoff, Climb or Flying.
    /// Before take-off it goes straight to Done; in final phases it does nothing.
    pub fn mission_complete(&mut self, now: f64) {
        self.end_with(now, self.cfg.end_action);
    }

    /// Like [`FcSession::mission_complete`], with `action` instead of the configured one
    /// (a failsafe, such as every peer lost, has its own).
    pub fn end_with(&mut self, now: f64, action: EndAction) {
        if !now.is_finite() {
            self.stats.bad_time += 1;
            return;
        }
        match self.phase {
            Phase::Takeoff | Phase::Climb | Phase::Flying => {
                let end = match (self.autopilot, action) {
                    (Some(Autopilot::ArduPilot), EndAction::Hold) => APM_LOITER,
                    (Some(Autopilot::ArduPilot), EndAction::Land) => APM_LAND,
                    (_, EndAction::Hold) => PX4_LOITER,
                    (_, EndAction::Land) => PX4_LAND,
                };
                self.end_mode = Some(end);
                self.info(format!("mission complete: requesting {}", self.name(end)));
                self.enter(now, Phase::Ending);
            }
            Phase::WaitHeartbeat
            | Phase::RequestStreams
            | Phase::WaitPosition
            | Phase::PreStream
            | Phase::SetMode
            | Phase::Arm => {
                self.info("mission complete before take-off: nothing to end".into());
                self.enter(now, Phase::Done);
            }
            _ => self.info(format!(
                "mission complete in {:?}: nothing to do",
                self.phase
            )),
        }
    }

    // ---- inputs ----

    fn on_heartbeat(&mut self, now: f64, d: &HEARTBEAT_DATA) {
        let ap = match (d.mavtype, d.autopilot) {
            (MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER, _) => None,
            (_, MavAutopilot::MAV_AUTOPILOT_PX4) => Some(Autopilot::Px4),
            (_, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA) => Some(Autopilot::ArduPilot),
            _ => None,
        };
        // A GCS, a companion, another autopilot type, or one that contradicts the first.
        let Some(ap) = ap.filter(|&a| self.autopilot.is_none_or(|s| s == a)) else {
            self.stats.not_fc += 1;
            return;
        };
        let armed = d
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        self.beat = Some(Beat {
            t: now,
            custom_mode: d.custom_mode,
            armed,
        });
        self.ever_armed |= armed;
        match self.phase {
            Phase::WaitHeartbeat => {
                self.autopilot = Some(ap);
                self.info(format!("{ap:?} autopilot on system {}", self.cfg.sysid));
                self.enter(now, Phase::RequestStreams);
            }
            Phase::FcLost if !self.ever_armed => {
                // The FC may have rebooted: start over, keeping what it told us.
                self.info("FC heartbeat back before arming: setting up again".into());
                *self = Self {
                    phase: Phase::FcLost,
                    autopilot: self.autopilot,
                    beat: self.beat,
                    fix: self.fix,
                    run: self.run,
                    events: std::mem::take(&mut self.events),
                    stats: self.stats,
                    ..Self::new(self.cfg.clone())
                };
                self.enter(now, Phase::RequestStreams);
            }
            Phase::FcLost if !self.noticed => {
                self.noticed = true;
                self.info("FC heartbeat back; the vehicle was armed, so FcLost stays".into());
            }
            Phase::Takeoff | Phase::Climb | Phase::Flying => self.check_control(now),
            _ => {}
        }
    }

    fn on_position(&mut self, now: f64, d: &GLOBAL_POSITION_INT_DATA) {
        let fix = (-900_000_000..=900_000_000).contains(&d.lat)
            && (-1_800_000_000..=1_800_000_000).contains(&d.lon)
            && !(d.lat == 0 && d.lon == 0);
        if !fix {
            self.stats.bad_position += 1;
            return;
        }
        self.fix = Some(Fix {
            t: now,
            relative_alt_m: f64::from(d.relative_alt) * 1e-3,
        });
    }

    fn on_ack(&mut self, now: f64, d: &COMMAND_ACK_DATA) {
        let Some(p) = self.pending.as_mut().filter(|p| p.cmd == d.command) else {
            self.stats.stray_acks += 1;
            return;
        };
        match d.result {
            MavResult::MAV_RESULT_ACCEPTED => {
                self.pending = None;
                self.outcome = Some(Outcome::Accepted);
            }
            MavResult::MAV_RESULT_IN_PROGRESS => p.sent_at = now,
            r => {
                let cmd = p.cmd;
                self.pending = None;
                self.outcome = Some(Outcome::Refused(r));
                self.warn(format!("{} refused: {r:?} ({})", cmd_name(cmd), r as u32));
            }
        }
    }

    fn on_statustext(&mut self, d: &STATUSTEXT_DATA) {
        let bytes: &[u8] = &d.text[..];
        let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
        let text = format!("FC: {}", String::from_utf8_lossy(&bytes[..end]));
        if d.severity as u32 <= MavSeverity::MAV_SEVERITY_WARNING as u32 {
            self.warn(text);
        } else {
            self.info(text);
        }
    }

    // ---- per-poll watchdogs ----

    fn watch_fc(&mut self, now: f64) {
        let active = matches!(
            self.phase,
            Phase::RequestStreams
                | Phase::WaitPosition
                | Phase::PreStream
                | Phase::SetMode
                | Phase::Arm
                | Phase::Takeoff
                | Phase::Climb
                | Phase::Flying
                | Phase::Ending
        );
        if active && !self.fc_alive(now) {
            self.warn(format!(
                "no FC HEARTBEAT for {} s in {:?}: not commanding (FcLost)",
                self.cfg.fc_heartbeat_timeout_s, self.phase
            ));
            self.enter(now, Phase::FcLost);
        }
    }

    fn watch_position(&mut self, now: f64) {
        if self.phase != Phase::Flying {
            return;
        }
        let fresh = self.position_fresh(now);
        if !fresh && !self.stale_reported {
            self.stale_reported = true;
            self.warn(format!(
                "own position older than {} s: formation setpoints paused",
                self.cfg.position_timeout_s
            ));
        } else if fresh && self.stale_reported {
            self.stale_reported = false;
            self.info("own position fresh again: formation setpoints resume".into());
        }
    }

    fn service_pending(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        let (sysid, retries) = (self.cfg.sysid, self.cfg.command_retries);
        let Some(p) = self.pending.as_mut() else {
            return;
        };
        if now - p.sent_at < self.cfg.command_timeout_s {
            return;
        }
        if p.sends <= retries {
            let confirmation = u8::try_from(p.sends).unwrap_or(u8::MAX);
            out.push(command_long(sysid, p.cmd, p.params, confirmation));
            p.sends += 1;
            p.sent_at = now;
        } else {
            let (cmd, sends) = (p.cmd, p.sends);
            self.pending = None;
            self.outcome = Some(Outcome::NoAck);
            self.warn(format!(
                "{}: no COMMAND_ACK after {sends} sends",
                cmd_name(cmd)
            ));
        }
    }

    // ---- phases ----

    fn step(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        match self.phase {
            Phase::RequestStreams => self.step_streams(now, out),
            Phase::WaitPosition => self.step_wait_position(now, out),
            Phase::PreStream if self.prestream_done(now) => {
                self.info("setpoint stream established: requesting OFFBOARD".into());
                self.enter(now, Phase::SetMode);
            }
            Phase::SetMode => self.step_set_mode(now, out),
            Phase::Arm => self.step_arm(now, out),
            Phase::Takeoff => self.step_takeoff(now, out),
            Phase::Climb if self.climb_done() && self.position_fresh(now) => {
                self.info(format!("at H = {} m: flying", self.cfg.altitude_m));
                self.enter(now, Phase::Flying);
            }
            Phase::Ending => self.step_ending(now, out),
            _ => {}
        }
    }

    fn step_streams(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        match self.outcome.take() {
            Some(Outcome::Accepted) => self.stream_idx += 1,
            Some(_) => {
                self.interval_failed = true;
                self.stream_idx += 1;
            }
            None => {}
        }
        if self.pending.is_some() {
            return;
        }
        if let Some(&id) = STREAMS.get(self.stream_idx) {
            let interval_us = (1e6 / self.cfg.position_hz.clamp(10.0, 100.0)) as f32;
            let p = [id as f32, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0];
            self.send(now, out, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, p);
            return;
        }
        if self.interval_failed {
            if self.autopilot == Some(Autopilot::ArduPilot) {
                self.warn("SET_MESSAGE_INTERVAL failed: using REQUEST_DATA_STREAM".into());
                self.request_data_stream(now, out);
            } else {
                self.warn("SET_MESSAGE_INTERVAL failed: relying on PX4's default streams".into());
            }
        }
        self.enter(now, Phase::WaitPosition);
    }

    fn step_wait_position(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        if self.position_fresh(now) {
            self.info("valid position estimate".into());
            // A restarted daemon: the vehicle is already armed in our mode and flying at
            // H. Resume the formation at once: no hold stream (it would brake the vehicle),
            // no mode request, no arming.
            let target = self.flight_mode();
            let resume = self
                .beat
                .is_some_and(|b| b.armed && self.shows(target, b.custom_mode))
                && self.fix.is_some_and(|f| {
                    (f.relative_alt_m - self.cfg.altitude_m).abs() <= RESUME_TOLERANCE_M
                });
            if resume {
                let alt = self.fix.map_or(0.0, |f| f.relative_alt_m);
                self.info(format!(
                    "armed in {} at {alt:.1} m: resuming the formation",
                    self.name(target)
                ));
                self.enter(now, Phase::Flying);
                return;
            }
            let next = match self.autopilot {
                Some(Autopilot::Px4) => Phase::PreStream,
                _ => Phase::SetMode,
            };
            self.enter(now, next);
            return;
        }
        let last = self.fallback_at.map_or(self.since, |t| t.max(self.since));
        if now - last < self.cfg.stream_fallback_s {
            return;
        }
        let first = !self.noticed;
        self.noticed = true;
        if self.autopilot == Some(Autopilot::ArduPilot) {
            if first {
                self.warn(format!(
                    "no position after {} s: requesting REQUEST_DATA_STREAM POSITION",
                    self.cfg.stream_fallback_s
                ));
            }
            self.request_data_stream(now, out);
        } else if first {
            self.warn("no GLOBAL_POSITION_INT with a fix yet: waiting".into());
        }
    }

    fn step_set_mode(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        if self.setpoints_lapsed(now) {
            return;
        }
        let Some(b) = self.beat else { return };
        let target = self.flight_mode();
        if self.shows(target, b.custom_mode) {
            self.info(format!("{} confirmed by HEARTBEAT", self.name(target)));
            self.enter(now, Phase::Arm);
            return;
        }
        if b.armed {
            // Armed in another mode: the pilot is flying. Never take over.
            if !self.noticed {
                self.noticed = true;
                let cur = mode_name(self.autopilot, b.custom_mode);
                let msg = format!("armed in {cur}: {PILOT_MODE_NOTICE} {}", self.name(target));
                self.info(msg);
            }
            return;
        }
        if self.mode_left_to_pilot {
            return;
        }
        let cmd = MavCmd::MAV_CMD_DO_SET_MODE;
        let timeout = self.cfg.command_timeout_s;
        if self.pursue(now, out, cmd, target.params(), false, None, timeout) == Pursuit::Exhausted {
            self.mode_exhausted(now, target);
        }
    }

    fn step_arm(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        if self.setpoints_lapsed(now) {
            return;
        }
        let Some(b) = self.beat else { return };
        let target = self.flight_mode();
        let in_mode = self.shows(target, b.custom_mode);
        if b.armed && in_mode {
            self.info(format!(
                "armed in {}: climbing to {} m",
                self.name(target),
                self.cfg.altitude_m
            ));
            if self.autopilot == Some(Autopilot::ArduPilot) {
                self.enter(now, Phase::Takeoff);
            } else {
                self.climb_by_setpoints = true;
                self.enter(now, Phase::Climb);
            }
            return;
        }
        if !in_mode {
            if !b.armed {
                // ArduPilot resets to STABILIZE early in boot: request the mode again.
                self.reversions += 1;
                let cur = mode_name(self.autopilot, b.custom_mode);
                if self.reversions > self.cfg.command_retries {
                    self.mode_exhausted(now, target);
                } else {
                    self.warn(format!(
                        "mode changed to {cur} before arming: requesting {} again",
                        self.name(target)
                    ));
                }
            }
            if !matches!(self.phase, Phase::Failed(_)) {
                self.enter(now, Phase::SetMode);
            }
            return;
        }
        if !self.cfg.auto_arm {
            if !self.noticed {
                self.noticed = true;
                self.info(format!("in {}: {PILOT_ARM_NOTICE}", self.name(target)));
            }
            return;
        }
        let first = *self.arm_first_at.get_or_insert(now);
        let deadline = Some(first + self.cfg.arm_retry_window_s);
        let cmd = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;
        let p = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        if self.pursue(now, out, cmd, p, false, deadline, ARM_RETRY_INTERVAL_S)
            == Pursuit::Exhausted
        {
            let why = format!(
                "arming not achieved within {} s",
                self.cfg.arm_retry_window_s
            );
            self.fail(now, why);
        }
    }

    fn step_takeoff(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        let airborne = self
            .fix
            .is_some_and(|f| f.relative_alt_m > CLIMB_TOLERANCE_M);
        if self.goal.rounds == 0 && airborne {
            self.info("already airborne: climbing with setpoints, no NAV_TAKEOFF".into());
            self.climb_by_setpoints = true;
            self.enter(now, Phase::Climb);
            return;
        }
        let h = self.cfg.altitude_m as f32;
        let p = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, h];
        let timeout = self.cfg.command_timeout_s;
        match self.pursue(
            now,
            out,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            p,
            true,
            None,
            timeout,
        ) {
            Pursuit::Accepted => {
                self.climb_by_setpoints = false;
                self.enter(now, Phase::Climb);
            }
            Pursuit::Exhausted => self.fail(now, "NAV_TAKEOFF not accepted".into()),
            Pursuit::Waiting => {}
        }
    }

    fn step_ending(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        let (Some(end), Some(b)) = (self.end_mode, self.beat) else {
            return;
        };
        if self.shows(end, b.custom_mode) {
            self.info(format!("{} confirmed by HEARTBEAT: done", self.name(end)));
            self.enter(now, Phase::Done);
        } else if !b.armed {
            self.info("disarmed while ending: done".into());
            self.enter(now, Phase::Done);
        } else if !self.shows(self.flight_mode(), b.custom_mode) {
            let cur = mode_name(self.autopilot, b.custom_mode);
            self.warn(format!(
                "pilot or GCS took over in {cur} while ending: PilotOverride"
            ));
            self.enter(now, Phase::PilotOverride);
        } else {
            let timeout = self.cfg.command_timeout_s;
            let cmd = MavCmd::MAV_CMD_DO_SET_MODE;
            if self.pursue(now, out, cmd, end.params(), false, None, timeout) == Pursuit::Exhausted
            {
                let why = format!(
                    "{} not achieved; the FC failsafe takes over",
                    self.name(end)
                );
                self.fail(now, why);
            }
        }
    }

    // ---- helpers ----

    /// One step towards a goal reached by `cmd`. The caller checks the goal itself (from
    /// HEARTBEAT) first; here refusals wait `retry_s`, an ACCEPTED not confirmed by a
    /// HEARTBEAT within `fc_heartbeat_timeout_s` counts as a failure, and the budget is
    /// `deadline` if given, else `command_retries` failures (a missing ACK ends it).
    #[allow(clippy::too_many_arguments)]
    fn pursue(
        &mut self,
        now: f64,
        out: &mut Vec<MavMessage>,
        cmd: MavCmd,
        params: [f32; 7],
        ack_confirms: bool,
        deadline: Option<f64>,
        retry_s: f64,
    ) -> Pursuit {
        match self.outcome.take() {
            Some(Outcome::Accepted) if ack_confirms => return Pursuit::Accepted,
            Some(Outcome::Accepted) => {
                self.goal.confirm_by = Some(now + self.cfg.fc_heartbeat_timeout_s);
            }
            Some(Outcome::Refused(r)) => {
                self.goal.failures += 1;
                self.goal.next_at = now + retry_s;
                if is_permanent(r) {
                    return Pursuit::Exhausted;
                }
            }
            Some(Outcome::NoAck) => {
                self.goal.failures += 1;
                self.goal.next_at = now;
                if deadline.is_none() {
                    return Pursuit::Exhausted;
                }
            }
            None => {}
        }
        if self.goal.confirm_by.is_some_and(|t| now > t) {
            self.warn(format!(
                "{} ACCEPTED but no HEARTBEAT confirms it after {} s",
                cmd_name(cmd),
                self.cfg.fc_heartbeat_timeout_s
            ));
            self.goal.failures += 1;
            self.goal.confirm_by = None;
            self.goal.next_at = now;
        }
        let spent = match deadline {
            Some(t) => now > t,
            None => self.goal.failures > self.cfg.command_retries,
        };
        if spent {
            return Pursuit::Exhausted;
        }
        if self.pending.is_none() && self.goal.confirm_by.is_none() && now >= self.goal.next_at {
            self.goal.rounds += 1;
            self.send(now, out, cmd, params);
        }
        Pursuit::Waiting
    }

    fn mode_exhausted(&mut self, now: f64, target: Mode) {
        let name = self.name(target);
        if self.cfg.auto_arm {
            self.fail(now, format!("{name} could not be set"));
        } else if !self.mode_left_to_pilot {
            self.mode_left_to_pilot = true;
            self.warn(format!("{name} could not be set: {PILOT_MODE_NOTICE} it"));
        }
    }

    /// Goes from Takeoff/Climb/Flying to PilotOverride if the latest HEARTBEAT shows
    /// another mode or disarmed.
    fn check_control(&mut self, now: f64) {
        let Some(b) = self.beat else { return };
        let target = self.flight_mode();
        let why = if !b.armed {
            "vehicle disarmed".to_string()
        } else if !self.shows(target, b.custom_mode) {
            let cur = mode_name(self.autopilot, b.custom_mode);
            format!(
                "vehicle left {} for {cur} (pilot or GCS)",
                self.name(target)
            )
        } else {
            return;
        };
        self.warn(format!(
            "{why} in {:?}: stopping commands; the session will not take control back",
            self.phase
        ));
        self.enter(now, Phase::PilotOverride);
    }

    /// PX4 before arming: the caller's setpoints stopped, so OFFBOARD would be refused or
    /// left. Back to PreStream.
    fn setpoints_lapsed(&mut self, now: f64) -> bool {
        let alive = self.run.is_some_and(|r| now - r.last <= MAX_SETPOINT_GAP_S);
        if self.autopilot != Some(Autopilot::Px4) || alive {
            return false;
        }
        self.warn("hold setpoints stopped before arming: streaming them again first".into());
        self.enter(now, Phase::PreStream);
        true
    }

    fn prestream_done(&self, now: f64) -> bool {
        let Some(r) = self.run else { return false };
        let min_count = (2.0 * self.cfg.prestream_s).ceil() as u32 + 1;
        now - r.last <= MAX_SETPOINT_GAP_S
            && r.last - r.first >= self.cfg.prestream_s
            && r.count >= min_count
    }

    fn phase_setpoints(&self) -> Setpoints {
        let px4 = self.autopilot == Some(Autopilot::Px4);
        match self.phase {
            Phase::PreStream | Phase::Ending => Setpoints::Hold,
            Phase::SetMode | Phase::Arm if px4 => Setpoints::Hold,
            Phase::Climb if self.climb_by_setpoints => Setpoints::Climb,
            Phase::Flying => Setpoints::Formation,
            _ => Setpoints::None,
        }
    }

    fn send(&mut self, now: f64, out: &mut Vec<MavMessage>, cmd: MavCmd, params: [f32; 7]) {
        out.push(command_long(self.cfg.sysid, cmd, params, 0));
        self.pending = Some(Pending {
            cmd,
            params,
            sent_at: now,
            sends: 1,
        });
        self.outcome = None;
    }

    #[allow(deprecated)]
    fn request_data_stream(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        out.push(MavMessage::REQUEST_DATA_STREAM(REQUEST_DATA_STREAM_DATA {
            req_message_rate: self.cfg.position_hz.clamp(10.0, 100.0) as u16,
            target_system: self.cfg.sysid,
            target_component: COMP_AUTOPILOT,
            req_stream_id: MavDataStream::MAV_DATA_STREAM_POSITION,
            start_stop: 1,
        }));
        self.fallback_at = Some(now);
    }

    fn enter(&mut self, now: f64, phase: Phase) {
        self.events
            .push(Event::Info(format!("phase {:?} -> {phase:?}", self.phase)));
        self.phase = phase;
        self.since = now;
        self.pending = None;
        self.outcome = None;
        self.goal = FRESH_GOAL;
        self.noticed = false;
    }

    fn fail(&mut self, now: f64, reason: String) {
        self.warn(format!("giving up: {reason}"));
        self.enter(now, Phase::Failed(reason));
    }

    fn fc_alive(&self, now: f64) -> bool {
        self.beat
            .is_some_and(|b| now - b.t <= self.cfg.fc_heartbeat_timeout_s)
    }

    fn position_fresh(&self, now: f64) -> bool {
        self.fix
            .is_some_and(|f| now - f.t <= self.cfg.position_timeout_s)
    }

    /// OFFBOARD (PX4) or GUIDED (ArduPilot).
    fn flight_mode(&self) -> Mode {
        match self.autopilot {
            Some(Autopilot::ArduPilot) => APM_GUIDED,
            _ => PX4_OFFBOARD,
        }
    }

    fn shows(&self, mode: Mode, custom_mode: u32) -> bool {
        self.autopilot
            .is_some_and(|ap| mode.shown_by(ap, custom_mode))
    }

    fn name(&self, mode: Mode) -> String {
        let ap = self.autopilot.unwrap_or(Autopilot::Px4);
        mode_name(Some(ap), mode.custom_mode(ap))
    }

    fn info(&mut self, s: String) {
        self.events.push(Event::Info(s));
    }

    fn warn(&mut self, s: String) {
        self.events.push(Event::Warn(s));
    }
}

#[cfg(test)]
#[allow(deprecated)] // REQUEST_DATA_STREAM
mod tests {
    use super::*;
    use crate::proto::COMP_ONBOARD;
    use mavlink::dialects::ardupilotmega::MavState;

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
                    MavCmd::MAV_CMD_DO_SET_MODE if self.modes_ignored => {
                        MavResult::MAV_RESULT_ACCEPTED
                    }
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
            (SimFc::apm(), EndAction::Hold, (5.0, 0.0)),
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
}
