//! The review grid and the metrics: every vehicle sampled on one 20 Hz clock.

use super::*;
use cmufc_core::swarm_id::{self, SwarmId};

/// The formation on the common grid, `[step * n + vehicle]`.
pub(super) struct Grid {
    pub(super) n: usize,
    pub(super) t: Vec<f64>,
    pub(super) pos: Vec<Ne>,
    pub(super) speed: Vec<f64>,
    /// R_c the metrics use, m: the simulated world's (`world.json`) when there is one, else
    /// the law's own (`RC`) for a vehicle that sensed the interference, else the mission's
    /// model at the logged position.
    pub(super) rc: Vec<f64>,
    /// The law's own R_c (`RC`, the latest at or before the step; NaN before the first), m.
    pub(super) rc_law: Vec<f64>,
    /// Which of them `rc` is.
    pub(super) rc_source: RcSource,
    /// The slot each vehicle holds (its `ASSIGNED` decisions; its designed slot before
    /// the first), [`NO_SLOT`] for one that holds none: not in the formation, or gone (its
    /// log has ended, and its position, speed and R_c are NaN).
    pub(super) slot: Vec<u16>,
}

/// [`Grid::slot`] of a vehicle that holds no slot.
pub(super) const NO_SLOT: u16 = u16::MAX;

/// A vehicle leaves the grid this long after its last own-FC fix, µs (a fix period of the
/// slowest stream, 4 Hz): its log ended (it was lost, or its logging stopped), and the
/// others fly on without it. Held longer, where it was would stand in the others' way.
const GONE_AFTER_US: i64 = 250_000;

/// Where the review's R_c comes from (`Grid::rc`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum RcSource {
    /// The mission's channel model and configured interferers.
    Model,
    /// The simulated world (`world.json` beside the logs).
    World,
    /// Each sensing vehicle's own logged R_c (the others: the model).
    Sensed,
}

impl Grid {
    pub(super) fn steps(&self) -> usize {
        self.t.len()
    }
    pub(super) fn at(&self, s: usize, k: usize) -> usize {
        s * self.n + k
    }
    /// Whether vehicle `k`'s log has ended by step `s`.
    pub(super) fn gone(&self, s: usize, k: usize) -> bool {
        self.pos[self.at(s, k)].x.is_nan()
    }
    /// The vehicles of step `s` by slot, of `slots` slots: the first vehicle (in order)
    /// that holds it.
    pub(super) fn occupants(&self, s: usize, slots: usize) -> Vec<Option<usize>> {
        let mut occ = vec![None; slots];
        for k in 0..self.n {
            if let Some(o) = occ.get_mut(usize::from(self.slot[self.at(s, k)])) {
                o.get_or_insert(k);
            }
        }
        occ
    }
    /// The ends of each of `links` (slot pairs) at step `s`, as vehicle indices: None
    /// while a slot is vacant.
    pub(super) fn link_ends(
        &self,
        s: usize,
        slots: usize,
        links: &[(usize, usize)],
    ) -> Vec<Option<(usize, usize)>> {
        let occ = self.occupants(s, slots);
        (links.iter())
            .map(|&(a, b)| {
                Some((
                    occ.get(a).copied().flatten()?,
                    occ.get(b).copied().flatten()?,
                ))
            })
            .collect()
    }
}

/// What happened when: an instant, or an interval with `end`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(super) enum Kind {
    Ready,
    Status,
    FcStatus,
    Repair,
    Escape,
    Safety,
    Stale,
    Fence,
}

impl Kind {
    pub(super) fn label(self) -> &'static str {
        match self {
            Kind::Ready => "ready",
            Kind::Status => "status",
            Kind::FcStatus => "FC status",
            Kind::Repair => "repair",
            Kind::Escape => "escape",
            Kind::Safety => "safety layer",
            Kind::Stale => "no own state",
            Kind::Fence => "mission fence",
        }
    }
}

#[derive(Debug, Clone)]
pub(super) struct Event {
    pub(super) t: f64,
    pub(super) end: Option<f64>,
    pub(super) id: SwarmId,
    pub(super) kind: Kind,
    pub(super) what: String,
}

