//! The CMUFC law, pure: state and neighbours in, velocity command out (Algorithm 1, lines
//! 5-8, for one UAV). No IO, no clock: `dt` is an input.
//!
//! Per step, for UAV i:
//! 1. the virtual leader advances along the planned route, slowing when the formation lags
//!    (ALGORITHM.md item 10), or flies down the interference gradient when even the
//!    smallest formation no longer fits under R_c (item 5);
//! 2. the formation scale s(t) follows the largest value for which every designed link fits
//!    under `margin * min(R_c)` now and along the route ahead (item 4), compact near
//!    obstacles, rate-limited;
//! 3. Eq. 14 (attraction to the slot), Eq. 17 (SAPF repulsion) and Eq. 18-19 (consensus)
//!    sum to Eq. 20's command, divided by m_i and saturated (Eq. 3, item 9);
//! 4. the command integrates onto a velocity reference with anti-windup, saturated by
//!    v_max, and passes the safety layer.
//!
//! Every UAV computes the leader and the scale from the same shared state, so they agree
//! without a negotiation round.

use crate::braking::Braking;
use crate::channel::{Channel, InterfererMw};
use crate::consensus::{ConsensusGains, Neighbour, consensus_input};
use crate::formation::Formation;
use crate::geo::{Ne, ne, rot90};
pub use crate::kin::Kin;
use crate::mission::{Controller, Mission};
use crate::planner::{PlanRequest, Route, plan};
use crate::push::PushBound;
use crate::repair::Layering;
use crate::safety::{OtherUav, SafetyParams, filter_report, nearest_hazards};
use crate::sapf::{Obstacle, SapfGains, attractive_force, repulsion_sum};
use std::sync::Arc;

pub use crate::assembly::AssemblyPlan;
use fit::LinkFit;

mod fit;

/// Deceleration of the virtual leader when it approaches the target, m/s^2.
const LEADER_DECEL: f64 = 0.6;
/// Largest change of the leader's speed, m/s^2.
const LEADER_ACCEL: f64 = 1.0;
/// Spacing of the samples of the formation's heading that find the turns ahead, metres.
const TURN_STEP_M: f64 = 5.0;
/// Interval between refreshes of the look-ahead part of the scale target, seconds.
const LOOKAHEAD_PERIOD: f64 = 0.25;
/// Time the smallest formation must fit again before an escape ends, seconds.
const ESCAPE_HOLD: f64 = 2.0;
/// Clearance the route keeps beyond the formation's radius and the stand-off, metres: room
/// for tracking error and grid discretisation.
pub const ROUTE_EXTRA_CLEARANCE: f64 = 6.0;
/// The route avoids places where R_c is below this factor times what the smallest
/// formation's longest link needs (10% headroom over the fit itself).
pub const ROUTE_RC_FACTOR: f64 = 1.1;

/// Everything the law derives once from the mission: shared by reference, never mutated.
#[derive(Debug, Clone)]
pub struct LawContext {
    /// The mission.
    pub mission: Mission,
    /// Channel model (Eq. 4-10).
    pub channel: Channel,
    /// Interferers with powers in mW.
    pub interferers: Vec<InterfererMw>,
    /// Formation geometry and designed links.
    pub formation: Formation,
    /// Layers, tree and weights of the formation for the self-repair (Sec. 3.3).
    pub layering: Layering,
    /// The leader's route from start to target.
    pub route: Arc<Route>,
    /// True when the planner found no route and the route is the straight line.
    pub route_fallback: bool,
    /// Smallest scale, s_min = min_spacing / spacing.
    pub s_min: f64,
    /// The assembly from `mission.homes` to the start slots, when there are homes.
    pub assembly: Option<AssemblyPlan>,
    sapf: SapfGains,
    cons: ConsensusGains,
    safety: SafetyParams,
}

