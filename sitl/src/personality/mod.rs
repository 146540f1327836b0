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
//! [`FlightController::pilot_arm`], the mode switch and the arm switch), missions, a
//! pilot's RTL (accepted, holds: only PX4's offboard-loss Return flies home), yaw, battery,
//! ArduPilot auto-disarm, per-link stream rates.

// REQUEST_DATA_STREAM and MAV_DATA_STREAM are deprecated in common.xml, but ArduPilot
// still serves them and GCSs still send them.
#![allow(deprecated)]

use cmufc_core::geo::GeoOrigin;
use cmufc_core::proto::MavMessage;
use mavlink::dialects::ardupilotmega::{
    HEARTBEAT_DATA, MavAutopilot, MavModeFlag, MavResult, MavSeverity, MavState, MavType,
    STATUSTEXT_DATA,
};

mod commands;
mod modes;
mod streams;

pub use modes::{AP_MODES, ApMode, Mode, PX4_MODES, Px4Mode};
pub use streams::{STREAMS, Stream};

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

/// ArduCopter's descent in LOITER with the throttle stick at the bottom: `PILOT_SPEED_DN`
/// (default 0, which means `PILOT_SPEED_UP`, 250 cm/s), m/s.
pub const AP_PILOT_SPEED_DN: f64 = 2.5;

/// PX4 `MPC_LAND_SPEED`, m/s.
pub const PX4_LAND_SPEED: f64 = 0.7;

/// ArduCopter `LAND_SPEED` (50 cm/s), m/s.
pub const AP_LAND_SPEED: f64 = 0.5;

/// PX4 `MPC_Z_V_AUTO_DN`: a Return's descent above [`PX4_LAND_ALT1_M`], m/s.
pub const PX4_AUTO_DN_SPEED: f64 = 1.5;

/// PX4 `MPC_LAND_ALT1`: below it a landing descends at [`PX4_LAND_SPEED`], m above home.
pub const PX4_LAND_ALT1_M: f64 = 10.0;

/// A Return is over home within this, and descends, m.
pub const RTL_HOME_TOLERANCE_M: f64 = 1.0;

/// PX4 `MPC_XY_CRUISE` default: a Return's horizontal speed, m/s.
pub const PX4_XY_CRUISE: f64 = 5.0;

/// What a PX4 FC does once its offboard signal is lost (`COM_OBL_RC_ACT`), at once: the
/// offboard loss is a mode fallback, which allows a user takeover at any time, and
/// `COM_FAIL_ACT_T`'s Hold only delays failsafes that do not (PX4 `failsafe.cpp`
/// `checkModeFallback`, `framework.cpp` `checkFailsafe`). `"hold"` (the default) is what
/// PX4 does without RC for the stock `COM_OBL_RC_ACT` = 0 (Position: PX4 #26289).
/// ArduPilot has no such choice: GUIDED stops after `GUID_TIMEOUT` and holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LossAction {
    /// Hold where it stopped (AUTO.LOITER).
    #[default]
    Hold,
    /// Land where it stopped (AUTO.LAND).
    Land,
    /// Fly home at `MPC_XY_CRUISE` and land there (AUTO.RTL).
    Return,
}

impl LossAction {
    /// The `COM_OBL_RC_ACT` value that gives it.
    pub fn px4_param(self) -> i32 {
        match self {
            LossAction::Hold => 0,
            LossAction::Land => 4,
            LossAction::Return => 3,
        }
    }
}

/// Parameters that are integers (sent as MAV_PARAM_TYPE_INT32, PX4's byte-wise encoding:
/// the value's bits in the float field).
pub const INT_PARAMS: [&str; 1] = ["COM_OBL_RC_ACT"];

/// A takeoff is complete within this of its target altitude, m.
pub const TAKEOFF_TOLERANCE_M: f64 = 0.1;