/// Everything the outputs are made of.
pub(super) struct Review {
    pub(super) name: String,
    pub(super) mission: Mission,
    pub(super) ctx: LawContext,
    pub(super) vehicles: Vec<Vehicle>,
    pub(super) zero_us: u64,
    pub(super) grid: Grid,
    /// Designed links, as slot pairs; their ends at a step are [`Grid::link_ends`].
    pub(super) links: Vec<(usize, usize)>,
    /// Slots of the formation.
    pub(super) slots: usize,
    /// The vehicle pairs each designed link joined, in the order they first did (a repair
    /// puts other vehicles at its ends).
    pub(super) link_pairs: Vec<Vec<(usize, usize)>>,
    pub(super) link_len: Vec<Vec<f64>>,
    pub(super) link_range: Vec<Vec<f64>>,
    pub(super) lambda2: Vec<f64>,
    pub(super) max_speed: Vec<f64>,
    pub(super) events: Vec<Event>,
    /// Grid steps of the R_c circles on the map: start, smallest R_c, end.
    pub(super) circle_steps: [usize; 3],
    /// The simulated world's interferers (`world.json`), if known.
    pub(super) true_sources: Option<Vec<cmufc_core::channel::Interferer>>,
    pub(super) summary: Summary,
}

impl Review {
    pub(super) fn secs(&self, t_us: u64) -> f64 {
        (t_us as i64 - self.zero_us as i64) as f64 / 1e6
    }
}

/// Runs of ticks where `on` holds, merged across gaps up to [`MERGE_GAP_US`]:
/// (first tick, last tick, ticks on).
pub(super) fn runs(ticks: &[Tick], on: impl Fn(&Tick) -> bool) -> Vec<(u64, u64, usize)> {
    let mut out: Vec<(u64, u64, usize)> = Vec::new();
    for t in ticks.iter().filter(|t| on(t)) {
        match out.last_mut() {
            Some(r) if t.t_us.saturating_sub(r.1) <= MERGE_GAP_US => {
                r.1 = t.t_us;
                r.2 += 1;
            }
            _ => out.push((t.t_us, t.t_us, 1)),
        }
    }
    out
}

pub(super) fn events_of(v: &Vehicle, secs: impl Fn(u64) -> f64) -> Vec<Event> {
    let mut ev = Vec::new();
    let mut last_ready = None;
    for &(t, r) in &v.ready {
        if last_ready != Some(r) {
            let what = if r { "ready" } else { "not ready" };
            ev.push(Event {
                t: secs(t),
                end: None,
                id: v.id,
                kind: Kind::Ready,
                what: what.into(),
            });
            last_ready = Some(r);
        }
    }
    for s in &v.texts {
        let repair = !s.from_fc && s.text.to_lowercase().contains("repair");
        let kind = match (s.from_fc, repair) {
            (true, _) => Kind::FcStatus,
            (false, true) => Kind::Repair,
            (false, false) => Kind::Status,
        };
        ev.push(Event {
            t: secs(s.t_us),
            end: None,
            id: v.id,
            kind,
            what: format!("[{}] {}", s.severity, s.text),
        });
    }
    // Breaches: from each FENCE 1 to the next FENCE 0 (or the end of the log).
    let mut since = None;
    for &(t, on) in &v.fence {
        match (on, since) {
            (true, None) => since = Some(t),
            (false, Some(a)) => {
                let (ta, tb) = (secs(a), secs(t));
                ev.push(Event {
                    t: ta,
                    end: Some(tb),
                    id: v.id,
                    kind: Kind::Fence,
                    what: format!("outside the mission fence for {:.1} s", tb - ta),
                });
                since = None;
            }
            _ => {}
        }
    }
    if let Some(a) = since {
        let end = v.ticks.last().map_or(a, |t| t.t_us.max(a));
        ev.push(Event {
            t: secs(a),
            end: Some(secs(end)),
            id: v.id,
            kind: Kind::Fence,
            what: "outside the mission fence to the end of the log".into(),
        });
    }
    type On = fn(&Tick) -> bool;
    let kinds: [(Kind, On, &str); 4] = [
        (Kind::Escape, |t| t.escape, "escaping interference"),
        (
            Kind::Safety,
            |t| t.safety,
            "safety layer changed the command",
        ),
        (Kind::Stale, |t| !t.ok, "no fresh own position, no setpoint"),
        (
            Kind::Fence,
            |t| t.fence,
            "the mission fence changed the command",
        ),
    ];
    for (kind, on, what) in kinds {
        for (a, b, n) in runs(&v.ticks, on) {
            let (ta, tb) = (secs(a), secs(b));
            ev.push(Event {
                t: ta,
                end: Some(tb),
                id: v.id,
                kind,
                what: format!("{what}: {n} ticks over {:.1} s", tb - ta),
            });
        }
    }
    ev
}

