//! The world's radio, apart from what the mission is told of it (docs/algorithm.md §3.26).
//!
//! A scenario's `[[interferers]]` are in the world; `known = false` keeps one out of the
//! mission, `mission_power_dbm` tells the mission another power. `[world]` gives the true
//! channel where it differs from the law's model: the ground-to-UAV path-loss exponent and
//! log-normal shadowing, spatially correlated. The simulator's radio and every metric use
//! the world's R_c ([`World::comm_range`]); the law uses the mission's.

use cmufc_core::channel::{Channel, Interferer, dbm_to_mw, mw_to_dbm};
use cmufc_core::geo::{Ne, ne};
use cmufc_core::linkq::LinkReport;
use cmufc_core::params::ChannelParams;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Plane waves summed into one interferer's shadowing field.
const WAVES: usize = 64;

/// Standard deviation of a radio's measurement noise on a level it reports, dB.
pub const REPORT_NOISE_DB: f64 = 1.0;

/// Period of the radio's link reports, s.
pub const REPORT_PERIOD_S: f64 = 0.5;

/// `[world]`: the true channel where it differs from the model the law assumes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldSpec {
    /// The true ground-to-UAV path-loss exponent of Eq. 5 (default: `[channel]
    /// alpha_ground`, the model's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub alpha_ground: Option<f64>,
    /// Standard deviation of the log-normal shadowing on each interferer's path to a UAV,
    /// dB (default 0: none).
    pub shadowing_db: f64,
    /// Distance over which the shadowing decorrelates to 1/e (Gudmundson's exponential
    /// correlation), metres.
    pub shadowing_decorrelation_m: f64,
}

impl Default for WorldSpec {
    fn default() -> Self {
        Self {
            alpha_ground: None,
            shadowing_db: 0.0,
            shadowing_decorrelation_m: 50.0,
        }
    }
}

impl WorldSpec {
    /// Checks the ranges; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        if let Some(a) = self.alpha_ground
            && !(1.5..=6.0).contains(&a)
        {
            return Err(format!("world.alpha_ground: {a} is outside [1.5, 6]"));
        }
        if !(0.0..=20.0).contains(&self.shadowing_db) {
            return Err(format!(
                "world.shadowing_db: {} is outside [0, 20]",
                self.shadowing_db
            ));
        }
        if !(1.0..=1e4).contains(&self.shadowing_decorrelation_m) {
            return Err(format!(
                "world.shadowing_decorrelation_m: {} is outside [1, 10000]",
                self.shadowing_decorrelation_m
            ));
        }
        Ok(())
    }
}

/// What the mission is told of the world's interference (`--interference`, `[sim]
/// interference`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Knowledge {
    /// The world's interferers at their true powers, and its path-loss exponent (not the
    /// shadowing, which nobody could write down).
    Oracle,
    /// The `known` interferers at their `mission_power_dbm`, as a field user writes them.
    #[default]
    Configured,
    /// No interferer: the same law, with the R_c of a world without interference.
    Blind,
    /// As `Configured`, and the daemons sense the interference (`[mission]
    /// sense_interference`): the configured interferers are their prior.
    Sensed,
}

impl Knowledge {
    /// Its name, as the flag spells it.
    pub fn name(self) -> &'static str {
        match self {
            Knowledge::Oracle => "oracle",
            Knowledge::Configured => "configured",
            Knowledge::Blind => "blind",
            Knowledge::Sensed => "sensed",
        }
    }
}

/// One interferer of the world, and what the mission may be told of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldInterferer {
    /// Where it is and its true power.
    pub truth: Interferer,
    /// Whether the mission's config lists it.
    pub known: bool,
    /// The power the mission's config gives it, dBm.
    pub mission_power_dbm: f64,
}

/// One interferer's shadowing field in dB: a sum of [`WAVES`] random plane waves, a
/// stationary Gaussian field with the spec's variance whose wave numbers are drawn from the
/// 2-D spectrum of an exponential correlation over the decorrelation distance.
#[derive(Debug, Clone, PartialEq)]
struct Shadowing {
    /// (wave vector rad/m, phase rad).
    waves: Vec<(Ne, f64)>,
    /// Amplitude of each wave, dB: sigma * sqrt(2 / WAVES).
    amp_db: f64,
}

