//! The interference map a formation builds from its radios' floors (issue 15,
//! docs/algorithm.md §3.26): samples of the noise-plus-interference floor at known places,
//! from every member, and the ground sources fitted to them. This is RSS-based source
//! localisation on the paper's own channel (Eq. 5-9): each source's horizontal position and
//! power are fitted by nonlinear least squares on the floors in dB, started from the
//! configured interferers (a prior, not a requirement) and from a grid search for what the
//! sources found so far leave unexplained.
//!
//! Pure: samples in, located sources out; time is an input.

use crate::channel::{Channel, Interferer, dbm_to_mw, mw_to_dbm};
use crate::geo::Ne;
use nalgebra::{DMatrix, DVector};

/// Samples kept, thinned evenly over the flight when there are more (`RadioMap::add`).
pub const MAX_SAMPLES: usize = 240;
/// A new sample replaces a kept one of the same vehicle closer than this, metres.
pub const MIN_SEPARATION_M: f64 = 10.0;
/// Samples needed before a fit, and their least spread (the largest distance from their
/// centroid), metres: one source needs three places not on a line.
pub const MIN_SAMPLES: usize = 12;
const MIN_SPREAD_M: f64 = 50.0;
/// Most sources refined at once...
pub const MAX_SOURCES: usize = 4;
/// ... and kept, with those the samples can no longer judge.
pub const MAX_KEPT: usize = 8;
/// A source adding less than this to every sample's floor is beyond the samples' judgement,
/// and kept as it is, dB.
const SUPPORT_DB: f64 = 0.5;
/// A source some sample came within this of (m) is kept as it is once the nearest sample
/// is [`LEFT_M`] farther than the closest came.
const VISITED_M: f64 = 300.0;
const LEFT_M: f64 = 200.0;
/// Spacing of the grid searched for a new source, of the finer grid around its best cell,
/// and the grid's reach beyond the samples, metres.
const GRID_M: f64 = 100.0;
const GRID_FINE_M: f64 = 25.0;
const GRID_REACH_M: f64 = 600.0;
/// Floors above the fit by more than this bound the grid search's box, dB.
const EXCESS_DB: f64 = 1.0;
/// Two sources closer than this are one, metres.
const MERGE_M: f64 = 30.0;
/// A fitted source stays within this of the samples' centroid, metres...
const FIT_REACH_M: f64 = 2000.0;
/// ... and its power within this range, dBm.
const POWER_MIN_DBM: f64 = -20.0;
const POWER_MAX_DBM: f64 = 70.0;
/// Floor of the per-sample residual the model comparisons assume, dB: the reports' whole-dB
/// rounding, so that a near-perfect fit does not make every extra source look significant.
const RESIDUAL_FLOOR_DB: f64 = 0.3;
/// A grid search runs when a residual exceeds this, dB...
const UNEXPLAINED_DB: f64 = 3.0;
/// ... at most this often, s.
const SEARCH_EVERY_S: f64 = 6.0;
/// Bounds of the margin the law's R_c keeps (twice the fit's residual RMS), dB.
pub const MARGIN_MIN_DB: f64 = 1.0;
/// See [`MARGIN_MIN_DB`].
pub const MARGIN_MAX_DB: f64 = 10.0;

/// One vehicle's floor where it was measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FloorSample {
    /// The slot index of the vehicle that measured it.
    pub from: usize,
    /// Where, local NE metres.
    pub pos: Ne,
    /// Its noise-plus-interference floor, dBm.
    pub floor_dbm: f64,
    /// Agent time it was taken in, s.
    pub t: f64,
}

/// What the map says of the ground sources.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Fit {
    /// The located sources (powers as fitted, without the margin).
    pub sources: Vec<Interferer>,
    /// RMS of the floors' residuals against the fit, dB.
    pub rms_db: f64,
    /// Samples it was fitted to.
    pub samples: usize,
}

