//! Formation identities wider than MAVLink's one-byte system id (issue 16 item 3).
//!
//! A MAVLink network holds at most 254 vehicles (system ids 1-254; 255 is left to ground
//! stations). A larger formation is several networks on one radio: **banks** of system
//! ids, told apart by the component id the companions send from. The MAVLink address
//! (system id, component id) is unique on the network, as MAVLink requires:
//!
//! | bank | companion component | MAV_COMPONENT |
//! |---:|---:|---|
//! | 0 | 191 | MAV_COMP_ID_ONBOARD_COMPUTER |
//! | 1 | 194 | MAV_COMP_ID_ONBOARD_COMPUTER2 |
//! | 2 | 195 | MAV_COMP_ID_ONBOARD_COMPUTER3 |
//! | 3 | 196 | MAV_COMP_ID_ONBOARD_COMPUTER4 |
//!
//! A vehicle's [`SwarmId`] is `256 x bank + system id`: 1-254 is bank 0, exactly the
//! system id as before; 257-510 is bank 1, and so on, up to 1016 vehicles. Its FC keeps
//! the plain system id (`MAV_SYS_ID`, `SYSID_THISMAV`), on its own link to the companion.
//! Payloads that name another vehicle carry the whole id (the swarm status names vehicles
//! by slot, which needs none).

use std::fmt;

/// Component ids of the companions of banks 0, 1, 2 and 3.
pub const BANK_COMPONENTS: [u8; 4] = [191, 194, 195, 196];

/// Banks of system ids.
pub const BANKS: usize = BANK_COMPONENTS.len();

/// Vehicles in one bank: system ids 1-254.
pub const BANK_VEHICLES: usize = 254;

/// Most vehicles in a formation.
pub const MAX_VEHICLES: usize = BANKS * BANK_VEHICLES;

/// Entries of a table indexed by [`SwarmId::index`].
pub const TABLE: usize = BANKS * 256;

/// A formation member's identity: a bank and a system id in it.
#[derive(
    Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize,
)]
#[serde(try_from = "u16", into = "u16")]
pub struct SwarmId(u16);

/// The number, as [`fmt::Display`]: a list of ids reads `[3, 257]`.
impl fmt::Debug for SwarmId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// A number that is not a swarm id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "{0} is not a vehicle id: 256 x bank + system id, bank 0-3, system id 1-254 \
     (1-254, 257-510, 513-766, 769-1022)"
)]
pub struct BadSwarmId(pub u32);

impl SwarmId {
    /// The id of system `sysid` (1-254) in `bank` (0-3).
    pub fn new(bank: u8, sysid: u8) -> Option<Self> {
        (usize::from(bank) < BANKS && (1..=254).contains(&sysid))
            .then(|| Self(u16::from(bank) << 8 | u16::from(sysid)))
    }

    /// The `k`-th id (from 0) of a formation whose first is `first`: consecutive system
    /// ids, on into the next bank after 254.
    pub fn nth(first: SwarmId, k: usize) -> Option<Self> {
        let at = usize::from(first.bank()) * BANK_VEHICLES + usize::from(first.sysid()) - 1 + k;
        let bank = u8::try_from(at / BANK_VEHICLES).ok()?;
        Self::new(bank, (at % BANK_VEHICLES + 1) as u8)
    }

    /// The sender of a companion's frame, from its header: `None` for any other component.
    pub fn of_companion(system_id: u32, component_id: u8) -> Option<Self> {
        let bank = BANK_COMPONENTS.iter().position(|&c| c == component_id)?;
        Self::new(bank as u8, u8::try_from(system_id).ok()?)
    }

    /// The MAVLink system id, shared with the vehicle's FC.
    pub fn sysid(self) -> u8 {
        self.0 as u8
    }

    /// The bank, 0-3.
    pub fn bank(self) -> u8 {
        (self.0 >> 8) as u8
    }

    /// The component id the companion sends from.
    pub fn component(self) -> u8 {
        BANK_COMPONENTS[usize::from(self.bank())]
    }

    /// Index in a table of [`TABLE`] entries.
    pub fn index(self) -> usize {
        usize::from(self.0)
    }

    /// The number: 256 x bank + system id.
    pub fn get(self) -> u16 {
        self.0
    }
}

