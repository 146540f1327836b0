//! The FC's horizontal limits and its failsafe for a silent companion, read once at
//! start-up as parameters (PARAM_REQUEST_READ by name, answered by PARAM_VALUE): what
//! [`crate::braking::FcLimits`] and [`FcFailsafe`] hold. Names, units and sources:
//! `docs/fc-limits-sources.md`.
//!
//! An unknown name gets no answer on either autopilot, so every name still unanswered is
//! asked again each [`PARAM_RETRY_S`], [`PARAM_ROUNDS`] times, after which the read ends
//! with what it has. ArduPilot renamed its parameters (4.7: `WP_ACC` in m/s^2, jerk
//! `PSC_JERK_NE`, later `PSC_NE_JERK`): the newest name answered wins.

use crate::braking::FcLimits;
use crate::modes::Autopilot;
use crate::proto::{COMP_AUTOPILOT, MavMessage};
use mavlink::dialects::ardupilotmega::{MavParamType, PARAM_REQUEST_READ_DATA, PARAM_VALUE_DATA};

/// Interval between rounds of requests, s.
pub const PARAM_RETRY_S: f64 = 1.0;

/// Rounds of requests before the read ends with what it has.
pub const PARAM_ROUNDS: u32 = 5;

/// Standard gravity, m/s^2.
const G: f64 = 9.80665;

/// One quantity and the parameters that give it, newest name first: (name, unit factor
/// to SI, plausible SI range).
struct Quantity {
    names: &'static [(&'static str, f64)],
    range: (f64, f64),
    /// An integer parameter: PX4 sends it byte-wise (its bits in the float field),
    /// ArduPilot as a cast float (MAVLink's parameter protocol, "Parameter Encoding").
    int: bool,
}

impl Quantity {
    /// A float parameter.
    const fn real(names: &'static [(&'static str, f64)], range: (f64, f64)) -> Self {
        Self {
            names,
            range,
            int: false,
        }
    }

    /// An integer parameter.
    const fn int(names: &'static [(&'static str, f64)], range: (f64, f64)) -> Self {
        Self {
            names,
            range,
            int: true,
        }
    }
}

/// ArduCopter: acceleration (m/s^2) and jerk (m/s^3) of its GUIDED velocity shaping; the
/// failsafe: `GUID_TIMEOUT` (s), after which GUIDED stops and holds.
const AP: [Quantity; 3] = [
    Quantity::real(&[("WP_ACC", 1.0), ("WPNAV_ACCEL", 0.01)], (0.1, 30.0)),
    Quantity::real(
        &[
            ("PSC_NE_JERK", 1.0),
            ("PSC_JERK_NE", 1.0),
            ("PSC_JERK_XY", 1.0),
        ],
        (0.1, 100.0),
    ),
    Quantity::real(&[("GUID_TIMEOUT", 1.0)], (0.1, 5.0)),
];

/// PX4: tilt limit (deg), velocity-loop P (1/s) and I (1/s²) gains, and horizontal speed
/// limit (m/s); the failsafe: `COM_OBL_RC_ACT` (the offboard-loss action), `COM_OF_LOSS_T`
/// (s) and `MPC_XY_CRUISE` (a Return's speed, m/s). Not `COM_FAIL_ACT_T`: its Hold does
/// not delay an offboard loss, a mode fallback (PX4 `failsafe.cpp` `checkModeFallback`
/// allows user takeover Always; `framework.cpp` delays only Auto).
const PX4: [Quantity; 7] = [
    Quantity::real(&[("MPC_TILTMAX_AIR", 1.0)], (1.0, 89.0)),
    Quantity::real(&[("MPC_XY_VEL_P_ACC", 1.0)], (0.1, 20.0)),
    Quantity::real(&[("MPC_XY_VEL_MAX", 1.0)], (0.5, 50.0)),
    Quantity::real(&[("MPC_XY_VEL_I_ACC", 1.0)], (0.01, 60.0)),
    Quantity::int(&[("COM_OBL_RC_ACT", 1.0)], (0.0, 7.0)),
    Quantity::real(&[("COM_OF_LOSS_T", 1.0)], (0.0, 60.0)),
    Quantity::real(&[("MPC_XY_CRUISE", 1.0)], (0.5, 50.0)),
];