impl Fit {
    /// The margin the law's R_c keeps for the fit's uncertainty: twice its residual RMS,
    /// within [`MARGIN_MIN_DB`, `MARGIN_MAX_DB`], dB.
    pub fn margin_db(&self) -> f64 {
        (2.0 * self.rms_db).clamp(MARGIN_MIN_DB, MARGIN_MAX_DB)
    }

    /// The sources as the law takes them: each power raised by [`Fit::margin_db`], so that
    /// the floor it assumes is the fitted floor plus about two standard deviations.
    pub fn with_margin(&self) -> Vec<Interferer> {
        let m = self.margin_db();
        self.sources
            .iter()
            .map(|s| Interferer {
                pos: s.pos,
                power_dbm: s.power_dbm + m,
            })
            .collect()
    }
}

/// Step of the tabulated gain [`Gain`], horizontal m.
const GAIN_STEP_M: f64 = 2.0;
/// Reach of the table; beyond it the channel is evaluated directly, horizontal m.
const GAIN_TABLE_M: f64 = 4000.0;

/// g(d): the floor a 1 mW ground source adds at a UAV `d` horizontal metres from it at the
/// map's altitude (Eq. 5-8), mW, tabulated every [`GAIN_STEP_M`] and interpolated linearly,
/// with its slope dg/dd for the fit's Jacobian. Linear interpolation of the smooth g is
/// within about 3 (step / d)^2 / 8 of it relative: under 0.01 dB past 20 m.
#[derive(Debug, Clone)]
struct Gain {
    channel: Channel,
    altitude_m: f64,
    g: Vec<f64>,
}

impl Gain {
    fn new(channel: &Channel, altitude_m: f64) -> Self {
        let n = (GAIN_TABLE_M / GAIN_STEP_M) as usize;
        let g = (0..=n)
            .map(|k| channel.interference_mw(k as f64 * GAIN_STEP_M, altitude_m, 1.0))
            .collect();
        Self {
            channel: channel.clone(),
            altitude_m,
            g,
        }
    }

    /// g(d), mW per mW.
    #[inline]
    fn at(&self, d: f64) -> f64 {
        let u = d.max(0.0) / GAIN_STEP_M;
        let k = u as usize;
        match (self.g.get(k), self.g.get(k + 1)) {
            (Some(a), Some(b)) => a + (b - a) * (u - k as f64),
            _ => self.channel.interference_mw(d, self.altitude_m, 1.0),
        }
    }

    /// g(d) and dg/dd (per m); past the table, g from the channel and its slope by a
    /// central difference.
    #[inline]
    fn with_slope(&self, d: f64) -> (f64, f64) {
        let u = d.max(0.0) / GAIN_STEP_M;
        let k = u as usize;
        if k + 1 < self.g.len() {
            let (a, b) = (self.g[k], self.g[k + 1]);
            (a + (b - a) * (u - k as f64), (b - a) / GAIN_STEP_M)
        } else {
            let f = |d: f64| self.channel.interference_mw(d, self.altitude_m, 1.0);
            (f(d), (f(d + 1.0) - f(d - 1.0)) / 2.0)
        }
    }
}

/// The formation's samples and the sources fitted to them.
#[derive(Debug, Clone)]
pub struct RadioMap {
    channel: Channel,
    gain: Gain,
    samples: Vec<FloorSample>,
    /// The configured interferers: where the first fit starts.
    prior: Vec<Interferer>,
    fit: Option<Fit>,
    /// The closest any sample came to each source of `fit` (or of the prior), m.
    closest: Vec<f64>,
    last_search: f64,
}

impl RadioMap {
    /// An empty map for the mission's channel and altitude, with the configured interferers
    /// as the prior.
    pub fn new(channel: Channel, altitude_m: f64, prior: Vec<Interferer>) -> Self {
        Self {
            gain: Gain::new(&channel, altitude_m),
            channel,
            samples: Vec::new(),
            prior,
            fit: None,
            closest: Vec::new(),
            last_search: f64::NEG_INFINITY,
        }
    }

