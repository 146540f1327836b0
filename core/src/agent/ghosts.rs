//! Vehicles that went silent in the air: a daemon that died, a board that failed, a vehicle
//! out of everyone's radio range. Its FC flies on under its own failsafe, so the vehicle
//! stays a hazard to the safety layer until it is heard again or was last heard on the
//! ground (docs/algorithm.md §3.22).

use super::Agent;
use crate::braking::Braking;
use crate::geo::Ne;
use crate::gossip::SilentReport;
use crate::kin::Kin;
use crate::sapf::Obstacle;
use crate::swarm_id::SwarmId;

/// How long a silent vehicle may keep flying its last velocity before its FC's failsafe
/// brakes, s: ArduPilot's `GUID_TIMEOUT` default (3 s; PX4's `COM_OF_LOSS_T` is 1 s) and
/// 0.5 s for its last setpoint still being followed.
pub const GHOST_COAST_S: f64 = 3.5;

/// Slack on a silent vehicle's position, m: its FC's position hold drift and the two
/// vehicles' GNSS disagreement.
pub const GHOST_SLACK_M: f64 = 5.0;

/// A peer's commanded velocity counts for its ghost when heard at most this long before its
/// last position, s (both go out every peer period).
pub const CMD_FRESH_S: f64 = 1.0;

/// A vehicle last heard below this height above the mission origin is on the ground, m.
pub const GHOST_MIN_ALT_M: f64 = 2.0;

/// A vehicle whose frames stopped while it was farther from us than this fraction of the
/// usable range min(R_c,i, R_c,j) (Eq. 10) flew out of range: the silence says nothing
/// about its companion, and a capsule where it was would block its way back. Designed links
/// stay below 0.8 of the range (the formation shrinks to keep them there), and frames fade
/// out over the last tenth before it.
pub const GHOST_RANGE_FRACTION: f64 = 0.9;

/// Relayed news of a vehicle this much newer than the last frame we heard from it says
/// that it still flies, only out of our range, s: two peer periods and the relays' 0.1 s
/// rounding.
pub const FADING_NEWS_SLACK_S: f64 = 0.3;

/// A Return may set off this much later than its last news says, s: frames lost before its
/// companion died and the FC's climb to `MPC_XY_CRUISE` (5 m/s at about 3 m/s^2 loses
/// 0.8 s).
pub const RETURN_SLACK_S: f64 = 2.0;

/// The least a Return is assumed to fly, as a fraction of `MPC_XY_CRUISE`: its trajectory
/// generator's limits, and a cruise speed above `MPC_XY_VEL_MAX` clamped.
pub const RETURN_SLOW_FRACTION: f64 = 0.8;

/// Start points along a stop segment for its way home: at most this many (a forged plan's
/// 60 s timeout must not make thousands of discs).
pub const RETURN_MAX_STARTS: usize = 16;

/// A returning vehicle is kept clear of this far ahead of where it can be, s: it moves,
/// and the safety layer's discs stand still for a tick (the others' stop from their own
/// speed takes about this).
pub const RETURN_LOOKAHEAD_S: f64 = 3.0;

/// A report's return plan: (home, speed m/s, departure s).
fn return_plan((home, speed, depart_s): (Ne, f64, f64)) -> ReturnPlan {
    ReturnPlan {
        home,
        speed,
        depart_s,
    }
}

/// Peers whose reports of one silent vehicle are kept (`Agent::relayed_ghosts`).
pub const RELAYED_REPORTERS: usize = 4;

/// A peer's report of a silent vehicle is dropped when not refreshed for this long, s
/// (reports go out every 2 s; a forged one does not last).
pub const RELAYED_REPORT_TTL_S: f64 = 10.0;

/// A silent vehicle whose FC returns home: its home, the speed, and when it sets off after
/// its last frame (setpoint timeout plus the failsafe's hold), s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReturnPlan {
    /// Home, local NED, m.
    pub home: Ne,
    /// Horizontal speed, m/s.
    pub speed: f64,
    /// From its last frame to its departure, s.
    pub depart_s: f64,
}

