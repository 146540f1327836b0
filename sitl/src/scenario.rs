//! Scenario files: the world, the formation and the mission, in TOML.
//!
//! Any number in a placement may be fixed (`radius_m = 40`) or a range that `--seed`
//! samples (`radius_m = [30, 50]`), as the paper's "randomly initialize" does. Sampled
//! layouts are feasible by construction (see [`Scenario::resolve`]). Schema:
//! `docs/scenarios.md`. Unknown keys are errors; every error names the file, the key and
//! the reason.

use cmufc_core::channel::Interferer;
use cmufc_core::formation::{Formation, Shape, Topology};
use cmufc_core::geo::{GeoOrigin, Ne, ne};
use cmufc_core::law::LawContext;
use cmufc_core::mission::{Controller, Mission};
use cmufc_core::params::{ChannelParams, LawParams};
use cmufc_core::sapf::Obstacle;
use cmufc_core::swarm_id::{MAX_VEHICLES, SwarmId};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Deserializer, Serialize};

mod homes;
pub use homes::{HomeLayout, Homes};
use std::path::{Path, PathBuf};

/// A value that is either fixed or sampled uniformly from `[lo, hi]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Sample {
    /// A fixed value.
    Fixed(f64),
    /// A uniform range `[lo, hi]`.
    Range(f64, f64),
}

impl Sample {
    fn draw(&self, rng: &mut ChaCha8Rng) -> f64 {
        match *self {
            Sample::Fixed(v) => v,
            Sample::Range(a, b) if b > a => rng.random_range(a..b),
            Sample::Range(a, _) => a,
        }
    }
    fn check(&self, key: &str, lo: f64, hi: f64) -> Result<(), String> {
        let (a, b) = match *self {
            Sample::Fixed(v) => (v, v),
            Sample::Range(a, b) => (a, b),
        };
        if !(a.is_finite() && b.is_finite()) {
            return Err(format!("{key}: must be finite"));
        }
        if a > b {
            return Err(format!("{key}: range [{a}, {b}] has lo > hi"));
        }
        if a < lo || b > hi {
            return Err(format!(
                "{key}: {a}..{b} is outside the valid range [{lo}, {hi}]"
            ));
        }
        Ok(())
    }
}

