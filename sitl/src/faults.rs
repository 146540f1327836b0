//! Fault injection: a scenario's `[[faults]]` entries, and the questions the simulators ask
//! of them at a given time. Pure: no clock; the caller owns the random stream.
//!
//! ```toml
//! [[faults]]
//! kind = "lost"            # the vehicle stops flying and stops talking
//! vehicle = 3              # system id
//! at_s = 60.0
//!
//! [[faults]]
//! kind = "forced_away"     # pushed off course: flies this velocity, ignoring setpoints
//! vehicle = 3
//! at_s = 60.0
//! duration_s = 10.0
//! velocity_mps = [0.0, 15.0]   # north, east
//!
//! [[faults]]
//! kind = "link_cut"        # no frame crosses between the two vehicles
//! between = [2, 4]
//! at_s = 30.0
//! duration_s = 20.0
//!
//! [[faults]]
//! kind = "packet_loss"     # every peer frame is lost with probability p
//! p = 0.2
//!
//! [[faults]]
//! kind = "fc_link_drop"    # nothing crosses between the vehicle and its daemon
//! vehicle = 2
//! at_s = 40.0
//! duration_s = 3.0
//!
//! [[faults]]
//! kind = "daemon_restart"  # the daemon stops at at_s and starts afresh duration_s later
//! vehicle = 4
//! at_s = 50.0
//! duration_s = 2.0
//!
//! [[faults]]
//! kind = "companion_dead"  # the daemon dies at at_s for good; the vehicle is left to its
//! vehicle = 1              # FC's failsafe (PX4: offboard loss, Hold; ArduPilot: GUIDED
//! at_s = 60.0              # stops after GUID_TIMEOUT and holds)
//! at_s_max = 180.0         # optional: a time drawn in [at_s, at_s_max] from the run's seed
//!
//! [[faults]]
//! kind = "gps_noise"       # Gaussian noise on the reported position, per axis
//! sigma_m = 2.0            # vehicle omitted: every vehicle
//!//!
//!
//! [[faults]]
//! kind = "spoof"           # a forger on the radio, heard by one vehicle (no key)
//! target = 1               # the vehicle that hears it
//! claim = 3                # the system id it forges
//! mode = "beside"          # see SpoofMode
//! at_s = 30.0
//! duration_s = 60.0
//! ```
//!
//! `at_s` defaults to 0 and `duration_s` to the rest of the run.

use cmufc_core::swarm_id::SwarmId;
use serde::{Deserialize, Serialize};

/// One fault.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum FaultSpec {
    /// A forger on the radio sends `target` frames under `claim`'s system id (lockstep
    /// simulator only). It has no key: its frames are unsigned, and on a signed network
    /// (`[sim] signing`) only a `replay` carries valid signatures, the genuine ones.
    Spoof {
        /// System id of the vehicle that hears the forger.
        target: SwarmId,
        /// System id forged.
        claim: SwarmId,
        /// What it sends.
        #[serde(default)]
        mode: SpoofMode,
        /// Start, s.
        #[serde(default)]
        at_s: f64,
        /// Duration, s (default: to the end).
        #[serde(default = "forever")]
        duration_s: f64,
        /// Frames per second (default 10; a flood 2000).
        #[serde(default)]
        rate_hz: Option<f64>,
        /// `beside`: [north, east] of the target, m.
        #[serde(default = "beside_offset")]
        offset_m: [f64; 2],
        /// `beside`, `clock_ahead`: how far the forged clock runs ahead, s.
        #[serde(default = "half")]
        clock_ahead_s: f64,
        /// `replay`: the age of the frames replayed, s.
        #[serde(default = "twenty")]
        delay_s: f64,
    },
    /// The vehicle stops flying and stops talking at `at_s`, for good.
    Lost {
        /// System id.
        vehicle: SwarmId,
        /// Time, s.
        at_s: f64,
    },
    /// The vehicle flies `velocity_mps` (north, east), ignoring setpoints, for a while.
    ForcedAway {
        /// System id.
        vehicle: SwarmId,
        /// Start, s.
        #[serde(default)]
        at_s: f64,
        /// Duration, s.
        duration_s: f64,
        /// Push velocity [north, east], m/s.
        velocity_mps: [f64; 2],
    },
    /// No frame crosses between two vehicles.
    LinkCut {
        /// The two system ids.
        between: [SwarmId; 2],
        /// Start, s.
        #[serde(default)]
        at_s: f64,
        /// Duration, s (default: to the end).
        #[serde(default = "forever")]
        duration_s: f64,
    },
    /// Every peer frame is lost with probability `p`.
    PacketLoss {
        /// Loss probability, 0-1.
        p: f64,
        /// Start, s.
        #[serde(default)]
        at_s: f64,
        /// Duration, s (default: to the end).
        #[serde(default = "forever")]
        duration_s: f64,
    },
    /// Nothing crosses between the vehicle's FC and its daemon.
    FcLinkDrop {
        /// System id.
        vehicle: SwarmId,
        /// Start, s.
        #[serde(default)]
        at_s: f64,
        /// Duration, s.
        duration_s: f64,
    },
    /// The daemon stops at `at_s` and starts afresh `duration_s` later.
    DaemonRestart {
        /// System id.
        vehicle: SwarmId,
        /// Time, s.
        at_s: f64,
        /// Down time, s.
        #[serde(default = "two")]
        duration_s: f64,
    },
    /// The daemon dies at `at_s` and never comes back: the vehicle stays in the air, flown
    /// by its FC's failsafe, silent on the radio.
    CompanionDead {
        /// System id.
        vehicle: SwarmId,
        /// Time, s.
        at_s: f64,
        /// With it, the time is drawn uniformly in [`at_s`, `at_s_max`] from the run's seed
        /// ([`Faults::drawn`]), s.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        at_s_max: Option<f64>,
    },
    /// Gaussian noise of `sigma_m` per horizontal axis on the reported position.
    GpsNoise {
        /// System id (default: every vehicle).
        #[serde(default)]
        vehicle: Option<SwarmId>,
        /// Standard deviation, m.
        sigma_m: f64,
        /// Start, s.
        #[serde(default)]
        at_s: f64,
        /// Duration, s (default: to the end).
        #[serde(default = "forever")]
        duration_s: f64,
    },
}