impl ReturnPlan {
    /// The plan a peer's [`crate::gossip::SilentPlan`] gives, if it returns home and says
    /// everything needed to predict it.
    pub fn of(p: &crate::gossip::SilentPlan) -> Option<Self> {
        (p.action == Some(crate::fc_session::SilentAction::Return)).then_some(())?;
        Some(Self {
            home: p.home?,
            speed: p.return_speed?,
            depart_s: p.loss_s? + p.delay_s?,
        })
    }
}

/// Where a vehicle that stopped within `w` of the segment `a`-`b` and returns by `plan` can
/// be, `since` s after its last frame heard and `since_news` s after the last news of it
/// (relayed news may be newer: it may have lived until then), and [`RETURN_LOOKAHEAD_S`]
/// on: capsules along its way home from start points on the segment (at most w apart, at
/// most [`RETURN_MAX_STARTS`]), from the least it can have flown (set off
/// [`RETURN_SLACK_S`] after its last news, at [`RETURN_SLOW_FRACTION`] of the speed) to
/// the most (set off on time after its last frame, and the look-ahead), widened by half
/// their spacing (every start point is that close to one of them). Its stop segment counts
/// until it has surely left it. Home reached, it descends there: a disc at home. Pushes
/// the discs to `out`.
pub fn return_discs(
    (a, b, w): (Ne, Ne, f64),
    plan: &ReturnPlan,
    (since, since_news): (f64, f64),
    out: &mut Vec<Obstacle>,
) {
    let flown = |t: f64, speed: f64| speed * (t - plan.depart_s).max(0.0);
    let lo = flown(
        since_news - RETURN_SLACK_S,
        RETURN_SLOW_FRACTION * plan.speed,
    );
    let hi = flown(since + RETURN_LOOKAHEAD_S, plan.speed);
    if lo <= 0.0 {
        capsule_discs(a, b, w, out);
    }
    if hi <= 0.0 {
        return;
    }
    let len = (b - a).norm();
    let n = ((len / w.max(0.1)).ceil() as usize).clamp(1, RETURN_MAX_STARTS - 1);
    let wide = w + 0.5 * len / n as f64;
    for i in 0..=n {
        let p = a + (b - a) * (i as f64 / n as f64);
        let to_home = plan.home - p;
        let d = to_home.norm();
        let at = |s: f64| {
            if d < 1e-6 {
                p
            } else {
                p + to_home * (s.min(d) / d)
            }
        };
        capsule_discs(at(lo), at(hi), wide, out);
        if len < 1e-6 {
            break;
        }
    }
}

/// How long a silent vehicle's FC keeps flying its last setpoint, s: the setpoint timeout
/// its silent plan gave (PX4 `COM_OF_LOSS_T`, ArduPilot `GUID_TIMEOUT`) and 0.5 s for
/// the last setpoint still being followed; [`GHOST_COAST_S`] without one.
pub fn coast_s(plan: Option<&crate::gossip::SilentPlan>) -> f64 {
    plan.and_then(|p| p.loss_s)
        .map_or(GHOST_COAST_S, |l| l + 0.5)
}

/// Where a vehicle last seen at `k` can be, whatever its FC's hold failsafe does from
/// there: within `half_width` of the segment from `k.pos` to its farthest stop point.
///
/// The FC keeps flying the last velocity setpoint `cmd` (the vehicle's own
/// `POSITION_TARGET_LOCAL_NED` on the peer link) for `coast_s`, then brakes with `braking`
/// (lag, then deceleration) along it, and holds where it stops. It may also stop at once
/// (PX4 brakes after `COM_OF_LOSS_T`, a crash stops it), so the whole segment counts. On
/// the way from `k.vel` to `cmd`, at the braking deceleration, it leaves the straight
/// line by at most |cmd - v|^2 / 2a. Without a known `cmd` it is taken as `k.vel`, and the
/// unknown setpoint as any turn at that deceleration over the coast, 1/2 a coast_s^2.
/// [`GHOST_SLACK_M`] is added for its position hold and the GNSS disagreement.
pub fn ghost_segment(k: &Kin, cmd: Option<Ne>, braking: &Braking, coast_s: f64) -> (Ne, Ne, f64) {
    let a = braking.brake.max(0.1);
    let (c, turn) = match cmd {
        Some(c) => (c, (c - k.vel).norm_squared() / (2.0 * a)),
        None => (k.vel, 0.5 * a * coast_s * coast_s),
    };
    let speed = c.norm();
    let end = if speed < 1e-6 {
        k.pos
    } else {
        k.pos + c * (coast_s + braking.stop_distance(speed) / speed)
    };
    (k.pos, end, GHOST_SLACK_M + turn)
}

