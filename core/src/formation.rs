//! Formation shapes (V, line, wedge, grid, nested V) and designed communication topologies (string, ring,
//! tree, star; paper Fig. 3).
//!
//! Offsets are in the **formation frame**: `x` forward along the leader's direction of
//! travel, `y` to the right, metres, centred on the shape's centroid so that the virtual
//! leader is the formation's centre. [`Formation::slot_offset_ne`] rotates them into NED.

use crate::geo::{Ne, ne, rot90};
use serde::{Deserialize, Serialize};

/// Geometric shape of the formation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Shape {
    /// The paper's V: an apex with two trailing arms at +-45 degrees; neighbours on an arm
    /// are one spacing apart.
    V,
    /// Line abreast, perpendicular to travel, one spacing apart.
    Line,
    /// A filled wedge: rows of 1, 2, 3, ... on a triangular lattice of one spacing.
    Wedge,
    /// A square grid of one spacing, ceil(sqrt(n)) columns, rows front to back; a partial
    /// last row is filled from the centre outward. Layer = Manhattan distance (in cells)
    /// from the front row's centre slot, so every slot has a one-spacing neighbour in the
    /// layer ahead and the tree topology is a spanning tree of one-spacing links.
    Grid,
    /// A V of Vs: groups of 5 (an apex and two arms of 2, one spacing apart, as [`Shape::V`])
    /// whose apexes sit on a big V of 3 spacings between groups. Each group's outer arm
    /// lies on the big V's arm, one spacing short of the next group's apex, so the big V's
    /// arms are unbroken lines of one spacing with the groups' inner arms hanging off them.
    /// Layer = 3 x (group layer in the big V) + layer within the group; the last group may
    /// be partial.
    #[serde(rename = "nestedv")]
    NestedV,
}

/// Designed communication topology (paper Fig. 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Topology {
    /// A chain: nearest-neighbour walk from the leftmost slot.
    String,
    /// The string closed into a loop.
    Ring,
    /// Each slot linked to its nearest slot in the layer ahead of it.
    Tree,
    /// Every slot linked to the hub (slot 0).
    Star,
}

/// A formation: shape, size and designed links. Slots are numbered layer by layer, front to
/// back, left to right within a layer (the paper's numbering in Sec. 3.3).
#[derive(Debug, Clone, PartialEq)]
pub struct Formation {
    /// Shape.
    pub shape: Shape,
    /// Designed topology.
    pub topology: Topology,
    /// Nominal spacing: the designed length of a neighbour link at scale 1, metres.
    pub spacing: f64,
    /// Slot offsets at scale 1, formation frame (x forward, y right), metres.
    offsets: Vec<Ne>,
    /// Layer of each slot (0 = front), from the shape.
    layers: Vec<u32>,
    /// Designed links (a, b) with a < b, sorted.
    links: Vec<(usize, usize)>,
    /// Nominal length of each designed link at scale 1, metres (same order as `links`).
    link_len: Vec<f64>,
    /// Largest distance of a slot from the centre at scale 1, metres (the law asks for it
    /// on every step; kept so that it costs O(1), not O(N)).
    radius: f64,
}

impl Formation {
    /// Builds `n` slots of `shape` with neighbour spacing `spacing` metres, linked by
    /// `topology`.
    pub fn new(shape: Shape, topology: Topology, n: usize, spacing: f64) -> Self {
        let (raw, layers) = raw_offsets(shape, n, spacing);
        let c = if raw.is_empty() {
            Ne::zeros()
        } else {
            raw.iter().sum::<Ne>() / raw.len() as f64
        };
        let offsets: Vec<Ne> = raw.iter().map(|o| o - c).collect();
        let links = design_links(topology, &offsets, &layers);
        let link_len = links
            .iter()
            .map(|&(a, b)| (offsets[a] - offsets[b]).norm())
            .collect();
        let radius = offsets.iter().map(|o| o.norm()).fold(0.0, f64::max);
        Self {
            shape,
            topology,
            spacing,
            offsets,
            layers,
            links,
            link_len,
            radius,
        }
    }