    /// Adds a sample: it replaces one of the same vehicle within [`MIN_SEPARATION_M`]; once
    /// [`MAX_SAMPLES`] are kept, the most redundant one makes room (`most_redundant`). So the map thins its whole history evenly instead of
    /// forgetting where the formation was: the samples close to a source it flew past stay.
    pub fn add(&mut self, s: FloorSample) {
        if !(s.floor_dbm.is_finite() && s.pos.x.is_finite() && s.pos.y.is_finite()) {
            return;
        }
        if let Some(k) = self
            .samples
            .iter()
            .position(|o| o.from == s.from && (o.pos - s.pos).norm() < MIN_SEPARATION_M)
        {
            self.samples.remove(k);
        } else if self.samples.len() >= MAX_SAMPLES {
            let k = self.most_redundant();
            self.samples.remove(k);
        }
        self.samples.push(s);
    }

    /// The sample to drop: the one whose neighbours along its vehicle's track (the samples
    /// are in arrival order) lie closest together without it, so that the track thins
    /// evenly; a vehicle's first sample counts three times its one gap, its newest is kept.
    fn most_redundant(&self) -> usize {
        let n = self.samples.len();
        let (mut prev, mut next) = (vec![None; n], vec![None; n]);
        let mut last: Vec<Option<usize>> = Vec::new();
        for (i, s) in self.samples.iter().enumerate() {
            if last.len() <= s.from {
                last.resize(s.from + 1, None);
            }
            if let Some(j) = last[s.from] {
                prev[i] = Some(j);
                next[j] = Some(i);
            }
            last[s.from] = Some(i);
        }
        let at = |k: usize| self.samples[k].pos;
        let mut best: Option<(f64, usize)> = None;
        for i in 0..n {
            let cost = match (prev[i], next[i]) {
                (Some(a), Some(b)) => (at(a) - at(b)).norm(),
                (None, Some(b)) => 3.0 * (at(i) - at(b)).norm(),
                _ => continue,
            };
            if best.is_none_or(|(c, _)| cost < c) {
                best = Some((cost, i));
            }
        }
        best.map_or(0, |(_, i)| i)
    }

    /// The samples kept.
    pub fn samples(&self) -> &[FloorSample] {
        &self.samples
    }

    /// The latest fit, if there was one.
    pub fn fit(&self) -> Option<&Fit> {
        self.fit.as_ref()
    }

    /// Fits the sources to the samples, from the last fit (or the prior), at agent time
    /// `now`. Returns whether the fit changed.
    pub fn refit(&mut self, now: f64) -> bool {
        let n = self.samples.len();
        if n < MIN_SAMPLES {
            return false;
        }
        let c = self.centroid();
        let spread = self
            .samples
            .iter()
            .map(|s| (s.pos - c).norm())
            .fold(0.0, f64::max);
        if spread < MIN_SPREAD_M {
            return false;
        }
        let start = match &self.fit {
            Some(f) => &f.sources,
            None => &self.prior,
        };
        // Sources the samples cannot judge are kept as they are, first in `x`: those that
        // add too little to any floor, and those the formation flew past and left (their
        // close samples are gone, and the far ones would only blur them). The others are
        // refined.
        let all = pack(start);
        let (mut x, mut active) = (Vec::new(), Vec::new());
        let (mut near, mut near_active) = (Vec::new(), Vec::new());
        for k in 0..all.len() / 3 {
            let s = &all[3 * k..3 * k + 3];
            let closest = self.closest.get(k).copied().unwrap_or(f64::INFINITY);
            let left = closest <= VISITED_M && self.nearest_sample(&all, k) > closest + LEFT_M;
            if !left && self.contribution_db(&all, k) >= SUPPORT_DB {
                active.extend_from_slice(s);
                near_active.push(closest);
            } else {
                x.extend_from_slice(s);
                near.push(closest);
            }
        }
        let first = x.len();
        x.extend(active);
        near.extend(near_active);
        let mut sse = self.refine(&mut x, first, 10);
        // Unexplained floors: look for one more source.
        let worst = self.residuals(&x).amax();
        if (x.len() - first) / 3 < MAX_SOURCES
            && x.len() / 3 < MAX_KEPT
            && worst > UNEXPLAINED_DB
            && now - self.last_search >= SEARCH_EVERY_S
        {
            self.last_search = now;
            if let Some(q) = self.search(&x) {
                let mut y = x.clone();
                y.extend_from_slice(&q);
                let sse_y = self.refine(&mut y, first, 20);
                if self.significant(sse, sse_y, 3) {
                    x = y;
                    sse = sse_y;
                    near.push(f64::INFINITY);
                }
            }
        }
        // Refined sources the samples no longer need, or that merged.
        let mut k = first / 3;
        while k < x.len() / 3 {
            let merged = (0..k).any(|j| {
                (Ne::new(x[3 * j], x[3 * j + 1]) - Ne::new(x[3 * k], x[3 * k + 1])).norm() < MERGE_M
            });
            let mut without = x.clone();
            without.drain(3 * k..3 * k + 3);
            let sse_wo = self.sse(&without);
            if merged || !self.significant(sse_wo, sse, 1) {
                x = without;
                near.remove(k);
                sse = self.refine(&mut x, first, 10);
            } else {
                k += 1;
            }
        }
        for (k, c) in near.iter_mut().enumerate() {
            *c = c.min(self.nearest_sample(&x, k));
        }
        self.closest = near;
        let dof = n.saturating_sub(x.len() - first).max(1);
        let fit = Fit {
            sources: unpack(&x),
            rms_db: (sse / dof as f64).sqrt(),
            samples: n,
        };
        let changed = self.fit.as_ref() != Some(&fit);
        self.fit = Some(fit);
        changed
    }