/// Where a vehicle last seen at `k` is `t` seconds later if its FC flies the setpoint `cmd`
/// (without one: `k.vel`), its velocity turning toward it at `a` m/s^2.
pub fn coast(k: &Kin, cmd: Option<Ne>, a: f64, t: f64) -> Kin {
    let c = cmd.unwrap_or(k.vel);
    let dv = c - k.vel;
    let t_turn = dv.norm() / a.max(0.1);
    if t <= t_turn {
        let acc = if t_turn > 0.0 { dv / t_turn } else { dv * 0.0 };
        Kin {
            pos: k.pos + k.vel * t + acc * (0.5 * t * t),
            vel: k.vel + acc * t,
        }
    } else {
        Kin {
            pos: k.pos + (k.vel + c) * (0.5 * t_turn) + c * (t - t_turn),
            vel: c,
        }
    }
}

/// The discs that cover the capsule of half-width `w` around the segment `a`-`b`, for the
/// safety layer: centres at most 2w apart, radius sqrt(2) w (a disc of radius R every D
/// covers a strip of half-width w when R^2 >= w^2 + (D/2)^2).
pub fn capsule_discs(a: Ne, b: Ne, w: f64, out: &mut Vec<Obstacle>) {
    let len = (b - a).norm();
    let n = (len / (2.0 * w)).ceil().max(0.0) as usize;
    let radius = w * std::f64::consts::SQRT_2;
    for i in 0..=n {
        let f = if n == 0 { 0.0 } else { i as f64 / n as f64 };
        out.push(Obstacle {
            center: a + (b - a) * f,
            radius,
        });
    }
}

/// A vehicle heard again or taken for silent, for the companion's notices.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GhostEvent {
    /// Silent in the air: kept clear of within `half_width` of this segment.
    Silent {
        /// The vehicle.
        id: SwarmId,
        /// Where it was last heard, and its farthest stop point, local NED, metres.
        segment: (Ne, Ne),
        /// How far from the segment it can be, metres.
        half_width: f64,
        /// Its FC's failsafe flies it home, as its silent plan said.
        returns: Option<ReturnPlan>,
    },
    /// Heard again (or known on the ground): no longer a hazard of its own.
    Heard {
        /// The vehicle.
        id: SwarmId,
    },
}