/// Errors building a [`LawContext`].
#[derive(Debug, thiserror::Error)]
pub enum LawError {
    /// A mission value is out of range.
    #[error("invalid mission: {0}")]
    Mission(#[from] crate::params::ParamError),
}

impl LawContext {
    /// Validates the mission, builds the channel and the formation, and plans the route.
    pub fn new(mission: &Mission) -> Result<Self, LawError> {
        mission.validate()?;
        let channel = Channel::new(&mission.channel);
        let interferers: Vec<InterfererMw> =
            mission.interferers.iter().map(InterfererMw::from).collect();
        let formation = Formation::new(
            mission.shape,
            mission.topology,
            mission.uavs,
            mission.spacing_m,
        );
        let s_min = mission.min_spacing_m / mission.spacing_m;
        let law = &mission.law;
        let layering = Layering::new(&formation);
        let mut ctx = Self {
            channel,
            interferers,
            layering,
            formation,
            route: Arc::new(Route::new(vec![mission.start, mission.target])),
            route_fallback: false,
            s_min,
            assembly: None,
            sapf: SapfGains {
                k_att: law.k_att,
                k_rep: law.k_rep,
                k_rep_v: law.k_rep_v,
                l_o: law.l_o,
            },
            cons: ConsensusGains {
                c1: law.c1,
                c2: law.c2,
                c3: law.c3,
                c4: law.c4,
            },
            safety: SafetyParams {
                stand_off: law.safe_distance(),
                brake: law.safety_brake,
                lag_s: law.safety_lag_s,
                horizon: 80.0,
                other_brake: law.safety_brake,
                predict_s: 0.0,
                predict_dv: law.v_max,
            },
            mission: mission.clone(),
        };
        if mission.controller == Controller::Cmufc {
            match plan(&ctx.plan_request(mission.start)) {
                Some(r) => ctx.route = Arc::new(r),
                None => ctx.route_fallback = true,
            }
        }
        if !mission.homes.is_empty() {
            let slots = ctx.start_slots();
            ctx.assembly = Some(AssemblyPlan::new(
                mission.homes.clone(),
                slots,
                &mission.law,
            )?);
        }
        Ok(ctx)
    }

    /// The planner's request from `start` to the mission target: obstacles inflated by the
    /// formation's radius at the smallest scale plus the safety stand-off and
    /// [`ROUTE_EXTRA_CLEARANCE`]; cells closed where R_c is below [`ROUTE_RC_FACTOR`] times
    /// what the smallest formation's longest link needs.
    pub fn plan_request(&self, start: Ne) -> PlanRequest<'_> {
        let law = &self.mission.law;
        let longest = self.formation.longest_link().max(1e-6);
        PlanRequest {
            start,
            target: self.mission.target,
            obstacles: &self.mission.obstacles,
            interferers: &self.interferers,
            channel: &self.channel,
            altitude: self.mission.altitude_m,
            inflation: self.formation.radius() * self.s_min
                + law.safe_distance()
                + ROUTE_EXTRA_CLEARANCE,
            rc_min_required: ROUTE_RC_FACTOR * longest * self.s_min / law.scale_margin,
            rc_nominal_required: longest / law.scale_margin,
            interference_weight: 1.0,
            resolution: 5.0,
        }
    }
    /// Desired position of `slot` for the leader copy in `st` (no relay shift), metres.
    pub fn desired_slot(&self, st: &LawState, slot: usize) -> Ne {
        let leader = st.escape.unwrap_or_else(|| st.route.point_at(st.sigma));
        let heading = self.heading_at(&st.route, st.sigma, st.scale);
        self.slot(
            leader,
            slot.min(self.formation.len().saturating_sub(1)),
            st.scale,
            heading,
        )
    }

    fn is_cmufc(&self) -> bool {
        self.mission.controller == Controller::Cmufc
    }
}

/// Where the assembly from the homes is (`crate::assembly`): each slot's reference is
/// `home + beta (start slot - home)`, moving at `rate (start slot - home)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Assembly {
    /// The shared fraction of the way, 0 to 1.
    pub beta: f64,
    /// Its rate, 1/s.
    pub rate: f64,
}

