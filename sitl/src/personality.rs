//! The flight-controller personality of a SITL vehicle on MAVLink: what PX4 or ArduCopter
//! answers to a GCS or companion, which mode it is in, when its failsafes fire, what it
//! streams, and which velocity it makes the airframe track.
//!
//! Transport-free and clock-free: every entry point takes `now`, seconds of the vehicle's
//! boot clock, and messages go in and out decoded. A later step puts this on UDP sockets.
//!
//! Sources: `/work/shared/MAVLINK.md`; ACK results follow PX4 `Commander::handle_command`
//! (`src/modules/commander/Commander.cpp`) and ArduPilot `GCS_MAVLINK::_set_mode_common`.
//! Not modelled: RC sticks (only [`FlightController::pilot_set_mode`] and
//! [`FlightController::pilot_arm`], the mode switch and the arm switch), missions, RTL
//! flight (accepted, holds), yaw, battery, ArduPilot auto-disarm, per-link stream rates.

// REQUEST_DATA_STREAM and MAV_DATA_STREAM are deprecated in common.xml, but ArduPilot
// still serves them and GCSs still send them.
#![allow(deprecated)]

use cmufc_core::geo::GeoOrigin;
use cmufc_core::proto::{COMP_AUTOPILOT, MavHeader, MavMessage};
use mavlink::dialects::ardupilotmega::{
    COMMAND_ACK_DATA, EXTENDED_SYS_STATE_DATA, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA,
    HOME_POSITION_DATA, LOCAL_POSITION_NED_DATA, MavAutopilot, MavCmd, MavDataStream, MavFrame,
    MavLandedState, MavModeFlag, MavResult, MavSeverity, MavState, MavSysStatusSensor, MavType,
    MavVtolState, SET_POSITION_TARGET_LOCAL_NED_DATA, STATUSTEXT_DATA, SYS_STATUS_DATA,
};

/// PX4 `COM_DISARM_PRFLT`: disarm if not airborne this long after arming, s.
pub const PX4_DISARM_PREFLIGHT_S: f64 = 10.0;
/// Altitude above home above which the vehicle is airborne, m.
pub const AIRBORNE_ALT_M: f64 = 1.0;
/// Altitude above home at or below which the vehicle is on the ground, m.
pub const TOUCHDOWN_ALT_M: f64 = 0.1;
/// PX4 `MIS_TAKEOFF_ALT`, m above home.
pub const PX4_TAKEOFF_ALT_M: f64 = 2.5;
/// PX4 `MPC_TKO_SPEED`, m/s.
pub const PX4_TAKEOFF_SPEED: f64 = 1.5;
/// ArduCopter `WPNAV_SPEED_UP` (250 cm/s), its GUIDED takeoff climb rate, m/s.
pub const AP_TAKEOFF_SPEED: f64 = 2.5;
/// PX4 `MPC_LAND_SPEED`, m/s.
pub const PX4_LAND_SPEED: f64 = 0.7;
/// ArduCopter `LAND_SPEED` (50 cm/s), m/s.
pub const AP_LAND_SPEED: f64 = 0.5;
/// A takeoff is complete within this of its target altitude, m.
pub const TAKEOFF_TOLERANCE_M: f64 = 0.1;
/// `param2` of COMPONENT_ARM_DISARM that skips the checks (both autopilots).
pub const FORCE_MAGIC: f32 = 21196.0;
/// `type_mask` bits that must be set for a velocity-only setpoint: position (0x7) and
/// acceleration (0x1C0) ignored. Yaw (0x400) and yaw rate (0x800) may be either.
const IGNORE_POS_ACC: u16 = 0x01C7;
/// `type_mask` velocity bits, which must be clear.
const VELOCITY_BITS: u16 = 0x0038;

/// Which autopilot to imitate (`"px4"`, `"ardupilot"` in scenario files).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Autopilot {
    /// PX4: offboard control.
    #[default]
    Px4,
    /// ArduCopter: GUIDED control.
    ArduPilot,
}

/// A PX4 mode; numbers and names in [`PX4_MODES`]. OFFBOARD tracks setpoints, AUTO.TAKEOFF
/// climbs to [`PX4_TAKEOFF_ALT_M`] then switches to AUTO.LOITER ("Hold"), AUTO.LAND descends
/// and disarms on the ground, AUTO.MISSION is always refused (no mission is ever uploaded),
/// and every other mode holds (no sticks; RTL is not flown).
#[allow(missing_docs)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Px4Mode {
    Manual,
    Altctl,
    Posctl,
    Acro,
    Stabilized,
    Offboard,
    Takeoff,
    Loiter,
    Mission,
    Rtl,
    Land,
}

/// `(mode, main, sub)` in [`Px4Mode`] order (names: [`cmufc_core::modes`]). HEARTBEAT `custom_mode` carries the main
/// mode in byte 2 and the sub mode in byte 3 (`px4_custom_mode.h`).
pub const PX4_MODES: [(Px4Mode, u8, u8); 11] = [
    (Px4Mode::Manual, 1, 0),
    (Px4Mode::Altctl, 2, 0),
    (Px4Mode::Posctl, 3, 0),
    (Px4Mode::Acro, 5, 0),
    (Px4Mode::Stabilized, 7, 0),
    (Px4Mode::Offboard, 6, 0),
    (Px4Mode::Takeoff, 4, 2),
    (Px4Mode::Loiter, 4, 3),
    (Px4Mode::Mission, 4, 4),
    (Px4Mode::Rtl, 4, 5),
    (Px4Mode::Land, 4, 6),
];

