//! `cmufc-core`: the CMUFC control law and the per-vehicle agent.
//!
//! Module map (pure math first, the MAVLink boundary last):
//! - [`geo`]: the shared local NED frame and geodesy;
//! - [`kin`]: one UAV's position and velocity in that frame;
//! - [`params`]: Table 1 and every open parameter, with units and ranges;
//! - [`channel`]: radio channel and communication range R_c (Eq. 4-10);
//! - [`sapf`]: speed-based artificial potential field (Eq. 12-17);
//! - [`consensus`]: consensus with a virtual leader (Eq. 18-19);
//! - [`formation`]: shapes and designed topologies (Fig. 3);
//! - [`graph`]: connectivity and lambda_2;
//! - [`planner`]: the virtual leader's route;
//! - [`safety`]: the l_min safety layer;
//! - [`fence`]: the mission geofence (route corridor or polygon, and a ceiling);
//! - [`law`]: the combined law (Eq. 20, Algorithm 1), pure;
//! - [`repair`]: layered recursive self-repair (Sec. 3.3), pure;
//! - [`mission`]: the mission every daemon shares;
//! - [`proto`]: MAVLink 2 frames in and out;
//! - [`gossip`]: the swarm status the companions exchange for the repair;
//! - [`signing`]: MAVLink 2 signing: the formation key, signing and verifying frames;
//! - [`agent`]: one vehicle's agent over decoded MAVLink;
//! - [`ingest`]: bytes to the agent's validated state (decode, verify, validate);
//! - [`tlog`]: MAVLink telemetry log records;
//! - [`modes`]: PX4 and ArduPilot flight modes, the one table of names and numbers;
//! - [`commands`]: the PX4 and ArduPilot commands (COMMAND_LONG, REQUEST_DATA_STREAM);
//! - [`fc_session`]: the companion's session with its flight controller (modes, arming);
//! - [`companion`]: the whole vehicle, sans IO: session, agent and the supervisor policy.

pub mod agent;
pub mod assembly;
pub mod braking;
pub mod channel;
pub mod commands;
pub mod companion;
pub mod consensus;
pub mod fc_session;
pub mod fence;
pub mod follow;
pub mod formation;
pub mod geo;
pub mod gossip;
pub mod graph;
pub mod ingest;
pub mod kin;
pub mod law;
pub mod linkq;
pub mod mission;
pub mod modes;
pub mod params;
pub mod planner;
pub mod proto;
pub mod push;
pub mod radiomap;
pub mod repair;
pub mod safety;
pub mod sapf;
pub mod signing;
pub mod swarm_id;
pub mod tlog;

pub use mavlink;