    /// Number of slots.
    pub fn len(&self) -> usize {
        self.offsets.len()
    }

    /// True when there are no slots.
    pub fn is_empty(&self) -> bool {
        self.offsets.is_empty()
    }

    /// Offset of `slot` at scale 1, formation frame, metres.
    pub fn offset(&self, slot: usize) -> Ne {
        self.offsets[slot]
    }

    /// Layer of `slot` in the shape (0 = front).
    pub fn layer(&self, slot: usize) -> u32 {
        self.layers[slot]
    }

    /// Designed links (a, b), a < b.
    pub fn links(&self) -> &[(usize, usize)] {
        &self.links
    }

    /// Nominal lengths of the designed links at scale 1, metres.
    pub fn link_lengths(&self) -> &[f64] {
        &self.link_len
    }

    /// Longest designed link at scale 1, metres.
    pub fn longest_link(&self) -> f64 {
        self.link_len.iter().copied().fold(0.0, f64::max)
    }

    /// Largest distance of a slot from the centre at scale 1, metres.
    pub fn radius(&self) -> f64 {
        self.radius
    }

    /// True when slots `a` and `b` share a designed link.
    pub fn is_linked(&self, a: usize, b: usize) -> bool {
        let k = if a < b { (a, b) } else { (b, a) };
        self.links.binary_search(&k).is_ok()
    }

    /// Offset of `slot` in NED at `scale`, for a formation heading `heading` (radians from
    /// north, clockwise), metres: `s (x f + y r)` with f = forward, r = right.
    #[inline]
    pub fn slot_offset_ne(&self, slot: usize, scale: f64, heading: f64) -> Ne {
        self.slot_offset_along(slot, scale, ne(heading.cos(), heading.sin()))
    }

    /// [`Formation::slot_offset_ne`] with the unit forward vector `f` = (cos, sin) of the
    /// heading already computed, for loops over every slot at one heading.
    #[inline]
    pub fn slot_offset_along(&self, slot: usize, scale: f64, f: Ne) -> Ne {
        let o = self.offsets[slot];
        scale * (o.x * f + o.y * rot90(f))
    }
}

/// Offset and layer of V position `k` (0 apex, then left 1, right 1, left 2, ...), one
/// spacing `l` apart along the +-45 degree arms.
fn v_position(k: usize, l: f64) -> (Ne, u32) {
    let (c, s) = (
        std::f64::consts::FRAC_PI_4.cos(),
        std::f64::consts::FRAC_PI_4.sin(),
    );
    let m = k.div_ceil(2) as f64;
    let side = if k % 2 == 1 { -1.0 } else { 1.0 };
    let o = if k == 0 {
        Ne::zeros()
    } else {
        ne(-m * l * c, side * m * l * s)
    };
    (o, k.div_ceil(2) as u32)
}

/// Puts slots in the module's numbering: layer by layer, left to right (y ascending, then
/// x descending) within a layer.
fn number_by_layer(off: Vec<Ne>, layers: Vec<u32>) -> (Vec<Ne>, Vec<u32>) {
    let mut idx: Vec<usize> = (0..off.len()).collect();
    idx.sort_by(|&a, &b| {
        layers[a]
            .cmp(&layers[b])
            .then(off[a].y.total_cmp(&off[b].y))
            .then(off[b].x.total_cmp(&off[a].x))
    });
    (
        idx.iter().map(|&i| off[i]).collect(),
        idx.iter().map(|&i| layers[i]).collect(),
    )
}