impl Agent {
    /// Rebuilds the silent vehicles' discs at `now`: every other vehicle last heard in the
    /// air of which no news, direct or relayed, has come for the lost timeout (the repair
    /// takes it for lost at the same moment), and that was either well within radio range
    /// ([`GHOST_RANGE_FRACTION`]) or heard by nobody after our last frame of it (within
    /// [`FADING_NEWS_SLACK_S`]): our news of it is the latest there is. A vehicle only out
    /// of our own range, or behind a few lost frames, is not one: the others' news of it is
    /// fresh, or was newer than ours. Between the extrapolation bound and then, the safety
    /// layer keeps clear of it as extrapolated ([`Agent::fading`]).
    pub(super) fn update_ghosts(&mut self, now: f64) {
        self.ghost_buf.clear();
        for v in 0..self.peers.len() {
            let last = self.last_state(v);
            // Its companion not heard, its FC heard (forwarded to the radio): a capsule from
            // where its FC says along its velocity for RETURN_LOOKAHEAD_S, GHOST_SLACK_M
            // wide. An obstacle, not a UAV: its FC does not keep clear of anyone.
            let fc = (v != self.own_slot && self.peer_view(v, now).is_none())
                .then(|| self.fc_view(v, now))
                .flatten();
            let own = fc.is_none()
                && v != self.own_slot
                && last.is_some_and(|s| {
                    now - s.t > self.cfg.extrapolate_max_s
                        && -s.down >= GHOST_MIN_ALT_M
                        && !self.news_fresh(v, now, true)
                        && (self.well_in_range(v, &s) || self.latest_news_ours(v, &s, now))
                });
            let report = if let Some(k) = fc {
                Some(SilentReport {
                    id: self.cfg.slots[v],
                    segment: (k.pos, k.pos + k.vel * RETURN_LOOKAHEAD_S),
                    half_width: GHOST_SLACK_M,
                    since_s: 0.0,
                    since_news_s: 0.0,
                    returns: None,
                })
            } else if own && let Some(s) = last {
                // Its last setpoint, if heard with its last position.
                let cmd = self.last_cmd(v, s.t);
                let coast = coast_s(self.peer_plan[v].as_ref());
                let (a, b, w) = ghost_segment(&s.kin, cmd, &self.law.braking, coast);
                let returns = self.peer_plan[v].as_ref().and_then(ReturnPlan::of);
                Some(SilentReport {
                    id: self.cfg.slots[v],
                    segment: (a, b),
                    half_width: w,
                    since_s: now - s.t,
                    since_news_s: now - s.t.max(self.news[v].t),
                    returns: returns.map(|r| (r.home, r.speed, r.depart_s)),
                })
            } else {
                None
            };
            // From our own evidence, or else every peer's report of it; the freshest is
            // shared on.
            let keep: Vec<SilentReport> = match report {
                Some(r) => vec![r],
                None => self.relayed_ghosts(v, now),
            };
            for r in &keep {
                let (a, b) = r.segment;
                match r.returns.map(return_plan) {
                    Some(plan) => {
                        let since = (r.since_s, r.since_news_s);
                        return_discs((a, b, r.half_width), &plan, since, &mut self.ghost_buf)
                    }
                    None => capsule_discs(a, b, r.half_width, &mut self.ghost_buf),
                }
            }
            let report = keep
                .iter()
                .min_by(|a, b| a.since_s.total_cmp(&b.since_s))
                .copied();
            match &report {
                Some(r) if !self.ghost_of[v] => self.ghost_events.push(GhostEvent::Silent {
                    id: r.id,
                    segment: r.segment,
                    half_width: r.half_width,
                    returns: r.returns.map(return_plan),
                }),
                None if self.ghost_of[v] => self.ghost_events.push(GhostEvent::Heard {
                    id: self.cfg.slots[v],
                }),
                _ => {}
            }
            self.ghost_of[v] = report.is_some();
            self.ghost_report[v] = report;
        }
    }

    /// The peers' reports of vehicle `v` as silent in the air, brought to `now`, when we
    /// have no better knowledge of it: no fresh news of it (then the reports are dropped: it
    /// is heard), and no frame of it newer than a report's ([`FADING_NEWS_SLACK_S`]). A
    /// report not refreshed for [`RELAYED_REPORT_TTL_S`] is dropped. A vehicle whose news
    /// reached us through relays only, which carry no position, is kept clear of so, from
    /// every reporter's report (a forged one cannot move a genuine one).
    fn relayed_ghosts(&mut self, v: usize, now: f64) -> Vec<SilentReport> {
        if v == self.own_slot || self.news_fresh(v, now, true) {
            self.relayed_silent[v].clear();
            return Vec::new();
        }
        self.relayed_silent[v].retain(|&(_, _, at)| now - at <= RELAYED_REPORT_TTL_S);
        let last = self.last_state(v);
        let news_age = now - self.news[v].t;
        self.relayed_silent[v]
            .iter()
            .filter_map(|&(_, r, at)| {
                let age = (now - at).max(0.0);
                let heard_at = now - (r.since_s + age);
                if last.is_some_and(|s| s.t > heard_at + FADING_NEWS_SLACK_S) {
                    return None;
                }
                Some(SilentReport {
                    since_s: r.since_s + age,
                    since_news_s: (r.since_news_s + age).min(news_age),
                    ..r
                })
            })
            .collect()
    }

    /// The silent vehicles we keep clear of, as reports for the peers
    /// ([`crate::gossip::SilentReport`]).
    pub fn silent_reports(&self) -> impl Iterator<Item = &SilentReport> {
        self.ghost_report.iter().flatten()
    }

