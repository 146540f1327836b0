//! What the vehicle can brake with: the envelope the safety layer ([`crate::safety`]) sizes
//! its stand-off from, learnt from the vehicle itself instead of assumed.
//!
//! The safety layer models a stop from closing speed v as `lag_s * v + v^2 / (2 brake)`
//! metres: nothing for `lag_s`, then a constant deceleration `brake`. That is exactly the
//! stop of a vehicle that follows its setpoint `lag_s` late and at most at `brake`. Two
//! sources bound it, and the companion takes the more conservative of them and of the
//! configured `[law] safety_brake` / `safety_lag_s` ([`Braking::min`]):
//! - the FC's own limits, read as parameters at start-up ([`FcLimits`]; names, units and
//!   sources in `docs/fc-limits-sources.md`);
//! - what the vehicle is seen to do ([`ResponseMonitor`]): each candidate envelope of a
//!   grid is flown as a model beside the vehicle, on the very setpoints the companion sent,
//!   and is refuted for good once the real vehicle falls behind it by more than
//!   [`REFUTE_TOLERANCE_M`]. The envelope in force is the unrefuted one that stops
//!   shortest from the cruise speed.
//!
//! Pure: time is an input (companion seconds), velocities are local NED m/s.

use crate::geo::Ne;
use std::collections::VecDeque;

/// A braking envelope: the stop from closing speed v takes `lag_s * v + v^2 / (2 brake)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Braking {
    /// Deceleration, m/s^2 (> 0).
    pub brake: f64,
    /// Response lag, s (>= 0).
    pub lag_s: f64,
}

impl Braking {
    /// Distance to stop from `v` m/s, metres.
    pub fn stop_distance(&self, v: f64) -> f64 {
        self.lag_s * v + v * v / (2.0 * self.brake)
    }

    /// The more conservative of the two in each term: less braking, more lag.
    pub fn min(self, o: Self) -> Self {
        Self {
            brake: self.brake.min(o.brake),
            lag_s: self.lag_s.max(o.lag_s),
        }
    }
}

/// The FC's horizontal limits as its parameters give them (SI units; None = not read).
/// [`crate::fc_session`] reads them; `docs/fc-limits-sources.md` gives the names.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FcLimits {
    /// Acceleration limit of its velocity control, m/s^2: ArduCopter's `WP_ACC`
    /// (`WPNAV_ACCEL`), PX4's tilt limit g tan(`MPC_TILTMAX_AIR`).
    pub accel: Option<f64>,
    /// The distance-equivalent delay of its own response, s: ArduCopter's jerk-limited
    /// turn from accelerating to braking, 2a / `PSC_JERK_XY`; PX4's velocity loop,
    /// 1 / (`MPC_XY_VEL_P_ACC` + k) + k / `MPC_XY_VEL_I_ACC` with the drag k assumed
    /// ([`crate::fc_session::PX4_DRAG_PER_S`]).
    pub ramp_s: Option<f64>,
    /// Horizontal speed limit, m/s: PX4's `MPC_XY_VEL_MAX` (ArduCopter's `WPNAV_SPEED`
    /// does not cap velocity targets).
    pub speed: Option<f64>,
}

/// Delay allowed on top of the FC's own shaping: its estimator, attitude loop and the
/// link, s (the fitted vehicles show 0.15-0.19 s: docs/algorithm.md §3.20).
pub const FC_LATENCY_S: f64 = 0.2;

/// Response delay assumed when the FC's parameters do not give it, s (stock ArduCopter's
/// is 1.0 s, stock PX4's 2.1 s).
pub const FALLBACK_RAMP_S: f64 = 2.0;

impl FcLimits {
    /// The envelope these limits promise: `brake` = the acceleration limit, `lag_s` = the
    /// shaping delay plus [`FC_LATENCY_S`]. None without an acceleration limit.
    pub fn braking(&self) -> Option<Braking> {
        let a = self.accel.filter(|a| a.is_finite() && *a > 0.0)?;
        let ramp = self
            .ramp_s
            .filter(|r| r.is_finite() && *r >= 0.0)
            .unwrap_or(FALLBACK_RAMP_S);
        Some(Braking {
            brake: a,
            lag_s: ramp + FC_LATENCY_S,
        })
    }
}

/// Candidate decelerations, m/s^2 (ascending).
pub const BRAKES: [f64; 9] = [0.75, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 6.0, 8.0];

/// Candidate lags, s (ascending).
pub const LAGS: [f64; 9] = [0.2, 0.4, 0.6, 0.8, 1.0, 1.5, 2.0, 2.5, 3.0];

/// A candidate is refuted once the vehicle has fallen this far behind it, metres: the
/// allowance for velocity noise and disturbances (the stand-off margin, 4 m by default,
/// is larger).
pub const REFUTE_TOLERANCE_M: f64 = 1.0;

/// A window opens when the horizontal velocity error reaches this, m/s.
pub const WINDOW_OPEN_MPS: f64 = 1.0;

