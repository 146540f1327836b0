//! The mission every daemon of a formation shares: where to fly, in what formation, what
//! is known of the world, and the law's parameters. Plain data, validated once.

use crate::channel::Interferer;
use crate::formation::{Shape, Topology};
use crate::geo::{GeoOrigin, Ne};
use crate::params::{ChannelParams, LawParams, ParamError};
use crate::sapf::Obstacle;
use serde::{Deserialize, Serialize};

/// Which control law flies the formation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Controller {
    /// The paper's CMUFC: SAPF, adaptive scaling, interference-aware route, safety layer.
    Cmufc,
    /// The "traditional formation control algorithm by APF" (ALGORITHM.md item 12): the
    /// same consensus with the classic APF (Eq. 12-15), a fixed scale, a straight route,
    /// no interference awareness, no safety layer and no repair.
    Apf,
}

impl Controller {
    /// Lower-case name, as used on the command line and in `summary.json`.
    pub fn name(&self) -> &'static str {
        match self {
            Controller::Cmufc => "cmufc",
            Controller::Apf => "apf",
        }
    }
}

/// A resolved mission (no random ranges left).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mission {
    /// Geodetic origin of the shared local NED frame.
    pub origin: GeoOrigin,
    /// Flight altitude H above the origin (and the ground sources), metres (Eq. 7).
    pub altitude_m: f64,
    /// Start of the formation centre, local NED, metres.
    pub start: Ne,
    /// Target of the formation centre, local NED, metres.
    pub target: Ne,
    /// Number of UAVs M.
    pub uavs: usize,
    /// Formation shape.
    pub shape: Shape,
    /// Designed topology.
    pub topology: Topology,
    /// Nominal neighbour spacing (scale 1), metres.
    pub spacing_m: f64,
    /// Smallest allowed neighbour spacing, metres (lower bound of adaptive scaling).
    pub min_spacing_m: f64,
    /// Known obstacles.
    pub obstacles: Vec<Obstacle>,
    /// Known ground interferers.
    pub interferers: Vec<Interferer>,
    /// A UAV within this distance of its final slot counts as arrived, metres.
    pub arrival_radius_m: f64,
    /// Control law.
    pub controller: Controller,
    /// Law parameters.
    pub law: LawParams,
    /// Channel parameters.
    pub channel: ChannelParams,
    /// Where each slot's vehicle takes off, in slot order, local NE metres; then it
    /// assembles into the formation (`crate::assembly`). Empty: each takes off beneath its
    /// start slot, and there is nothing to assemble.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub homes: Vec<Ne>,
    /// Sense the interference (docs/algorithm.md §3.26): every member shares its radio's
    /// floor where it measures it (`gossip::FloorShare`), and the law takes R_c from the
    /// sources located in them (`radiomap`), `interferers` being the prior. False: R_c
    /// from `interferers` alone.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub sense_interference: bool,
}

impl Mission {
    /// A warning when the swarm status cannot carry news across this formation: news of
    /// its far side arrives, at least, older than the largest age a status can say, on the
    /// best radio (noise-limited R_c, Eq. 10) at `peer_hz` ([`crate::gossip::far_news_age_s`]).
    /// Vehicles there are then never heard of and are taken for lost, again and again (a
    /// 1000-vehicle line at R_c 198 m: 1.8 million reassignments and 138 l_min violations,
    /// docs/scale.md).
    pub fn gossip_depth_warning(&self, peer_hz: f64) -> Option<String> {
        let f =
            crate::formation::Formation::new(self.shape, self.topology, self.uavs, self.spacing_m);
        let rc = crate::channel::Channel::new(&self.channel).comm_range_for(0.0);
        let age = crate::gossip::far_news_age_s(self.uavs, 2.0 * f.radius(), rc, peer_hz);
        let most = crate::agent::NEWS_HORIZON_S;
        (age > most).then(|| {
            format!(
                "news of the far side of this {}-vehicle formation ({:.0} m across, R_c {rc:.0} m) \
                 arrives at least {age:.0} s old, beyond the {most:.1} s a swarm status can carry: \
                 vehicles there will be taken for lost (docs/scale.md)",
                self.uavs,
                2.0 * f.radius()
            )
        })
    }

    /// Checks the mission's values; the error names the key.
    pub fn validate(&self) -> Result<(), ParamError> {
        let bad = |key: &str, reason: String| ParamError {
            key: key.to_string(),
            reason,
        };
        if !self.origin.is_valid() {
            return Err(bad("origin", "latitude/longitude out of range".into()));
        }
        if !(self.altitude_m.is_finite() && self.altitude_m > 0.0 && self.altitude_m <= 5000.0) {
            return Err(bad(
                "altitude_m",
                format!("{} is not in (0, 5000]", self.altitude_m),
            ));
        }
        for (k, v) in [("start", self.start), ("target", self.target)] {
            if !(v.x.is_finite() && v.y.is_finite() && v.norm() < 1e6) {
                return Err(bad(
                    k,
                    "must be finite and within 1000 km of the origin".into(),
                ));
            }
        }
        let most = crate::swarm_id::MAX_VEHICLES;
        if !(1..=most).contains(&self.uavs) {
            return Err(bad("uavs", format!("{} is not in [1, {most}]", self.uavs)));
        }
        if !(self.spacing_m.is_finite() && self.spacing_m > 0.0) {
            return Err(bad("spacing_m", "must be > 0".into()));
        }
        if !(self.min_spacing_m.is_finite()
            && self.min_spacing_m > 0.0
            && self.min_spacing_m <= self.spacing_m)
        {
            return Err(bad("min_spacing_m", "must be in (0, spacing_m]".into()));
        }
        if self.min_spacing_m < self.law.l_min {
            return Err(bad(
                "min_spacing_m",
                format!("{} is below l_min = {}", self.min_spacing_m, self.law.l_min),
            ));
        }
        for (i, o) in self.obstacles.iter().enumerate() {
            if !(o.center.x.is_finite() && o.center.y.is_finite() && o.radius > 0.0) {
                return Err(bad(
                    &format!("obstacles[{i}]"),
                    "needs a finite centre and radius > 0".into(),
                ));
            }
        }
        for (i, s) in self.interferers.iter().enumerate() {
            if !(s.pos.x.is_finite() && s.pos.y.is_finite() && s.power_dbm.is_finite()) {
                return Err(bad(
                    &format!("interferers[{i}]"),
                    "needs a finite position and power".into(),
                ));
            }
        }
        if !(self.arrival_radius_m.is_finite() && self.arrival_radius_m > 0.0) {
            return Err(bad("arrival_radius_m", "must be > 0".into()));
        }
        self.law.validate("law.")?;
        self.channel.validate("channel.")?;
        Ok(())
    }
}