impl<'de> Deserialize<'de> for Sample {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Sample;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a number or a range [lo, hi]")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Sample, E> {
                Ok(Sample::Fixed(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Sample, E> {
                Ok(Sample::Fixed(v as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Sample, E> {
                Ok(Sample::Fixed(v as f64))
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut s: A) -> Result<Sample, A::Error> {
                let lo: f64 = s
                    .next_element()?
                    .ok_or_else(|| serde::de::Error::custom("range needs two numbers [lo, hi]"))?;
                let hi: f64 = s
                    .next_element()?
                    .ok_or_else(|| serde::de::Error::custom("range needs two numbers [lo, hi]"))?;
                if s.next_element::<f64>()?.is_some() {
                    return Err(serde::de::Error::custom(
                        "range takes exactly two numbers [lo, hi]",
                    ));
                }
                Ok(Sample::Range(lo, hi))
            }
        }
        d.deserialize_any(V)
    }
}

/// `[swarm]`: the formation and the mission.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SwarmSpec {
    /// Number of UAVs M, [1, 255].
    pub uavs: usize,
    /// Formation shape: "v", "line", "wedge", "grid" or "nestedv".
    #[serde(default = "default_shape")]
    pub shape: Shape,
    /// Designed topology: "string", "ring", "tree" or "star".
    #[serde(default = "default_topology")]
    pub topology: Topology,
    /// Nominal neighbour spacing, metres.
    pub spacing_m: f64,
    /// Smallest neighbour spacing adaptive scaling may use, metres (>= l_min).
    pub min_spacing_m: f64,
    /// Flight altitude H, metres above the origin.
    #[serde(default = "default_altitude")]
    pub altitude_m: f64,
    /// Start of the formation centre [north, east], metres.
    pub start: [f64; 2],
    /// Target of the formation centre [north, east], metres.
    pub target: [f64; 2],
    /// Arrival radius around each final slot, metres.
    #[serde(default = "default_arrival")]
    pub arrival_radius_m: f64,
    /// First system id (bank 0, 1-254); vehicle k gets the k-th id from it: `first_sysid +
    /// k` up to 254, then on into bank 1 and so on (`cmufc_core::swarm_id`).
    #[serde(default = "default_first_sysid")]
    pub first_sysid: u8,
    /// Random offset of each vehicle from its start slot, metres (0 = exactly in slot).
    #[serde(default)]
    pub start_jitter_m: f64,
    /// Where the vehicles take off: beneath their start slots (default), or from homes
    /// that they assemble from (docs/algorithm.md §3.23).
    #[serde(default)]
    pub homes: Homes,
    /// Spacing of a "row" or "grid" of homes, metres. Default 20.
    #[serde(default = "default_home_spacing")]
    pub home_spacing_m: f64,
}

fn default_home_spacing() -> f64 {
    20.0
}
fn default_shape() -> Shape {
    Shape::V
}
fn default_topology() -> Topology {
    Topology::Tree
}
fn default_altitude() -> f64 {
    100.0
}
fn default_arrival() -> f64 {
    10.0
}
fn default_first_sysid() -> u8 {
    1
}

/// `[[obstacles]]`: one or `count` disc obstacles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    /// How many obstacles this entry places (default 1).
    #[serde(default = "one")]
    pub count: usize,
    /// Centre north, metres (fixed or range).
    pub north_m: Sample,
    /// Centre east, metres (fixed or range).
    pub east_m: Sample,
    /// Radius r_o, metres (fixed or range).
    pub radius_m: Sample,
}

/// `[[interferers]]`: one or `count` ground interferers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InterfererSpec {
    /// How many interferers this entry places (default 1).
    #[serde(default = "one")]
    pub count: usize,
    /// North, metres (fixed or range).
    pub north_m: Sample,
    /// East, metres (fixed or range).
    pub east_m: Sample,
    /// Transmit power P_k, dBm (fixed or range).
    pub power_dbm: Sample,
    /// Whether the mission's config lists it (default true). `false`: in the world only
    /// (docs/algorithm.md §3.26).
    #[serde(default = "yes")]
    pub known: bool,
    /// The power the mission's config gives it, dBm (default: the true `power_dbm`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mission_power_dbm: Option<Sample>,
}
fn yes() -> bool {
    true
}
fn one() -> usize {
    1
}

/// `[vehicle]`: the SITL vehicle model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleSpec {
    /// The horizontal response: fitted to a real autopilot, `arducopter` or `px4`
    /// (`dynamics`, docs/algorithm.md §3.20), or `ideal` (the first-order lag below, Table
    /// 1). Default `auto`: the fitted model of the autopilot flown (`[sim] autopilot`,
    /// `--autopilot`).
    pub model: crate::dynamics::ModelKind,
    /// First-order velocity response time constant, seconds (`ideal`'s horizontal
    /// response, and the vertical one of every model).
    pub response_lag_s: f64,
    /// Largest speed the airframe can fly, m/s. Default 30 (Table 1's v_max); independent
    /// of `[law] v_max`, so a law can be tested against a slower airframe.
    pub v_max: f64,
    /// Largest acceleration, m/s^2. Default 30 (Table 1's a_max); independent of `[law]`.
    pub a_max: f64,
    /// With no setpoint for this long the vehicle brakes to a hover, seconds.
    pub setpoint_timeout_s: f64,
    /// What a PX4 FC does when its companion falls silent (`COM_OBL_RC_ACT`, at once after
    /// `COM_OF_LOSS_T`): `hold` (default), `land` or `return` (home at
    /// `MPC_XY_CRUISE` = 5 m/s, then land). ArduPilot's GUIDED only stops: `hold`.
    pub failsafe: crate::personality::LossAction,
}
impl VehicleSpec {
    /// This vehicle as flown under `autopilot`: `model = "auto"` resolved.
    pub fn for_autopilot(&self, autopilot: crate::personality::Autopilot) -> Self {
        Self {
            model: self.model.for_autopilot(autopilot),
            ..self.clone()
        }
    }