/// A window closes after this long, s.
pub const WINDOW_S: f64 = 20.0;

/// A gap between velocity samples longer than this closes the window, s.
pub const MAX_SAMPLE_GAP_S: f64 = 0.5;

const N: usize = BRAKES.len() * LAGS.len();

/// One window of comparison: every candidate's model, started at the vehicle's velocity.
#[derive(Debug, Clone)]
struct Window {
    /// Opened at, s.
    start: f64,
    /// Direction of the velocity error at the opening (unit).
    dir: Ne,
    /// The largest setpoint component along `dir` so far, m/s.
    peak: f64,
    /// The setpoint's component across `dir` at the opening, m/s.
    across: f64,
    /// The vehicle's position error against a vehicle that followed every setpoint at
    /// once, integrated since the opening: ∫ (v_sp - v) dt, m. A vehicle further behind
    /// that ideal along `dir` than a model is slower than the model.
    vehicle: Ne,
    /// The same for each candidate's model (index `b * LAGS.len() + l`), m.
    behind: [Ne; N],
    /// Each candidate's model velocity, m/s.
    model: [Ne; N],
    /// Since when the vehicle has been within [`SETTLED_MPS`] of its setpoint, s.
    settled_since: Option<f64>,
}

/// A window lasts while the setpoint pushes one way: its component along the opening
/// error never falls more than [`MONOTONE_MPS`] below its largest so far, and its
/// component across moves less than [`HELD_MPS`]. A step, a ramp and a ramp that levels
/// off all qualify; under such a setpoint a model with more lag or less braking is behind
/// one with less lag or more braking, which a reversal would not guarantee.
pub const HELD_MPS: f64 = 0.5;

/// See [`HELD_MPS`], m/s.
pub const MONOTONE_MPS: f64 = 0.2;

/// `d` turned a quarter left.
fn across(d: Ne) -> Ne {
    Ne::new(-d.y, d.x)
}

/// The vehicle has settled within this of its setpoint, m/s ...
pub const SETTLED_MPS: f64 = 0.2;

/// ... for this long, s: the window closes.
pub const SETTLED_S: f64 = 1.0;

/// Learns a [`Braking`] envelope from the setpoints sent and the velocities reported.
/// See the module documentation.
#[derive(Debug, Clone)]
pub struct ResponseMonitor {
    /// Setpoints sent, (time s, horizontal velocity m/s), oldest first.
    sent: VecDeque<(f64, Ne)>,
    refuted: [bool; N],
    window: Option<Window>,
    last: Option<(f64, Ne)>,
    /// Models never fly faster than this, m/s (the FC's speed limit, else the law's v_max).
    speed_cap: f64,
    /// Speed at which the candidates are compared, m/s.
    v_ref: f64,
    /// The fastest the vehicle has been seen to fly, m/s.
    top_speed: f64,
    /// Windows closed so far.
    pub windows: u32,
}

impl ResponseMonitor {
    /// A monitor that compares envelopes at `v_ref` m/s and caps its models at
    /// `speed_cap` m/s.
    pub fn new(v_ref: f64, speed_cap: f64) -> Self {
        Self {
            sent: VecDeque::new(),
            refuted: [false; N],
            window: None,
            last: None,
            speed_cap: if speed_cap.is_finite() && speed_cap > 0.0 {
                speed_cap
            } else {
                f64::INFINITY
            },
            v_ref: v_ref.abs().max(1.0),
            top_speed: 0.0,
            windows: 0,
        }
    }

    /// The FC's horizontal speed limit became known, m/s.
    pub fn set_speed_cap(&mut self, cap: f64) {
        if cap.is_finite() && cap > 0.0 {
            self.speed_cap = self.speed_cap.min(cap);
        }
    }

    /// A setpoint sent at `now`: its horizontal velocity, m/s.
    pub fn sent(&mut self, now: f64, v: Ne) {
        if !now.is_finite() || !v.x.is_finite() || !v.y.is_finite() {
            return;
        }
        if self.sent.back().is_some_and(|&(t, _)| now < t) {
            return;
        }
        self.sent.push_back((now, v));
        let keep = LAGS[LAGS.len() - 1] + 1.0;
        while self.sent.len() > 2 && self.sent[1].0 < now - keep {
            self.sent.pop_front();
        }
    }

    /// The setpoint in force at `t`: the last one sent at or before it.
    fn command_at(&self, t: f64) -> Option<Ne> {
        let k = self.sent.partition_point(|&(ts, _)| ts <= t);
        (k > 0).then(|| self.sent[k - 1].1)
    }

