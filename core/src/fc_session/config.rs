//! The session's parameters ([`SessionConfig`]), with units, defaults and valid ranges, and
//! what the vehicle does at the end of the mission ([`EndAction`]).

/// What the vehicle does when the mission is complete.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum EndAction {
    /// Hover in place without the sticks: PX4 AUTO.LOITER (Hold keeps position and
    /// altitude with no RC); ArduPilot stays in GUIDED and stops (zero-velocity setpoints
    /// for [`super::GUIDED_STOP_S`]; then GUIDED's own setpoint timeout keeps it stopped at
    /// its altitude).
    #[default]
    Hold,
    /// Land in place: PX4 AUTO.LAND, ArduPilot LAND.
    Land,
    /// The autopilot's loiter mode: PX4 AUTO.LOITER, ArduPilot LOITER. ArduPilot's LOITER
    /// takes its climb rate from the throttle stick: without RC, or with the stick low, the
    /// vehicle descends and lands. Only with a safety pilot on the sticks.
    Loiter,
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
    /// Read the FC's horizontal acceleration, jerk and speed limits as parameters at
    /// start-up ([`crate::braking::FcLimits`]). A log written before this existed has
    /// none here, and replays without the read, as it flew.
    #[serde(default)]
    pub read_limits: bool,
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
            read_limits: true,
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
