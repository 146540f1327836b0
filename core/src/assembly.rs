//! Assembly from the ground (issue 14, docs/algorithm.md §3.23): vehicles that took off
//! from their homes fly to their start slots at H together, each on the straight line from
//! its home, all at the same fraction `beta(t)` of the way.
//!
//! With homes ordered to slots so that every pair satisfies (h_a - h_b) . (g_a - g_b) >= 0
//! (which a minimum-sum-of-squares assignment does: swapping two would not shorten it),
//! the distance of two vehicles on such lines is never below
//! `min(|h_a - h_b|, |g_a - g_b|) / sqrt 2` (Turpin, Michael and Kumar's CAPT, 2014):
//!
//! ```text
//! |(1 - beta) dh + beta dg|^2 = (1 - beta)^2 |dh|^2 + beta^2 |dg|^2 + 2 beta (1 - beta) dh . dg
//!                            >= ((1 - beta)^2 + beta^2) min(|dh|, |dg|)^2 >= min(|dh|, |dg|)^2 / 2
//! ```
//!
//! Pure: positions in local NE metres, time in seconds, as inputs.

use crate::geo::Ne;
use crate::params::{LawParams, ParamError};

/// The assembly from the homes to the start slots, as every vehicle flies it.
#[derive(Debug, Clone, PartialEq)]
pub struct AssemblyPlan {
    /// Each slot's home, local NE metres.
    pub homes: Vec<Ne>,
    /// Each slot at the start (leader at the route's start, scale 1), local NE metres.
    pub slots: Vec<Ne>,
    /// How long the assembly takes, s.
    pub duration_s: f64,
    /// The least distance two vehicles come to on its lines, metres.
    pub clearance_m: f64,
}

impl AssemblyPlan {
    /// The assembly from `homes` to the start `slots` (one each, in slot order), refused
    /// unless the homes are in an order whose lines do not cross and far enough apart that
    /// the lines keep `law.l_min`.
    pub fn new(homes: Vec<Ne>, slots: Vec<Ne>, law: &LawParams) -> Result<Self, ParamError> {
        let bad = |reason: String| ParamError {
            key: "homes".into(),
            reason,
        };
        if homes.len() != slots.len() {
            return Err(bad(format!(
                "{} homes for {} vehicles: give one per vehicle, in slot order",
                homes.len(),
                slots.len()
            )));
        }
        if homes.iter().any(|h| !(h.x.is_finite() && h.y.is_finite())) {
            return Err(bad("must be finite".into()));
        }
        if let Some((a, b)) = crossing_pair(&homes, &slots) {
            return Err(bad(format!(
                "the homes of slots {a} and {b} are in crossing order for the assembly: swap them"
            )));
        }
        let clearance_m = clearance_bound(&homes, &slots);
        let l_min = law.l_min;
        if clearance_m < l_min {
            return Err(bad(format!(
                "the assembly could bring two vehicles within {clearance_m:.1} m, below l_min = {l_min} m: set the homes at least {:.1} m apart",
                l_min * std::f64::consts::SQRT_2
            )));
        }
        let longest = homes
            .iter()
            .zip(&slots)
            .map(|(h, g)| (g - h).norm())
            .fold(0.0, f64::max);
        Ok(AssemblyPlan {
            duration_s: duration_s(longest, ASSEMBLY_SPEED_FRACTION * law.cruise_speed),
            homes,
            slots,
            clearance_m,
        })
    }
}

/// Peak speed of the fastest vehicle's assembly reference, as a fraction of the leader's
/// cruise speed: half of it leaves the vehicles the other half to correct their tracking.
pub const ASSEMBLY_SPEED_FRACTION: f64 = 0.5;