/// An ArduCopter mode; numbers and names in [`AP_MODES`]. GUIDED takes off and tracks
/// setpoints, LAND descends and disarms on the ground, every other mode holds.
#[allow(missing_docs)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ApMode {
    Stabilize,
    AltHold,
    Auto,
    Guided,
    Loiter,
    Rtl,
    Land,
    Brake,
}

/// `(mode, number)` in [`ApMode`] order; HEARTBEAT `custom_mode` is the number (names:
/// [`cmufc_core::modes`]).
pub const AP_MODES: [(ApMode, u32); 8] = [
    (ApMode::Stabilize, 0),
    (ApMode::AltHold, 2),
    (ApMode::Auto, 3),
    (ApMode::Guided, 4),
    (ApMode::Loiter, 5),
    (ApMode::Rtl, 6),
    (ApMode::Land, 9),
    (ApMode::Brake, 17),
];

/// A flight mode of either autopilot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// A PX4 mode.
    Px4(Px4Mode),
    /// An ArduCopter mode.
    Ap(ApMode),
}

impl Mode {
    /// HEARTBEAT `custom_mode`.
    pub fn custom_mode(self) -> u32 {
        match self {
            Self::Px4(m) => {
                let (_, main, sub) = PX4_MODES[m as usize];
                cmufc_core::modes::px4_custom_mode(main, sub)
            }
            Self::Ap(m) => AP_MODES[m as usize].1,
        }
    }

    /// The name a GCS shows.
    pub fn name(self) -> &'static str {
        let ap = match self {
            Self::Px4(_) => cmufc_core::modes::Autopilot::Px4,
            Self::Ap(_) => cmufc_core::modes::Autopilot::ArduPilot,
        };
        // Every mode the personalities fly is in the shared table (tested).
        cmufc_core::modes::known_name(ap, self.custom_mode()).unwrap_or("?")
    }

    /// What PX4's DO_SET_MODE handler selects for custom `(main, sub)`: `Ok(None)` for an
    /// unknown main mode (PX4 then ACKs ACCEPTED and stays put), `Err(())` for an unknown
    /// AUTO sub mode (TEMPORARILY_REJECTED). AUTO with sub 0 means AUTO.MISSION.
    fn px4_request(main: u8, sub: u8) -> Result<Option<Self>, ()> {
        let sub = if main == 4 && sub == 0 { 4 } else { sub };
        let found = PX4_MODES
            .iter()
            .find(|r| r.1 == main && (main != 4 || r.2 == sub));
        match found {
            Some(r) => Ok(Some(Self::Px4(r.0))),
            None if main == 4 => Err(()),
            None => Ok(None),
        }
    }
}

/// The messages streamed besides HEARTBEAT (fixed at 1 Hz).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// SYS_STATUS (1).
    SysStatus,
    /// LOCAL_POSITION_NED (32), relative to home (the FC's EKF origin).
    LocalPositionNed,
    /// GLOBAL_POSITION_INT (33).
    GlobalPositionInt,
    /// HOME_POSITION (242).
    HomePosition,
    /// EXTENDED_SYS_STATE (245).
    ExtendedSysState,
}

/// `(stream, message id, PX4 onboard-profile default rate in Hz)` in [`Stream`] order
/// (MAVLINK.md §1). ArduPilot streams nothing until asked (MAVLINK.md §8 observes this for
/// position; the others are off here too).
pub const STREAMS: [(Stream, u32, f64); 5] = [
    (Stream::SysStatus, 1, 5.0),
    (Stream::LocalPositionNed, 32, 30.0),
    (Stream::GlobalPositionInt, 33, 50.0),
    (Stream::HomePosition, 242, 0.5),
    (Stream::ExtendedSysState, 245, 5.0),
];

impl Stream {
    /// The stream carrying message `id`, if any.
    pub fn from_msg_id(id: u32) -> Option<Self> {
        STREAMS.iter().find(|r| r.1 == id).map(|r| r.0)
    }

    /// Default interval, s; None = off.
    pub fn default_interval_s(self, ap: Autopilot) -> Option<f64> {
        (ap == Autopilot::Px4).then(|| 1.0 / STREAMS[self as usize].2)
    }
}