/// What a [`FaultSpec::Spoof`] forger sends, under the claimed system id, to its target.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SpoofMode {
    /// Positions `offset_m` from the target, moving with it, the clock `clock_ahead_s`
    /// ahead of the claimed vehicle's (the issue's spoofer: a phantom that follows).
    #[default]
    Beside,
    /// The claimed vehicle's own positions, its clock `clock_ahead_s` ahead: an attempt to
    /// lock the genuine frames out as out of order.
    ClockAhead,
    /// The claimed vehicle's positions from `delay_s` ago, as recorded (old time stamps).
    /// On a signed network: its genuine signed position frames from `delay_s` ago, byte for
    /// byte as heard on the air (old signing timestamps).
    Replay,
    /// The claimed vehicle's position plus a random jump of up to 500 m per axis, each frame.
    Teleport,
    /// HEARTBEATs and positions beside the target at `rate_hz` (default 2000 for a flood).
    Flood,
    /// Swarm statuses: the leader at the end of the route, and an assignment that swaps the
    /// target's slot with the claimed vehicle's.
    FakeStatus,
}

fn forever() -> f64 {
    f64::INFINITY
}
fn two() -> f64 {
    2.0
}
fn half() -> f64 {
    0.5
}
fn twenty() -> f64 {
    20.0
}
fn beside_offset() -> [f64; 2] {
    [0.0, 12.0]
}

