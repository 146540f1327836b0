//! PX4 and ArduPilot (Copter) flight modes as HEARTBEAT `custom_mode` carries them: the one
//! table of names and numbers that the FC session, `cmufc check` and the SITL's FC
//! personalities share.
//!
//! PX4 (`px4_custom_mode.h`): the main mode in byte 2 of `custom_mode`, the AUTO sub mode in
//! byte 3. ArduCopter (`mode.h`, `Mode::Number`): `custom_mode` is the mode number.

/// The flight stack on the other end, from HEARTBEAT.autopilot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Autopilot {
    /// MAV_AUTOPILOT_PX4: OFFBOARD mode, caller-flown climb.
    Px4,
    /// MAV_AUTOPILOT_ARDUPILOTMEGA: GUIDED mode, NAV_TAKEOFF climb.
    ArduPilot,
}

/// PX4 main modes by number ("" where unused).
pub const PX4_MAIN: [&str; 9] = [
    "",
    "MANUAL",
    "ALTCTL",
    "POSCTL",
    "AUTO",
    "ACRO",
    "OFFBOARD",
    "STABILIZED",
    "RATTITUDE",
];

/// PX4 AUTO (main mode 4) sub modes by number ("" where unused).
pub const PX4_AUTO: [&str; 10] = [
    "",
    "AUTO.READY",
    "AUTO.TAKEOFF",
    "AUTO.LOITER",
    "AUTO.MISSION",
    "AUTO.RTL",
    "AUTO.LAND",
    "",
    "AUTO.FOLLOW_TARGET",
    "AUTO.PRECLAND",
];

/// PX4's AUTO main mode.
pub const PX4_MAIN_AUTO: u8 = 4;

/// ArduCopter modes by number ("" where unused).
pub const COPTER: [&str; 28] = [
    "STABILIZE",
    "ACRO",
    "ALT_HOLD",
    "AUTO",
    "GUIDED",
    "LOITER",
    "RTL",
    "CIRCLE",
    "",
    "LAND",
    "",
    "DRIFT",
    "",
    "SPORT",
    "FLIP",
    "AUTOTUNE",
    "POSHOLD",
    "BRAKE",
    "THROW",
    "AVOID_ADSB",
    "GUIDED_NOGPS",
    "SMART_RTL",
    "FLOWHOLD",
    "FOLLOW",
    "ZIGZAG",
    "SYSTEMID",
    "AUTOROTATE",
    "AUTO_RTL",
];

/// PX4's `custom_mode` of main mode `main` and sub mode `sub`.
pub fn px4_custom_mode(main: u8, sub: u8) -> u32 {
    (u32::from(main) << 16) | (u32::from(sub) << 24)
}

/// The name a GCS shows for `custom_mode`, when the table has one.
pub fn known_name(ap: Autopilot, custom_mode: u32) -> Option<&'static str> {
    let pick = |table: &'static [&'static str], i: u32| {
        table.get(i as usize).copied().filter(|n| !n.is_empty())
    };
    match ap {
        Autopilot::Px4 => {
            let (main, sub) = ((custom_mode >> 16) & 0xFF, custom_mode >> 24);
            if main == u32::from(PX4_MAIN_AUTO) {
                pick(&PX4_AUTO, sub)
            } else {
                pick(&PX4_MAIN, main)
            }
        }
        Autopilot::ArduPilot => pick(&COPTER, custom_mode),
    }
}

/// A readable name of `custom_mode` for events and reports, with the number where the
/// table has none ("AUTO.99", "PX4 mode 42", "mode 99", "custom_mode 0x..").
pub fn mode_name(ap: Option<Autopilot>, custom_mode: u32) -> String {
    let Some(ap) = ap else {
        return format!("custom_mode {custom_mode:#x}");
    };
    if let Some(n) = known_name(ap, custom_mode) {
        return n.to_string();
    }
    let (main, sub) = ((custom_mode >> 16) & 0xFF, custom_mode >> 24);
    match ap {
        Autopilot::Px4 if main == u32::from(PX4_MAIN_AUTO) => format!("AUTO.{sub}"),
        Autopilot::Px4 => format!("PX4 mode {main}"),
        Autopilot::ArduPilot => format!("mode {custom_mode}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_the_autopilots_numbering() {
        let px4 = Some(Autopilot::Px4);
        assert_eq!(mode_name(px4, px4_custom_mode(6, 0)), "OFFBOARD");
        assert_eq!(mode_name(px4, px4_custom_mode(3, 0)), "POSCTL");
        assert_eq!(mode_name(px4, px4_custom_mode(4, 3)), "AUTO.LOITER");
        assert_eq!(mode_name(px4, px4_custom_mode(4, 6)), "AUTO.LAND");
        assert_eq!(mode_name(px4, px4_custom_mode(4, 99)), "AUTO.99");
        assert_eq!(mode_name(px4, px4_custom_mode(4, 7)), "AUTO.7");
        assert_eq!(mode_name(px4, px4_custom_mode(42, 0)), "PX4 mode 42");
        let apm = Some(Autopilot::ArduPilot);
        assert_eq!(mode_name(apm, 4), "GUIDED");
        assert_eq!(mode_name(apm, 5), "LOITER");
        assert_eq!(mode_name(apm, 9), "LAND");
        assert_eq!(mode_name(apm, 17), "BRAKE");
        assert_eq!(mode_name(apm, 27), "AUTO_RTL");
        assert_eq!(mode_name(apm, 8), "mode 8");
        assert_eq!(mode_name(None, 4), "custom_mode 0x4");
    }
}