/// Identity and timing of one flight controller. Not range-checked here: a NaN timeout
/// simply fires at once (NaN compares false).
#[derive(Debug, Clone, PartialEq)]
pub struct FcConfig {
    /// MAVLink system id (the component is always [`COMP_AUTOPILOT`]).
    pub sysid: u8,
    /// Which autopilot to imitate.
    pub autopilot: Autopilot,
    /// PX4 `COM_OF_LOSS_T`: setpoint age that is offboard loss, s. Default 1.0, PX4 range 0-60.
    pub offboard_loss_s: f64,
    /// ArduPilot `GUID_TIMEOUT`: setpoint age after which GUIDED stops, s. Default 3.0,
    /// range 0.1-5.
    pub guided_timeout_s: f64,
    /// ArduPilot: arming is refused ("Need Position Estimate") before this boot time, s.
    /// Real ArduCopter SITL: 32-42 s (MAVLINK.md §8). Default 0.
    pub ekf_ready_after_s: f64,
    /// ArduPilot: the mode is reset to STABILIZE at this boot time, s, as the RC mode switch
    /// is read early in boot (MAVLINK.md §8). Default None.
    pub boot_mode_reset_at_s: Option<f64>,
    /// ArduPilot `GUID_OPTIONS` bit 0, "Allow Arming from Transmitter": the pilot may arm
    /// in GUIDED with the RC. Default false (ArduCopter's default GUID_OPTIONS is 0).
    pub guided_rc_arming: bool,
    /// Home, local NED of the simulation frame, metres.
    pub home: [f64; 3],
}

impl FcConfig {
    /// PX4 defaults for system `sysid`, home at the frame origin.
    pub fn px4(sysid: u8) -> Self {
        Self {
            sysid,
            autopilot: Autopilot::Px4,
            offboard_loss_s: 1.0,
            guided_timeout_s: 3.0,
            ekf_ready_after_s: 0.0,
            boot_mode_reset_at_s: None,
            guided_rc_arming: false,
            home: [0.0; 3],
        }
    }

    /// ArduCopter defaults for system `sysid`, home at the frame origin.
    pub fn ardupilot(sysid: u8) -> Self {
        Self {
            autopilot: Autopilot::ArduPilot,
            ..Self::px4(sysid)
        }
    }
}

/// What became of the SET_POSITION_TARGET_LOCAL_NED messages received.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SetpointStats {
    /// Validated and stored.
    pub accepted: u64,
    /// For another system, broadcast (sysid 0), or another component: ignored.
    pub not_for_us: u64,
    /// Frame other than MAV_FRAME_LOCAL_NED (BODY_NED too: there is no yaw model here).
    pub bad_frame: u64,
    /// `type_mask` not velocity-only.
    pub bad_mask: u64,
    /// NaN or infinite velocity.
    pub non_finite: u64,
    /// ArduPilot only: valid, but dropped because the mode is not GUIDED.
    pub ignored_mode: u64,
}

impl SetpointStats {
    /// Setpoints refused as invalid (frame, mask, values).
    pub fn rejected(&self) -> u64 {
        self.bad_frame + self.bad_mask + self.non_finite
    }
}

/// Emission schedule of one periodic message.
#[derive(Debug, Clone, Copy)]
struct Schedule {
    /// Interval, s; None = off.
    interval_s: Option<f64>,
    /// Next emission due at this boot time, s.
    next_due: f64,
}

impl Schedule {
    /// True when due at `now`; then schedules the next one, keeping the phase but never in
    /// the past (a slow poll loses emissions rather than bursting them).
    fn fire(&mut self, now: f64) -> bool {
        let Some(iv) = self.interval_s.filter(|_| now >= self.next_due) else {
            return false;
        };
        let next = self.next_due + iv;
        self.next_due = if next > now { next } else { now + iv };
        true
    }
}

/// One simulated flight controller.
#[derive(Debug, Clone)]
pub struct FlightController {
    /// Identity and timing.
    cfg: FcConfig,
    /// Current mode (always one of `cfg.autopilot`'s).
    mode: Mode,
    /// Motors armed.
    armed: bool,
    /// Boot time of the last arming, s.
    armed_at: f64,
    /// Airborne at least once since arming (PX4 preflight auto-disarm).
    taken_off_since_arming: bool,
    /// Flying as the land detector sees it (ArduPilot's `!land_complete`).
    in_air: bool,
    /// Takeoff in progress to this altitude above home, m.
    takeoff_to_m: Option<f64>,
    /// Last accepted velocity setpoint (NED, m/s) and its arrival time (boot clock, s).
    setpoint: Option<([f64; 3], f64)>,
    /// Altitude above home at the last poll, m.
    alt_m: f64,
    /// The ArduPilot boot mode reset is behind us.
    boot_reset_done: bool,
    /// HEARTBEAT schedule (1 Hz).
    heartbeat: Schedule,
    /// Stream schedules, in [`Stream`] order.
    streams: [Schedule; 5],
    /// Notices raised by failsafes, sent with the next outputs.
    pending: Vec<MavMessage>,
    /// What became of the setpoints received.
    pub setpoints: SetpointStats,
}

fn ack(command: MavCmd, result: MavResult) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA { command, result })
}

fn text(severity: MavSeverity, s: &str) -> MavMessage {
    let text = s.into();
    MavMessage::STATUSTEXT(STATUSTEXT_DATA { severity, text })
}

const ACCEPTED: MavResult = MavResult::MAV_RESULT_ACCEPTED;
const CRITICAL: MavSeverity = MavSeverity::MAV_SEVERITY_CRITICAL;

