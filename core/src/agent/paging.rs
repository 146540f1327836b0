//! The paged swarm status, for formations larger than one whole status holds
//! (`gossip::status`): which page of the news and of the occupant list goes out next, and
//! the occupant lists of peers whose assignment is not ours, gathered page by page until
//! whole, so that a disagreement is settled as in a small formation.

use super::Agent;
use crate::gossip::{PAGE_AGES, PAGE_OCCUPANTS, Page, occupant_digest};
use std::ops::Range;

/// How long after hearing a peer's assignment digest other than ours a status carries a
/// page of our occupant list, s. The peer pages its list too, as it hears ours differ.
pub const OCCUPANT_PAGES_S: f64 = 1.0;
/// Peers whose occupant lists are gathered at once; the one heard longest ago makes room.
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
    /// Occupant lists being gathered, one per peer.
    gathering: Vec<Gathering>,
}

/// A peer's occupant list as far as its pages have arrived.
#[derive(Debug, Clone)]
struct Gathering {
    peer: usize,
    /// The digest its pages were sent under: a page under another starts afresh.
    digest: u32,
    occupant: Vec<u16>,
    have: Vec<bool>,
    missing: usize,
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

    /// A page of `from`'s occupant list (`occupant`, from `page.occupant_from`), sent under
    /// a digest other than ours: the whole list once every slot of it has arrived under one
    /// digest and the list matches it.
    pub(super) fn gather(
        &mut self,
        from: usize,
        page: Page,
        occupant: &[u16],
        now: f64,
    ) -> Option<Vec<u16>> {
        let n = self.peers.len();
        let pg = &mut self.paging;
        pg.differs_at = Some(now);
        if occupant.is_empty() {
            return None;
        }
        let i = match pg.gathering.iter().position(|g| g.peer == from) {
            Some(i) => i,
            None => {
                if pg.gathering.len() >= GATHERED_MAX {
                    let oldest = (0..pg.gathering.len())
                        .min_by(|&a, &b| pg.gathering[a].at.total_cmp(&pg.gathering[b].at))?;
                    pg.gathering.swap_remove(oldest);
                }
                pg.gathering.push(Gathering {
                    peer: from,
                    digest: page.digest,
                    occupant: Vec::new(),
                    have: Vec::new(),
                    missing: 0,
                    at: now,
                });
                pg.gathering.len() - 1
            }
        };
        let g = &mut pg.gathering[i];
        if g.digest != page.digest || g.occupant.len() != n {
            g.digest = page.digest;
            g.occupant = vec![crate::gossip::VACANT; n];
            g.have = vec![false; n];
            g.missing = n;
        }
        g.at = now;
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
        (occupant_digest(&g.occupant) == g.digest).then_some(g.occupant)
    }

    /// `from`'s assignment agrees with ours: what was gathered of its list is dropped.
    pub(super) fn agrees(&mut self, from: usize) {
        self.paging.gathering.retain(|g| g.peer != from);
    }
}
