//! The kinematic state of one UAV in the plane of the shared local NED frame: what the law,
//! the self-repair and the agent exchange about a vehicle. A leaf module, so that `law` and
//! `repair` both use it without importing each other.

use crate::geo::Ne;

/// Position and velocity of one UAV in the shared local NED frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kin {
    /// Position, metres.
    pub pos: Ne,
    /// Velocity, m/s.
    pub vel: Ne,
}