/// The linear drag assumed of a PX4 airframe, 1/s: what makes its velocity loop answer in
/// two time scales (the P gain fast, the integrator slowly). The PX4 1.16 SIH recording's
/// fit gives 0.67 (docs/algorithm.md §3.20); a real quadrotor's is of the same order.
pub const PX4_DRAG_PER_S: f64 = 0.67;

fn quantities(ap: Autopilot) -> &'static [Quantity] {
    match ap {
        Autopilot::ArduPilot => &AP,
        Autopilot::Px4 => &PX4,
    }
}

/// The read in progress, then its result.
#[derive(Debug, Clone, Default)]
pub(super) struct ParamRead {
    /// Answers so far: (name, value in SI units), in arrival order.
    got: Vec<(&'static str, f64)>,
    /// Answers refused (out of range, not a float, not finite), by name.
    pub(super) refused: Vec<(&'static str, f32)>,
    last_round: Option<f64>,
    rounds: u32,
    /// The read has ended; [`ParamRead::limits`] holds.
    pub(super) done: bool,
}

impl ParamRead {
    /// Value of the newest-named answered parameter of quantity `q`, SI.
    fn value(&self, q: &Quantity) -> Option<(&'static str, f64)> {
        q.names
            .iter()
            .find_map(|(n, _)| self.got.iter().find(|(g, _)| g == n).map(|&(g, v)| (g, v)))
    }

    fn complete(&self, ap: Autopilot) -> bool {
        quantities(ap).iter().all(|q| self.value(q).is_some())
    }

    /// Requests due at `now` for system `sysid`; true when the read just ended.
    pub(super) fn poll(
        &mut self,
        now: f64,
        ap: Autopilot,
        sysid: u8,
        out: &mut Vec<MavMessage>,
    ) -> bool {
        if self.done {
            return false;
        }
        let waited = self.last_round.is_none_or(|t| now - t >= PARAM_RETRY_S);
        if self.complete(ap) || (self.rounds >= PARAM_ROUNDS && waited) {
            self.done = true;
            return true;
        }
        if !waited {
            return false;
        }
        self.last_round = Some(now);
        self.rounds += 1;
        for q in quantities(ap) {
            if self.value(q).is_some() {
                continue;
            }
            for (name, _) in q.names {
                out.push(request(sysid, name));
            }
        }
        false
    }

    /// A PARAM_VALUE from the FC.
    pub(super) fn on_value(&mut self, ap: Autopilot, d: &PARAM_VALUE_DATA) {
        let id = d.param_id.to_str().unwrap_or("").trim_end_matches('\0');
        for q in quantities(ap) {
            for &(name, factor) in q.names {
                if name != id || self.got.iter().any(|(g, _)| *g == name) {
                    continue;
                }
                let (v, typed) = if q.int {
                    let v = match ap {
                        Autopilot::Px4 => f64::from(d.param_value.to_bits() as i32),
                        Autopilot::ArduPilot => f64::from(d.param_value),
                    };
                    let int = matches!(
                        d.param_type,
                        MavParamType::MAV_PARAM_TYPE_INT32
                            | MavParamType::MAV_PARAM_TYPE_INT16
                            | MavParamType::MAV_PARAM_TYPE_INT8
                    );
                    (v, int)
                } else {
                    let v = f64::from(d.param_value);
                    (v, d.param_type == MavParamType::MAV_PARAM_TYPE_REAL32)
                };
                let v = v * factor;
                let ok = typed && v.is_finite() && (q.range.0..=q.range.1).contains(&v);
                if ok {
                    self.got.push((name, v));
                } else if !self.refused.iter().any(|(r, _)| *r == name) {
                    self.refused.push((name, d.param_value));
                }
            }
        }
    }

    /// What the answers say (all None before any answer).
    pub(super) fn limits(&self, ap: Autopilot) -> FcLimits {
        let q = quantities(ap);
        match ap {
            Autopilot::ArduPilot => {
                let accel = self.value(&q[0]).map(|(_, v)| v);
                let jerk = self.value(&q[1]).map(|(_, v)| v);
                // Accelerating at a towards a hazard, the jerk limit takes 2a/j to turn that
                // into braking at a; the velocity gained meanwhile is lost again, so the
                // stop is that of a vehicle 2a/j late.
                FcLimits {
                    accel,
                    ramp_s: accel.zip(jerk).map(|(a, j)| 2.0 * a / j),
                    speed: None,
                }
            }
            Autopilot::Px4 => {
                // Velocity loop with drag k: the P gain answers a share P/(P+k) within
                // 1/(P+k); the integrator removes the rest within (P+k)/I. The stop is
                // that of a vehicle 1/(P+k) + k/I late.
                let k = PX4_DRAG_PER_S;
                let p = self.value(&q[1]).map(|(_, p)| p);
                let i = self.value(&q[3]).map(|(_, i)| i);
                FcLimits {
                    accel: self.value(&q[0]).map(|(_, deg)| G * deg.to_radians().tan()),
                    ramp_s: p.zip(i).map(|(p, i)| 1.0 / (p + k) + k / i),
                    speed: self.value(&q[2]).map(|(_, v)| v),
                }
            }
        }
    }

    /// What the FC does when its companion falls silent, as the answers say.
    pub(super) fn failsafe(&self, ap: Autopilot) -> FcFailsafe {
        let q = quantities(ap);
        let v = |i: usize| self.value(&q[i]).map(|(_, v)| v);
        match ap {
            Autopilot::ArduPilot => FcFailsafe {
                // GUIDED stops after its timeout and holds.
                action: Some(SilentAction::Hold),
                loss_s: v(2),
                delay_s: Some(0.0),
                return_speed: None,
            },
            Autopilot::Px4 => FcFailsafe {
                action: v(4).map(|a| SilentAction::from_px4(a as i32)),
                loss_s: v(5),
                // The offboard-loss action starts at once (no COM_FAIL_ACT_T: see PX4).
                delay_s: Some(0.0),
                return_speed: v(6),
            },
        }
    }

    /// The answers as the FC gave them, for the log: "NAME value" in SI units.
    pub(super) fn describe(&self) -> String {
        if self.got.is_empty() {
            return "none answered".into();
        }
        let parts: Vec<String> = self
            .got
            .iter()
            .map(|(n, v)| format!("{n} {}", si(n, *v)))
            .collect();
        parts.join(", ")
    }
}

/// `v` (SI) with its unit, for parameter `name`.
fn si(name: &str, v: f64) -> String {
    match name {
        "WP_ACC" | "WPNAV_ACCEL" => format!("{v:.2} m/s²"),
        "MPC_TILTMAX_AIR" => format!("{v:.0}°"),
        "MPC_XY_VEL_P_ACC" => format!("{v:.2} 1/s"),
        "MPC_XY_VEL_I_ACC" => format!("{v:.2} 1/s²"),
        "MPC_XY_VEL_MAX" | "MPC_XY_CRUISE" => format!("{v:.1} m/s"),
        "COM_OBL_RC_ACT" => format!("{v:.0} ({:?})", SilentAction::from_px4(v as i32)),
        "COM_OF_LOSS_T" | "GUID_TIMEOUT" => format!("{v:.1} s"),
        _ => format!("{v:.2} m/s³"),
    }
}

/// Where a vehicle goes when its FC's failsafe takes over from a silent companion.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SilentAction {
    /// It stops and holds where it is (PX4 Hold, Position without RC since PX4 #26289,
    /// ArduPilot GUIDED's timeout), or lands, or falls there: it stays where it stopped.
    Hold,
    /// It flies home (PX4 Return) and lands there.
    Return,
}

impl SilentAction {
    /// PX4 `COM_OBL_RC_ACT`: 3 is Return; Position, Altitude, Stabilized (no RC: Hold),
    /// Land, Hold, Terminate and Disarm all end where the vehicle stopped.
    pub fn from_px4(v: i32) -> Self {
        if v == 3 { Self::Return } else { Self::Hold }
    }
}

/// The FC's failsafe for a silent companion, as its parameters give it (None = not read).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FcFailsafe {
    /// Where the vehicle goes.
    pub action: Option<SilentAction>,
    /// Setpoint age at which the FC takes over: PX4 `COM_OF_LOSS_T`, ArduPilot
    /// `GUID_TIMEOUT`, s.
    pub loss_s: Option<f64>,
    /// Hold before the action, s: 0 on both (PX4's `COM_FAIL_ACT_T` does not delay an
    /// offboard loss).
    pub delay_s: Option<f64>,
    /// A Return's horizontal speed: PX4 `MPC_XY_CRUISE`, m/s.
    pub return_speed: Option<f64>,
}