/// The law's memory between steps. Every UAV's copy evolves the same way from the same
/// shared inputs.
#[derive(Debug, Clone)]
pub struct LawState {
    /// Route being followed (the planned one, or a re-plan after an escape).
    pub route: Arc<Route>,
    /// sigma: the leader's progress along `route`, metres.
    pub sigma: f64,
    /// The leader's speed along the route, m/s.
    pub leader_speed: f64,
    /// s(t): current formation scale (1 = nominal spacing).
    pub scale: f64,
    /// Rate of change of s, 1/s.
    pub scale_rate: f64,
    /// Velocity reference the command integrates on (item 9), m/s; None before the first step.
    pub v_ref: Option<Ne>,
    /// Cached look-ahead bound on the scale, and the time until it is refreshed, seconds.
    lookahead_bound: f64,
    lookahead_due: f64,
    lookahead_compact: bool,
    /// Leader position while escaping interference (off the route), metres.
    pub escape: Option<Ne>,
    /// How long the smallest formation has fitted again during an escape, seconds.
    fit_again_s: f64,
    /// The braking envelope the safety layer assumes for this vehicle: `[law]
    /// safety_brake` / `safety_lag_s` until the companion learns its own
    /// ([`crate::braking`]).
    pub braking: Braking,
    /// The bound on the safety layer's push (`crate::push`).
    pub push: PushBound,
}

impl LawState {
    /// Initial state at the start of the route, at nominal scale.
    pub fn new(ctx: &LawContext) -> Self {
        Self {
            braking: Braking {
                brake: ctx.safety.brake,
                lag_s: ctx.safety.lag_s,
            },
            push: PushBound::default(),
            route: ctx.route.clone(),
            sigma: 0.0,
            leader_speed: 0.0,
            scale: 1.0,
            scale_rate: 0.0,
            v_ref: None,
            lookahead_bound: 1.0,
            lookahead_due: 0.0,
            lookahead_compact: false,
            escape: None,
            fit_again_s: 0.0,
        }
    }
}

impl LawState {
    /// Moves this copy of the virtual leader a fraction `gain` (0-1] of the way toward a
    /// reference copy (progress `sigma` m, speed m/s, scale), so that copies which drifted
    /// apart (a vehicle cut off for a while, a restarted daemon) converge. Leaves an escape
    /// alone: its leader is off the route.
    pub fn follow(&mut self, sigma: f64, speed: f64, scale: f64, gain: f64, ctx: &LawContext) {
        if self.escape.is_some() || !(sigma.is_finite() && speed.is_finite() && scale.is_finite()) {
            return;
        }
        let g = gain.clamp(0.0, 1.0);
        let len = self.route.length();
        self.sigma = (self.sigma + g * (sigma.clamp(0.0, len) - self.sigma)).clamp(0.0, len);
        self.leader_speed += g * (speed.max(0.0) - self.leader_speed);
        self.scale += g * (scale.clamp(ctx.s_min, 1.0) - self.scale);
    }
}