    /// The parameters its FC answers (PARAM_REQUEST_READ) with, as `autopilot`: the fitted
    /// models fly the stock configuration ([`crate::personality::stock_params`]); `ideal`
    /// reports what its own figures imply: acceleration `a_max` (PX4: the tilt that
    /// gives it), a shaping delay of `response_lag_s` (its stop from v takes
    /// `response_lag_s * v`) and the speed limit `v_max`.
    pub fn fc_params(&self, autopilot: crate::personality::Autopilot) -> Vec<(String, f32)> {
        use crate::dynamics::ModelKind;
        use crate::personality::{Autopilot, stock_params};
        if self.model.for_autopilot(autopilot) != ModelKind::Ideal {
            return stock_params(autopilot);
        }
        let tau = self.response_lag_s.max(1e-3);
        let p: Vec<(&str, f64)> = match autopilot {
            Autopilot::ArduPilot => vec![
                ("WPNAV_ACCEL", self.a_max * 100.0),
                // 2 a / j = tau.
                ("PSC_JERK_XY", 2.0 * self.a_max / tau),
            ],
            Autopilot::Px4 => {
                // 1 / (P + k) + k / I = tau, with I at its largest.
                let (k, i) = (cmufc_core::fc_session::PX4_DRAG_PER_S, 60.0);
                let p = (1.0 / (tau - k / i).max(1e-3) - k).max(0.1);
                vec![
                    (
                        "MPC_TILTMAX_AIR",
                        (self.a_max / 9.80665).atan().to_degrees().min(89.0),
                    ),
                    ("MPC_XY_VEL_P_ACC", p),
                    ("MPC_XY_VEL_I_ACC", i),
                    ("MPC_XY_VEL_MAX", self.v_max),
                ]
            }
        };
        p.into_iter()
            .map(|(n, v)| (n.to_string(), v as f32))
            .collect()
    }
}

impl Default for VehicleSpec {
    fn default() -> Self {
        Self {
            model: crate::dynamics::ModelKind::Auto,
            response_lag_s: 0.3,
            v_max: 30.0,
            a_max: 30.0,
            setpoint_timeout_s: 1.0,
            failsafe: crate::personality::LossAction::Hold,
        }
    }
}

/// `[sim]`: rates and limits of the lockstep simulation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimSpec {
    /// Physics step, seconds. The FC streams its position every step.
    pub physics_dt_s: f64,
    /// Control rate of each daemon, Hz (a whole divisor of the physics rate).
    pub control_hz: f64,
    /// Rate at which each daemon publishes its position to its peers, Hz.
    pub peer_hz: f64,
    /// Simulated time limit, seconds.
    pub duration_s: f64,
    /// Trace logging rate, Hz.
    pub trace_hz: f64,
    /// SINR margin over the threshold above which the radio loses nothing, dB. Below it the
    /// frame loss grows linearly to 50% at the threshold; beyond R_c every frame is lost.
    pub radio_fade_margin_db: f64,
    /// The FC personality every vehicle flies: `"px4"` (default) or `"ardupilot"`.
    pub autopilot: crate::personality::Autopilot,
    /// MAVLink 2 signing on the simulated radio (`crate::sim`, "Signing"): every peer frame
    /// is signed with one formation key and verified by each receiver, which refuses the
    /// unsigned, the wrongly signed and the replayed before its companion. Off by default
    /// (and then left out when the scenario is written back).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub signing: bool,
    /// Each vehicle's FC positions forwarded to the radio at the peer rate, as a router on
    /// its companion board does (mavlink-router, docs/deploy.md): from component 1, unsigned,
    /// and on after its daemon died (a `companion_dead` or `daemon_restart` fault), not
    /// with its FC link down. Off by default.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub forward_fc: bool,
    /// What the mission is told of the world's interference: `"configured"` (default: the
    /// `known` interferers at their `mission_power_dbm`), `"oracle"` or `"blind"`
    /// (`crate::world::Knowledge`, docs/algorithm.md §3.26).
    #[serde(skip_serializing_if = "is_configured")]
    pub interference: crate::world::Knowledge,
}
fn is_configured(k: &crate::world::Knowledge) -> bool {
    *k == crate::world::Knowledge::Configured
}
impl Default for SimSpec {
    fn default() -> Self {
        Self {
            physics_dt_s: 0.025,
            control_hz: 20.0,
            peer_hz: 10.0,
            duration_s: 600.0,
            trace_hz: 10.0,
            radio_fade_margin_db: 3.0,
            autopilot: crate::personality::Autopilot::Px4,
            signing: false,
            forward_fc: false,
            interference: crate::world::Knowledge::Configured,
        }
    }
}

