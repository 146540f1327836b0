//! The flight modes the personalities fly: PX4's and ArduCopter's, with their
//! HEARTBEAT `custom_mode` numbers (names from [`cmufc_core::modes`]), and what PX4's
//! DO_SET_MODE handler selects for a requested main and sub mode.

/// A PX4 mode; numbers and names in [`PX4_MODES`]. OFFBOARD tracks setpoints, AUTO.TAKEOFF
/// climbs to [`PX4_TAKEOFF_ALT_M`](super::PX4_TAKEOFF_ALT_M) then switches to AUTO.LOITER ("Hold"), AUTO.LAND descends
/// and disarms on the ground, AUTO.MISSION is always refused (no mission is ever uploaded),
/// and every other mode holds (no sticks; RTL is not flown).
#[allow(missing_docs)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Px4Mode {
    Manual,
    Altctl,
    Posctl,
    Acro,
    Stabilized,
    Offboard,
    Takeoff,
    Loiter,
    Mission,
    Rtl,
    Land,
}

/// `(mode, main, sub)` in [`Px4Mode`] order (names: [`cmufc_core::modes`]). HEARTBEAT `custom_mode` carries the main
/// mode in byte 2 and the sub mode in byte 3 (`px4_custom_mode.h`).
pub const PX4_MODES: [(Px4Mode, u8, u8); 11] = [
    (Px4Mode::Manual, 1, 0),
    (Px4Mode::Altctl, 2, 0),
    (Px4Mode::Posctl, 3, 0),
    (Px4Mode::Acro, 5, 0),
    (Px4Mode::Stabilized, 7, 0),
    (Px4Mode::Offboard, 6, 0),
    (Px4Mode::Takeoff, 4, 2),
    (Px4Mode::Loiter, 4, 3),
    (Px4Mode::Mission, 4, 4),
    (Px4Mode::Rtl, 4, 5),
    (Px4Mode::Land, 4, 6),
];

/// An ArduCopter mode; numbers and names in [`AP_MODES`]. GUIDED takes off and tracks
/// setpoints, LAND descends and disarms on the ground, every other mode holds.
#[allow(missing_docs)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ApMode {
    Stabilize,
    AltHold,
    Auto,
    Guided,
    Loiter,
    Rtl,
    Land,
    Brake,
}

/// `(mode, number)` in [`ApMode`] order; HEARTBEAT `custom_mode` is the number (names:
/// [`cmufc_core::modes`]).
pub const AP_MODES: [(ApMode, u32); 8] = [
    (ApMode::Stabilize, 0),
    (ApMode::AltHold, 2),
    (ApMode::Auto, 3),
    (ApMode::Guided, 4),
    (ApMode::Loiter, 5),
    (ApMode::Rtl, 6),
    (ApMode::Land, 9),
    (ApMode::Brake, 17),
];

/// A flight mode of either autopilot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// A PX4 mode.
    Px4(Px4Mode),
    /// An ArduCopter mode.
    Ap(ApMode),
}

impl Mode {
    /// HEARTBEAT `custom_mode`.
    pub fn custom_mode(self) -> u32 {
        match self {
            Self::Px4(m) => {
                let (_, main, sub) = PX4_MODES[m as usize];
                cmufc_core::modes::px4_custom_mode(main, sub)
            }
            Self::Ap(m) => AP_MODES[m as usize].1,
        }
    }

    /// The name a GCS shows.
    pub fn name(self) -> &'static str {
        let ap = match self {
            Self::Px4(_) => cmufc_core::modes::Autopilot::Px4,
            Self::Ap(_) => cmufc_core::modes::Autopilot::ArduPilot,
        };
        // Every mode the personalities fly is in the shared table (tested).
        cmufc_core::modes::known_name(ap, self.custom_mode()).unwrap_or("?")
    }

    /// What PX4's DO_SET_MODE handler selects for custom `(main, sub)`: `Ok(None)` for an
    /// unknown main mode (PX4 then ACKs ACCEPTED and stays put), `Err(())` for an unknown
    /// AUTO sub mode (TEMPORARILY_REJECTED). AUTO with sub 0 means AUTO.MISSION.
    pub(super) fn px4_request(main: u8, sub: u8) -> Result<Option<Self>, ()> {
        let sub = if main == 4 && sub == 0 { 4 } else { sub };
        let found = PX4_MODES
            .iter()
            .find(|r| r.1 == main && (main != 4 || r.2 == sub));
        match found {
            Some(r) => Ok(Some(Self::Px4(r.0))),
            None if main == 4 => Err(()),
            None => Ok(None),
        }
    }
}
