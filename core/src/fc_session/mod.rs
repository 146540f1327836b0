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

use crate::commands::Command;
use crate::proto::{COMP_AUTOPILOT, MavHeader, MavMessage};

mod config;
mod inputs;
mod params;
mod phases;
mod pursuit;

pub use config::{EndAction, SessionConfig, SessionConfigError};
pub use params::{
    FcFailsafe, PARAM_RETRY_S, PARAM_ROUNDS, PX4_DRAG_PER_S, SilentAction, request as param_request,
};
use pursuit::{FRESH_GOAL, Goal, Outcome, Pending};

/// A longer gap between caller setpoints restarts the PX4 proof-of-life run, s
/// (PX4 wants more than 2 Hz; COM_OF_LOSS_T defaults to 1 s).
pub const MAX_SETPOINT_GAP_S: f64 = 0.5;

/// ArduPilot's hold ([`EndAction::Hold`]): zero-velocity setpoints this long in GUIDED
/// before the session is done, s (ArduCopter stops from 10 m/s in 4.4 s: the recordings of
/// docs/algorithm.md §3.20).
pub const GUIDED_STOP_S: f64 = 6.0;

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
    /// The DO_SET_MODE that requests this mode.
    fn set_mode(self) -> Command {
        Command::set_mode(self.main, self.sub)
    }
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
    /// The read of the FC's horizontal limits.
    params: params::ParamRead,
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
            params: params::ParamRead::default(),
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
            MavMessage::PARAM_VALUE(d) => {
                if let Some(ap) = self.autopilot {
                    self.params.on_value(ap, d);
                }
            }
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
            self.read_params(now, &mut out);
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

    /// The FC's horizontal limits once their read has ended (None before).
    pub fn fc_limits(&self) -> Option<crate::braking::FcLimits> {
        let ap = self.autopilot?;
        self.params.done.then(|| self.params.limits(ap))
    }

    /// The FC's failsafe for a silent companion once the read has ended (None before).
    pub fn fc_failsafe(&self) -> Option<FcFailsafe> {
        let ap = self.autopilot?;
        self.params.done.then(|| self.params.failsafe(ap))
    }

    /// Asks for the FC's limits from its first HEARTBEAT on, while the link is up.
    fn read_params(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        let Some(ap) = self.autopilot.filter(|_| self.cfg.read_limits) else {
            return;
        };
        if matches!(
            self.phase,
            Phase::WaitHeartbeat | Phase::FcLost | Phase::Failed(_)
        ) {
            return;
        }
        if !self.params.poll(now, ap, self.cfg.sysid, out) {
            return;
        }
        for (name, v) in std::mem::take(&mut self.params.refused) {
            self.warn(format!("FC parameter {name} = {v} is implausible: ignored"));
        }
        let got = self.params.describe();
        match self.params.limits(ap).braking() {
            Some(_) => self.info(format!("FC parameters: {got}")),
            None => self.warn(format!(
                "FC limits not read ({got}): braking from measurement and [law] only"
            )),
        }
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
                    (Some(Autopilot::ArduPilot), EndAction::Hold) => APM_GUIDED,
                    (Some(Autopilot::ArduPilot), EndAction::Loiter) => APM_LOITER,
                    (Some(Autopilot::ArduPilot), EndAction::Land) => APM_LAND,
                    (_, EndAction::Hold | EndAction::Loiter) => PX4_LOITER,
                    (_, EndAction::Land) => PX4_LAND,
                };
                self.end_mode = Some(end);
                if end == self.flight_mode() {
                    self.info(format!(
                        "mission complete: stopping, holding in {}",
                        self.name(end)
                    ));
                } else {
                    self.info(format!("mission complete: requesting {}", self.name(end)));
                }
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
mod tests;