    fn centroid(&self) -> Ne {
        let n = self.samples.len().max(1) as f64;
        self.samples.iter().fold(Ne::zeros(), |a, s| a + s.pos) / n
    }

    /// Whether going from `sse_a` to `sse_b` with `extra` more parameters is worth them
    /// (the Bayesian information criterion, with the residual floor).
    fn significant(&self, sse_a: f64, sse_b: f64, extra: usize) -> bool {
        let n = self.samples.len() as f64;
        let floor = n * RESIDUAL_FLOOR_DB * RESIDUAL_FLOOR_DB;
        n * (sse_a.max(floor) / sse_b.max(floor)).ln() > extra as f64 * n.ln()
    }

    /// Floor the sources `x` (packed) give at `p`, mW.
    fn model_mw(&self, x: &[(Ne, f64)], p: Ne) -> f64 {
        self.channel.noise_mw() + self.sources_mw(x, p)
    }

    /// What the sources `x` ([`linear`]) add to the floor at `p`, mW.
    fn sources_mw(&self, x: &[(Ne, f64)], p: Ne) -> f64 {
        x.iter()
            .map(|&(q, mw)| self.gain.at((p - q).norm()) * mw)
            .sum()
    }

    /// Residuals of the samples' floors against the sources `x`, dB.
    fn residuals(&self, x: &[f64]) -> DVector<f64> {
        self.residuals_over(None, x)
    }

    /// Residuals of the samples' floors against the sources `x` on top of `base` (a floor
    /// per sample, mW; the noise when None), dB.
    fn residuals_over(&self, base: Option<&[f64]>, x: &[f64]) -> DVector<f64> {
        let x = linear(x);
        let noise = self.channel.noise_mw();
        DVector::from_iterator(
            self.samples.len(),
            self.samples.iter().enumerate().map(|(i, s)| {
                let b = base.map_or(noise, |b| b[i]);
                mw_to_dbm(b + self.sources_mw(&x, s.pos)) - s.floor_dbm
            }),
        )
    }

    /// Distance from source `k` of `x` to the nearest sample, horizontal m.
    fn nearest_sample(&self, x: &[f64], k: usize) -> f64 {
        let q = Ne::new(x[3 * k], x[3 * k + 1]);
        self.samples
            .iter()
            .map(|s| (s.pos - q).norm())
            .fold(f64::INFINITY, f64::min)
    }