/// Orders `homes` (one per slot, in slot order) so that every pair of slots satisfies
/// `(h_a - h_b) . (g_a - g_b) >= 0` for the slot positions `goals`: swaps of two homes
/// that shorten the summed squared distance, until none does. Each swap lowers the sum,
/// so it ends; at its end no swap shortens it, which is the pairwise condition.
pub fn order_homes(homes: &mut [Ne], goals: &[Ne]) {
    let n = homes.len().min(goals.len());
    for _ in 0..n * n + 1 {
        let mut swapped = false;
        for a in 0..n {
            for b in a + 1..n {
                if crossing(homes[a], homes[b], goals[a], goals[b]) {
                    homes.swap(a, b);
                    swapped = true;
                }
            }
        }
        if !swapped {
            return;
        }
    }
}

/// Swapping the homes of two slots shortens their summed squared distance by
/// 2 (h_a - h_b) . (g_b - g_a) > 0: their lines cross in the sense of CAPT.
fn crossing(ha: Ne, hb: Ne, ga: Ne, gb: Ne) -> bool {
    (ha - hb).dot(&(ga - gb)) < -1e-9
}

/// The first pair of slots whose homes are in crossing order, if any.
pub fn crossing_pair(homes: &[Ne], goals: &[Ne]) -> Option<(usize, usize)> {
    let n = homes.len().min(goals.len());
    (0..n)
        .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
        .find(|&(a, b)| crossing(homes[a], homes[b], goals[a], goals[b]))
}

/// The least distance two vehicles can come to on the assembly lines, metres:
/// `min over pairs of min(|h_a - h_b|, |g_a - g_b|) / sqrt 2` (module doc). Infinite for
/// one vehicle. Holds only for homes in [`order_homes`]' order.
pub fn clearance_bound(homes: &[Ne], goals: &[Ne]) -> f64 {
    let n = homes.len().min(goals.len());
    let mut d = f64::INFINITY;
    for a in 0..n {
        for b in a + 1..n {
            d = d
                .min((homes[a] - homes[b]).norm())
                .min((goals[a] - goals[b]).norm());
        }
    }
    d / std::f64::consts::SQRT_2
}

/// How long the assembly takes when the longest line is `longest_m` metres and its
/// reference may peak at `peak_mps`, s: the smoothstep profile below peaks at 1.5 times its
/// mean speed.
pub fn duration_s(longest_m: f64, peak_mps: f64) -> f64 {
    (1.5 * longest_m.max(0.0) / peak_mps.max(0.1)).max(1.0)
}

/// The shared fraction of the way at `elapsed` seconds of an assembly of `duration`
/// seconds, and its rate, 1/s: smoothstep, beta = 3x^2 - 2x^3 with x = elapsed/duration,
/// so that every reference starts and stops at rest.
pub fn beta(elapsed: f64, duration: f64) -> (f64, f64) {
    if duration.is_nan() || duration <= 0.0 || elapsed >= duration {
        return (1.0, 0.0);
    }
    let x = (elapsed / duration).max(0.0);
    (x * x * (3.0 - 2.0 * x), 6.0 * x * (1.0 - x) / duration)
}

/// Homes in a row: `n` points `spacing` metres apart through `centre`, across the heading
/// `heading` (rad, from north), the first on the left.
pub fn row(n: usize, spacing: f64, centre: Ne, heading: f64) -> Vec<Ne> {
    let left = Ne::new(heading.sin(), -heading.cos());
    let half = (n.max(1) - 1) as f64 / 2.0;
    (0..n)
        .map(|k| centre + left * ((half - k as f64) * spacing))
        .collect()
}