fn raw_offsets(shape: Shape, n: usize, l: f64) -> (Vec<Ne>, Vec<u32>) {
    let mut off = Vec::with_capacity(n);
    let mut layers = Vec::with_capacity(n);
    match shape {
        Shape::Grid => {
            let cols = (1..=n.max(1)).find(|c| c * c >= n).unwrap_or(1);
            let centre = (cols - 1) / 2;
            let mut row = 0usize;
            while off.len() < n {
                // Columns from the centre outward, left before right.
                let mut cs: Vec<usize> = (0..cols).collect();
                cs.sort_by_key(|&j| (j.abs_diff(centre), j));
                let take = (n - off.len()).min(cols);
                for &j in cs.iter().take(take) {
                    off.push(ne(-(row as f64) * l, (j as f64 - centre as f64) * l));
                    layers.push((row + j.abs_diff(centre)) as u32);
                }
                row += 1;
            }
            return number_by_layer(off, layers);
        }
        Shape::NestedV => {
            for k in 0..n {
                let (group, member) = (k / 5, k % 5);
                let (apex, big_layer) = v_position(group, 3.0 * l);
                let (o, small_layer) = v_position(member, l);
                off.push(apex + o);
                layers.push(3 * big_layer + small_layer);
            }
            return number_by_layer(off, layers);
        }
        Shape::V => {
            // 0 apex; then left 1, right 1, left 2, right 2, ...
            for k in 0..n {
                let (o, layer) = v_position(k, l);
                off.push(o);
                layers.push(layer);
            }
        }
        Shape::Line => {
            // Centre first, then alternating left and right, so the layering grows outward.
            for k in 0..n {
                let m = k.div_ceil(2) as f64;
                let side = if k % 2 == 1 { -1.0 } else { 1.0 };
                off.push(ne(0.0, if k == 0 { 0.0 } else { side * m * l }));
                layers.push(k.div_ceil(2) as u32);
            }
        }
        Shape::Wedge => {
            let h = l * (3f64).sqrt() / 2.0;
            let mut row = 0usize;
            while off.len() < n {
                // Row r has r + 1 lattice points at y = (j - r/2) l. A partial last row is
                // filled from the centre outward, left before right.
                let mut js: Vec<usize> = (0..=row).collect();
                let centre = row as f64 / 2.0;
                js.sort_by(|&a, &b| {
                    let da = (a as f64 - centre).abs();
                    let db = (b as f64 - centre).abs();
                    da.total_cmp(&db).then(a.cmp(&b))
                });
                let take = (n - off.len()).min(row + 1);
                let mut chosen: Vec<usize> = js.into_iter().take(take).collect();
                chosen.sort_unstable();
                for j in chosen {
                    off.push(ne(-(row as f64) * h, (j as f64 - centre) * l));
                    layers.push(row as u32);
                }
                row += 1;
            }
        }
    }
    (off, layers)
}

