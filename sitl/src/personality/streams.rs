//! What the FC streams besides HEARTBEAT: the messages, their default rates per autopilot,
//! and each message built from the vehicle's true state.

use super::{Autopilot, FlightController, Schedule};
use cmufc_core::geo::GeoOrigin;
use cmufc_core::proto::MavMessage;
use mavlink::dialects::ardupilotmega::{
    EXTENDED_SYS_STATE_DATA, GLOBAL_POSITION_INT_DATA, HOME_POSITION_DATA, LOCAL_POSITION_NED_DATA,
    MavLandedState, MavSysStatusSensor, MavVtolState, SYS_STATUS_DATA,
};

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

impl FlightController {
    pub(super) fn set_interval(&mut self, s: Stream, interval_s: Option<f64>) {
        self.streams[s as usize] = Schedule {
            interval_s,
            next_due: f64::NEG_INFINITY,
        };
    }

    pub(super) fn stream_msg(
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
