//! How well the daemons located the world's interferers (issue 15, docs/algorithm.md
//! §3.26): for each interferer of the world that the formation passed within
//! [`PASSED_WITHIN_M`] of, the nearest source in each vehicle's final interference map.

use crate::metrics::Localisation;
use crate::sim::TraceRow;
use crate::world::World;
use cmufc_core::geo::Ne;
use cmufc_core::radiomap::Fit;

/// An interferer counts once some vehicle flew within this of it, horizontal metres.
pub const PASSED_WITHIN_M: f64 = 300.0;
/// A located source farther than this from an interferer is not a location of it, metres.
pub const LOCATED_WITHIN_M: f64 = 300.0;

/// The located sources against the true ones. `fits` are the vehicles' final maps (None:
/// the vehicle sensed nothing); empty when no vehicle sensed.
pub fn localisation(world: &World, trace: &[TraceRow], fits: &[Option<Fit>]) -> Vec<Localisation> {
    if fits.iter().all(Option::is_none) {
        return Vec::new();
    }
    let mut out = Vec::new();
    for w in &world.interferers {
        let q = w.truth.pos;
        let passed = trace
            .iter()
            .map(|r| (Ne::new(r.north, r.east) - q).norm())
            .fold(f64::INFINITY, f64::min);
        if passed > PASSED_WITHIN_M {
            continue;
        }
        let mut pos_err = Vec::new();
        let mut power_err = Vec::new();
        for f in fits.iter().flatten() {
            let nearest = f
                .sources
                .iter()
                .min_by(|a, b| (a.pos - q).norm().total_cmp(&(b.pos - q).norm()));
            if let Some(s) = nearest.filter(|s| (s.pos - q).norm() <= LOCATED_WITHIN_M) {
                pos_err.push((s.pos - q).norm());
                power_err.push(s.power_dbm - w.truth.power_dbm);
            }
        }
        let vehicles = fits.iter().flatten().count();
        out.push(Localisation {
            north_m: q.x,
            east_m: q.y,
            power_dbm: w.truth.power_dbm,
            known: w.known,
            passed_within_m: passed,
            located_by: pos_err.len(),
            vehicles,
            position_error_m: median(&mut pos_err),
            power_error_db: median(&mut power_err),
        });
    }
    out
}

/// The median, None for none.
fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    Some(if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_even_and_none() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&mut []), None);
    }
}