impl FaultSpec {
    /// Checks values; `key` is the entry's key (`faults[i]`), `sysids` the formation's.
    pub fn validate(&self, key: &str, sysids: &[SwarmId]) -> Result<(), String> {
        let vehicle = |v: SwarmId| {
            if sysids.contains(&v) {
                Ok(())
            } else {
                Err(format!(
                    "{key}.vehicle: {v} is not one of the formation's vehicles {sysids:?}"
                ))
            }
        };
        let (at, dur) = self.window();
        if !(at.is_finite() && at >= 0.0) {
            return Err(format!("{key}.at_s: {at} must be a time >= 0"));
        }
        if dur.is_nan() || dur <= 0.0 {
            return Err(format!("{key}.duration_s: {dur} must be > 0"));
        }
        match self {
            Self::Spoof {
                target,
                claim,
                mode,
                rate_hz,
                offset_m,
                clock_ahead_s,
                delay_s,
                ..
            } => {
                vehicle(*target).map_err(|e| e.replace(".vehicle", ".target"))?;
                vehicle(*claim).map_err(|e| e.replace(".vehicle", ".claim"))?;
                if target == claim {
                    return Err(format!(
                        "{key}.claim: the target itself (that is own-id spoofing, refused at once)"
                    ));
                }
                let rate = rate_hz.unwrap_or(mode.default_rate_hz());
                if !(rate.is_finite() && rate > 0.0 && rate <= 10_000.0) {
                    return Err(format!("{key}.rate_hz: {rate} is outside (0, 10000]"));
                }
                if !offset_m
                    .iter()
                    .all(|x| x.is_finite() && x.abs() <= 10_000.0)
                {
                    return Err(format!(
                        "{key}.offset_m: {offset_m:?} must be finite, within 10 km"
                    ));
                }
                if !(clock_ahead_s.is_finite() && clock_ahead_s.abs() <= 3600.0) {
                    return Err(format!(
                        "{key}.clock_ahead_s: {clock_ahead_s} is outside [-3600, 3600]"
                    ));
                }
                if !(delay_s.is_finite() && (0.1..=3600.0).contains(delay_s)) {
                    return Err(format!("{key}.delay_s: {delay_s} is outside [0.1, 3600]"));
                }
                Ok(())
            }
            Self::CompanionDead {
                vehicle: v,
                at_s,
                at_s_max: Some(b),
            } if !(b.is_finite() && b >= at_s) => {
                vehicle(*v)?;
                Err(format!(
                    "{key}.at_s_max: {b} must be a time >= at_s ({at_s})"
                ))
            }
            Self::Lost { vehicle: v, .. }
            | Self::CompanionDead { vehicle: v, .. }
            | Self::FcLinkDrop { vehicle: v, .. }
            | Self::DaemonRestart { vehicle: v, .. } => vehicle(*v),
            Self::ForcedAway {
                vehicle: v,
                velocity_mps,
                ..
            } => {
                vehicle(*v)?;
                let s = velocity_mps[0].hypot(velocity_mps[1]);
                if !(s.is_finite() && s <= 100.0) {
                    return Err(format!("{key}.velocity_mps: {s} m/s is outside [0, 100]"));
                }
                Ok(())
            }
            Self::LinkCut { between, .. } => {
                if between[0] == between[1] {
                    return Err(format!("{key}.between: a vehicle and itself"));
                }
                between
                    .iter()
                    .try_for_each(|&v| vehicle(v).map_err(|e| e.replace(".vehicle", ".between")))
            }
            Self::PacketLoss { p, .. } => {
                if (0.0..=1.0).contains(p) {
                    Ok(())
                } else {
                    Err(format!("{key}.p: {p} is outside [0, 1]"))
                }
            }
            Self::GpsNoise {
                vehicle: v,
                sigma_m,
                ..
            } => {
                if let Some(v) = v {
                    vehicle(*v)?;
                }
                if sigma_m.is_finite() && (0.0..=1000.0).contains(sigma_m) {
                    Ok(())
                } else {
                    Err(format!("{key}.sigma_m: {sigma_m} is outside [0, 1000]"))
                }
            }
        }
    }

    /// (start, duration) of the fault, s.
    pub fn window(&self) -> (f64, f64) {
        match *self {
            Self::Lost { at_s, .. } | Self::CompanionDead { at_s, .. } => (at_s, f64::INFINITY),
            Self::Spoof {
                at_s, duration_s, ..
            }
            | Self::ForcedAway {
                at_s, duration_s, ..
            }
            | Self::LinkCut {
                at_s, duration_s, ..
            }
            | Self::PacketLoss {
                at_s, duration_s, ..
            }
            | Self::FcLinkDrop {
                at_s, duration_s, ..
            }
            | Self::DaemonRestart {
                at_s, duration_s, ..
            }
            | Self::GpsNoise {
                at_s, duration_s, ..
            } => (at_s, duration_s),
        }
    }

    /// Whether the fault is on at fault time `t`.
    pub fn active(&self, t: f64) -> bool {
        let (at, d) = self.window();
        t >= at && t < at + d
    }
}

impl SpoofMode {
    /// Frames per second when the fault does not say.
    pub fn default_rate_hz(self) -> f64 {
        match self {
            SpoofMode::Flood => 2000.0,
            _ => 10.0,
        }
    }
}

/// The faults of one run, asked by system id and time.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults(pub Vec<FaultSpec>);