impl Shadowing {
    fn new(sigma_db: f64, decorrelation_m: f64, rng: &mut ChaCha8Rng) -> Self {
        let waves = (0..WAVES)
            .map(|_| {
                // |k| from the radial spectrum of exp(-d / d_c) in 2-D:
                // F(k) = 1 - (1 + (d_c k)^2)^(-1/2).
                let u: f64 = rng.random_range(0.0..0.999f64);
                let k = ((1.0 / (1.0 - u)).powi(2) - 1.0).sqrt() / decorrelation_m;
                let dir = rng.random_range(0.0..std::f64::consts::TAU);
                let phase = rng.random_range(0.0..std::f64::consts::TAU);
                (ne(k * dir.cos(), k * dir.sin()), phase)
            })
            .collect();
        Self {
            waves,
            amp_db: sigma_db * (2.0 / WAVES as f64).sqrt(),
        }
    }

    /// The shadowing at `p` (NED, metres), dB.
    fn at(&self, p: Ne) -> f64 {
        self.amp_db
            * self
                .waves
                .iter()
                .map(|(k, phase)| (k.dot(&p) + phase).cos())
                .sum::<f64>()
    }
}

/// The world's radio: every interferer at its true power, the true channel, and each
/// interferer's shadowing.
#[derive(Debug, Clone)]
pub struct World {
    /// The interferers, with what the mission may be told of each.
    pub interferers: Vec<WorldInterferer>,
    /// The true channel's parameters.
    pub channel: ChannelParams,
    /// Flight altitude above the ground sources, metres.
    altitude_m: f64,
    model: Channel,
    shadowing: Vec<Shadowing>,
    /// Each interferer's true power, mW.
    power_mw: Vec<f64>,
    /// What it was built from (`world.json`).
    spec: WorldSpec,
    seed: u64,
}

/// `world.json`, which `cmufc sim` writes beside the logs: the world a simulated run flew,
/// so that `cmufc review` can draw the true R_c and the true interferers against what the
/// daemons knew. No daemon reads it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldFile {
    /// The interferers, with what the mission was told of each.
    pub interferers: Vec<WorldInterferer>,
    /// The true channel.
    pub channel: ChannelParams,
    /// The `[world]` it was built with.
    pub spec: WorldSpec,
    /// Flight altitude above the ground sources, m.
    pub altitude_m: f64,
    /// The seed of its shadowing.
    pub seed: u64,
}

impl WorldFile {
    /// The world again, shadowing included.
    pub fn world(&self) -> World {
        World::new(
            self.interferers.clone(),
            &self.channel,
            &self.spec,
            self.altitude_m,
            self.seed,
        )
    }
}

impl World {
    /// The world of one resolved run. `seed` draws the shadowing (apart from the layout's
    /// stream, so that a scenario without shadowing resolves as before).
    pub fn new(
        interferers: Vec<WorldInterferer>,
        channel: &ChannelParams,
        spec: &WorldSpec,
        altitude_m: f64,
        seed: u64,
    ) -> Self {
        let mut channel = channel.clone();
        if let Some(a) = spec.alpha_ground {
            channel.alpha_ground = a;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5ad0_77ed_c0ff_ee00);
        let shadowing = if spec.shadowing_db > 0.0 {
            interferers
                .iter()
                .map(|_| {
                    Shadowing::new(spec.shadowing_db, spec.shadowing_decorrelation_m, &mut rng)
                })
                .collect()
        } else {
            Vec::new()
        };
        Self {
            model: Channel::new(&channel),
            power_mw: interferers
                .iter()
                .map(|i| dbm_to_mw(i.truth.power_dbm))
                .collect(),
            interferers,
            channel,
            altitude_m,
            shadowing,
            spec: spec.clone(),
            seed,
        }
    }

    /// The world a mission describes in full: its interferers, all known at their powers,
    /// and its channel, without shadowing (the field configs' world, `cmufc sitl
    /// --configs`).
    pub fn of_mission(m: &cmufc_core::mission::Mission) -> Self {
        let interferers = m
            .interferers
            .iter()
            .map(|&i| WorldInterferer {
                truth: i,
                known: true,
                mission_power_dbm: i.power_dbm,
            })
            .collect();
        Self::new(
            interferers,
            &m.channel,
            &WorldSpec::default(),
            m.altitude_m,
            0,
        )
    }