fn design_links(t: Topology, off: &[Ne], layers: &[u32]) -> Vec<(usize, usize)> {
    let n = off.len();
    let mut links = Vec::new();
    let d = |a: usize, b: usize| (off[a] - off[b]).norm();
    match t {
        Topology::Star => {
            for k in 1..n {
                links.push((0, k));
            }
        }
        Topology::Tree => {
            for k in 1..n {
                let parent = (0..n)
                    .filter(|&j| layers[j] + 1 == layers[k])
                    .min_by(|&a, &b| d(k, a).total_cmp(&d(k, b)).then(a.cmp(&b)));
                if let Some(p) = parent {
                    links.push((p.min(k), p.max(k)));
                }
            }
        }
        Topology::String | Topology::Ring => {
            if n > 1 {
                let start = (0..n)
                    .min_by(|&a, &b| {
                        off[a]
                            .y
                            .total_cmp(&off[b].y)
                            .then(off[a].x.total_cmp(&off[b].x))
                    })
                    .unwrap_or(0);
                let mut seen = vec![false; n];
                let mut cur = start;
                seen[cur] = true;
                for _ in 1..n {
                    let next = (0..n)
                        .filter(|&j| !seen[j])
                        .min_by(|&a, &b| d(cur, a).total_cmp(&d(cur, b)).then(a.cmp(&b)));
                    let Some(next) = next else { break };
                    links.push((cur.min(next), cur.max(next)));
                    seen[next] = true;
                    cur = next;
                }
                if t == Topology::Ring && n > 2 {
                    links.push((cur.min(start), cur.max(start)));
                }
            }
        }
    }
    links.sort_unstable();
    links.dedup();
    links
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn v5_tree_links_are_one_spacing_long() {
        let f = Formation::new(Shape::V, Topology::Tree, 5, 60.0);
        assert_eq!(f.links(), &[(0, 1), (0, 2), (1, 3), (2, 4)]);
        for &l in f.link_lengths() {
            assert!((l - 60.0).abs() < 1e-9);
        }
        // The centroid is the origin.
        let c: Ne = (0..5).map(|k| f.offset(k)).sum();
        assert!(c.norm() < 1e-9);
        // The apex is in front, the wing tips 2.83 spacings apart.
        assert!(f.offset(0).x > f.offset(1).x);
        let tips = (f.offset(3) - f.offset(4)).norm();
        assert!((tips - 4.0 * 60.0 * std::f64::consts::FRAC_PI_4.sin()).abs() < 1e-9);
    }

    #[test]
    fn v5_string_is_the_same_chain_and_ring_closes_it() {
        let s = Formation::new(Shape::V, Topology::String, 5, 10.0);
        assert_eq!(s.links(), &[(0, 1), (0, 2), (1, 3), (2, 4)]);
        let r = Formation::new(Shape::V, Topology::Ring, 5, 10.0);
        assert_eq!(r.links().len(), 5);
        assert!(r.is_linked(3, 4));
        let st = Formation::new(Shape::V, Topology::Star, 5, 10.0);
        assert_eq!(st.links(), &[(0, 1), (0, 2), (0, 3), (0, 4)]);
    }

    #[test]
    fn line_and_wedge_have_connected_trees() {
        for shape in [Shape::Line, Shape::Wedge] {
            for n in [2, 5, 9] {
                let f = Formation::new(shape, Topology::Tree, n, 30.0);
                assert_eq!(f.links().len(), n - 1, "{shape:?} {n}");
                for &l in f.link_lengths() {
                    assert!((l - 30.0).abs() < 1e-9, "{shape:?} {n}: {l}");
                }
            }
        }
    }

    #[test]
    fn grid_and_nested_v_have_one_spacing_trees_and_no_close_slots() {
        for shape in [Shape::Grid, Shape::NestedV] {
            for n in [1, 2, 4, 5, 7, 10, 30, 100, 250] {
                let f = Formation::new(shape, Topology::Tree, n, 30.0);
                assert_eq!(f.len(), n);
                assert_eq!(f.links().len(), n.saturating_sub(1), "{shape:?} {n}");
                for &l in f.link_lengths() {
                    assert!((l - 30.0).abs() < 1e-9, "{shape:?} {n}: {l}");
                }
                // Only slot 0 is in the front layer, and slots come layer by layer.
                assert_eq!(f.layer(0), 0);
                for k in 1..n {
                    assert!(
                        f.layer(k) >= 1 && f.layer(k) >= f.layer(k - 1),
                        "{shape:?} {n}"
                    );
                }
                for a in 0..n {
                    for b in 0..a {
                        let d = (f.offset(a) - f.offset(b)).norm();
                        assert!(d > 30.0 - 1e-9, "{shape:?} {n}: slots {a} {b} {d}");
                    }
                }
            }
        }
        // The nested V's first group is the V of 5.
        let nv = Formation::new(Shape::NestedV, Topology::Tree, 5, 60.0);
        let v = Formation::new(Shape::V, Topology::Tree, 5, 60.0);
        assert_eq!(
            nv,
            Formation {
                shape: Shape::NestedV,
                ..v
            }
        );
    }

    #[test]
    fn slot_offset_rotates_with_heading() {
        let f = Formation::new(Shape::Line, Topology::Tree, 3, 10.0);
        // Slot 1 is on the left. Heading north: left is west (negative east).
        let o = f.slot_offset_ne(1, 1.0, 0.0);
        assert!((o - ne(0.0, -10.0)).norm() < 1e-9);
        // Heading east: left is north.
        let o = f.slot_offset_ne(1, 0.5, std::f64::consts::FRAC_PI_2);
        assert!((o - ne(5.0, 0.0)).norm() < 1e-9, "{o:?}");
    }
}