    /// Vehicle `v` as its own FC last said (forwarded to the radio), if within the
    /// extrapolation bound, extrapolated to `now`; only while it is in the air, and only an
    /// FC track vouched for (heard where its companion said it was, while that was heard: a
    /// forged FC track cannot move or remove its capsule).
    pub(super) fn fc_view(&self, v: usize, now: f64) -> Option<Kin> {
        let s = self.peer_fc.get(v).copied().flatten()?;
        if !self.peer_fc_vouched[v] {
            return None;
        }
        let age = now - s.t;
        ((0.0..=self.cfg.extrapolate_max_s).contains(&age) && -s.down >= GHOST_MIN_ALT_M).then(
            || Kin {
                pos: s.kin.pos + s.kin.vel * age,
                vel: s.kin.vel,
            },
        )
    }

    /// The latest state heard of vehicle `v`: from its companion, or from its FC when that
    /// is newer (its companion died before its FC's frames stopped).
    fn last_state(&self, v: usize) -> Option<super::Stamped> {
        let fc = self.peer_fc[v].filter(|_| self.peer_fc_vouched[v]);
        match (self.peers[v], fc) {
            (Some(c), Some(f)) if f.t > c.t => Some(f),
            (c, f) => c.or(f),
        }
    }

    /// Vehicle `v` as the safety layer keeps clear of it while its frames have stopped but
    /// it is not yet silent (for the lost timeout): its last state flown on toward its last
    /// setpoint ([`coast`]), when it was last heard in the air and the relays have no newer
    /// news of it.
    pub(super) fn fading(&self, v: usize, now: f64) -> Option<Kin> {
        let s = self.peers.get(v).copied().flatten()?;
        let age = now - s.t;
        (age > self.cfg.extrapolate_max_s
            && -s.down >= GHOST_MIN_ALT_M
            && self.news_fresh(v, now, true)
            && self.news[v].t <= s.t + FADING_NEWS_SLACK_S)
            .then(|| coast(&s.kin, self.last_cmd(v, s.t), self.law.braking.brake, age))
    }

    /// Peer `v`'s commanded velocity, if heard at most [`CMD_FRESH_S`] before `t`.
    fn last_cmd(&self, v: usize, t: f64) -> Option<Ne> {
        self.peer_cmd[v]
            .filter(|&(_, at)| at >= t - CMD_FRESH_S)
            .map(|(c, _)| c)
    }

    /// Whether our last frame `s` of vehicle `v` is the latest news of it that anyone has:
    /// nobody relayed newer (within [`FADING_NEWS_SLACK_S`]), and we still hear another
    /// vehicle directly, so that relayed news could reach us. Cut off ourselves, we know
    /// nothing of what the others hear.
    fn latest_news_ours(&self, v: usize, s: &super::Stamped, now: f64) -> bool {
        let hears_another = self.peers.iter().enumerate().any(|(w, p)| {
            w != v
                && w != self.own_slot
                && p.is_some_and(|p| now - p.t <= self.cfg.extrapolate_max_s)
        });
        hears_another && self.news[v].t <= s.t + FADING_NEWS_SLACK_S
    }

    /// Whether peer `v`, last accepted at `s`, was then well within radio range of us
    /// ([`GHOST_RANGE_FRACTION`]); true if we had no own position then.
    pub(super) fn well_in_range(&self, v: usize, s: &super::Stamped) -> bool {
        let Some(own) = self.peer_heard_from[v] else {
            return true;
        };
        let range = self.ctx.comm_range(own).min(self.ctx.comm_range(s.kin.pos));
        (s.kin.pos - own).norm() <= GHOST_RANGE_FRACTION * range
    }

    /// The discs that cover the silent vehicles, of the latest tick ([`capsule_discs`]).
    pub fn ghosts(&self) -> &[Obstacle] {
        &self.ghost_buf
    }

    /// Vehicles taken for silent or heard again since the last call.
    pub fn take_ghost_events(&mut self) -> Vec<GhostEvent> {
        std::mem::take(&mut self.ghost_events)
    }
}
