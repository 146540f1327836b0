//! `[swarm] homes`: where the vehicles take off (docs/algorithm.md §3.23).

use super::Scenario;
use cmufc_core::geo::{Ne, ne};
use serde::{Deserialize, Serialize};

/// `[swarm] homes`: "slots", "row", "grid", or explicit [[north, east], ...] points.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Homes {
    /// A layout by name.
    Layout(HomeLayout),
    /// One [north, east] point per vehicle, metres; ordered to slots for the assembly.
    Points(Vec<[f64; 2]>),
}
impl Default for Homes {
    fn default() -> Self {
        Homes::Layout(HomeLayout::Slots)
    }
}

/// A named layout of homes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HomeLayout {
    /// Beneath the start slots (no assembly).
    Slots,
    /// A row through `start`, across the route, `home_spacing_m` apart.
    Row,
    /// A grid centred on `start`, `home_spacing_m` apart.
    Grid,
}
impl Scenario {
    /// The homes `[swarm] homes` asks for, in no particular order; None beneath the slots.
    pub(super) fn homes(&self, heading0: f64) -> Option<Vec<Ne>> {
        let sw = &self.swarm;
        let start = ne(sw.start[0], sw.start[1]);
        use cmufc_core::assembly::{grid, row};
        match &sw.homes {
            Homes::Layout(HomeLayout::Slots) => None,
            Homes::Layout(HomeLayout::Row) => {
                Some(row(sw.uavs, sw.home_spacing_m, start, heading0))
            }
            Homes::Layout(HomeLayout::Grid) => {
                Some(grid(sw.uavs, sw.home_spacing_m, start, heading0))
            }
            Homes::Points(p) => Some(p.iter().map(|h| ne(h[0], h[1])).collect()),
        }
    }
}