    /// How much source `k` of `x` adds to the floor at the sample where it adds most, dB.
    fn contribution_db(&self, x: &[f64], k: usize) -> f64 {
        let mut without = x.to_vec();
        without.drain(3 * k..3 * k + 3);
        let (with, without) = (linear(x), linear(&without));
        self.samples
            .iter()
            .map(|s| {
                mw_to_dbm(self.model_mw(&with, s.pos)) - mw_to_dbm(self.model_mw(&without, s.pos))
            })
            .fold(0.0, f64::max)
    }

    fn sse(&self, x: &[f64]) -> f64 {
        self.residuals(x).norm_squared()
    }

    /// Keeps each source within reach of the samples and its power in range.
    fn clamp(&self, x: &mut [f64]) {
        let c = self.centroid();
        for s in x.chunks_exact_mut(3) {
            let d = Ne::new(s[0], s[1]) - c;
            if d.norm() > FIT_REACH_M {
                let p = c + d * (FIT_REACH_M / d.norm());
                (s[0], s[1]) = (p.x, p.y);
            }
            s[2] = s[2].clamp(POWER_MIN_DBM, POWER_MAX_DBM);
        }
    }

    /// Levenberg-Marquardt on the packed sources `x` (north, east m; power dBm each) from
    /// index `first` on (those before stay, folded into a fixed floor per sample), at most
    /// `iters` steps, with the Jacobian in closed form from the tabulated gain
    /// ([`Gain::with_slope`]). Returns the final SSE, dB^2.
    fn refine(&self, x: &mut Vec<f64>, first: usize, iters: usize) -> f64 {
        let fixed = linear(&x[..first]);
        let base: Vec<f64> = self
            .samples
            .iter()
            .map(|s| self.model_mw(&fixed, s.pos))
            .collect();
        let resid = |act: &[f64]| self.residuals_over(Some(&base), act);
        let mut r = resid(&x[first..]);
        let mut sse = r.norm_squared();
        let k = x.len() - first;
        if k == 0 {
            return sse;
        }
        let n = r.len();
        let mut lambda = 1e-2;
        let db_per_ln = 10.0 / std::f64::consts::LN_10;
        for _ in 0..iters {
            // r_i = 10 log10(b_i + sum_j g(d_ij) P_j) - f_i, with P_j = 10^(p_j / 10):
            // dr_i/dp_j = g P_j / T_i; dr_i/d(n_j, e_j) = (10 / ln 10) P_j g'(d_ij) u_ij / T_i,
            // u_ij the unit vector from sample i to source j.
            let mut j = DMatrix::zeros(n, k);
            let act = &x[first..];
            for (i, (s, b)) in self.samples.iter().zip(&base).enumerate() {
                let mut total = *b;
                for (c, q) in act.chunks_exact(3).enumerate() {
                    let off = Ne::new(q[0], q[1]) - s.pos;
                    let d = off.norm();
                    let (g, dg) = self.gain.with_slope(d);
                    let p = dbm_to_mw(q[2]);
                    total += g * p;
                    let u = if d > 1e-6 { off / d } else { Ne::zeros() };
                    j[(i, 3 * c)] = db_per_ln * p * dg * u.x;
                    j[(i, 3 * c + 1)] = db_per_ln * p * dg * u.y;
                    j[(i, 3 * c + 2)] = g * p;
                }
                for c in 0..k {
                    j[(i, c)] /= total;
                }
            }
            let jtj = j.transpose() * &j;
            let g = j.transpose() * &r;
            let mut improved = false;
            for _ in 0..8 {
                let mut a = jtj.clone();
                for i in 0..k {
                    a[(i, i)] += lambda * jtj[(i, i)].max(1e-9);
                }
                let Some(ch) = a.cholesky() else {
                    lambda *= 10.0;
                    continue;
                };
                let step = ch.solve(&(-&g));
                let mut y = x.clone();
                for (a, b) in y[first..].iter_mut().zip(step.iter()) {
                    *a += b;
                }
                self.clamp(&mut y[first..]);
                let ry = resid(&y[first..]);
                let sse_y = ry.norm_squared();
                if sse_y < sse {
                    let gain = sse - sse_y;
                    *x = y;
                    r = ry;
                    sse = sse_y;
                    lambda = (lambda / 3.0).max(1e-7);
                    improved = gain > 1e-6 * sse.max(1e-9);
                    break;
                }
                lambda *= 4.0;
            }
            if !improved {
                break;
            }
        }
        sse
    }