/// Builds the grid, computes every metric and collects the events.
pub(super) fn analyse(
    mut vehicles: Vec<Vehicle>,
    name: String,
    started: Instant,
    world: Option<&cmufc_sitl::world::World>,
) -> Result<Review> {
    let mission = vehicles[0].side.mission.clone();
    let slots = vehicles[0].side.slots.clone();
    for v in &vehicles[1..] {
        if v.side.mission != mission || v.side.slots != slots {
            eprintln!(
                "warning: {} has another mission or formation than {}; reviewing with the first",
                v.name(),
                vehicles[0].name()
            );
        }
    }
    for v in &vehicles {
        if v.fixes.is_empty() {
            bail!(
                "{}: no GLOBAL_POSITION_INT from vehicle {}'s own FC (component 1)",
                v.name(),
                v.id
            );
        }
        for p in v.parts.iter().filter(|p| p.stats.skipped_bytes > 0) {
            eprintln!(
                "warning: {}: {} bytes could not be decoded and were skipped",
                p.path.display(),
                p.stats.skipped_bytes
            );
        }
    }
    // Slot order, then any vehicle the formation does not list.
    let rank = |id: SwarmId| {
        slots
            .iter()
            .position(|&s| s == id)
            .unwrap_or(swarm_id::TABLE + id.index())
    };
    vehicles.sort_by_key(|v| rank(v.id));
    let missing: Vec<String> = (slots.iter())
        .filter(|&&s| !vehicles.iter().any(|v| v.id == s))
        .map(|s| s.to_string())
        .collect();
    if !missing.is_empty() {
        eprintln!(
            "warning: no log for vehicle(s) {}: the metrics cover the {} vehicles given",
            missing.join(", "),
            vehicles.len()
        );
    }
    let ctx = LawContext::new(&mission).context("the sidecar's mission")?;
    let n = vehicles.len();
    let index_of = |slot: usize| {
        let id = *slots.get(slot)?;
        vehicles.iter().position(|v| v.id == id)
    };
    let links: Vec<(usize, usize)> = ctx.formation.links().to_vec();
    // Each vehicle's slot: its designed one, then what its `ASSIGNED` decisions say.
    let mut designed_slot = vec![NO_SLOT; n];
    for s in 0..slots.len() {
        if let (Some(k), Ok(s)) = (index_of(s), u16::try_from(s))
            && designed_slot[k] == NO_SLOT
        {
            designed_slot[k] = s;
        }
    }

    eprintln!("computing metrics");
    // The common grid: from when every vehicle has a fix to the last fix of any; a vehicle
    // leaves it when its log ends.
    let zero_us = vehicles.iter().map(|v| v.side.base_us).min().unwrap_or(0);
    let rel = |t: u64| t as i64 - zero_us as i64;
    let first = vehicles
        .iter()
        .map(|v| rel(v.fixes[0].t_us))
        .max()
        .unwrap_or(0);
    let ends: Vec<i64> = (vehicles.iter())
        .map(|v| rel(v.fixes[v.fixes.len() - 1].t_us))
        .collect();
    let last = ends.iter().copied().max().unwrap_or(0);
    let (k0, k1) = (
        first.div_euclid(GRID_US) + i64::from(first.rem_euclid(GRID_US) != 0),
        last.div_euclid(GRID_US),
    );
    if k1 < k0 {
        bail!("the vehicles' logs do not overlap in time: no common grid step");
    }
    let steps = usize::try_from(k1 - k0 + 1)?;
    let mut grid = Grid {
        n,
        t: Vec::with_capacity(steps),
        pos: Vec::with_capacity(steps * n),
        speed: Vec::with_capacity(steps * n),
        rc: Vec::with_capacity(steps * n),
        rc_law: Vec::with_capacity(steps * n),
        rc_source: match world {
            Some(_) => RcSource::World,
            None if vehicles.iter().any(|v| v.sensing.sensed) => RcSource::Sensed,
            None => RcSource::Model,
        },
        slot: Vec::with_capacity(steps * n),
    };
    let mut idx = vec![0usize; n];
    let mut law_idx = vec![0usize; n];
    let mut slot_idx = vec![0usize; n];
    for k in k0..=k1 {
        let g = k * GRID_US;
        grid.t.push(g as f64 / 1e6);
        for (i, v) in vehicles.iter().enumerate() {
            if g > ends[i] + GONE_AFTER_US {
                grid.pos.push(ne(f64::NAN, f64::NAN));
                grid.speed.push(f64::NAN);
                grid.rc_law.push(f64::NAN);
                grid.rc.push(f64::NAN);
                grid.slot.push(NO_SLOT);
                continue;
            }
            let a = &v.assigned;
            while slot_idx[i] < a.len() && rel(a[slot_idx[i]].0) <= g {
                slot_idx[i] += 1;
            }
            grid.slot.push(match slot_idx[i] {
                0 => designed_slot[i],
                j => u16::try_from(a[j - 1].1).unwrap_or(NO_SLOT),
            });
            while idx[i] + 1 < v.fixes.len() && rel(v.fixes[idx[i] + 1].t_us) <= g {
                idx[i] += 1;
            }
            let f = &v.fixes[idx[i]];
            grid.pos.push(f.pos);
            grid.speed.push(f.vel.norm());
            let law = &v.sensing.law_rc;
            while law_idx[i] + 1 < law.len() && rel(law[law_idx[i] + 1].0) <= g {
                law_idx[i] += 1;
            }
            let law_rc = law
                .get(law_idx[i])
                .filter(|r| rel(r.0) <= g)
                .map_or(f64::NAN, |r| r.1);
            let model = ctx.comm_range(f.pos);
            grid.rc_law.push(law_rc);
            grid.rc.push(match world {
                Some(w) => w.comm_range(f.pos),
                None if v.sensing.sensed && law_rc.is_finite() => law_rc,
                None => model,
            });
        }
    }

    // Per grid step: the usable-link graph, designed links, distances
    // (cmufc_sitl::metrics, as the simulator computes them).
    // The designed links are those of the slots' current occupants, as in `cmufc sim`.
    let mut metrics = FlightMetrics::new(&mission, ctx.route.length());
    let mut lambda2 = Vec::with_capacity(steps);
    let mut max_speed = Vec::with_capacity(steps);
    let mut link_len = vec![Vec::with_capacity(steps); links.len()];
    let mut link_range = vec![Vec::with_capacity(steps); links.len()];
    let mut link_pairs = vec![Vec::new(); links.len()];
    let mut min_rc = (f64::INFINITY, 0usize);
    for s in 0..steps {
        let at = grid.at(s, 0)..grid.at(s, 0) + n;
        let (pos, rc) = (&grid.pos[at.clone()], &grid.rc[at.clone()]);
        let gone: Vec<bool> = (0..n).map(|k| grid.gone(s, k)).collect();
        let ends = grid.link_ends(s, slots.len(), &links);
        metrics.safety(pos, &gone);
        let c = metrics.connectivity(grid.t[s], pos, rc, &gone, ends.iter().flatten().copied());
        let live = gone.iter().filter(|g| !**g).count();
        lambda2.push(c.lambda2.unwrap_or_else(|| {
            algebraic_connectivity(live, metrics.usable_links().iter().copied())
        }));
        for &r in rc {
            if r < min_rc.0 {
                min_rc = (r, s);
            }
        }
        for (l, e) in ends.iter().enumerate() {
            let (len, range) = e.map_or((f64::NAN, f64::NAN), |(a, b)| {
                ((pos[a] - pos[b]).norm(), rc[a].min(rc[b]))
            });
            link_len[l].push(len);
            link_range[l].push(range);
            if let Some(p) = *e
                && !link_pairs[l].contains(&p)
            {
                link_pairs[l].push(p);
            }
        }
        // NaN (gone) is left out: f64::max takes the other.
        max_speed.push(grid.speed[at].iter().copied().fold(0.0, f64::max));
    }

    // Formation error: each tick's slot against the latest own fix at or before it.
    for v in &vehicles {
        let mut i = 0usize;
        for t in &v.ticks {
            if let Some(s) = t.scale {
                metrics.scale(s);
            }
            let Some(slot) = t.slot() else { continue };
            while i + 1 < v.fixes.len() && v.fixes[i + 1].t_us <= t.t_us {
                i += 1;
            }
            if v.fixes[i].t_us <= t.t_us {
                metrics.slot_error(v.fixes[i].pos, slot);
            }
        }
    }

    // Arrival: a "target reached" from every companion, or else (logs of companions that
    // announce nothing, or end before they do: the simulator stops at arrival) the moment
    // the last vehicle came within the arrival radius of its last slot, each counted from
    // its first time there, as the simulator counts (a vehicle that arrived holds, and may
    // drift out while a straggler still flies in; PX4's slow tail still moves at 1 m/s). A companion that ended its mission in a
    // failsafe ("all peers lost") holds wherever it was: that is not an arrival.
    let secs = |t_us: u64| rel(t_us) as f64 / 1e6;
    let failsafe_end = vehicles.iter().any(|v| {
        v.texts
            .iter()
            .any(|s| !s.from_fc && s.text.starts_with("all peers lost"))
    });
    // Of the vehicles still logging at the end: a vehicle lost on the way arrives nowhere.
    let stayed: Vec<usize> = (0..n).filter(|&k| !grid.gone(steps - 1, k)).collect();
    let said: Vec<Option<u64>> = (stayed.iter().map(|&k| &vehicles[k]))
        .map(|v| {
            let mut r = v.texts.iter().filter(|s| !s.from_fc);
            r.find(|s| s.text.to_lowercase().contains("target reached"))
                .map(|s| s.t_us)
        })
        .collect();
    let time_to_target = if said.iter().all(Option::is_some) {
        said.iter().flatten().max().map(|&t| secs(t))
    } else if failsafe_end {
        None
    } else {
        let finals: Option<Vec<Ne>> = (stayed.iter())
            .map(|&k| vehicles[k].ticks.iter().rev().find_map(Tick::slot))
            .collect();
        finals.and_then(|finals| {
            let r = mission.arrival_radius_m;
            let first_within = |(k, fin): (&usize, &Ne)| {
                (0..steps).find(|&s| (grid.pos[grid.at(s, *k)] - fin).norm() <= r)
            };
            let last = (stayed.iter().zip(&finals))
                .map(first_within)
                .collect::<Option<Vec<_>>>()?;
            last.into_iter().max().map(|s| grid.t[s])
        })
    };

    let mut events: Vec<Event> = vehicles.iter().flat_map(|v| events_of(v, secs)).collect();
    events.sort_by(|a, b| {
        a.t.total_cmp(&b.t)
            .then(a.kind.cmp(&b.kind))
            .then(a.id.cmp(&b.id))
    });
    let mut tally = RepairTally::new(n);
    for (k, v) in vehicles.iter().enumerate() {
        v.tally_repairs(k, &mut tally);
    }
    // Refused inputs: known when some vehicle's log carries the counters.
    let refused: Vec<Option<u64>> = vehicles.iter().map(Vehicle::refused_inputs).collect();
    let rejected_inputs = refused
        .iter()
        .any(Option::is_some)
        .then(|| refused.iter().flatten().sum());
    // The seed, when every sidecar records the same one.
    let seeds: Vec<Option<u64>> = vehicles
        .iter()
        .map(|v| logged_seed(&v.parts[0].path))
        .collect();
    let seed = seeds[0].filter(|_| seeds.iter().all(|s| *s == seeds[0]));
    let mut summary = metrics.summary(
        RunFacts {
            scenario: name.clone(),
            seed,
            uavs: n,
            sim_time_s: grid.t[steps - 1],
            wall_time_s: started.elapsed().as_secs_f64(),
            time_to_target_s: time_to_target,
            // A log that ends does not say whether its vehicle was lost.
            lost_vehicles: None,
            radio_frames: (
                vehicles.iter().map(|v| v.peer_out).sum::<u64>() * (n.saturating_sub(1) as u64),
                vehicles.iter().map(|v| v.peer_in).sum(),
            ),
            rejected_inputs,
            alarms: Some((
                vehicles.iter().map(|v| v.id_alarms.len() as u64).sum(),
                vehicles.iter().map(|v| v.push_holds).sum(),
            )),
            // A log that ends does not say whether its daemon died.
            silent: None,
        },
        &tally,
    );
    let mut radio = RadioLoadMeter::new(n);
    for (k, v) in vehicles.iter().enumerate() {
        radio.absorb(k, &v.radio, 0);
    }
    summary.radio_load = radio.summary();
    Ok(Review {
        name,
        mission,
        ctx,
        vehicles,
        zero_us,
        grid,
        links,
        slots: slots.len(),
        link_pairs,
        link_len,
        link_range,
        lambda2,
        max_speed,
        events,
        circle_steps: [0, min_rc.1, steps - 1],
        true_sources: world.map(|w| w.interferers.iter().map(|i| i.truth).collect()),
        summary,
    })
}
