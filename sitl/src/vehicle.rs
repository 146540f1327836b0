//! The SITL vehicle model: a multicopter that tracks velocity setpoints under v_max and
//! a_max with a first-order response lag, and the minimal flight-controller behaviour the
//! lockstep simulator needs (position stream, setpoint validation, setpoint timeout).

use crate::dynamics::{Horizontal, Model, ModelKind};
use crate::scenario::VehicleSpec;
use cmufc_core::geo::GeoOrigin;
use cmufc_core::proto::MavMessage;
use mavlink::dialects::ardupilotmega::{GLOBAL_POSITION_INT_DATA, MavFrame};

/// `type_mask` bits that must be set (ignored) for a velocity-only setpoint: position,
/// acceleration (0x1C7). Yaw bits may be either.
const IGNORE_POS_ACC: u16 = 0x01C7;

/// One simulated vehicle.
#[derive(Debug, Clone)]
pub struct Vehicle {
    /// MAVLink system id.
    pub sysid: u8,
    /// Position, local NED, metres.
    pub pos: [f64; 3],
    /// Velocity, NED, m/s.
    pub vel: [f64; 3],
    /// Last accepted velocity setpoint, NED, m/s, and when it arrived (sim time, s).
    setpoint: Option<([f64; 3], f64)>,
    spec: VehicleSpec,
    /// Setpoints refused (wrong frame, mask, or non-finite values).
    pub rejected_setpoints: u64,
    /// An outside push (fault injection): while set, the vehicle flies this NE velocity,
    /// m/s, whatever its setpoints say.
    pub push: Option<[f64; 2]>,
    /// The horizontal response of a fitted model (None: `ideal`, integrated below).
    horizontal: Option<(Model, Horizontal)>,
}

impl Vehicle {
    /// A vehicle hovering at `pos`.
    pub fn new(sysid: u8, pos: [f64; 3], spec: VehicleSpec) -> Self {
        let horizontal = (spec.model != ModelKind::Ideal).then(|| {
            (
                Model::of(spec.model, spec.response_lag_s, spec.a_max),
                Horizontal::settled([0.0; 2]),
            )
        });
        Self {
            sysid,
            pos,
            vel: [0.0; 3],
            setpoint: None,
            spec,
            rejected_setpoints: 0,
            push: None,
            horizontal,
        }
    }

    /// Handles a message addressed to this vehicle's autopilot at sim time `now`.
    pub fn handle(&mut self, now: f64, msg: &MavMessage) {
        if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = msg {
            let mask = d.type_mask.bits();
            let ok = d.target_system == self.sysid
                && d.coordinate_frame == MavFrame::MAV_FRAME_LOCAL_NED
                && mask & IGNORE_POS_ACC == IGNORE_POS_ACC
                && mask & 0x38 == 0
                && d.vx.is_finite()
                && d.vy.is_finite()
                && d.vz.is_finite();
            if ok {
                self.setpoint = Some(([f64::from(d.vx), f64::from(d.vy), f64::from(d.vz)], now));
            } else {
                self.rejected_setpoints += 1;
            }
        }
    }

    /// Advances the dynamics by `dt` seconds at sim time `now` (after the step), tracking
    /// the last accepted setpoint.
    pub fn step(&mut self, now: f64, dt: f64) {
        if let Some([n, e]) = self.push {
            self.track([n, e, 0.0], dt);
            return;
        }
        let target = match self.setpoint {
            Some((v, t)) if now - t <= self.spec.setpoint_timeout_s => v,
            // Setpoint timeout: brake to a hover, as PX4's and ArduPilot's failsafes do.
            _ => [0.0; 3],
        };
        self.track(target, dt);
    }

    /// Advances the dynamics by `dt` seconds toward the velocity `target` (NED, m/s), as
    /// the flight controller's personality demands it. The ground (down = 0) stops descent.
    pub fn track(&mut self, target: [f64; 3], dt: f64) {
        let tau = self.spec.response_lag_s.max(dt);
        let v_max = self.spec.v_max;
        if let Some((model, h)) = &mut self.horizontal {
            // The fitted horizontal response, under the airframe's own v_max too.
            let mean = h.step(model, [target[0], target[1]], dt);
            let vh = h.vel[0].hypot(h.vel[1]);
            if vh > v_max {
                h.vel = [h.vel[0] * v_max / vh, h.vel[1] * v_max / vh];
            }
            self.vel[0] = h.vel[0];
            self.vel[1] = h.vel[1];
            self.pos[0] += mean[0] * dt;
            self.pos[1] += mean[1] * dt;
        } else {
            // `ideal`: a first-order lag under a_max.
            let mut a = [
                (target[0] - self.vel[0]) / tau,
                (target[1] - self.vel[1]) / tau,
            ];
            let ah = a[0].hypot(a[1]);
            if ah > self.spec.a_max {
                a[0] *= self.spec.a_max / ah;
                a[1] *= self.spec.a_max / ah;
            }
            for k in 0..2 {
                self.vel[k] += a[k] * dt;
            }
            let vh = self.vel[0].hypot(self.vel[1]);
            if vh > v_max {
                self.vel[0] *= v_max / vh;
                self.vel[1] *= v_max / vh;
            }
            for k in 0..2 {
                self.pos[k] += self.vel[k] * dt;
            }
        }
        // The vertical: a first-order lag under a_max for every model.
        let a = ((target[2] - self.vel[2]) / tau).clamp(-self.spec.a_max, self.spec.a_max);
        self.vel[2] += a * dt;
        self.pos[2] += self.vel[2] * dt;
        if self.pos[2] > 0.0 {
            self.pos[2] = 0.0;
            self.vel[2] = self.vel[2].min(0.0);
        }
    }

