//! Who hears a sender on the simulated radio in one step, and with what chance of losing
//! each frame: worked out once per sender and step, then drawn frame by frame.

use crate::spatial::Grid;
use cmufc_core::geo::Ne;

/// Whether a receiver near a sender hears it this step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Reach {
    /// Beyond min(R_c,i, R_c,j).
    Out,
    /// Within range, with at least the fade margin.
    Sure,
    /// Within range, inside the fade margin: each frame is lost with this probability.
    Fading(f64),
}

/// The radio as it stands in one step: positions (local NE, m) and R_c (m) by slot, and the
/// spatial hash of the vehicles alive.
pub(super) struct Air<'a> {
    pub(super) pos: &'a [Ne],
    pub(super) rc: &'a [f64],
    pub(super) grid: &'a Grid,
    /// Path-loss exponent between UAVs (Eq. 3's alpha).
    pub(super) alpha: f64,
    /// `[sim] radio_fade_margin_db`, dB.
    pub(super) fade: f64,
}

impl Air<'_> {
    /// The receivers of sender `i` in slot order into `reach`, those for which `skip` is
    /// false. With packet loss (`all`) every other vehicle is listed, out of range or not,
    /// since each draws its loss first; without it only those in range. `near` is scratch.
    ///
    /// Fading: the SINR margin over the threshold is 10 alpha log10(range / d) dB; below
    /// the fade margin a frame is lost with probability 0.5 (1 - margin / fade).
    pub(super) fn reach(
        &self,
        i: usize,
        all: bool,
        mut skip: impl FnMut(usize) -> bool,
        near: &mut Vec<usize>,
        reach: &mut Vec<(usize, Reach)>,
    ) {
        let (pos, rc) = (self.pos, self.rc);
        reach.clear();
        near.clear();
        if all {
            near.extend(0..pos.len());
        } else {
            self.grid.for_each_near(pos[i], rc[i], |j| near.push(j));
            near.sort_unstable();
        }
        for &j in near.iter() {
            if j == i || skip(j) {
                continue;
            }
            let d = (pos[i] - pos[j]).norm();
            let range = rc[i].min(rc[j]);
            let r = if d > range {
                Reach::Out
            } else {
                let margin = 10.0 * self.alpha * (range / d.max(1e-3)).log10();
                if margin < self.fade {
                    Reach::Fading(0.5 * (1.0 - margin / self.fade))
                } else {
                    Reach::Sure
                }
            };
            if r != Reach::Out || all {
                reach.push((j, r));
            }
        }
    }
}
