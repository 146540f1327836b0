//! How the formation fits its links (§3.14), the leader's limits from the links' stretch
//! and the route's turns (§3.13), the start slots the assembly flies to (§3.23), and the R_c
//! the fits take (Eq. 10, from the mission's interferers or the located ones).

use super::{LEADER_DECEL, LawContext, TURN_STEP_M};
use crate::channel::{Interferer, InterfererMw};
use crate::geo::Ne;
use crate::planner::Route;

/// How the designed links fit their ranges (§3.14).
#[derive(Debug, Clone, Copy)]
pub(super) struct LinkFit {
    /// Largest scale at which every designed link, at its designed length, is within
    /// `scale_margin` of min(R_c,a, R_c,b).
    pub(super) design: f64,
    /// The same with each link's length as flown: its excess over the designed length at
    /// the current scale (a vehicle behind its slot) is taken off the range first, for
    /// the links still within their range.
    pub(super) flown: f64,
    /// Largest |p_a - p_b| / min(R_c,a, R_c,b).
    pub(super) stretch: f64,
}

impl LinkFit {
    /// No link known (the baseline, which keeps s = 1).
    pub(super) const UNCONSTRAINED: Self = Self {
        design: f64::INFINITY,
        flown: f64::INFINITY,
        stretch: 0.0,
    };
}

impl LawContext {
    /// The same context with R_c taken from `sources` instead of the mission's
    /// interferers (the located ones, `radiomap`); the route stays as planned.
    pub fn with_interferers(&self, sources: &[Interferer]) -> Self {
        Self {
            interferers: sources.iter().map(InterfererMw::from).collect(),
            ..self.clone()
        }
    }

    /// R_c (Eq. 10) at `p` at the mission altitude, metres.
    pub fn comm_range(&self, p: Ne) -> f64 {
        if self.interferers.is_empty() {
            // Noise-limited: the same everywhere (what Eq. 10 gives with no sources).
            return self.channel.comm_range_for(0.0);
        }
        self.channel
            .comm_range(p, self.mission.altitude_m, &self.interferers)
    }

    /// Each slot at the start of the route, at scale 1, local NE metres.
    pub fn start_slots(&self) -> Vec<Ne> {
        let h = self.heading_at(&self.route, 0.0, 1.0);
        let lp = self.route.point_at(0.0);
        (0..self.formation.len())
            .map(|k| self.slot(lp, k, 1.0, h))
            .collect()
    }

    /// How the designed links whose ends are both below `n` and known (`pos(k)` is None for
    /// unknown) fit their ranges, with the formation at `scale`.
    pub(super) fn link_fit(
        &self,
        n: usize,
        scale: f64,
        pos: impl Fn(usize) -> Option<Ne>,
    ) -> LinkFit {
        let mut rc = [f64::NAN; 64];
        let mut rc_vec = Vec::new();
        let rcs: &mut [f64] = if n <= rc.len() {
            &mut rc[..n]
        } else {
            rc_vec.resize(n, f64::NAN);
            &mut rc_vec
        };
        let margin = self.mission.law.scale_margin;
        let mut fit = LinkFit::UNCONSTRAINED;
        for (&(a, b), &len) in self
            .formation
            .links()
            .iter()
            .zip(self.formation.link_lengths())
        {
            if a >= n || b >= n {
                continue;
            }
            let (Some(pa), Some(pb)) = (pos(a), pos(b)) else {
                continue;
            };
            if rcs[a].is_nan() {
                rcs[a] = self.comm_range(pa);
            }
            if rcs[b].is_nan() {
                rcs[b] = self.comm_range(pb);
            }
            let (rc, len) = (rcs[a].min(rcs[b]).max(1e-9), len.max(1e-9));
            let d = (pa - pb).norm();
            // A link already beyond its range (a vehicle leaving, or lost) is not helped
            // by a smaller formation: only a link still up counts its excess.
            let excess = if d <= rc {
                (d - scale * len).max(0.0)
            } else {
                0.0
            };
            fit.design = fit.design.min(margin * rc / len);
            fit.flown = fit.flown.min((margin * rc - excess) / len);
            fit.stretch = fit.stretch.max(d / rc);
        }
        fit
    }

    /// Fastest leader speed at progress `s` from which it can brake at `LEADER_DECEL` to
    /// each turn ahead's own limit, m/s. A turn at `s'` rotates the formation by
    /// kappa = |d heading / d sigma| (rad/m); a slot r from the leader then accelerates at
    /// about v^2 kappa (1 + kappa r), which `[law] turn_accel` bounds (§3.13).
    pub(super) fn turn_speed(&self, route: &Route, s: f64, scale: f64) -> f64 {
        let a = self.mission.law.turn_accel;
        let cruise = self.mission.law.cruise_speed;
        let r = self.formation.radius() * scale;
        let reach = cruise * cruise / (2.0 * LEADER_DECEL);
        let steps = (reach / TURN_STEP_M).ceil() as usize;
        let mut limit = f64::INFINITY;
        let mut h0 = self.heading_at(route, s, scale);
        for j in 0..=steps {
            let d = j as f64 * TURN_STEP_M;
            let h1 = self.heading_at(route, s + d + TURN_STEP_M, scale);
            let dh = (h1 - h0 + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            h0 = h1;
            let kappa = dh.abs() / TURN_STEP_M;
            if kappa < 1e-6 {
                continue;
            }
            let v_turn_sq = a / (kappa * (1.0 + kappa * r));
            limit = limit.min((v_turn_sq + 2.0 * LEADER_DECEL * d).sqrt());
        }
        limit
    }
}
