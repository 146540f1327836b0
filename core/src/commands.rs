//! The commands a companion sends to its PX4 or ArduPilot flight controller: COMMAND_LONG
//! for stream intervals, a one-off message, the flight mode, arming and take-off, and
//! ArduPilot's REQUEST_DATA_STREAM fallback. Written once here, for the FC session,
//! `cmufc check` and the tests of the SITL's FC personalities.
//!
//! Parameters follow common.xml (MAVLINK.md): DO_SET_MODE `param1` is the base mode (1 =
//! MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), `param2` PX4's main mode or ArduCopter's mode number,
//! `param3` PX4's sub mode; NAV_TAKEOFF `param7` is the altitude, metres (ArduPilot: above
//! home; PX4 ignores it).

use crate::proto::{COMP_AUTOPILOT, MavMessage};
use mavlink::dialects::ardupilotmega::{COMMAND_LONG_DATA, MavCmd};
// Deprecated in common.xml, but ArduPilot still serves it: the stream fallback.
#[allow(deprecated)]
use mavlink::dialects::ardupilotmega::{MavDataStream, REQUEST_DATA_STREAM_DATA};

/// DO_SET_MODE param1: MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.
pub const CUSTOM_MODE_ENABLED: f32 = 1.0;

/// One COMMAND_LONG before it is addressed: its id and its seven parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Command id (a COMMAND_ACK is matched on it).
    pub cmd: MavCmd,
    /// `param1` to `param7`.
    pub params: [f32; 7],
}

impl Command {
    /// SET_MESSAGE_INTERVAL: stream message `msg_id` every `interval_us` microseconds.
    pub fn set_message_interval(msg_id: u32, interval_us: f32) -> Self {
        let params = [msg_id as f32, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0];
        Self {
            cmd: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            params,
        }
    }

    /// REQUEST_MESSAGE: send message `msg_id` once.
    pub fn request_message(msg_id: u32) -> Self {
        let params = [msg_id as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        Self {
            cmd: MavCmd::MAV_CMD_REQUEST_MESSAGE,
            params,
        }
    }

    /// DO_SET_MODE to custom mode `main`, `sub`: PX4's main and sub mode, or ArduCopter's
    /// mode number in `main` (and `sub` 0).
    pub fn set_mode(main: u32, sub: u32) -> Self {
        let (m, s) = (main as f32, sub as f32);
        Self {
            cmd: MavCmd::MAV_CMD_DO_SET_MODE,
            params: [CUSTOM_MODE_ENABLED, m, s, 0.0, 0.0, 0.0, 0.0],
        }
    }

    /// COMPONENT_ARM_DISARM: arm, with the autopilot's checks.
    pub fn arm() -> Self {
        Self {
            cmd: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            params: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        }
    }

    /// NAV_TAKEOFF to `alt_m`, metres (ArduPilot: above home; PX4 flies MIS_TAKEOFF_ALT).
    pub fn takeoff(alt_m: f32) -> Self {
        Self {
            cmd: MavCmd::MAV_CMD_NAV_TAKEOFF,
            params: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, alt_m],
        }
    }

    /// This command to the autopilot of `sysid`; `confirmation` counts re-transmissions.
    pub fn to_message(self, sysid: u8, confirmation: u8) -> MavMessage {
        command_long(sysid, self.cmd, self.params, confirmation)
    }
}

/// A COMMAND_LONG `command` with parameters `p` to the autopilot (component 1) of `sysid`.
pub fn command_long(sysid: u8, command: MavCmd, p: [f32; 7], confirmation: u8) -> MavMessage {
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

/// ArduPilot's REQUEST_DATA_STREAM: start the POSITION group (GLOBAL_POSITION_INT and
/// LOCAL_POSITION_NED) of the autopilot of `sysid` at `rate_hz`.
#[allow(deprecated)]
pub fn request_position_stream(sysid: u8, rate_hz: u16) -> MavMessage {
    MavMessage::REQUEST_DATA_STREAM(REQUEST_DATA_STREAM_DATA {
        req_message_rate: rate_hz,
        target_system: sysid,
        target_component: COMP_AUTOPILOT,
        req_stream_id: MavDataStream::MAV_DATA_STREAM_POSITION,
        start_stop: 1,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builders_put_each_parameter_where_common_xml_wants_it() {
        let m = Command::set_mode(4, 3);
        assert_eq!(m.cmd, MavCmd::MAV_CMD_DO_SET_MODE);
        assert_eq!(m.params, [1.0, 4.0, 3.0, 0.0, 0.0, 0.0, 0.0]);
        let i = Command::set_message_interval(33, 100_000.0);
        assert_eq!(i.params[..2], [33.0, 100_000.0]);
        assert_eq!(Command::takeoff(20.0).params[6], 20.0);
        assert_eq!(Command::arm().params[0], 1.0);
        let MavMessage::COMMAND_LONG(c) = Command::arm().to_message(7, 2) else {
            panic!("not a COMMAND_LONG");
        };
        assert_eq!(
            (c.target_system, c.target_component, c.confirmation),
            (7, COMP_AUTOPILOT, 2)
        );
    }
}