    /// A velocity the FC reported, received at `now`, m/s.
    pub fn observed(&mut self, now: f64, v: Ne) {
        if !now.is_finite() || !v.x.is_finite() || !v.y.is_finite() {
            return;
        }
        let prev = self.last.replace((now, v));
        let Some((t0, _)) = prev else { return };
        let dt = now - t0;
        if dt <= 0.0 {
            return;
        }
        if dt > MAX_SAMPLE_GAP_S {
            self.close();
            return;
        }
        let Some(cmd) = self.command_at(now) else {
            return;
        };
        self.top_speed = self.top_speed.max(v.norm());
        let raw = cmd;
        let cmd = self.capped(cmd);
        let Some(w) = self.window.as_mut() else {
            if (raw - v).norm() >= WINDOW_OPEN_MPS {
                let dir = (raw - v) / (raw - v).norm();
                self.window = Some(Window {
                    start: now,
                    dir,
                    peak: cmd.dot(&dir),
                    across: cmd.dot(&across(dir)),
                    vehicle: Ne::zeros(),
                    behind: [Ne::zeros(); N],
                    model: [v; N],
                    settled_since: None,
                });
            }
            return;
        };
        let along = cmd.dot(&w.dir);
        if along < w.peak - MONOTONE_MPS || (cmd.dot(&across(w.dir)) - w.across).abs() > HELD_MPS {
            // The setpoint turned back or aside: what the window showed so far stands;
            // the rest would compare unlike responses.
            self.close();
            return;
        }
        w.peak = w.peak.max(along);
        if (cmd - v).dot(&w.dir) < 0.0 {
            // The vehicle has reached or passed its setpoint along the error it set out
            // to close (a reversal): that approach is over; the next one opens a window.
            self.close();
            return;
        }
        w.vehicle += (cmd - v) * dt;
        if (cmd - v).norm() < SETTLED_MPS {
            w.settled_since.get_or_insert(now);
        } else {
            w.settled_since = None;
        }
        self.advance(now, dt, cmd);
    }

    /// `c` within the speed the models may fly: the FC's limit, and no more than the
    /// fastest the vehicle has flown (a limit the FC does not tell of must not read as a
    /// slow response).
    fn capped(&self, c: Ne) -> Ne {
        let cap = self.speed_cap.min(self.top_speed);
        let s = c.norm();
        if s > cap { c * (cap / s) } else { c }
    }

    /// Every unrefuted model one step on, at `now`, with the setpoint in force `cmd`:
    /// candidate (a, L) holds the opening velocity for L, then follows the setpoint of L
    /// earlier at a.
    fn advance(&mut self, now: f64, dt: f64, cmd: Ne) {
        let mut delayed = [Ne::zeros(); LAGS.len()];
        for (l, lag) in LAGS.iter().enumerate() {
            delayed[l] = self.capped(self.command_at(now - lag).unwrap_or(cmd));
        }
        let Some(w) = self.window.as_mut() else {
            return;
        };
        let own = w.vehicle.dot(&w.dir);
        let age = now - w.start;
        for (b, brake) in BRAKES.iter().enumerate() {
            for (l, lag) in LAGS.iter().enumerate() {
                let i = b * LAGS.len() + l;
                if self.refuted[i] {
                    continue;
                }
                let m = &mut w.model[i];
                if age > *lag {
                    let d = delayed[l] - *m;
                    let step = brake * dt.min(age - lag);
                    *m += if d.norm() > step {
                        d * (step / d.norm())
                    } else {
                        d
                    };
                }
                w.behind[i] += (cmd - *m) * dt;
                if own - w.behind[i].dot(&w.dir) > REFUTE_TOLERANCE_M {
                    // A vehicle slower than this envelope is slower than every one that
                    // brakes harder with less lag.
                    for bb in b..BRAKES.len() {
                        for ll in 0..=l {
                            self.refuted[bb * LAGS.len() + ll] = true;
                        }
                    }
                }
            }
        }
        let settled = w.settled_since.is_some_and(|t| now - t >= SETTLED_S);
        if settled || age >= WINDOW_S {
            self.close();
        }
    }

    fn close(&mut self) {
        if self.window.take().is_some() {
            self.windows += 1;
        }
    }

    /// The unrefuted envelope that stops shortest from the reference speed; None once all
    /// are refuted (the vehicle brakes worse than the most conservative candidate).
    pub fn envelope(&self) -> Option<Braking> {
        let mut best: Option<Braking> = None;
        for (b, brake) in BRAKES.iter().enumerate() {
            for (l, lag) in LAGS.iter().enumerate() {
                if self.refuted[b * LAGS.len() + l] {
                    continue;
                }
                let c = Braking {
                    brake: *brake,
                    lag_s: *lag,
                };
                if best.is_none_or(|x| c.stop_distance(self.v_ref) < x.stop_distance(self.v_ref)) {
                    best = Some(c);
                }
            }
        }
        best
    }

    /// Candidates refuted so far.
    pub fn refuted(&self) -> usize {
        self.refuted.iter().filter(|r| **r).count()
    }
}

/// The most conservative candidate: what is assumed once every candidate is refuted.
pub const WORST: Braking = Braking {
    brake: BRAKES[0],
    lag_s: LAGS[LAGS.len() - 1],
};

#[cfg(test)]
mod tests;
