//! Sensing the interference (issue 15, docs/algorithm.md §3.26): our radio's floor where we
//! measure it, shared once a second ([`FloorShare`]); the floors the others share; the map
//! fitted to them ([`RadioMap`]) every [`REFIT_EVERY_S`]; and the law's R_c from the sources
//! it locates, with its margin. Only when the mission says `sense_interference`.

use super::*;
use crate::gossip::FloorShare;
use crate::radiomap::{Fit, FloorSample, RadioMap};

/// We share our floor this often, s.
pub const SHARE_EVERY_S: f64 = 1.0;
/// The map is fitted again this often, s.
pub const REFIT_EVERY_S: f64 = 2.0;
/// A peer's shares closer together than this are dropped, s: one member cannot fill the
/// map with its own floors.
const SHARE_MIN_GAP_S: f64 = 0.5;

/// What an agent keeps to sense the interference.
#[derive(Debug, Clone)]
pub(super) struct Sensing {
    map: RadioMap,
    /// Our radio's floors since our last share: (sum dBm, sum of our positions, count).
    acc: (f64, Ne, u32),
    next_share: f64,
    next_refit: f64,
    /// When each member's latest share was taken, by slot.
    heard: Vec<f64>,
    /// A new fit the companion has not logged yet.
    fresh: bool,
}

impl Sensing {
    pub(super) fn new(ctx: &LawContext) -> Self {
        Self {
            map: RadioMap::new(
                ctx.channel.clone(),
                ctx.mission.altitude_m,
                ctx.mission.interferers.clone(),
            ),
            acc: (0.0, Ne::zeros(), 0),
            next_share: f64::NEG_INFINITY,
            next_refit: f64::NEG_INFINITY,
            heard: vec![f64::NEG_INFINITY; ctx.formation.len()],
            fresh: false,
        }
    }
}

impl Agent {
    /// A link report's floor `floor_dbm` at `now`, taken where our vehicle is then (not
    /// without a fresh own position).
    pub(super) fn sense_floor(&mut self, now: f64, floor_dbm: f64) {
        let own = self
            .own
            .filter(|o| now >= o.t && now - o.t <= self.cfg.own_timeout_s);
        if let (Some(s), Some(own)) = (self.sensing.as_mut(), own) {
            s.acc.0 += floor_dbm;
            s.acc.1 += own.kin.pos;
            s.acc.2 += 1;
        }
    }

    /// Our floor share, at most once per [`SHARE_EVERY_S`] while sensing: the mean of our
    /// radio's floors since the last one, at the mean of where we were. Our own map takes
    /// it too.
    pub fn floor_share(&mut self, now: f64) -> Option<MavMessage> {
        let slot = self.own_slot;
        let spread = self.floor.get().map_or(0.0, |(_, sd)| sd);
        let s = self.sensing.as_mut()?;
        if now < s.next_share || s.acc.2 == 0 {
            return None;
        }
        s.next_share = now + SHARE_EVERY_S;
        let n = f64::from(s.acc.2);
        let share = FloorShare {
            floor_dbm: s.acc.0 / n,
            spread_db: spread,
            pos: s.acc.1 / n,
        };
        s.acc = (0.0, Ne::zeros(), 0);
        s.map.add(FloorSample {
            from: slot,
            pos: share.pos,
            floor_dbm: share.floor_dbm,
            t: now,
        });
        Some(share.to_message())
    }

    /// Each peer's RSSI in a link report at `now`, against its distance from us then (the
    /// path-loss fit, `linkq::PathLossFit`). Sensing or not.
    pub(super) fn observe_rssi(&mut self, now: f64, rssi: &[(SwarmId, f64)]) {
        let Some(own) = self
            .own
            .filter(|o| now >= o.t && now - o.t <= self.cfg.own_timeout_s)
        else {
            return;
        };
        for &(id, level) in rssi {
            let Some(slot) = self.member_slot(id) else {
                continue;
            };
            if let Some(k) = self.peer_view(slot, now) {
                self.pathloss
                    .observe(level, (k.pos - own.kin.pos).norm(), now);
            }
        }
    }

    /// A member's floor share, heard at `now` from the vehicle in `slot`.
    pub(super) fn heard_floor(&mut self, slot: usize, now: f64, share: FloorShare) {
        let Some(s) = self.sensing.as_mut() else {
            return;
        };
        if share.pos.norm() > self.cfg.max_range_m
            || now - s.heard.get(slot).copied().unwrap_or(now) < SHARE_MIN_GAP_S
        {
            return;
        }
        s.heard[slot] = now;
        s.map.add(FloorSample {
            from: slot,
            pos: share.pos,
            floor_dbm: share.floor_dbm,
            t: now,
        });
    }

    /// Fits the map again every [`REFIT_EVERY_S`]; a changed fit becomes the law's R_c:
    /// its sources, each raised by the fit's margin ([`Fit::with_margin`]).
    pub(super) fn update_map(&mut self, now: f64) {
        let Some(s) = self.sensing.as_mut() else {
            return;
        };
        if now < s.next_refit {
            return;
        }
        s.next_refit = now + REFIT_EVERY_S;
        if !s.map.refit(now) {
            return;
        }
        if let Some(f) = s.map.fit() {
            let sources = f.with_margin();
            s.fresh = true;
            self.ctx = Arc::new(self.ctx.with_interferers(&sources));
        }
    }

    /// The latest fit, once after each change (for the log).
    pub fn take_map_fit(&mut self) -> Option<Fit> {
        let s = self.sensing.as_mut()?;
        if !std::mem::take(&mut s.fresh) {
            return None;
        }
        s.map.fit().cloned()
    }

    /// The map, when sensing.
    pub fn radio_map(&self) -> Option<&RadioMap> {
        self.sensing.as_ref().map(|s| &s.map)
    }
}
