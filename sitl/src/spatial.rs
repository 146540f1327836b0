//! A uniform grid spatial hash over horizontal positions, so that the simulator's pairwise
//! work (radio delivery, the l_min safety metric, the usable-link graph) visits only nearby
//! vehicles instead of all N^2 pairs (docs/scale.md).
//!
//! Queries return a superset: every point of the cells that the query disc touches. The
//! caller applies its exact distance test, so results do not depend on the cell size.

use cmufc_core::geo::Ne;
use std::collections::HashMap;

/// Points bucketed by square cells of side `cell` metres, rebuilt in place.
#[derive(Debug, Default)]
pub struct Grid {
    /// Cell side, metres.
    cell: f64,
    /// (cell key, point index), sorted by key; a cell's points are contiguous.
    entries: Vec<((i64, i64), usize)>,
    /// Cell key -> its range in `entries`.
    cells: HashMap<(i64, i64), (usize, usize)>,
}

impl Grid {
    /// Empty grid.
    pub fn new() -> Self {
        Self::default()
    }

    fn key(&self, p: Ne) -> (i64, i64) {
        (
            (p.x / self.cell).floor() as i64,
            (p.y / self.cell).floor() as i64,
        )
    }

    /// Rebuilds the grid over `points` (index, position) with cells of `cell` metres
    /// (clamped to at least 1 m; an infinite or NaN size puts everything in one cell).
    pub fn rebuild(&mut self, points: impl IntoIterator<Item = (usize, Ne)>, cell: f64) {
        self.cell = if cell.is_finite() {
            cell.max(1.0)
        } else {
            f64::INFINITY
        };
        self.entries.clear();
        self.cells.clear();
        for (i, p) in points {
            let k = if self.cell.is_finite() {
                self.key(p)
            } else {
                (0, 0)
            };
            self.entries.push((k, i));
        }
        self.entries.sort_unstable();
        let mut start = 0;
        while start < self.entries.len() {
            let k = self.entries[start].0;
            let mut end = start + 1;
            while end < self.entries.len() && self.entries[end].0 == k {
                end += 1;
            }
            self.cells.insert(k, (start, end));
            start = end;
        }
    }

    /// Calls `f` with the index of every point in the cells the disc of radius `r` around
    /// `p` touches (a superset of the points within `r`), each once, in no fixed order.
    pub fn for_each_near(&self, p: Ne, r: f64, mut f: impl FnMut(usize)) {
        let all = |f: &mut dyn FnMut(usize)| self.entries.iter().for_each(|&(_, i)| f(i));
        if !self.cell.is_finite() || !r.is_finite() || !p.x.is_finite() || !p.y.is_finite() {
            return all(&mut f);
        }
        let lo = self.key(Ne::new(p.x - r, p.y - r));
        let hi = self.key(Ne::new(p.x + r, p.y + r));
        let span = (hi.0 - lo.0 + 1).saturating_mul(hi.1 - lo.1 + 1);
        if span as usize >= self.cells.len() {
            // The disc covers more cells than are occupied: walk the points instead.
            return all(&mut f);
        }
        for cx in lo.0..=hi.0 {
            for cy in lo.1..=hi.1 {
                if let Some(&(a, b)) = self.cells.get(&(cx, cy)) {
                    for &(_, i) in &self.entries[a..b] {
                        f(i);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn near_is_a_superset_of_the_points_within_r_and_has_no_duplicates() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let pts: Vec<Ne> = (0..300)
            .map(|_| {
                Ne::new(
                    rng.random_range(-500.0..500.0),
                    rng.random_range(-500.0..500.0),
                )
            })
            .collect();
        let mut g = Grid::new();
        for cell in [5.0, 37.0, 200.0, 5000.0, f64::INFINITY] {
            g.rebuild(pts.iter().copied().enumerate(), cell);
            for r in [0.0, 10.0, 60.0, 450.0, f64::INFINITY] {
                for (i, &p) in pts.iter().enumerate().step_by(7) {
                    let mut got = Vec::new();
                    g.for_each_near(p, r, |j| got.push(j));
                    got.sort_unstable();
                    let before = got.len();
                    got.dedup();
                    assert_eq!(got.len(), before, "duplicates, cell {cell} r {r}");
                    for (j, &q) in pts.iter().enumerate() {
                        if (p - q).norm() <= r {
                            assert!(got.binary_search(&j).is_ok(), "{i}-{j} cell {cell} r {r}");
                        }
                    }
                }
            }
        }
    }
}