impl Faults {
    /// The faults of a run with `seed`: each time given as a range is drawn (a
    /// `companion_dead` fault's [`at_s`, `at_s_max`]), from the seed and the fault's index.
    pub fn drawn(specs: &[FaultSpec], seed: u64) -> Self {
        use rand::{RngExt, SeedableRng};
        Self(
            specs
                .iter()
                .enumerate()
                .map(|(i, f)| match *f {
                    FaultSpec::CompanionDead {
                        vehicle,
                        at_s,
                        at_s_max: Some(b),
                    } if b > at_s => {
                        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
                            seed ^ 0xDEAD_C0DE ^ ((i as u64) << 32),
                        );
                        FaultSpec::CompanionDead {
                            vehicle,
                            at_s: rng.random_range(at_s..b),
                            at_s_max: None,
                        }
                    }
                    _ => f.clone(),
                })
                .collect(),
        )
    }

    /// One physics step of `dt` seconds of vehicle `id` at sim time `t` (fault time `ft`,
    /// counted from the moment every vehicle is airborne): the vehicle flies its push, or
    /// what its FC demands; then the FC reports its position, moved by the GPS error drawn
    /// from `rng`, and returns what it streams now.
    #[allow(clippy::too_many_arguments)]
    pub fn step_vehicle(
        &self,
        id: SwarmId,
        t: f64,
        ft: f64,
        dt: f64,
        fc: &mut crate::personality::FlightController,
        vehicle: &mut crate::vehicle::Vehicle,
        origin: &cmufc_core::geo::GeoOrigin,
        rng: &mut impl rand::RngExt,
    ) -> Vec<cmufc_core::proto::MavMessage> {
        let demand = match self.push(id, ft) {
            Some([pn, pe]) => [pn, pe, 0.0],
            None => fc.velocity_demand(t).unwrap_or([0.0; 3]),
        };
        vehicle.track(demand, dt);
        let sigma = self.gps_sigma(id, ft);
        let mut reported = vehicle.pos;
        if sigma > 0.0 {
            reported[0] += standard_normal(rng) * sigma;
            reported[1] += standard_normal(rng) * sigma;
        }
        fc.poll(t, reported, vehicle.vel, origin)
    }

    /// True once `v` is lost.
    pub fn lost(&self, v: SwarmId, t: f64) -> bool {
        self.0
            .iter()
            .any(|f| matches!(f, FaultSpec::Lost { vehicle, .. } if *vehicle == v) && f.active(t))
    }

    /// Time at which `v` is lost, if it is.
    pub fn lost_at(&self, v: SwarmId) -> Option<f64> {
        self.0.iter().find_map(|f| match f {
            FaultSpec::Lost { vehicle, at_s } if *vehicle == v => Some(*at_s),
            _ => None,
        })
    }

    /// The push velocity [north, east] of `v` at `t`, m/s.
    pub fn push(&self, v: SwarmId, t: f64) -> Option<[f64; 2]> {
        self.0.iter().find_map(|f| match f {
            FaultSpec::ForcedAway {
                vehicle,
                velocity_mps,
                ..
            } if *vehicle == v && f.active(t) => Some(*velocity_mps),
            _ => None,
        })
    }

    /// True when the link between `a` and `b` is cut at `t`.
    pub fn cut(&self, a: SwarmId, b: SwarmId, t: f64) -> bool {
        self.0.iter().any(|f| match f {
            FaultSpec::LinkCut { between, .. } => {
                (*between == [a, b] || *between == [b, a]) && f.active(t)
            }
            _ => false,
        })
    }

    /// Probability that a peer frame is lost at `t` (independent faults combine).
    pub fn packet_loss(&self, t: f64) -> f64 {
        let keep: f64 = self
            .0
            .iter()
            .filter_map(|f| match f {
                FaultSpec::PacketLoss { p, .. } if f.active(t) => Some(1.0 - p),
                _ => None,
            })
            .product();
        1.0 - keep
    }

    /// True when the FC link of `v` is down at `t`.
    pub fn fc_down(&self, v: SwarmId, t: f64) -> bool {
        self.0.iter().any(|f| {
            matches!(f, FaultSpec::FcLinkDrop { vehicle, .. } if *vehicle == v) && f.active(t)
        })
    }

    /// True while the daemon of `v` is down at `t` (restarting, or dead for good).
    pub fn daemon_down(&self, v: SwarmId, t: f64) -> bool {
        self.0.iter().any(|f| {
            matches!(f, FaultSpec::DaemonRestart { vehicle, .. }
                | FaultSpec::CompanionDead { vehicle, .. } if *vehicle == v)
                && f.active(t)
        })
    }

    /// True once the daemon of `v` has died for good, at `t`.
    pub fn companion_dead(&self, v: SwarmId, t: f64) -> bool {
        self.0.iter().any(|f| {
            matches!(f, FaultSpec::CompanionDead { vehicle, .. } if *vehicle == v) && f.active(t)
        })
    }

    /// The spoof faults active at fault time `t`.
    pub fn spoofs(&self, t: f64) -> impl Iterator<Item = &FaultSpec> {
        self.0
            .iter()
            .filter(move |f| matches!(f, FaultSpec::Spoof { .. }) && f.active(t))
    }

    /// Whether any fault is a spoof.
    pub fn any_spoof(&self) -> bool {
        self.0.iter().any(|f| matches!(f, FaultSpec::Spoof { .. }))
    }

    /// GPS noise sigma on `v` at `t`, m (0 = none).
    pub fn gps_sigma(&self, v: SwarmId, t: f64) -> f64 {
        self.0
            .iter()
            .filter_map(|f| match f {
                FaultSpec::GpsNoise {
                    vehicle, sigma_m, ..
                } if vehicle.is_none_or(|x| x == v) && f.active(t) => Some(*sigma_m),
                _ => None,
            })
            .fold(0.0, f64::max)
    }
}

