//! What the FC answers to a GCS or companion: COMMAND_LONG (mode, arming, take-off, land,
//! message intervals) with its COMMAND_ACK result, REQUEST_DATA_STREAM, and which
//! SET_POSITION_TARGET_LOCAL_NED setpoints it takes.

use super::{
    ACCEPTED, AP_MODES, ApMode, Autopilot, CRITICAL, FORCE_MAGIC, FlightController, Mode,
    PX4_TAKEOFF_ALT_M, Px4Mode, Stream, text,
};
use cmufc_core::proto::{COMP_AUTOPILOT, MavHeader, MavMessage};
use mavlink::dialects::ardupilotmega::{
    COMMAND_ACK_DATA, MavCmd, MavDataStream, MavFrame, MavModeFlag, MavParamType, MavResult,
    PARAM_REQUEST_READ_DATA, PARAM_VALUE_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};

/// `type_mask` bits that must be set for a velocity-only setpoint: position (0x7) and
/// acceleration (0x1C0) ignored. Yaw (0x400) and yaw rate (0x800) may be either.
const IGNORE_POS_ACC: u16 = 0x01C7;

/// `type_mask` velocity bits, which must be clear.
const VELOCITY_BITS: u16 = 0x0038;

/// PARAM_VALUE of a parameter by index, or by name when the index is -1; None for an
/// unknown one (neither autopilot answers it).
impl FlightController {
    pub(super) fn param_value(&self, d: &PARAM_REQUEST_READ_DATA) -> Option<MavMessage> {
        let params = &self.cfg.params;
        let k = if d.param_index >= 0 {
            usize::try_from(d.param_index)
                .ok()
                .filter(|&k| k < params.len())?
        } else {
            let id = d.param_id.to_str().unwrap_or("").trim_end_matches('\0');
            params.iter().position(|(n, _)| n == id)?
        };
        let (name, value) = &params[k];
        let mut id = [0u8; 16];
        let b = name.as_bytes();
        id[..b.len().min(16)].copy_from_slice(&b[..b.len().min(16)]);
        // Integers: PX4 encodes them byte-wise (the bits in the float field), ArduPilot
        // casts them (MAVLink's parameter protocol, "Parameter Encoding").
        let (param_value, param_type) = if super::INT_PARAMS.contains(&name.as_str()) {
            let v = if self.px4() {
                f32::from_bits(*value as i32 as u32)
            } else {
                *value
            };
            (v, MavParamType::MAV_PARAM_TYPE_INT32)
        } else {
            (*value, MavParamType::MAV_PARAM_TYPE_REAL32)
        };
        Some(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value,
            param_count: params.len() as u16,
            param_index: k as u16,
            param_id: id.into(),
            param_type,
        }))
    }
}

pub(super) fn ack(command: MavCmd, result: MavResult) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA { command, result })
}

impl FlightController {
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
            MavMessage::PARAM_REQUEST_READ(d) if ours(d.target_system, d.target_component) => {
                out.extend(self.param_value(d));
            }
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

    /// One COMMAND_LONG; returns the ACK result. Unknown commands are UNSUPPORTED.
    pub(super) fn command(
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
    pub(super) fn set_mode(&mut self, now: f64, p1: f32, p2: f32, p3: f32) -> MavResult {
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
    pub(super) fn arm_disarm(
        &mut self,
        now: f64,
        p1: f32,
        p2: f32,
        out: &mut Vec<MavMessage>,
    ) -> MavResult {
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
    pub(super) fn takeoff(&mut self, p7: f32) -> MavResult {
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
    pub(super) fn setpoint_msg(&mut self, now: f64, d: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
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
}