    /// The interferers the mission is told of under `k`, and the channel it assumes.
    pub fn told(&self, k: Knowledge, assumed: &ChannelParams) -> (Vec<Interferer>, ChannelParams) {
        match k {
            Knowledge::Oracle => (
                self.interferers.iter().map(|i| i.truth).collect(),
                ChannelParams {
                    alpha_ground: self.channel.alpha_ground,
                    ..assumed.clone()
                },
            ),
            Knowledge::Configured | Knowledge::Sensed => (
                self.interferers
                    .iter()
                    .filter(|i| i.known)
                    .map(|i| Interferer {
                        pos: i.truth.pos,
                        power_dbm: i.mission_power_dbm,
                    })
                    .collect(),
                assumed.clone(),
            ),
            Knowledge::Blind => (Vec::new(), assumed.clone()),
        }
    }

    /// Whether the mission is told all of the world under `Configured`: every interferer
    /// known at its true power, the true path-loss exponent and no shadowing.
    pub fn fully_configured(&self, assumed: &ChannelParams) -> bool {
        self.shadowing.is_empty()
            && self.channel.alpha_ground == assumed.alpha_ground
            && self
                .interferers
                .iter()
                .all(|i| i.known && i.mission_power_dbm == i.truth.power_dbm)
    }

    /// Whether the world has shadowing (which no mission is told).
    pub fn has_shadowing(&self) -> bool {
        !self.shadowing.is_empty()
    }

    /// Whether a mission told `k` of this world still flies a different channel.
    pub fn differs_from_told(&self, k: Knowledge, assumed: &ChannelParams) -> bool {
        match k {
            Knowledge::Oracle => self.has_shadowing(),
            Knowledge::Configured | Knowledge::Sensed => !self.fully_configured(assumed),
            Knowledge::Blind => !self.interferers.is_empty(),
        }
    }

    /// Total interference at `p` (Eq. 9 with each source's shadowing), mW.
    pub fn interference_mw(&self, p: Ne) -> f64 {
        self.interferers
            .iter()
            .enumerate()
            .map(|(k, i)| {
                let power = match self.shadowing.get(k) {
                    Some(s) => dbm_to_mw(i.truth.power_dbm + s.at(p)),
                    None => self.power_mw[k],
                };
                self.model
                    .interference_mw((p - i.truth.pos).norm(), self.altitude_m, power)
            })
            .sum()
    }

    /// What `world.json` holds of this world.
    pub fn to_file(&self) -> WorldFile {
        WorldFile {
            interferers: self.interferers.clone(),
            channel: self.channel.clone(),
            spec: self.spec.clone(),
            altitude_m: self.altitude_m,
            seed: self.seed,
        }
    }

    /// The true R_c (Eq. 10) of a UAV at `p`, metres.
    pub fn comm_range(&self, p: Ne) -> f64 {
        self.model.comm_range_for(self.interference_mw(p))
    }

    /// The true noise-plus-interference floor at `p`, dBm.
    pub fn floor_dbm(&self, p: Ne) -> f64 {
        mw_to_dbm(dbm_to_mw(self.channel.noise_dbm) + self.interference_mw(p))
    }