/// `param2` of COMPONENT_ARM_DISARM that skips the checks (both autopilots).
pub const FORCE_MAGIC: f32 = 21196.0;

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
    /// ArduPilot: the RC throttle stick is at mid-stick. LOITER takes its climb rate from
    /// the stick: without RC input (false, the default, and no pilot mode switch so far)
    /// it descends at [`AP_PILOT_SPEED_DN`] and lands, as a real ArduCopter does with the
    /// stick low.
    pub rc_throttle_mid: bool,
    /// Parameters it answers PARAM_REQUEST_READ with, (name, value): floats, sent as
    /// MAV_PARAM_TYPE_REAL32, but for the [`INT_PARAMS`]. Unknown names get no answer, as
    /// on both autopilots. Default: the stock horizontal limits and failsafe settings
    /// ([`stock_params`], [`failsafe_params`]).
    pub params: Vec<(String, f32)>,
    /// PX4 `COM_OBL_RC_ACT`: the offboard-loss action. Default Hold.
    pub loss_action: LossAction,
    /// PX4 `MPC_XY_CRUISE`: a Return's speed home, m/s. Default 5.
    pub rtl_speed: f64,
}

/// The stock horizontal limits of `autopilot` (docs/fc-limits-sources.md): ArduCopter
/// 4.5/4.6 `WPNAV_ACCEL` 250 cm/s², `PSC_JERK_XY` 5 m/s³; PX4 `MPC_TILTMAX_AIR` 45°,
/// `MPC_XY_VEL_P_ACC` 1.8 1/s, `MPC_XY_VEL_I_ACC` 0.4 1/s², `MPC_XY_VEL_MAX` 12 m/s.
pub fn stock_params(autopilot: Autopilot) -> Vec<(String, f32)> {
    let p: &[(&str, f32)] = match autopilot {
        Autopilot::ArduPilot => &[("WPNAV_ACCEL", 250.0), ("PSC_JERK_XY", 5.0)],
        Autopilot::Px4 => &[
            ("MPC_TILTMAX_AIR", 45.0),
            ("MPC_XY_VEL_P_ACC", 1.8),
            ("MPC_XY_VEL_I_ACC", 0.4),
            ("MPC_XY_VEL_MAX", 12.0),
        ],
    };
    p.iter().map(|(n, v)| (n.to_string(), *v)).collect()
}

/// The failsafe settings the companion reads (`agent::ghosts` predicts a silent vehicle
/// from them): PX4 `COM_OBL_RC_ACT`, `COM_OF_LOSS_T`, `MPC_XY_CRUISE`;
/// ArduPilot `GUID_TIMEOUT`.
pub fn failsafe_params(c: &FcConfig) -> Vec<(String, f32)> {
    let p: Vec<(&str, f32)> = match c.autopilot {
        Autopilot::Px4 => vec![
            ("COM_OBL_RC_ACT", c.loss_action.px4_param() as f32),
            ("COM_OF_LOSS_T", c.offboard_loss_s as f32),
            ("MPC_XY_CRUISE", c.rtl_speed as f32),
        ],
        Autopilot::ArduPilot => vec![("GUID_TIMEOUT", c.guided_timeout_s as f32)],
    };
    p.into_iter().map(|(n, v)| (n.to_string(), v)).collect()
}

impl FcConfig {
    /// Sets the offboard-loss action and the parameters that report it.
    pub fn with_loss_action(mut self, a: LossAction) -> Self {
        self.loss_action = a;
        self.set_params(self.params.clone());
        self
    }