/// PARAM_REQUEST_READ of `name` (by id: index -1) from system `sysid`'s autopilot.
pub fn request(sysid: u8, name: &str) -> MavMessage {
    let mut id = [0u8; 16];
    let b = name.as_bytes();
    id[..b.len().min(16)].copy_from_slice(&b[..b.len().min(16)]);
    MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: sysid,
        target_component: COMP_AUTOPILOT,
        param_id: id.into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn value(name: &str, v: f32, ty: MavParamType) -> PARAM_VALUE_DATA {
        let mut id = [0u8; 16];
        id[..name.len()].copy_from_slice(name.as_bytes());
        PARAM_VALUE_DATA {
            param_value: v,
            param_count: 1,
            param_index: 0,
            param_id: id.into(),
            param_type: ty,
        }
    }

    fn names(out: &[MavMessage]) -> Vec<String> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::PARAM_REQUEST_READ(d) => {
                    assert_eq!(d.param_index, -1);
                    assert_eq!((d.target_system, d.target_component), (7, COMP_AUTOPILOT));
                    Some(
                        d.param_id
                            .to_str()
                            .unwrap()
                            .trim_end_matches('\0')
                            .to_string(),
                    )
                }
                _ => None,
            })
            .collect()
    }

    #[test]
    fn ardupilot_is_asked_every_name_and_the_old_ones_answer() {
        let ap = Autopilot::ArduPilot;
        let mut r = ParamRead::default();
        let mut out = vec![];
        assert!(!r.poll(0.0, ap, 7, &mut out));
        assert_eq!(
            names(&out),
            [
                "WP_ACC",
                "WPNAV_ACCEL",
                "PSC_NE_JERK",
                "PSC_JERK_NE",
                "PSC_JERK_XY",
                "GUID_TIMEOUT"
            ]
        );
        // 4.6 answers its names only; the 4.7 names get no answer.
        r.on_value(
            ap,
            &value("WPNAV_ACCEL", 250.0, MavParamType::MAV_PARAM_TYPE_REAL32),
        );
        out.clear();
        assert!(!r.poll(0.5, ap, 7, &mut out));
        assert!(out.is_empty(), "no new round before PARAM_RETRY_S");
        assert!(!r.poll(1.0, ap, 7, &mut out));
        assert_eq!(
            names(&out),
            ["PSC_NE_JERK", "PSC_JERK_NE", "PSC_JERK_XY", "GUID_TIMEOUT"]
        );
        for (n, v) in [("PSC_JERK_XY", 5.0), ("GUID_TIMEOUT", 3.0)] {
            r.on_value(ap, &value(n, v, MavParamType::MAV_PARAM_TYPE_REAL32));
        }
        assert!(r.poll(1.1, ap, 7, &mut out), "complete: the read ends");
        let l = r.limits(ap);
        assert!((l.accel.unwrap() - 2.5).abs() < 1e-9);
        assert!((l.ramp_s.unwrap() - 1.0).abs() < 1e-9, "2 a / j");
        assert_eq!(
            r.describe(),
            "WPNAV_ACCEL 2.50 m/s², PSC_JERK_XY 5.00 m/s³, GUID_TIMEOUT 3.0 s"
        );
        // GUIDED's timeout stops and holds.
        let fs = r.failsafe(ap);
        assert_eq!(fs.action, Some(SilentAction::Hold));
        assert_eq!(fs.loss_s, Some(3.0));
    }

    #[test]
    fn a_silent_fc_ends_the_read_after_its_rounds_and_bad_values_are_refused() {
        let ap = Autopilot::Px4;
        let mut r = ParamRead::default();
        let mut out = vec![];
        let mut t = 0.0;
        let mut ended = None;
        while t < 20.0 && ended.is_none() {
            if r.poll(t, ap, 7, &mut out) {
                ended = Some(t);
            }
            t += 0.05;
        }
        // PARAM_ROUNDS rounds of seven names, then one more interval of waiting.
        assert_eq!(names(&out).len(), 7 * PARAM_ROUNDS as usize);
        let ended = ended.unwrap();
        // (a round is due PARAM_RETRY_S after the last one, on this 0.05 s grid)
        let last_wait = PARAM_ROUNDS as f64 * PARAM_RETRY_S;
        assert!(ended >= last_wait && ended <= last_wait + 0.3, "{ended}");
        assert_eq!(r.limits(ap), FcLimits::default());
        // Implausible, non-float or non-finite answers are refused, by name, once.
        let mut r = ParamRead::default();
        r.on_value(
            ap,
            &value("MPC_TILTMAX_AIR", 95.0, MavParamType::MAV_PARAM_TYPE_REAL32),
        );
        r.on_value(
            ap,
            &value("MPC_XY_VEL_MAX", 12.0, MavParamType::MAV_PARAM_TYPE_INT32),
        );
        r.on_value(
            ap,
            &value(
                "MPC_XY_VEL_P_ACC",
                f32::NAN,
                MavParamType::MAV_PARAM_TYPE_REAL32,
            ),
        );
        r.on_value(
            ap,
            &value("MPC_TILTMAX_AIR", 95.0, MavParamType::MAV_PARAM_TYPE_REAL32),
        );
        assert_eq!(r.refused.len(), 3);
        assert_eq!(r.limits(ap), FcLimits::default());
        // PX4's tilt limit sets the acceleration: g tan 45° = g.
        r.on_value(
            ap,
            &value("MPC_TILTMAX_AIR", 45.0, MavParamType::MAV_PARAM_TYPE_REAL32),
        );
        assert!((r.limits(ap).accel.unwrap() - G).abs() < 1e-9);
    }

    #[test]
    fn px4s_failsafe_is_read_with_its_integer_action_bytewise() {
        let ap = Autopilot::Px4;
        let mut r = ParamRead::default();
        // Nothing read: nothing known but the (absent) delay.
        assert_eq!(
            r.failsafe(ap),
            FcFailsafe {
                delay_s: Some(0.0),
                ..FcFailsafe::default()
            }
        );
        // COM_OBL_RC_ACT = 3 (Return), byte-wise as PX4 sends it.
        let return_bits = f32::from_bits(3);
        r.on_value(
            ap,
            &value(
                "COM_OBL_RC_ACT",
                return_bits,
                MavParamType::MAV_PARAM_TYPE_INT32,
            ),
        );
        for (n, v) in [("COM_OF_LOSS_T", 1.0), ("MPC_XY_CRUISE", 5.0)] {
            r.on_value(ap, &value(n, v, MavParamType::MAV_PARAM_TYPE_REAL32));
        }
        assert_eq!(
            r.failsafe(ap),
            FcFailsafe {
                action: Some(SilentAction::Return),
                loss_s: Some(1.0),
                delay_s: Some(0.0),
                return_speed: Some(5.0),
            }
        );
        // A REAL32 answer for the integer is refused; so is an action out of 0..=7.
        let mut r = ParamRead::default();
        r.on_value(
            ap,
            &value("COM_OBL_RC_ACT", 3.0, MavParamType::MAV_PARAM_TYPE_REAL32),
        );
        r.on_value(
            ap,
            &value(
                "COM_OBL_RC_ACT",
                f32::from_bits(9),
                MavParamType::MAV_PARAM_TYPE_INT32,
            ),
        );
        assert_eq!(r.failsafe(ap).action, None);
        assert_eq!(r.refused.len(), 1, "{:?}", r.refused);
        // Every other action stays where it stopped.
        for a in [0, 1, 2, 4, 5, 6, 7] {
            assert_eq!(SilentAction::from_px4(a), SilentAction::Hold);
        }
    }
}
