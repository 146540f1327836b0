//! Horizontal velocity response of the simulated multicopter: how its NE velocity follows
//! a velocity setpoint. Three models (`[vehicle] model`):
//!
//! - [`Model::Ideal`]: a first-order lag under an acceleration limit (`response_lag_s`,
//!   `a_max`): the paper's Table 1 vehicle, 30 m/s², kept to reproduce the paper.
//! - [`Model::Arducopter`]: fitted to ArduCopter 4.7 in GUIDED
//!   (`sitl/tests/data/calibration/arducopter-4.7-velocity-steps.csv`). A proportional
//!   velocity loop whose demanded acceleration is limited in size and in rate (jerk),
//!   after a transport delay: a near-constant 2.6 m/s² after a short ramp, a few percent
//!   overshoot, and the stock horizontal speed limit of 10.3 m/s.
//! - [`Model::Px4`]: fitted to PX4 1.16 in OFFBOARD (SIH, the same folder). A fast lag
//!   toward 73% of the step and a slow mode (7.9 s) for the rest, after a transport
//!   delay: 63% in about 1 s, 90% in 7 to 10 s.
//!
//! The fitted constants come from `cargo run --release -p cmufc-sitl --example
//! fit_vehicle`; `sitl/tests/calibration.rs` replays each recording's setpoints through
//! the model and checks the fit (docs/algorithm.md §3.20).
//!
//! Pure: the caller owns time. Every step integrates in sub-steps of at most
//! [`MAX_SUBSTEP_S`], so the response does not depend on the simulator's physics step.

use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Longest integration step inside [`Horizontal::step`], s.
pub const MAX_SUBSTEP_S: f64 = 0.005;

/// Which horizontal response the vehicle has (`[vehicle] model`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// The fitted model of the autopilot flown: `px4` under the PX4 personality,
    /// `arducopter` under ArduPilot's ([`ModelKind::for_autopilot`]). The default: a
    /// result on the idealised vehicle proves nothing about a real one.
    #[default]
    Auto,
    /// First-order lag under `a_max` (Table 1).
    Ideal,
    /// ArduCopter's GUIDED velocity control, fitted.
    Arducopter,
    /// PX4's OFFBOARD velocity control, fitted.
    Px4,
}

/// ArduCopter: a_cmd = k_v (v_sp − v), |a_cmd| ≤ a_max; the acceleration follows a_cmd at
/// most at j_max; |v| ≤ v_max.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArducopterParams {
    /// Velocity-error gain, 1/s.
    pub k_v: f64,
    /// Largest horizontal acceleration, m/s².
    pub a_max: f64,
    /// Largest rate of change of the acceleration, m/s³.
    pub j_max: f64,
    /// Horizontal speed limit, m/s.
    pub v_max: f64,
    /// Transport delay from a setpoint to the start of the response, s.
    pub delay_s: f64,
}

/// PX4: the velocity follows r = α v_sp + (1 − α) s with time constant τ_fast under a_max,
/// where the slow state s follows v_sp with τ_slow.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4Params {
    /// Share of a step answered fast, [0, 1].
    pub alpha: f64,
    /// Fast time constant, s.
    pub tau_fast_s: f64,
    /// Slow time constant, s.
    pub tau_slow_s: f64,
    /// Largest horizontal acceleration, m/s².
    pub a_max: f64,
    /// Transport delay, s.
    pub delay_s: f64,
}

/// A horizontal response with its parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Model {
    /// First-order lag `tau_s` under `a_max` (m/s²).
    Ideal {
        /// Time constant, s.
        tau_s: f64,
        /// Acceleration limit, m/s².
        a_max: f64,
    },
    /// See [`ArducopterParams`].
    Arducopter(ArducopterParams),
    /// See [`Px4Params`].
    Px4(Px4Params),
}

/// ArduCopter 4.7, stock `copter.parm`, GUIDED (fitted by `examples/fit_vehicle.rs`).
pub const ARDUCOPTER: ArducopterParams = ArducopterParams {
    k_v: 2.48,
    a_max: 2.56,
    j_max: 4.11,
    v_max: 10.3,
    delay_s: 0.19,
};

/// PX4 1.16 SIH quad-x, stock, OFFBOARD (fitted by `examples/fit_vehicle.rs`).
pub const PX4: Px4Params = Px4Params {
    alpha: 0.73,
    tau_fast_s: 0.55,
    tau_slow_s: 7.87,
    a_max: 16.6,
    delay_s: 0.15,
};

impl ModelKind {
    /// The name a scenario gives it (`[vehicle] model`).
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Auto => "auto",
            ModelKind::Ideal => "ideal",
            ModelKind::Arducopter => "arducopter",
            ModelKind::Px4 => "px4",
        }
    }

    /// The model flown under `autopilot`: `Auto` becomes that autopilot's fitted model.
    pub fn for_autopilot(self, autopilot: crate::personality::Autopilot) -> Self {
        use crate::personality::Autopilot;
        match (self, autopilot) {
            (ModelKind::Auto, Autopilot::Px4) => ModelKind::Px4,
            (ModelKind::Auto, Autopilot::ArduPilot) => ModelKind::Arducopter,
            (k, _) => k,
        }
    }
}

