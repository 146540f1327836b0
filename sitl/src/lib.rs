//! `cmufc-sitl`: the bundled software-in-the-loop world.
//!
//! - [`scenario`]: scenario files (world, formation, mission; fixed or sampled values);
//! - [`vehicle`]: the vehicle model (velocity tracking under v_max, a_max, response lag)
//!   and its minimal flight-controller behaviour;
//! - [`dynamics`]: the horizontal velocity responses (`ideal`, and fitted to ArduCopter and
//!   PX4), and [`calibration`]: replaying a real autopilot's recorded step responses
//!   through them;
//! - [`faults`]: fault injection (`[[faults]]`: lost vehicles, pushes, cut links, ...);
//! - [`pilot`]: a simulated safety pilot that arms (and selects the mode) when the daemon
//!   asks, as the pilot of a real vehicle does with `fc.auto_arm = false`;
//! - [`sim`]: the fast lockstep simulator with the radio channel;
//! - [`metrics`]: the flight metrics of `summary.json`, one accumulator for the simulator,
//!   the UDP SITL and the log review;
//! - [`spoofer`]: the forger of a `spoof` fault (the attack suite);
//! - [`spatial`]: the uniform grid spatial hash that keeps the simulator's pairwise work
//!   to nearby vehicles;
//! - [`localise`]: how well the daemons located the world's interferers;
//! - [`radio_load`]: each vehicle's peer frames and bytes per second on the shared radio;
//! - [`world`]: the world's radio (true interferers, path-loss exponent, shadowing), apart
//!   from what the mission is told of it.

// Vehicles, agents and metrics are parallel arrays indexed by slot: index loops read best.
#![allow(clippy::needless_range_loop)]

pub mod calibration;
pub mod dynamics;
pub mod faults;
pub mod localise;
pub mod metrics;
pub mod personality;
pub mod pilot;
pub mod radio_load;
pub mod scenario;
pub mod sim;
pub mod spatial;
pub mod spoofer;
pub mod vehicle;
pub mod world;