/// A vehicle's MAVLink address for messages: "sysid 7", or "sysid 7 bank 1" outside
/// bank 0 ([`SwarmId::address`]).
#[derive(Debug, Clone, Copy)]
pub struct Address(SwarmId);

impl fmt::Display for Address {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0.bank() {
            0 => write!(f, "sysid {}", self.0.sysid()),
            b => write!(f, "sysid {} bank {b}", self.0.sysid()),
        }
    }
}

impl SwarmId {
    /// How messages name it: by system id, and bank outside bank 0.
    pub fn address(self) -> Address {
        Address(self)
    }
}

impl TryFrom<u16> for SwarmId {
    type Error = BadSwarmId;
    fn try_from(v: u16) -> Result<Self, BadSwarmId> {
        Self::new((v >> 8) as u8, v as u8).ok_or(BadSwarmId(u32::from(v)))
    }
}

impl TryFrom<u32> for SwarmId {
    type Error = BadSwarmId;
    fn try_from(v: u32) -> Result<Self, BadSwarmId> {
        u16::try_from(v)
            .ok()
            .and_then(|v| Self::try_from(v).ok())
            .ok_or(BadSwarmId(v))
    }
}

impl From<SwarmId> for u16 {
    fn from(id: SwarmId) -> u16 {
        id.0
    }
}

impl fmt::Display for SwarmId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// The ids of these system ids in bank 0, for tests and one-bank tools; panics on 0
/// and 255.
pub fn bank0(sysids: &[u8]) -> Vec<SwarmId> {
    sysids.iter().map(|&s| SwarmId::from(s)).collect()
}

/// System `sysid` in bank 0 as a constant, for patterns; fails to build on 0 and 255.
pub const fn sysid0(sysid: u8) -> SwarmId {
    assert!(sysid != 0 && sysid != 255, "system id 1-254");
    SwarmId(sysid as u16)
}

/// The id of system `sysid` in bank 0: every formation of at most 254 vehicles. For
/// tests and the one-bank tools; panics on 0 and 255.
impl From<u8> for SwarmId {
    fn from(sysid: u8) -> Self {
        Self::new(0, sysid).expect("system id 1-254")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_number_banks_of_254_system_ids() {
        let first = SwarmId::from(1u8);
        assert_eq!(SwarmId::nth(first, 0), Some(first));
        assert_eq!(SwarmId::nth(first, 253).map(SwarmId::get), Some(254));
        let b1 = SwarmId::nth(first, 254).unwrap();
        assert_eq!(
            (b1.get(), b1.bank(), b1.sysid(), b1.component()),
            (257, 1, 1, 194)
        );
        assert_eq!(b1.address().to_string(), "sysid 1 bank 1");
        assert_eq!(first.address().to_string(), "sysid 1");
        assert_eq!(
            SwarmId::nth(first, 999).map(SwarmId::get),
            Some(3 * 256 + 238)
        );
        assert_eq!(
            SwarmId::nth(first, MAX_VEHICLES - 1).map(SwarmId::get),
            Some(1022)
        );
        assert_eq!(SwarmId::nth(first, MAX_VEHICLES), None);
        assert_eq!(
            SwarmId::nth(SwarmId::from(200u8), 60).map(SwarmId::get),
            Some(262)
        );
    }

    #[test]
    fn a_companion_is_known_by_its_system_and_component() {
        assert_eq!(SwarmId::of_companion(7, 191).map(SwarmId::get), Some(7));
        assert_eq!(SwarmId::of_companion(7, 196).map(SwarmId::get), Some(775));
        for (sys, comp) in [(7, 1), (7, 192), (0, 191), (255, 191), (300, 191)] {
            assert_eq!(SwarmId::of_companion(sys, comp), None, "{sys} {comp}");
        }
    }

    #[test]
    fn numbers_outside_the_banks_are_refused() {
        for v in [0u16, 255, 256, 511, 1023, 1024, 40000] {
            assert_eq!(SwarmId::try_from(v), Err(BadSwarmId(u32::from(v))));
        }
        let id: SwarmId = serde_json::from_str("513").unwrap();
        assert_eq!((id.bank(), id.sysid()), (2, 1));
        assert!(serde_json::from_str::<SwarmId>("256").is_err());
        assert_eq!(serde_json::to_string(&id).unwrap(), "513");
    }
}