    /// The grid point (and its power) where one more source best explains what the
    /// sources `x` leave of the floors: a least-squares fit of the excess in linear power,
    /// relative to each floor (close to a fit in dB), which has a closed form per point.
    fn search(&self, x: &[f64]) -> Option<[f64; 3]> {
        let lin = linear(x);
        let floors: Vec<(Ne, f64, f64)> = self
            .samples
            .iter()
            .map(|s| {
                let f = dbm_to_mw(s.floor_dbm);
                (s.pos, f, (f - self.model_mw(&lin, s.pos)).max(0.0))
            })
            .collect();
        // The box: around the samples the sources leave more than [`EXCESS_DB`] unexplained
        // (all of them when none is), [`GRID_REACH_M`] beyond them.
        let excess = |f: f64, e: f64| mw_to_dbm(f) - mw_to_dbm((f - e).max(1e-30)) > EXCESS_DB;
        let any = floors.iter().any(|&(_, f, e)| excess(f, e));
        let (mut lo, mut hi) = (Ne::repeat(f64::INFINITY), Ne::repeat(f64::NEG_INFINITY));
        for &(p, f, e) in &floors {
            if any && !excess(f, e) {
                continue;
            }
            lo = lo.inf(&p);
            hi = hi.sup(&p);
        }
        lo -= Ne::repeat(GRID_REACH_M);
        hi += Ne::repeat(GRID_REACH_M);
        let existing: Vec<Ne> = x.chunks_exact(3).map(|s| Ne::new(s[0], s[1])).collect();
        // Per sample: 1 / floor, and the excess relative to the floor.
        let relative: Vec<(Ne, f64, f64)> = floors
            .iter()
            .map(|&(p, f, e)| (p, 1.0 / f, e / f))
            .collect();
        // The gain of a source at `q` (the fall of the squared relative residual, a^2 / b at
        // the best power a / b), with that power in dBm.
        let score = |q: Ne| -> Option<(f64, [f64; 3])> {
            if existing.iter().any(|e| (e - q).norm() < MERGE_M) {
                return None;
            }
            let (mut a, mut b) = (0.0, 0.0);
            for &(p, inv_f, rel_e) in &relative {
                let g = self.gain.at((p - q).norm()) * inv_f;
                a += g * rel_e;
                b += g * g;
            }
            (a > 0.0 && b > 0.0).then(|| {
                let p = mw_to_dbm(a / b).clamp(POWER_MIN_DBM, POWER_MAX_DBM);
                (a * a / b, [q.x, q.y, p])
            })
        };
        let better = |best: Option<(f64, [f64; 3])>, c: Option<(f64, [f64; 3])>| match (best, c) {
            (Some(b), Some(c)) if c.0 > b.0 => Some(c),
            (None, c) => c,
            (b, _) => b,
        };
        // Coarse, then fine around the best coarse cell.
        let mut best = None;
        let (rows, cols) = (
            ((hi.x - lo.x) / GRID_M).ceil() as usize,
            ((hi.y - lo.y) / GRID_M).ceil() as usize,
        );
        for i in 0..=rows {
            for j in 0..=cols {
                best = better(
                    best,
                    score(lo + Ne::new(i as f64 * GRID_M, j as f64 * GRID_M)),
                );
            }
        }
        let (_, [n, e, _]) = best?;
        let steps = (GRID_M / GRID_FINE_M).round() as i32;
        for i in -steps..=steps {
            for j in -steps..=steps {
                let q = Ne::new(n, e) + Ne::new(f64::from(i), f64::from(j)) * GRID_FINE_M;
                best = better(best, score(q));
            }
        }
        best.map(|(_, q)| q)
    }
}

/// The packed sources `x` as (position, power mW).
fn linear(x: &[f64]) -> Vec<(Ne, f64)> {
    x.chunks_exact(3)
        .map(|s| (Ne::new(s[0], s[1]), dbm_to_mw(s[2])))
        .collect()
}