    /// The autopilot's `GLOBAL_POSITION_INT` at sim time `now`.
    pub fn global_position(&self, now: f64, origin: &GeoOrigin) -> MavMessage {
        self.global_position_offset(now, origin, [0.0, 0.0])
    }

    /// [`Vehicle::global_position`] with the reported position moved by `error` [north,
    /// east], metres (GPS error).
    pub fn global_position_offset(
        &self,
        now: f64,
        origin: &GeoOrigin,
        error: [f64; 2],
    ) -> MavMessage {
        let p = [self.pos[0] + error[0], self.pos[1] + error[1], self.pos[2]];
        let (lat, lon, alt) = origin.to_mavlink_int(p);
        let hdg = {
            let h = self.vel[1]
                .atan2(self.vel[0])
                .to_degrees()
                .rem_euclid(360.0);
            if self.vel[0].hypot(self.vel[1]) < 0.1 {
                u16::MAX
            } else {
                (h * 100.0) as u16
            }
        };
        let cms = |v: f64| (v * 100.0).round().clamp(-32767.0, 32767.0) as i16;
        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: (now * 1000.0) as u32,
            lat,
            lon,
            alt,
            relative_alt: (-self.pos[2] * 1000.0).round() as i32,
            vx: cms(self.vel[0]),
            vy: cms(self.vel[1]),
            vz: cms(self.vel[2]),
            hdg,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cmufc_core::agent::VELOCITY_ONLY_MASK;
    use mavlink::dialects::ardupilotmega::{
        PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
    };

    fn sp(vx: f32, frame: MavFrame) -> MavMessage {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            vx,
            type_mask: PositionTargetTypemask::from_bits_truncate(VELOCITY_ONLY_MASK),
            target_system: 1,
            target_component: 1,
            coordinate_frame: frame,
            ..Default::default()
        })
    }

    #[test]
    fn tracks_a_setpoint_under_a_max_and_v_max() {
        let mut v = Vehicle::new(1, [0.0; 3], VehicleSpec::default());
        v.handle(0.0, &sp(50.0, MavFrame::MAV_FRAME_LOCAL_NED));
        let mut prev = 0.0;
        for k in 1..=400 {
            v.step(k as f64 * 0.0025, 0.0025);
            assert!(v.vel[0] - prev <= 30.0 * 0.0025 + 1e-9);
            prev = v.vel[0];
            assert!(v.vel[0] <= 30.0 + 1e-9);
        }
    }

    #[test]
    fn a_fitted_model_accelerates_at_its_own_rate_whatever_the_physics_step() {
        for dt in [0.0025_f64, 0.025, 0.05] {
            let spec = VehicleSpec {
                model: ModelKind::Arducopter,
                ..VehicleSpec::default()
            };
            let mut v = Vehicle::new(1, [0.0; 3], spec);
            v.handle(0.0, &sp(10.0, MavFrame::MAV_FRAME_LOCAL_NED));
            let steps = (2.0 / dt).round() as usize;
            for k in 1..=steps {
                v.handle(k as f64 * dt, &sp(10.0, MavFrame::MAV_FRAME_LOCAL_NED));
                v.step(k as f64 * dt, dt);
            }
            // 2 s of a 2.56 m/s² limit after a 0.19 s delay and a jerk ramp: well under
            // the ideal vehicle's 10 m/s, and the same for every step size.
            assert!((3.0..4.5).contains(&v.vel[0]), "dt {dt}: {:?}", v.vel);
            assert!(v.pos[0] > 2.0 && v.pos[0] < 4.5, "dt {dt}: {:?}", v.pos);
        }
    }

    #[test]
    fn refuses_a_wrong_frame_and_brakes_after_the_timeout() {
        let ideal = VehicleSpec {
            model: ModelKind::Ideal,
            ..VehicleSpec::default()
        };
        let mut v = Vehicle::new(1, [0.0; 3], ideal);
        v.handle(0.0, &sp(5.0, MavFrame::MAV_FRAME_GLOBAL));
        assert_eq!(v.rejected_setpoints, 1);
        v.handle(0.0, &sp(5.0, MavFrame::MAV_FRAME_LOCAL_NED));
        for k in 1..=40 {
            v.step(k as f64 * 0.025, 0.025);
        }
        assert!(v.vel[0] > 4.0);
        for k in 41..=200 {
            v.step(k as f64 * 0.025, 0.025);
        }
        assert!(v.vel[0].abs() < 0.1, "{:?}", v.vel);
    }
}