/// One step's inputs: the shared picture of the swarm, indexed by slot.
#[derive(Debug, Clone, Copy)]
pub struct StepInput<'a> {
    /// Time since the previous step, seconds (> 0).
    pub dt: f64,
    /// This UAV's slot.
    pub own_slot: usize,
    /// Known, fresh state of the UAV in each slot (own slot included); None = unknown or
    /// stale, so its links are not used.
    pub swarm: &'a [Option<Kin>],
    /// Keep the virtual leader at rest (the formation is not ready to start yet).
    pub hold_leader: bool,
    /// Shift of this UAV's slot, NED metres: zero, except for a repair UAV that reaches
    /// toward a cut-off UAV as a relay (Sec. 3.3).
    pub slot_bias: Ne,
    /// This UAV is cut off from the majority of the formation: its copy of the leader does
    /// not slow for lag or stretch (the others' copies do not wait for it on that account),
    /// so that it catches up with them; `waiting` slows it as it slows every copy.
    pub straggler: bool,
    /// A vehicle is cut off from us, its last news recent (we may be the one cut off), or
    /// one says it is adrift (`Agent::leader_waits`): the leader flies at most
    /// [`WAIT_FRACTION`] of the cruise speed, so that it can catch up. Every copy slows
    /// alike, the straggler's too, so that they stay together.
    pub waiting: bool,
    /// Fresh states of vehicles that hold no slot (taken for lost, or no longer flying the
    /// formation: a pilot or the FC has them) but are still heard: the safety layer keeps
    /// l_min from them too. They take no part in the formation.
    pub bystanders: &'a [Kin],
    /// Acceleration the safety layer takes to last of the vehicle in each slot, NED m/s^2
    /// (zero for one that flies the formation; `follow`); missing entries are zero.
    pub swarm_acc: &'a [Ne],
    /// The same for each of `bystanders`, NED m/s^2; missing entries are zero.
    pub bystander_acc: &'a [Ne],
    /// Vehicles silent in the air, as discs covering where they can be
    /// (`agent::capsule_discs`): the safety layer keeps clear of them like obstacles, and a
    /// slot inside one waits at its edge. Not in the SAPF (Eq. 18): a repulsion around a
    /// silent vehicle pushed formations apart in the narrow ways between the obstacles
    /// (docs/algorithm.md §3.22).
    pub ghosts: &'a [Obstacle],
    /// The assembly from the homes, while it runs (the leader is then held): the slots
    /// are on their lines from the homes instead of in the formation.
    pub assembly: Option<Assembly>,
}

/// Share of the cruise speed the leader keeps while a vehicle is cut off (`StepInput::waiting`).
pub const WAIT_FRACTION: f64 = 0.5;

/// One step's output and the decisions behind it (for logs and metrics).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    /// Horizontal velocity command, NED, m/s.
    pub vel_cmd: Ne,
    /// This UAV's slot position, metres.
    pub slot_pos: Ne,
    /// The virtual leader (formation centre), metres.
    pub leader_pos: Ne,
    /// Formation heading, radians from north, clockwise.
    pub heading: f64,
    /// Formation scale s(t).
    pub scale: f64,
    /// Scale the formation is moving toward.
    pub scale_target: f64,
    /// This UAV's R_c (Eq. 10) at its position, metres.
    pub own_rc: f64,
    /// Formation lag: largest distance of a known UAV from its slot, metres.
    pub lag: f64,
    /// True while flying away from interference (item 5).
    pub escaping: bool,
    /// True when the leader has reached the end of the route.
    pub leader_done: bool,
    /// True when the safety layer changed the command.
    pub safety_active: bool,
    /// How far the safety layer has pushed this UAV off its slot in the current episode
    /// (`crate::push`), metres.
    pub pushed_m: f64,
    /// Pushed beyond `[law] safety_push_max_m`: the command is a hold (zero).
    pub push_hold: bool,
}

impl LawContext {
    fn point_ext(route: &Route, s: f64) -> Ne {
        let l = route.length();
        if s <= l {
            route.point_at(s)
        } else {
            route.point_at(l) + (s - l) * route.tangent_at(l)
        }
    }

    /// Formation heading at progress `s`: toward the route point one look-ahead ahead.
    fn heading_at(&self, route: &Route, s: f64, scale: f64) -> f64 {
        let ahead = (1.5 * self.formation.radius() * scale).max(30.0);
        let d = Self::point_ext(route, s + ahead) - Self::point_ext(route, s);
        d.y.atan2(d.x)
    }

    fn slot(&self, leader: Ne, k: usize, scale: f64, heading: f64) -> Ne {
        leader + self.formation.slot_offset_ne(k, scale, heading)
    }

    fn near_obstacle(&self, p: Ne) -> bool {
        let l_o = self.mission.law.l_o;
        self.mission
            .obstacles
            .iter()
            .any(|o| o.edge_distance(p) < l_o)
    }