impl FlightController {
    /// A disarmed FC on the ground at boot. Initial mode: PX4 AUTO.LOITER ("Hold", what PX4
    /// shows without RC), ArduPilot STABILIZE.
    pub fn new(cfg: FcConfig) -> Self {
        let schedule = |interval_s| Schedule {
            interval_s,
            next_due: f64::NEG_INFINITY,
        };
        let ap = cfg.autopilot;
        Self {
            mode: match ap {
                Autopilot::Px4 => Mode::Px4(Px4Mode::Loiter),
                Autopilot::ArduPilot => Mode::Ap(ApMode::Stabilize),
            },
            cfg,
            armed: false,
            armed_at: 0.0,
            taken_off_since_arming: false,
            in_air: false,
            takeoff_to_m: None,
            setpoint: None,
            alt_m: 0.0,
            boot_reset_done: false,
            heartbeat: schedule(Some(1.0)),
            streams: STREAMS.map(|r| schedule(r.0.default_interval_s(ap))),
            pending: Vec::new(),
            setpoints: SetpointStats::default(),
        }
    }

    /// True when the motors are armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The current mode's name as a GCS shows it ("OFFBOARD", "AUTO.LOITER", "GUIDED").
    pub fn mode_name(&self) -> &'static str {
        self.mode.name()
    }

    /// True in PX4 OFFBOARD or ArduPilot GUIDED.
    pub fn in_offboard_or_guided(&self) -> bool {
        matches!(
            self.mode,
            Mode::Px4(Px4Mode::Offboard) | Mode::Ap(ApMode::Guided)
        )
    }

    fn px4(&self) -> bool {
        self.cfg.autopilot == Autopilot::Px4
    }

    /// The latest setpoint if it is at most `timeout` s old at `now`.
    fn fresh_setpoint(&self, now: f64, timeout: f64) -> Option<[f64; 3]> {
        let (v, t) = self.setpoint?;
        (now - t <= timeout).then_some(v)
    }

    /// PX4's offboard proof of life (`offboardCheck`): a setpoint within COM_OF_LOSS_T.
    fn offboard_signal(&self, now: f64) -> bool {
        self.fresh_setpoint(now, self.cfg.offboard_loss_s).is_some()
    }

    fn landing(&self) -> bool {
        matches!(self.mode, Mode::Px4(Px4Mode::Land) | Mode::Ap(ApMode::Land))
    }

    /// The velocity the vehicle should track now (NED, m/s), or None = hold/brake:
    /// disarmed, a hold mode, PX4 offboard signal lost, or ArduPilot GUIDED on the ground
    /// (`velaccel_control_run` does nothing while landed). ArduPilot GUIDED in the air
    /// without a fresh setpoint gives `Some([0, 0, 0])`: it stops after GUID_TIMEOUT.
    pub fn velocity_demand(&self, now: f64) -> Option<[f64; 3]> {
        if !self.armed {
            return None;
        }
        if let Some(target) = self.takeoff_to_m {
            let speed = if self.px4() {
                PX4_TAKEOFF_SPEED
            } else {
                AP_TAKEOFF_SPEED
            };
            // Slows over the last metre so that a lagged vehicle does not overshoot much.
            return Some([0.0, 0.0, -(target - self.alt_m).clamp(0.2, speed)]);
        }
        match self.mode {
            Mode::Px4(Px4Mode::Offboard) => self.fresh_setpoint(now, self.cfg.offboard_loss_s),
            Mode::Px4(Px4Mode::Land) => Some([0.0, 0.0, PX4_LAND_SPEED]),
            Mode::Ap(ApMode::Land) => Some([0.0, 0.0, AP_LAND_SPEED]),
            Mode::Ap(ApMode::Guided) if self.in_air => {
                let v = self.fresh_setpoint(now, self.cfg.guided_timeout_s);
                Some(v.unwrap_or([0.0; 3]))
            }
            _ => None,
        }
    }

    /// Enters `mode` (no checks). Entering GUIDED forgets old setpoints (ArduPilot starts
    /// GUIDED holding position); entering AUTO.TAKEOFF starts PX4's climb.
    fn enter(&mut self, mode: Mode) {
        if mode != self.mode {
            self.mode = mode;
            self.takeoff_to_m = (mode == Mode::Px4(Px4Mode::Takeoff)).then_some(PX4_TAKEOFF_ALT_M);
            if mode == Mode::Ap(ApMode::Guided) {
                self.setpoint = None;
            }
        }
    }

    /// Whether `mode` may be entered now: it must be of our autopilot; PX4 (`canRun`) wants
    /// an offboard signal for OFFBOARD and refuses AUTO.MISSION (no mission). ArduCopter,
    /// disarmed, enters any mode (its arming checks guard it instead).
    fn can_enter(&self, mode: Mode, now: f64) -> bool {
        match mode {
            Mode::Px4(m) => {
                self.px4()
                    && m != Px4Mode::Mission
                    && (m != Px4Mode::Offboard || self.offboard_signal(now))
            }
            Mode::Ap(_) => !self.px4(),
        }
    }

    /// Simulates the pilot switching mode on the RC (e.g. to POSCTL or LOITER). Returns
    /// false, changing nothing, for a mode of the other autopilot, or a PX4 mode that
    /// cannot run (OFFBOARD without a setpoint stream, AUTO.MISSION). Leaving
    /// OFFBOARD/GUIDED stops setpoint tracking, and later setpoints never switch back.
    pub fn pilot_set_mode(&mut self, now: f64, mode: Mode) -> bool {
        let ok = self.can_enter(mode, now);
        if ok {
            self.enter(mode);
        }
        ok
    }

    /// Simulates the pilot arming with the RC (arm switch or sticks): the checks of an
    /// unforced COMPONENT_ARM_DISARM, plus ArduCopter's mode check for an RC arm, which
    /// allows GUIDED only with [`FcConfig::guided_rc_arming`] (`ModeGuided::allows_arming`).
    /// Armed already is Ok. A refusal changes nothing, returns the FC's reason, and the FC
    /// sends it as a STATUSTEXT with its next outputs.
    pub fn pilot_arm(&mut self, now: f64) -> Result<(), String> {
        if self.armed {
            return Ok(());
        }
        let mut out = Vec::new();
        let accepted = if self.mode == Mode::Ap(ApMode::Guided) && !self.cfg.guided_rc_arming {
            out.push(text(CRITICAL, "Arm: Mode not armable"));
            false
        } else {
            self.arm_disarm(now, 1.0, 0.0, &mut out) == ACCEPTED
        };
        if accepted {
            return Ok(());
        }
        let why = match out.last() {
            Some(MavMessage::STATUSTEXT(s)) => s.text.to_str().unwrap_or("").to_string(),
            _ => "arming refused".to_string(),
        };
        self.pending.extend(out);
        Err(why)
    }

    /// Which autopilot this FC imitates.
    pub fn autopilot(&self) -> Autopilot {
        self.cfg.autopilot
    }

    fn disarm(&mut self) {
        self.armed = false;
        self.in_air = false;
        self.takeoff_to_m = None;
    }

    /// Time-driven changes: ArduPilot boot mode reset, PX4 offboard loss, PX4 preflight
    /// auto-disarm.
    fn update(&mut self, now: f64) {
        if let Some(t) = self.cfg.boot_mode_reset_at_s
            && !self.px4()
            && !self.boot_reset_done
            && now >= t
        {
            self.boot_reset_done = true;
            self.enter(Mode::Ap(ApMode::Stabilize));
        }
        if self.armed && self.mode == Mode::Px4(Px4Mode::Offboard) && !self.offboard_signal(now) {
            // COM_OBL_RC_ACT: without RC the action is Hold (PX4 #26289).
            self.enter(Mode::Px4(Px4Mode::Loiter));
            let s = "Failsafe: no offboard signal, activating Hold";
            self.pending.push(text(CRITICAL, s));
        }
        if self.px4()
            && self.armed
            && !self.taken_off_since_arming
            && now - self.armed_at > PX4_DISARM_PREFLIGHT_S
        {
            self.disarm();
            let s = "Disarmed by auto preflight disarming";
            self.pending.push(text(MavSeverity::MAV_SEVERITY_INFO, s));
        }
    }

    /// A message from a GCS or companion (`header` = its sender). Returns the replies
    /// (COMMAND_ACK, STATUSTEXT) and any failsafe notices due. This build of the crate has
    /// no `mav2-message-extensions`, so COMMAND_ACK has no target fields: the transport
    /// must address it to `header`'s sender. Commands for another system or component are
    /// ignored without reply.
    pub fn handle(&mut self, now: f64, _header: &MavHeader, msg: &MavMessage) -> Vec<MavMessage> {
        self.update(now);
        let mut out = std::mem::take(&mut self.pending);
        let ours = |sys: u8, comp: u8| {
            (sys == 0 || sys == self.cfg.sysid) && (comp == 0 || comp == COMP_AUTOPILOT)
        };
        match msg {
            MavMessage::COMMAND_LONG(d) if ours(d.target_system, d.target_component) => {
                let p = [
                    d.param1, d.param2, d.param3, d.param4, d.param5, d.param6, d.param7,
                ];
                let result = self.command(now, d.command, p, &mut out);
                out.push(ack(d.command, result));
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) => self.setpoint_msg(now, d),
            // ArduPilot `handle_request_data_stream`: stop, or start at the rate given (a
            // start at rate 0 is ignored); no ACK. PX4 has no handler for it.
            MavMessage::REQUEST_DATA_STREAM(d)
                if !self.px4() && ours(d.target_system, d.target_component) =>
            {
                let interval = match (d.start_stop, d.req_message_rate) {
                    (0, _) => None,
                    (_, 0) => return out,
                    (_, hz) => Some(1.0 / f64::from(hz)),
                };
                let group: &[Stream] = match d.req_stream_id {
                    MavDataStream::MAV_DATA_STREAM_ALL => &[
                        Stream::SysStatus,
                        Stream::LocalPositionNed,
                        Stream::GlobalPositionInt,
                        Stream::HomePosition,
                        Stream::ExtendedSysState,
                    ],
                    MavDataStream::MAV_DATA_STREAM_POSITION => {
                        &[Stream::GlobalPositionInt, Stream::LocalPositionNed]
                    }
                    MavDataStream::MAV_DATA_STREAM_EXTENDED_STATUS => &[Stream::SysStatus],
                    _ => &[],
                };
                for &s in group {
                    self.set_interval(s, interval);
                }
            }
            _ => {}
        }
        out
    }

    fn set_interval(&mut self, s: Stream, interval_s: Option<f64>) {
        self.streams[s as usize] = Schedule {
            interval_s,
            next_due: f64::NEG_INFINITY,
        };
    }

    /// One COMMAND_LONG; returns the ACK result. Unknown commands are UNSUPPORTED.
    fn command(
        &mut self,
        now: f64,
        cmd: MavCmd,
        p: [f32; 7],
        out: &mut Vec<MavMessage>,
    ) -> MavResult {
        match cmd {
            MavCmd::MAV_CMD_DO_SET_MODE => self.set_mode(now, p[0], p[1], p[2]),
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => self.arm_disarm(now, p[0], p[1], out),
            MavCmd::MAV_CMD_NAV_TAKEOFF => self.takeoff(p[6]),
            MavCmd::MAV_CMD_NAV_LAND => {
                self.enter(match self.px4() {
                    true => Mode::Px4(Px4Mode::Land),
                    false => Mode::Ap(ApMode::Land),
                });
                ACCEPTED
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let us = f64::from(p[1]);
                let id = (p[0].fract() == 0.0 && p[0] >= 0.0).then_some(p[0] as u32);
                match id.and_then(Stream::from_msg_id) {
                    // PX4 `set_message_interval` fails for a message it cannot stream;
                    // ArduPilot has no ap_message for it (DENIED).
                    None if self.px4() => MavResult::MAV_RESULT_FAILED,
                    None => MavResult::MAV_RESULT_DENIED,
                    Some(s) if us == -1.0 || us == 0.0 || (us > 0.0 && us.is_finite()) => {
                        let iv = if us == -1.0 {
                            None
                        } else if us == 0.0 {
                            s.default_interval_s(self.cfg.autopilot)
                        } else {
                            Some(us * 1e-6)
                        };
                        self.set_interval(s, iv);
                        ACCEPTED
                    }
                    Some(_) => MavResult::MAV_RESULT_DENIED,
                }
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    /// DO_SET_MODE (`p1` base mode, `p2` main mode / ArduPilot mode number, `p3` sub mode).
    ///
    /// PX4: a mode that cannot run is TEMPORARILY_REJECTED (what PX4 and MAVSDK report for
    /// OFFBOARD without a setpoint stream: "command temporarily rejected (176)"); an
    /// unknown main mode, or a request without the custom-mode flag (legacy base modes,
    /// not modelled), is ACCEPTED and changes nothing. ArduPilot: an unknown mode is
    /// FAILED, a request without the custom-mode flag DENIED. Non-finite parameters are
    /// DENIED on both (C would cast them to garbage).
    fn set_mode(&mut self, now: f64, p1: f32, p2: f32, p3: f32) -> MavResult {
        if !(p1.is_finite() && p2.is_finite() && p3.is_finite()) {
            return MavResult::MAV_RESULT_DENIED;
        }
        let custom = (p1 as u8) & MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() != 0;
        let wanted = match (self.px4(), custom) {
            (true, false) => return ACCEPTED,
            (true, true) => match Mode::px4_request(p2 as u8, p3 as u8) {
                Ok(Some(m)) => m,
                Ok(None) => return ACCEPTED,
                Err(()) => return MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
            },
            (false, false) => return MavResult::MAV_RESULT_DENIED,
            (false, true) => match AP_MODES.iter().find(|r| r.1 as f32 == p2) {
                Some(r) => Mode::Ap(r.0),
                None => return MavResult::MAV_RESULT_FAILED,
            },
        };
        if self.can_enter(wanted, now) {
            self.enter(wanted);
            ACCEPTED
        } else {
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        }
    }

    /// COMPONENT_ARM_DISARM. PX4 rounds `param1` (`lroundf`) and refuses with
    /// TEMPORARILY_REJECTED; ArduPilot wants exactly 1 or 0 and refuses with FAILED; any
    /// other `param1` is UNSUPPORTED on both. `param2` = [`FORCE_MAGIC`] skips the checks.
    /// Disarming in the air is refused unless forced.
    fn arm_disarm(&mut self, now: f64, p1: f32, p2: f32, out: &mut Vec<MavMessage>) -> MavResult {
        let action = if self.px4() { p1.round() } else { p1 };
        let forced = p2.round() == FORCE_MAGIC;
        let refuse = |out: &mut Vec<MavMessage>, why: &str| {
            out.push(text(CRITICAL, why));
            match self.px4() {
                true => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                false => MavResult::MAV_RESULT_FAILED,
            }
        };
        if action == 1.0 {
            if self.armed {
                return ACCEPTED;
            } else if !forced && !self.px4() && now < self.cfg.ekf_ready_after_s {
                return refuse(out, "PreArm: Need Position Estimate");
            } else if !forced
                && self.mode == Mode::Px4(Px4Mode::Offboard)
                && !self.offboard_signal(now)
            {
                return refuse(out, "Arming denied: No offboard signal");
            }
            self.armed = true;
            self.armed_at = now;
            self.taken_off_since_arming = false;
            self.in_air = false;
            ACCEPTED
        } else if action == 0.0 {
            if self.in_air && !forced {
                return refuse(out, "Disarming denied: not landed");
            }
            self.disarm();
            ACCEPTED
        } else {
            MavResult::MAV_RESULT_UNSUPPORTED
        }
    }

    /// NAV_TAKEOFF. PX4: enters AUTO.TAKEOFF to [`PX4_TAKEOFF_ALT_M`]; `param7` (an AMSL
    /// altitude; MAVSDK sends NaN and sets MIS_TAKEOFF_ALT instead) is ignored. ArduPilot:
    /// `param7` m above home; needs armed, GUIDED and landed, else FAILED
    /// (`Mode::do_user_takeoff`).
    fn takeoff(&mut self, p7: f32) -> MavResult {
        if self.px4() {
            self.enter(Mode::Px4(Px4Mode::Takeoff));
            self.takeoff_to_m = Some(PX4_TAKEOFF_ALT_M);
            return ACCEPTED;
        }
        let alt = f64::from(p7);
        if !(self.armed
            && self.mode == Mode::Ap(ApMode::Guided)
            && !self.in_air
            && alt > self.alt_m)
        {
            return MavResult::MAV_RESULT_FAILED;
        }
        self.takeoff_to_m = Some(alt);
        self.in_air = true; // `land_complete` is cleared as the climb starts.
        ACCEPTED
    }

    /// SET_POSITION_TARGET_LOCAL_NED: velocity-only, MAV_FRAME_LOCAL_NED, for us exactly.
    /// PX4 records it in any mode (it is the offboard proof of life); ArduPilot only in
    /// GUIDED, where it also ends a takeoff in progress (`ModeGuided::set_velaccel` switches
    /// the sub mode to VelAccel).
    fn setpoint_msg(&mut self, now: f64, d: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
        let st = &mut self.setpoints;
        let mask = d.type_mask.bits();
        if d.target_system != self.cfg.sysid
            || (d.target_component != COMP_AUTOPILOT && d.target_component != 0)
        {
            st.not_for_us += 1;
        } else if d.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED {
            st.bad_frame += 1;
        } else if mask & IGNORE_POS_ACC != IGNORE_POS_ACC || mask & VELOCITY_BITS != 0 {
            st.bad_mask += 1;
        } else if !(d.vx.is_finite() && d.vy.is_finite() && d.vz.is_finite()) {
            st.non_finite += 1;
        } else if self.cfg.autopilot == Autopilot::ArduPilot
            && self.mode != Mode::Ap(ApMode::Guided)
        {
            st.ignored_mode += 1;
        } else {
            st.accepted += 1;
            let v = [f64::from(d.vx), f64::from(d.vy), f64::from(d.vz)];
            self.setpoint = Some((v, now));
            if !self.px4() {
                self.takeoff_to_m = None;
            }
        }
    }

    /// Called every physics step with the vehicle's true state (local NED of the
    /// simulation frame, m and m/s). Runs the land detector, takeoff and landing
    /// completion and the failsafes, and returns the messages due now: notices, HEARTBEAT
    /// at 1 Hz and each stream at its interval (at most one of each per call).
    pub fn poll(
        &mut self,
        now: f64,
        pos_ned: [f64; 3],
        vel_ned: [f64; 3],
        origin: &GeoOrigin,
    ) -> Vec<MavMessage> {
        self.alt_m = self.cfg.home[2] - pos_ned[2];
        if self.armed && self.alt_m > AIRBORNE_ALT_M {
            self.in_air = true;
            self.taken_off_since_arming = true;
        }
        if let Some(target) = self.takeoff_to_m
            && self.alt_m >= target - TAKEOFF_TOLERANCE_M
        {
            self.takeoff_to_m = None;
            if self.mode == Mode::Px4(Px4Mode::Takeoff) {
                self.enter(Mode::Px4(Px4Mode::Loiter));
            }
        }
        if self.armed && self.takeoff_to_m.is_none() && self.alt_m <= TOUCHDOWN_ALT_M {
            self.in_air = false;
            if self.landing() {
                self.disarm();
            }
        }
        self.update(now);
        let mut out = std::mem::take(&mut self.pending);
        if self.heartbeat.fire(now) {
            out.push(self.heartbeat());
        }
        for (s, _, _) in STREAMS {
            if self.streams[s as usize].fire(now) {
                out.push(self.stream_msg(s, now, pos_ned, vel_ned, origin));
            }
        }
        out
    }

    /// This FC's HEARTBEAT: base mode CUSTOM_MODE_ENABLED, plus SAFETY_ARMED when armed.
    pub fn heartbeat(&self) -> MavMessage {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self.mode.custom_mode(),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: match self.cfg.autopilot {
                Autopilot::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
                Autopilot::ArduPilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            },
            base_mode,
            system_status: match self.armed {
                true => MavState::MAV_STATE_ACTIVE,
                false => MavState::MAV_STATE_STANDBY,
            },
            mavlink_version: 3,
        })
    }

    fn stream_msg(
        &self,
        s: Stream,
        now: f64,
        pos: [f64; 3],
        vel: [f64; 3],
        origin: &GeoOrigin,
    ) -> MavMessage {
        let time_boot_ms = (now * 1000.0) as u32;
        let home = self.cfg.home;
        match s {
            Stream::GlobalPositionInt => {
                let (lat, lon, alt) = origin.to_mavlink_int(pos);
                let cms = |v: f64| (v * 100.0).round().clamp(-32767.0, 32767.0) as i16;
                let hdg = match vel[0].hypot(vel[1]) < 0.1 {
                    true => u16::MAX,
                    false => (vel[1].atan2(vel[0]).to_degrees().rem_euclid(360.0) * 100.0) as u16,
                };
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms,
                    lat,
                    lon,
                    alt,
                    relative_alt: ((home[2] - pos[2]) * 1000.0).round() as i32,
                    vx: cms(vel[0]),
                    vy: cms(vel[1]),
                    vz: cms(vel[2]),
                    hdg,
                })
            }
            Stream::LocalPositionNed => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms,
                x: (pos[0] - home[0]) as f32,
                y: (pos[1] - home[1]) as f32,
                z: (pos[2] - home[2]) as f32,
                vx: vel[0] as f32,
                vy: vel[1] as f32,
                vz: vel[2] as f32,
            }),
            Stream::HomePosition => {
                let (latitude, longitude, altitude) = origin.to_mavlink_int(home);
                MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                    latitude,
                    longitude,
                    altitude,
                    q: [1.0, 0.0, 0.0, 0.0],
                    ..Default::default()
                })
            }
            Stream::ExtendedSysState => {
                let landed_state = if !self.armed {
                    MavLandedState::MAV_LANDED_STATE_ON_GROUND
                } else if self.takeoff_to_m.is_some() {
                    MavLandedState::MAV_LANDED_STATE_TAKEOFF
                } else if self.landing() {
                    MavLandedState::MAV_LANDED_STATE_LANDING
                } else if self.in_air {
                    MavLandedState::MAV_LANDED_STATE_IN_AIR
                } else {
                    MavLandedState::MAV_LANDED_STATE_ON_GROUND
                };
                MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                    vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                    landed_state,
                })
            }
            Stream::SysStatus => {
                let sensors = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS
                    | MavSysStatusSensor::MAV_SYS_STATUS_AHRS;
                let mut health = sensors;
                if !self.px4() && now < self.cfg.ekf_ready_after_s {
                    health.remove(MavSysStatusSensor::MAV_SYS_STATUS_AHRS);
                }
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: health,
                    voltage_battery: u16::MAX,
                    current_battery: -1,
                    battery_remaining: -1,
                    ..Default::default()
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cmufc_core::agent::VELOCITY_ONLY_MASK;
    use mavlink::dialects::ardupilotmega::{
        COMMAND_LONG_DATA, PositionTargetTypemask, REQUEST_DATA_STREAM_DATA,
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

    fn cmd(command: MavCmd, p: [f32; 7]) -> MavMessage {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: 1,
            target_component: 1,
            confirmation: 0,
        })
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
        cmd(
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, alt],
        )
    }
    fn interval(id: f32, us: f32) -> MavMessage {
        cmd(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [id, us, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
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
        let out = fc.handle(1.0, &GCS, &interval(33.0, 100_000.0));
        assert_eq!(
            result(&out, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL),
            Some(MavResult::MAV_RESULT_ACCEPTED)
        );
        let out = fly(&mut fc, &mut pos, 1.0, 1.999, |_, _| {});
        assert_eq!(count(&out, 33), 10);
        // When disabled (-1), Then none
        fc.handle(2.0, &GCS, &interval(33.0, -1.0));
        let out = fly(&mut fc, &mut pos, 2.0, 2.999, |_, _| {});
        assert_eq!(count(&out, 33), 0);
        // When reset to default (0), Then 50 Hz again
        fc.handle(3.0, &GCS, &interval(33.0, 0.0));
        let out = fly(&mut fc, &mut pos, 3.0, 3.999, |_, _| {});
        assert_eq!(count(&out, 33), 50);
        // When the id is not streamed here, or the interval is invalid
        let out = fc.handle(4.0, &GCS, &interval(30.0, 1000.0));
        assert_eq!(
            result(&out, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL),
            Some(MavResult::MAV_RESULT_FAILED)
        );
        for us in [-5.0, f32::NAN, f32::INFINITY] {
            let out = fc.handle(4.0, &GCS, &interval(33.0, us));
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
        let req = MavMessage::REQUEST_DATA_STREAM(REQUEST_DATA_STREAM_DATA {
            req_message_rate: 10,
            target_system: 1,
            target_component: 1,
            req_stream_id: MavDataStream::MAV_DATA_STREAM_POSITION,
            start_stop: 1,
        });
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
}
