//! The paged swarm status, for formations larger than one whole status holds
//! (`gossip::status`): which page of the news and of the occupant list goes out next, and
//! the occupant lists of peers whose assignment is not ours, gathered page by page (from
//! every peer that holds the same list) until whole, so that a disagreement is settled as
//! in a small formation.

use super::Agent;
use crate::gossip::{PAGE_AGES, PAGE_OCCUPANTS, Page, occupant_digest};
use std::ops::Range;

/// How long after hearing a peer's assignment digest other than ours a status carries a
/// page of our occupant list, s. The peer pages its list too, as it hears ours differ.
pub const OCCUPANT_PAGES_S: f64 = 1.0;
/// Lists gathered at once, one per digest. A new digest makes room only by the one heard
/// longest ago, and only once that one has gone [`OCCUPANT_PAGES_S`] without a page: in a
/// dense formation dozens of peers may differ from us at once, and evicting on every new
/// one let none complete (a 250-vehicle grid never settled its assignment so).
pub const GATHERED_MAX: usize = 4;

/// The paging's state (see the module doc).
#[derive(Debug, Clone, Default)]
pub(super) struct Paging {
    /// First vehicle of the next news page.
    next_age: usize,
    /// First slot of the next occupant page.
    next_slot: usize,
    /// When a peer was last heard with an assignment other than ours (agent clock, s).
    differs_at: Option<f64>,
    /// Occupant lists being gathered, one per digest.
    gathering: Vec<Gathering>,
}

/// An occupant list, under one digest, as far as its pages have arrived: pages of the
/// same list from every peer that holds it fill it.
#[derive(Debug, Clone)]
struct Gathering {
    digest: u32,
    occupant: Vec<u16>,
    have: Vec<bool>,
    missing: usize,
    /// Largest epoch a page of it came with.
    epoch: u16,
    /// Agent time of its latest page, s.
    at: f64,
}

impl Agent {
    /// The vehicles whose ages and the slots whose occupants the next paged status
    /// carries, at `now`; the cursors move on past them (and wrap).
    pub(super) fn next_page(&mut self, now: f64) -> (Range<usize>, Range<usize>) {
        let n = self.peers.len();
        let pg = &mut self.paging;
        let differs = pg.differs_at.is_some_and(|t| now - t <= OCCUPANT_PAGES_S);
        let slots = if differs { PAGE_OCCUPANTS.min(n) } else { 0 };
        let ages = (PAGE_AGES - 2 * slots).min(n);
        let a = pg.next_age..(pg.next_age + ages).min(n);
        pg.next_age = if a.end >= n { 0 } else { a.end };
        let o = pg.next_slot..(pg.next_slot + slots).min(n);
        if slots > 0 {
            pg.next_slot = if o.end >= n { 0 } else { o.end };
        }
        (a, o)
    }

    /// A page of an occupant list (`occupant`, from `page.occupant_from`) sent under a
    /// digest other than ours, with the sender's `epoch`: the whole list and the largest
    /// epoch it came with, once every slot of it has arrived under that digest and the list
    /// matches it. A list that does not match is dropped, and gathered afresh.
    pub(super) fn gather(
        &mut self,
        page: Page,
        occupant: &[u16],
        epoch: u16,
        now: f64,
    ) -> Option<(Vec<u16>, u16)> {
        let n = self.peers.len();
        let pg = &mut self.paging;
        pg.differs_at = Some(now);
        if occupant.is_empty() {
            return None;
        }
        let i = match pg.gathering.iter().position(|g| g.digest == page.digest) {
            Some(i) => i,
            None => {
                if pg.gathering.len() >= GATHERED_MAX {
                    let oldest = (0..pg.gathering.len())
                        .min_by(|&a, &b| pg.gathering[a].at.total_cmp(&pg.gathering[b].at))?;
                    if now - pg.gathering[oldest].at <= OCCUPANT_PAGES_S {
                        return None;
                    }
                    pg.gathering.swap_remove(oldest);
                }
                pg.gathering.push(Gathering {
                    digest: page.digest,
                    occupant: vec![crate::gossip::VACANT; n],
                    have: vec![false; n],
                    missing: n,
                    epoch,
                    at: now,
                });
                pg.gathering.len() - 1
            }
        };
        let g = &mut pg.gathering[i];
        g.at = now;
        g.epoch = g.epoch.max(epoch);
        for (k, &v) in occupant.iter().enumerate() {
            let s = page.occupant_from + k;
            if !std::mem::replace(&mut g.have[s], true) {
                g.missing -= 1;
            }
            g.occupant[s] = v;
        }
        if g.missing > 0 {
            return None;
        }
        let g = pg.gathering.swap_remove(i);
        (occupant_digest(&g.occupant) == g.digest).then_some((g.occupant, g.epoch))
    }

    /// Our assignment changed: a list gathered under our new digest is ours already.
    pub(super) fn forget_gathered(&mut self, digest: u32) {
        self.paging.gathering.retain(|g| g.digest != digest);
    }
}