    /// What the radio of a UAV at `own` reports ([`LinkReport`]): its floor, and the RSSI
    /// of each peer in `heard` (identity, position), as a real radio measures them:
    /// [`REPORT_NOISE_DB`] of measurement noise, rounded to whole dB.
    pub fn report(
        &self,
        own: Ne,
        heard: impl Iterator<Item = (cmufc_core::swarm_id::SwarmId, Ne)>,
        rng: &mut ChaCha8Rng,
    ) -> LinkReport {
        let mut measure = |v: f64| {
            let (a, b): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random_range(0.0..1.0));
            let gauss = (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos();
            (v + REPORT_NOISE_DB * gauss).round()
        };
        let floor = measure(self.floor_dbm(own));
        let rssi = heard
            .map(|(id, p)| {
                let r = mw_to_dbm(self.model.uav_rx_power_mw((p - own).norm()));
                (id, measure(r))
            })
            .collect();
        LinkReport {
            floor_dbm: Some(floor),
            rssi,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world(spec: &WorldSpec, known: bool, mission_power: f64) -> World {
        let i = WorldInterferer {
            truth: Interferer {
                pos: ne(0.0, 0.0),
                power_dbm: 36.0,
            },
            known,
            mission_power_dbm: mission_power,
        };
        World::new(vec![i], &ChannelParams::default(), spec, 100.0, 7)
    }

    #[test]
    fn without_shadowing_the_world_is_the_model() {
        let w = world(&WorldSpec::default(), true, 36.0);
        let ch = Channel::new(&ChannelParams::default());
        let src = [cmufc_core::channel::InterfererMw::from(
            &w.interferers[0].truth,
        )];
        for d in [0.0, 100.0, 400.0, 1500.0] {
            let p = ne(d, 30.0);
            let (a, b) = (w.comm_range(p), ch.comm_range(p, 100.0, &src));
            assert!((a - b).abs() < 1e-9 * b, "{d}: {a} {b}");
        }
        assert!(w.fully_configured(&ChannelParams::default()));
    }

    #[test]
    fn what_the_mission_is_told() {
        let w = world(&WorldSpec::default(), false, 30.0);
        let c = ChannelParams::default();
        assert!(w.told(Knowledge::Configured, &c).0.is_empty());
        assert!(w.told(Knowledge::Blind, &c).0.is_empty());
        assert_eq!(w.told(Knowledge::Oracle, &c).0[0].power_dbm, 36.0);
        let w = world(&WorldSpec::default(), true, 30.0);
        assert_eq!(w.told(Knowledge::Configured, &c).0[0].power_dbm, 30.0);
        assert!(!w.fully_configured(&c));
    }

    #[test]
    fn shadowing_has_its_variance_and_decorrelates_over_its_distance() {
        let spec = WorldSpec {
            shadowing_db: 6.0,
            shadowing_decorrelation_m: 50.0,
            ..WorldSpec::default()
        };
        // Over many fields (seeds), at two points d apart: the variance, and the
        // correlation at 0, 50 and 300 m (exp(-d/50): 1, 0.37, 0.0025).
        let corr = |d: f64| {
            let (mut sa, mut sb, mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0, 0.0, 0.0);
            let n = 2000;
            for seed in 0..n {
                let w = World::new(
                    world(&spec, true, 36.0).interferers,
                    &ChannelParams::default(),
                    &spec,
                    100.0,
                    seed,
                );
                let (a, b) = (
                    w.shadowing[0].at(ne(10.0, 20.0)),
                    w.shadowing[0].at(ne(10.0 + d, 20.0)),
                );
                (sa, sb, sab, saa, sbb) = (sa + a, sb + b, sab + a * b, saa + a * a, sbb + b * b);
            }
            let n = n as f64;
            let (ma, mb) = (sa / n, sb / n);
            let (va, vb) = (saa / n - ma * ma, sbb / n - mb * mb);
            (va.sqrt(), (sab / n - ma * mb) / (va * vb).sqrt())
        };
        let (sd, c0) = corr(0.0);
        assert!((sd - 6.0).abs() < 0.4, "sd {sd}");
        assert!((c0 - 1.0).abs() < 1e-9);
        let (_, c50) = corr(50.0);
        assert!((c50 - (-1.0f64).exp()).abs() < 0.1, "at 50 m: {c50}");
        let (_, c300) = corr(300.0);
        assert!(c300.abs() < 0.1, "at 300 m: {c300}");
    }

    #[test]
    fn bad_world_values_are_refused_by_name() {
        let bad = WorldSpec {
            shadowing_db: -1.0,
            ..WorldSpec::default()
        };
        assert!(bad.validate().unwrap_err().contains("world.shadowing_db"));
        let bad = WorldSpec {
            alpha_ground: Some(9.0),
            ..WorldSpec::default()
        };
        assert!(bad.validate().unwrap_err().contains("world.alpha_ground"));
    }

    #[test]
    fn world_json_builds_the_same_world() {
        let spec = WorldSpec {
            shadowing_db: 4.0,
            ..WorldSpec::default()
        };
        let i = WorldInterferer {
            truth: Interferer {
                pos: ne(-100.0, 550.0),
                power_dbm: 29.0,
            },
            known: true,
            mission_power_dbm: 23.0,
        };
        let w = World::new(vec![i], &ChannelParams::default(), &spec, 100.0, 7);
        let text = serde_json::to_string(&w.to_file()).unwrap();
        let back: WorldFile = serde_json::from_str(&text).unwrap();
        let w2 = back.world();
        for p in [ne(0.0, 0.0), ne(-80.0, 500.0), ne(120.0, 900.0)] {
            assert_eq!(w.comm_range(p), w2.comm_range(p));
        }
    }
}