    /// One step of the law for one UAV. Pure: the same state and input give the same output.
    pub fn step(&self, st: &mut LawState, inp: &StepInput) -> StepOutput {
        let dt = inp.dt.clamp(1e-4, 0.5);
        let law = &self.mission.law;
        let n = self.formation.len();
        let own = inp.swarm.get(inp.own_slot).copied().flatten();
        let cmufc = self.is_cmufc();

        // --- 1. Virtual leader (items 5, 10) ---
        let route = st.route.clone();
        let leader_now = st.escape.unwrap_or_else(|| route.point_at(st.sigma));
        let heading_now = self.heading_at(&route, st.sigma, st.scale);
        let mut lag: f64 = 0.0;
        let fwd_now = ne(heading_now.cos(), heading_now.sin());
        for k in 0..n.min(inp.swarm.len()) {
            if let Some(s) = inp.swarm[k] {
                let slot = leader_now + self.formation.slot_offset_along(k, st.scale, fwd_now);
                let d = (s.pos - slot).norm();
                // Only a distance beyond the largest so far can change the lag: the discs
                // below are looked at for those alone (the same lag, without passing over
                // every silent vehicle for every slot).
                if d.is_nan() || d <= lag {
                    continue;
                }
                // A slot in a silent vehicle's disc frees itself only when the leader moves
                // on: the vehicle waiting at the disc's edge does not hold it back. Nor does
                // one whose straight way to its slot crosses a disc: it goes round as the
                // formation moves on, and holding the leader for it wedges it there.
                if clear_of(slot, inp.ghosts, self.safety.stand_off) != slot
                    || blocked(s.pos, slot, inp.ghosts, self.safety.stand_off)
                {
                    continue;
                }
                lag = d;
            }
        }
        let links_now = if cmufc {
            self.link_fit(inp.swarm.len(), st.scale, |k| inp.swarm[k].map(|s| s.pos))
        } else {
            LinkFit::UNCONSTRAINED
        };
        let (fit_now, stretch) = (links_now.design, links_now.stretch);
        let infeasible = cmufc && fit_now < self.s_min && !self.interferers.is_empty();

        let wait = if inp.waiting { WAIT_FRACTION } else { 1.0 };
        let lag_factor = if inp.straggler {
            wait
        } else {
            let by_lag = (law.lag_stop_m - lag) / (law.lag_stop_m - law.lag_slow_m);
            let by_stretch = (1.0 - stretch) / (1.0 - law.stretch_slow);
            by_lag.min(by_stretch).min(wait).clamp(0.0, 1.0)
        };
        let remaining = route.length() - st.sigma;
        let mut v_target = if inp.hold_leader {
            0.0
        } else {
            law.cruise_speed * lag_factor
        };
        v_target = v_target.min((2.0 * LEADER_DECEL * remaining.max(0.0)).sqrt());
        if cmufc && st.escape.is_none() {
            v_target = v_target.min(self.turn_speed(&route, st.sigma, st.scale));
        }
        let dv = (v_target - st.leader_speed).clamp(-LEADER_ACCEL * dt, LEADER_ACCEL * dt);
        st.leader_speed = (st.leader_speed + dv).max(0.0);

        let (leader_pos, leader_vel);
        if infeasible || st.escape.is_some() {
            // Fly down the interference gradient (item 5).
            let p = leader_now;
            let g =
                self.channel
                    .interference_gradient(p, self.mission.altitude_m, &self.interferers);
            if infeasible {
                st.fit_again_s = 0.0;
                let dir = if g.norm() > 0.0 {
                    -g / g.norm()
                } else {
                    route.tangent_at(st.sigma)
                };
                let v = dir * law.cruise_speed * 0.5 * lag_factor.max(0.2);
                leader_vel = v;
                leader_pos = p + v * dt;
                st.escape = Some(leader_pos);
            } else {
                st.fit_again_s += dt;
                leader_vel = Ne::zeros();
                leader_pos = p;
                if st.fit_again_s >= ESCAPE_HOLD {
                    // Re-plan from here to the target.
                    st.route = Arc::new(
                        plan(&self.plan_request(p))
                            .unwrap_or_else(|| Route::new(vec![p, self.mission.target])),
                    );
                    st.sigma = 0.0;
                    st.escape = None;
                    st.fit_again_s = 0.0;
                }
            }
        } else {
            st.sigma = (st.sigma + st.leader_speed * dt).min(route.length());
            leader_pos = route.point_at(st.sigma);
            leader_vel = route.tangent_at(st.sigma) * st.leader_speed;
        }
        let route = st.route.clone();
        let heading = self.heading_at(&route, st.sigma, st.scale);
        let heading_rate = if st.escape.is_some() {
            0.0
        } else {
            let h1 = self.heading_at(&route, st.sigma + 1.0, st.scale);
            let mut d = h1 - heading;
            d = (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
            d * st.leader_speed
        };

        // --- 2. Adaptive scaling (item 4) ---
        let mut scale_target = 1.0;
        if cmufc {
            st.lookahead_due -= dt;
            if st.lookahead_due <= 0.0 {
                st.lookahead_due = LOOKAHEAD_PERIOD;
                let mut bound = f64::INFINITY;
                let mut compact = false;
                let mut pos: Vec<Option<Ne>> = vec![None; n];
                let steps = (law.lookahead_s / 2.0).ceil() as usize;
                for j in 0..=steps {
                    let tau = (j as f64 * 2.0).min(law.lookahead_s);
                    let s_ahead = st.sigma + law.cruise_speed * tau;
                    let lp = if st.escape.is_some() {
                        leader_pos
                    } else {
                        route.point_at(s_ahead)
                    };
                    let h = self.heading_at(&route, s_ahead, st.scale);
                    let fwd = ne(h.cos(), h.sin());
                    for (k, slot) in pos.iter_mut().enumerate() {
                        let q = lp + self.formation.slot_offset_along(k, st.scale, fwd);
                        compact |= self.near_obstacle(q);
                        *slot = Some(q);
                    }
                    bound = bound.min(self.link_fit(pos.len(), st.scale, |k| pos[k]).design);
                }
                st.lookahead_bound = bound;
                st.lookahead_compact = compact;
            }
            let compact_now = st.lookahead_compact
                || inp
                    .swarm
                    .iter()
                    .flatten()
                    .any(|s| self.near_obstacle(s.pos));
            scale_target = links_now.flown.min(st.lookahead_bound).min(1.0);
            if compact_now {
                scale_target = self.s_min;
            }
            scale_target = scale_target.clamp(self.s_min, 1.0);
            let longest = self.formation.longest_link().max(1e-6);
            let down = law.shrink_rate / longest * dt;
            let up = law.grow_rate / longest * dt;
            let ds = (scale_target - st.scale).clamp(-down, up);
            st.scale += ds;
            st.scale_rate = ds / dt;
        } else {
            st.scale = 1.0;
            st.scale_rate = 0.0;
        }

        // --- 3. Slot, Eq. 14, 17, 18-20 ---
        // While assembling, slot k is at r_k = h_k + beta (g_k - h_k) on its line from its
        // home h_k to its start slot g_k.
        let assembling = inp.assembly.zip(self.assembly.as_ref());
        let on_line = |k: usize| {
            assembling.and_then(|(a, plan)| {
                let (h, g) = (*plan.homes.get(k)?, *plan.slots.get(k)?);
                Some((h + (g - h) * a.beta, (g - h) * a.rate))
            })
        };
        let own_line = on_line(inp.own_slot);
        let slot_pos = match own_line {
            Some((r, _)) => r,
            None => self.slot(leader_pos, inp.own_slot, st.scale, heading),
        } + inp.slot_bias;
        let off = slot_pos - leader_pos - inp.slot_bias;
        // A slot in a silent vehicle's disc waits at its edge: the vehicle goes round the
        // disc instead of pressing into the safety layer, and its lag stays small, so the
        // leader does not stop for it.
        let slot_pos = clear_of(slot_pos, inp.ghosts, self.safety.stand_off);
        let slot_vel = match own_line {
            Some((_, v)) => v,
            None => {
                leader_vel
                    + if st.scale > 0.0 {
                        off * (st.scale_rate / st.scale)
                    } else {
                        Ne::zeros()
                    }
                    + heading_rate * rot90(off)
            }
        };
        let own_rc = own.map(|o| self.comm_range(o.pos)).unwrap_or(f64::NAN);
        let Some(me) = own else {
            // Without our own state nothing can be computed: hold (the agent owns the
            // failsafe and never sends this from stale data).
            return StepOutput {
                vel_cmd: Ne::zeros(),
                slot_pos,
                leader_pos,
                heading,
                scale: st.scale,
                scale_target,
                own_rc,
                lag,
                escaping: st.escape.is_some(),
                leader_done: false,
                safety_active: false,
                pushed_m: st.push.pushed_m,
                push_hold: st.push.holding,
            };
        };
        let mut neigh: [Neighbour; 16] = [Neighbour {
            pos: Ne::zeros(),
            vel: Ne::zeros(),
            desired_offset: Ne::zeros(),
        }; 16];
        let mut nn = 0;
        let mut extra = Vec::new();
        for &(a, b) in self.formation.links() {
            let j = if a == inp.own_slot {
                b
            } else if b == inp.own_slot {
                a
            } else {
                continue;
            };
            let Some(sj) = inp.swarm.get(j).copied().flatten() else {
                continue;
            };
            let desired_offset = match (own_line, on_line(j)) {
                (Some((ri, _)), Some((rj, _))) => ri - rj,
                _ => {
                    self.formation
                        .slot_offset_ne(inp.own_slot, st.scale, heading)
                        - self.formation.slot_offset_ne(j, st.scale, heading)
                }
            };
            let nb = Neighbour {
                pos: sj.pos,
                vel: sj.vel,
                desired_offset,
            };
            if nn < neigh.len() {
                neigh[nn] = nb;
                nn += 1;
            } else {
                extra.push(nb);
            }
        }
        let mut u = consensus_input(&self.cons, me.pos, me.vel, &neigh[..nn], slot_pos, slot_vel);
        if !extra.is_empty() {
            u += consensus_input(&self.cons, me.pos, me.vel, &extra, me.pos, me.vel);
        }
        let f_att = attractive_force(&self.sapf, me.pos, slot_pos);
        let f_rep = repulsion_sum(
            &self.sapf,
            me.pos,
            me.vel,
            &self.mission.obstacles,
            slot_pos,
            cmufc,
        );
        // Eq. 20, divided by m_i; Eq. 3 saturation (item 9).
        let mut acc = (f_att + f_rep) / law.mass_kg + u;
        let cap = law.a_formation.min(law.a_max);
        if acc.norm() > cap {
            acc *= cap / acc.norm();
        }

        // --- 4. Velocity reference with anti-windup, v_max, safety layer ---
        let mut v_ref = st.v_ref.unwrap_or(me.vel) + acc * dt;
        let gap = v_ref - me.vel;
        if gap.norm() > law.windup_limit {
            v_ref = me.vel + gap * (law.windup_limit / gap.norm());
        }
        v_ref = v_ref.cap_magnitude(law.v_max);
        let mut vel_cmd = v_ref;
        let mut safety_active = false;
        if cmufc {
            // The nearest MAX_UAV_HAZARDS other vehicles in the horizon, nearest first, with
            // the accelerations the agent says last.
            let acc_of = |acc: &[Ne], k: usize| acc.get(k).copied().unwrap_or_else(Ne::zeros);
            let other = |s: Kin, acc: Ne| OtherUav {
                pos: s.pos,
                vel: s.vel,
                acc,
            };
            let members = (inp.swarm.iter().enumerate())
                .filter(|&(k, _)| k != inp.own_slot)
                .filter_map(|(k, s)| s.map(|s| other(s, acc_of(inp.swarm_acc, k))));
            let bystanders = (inp.bystanders.iter().enumerate())
                .map(|(k, &s)| other(s, acc_of(inp.bystander_acc, k)));
            let (others, no) =
                nearest_hazards(me.pos, self.safety.horizon, members.chain(bystanders));
            // Another may brake as hard as `[law]` says a vehicle can, or as we do.
            let safety = SafetyParams {
                brake: st.braking.brake,
                lag_s: st.braking.lag_s,
                other_brake: self.safety.brake.max(st.braking.brake),
                // Our answer to another's acceleration: the lag, then a stop from v_max.
                predict_s: st.braking.lag_s + law.v_max / st.braking.brake.max(0.1),
                ..self.safety
            };
            let f = filter_report(
                &safety,
                me.pos,
                me.vel,
                v_ref,
                &others[..no],
                &self.mission.obstacles,
                inp.ghosts,
            );
            vel_cmd = f.v.cap_magnitude(law.v_max);
            safety_active = (vel_cmd - v_ref).norm() > 1e-9;
            st.push
                .step(inp.dt, me.pos, slot_pos, f.uav_bound, law.safety_push_max_m);
            st.v_ref = Some(vel_cmd);
            if st.push.holding && vel_cmd.dot(&(slot_pos - me.pos)) <= 0.0 {
                // Pushed beyond the bound: hold, whatever keeps following (`crate::push`),
                // unless the command takes us back toward the slot (that is no push; held,
                // a vehicle blocked beside a neighbour that waited for it held for ever).
                // A silent vehicle's discs and the obstacles still move us: they do not
                // keep clear of us. The vehicles we hear move us only while those do, so
                // that a disc does not push us into a neighbour (then both would hold
                // there, binding each other's command for ever).
                let hold = |uavs: &[OtherUav]| {
                    let obstacles = &self.mission.obstacles;
                    filter_report(
                        &safety,
                        me.pos,
                        me.vel,
                        Ne::zeros(),
                        uavs,
                        obstacles,
                        inp.ghosts,
                    )
                    .v
                };
                vel_cmd = hold(&[]);
                if vel_cmd != Ne::zeros() {
                    vel_cmd = hold(&others[..no]);
                }
                vel_cmd = vel_cmd.cap_magnitude(law.v_max);
            }
        } else {
            st.v_ref = Some(vel_cmd);
        }
        StepOutput {
            vel_cmd,
            slot_pos,
            leader_pos,
            heading,
            scale: st.scale,
            scale_target,
            own_rc,
            lag,
            escaping: st.escape.is_some(),
            leader_done: st.escape.is_none() && st.sigma >= route.length() - 0.5,
            safety_active,
            pushed_m: st.push.pushed_m,
            push_hold: st.push.holding,
        }
    }
}

/// `p` moved radially out of every disc of `discs` widened by `margin` (metres), onto its
/// edge; unchanged outside them. Two passes settle two overlapping discs.
pub fn clear_of(mut p: Ne, discs: &[Obstacle], margin: f64) -> Ne {
    for _ in 0..2 {
        for d in discs {
            let r = d.radius + margin;
            let off = p - d.center;
            let dist = off.norm();
            if dist < r {
                let dir = if dist > 1e-9 {
                    off / dist
                } else {
                    ne(1.0, 0.0)
                };
                p = d.center + dir * r;
            }
        }
    }
    p
}

/// Whether the straight way from `a` to `b` passes within `margin` of one of the `discs`.
pub fn blocked(a: Ne, b: Ne, discs: &[Obstacle], margin: f64) -> bool {
    let ab = b - a;
    let len2 = ab.norm_squared();
    discs.iter().any(|d| {
        let f = if len2 > 1e-12 {
            ((d.center - a).dot(&ab) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (a + ab * f - d.center).norm() < d.radius + margin
    })
}

#[cfg(test)]
mod tests;