/// A standard normal draw (Box-Muller), for the GPS noise.
pub fn standard_normal(rng: &mut impl rand::RngExt) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use cmufc_core::swarm_id::bank0;

    fn id(sysid: u8) -> SwarmId {
        SwarmId::from(sysid)
    }

    #[derive(Deserialize)]
    struct File {
        faults: Vec<FaultSpec>,
    }

    #[test]
    fn parses_every_kind_and_answers_by_time() {
        let f: File = toml::from_str(
            r#"
            [[faults]]
            kind = "lost"
            vehicle = 3
            at_s = 60.0
            [[faults]]
            kind = "forced_away"
            vehicle = 2
            at_s = 10.0
            duration_s = 5.0
            velocity_mps = [0.0, 15.0]
            [[faults]]
            kind = "link_cut"
            between = [2, 4]
            at_s = 30.0
            duration_s = 20.0
            [[faults]]
            kind = "packet_loss"
            p = 0.2
            [[faults]]
            kind = "fc_link_drop"
            vehicle = 2
            at_s = 40.0
            duration_s = 3.0
            [[faults]]
            kind = "daemon_restart"
            vehicle = 4
            at_s = 50.0
            [[faults]]
            kind = "gps_noise"
            sigma_m = 2.0
            "#,
        )
        .unwrap();
        let ids = bank0(&[1, 2, 3, 4, 5]);
        for (i, x) in f.faults.iter().enumerate() {
            x.validate(&format!("faults[{i}]"), &ids).unwrap();
        }
        let fs = Faults(f.faults);
        assert!(!fs.lost(id(3), 59.9) && fs.lost(id(3), 60.0) && fs.lost(id(3), 1e9));
        assert_eq!(fs.push(id(2), 12.0), Some([0.0, 15.0]));
        assert_eq!(fs.push(id(2), 15.0), None);
        assert!(
            fs.cut(id(4), id(2), 35.0)
                && !fs.cut(id(2), id(4), 50.0)
                && !fs.cut(id(1), id(2), 35.0)
        );
        assert!((fs.packet_loss(0.0) - 0.2).abs() < 1e-12);
        assert!(fs.fc_down(id(2), 41.0) && !fs.fc_down(id(2), 43.0));
        assert!(fs.daemon_down(id(4), 51.9) && !fs.daemon_down(id(4), 52.0));
        assert_eq!(fs.gps_sigma(id(5), 100.0), 2.0);
    }

    #[test]
    fn bad_entries_name_the_key() {
        let f: File = toml::from_str(
            r#"
            [[faults]]
            kind = "lost"
            vehicle = 9
            at_s = 1.0
            "#,
        )
        .unwrap();
        let e = f.faults[0]
            .validate("faults[0]", &bank0(&[1, 2]))
            .unwrap_err();
        assert!(e.starts_with("faults[0].vehicle: 9"), "{e}");
        let e = toml::from_str::<File>(
            r#"
            [[faults]]
            kind = "lost"
            vehicle = 1
            at_s = 1.0
            colour = "red"
            "#,
        )
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains("colour"), "{e}");
        let e = toml::from_str::<File>("[[faults]]\nkind = \"meteor\"\n")
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("meteor"), "{e}");
        let bad = FaultSpec::PacketLoss {
            p: 1.5,
            at_s: 0.0,
            duration_s: 1.0,
        };
        assert!(
            bad.validate("faults[0]", &bank0(&[1]))
                .unwrap_err()
                .contains(".p")
        );
    }
}