/// A scenario file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name, used in output folder names.
    pub name: String,
    /// One line on what the scenario shows.
    #[serde(default)]
    pub description: String,
    /// Default seed for sampled ranges.
    #[serde(default)]
    pub seed: u64,
    /// Geodetic origin of the local frame.
    #[serde(default)]
    pub origin: GeoOrigin,
    /// Formation and mission.
    pub swarm: SwarmSpec,
    /// Obstacles.
    #[serde(default)]
    pub obstacles: Vec<ObstacleSpec>,
    /// Interferers.
    #[serde(default)]
    pub interferers: Vec<InterfererSpec>,
    /// The true channel where it differs from the law's (`crate::world`).
    #[serde(default)]
    pub world: crate::world::WorldSpec,
    /// Law parameters (defaults: Table 1 and docs/algorithm.md).
    #[serde(default)]
    pub law: LawParams,
    /// Channel parameters.
    #[serde(default)]
    pub channel: ChannelParams,
    /// SITL vehicle model.
    #[serde(default)]
    pub vehicle: VehicleSpec,
    /// Simulation settings.
    #[serde(default)]
    pub sim: SimSpec,
    /// Injected faults (see [`crate::faults`]).
    #[serde(default)]
    pub faults: Vec<crate::faults::FaultSpec>,
}

/// A scenario error: the file, and what is wrong where.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("{file}: cannot read")]
    Io {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// TOML syntax, an unknown key, or a value of the wrong type.
    #[error("{file}: {message}")]
    Parse {
        /// The file.
        file: PathBuf,
        /// The parser's message: line, column, key and reason.
        message: String,
    },
    /// A value out of range.
    #[error("{file}: {message}")]
    Invalid {
        /// The file.
        file: PathBuf,
        /// Key and reason.
        message: String,
    },
    /// No feasible layout could be sampled.
    #[error("{file}: {message}")]
    Infeasible {
        /// The file.
        file: PathBuf,
        /// What could not be placed.
        message: String,
    },
}

/// A scenario with every random value drawn.
#[derive(Debug, Clone)]
pub struct Resolved {
    /// The mission (controller set by the caller).
    pub mission: Mission,
    /// Start position of each vehicle [north, east], metres, in slot order.
    pub spawn: Vec<Ne>,
    /// Identity of each vehicle (`swarm_id`: bank and system id), in slot order.
    pub ids: Vec<SwarmId>,
    /// The seed it was drawn with.
    pub seed: u64,
    /// The world's radio: the true interferers and channel (the mission has what it is
    /// told of them, `[sim] interference`).
    pub world: crate::world::World,
}