/// Homes in a grid of ceil(sqrt n) columns `spacing` apart, centred on `centre`, its rows
/// across the heading `heading` (rad, from north), the first row ahead.
pub fn grid(n: usize, spacing: f64, centre: Ne, heading: f64) -> Vec<Ne> {
    let cols = (n as f64).sqrt().ceil().max(1.0) as usize;
    let rows = n.div_ceil(cols);
    let fwd = Ne::new(heading.cos(), heading.sin());
    let right = Ne::new(-heading.sin(), heading.cos());
    let (hc, hr) = ((cols - 1) as f64 / 2.0, (rows - 1) as f64 / 2.0);
    (0..n)
        .map(|k| {
            let (r, c) = ((k / cols) as f64, (k % cols) as f64);
            centre + fwd * ((hr - r) * spacing) + right * ((c - hc) * spacing)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formation::{Formation, Shape, Topology};
    use crate::geo::ne;
    use proptest::prelude::*;

    fn v5_slots() -> Vec<Ne> {
        let f = Formation::new(Shape::V, Topology::Tree, 5, 60.0);
        (0..5).map(|k| f.slot_offset_ne(k, 1.0, 0.0)).collect()
    }

    #[test]
    fn a_row_across_the_route_is_ordered_and_keeps_its_bound_along_the_lines() {
        let goals = v5_slots();
        let mut homes = row(5, 20.0, ne(-120.0, 0.0), 0.0);
        order_homes(&mut homes, &goals);
        assert_eq!(crossing_pair(&homes, &goals), None);
        let bound = clearance_bound(&homes, &goals);
        assert!((bound - 20.0 / 2f64.sqrt()).abs() < 1e-9, "{bound}");
        // Sampled along the lines, no pair comes closer than the bound.
        for i in 0..=1000 {
            let b = i as f64 / 1000.0;
            let p: Vec<Ne> = homes
                .iter()
                .zip(&goals)
                .map(|(h, g)| h + (g - h) * b)
                .collect();
            for a in 0..5 {
                for c in a + 1..5 {
                    assert!((p[a] - p[c]).norm() >= bound - 1e-9, "beta {b}");
                }
            }
        }
    }

    #[test]
    fn homes_in_crossing_order_are_found_and_reordered() {
        let goals = v5_slots();
        let mut homes = row(5, 20.0, ne(0.0, 0.0), 0.0);
        homes.reverse();
        assert!(crossing_pair(&homes, &goals).is_some());
        order_homes(&mut homes, &goals);
        assert_eq!(crossing_pair(&homes, &goals), None);
    }

    #[test]
    fn beta_starts_and_ends_at_rest_and_runs_for_its_duration() {
        let t = duration_s(60.0, 3.0);
        assert!((t - 30.0).abs() < 1e-9);
        assert_eq!(beta(0.0, t), (0.0, 0.0));
        assert_eq!(beta(t, t), (1.0, 0.0));
        let (b, r) = beta(t / 2.0, t);
        assert!((b - 0.5).abs() < 1e-12);
        // The longest line's reference peaks at the peak speed.
        assert!((r * 60.0 - 3.0).abs() < 1e-9, "{r}");
    }

    #[test]
    fn a_grid_holds_every_vehicle_apart_by_its_spacing() {
        let g = grid(7, 15.0, ne(10.0, -5.0), 0.3);
        assert_eq!(g.len(), 7);
        let bound = clearance_bound(&g, &g);
        assert!((bound * 2f64.sqrt() - 15.0).abs() < 1e-9, "{bound}");
    }

    proptest! {
        /// For any homes and goals, the reordered lines keep the bound at every beta.
        #[test]
        fn ordered_lines_never_come_closer_than_the_bound(
            pts in prop::collection::vec((-200.0..200.0f64, -200.0..200.0f64), 8),
            gs in prop::collection::vec((-200.0..200.0f64, -200.0..200.0f64), 8),
            b in 0.0..1.0f64,
        ) {
            let mut homes: Vec<Ne> = pts.iter().map(|&(x, y)| ne(x, y)).collect();
            let goals: Vec<Ne> = gs.iter().map(|&(x, y)| ne(x, y)).collect();
            order_homes(&mut homes, &goals);
            prop_assert_eq!(crossing_pair(&homes, &goals), None);
            let bound = clearance_bound(&homes, &goals);
            for a in 0..8 {
                for c in a + 1..8 {
                    let pa = homes[a] + (goals[a] - homes[a]) * b;
                    let pc = homes[c] + (goals[c] - homes[c]) * b;
                    prop_assert!((pa - pc).norm() >= bound - 1e-9);
                }
            }
        }
    }
}