fn pack(s: &[Interferer]) -> Vec<f64> {
    s.iter()
        .flat_map(|i| [i.pos.x, i.pos.y, i.power_dbm])
        .collect()
}

fn unpack(x: &[f64]) -> Vec<Interferer> {
    x.chunks_exact(3)
        .map(|s| Interferer {
            pos: Ne::new(s[0], s[1]),
            power_dbm: s[2],
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::ChannelParams;

    /// Floors along five parallel tracks 100 m apart, as a V formation flies them, from
    /// `sources`, with `noise(i)` dB added to sample i, rounded to whole dB.
    fn flown(
        map: &mut RadioMap,
        sources: &[Interferer],
        until_east: f64,
        noise: impl Fn(usize) -> f64,
    ) {
        let ch = Channel::new(&ChannelParams::default());
        let mw: Vec<_> = sources
            .iter()
            .map(|s| (s.pos, dbm_to_mw(s.power_dbm)))
            .collect();
        let mut i = 0;
        let mut east = 0.0;
        while east <= until_east {
            for v in 0..5 {
                let p = Ne::new(
                    -200.0 + 100.0 * v as f64,
                    east - 50.0 * (v as f64 - 2.0).abs(),
                );
                let floor = ch.noise_mw()
                    + mw.iter()
                        .map(|&(q, w)| ch.interference_mw((p - q).norm(), 100.0, w))
                        .sum::<f64>();
                map.add(FloorSample {
                    from: v,
                    pos: p,
                    floor_dbm: (mw_to_dbm(floor) + noise(i)).round(),
                    t: east / 10.0,
                });
                i += 1;
            }
            east += 10.0;
        }
    }

    fn map(prior: Vec<Interferer>) -> RadioMap {
        RadioMap::new(Channel::new(&ChannelParams::default()), 100.0, prior)
    }

    #[test]
    fn the_tabulated_gain_and_its_slope_follow_the_channel() {
        let ch = Channel::new(&ChannelParams::default());
        let g = Gain::new(&ch, 100.0);
        for d in [0.0, 0.7, 13.0, 99.9, 250.3, 1234.5, 3999.0, 4500.0] {
            let exact = ch.interference_mw(d, 100.0, 1.0);
            let db = mw_to_dbm(g.at(d)) - mw_to_dbm(exact);
            assert!(db.abs() < 0.01, "g({d}) off by {db} dB");
            assert_eq!(g.at(d), g.with_slope(d).0);
            // The slope against a central difference of the channel, over 2 m.
            let fd = (ch.interference_mw(d + 1.0, 100.0, 1.0)
                - ch.interference_mw((d - 1.0).max(0.0), 100.0, 1.0))
                / (d + 1.0 - (d - 1.0).max(0.0));
            let slope = g.with_slope(d).1;
            assert!(
                // Within 2 %, or 0.1 % of g per metre where g is flat (overhead).
                (slope - fd).abs() <= 0.02 * fd.abs() + 1e-3 * exact,
                "g'({d}) = {slope}, difference {fd}"
            );
        }
    }

    fn fit_while_flying(m: &mut RadioMap, truth: &[Interferer], until_east: f64) {
        let mut east = 100.0;
        while east <= until_east {
            let mut fresh = map(m.prior.clone());
            flown(&mut fresh, truth, east, |i| {
                ((i * 7919) % 13) as f64 / 6.0 - 1.0
            });
            fresh.fit = m.fit.clone();
            fresh.last_search = m.last_search;
            fresh.refit(east / 10.0);
            *m = fresh;
            east += 20.0;
        }
    }

    #[test]
    fn one_unknown_source_is_located_from_the_formation_passing_it() {
        let truth = [Interferer {
            pos: Ne::new(-100.0, 550.0),
            power_dbm: 23.0,
        }];
        let mut m = map(Vec::new());
        fit_while_flying(&mut m, &truth, 400.0);
        let f = m.fit().expect("a fit");
        assert_eq!(f.sources.len(), 1, "{f:?}");
        let s = f.sources[0];
        assert!((s.pos - truth[0].pos).norm() < 40.0, "{f:?}");
        assert!((s.power_dbm - 23.0).abs() < 2.0, "{f:?}");
        assert!(f.rms_db < 1.2, "{f:?}");
    }

    #[test]
    fn a_configured_source_at_the_wrong_power_is_corrected() {
        let truth = [Interferer {
            pos: Ne::new(100.0, 700.0),
            power_dbm: 32.0,
        }];
        let prior = vec![Interferer {
            pos: Ne::new(100.0, 700.0),
            power_dbm: 26.0,
        }];
        let mut m = map(prior);
        fit_while_flying(&mut m, &truth, 300.0);
        let f = m.fit().expect("a fit");
        assert_eq!(f.sources.len(), 1, "{f:?}");
        assert!((f.sources[0].power_dbm - 32.0).abs() < 1.5, "{f:?}");
    }

    #[test]
    fn two_sources_are_told_apart_and_none_is_invented() {
        let truth = [
            Interferer {
                pos: Ne::new(-100.0, 550.0),
                power_dbm: 23.0,
            },
            Interferer {
                pos: Ne::new(100.0, 1100.0),
                power_dbm: 26.0,
            },
        ];
        let mut m = map(Vec::new());
        fit_while_flying(&mut m, &truth, 1000.0);
        let f = m.fit().expect("a fit");
        assert_eq!(f.sources.len(), 2, "{f:?}");
        for t in &truth {
            let near = f
                .sources
                .iter()
                .map(|s| (s.pos - t.pos).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(near < 60.0, "{t:?} in {f:?}");
        }
        // No source at all: the floor is the noise, and nothing is fitted.
        let mut quiet = map(Vec::new());
        fit_while_flying(&mut quiet, &[], 600.0);
        assert!(quiet.fit().expect("a fit").sources.is_empty());
    }

    #[test]
    fn the_margin_raises_every_power_by_twice_the_rms_within_bounds() {
        let f = Fit {
            sources: vec![Interferer {
                pos: Ne::zeros(),
                power_dbm: 20.0,
            }],
            rms_db: 2.0,
            samples: 50,
        };
        assert_eq!(f.with_margin()[0].power_dbm, 24.0);
        let tight = Fit {
            rms_db: 0.1,
            ..f.clone()
        };
        assert_eq!(tight.margin_db(), MARGIN_MIN_DB);
        let loose = Fit { rms_db: 30.0, ..f };
        assert_eq!(loose.margin_db(), MARGIN_MAX_DB);
    }

    #[test]
    fn bad_samples_are_dropped_and_the_store_is_bounded() {
        let mut m = map(Vec::new());
        m.add(FloorSample {
            from: 0,
            pos: Ne::zeros(),
            floor_dbm: f64::NAN,
            t: 0.0,
        });
        assert!(m.samples().is_empty());
        for i in 0..(2 * MAX_SAMPLES) {
            m.add(FloorSample {
                from: i % 5,
                pos: Ne::new(0.0, 20.0 * i as f64),
                floor_dbm: -90.0,
                t: i as f64,
            });
        }
        assert_eq!(m.samples().len(), MAX_SAMPLES);
        // Thinned over the whole track, not cut to its newest half: the newest stays, and
        // some of the first half do.
        assert!(
            m.samples()
                .iter()
                .any(|s| s.t == (2 * MAX_SAMPLES - 1) as f64)
        );
        let early = m
            .samples()
            .iter()
            .filter(|s| s.t < MAX_SAMPLES as f64)
            .count();
        assert!(early > MAX_SAMPLES / 4, "{early}");
        // Hovering: one vehicle's samples in one place replace each other.
        let mut h = map(Vec::new());
        for i in 0..50 {
            h.add(FloorSample {
                from: 1,
                pos: Ne::new(0.1 * i as f64, 0.0),
                floor_dbm: -90.0,
                t: i as f64,
            });
        }
        assert_eq!(h.samples().len(), 1);
    }
}