impl Scenario {
    /// The vehicles' identities in slot order: consecutive system ids from
    /// `swarm.first_sysid`, on into the next bank after 254 (`swarm_id`). None if they
    /// would leave the banks.
    pub fn ids(&self) -> Option<Vec<SwarmId>> {
        let first = SwarmId::new(0, self.swarm.first_sysid)?;
        (0..self.swarm.uavs)
            .map(|k| SwarmId::nth(first, k))
            .collect()
    }

    /// Reads and validates a scenario file.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            file: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses and validates scenario text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ScenarioError> {
        let s: Scenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            file: path.to_path_buf(),
            message: e.to_string().trim_end().to_string(),
        })?;
        s.validate().map_err(|message| {
            let key = message.split(": ").next().unwrap_or("");
            let message = match cmufc_core::params::locate_key(text, key) {
                Some(line) if !key.contains(' ') => format!("line {line}: {message}"),
                _ => message,
            };
            ScenarioError::Invalid {
                file: path.to_path_buf(),
                message,
            }
        })?;
        Ok(s)
    }

    fn validate(&self) -> Result<(), String> {
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_".contains(c))
        {
            return Err(format!(
                "name: {:?} must be non-empty letters, digits, '-' or '_'",
                self.name
            ));
        }
        let sw = &self.swarm;
        if !(sw.home_spacing_m.is_finite() && sw.home_spacing_m > 0.0) {
            return Err("swarm.home_spacing_m: must be > 0".into());
        }
        if let Homes::Points(p) = &sw.homes
            && p.len() != sw.uavs
        {
            return Err(format!(
                "swarm.homes: {} points for {} vehicles",
                p.len(),
                sw.uavs
            ));
        }
        if !(1..=MAX_VEHICLES).contains(&sw.uavs) {
            return Err(format!(
                "swarm.uavs: {} is outside [1, {MAX_VEHICLES}] (4 banks of 254 system ids)",
                sw.uavs
            ));
        }
        if self.ids().is_none() {
            return Err(format!(
                "swarm.first_sysid: {} and {} vehicles leave the 4 banks of system ids 1-254",
                sw.first_sysid, sw.uavs
            ));
        }
        if !(sw.start_jitter_m.is_finite() && sw.start_jitter_m >= 0.0) {
            return Err("swarm.start_jitter_m: must be >= 0".into());
        }
        for (i, o) in self.obstacles.iter().enumerate() {
            o.north_m
                .check(&format!("obstacles[{i}].north_m"), -1e5, 1e5)?;
            o.east_m
                .check(&format!("obstacles[{i}].east_m"), -1e5, 1e5)?;
            o.radius_m
                .check(&format!("obstacles[{i}].radius_m"), 0.1, 1e4)?;
            if o.count > 1000 {
                return Err(format!("obstacles[{i}].count: {} is above 1000", o.count));
            }
        }
        for (i, o) in self.interferers.iter().enumerate() {
            o.north_m
                .check(&format!("interferers[{i}].north_m"), -1e5, 1e5)?;
            o.east_m
                .check(&format!("interferers[{i}].east_m"), -1e5, 1e5)?;
            o.power_dbm
                .check(&format!("interferers[{i}].power_dbm"), -50.0, 90.0)?;
            if let Some(p) = &o.mission_power_dbm {
                p.check(&format!("interferers[{i}].mission_power_dbm"), -50.0, 90.0)?;
            }
            if o.count > 1000 {
                return Err(format!("interferers[{i}].count: {} is above 1000", o.count));
            }
        }
        self.world.validate()?;
        let v = &self.vehicle;
        if v.failsafe != crate::personality::LossAction::Hold
            && self.sim.autopilot == crate::personality::Autopilot::ArduPilot
        {
            return Err(format!(
                "vehicle.failsafe: {:?} is PX4's COM_OBL_RC_ACT; ArduPilot's GUIDED only \
                 stops and holds (use \"hold\" or sim.autopilot = \"px4\")",
                v.failsafe
            ));
        }
        for (k, x, lo, hi) in [
            ("vehicle.response_lag_s", v.response_lag_s, 0.0, 5.0),
            ("vehicle.v_max", v.v_max, 0.1, 100.0),
            ("vehicle.a_max", v.a_max, 0.1, 100.0),
            (
                "vehicle.setpoint_timeout_s",
                v.setpoint_timeout_s,
                0.05,
                60.0,
            ),
            ("sim.physics_dt_s", self.sim.physics_dt_s, 0.001, 0.1),
            ("sim.control_hz", self.sim.control_hz, 1.0, 200.0),
            ("sim.peer_hz", self.sim.peer_hz, 0.5, 100.0),
            ("sim.duration_s", self.sim.duration_s, 1.0, 1e5),
            ("sim.trace_hz", self.sim.trace_hz, 0.1, 100.0),
            (
                "sim.radio_fade_margin_db",
                self.sim.radio_fade_margin_db,
                0.0,
                40.0,
            ),
        ] {
            if !(x.is_finite() && x >= lo && x <= hi) {
                return Err(format!("{k}: {x} is outside the valid range [{lo}, {hi}]"));
            }
        }
        let steps = 1.0 / (self.sim.physics_dt_s * self.sim.control_hz);
        if (steps - steps.round()).abs() > 1e-6 || steps.round() < 1.0 {
            return Err(format!(
                "sim.control_hz: {} Hz is not a whole divisor of the physics rate {} Hz",
                self.sim.control_hz,
                1.0 / self.sim.physics_dt_s
            ));
        }
        for (key, hz) in [
            ("sim.peer_hz", self.sim.peer_hz),
            ("sim.trace_hz", self.sim.trace_hz),
        ] {
            let r = self.sim.control_hz / hz;
            if (r - r.round()).abs() > 1e-6 || r.round() < 1.0 {
                return Err(format!(
                    "{key}: {hz} Hz must divide the control rate {} Hz (frames and rows go out on control steps)",
                    self.sim.control_hz
                ));
            }
        }
        let ids = self.ids().unwrap_or_default();
        if self.sim.forward_fc && ids.iter().any(|id| id.bank() != 0) {
            return Err(format!(
                "sim.forward_fc: an FC carries only its system id, which names no vehicle in a \
                 formation of {} (more than one bank of system ids; docs/deploy.md §6.2)",
                sw.uavs
            ));
        }
        for (i, f) in self.faults.iter().enumerate() {
            f.validate(&format!("faults[{i}]"), &ids)?;
        }
        // The mission itself (ranges of the law and channel, spacing, ...).
        self.mission_skeleton(Vec::new(), Vec::new(), Controller::Cmufc)
            .validate()
            .map_err(|e| e.to_string())
    }

    fn mission_skeleton(
        &self,
        obstacles: Vec<Obstacle>,
        interferers: Vec<Interferer>,
        controller: Controller,
    ) -> Mission {
        let sw = &self.swarm;
        Mission {
            origin: self.origin,
            altitude_m: sw.altitude_m,
            start: ne(sw.start[0], sw.start[1]),
            target: ne(sw.target[0], sw.target[1]),
            uavs: sw.uavs,
            shape: sw.shape,
            topology: sw.topology,
            spacing_m: sw.spacing_m,
            min_spacing_m: sw.min_spacing_m,
            obstacles,
            interferers,
            arrival_radius_m: sw.arrival_radius_m,
            controller,
            law: self.law.clone(),
            channel: self.channel.clone(),
            homes: Vec::new(),
            sense_interference: false,
        }
    }

    /// Draws every random value with `seed` and returns a feasible layout:
    /// - no obstacle comes within the nominal formation's radius plus the stand-off of the
    ///   start or the target;
    /// - every gap between two obstacles is either closed (the discs overlap) or wide
    ///   enough for the smallest formation to pass with its stand-off on both sides;
    /// - CMUFC's route planner finds a route from start to target.
    ///
    /// The same file and seed always give the same layout. The mission's controller is
    /// `controller`; the layout does not depend on it.
    pub fn resolve(
        &self,
        seed: u64,
        controller: Controller,
        path: &Path,
    ) -> Result<Resolved, ScenarioError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sw = &self.swarm;
        let f = Formation::new(sw.shape, sw.topology, sw.uavs, sw.spacing_m);
        let s_min = sw.min_spacing_m / sw.spacing_m;
        let stand_off = self.law.l_min + self.law.safety_margin_m;
        let inflation = f.radius() * s_min + stand_off + cmufc_core::law::ROUTE_EXTRA_CLEARANCE;
        let pass_width = 2.0 * inflation + 10.0;
        let end_clear = f.radius() + stand_off + 20.0;
        let start = ne(sw.start[0], sw.start[1]);
        let target = ne(sw.target[0], sw.target[1]);
        let infeasible = |message: String| ScenarioError::Infeasible {
            file: path.to_path_buf(),
            message,
        };
        let mut why = "the obstacles could not be placed with closed-or-passable gaps";
        for _attempt in 0..100 {
            let mut obstacles: Vec<Obstacle> = Vec::new();
            let mut ok = true;
            'specs: for (i, spec) in self.obstacles.iter().enumerate() {
                for _ in 0..spec.count {
                    let mut placed = false;
                    for _try in 0..2000 {
                        let o = Obstacle {
                            center: ne(spec.north_m.draw(&mut rng), spec.east_m.draw(&mut rng)),
                            radius: spec.radius_m.draw(&mut rng),
                        };
                        if o.edge_distance(start) < end_clear || o.edge_distance(target) < end_clear
                        {
                            if matches!(
                                (spec.north_m, spec.east_m),
                                (Sample::Fixed(_), Sample::Fixed(_))
                            ) {
                                return Err(infeasible(format!(
                                    "obstacles[{i}] covers the start or the target (it must stay {end_clear:.0} m from both)"
                                )));
                            }
                            continue;
                        }
                        let gap_ok = obstacles.iter().all(|q| {
                            let g = (o.center - q.center).norm() - o.radius - q.radius;
                            g <= 0.0 || g >= pass_width
                        });
                        if gap_ok {
                            obstacles.push(o);
                            placed = true;
                            break;
                        }
                    }
                    if !placed {
                        ok = false;
                        break 'specs;
                    }
                }
            }
            if !ok {
                continue;
            }
            let mut truth = Vec::new();
            for spec in &self.interferers {
                for _ in 0..spec.count {
                    let i = Interferer {
                        pos: ne(spec.north_m.draw(&mut rng), spec.east_m.draw(&mut rng)),
                        power_dbm: spec.power_dbm.draw(&mut rng),
                    };
                    let told = spec.mission_power_dbm.as_ref().map(|p| p.draw(&mut rng));
                    truth.push(crate::world::WorldInterferer {
                        truth: i,
                        known: spec.known,
                        mission_power_dbm: told.unwrap_or(i.power_dbm),
                    });
                }
            }
            let world =
                crate::world::World::new(truth, &self.channel, &self.world, sw.altitude_m, seed);
            let (interferers, channel) = world.told(self.sim.interference, &self.channel);
            // Feasibility: CMUFC's planner must find a route.
            let mut probe =
                self.mission_skeleton(obstacles.clone(), interferers.clone(), Controller::Cmufc);
            probe.channel = channel.clone();
            let ctx = LawContext::new(&probe).map_err(|e| ScenarioError::Invalid {
                file: path.to_path_buf(),
                message: e.to_string(),
            })?;
            if ctx.route_fallback {
                why = "no route from start to target around the obstacles";
                continue;
            }
            let heading0 = {
                let d = target - start;
                d.y.atan2(d.x)
            };
            let mut mission = self.mission_skeleton(obstacles, interferers, controller);
            mission.channel = channel;
            mission.sense_interference = self.sim.interference == crate::world::Knowledge::Sensed;
            let spawn = if let Some(mut homes) = self.homes(heading0) {
                cmufc_core::assembly::order_homes(&mut homes, &ctx.start_slots());
                mission.homes = homes.clone();
                // The homes against l_min, with the route the vehicles will fly.
                LawContext::new(&mission).map_err(|e| ScenarioError::Invalid {
                    file: path.to_path_buf(),
                    message: format!("swarm.{e}"),
                })?;
                homes
            } else {
                (0..sw.uavs)
                    .map(|k| {
                        let jitter = if sw.start_jitter_m > 0.0 {
                            let a = rng.random_range(0.0..std::f64::consts::TAU);
                            let r = rng.random_range(0.0..sw.start_jitter_m);
                            ne(r * a.cos(), r * a.sin())
                        } else {
                            Ne::zeros()
                        };
                        start + f.slot_offset_ne(k, 1.0, heading0) + jitter
                    })
                    .collect()
            };
            return Ok(Resolved {
                mission,
                spawn,
                ids: self.ids().ok_or_else(|| ScenarioError::Invalid {
                    file: path.to_path_buf(),
                    message: "swarm.first_sysid: the vehicles leave the banks".into(),
                })?,
                seed,
                world,
            });
        }
        Err(infeasible(format!(
            "no feasible layout in 100 attempts with seed {seed}: {why}; widen the obstacle ranges or reduce their count"
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MIN: &str = r#"
name = "t"
[swarm]
uavs = 3
spacing_m = 50
min_spacing_m = 20
start = [0, 0]
target = [0, 500]
"#;

    #[test]
    fn minimal_file_parses_with_defaults() {
        let s = Scenario::parse(MIN, Path::new("t.toml")).unwrap();
        assert_eq!(s.swarm.shape, Shape::V);
        assert_eq!(s.law, LawParams::default());
    }

    #[test]
    fn unknown_key_names_file_line_and_key() {
        let text = format!("{MIN}\n[law]\nv_maxx = 3\n");
        let e = Scenario::parse(&text, Path::new("bad.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("bad.toml:"), "{e}");
        assert!(e.contains("v_maxx") && e.contains("line"), "{e}");
    }

    #[test]
    fn bad_range_names_the_key() {
        let text = format!("{MIN}\n[[obstacles]]\nnorth_m = [5, 1]\neast_m = 0\nradius_m = 10\n");
        let e = Scenario::parse(&text, Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("obstacles[0].north_m") && e.contains("lo > hi"),
            "{e}"
        );
        let text =
            format!("{MIN}\n[[obstacles]]\nnorth_m = [1, 2, 3]\neast_m = 0\nradius_m = 10\n");
        let e = Scenario::parse(&text, Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("exactly two"), "{e}");
    }

    #[test]
    fn law_value_out_of_range_names_the_key() {
        let text = format!("{MIN}\n[law]\nscale_margin = 2.0\n");
        let e = Scenario::parse(&text, Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("law.scale_margin"), "{e}");
    }

    #[test]
    fn same_seed_same_layout_and_gaps_are_closed_or_wide() {
        let text = format!(
            "{MIN}\n[[obstacles]]\ncount = 6\nnorth_m = [-200, 200]\neast_m = [150, 350]\nradius_m = [20, 40]\n"
        );
        let s = Scenario::parse(&text, Path::new("x.toml")).unwrap();
        let a = s.resolve(3, Controller::Cmufc, Path::new("x")).unwrap();
        let b = s.resolve(3, Controller::Apf, Path::new("x")).unwrap();
        assert_eq!(a.mission.obstacles, b.mission.obstacles);
        let f = Formation::new(Shape::V, Topology::Tree, 3, 50.0);
        let pass = 2.0 * (f.radius() * 0.4 + 14.0 + 6.0) + 10.0;
        let o = &a.mission.obstacles;
        for i in 0..o.len() {
            for j in 0..i {
                let g = (o[i].center - o[j].center).norm() - o[i].radius - o[j].radius;
                assert!(g <= 0.0 || g >= pass - 1e-9, "gap {g}");
            }
        }
    }
}