impl Model {
    /// The fitted model of `kind`; `Ideal` takes `tau_s` and `a_max` from the scenario.
    /// `Auto` not yet resolved ([`ModelKind::for_autopilot`]) is the default personality's,
    /// PX4.
    pub fn of(kind: ModelKind, tau_s: f64, a_max: f64) -> Self {
        match kind {
            ModelKind::Ideal => Model::Ideal { tau_s, a_max },
            ModelKind::Arducopter => Model::Arducopter(ARDUCOPTER),
            ModelKind::Px4 | ModelKind::Auto => Model::Px4(PX4),
        }
    }
}

impl Model {
    /// The transport delay, s.
    fn delay_s(&self) -> f64 {
        match self {
            Model::Ideal { .. } => 0.0,
            Model::Arducopter(p) => p.delay_s,
            Model::Px4(p) => p.delay_s,
        }
    }
}

/// The horizontal state: velocity, and the model's internal states.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Horizontal {
    /// NE velocity, m/s.
    pub vel: [f64; 2],
    /// NE acceleration, m/s² (ArduCopter's jerk-limited state).
    acc: [f64; 2],
    /// PX4's slow reference, m/s.
    slow: [f64; 2],
    /// Time since the start, s.
    t: f64,
    /// Setpoints not yet in force, or the one in force first: (arrival time s, NE m/s).
    pending: VecDeque<(f64, [f64; 2])>,
}

/// `v` scaled down to norm `max` if longer.
fn limit(v: [f64; 2], max: f64) -> [f64; 2] {
    let n = v[0].hypot(v[1]);
    if n > max && n > 0.0 {
        [v[0] * max / n, v[1] * max / n]
    } else {
        v
    }
}

impl Horizontal {
    /// At rest... or flying `vel`, settled (internal states consistent with it).
    pub fn settled(vel: [f64; 2]) -> Self {
        Self {
            vel,
            slow: vel,
            ..Self::default()
        }
    }

    /// Advances `dt` s toward the NE velocity setpoint `sp` (m/s); returns the mean
    /// velocity over the step (for integrating position).
    pub fn step(&mut self, model: &Model, sp: [f64; 2], dt: f64) -> [f64; 2] {
        if dt.is_nan() || dt <= 0.0 {
            return self.vel;
        }
        let delay = model.delay_s();
        if self.pending.back().is_none_or(|(_, last)| *last != sp) {
            self.pending.push_back((self.t, sp));
        }
        let n = (dt / MAX_SUBSTEP_S).ceil().max(1.0);
        let h = dt / n;
        let mut mean = [0.0; 2];
        for i in 0..n as usize {
            let now = self.t + i as f64 * h;
            while self
                .pending
                .get(1)
                .is_some_and(|(at, _)| *at <= now - delay + 1e-9)
            {
                self.pending.pop_front();
            }
            let in_force = self.pending.front().map_or(sp, |(_, c)| *c);
            let v0 = self.vel;
            self.substep(model, in_force, h);
            for k in 0..2 {
                mean[k] += 0.5 * (v0[k] + self.vel[k]) / n;
            }
        }
        self.t += dt;
        mean
    }

    fn substep(&mut self, model: &Model, sp: [f64; 2], h: f64) {
        match *model {
            Model::Ideal { tau_s, a_max } => {
                let tau = tau_s.max(h);
                let a = limit(
                    [(sp[0] - self.vel[0]) / tau, (sp[1] - self.vel[1]) / tau],
                    a_max,
                );
                for k in 0..2 {
                    self.vel[k] += a[k] * h;
                }
            }
            Model::Arducopter(p) => {
                let want = limit(
                    [p.k_v * (sp[0] - self.vel[0]), p.k_v * (sp[1] - self.vel[1])],
                    p.a_max,
                );
                let da = limit([want[0] - self.acc[0], want[1] - self.acc[1]], p.j_max * h);
                for k in 0..2 {
                    self.acc[k] += da[k];
                    self.vel[k] += self.acc[k] * h;
                }
                self.vel = limit(self.vel, p.v_max);
            }
            Model::Px4(p) => {
                let ts = p.tau_slow_s.max(h);
                let tf = p.tau_fast_s.max(h);
                let mut r = [0.0; 2];
                for k in 0..2 {
                    self.slow[k] += (sp[k] - self.slow[k]) * h / ts;
                    r[k] = p.alpha * sp[k] + (1.0 - p.alpha) * self.slow[k];
                }
                let a = limit(
                    [(r[0] - self.vel[0]) / tf, (r[1] - self.vel[1]) / tf],
                    p.a_max,
                );
                for k in 0..2 {
                    self.vel[k] += a[k] * h;
                }
            }
        }
    }
}