    /// Sets the parameters it answers: `limits` ([`stock_params`] or a model's), then the
    /// failsafe settings ([`failsafe_params`]).
    pub fn set_params(&mut self, limits: Vec<(String, f32)>) {
        let fs = failsafe_params(self);
        let mut p: Vec<(String, f32)> = limits
            .into_iter()
            .filter(|(n, _)| !fs.iter().any(|(f, _)| f == n))
            .collect();
        p.extend(fs);
        self.params = p;
    }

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
            rc_throttle_mid: false,
            params: Vec::new(),
            loss_action: LossAction::Hold,
            rtl_speed: PX4_XY_CRUISE,
        }
        .with_params(stock_params(Autopilot::Px4))
    }

    fn with_params(mut self, limits: Vec<(String, f32)>) -> Self {
        self.set_params(limits);
        self
    }

    /// ArduCopter defaults for system `sysid`, home at the frame origin.
    pub fn ardupilot(sysid: u8) -> Self {
        Self {
            autopilot: Autopilot::ArduPilot,
            ..Self::px4(sysid)
        }
        .with_params(stock_params(Autopilot::ArduPilot))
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
    /// True position at the last poll, local NED of the simulation frame, m.
    pos_ned: [f64; 3],
    /// AUTO.RTL entered by the failsafe: it flies home (a pilot's RTL only holds here).
    failsafe_rtl: bool,
    /// The ArduPilot boot mode reset is behind us.
    boot_reset_done: bool,
    /// A pilot has used the transmitter (a mode switch): the sticks are theirs, LOITER
    /// holds.
    rc_active: bool,
    /// HEARTBEAT schedule (1 Hz).
    heartbeat: Schedule,
    /// Stream schedules, in [`Stream`] order.
    streams: [Schedule; 5],
    /// Notices raised by failsafes, sent with the next outputs.
    pending: Vec<MavMessage>,
    /// What became of the setpoints received.
    pub setpoints: SetpointStats,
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
            pos_ned: [0.0; 3],
            failsafe_rtl: false,
            boot_reset_done: false,
            rc_active: false,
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
            || (self.mode == Mode::Px4(Px4Mode::Rtl) && self.failsafe_rtl)
            || self.loiter_sinks()
    }

    /// ArduPilot LOITER without the throttle at mid-stick: it descends, and disarms on
    /// the ground (its land detector and auto-disarm).
    fn loiter_sinks(&self) -> bool {
        self.mode == Mode::Ap(ApMode::Loiter) && !self.cfg.rc_throttle_mid && !self.rc_active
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
            Mode::Px4(Px4Mode::Rtl) if self.failsafe_rtl => Some(self.rtl_velocity()),
            Mode::Ap(ApMode::Land) => Some([0.0, 0.0, AP_LAND_SPEED]),
            Mode::Ap(ApMode::Loiter) if self.loiter_sinks() && self.in_air => {
                Some([0.0, 0.0, AP_PILOT_SPEED_DN])
            }
            Mode::Ap(ApMode::Guided) if self.in_air => {
                let v = self.fresh_setpoint(now, self.cfg.guided_timeout_s);
                Some(v.unwrap_or([0.0; 3]))
            }
            _ => None,
        }
    }

    /// A Return's velocity (NED, m/s): home at `MPC_XY_CRUISE`, slowing over its last
    /// metres, then down: [`PX4_AUTO_DN_SPEED`], [`PX4_LAND_SPEED`] below
    /// [`PX4_LAND_ALT1_M`]. At the current altitude (above `RTL_RETURN_ALT`, 60 m, as the
    /// formation flies).
    fn rtl_velocity(&self) -> [f64; 3] {
        let (dn, de) = (
            self.cfg.home[0] - self.pos_ned[0],
            self.cfg.home[1] - self.pos_ned[1],
        );
        let d = dn.hypot(de);
        if d > RTL_HOME_TOLERANCE_M {
            let v = self.cfg.rtl_speed.min(d) / d;
            return [dn * v, de * v, 0.0];
        }
        let down = if self.alt_m > PX4_LAND_ALT1_M {
            PX4_AUTO_DN_SPEED
        } else {
            PX4_LAND_SPEED
        };
        [0.0, 0.0, down]
    }

    /// Enters `mode` (no checks). Entering GUIDED forgets old setpoints (ArduPilot starts
    /// GUIDED holding position); entering AUTO.TAKEOFF starts PX4's climb.
    fn enter(&mut self, mode: Mode) {
        if mode != self.mode {
            self.mode = mode;
            self.failsafe_rtl = false;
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
        self.rc_active = true;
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
            // COM_OBL_RC_ACT, at once; without RC the stock action (Position) is Hold (PX4
            // #26289).
            let (mode, name) = match self.cfg.loss_action {
                LossAction::Hold => (Px4Mode::Loiter, "Hold"),
                LossAction::Land => (Px4Mode::Land, "Land"),
                LossAction::Return => (Px4Mode::Rtl, "Return"),
            };
            self.enter(Mode::Px4(mode));
            self.failsafe_rtl = mode == Px4Mode::Rtl;
            let s = format!("Failsafe: no offboard signal, activating {name}");
            self.pending.push(text(CRITICAL, &s));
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
        self.pos_ned = pos_ned;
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

    /// Altitude above this FC's home of a vehicle at `pos_ned` (simulation frame), m.
    pub fn home_alt_m(&self, pos_ned: [f64; 3]) -> f64 {
        self.cfg.home[2] - pos_ned[2]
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
}

#[cfg(test)]
mod tests;
