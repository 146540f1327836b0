//! A simulated safety pilot: what the pilot of a real vehicle does for a daemon with
//! `fc.auto_arm = false` (the field configs). It reads the daemon's STATUSTEXTs as the GCS
//! shows them and works the vehicle's RC after a reaction time:
//!
//! - the daemon is "waiting for the pilot to select OFFBOARD/GUIDED" (its own mode
//!   request gave up): flip the mode switch to the daemon's mode, retrying while the FC
//!   refuses (PX4 without a setpoint stream);
//! - the daemon is "waiting for the pilot to arm" (it has the vehicle in OFFBOARD/GUIDED,
//!   disarmed): arm, retrying while the FC refuses (ArduPilot before its EKF has a
//!   position).
//!
//! That is all the daemon leaves to the pilot: it requests the mode itself while the
//! vehicle is disarmed, and takes off itself once armed (PX4 by climb setpoints, ArduPilot
//! with NAV_TAKEOFF), so the pilot never takes off. The pilot never touches an armed
//! vehicle: a mode switch after arming would be a pilot override, which ends the daemon's
//! control for good (`core/src/fc_session.rs`).
//!
//! Pure: `now` (the vehicle's boot clock, seconds) is an input, and the pilot acts on the
//! [`FlightController`] directly, as the RC does.

use crate::personality::{ApMode, Autopilot, FlightController, Mode, Px4Mode};
use cmufc_core::fc_session::{PILOT_ARM_NOTICE, PILOT_MODE_NOTICE};

/// How fast the pilot is.
#[derive(Debug, Clone, PartialEq)]
pub struct PilotConfig {
    /// From the daemon's notice to the pilot's action, s. Default 2.
    pub reaction_s: f64,
    /// From a refusal by the FC to the next try, s. Default 3.
    pub retry_s: f64,
}

impl Default for PilotConfig {
    fn default() -> Self {
        Self {
            reaction_s: 2.0,
            retry_s: 3.0,
        }
    }
}

/// What the daemon asked the pilot to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// Select OFFBOARD (PX4) or GUIDED (ArduPilot).
    SelectMode,
    /// Arm.
    Arm,
}

/// The pilot of one vehicle.
#[derive(Debug, Clone)]
pub struct Pilot {
    /// Reaction and retry times.
    cfg: PilotConfig,
    /// The daemon's notice being put together (continuation chunks start with "..").
    line: String,
    /// The request being worked on, and when the pilot acts on it next (boot clock, s).
    due: Option<(Request, f64)>,
}

/// The daemon's flight mode on this FC.
fn flight_mode(ap: Autopilot) -> Mode {
    match ap {
        Autopilot::Px4 => Mode::Px4(Px4Mode::Offboard),
        Autopilot::ArduPilot => Mode::Ap(ApMode::Guided),
    }
}

impl Pilot {
    /// A pilot with nothing to do yet.
    pub fn new(cfg: PilotConfig) -> Self {
        Self {
            cfg,
            line: String::new(),
            due: None,
        }
    }

    /// The request being worked on, if any.
    pub fn pending(&self) -> Option<Request> {
        self.due.map(|(r, _)| r)
    }

    /// A STATUSTEXT from this vehicle's companion (component 191), as the GCS shows it.
    pub fn hear(&mut self, now: f64, text: &str) {
        let text = text.trim_end_matches('\0');
        match text.strip_prefix("..") {
            Some(rest) => {
                self.line.push(' ');
                self.line.push_str(rest);
            }
            None => text.clone_into(&mut self.line),
        }
        let req = if self.line.contains(PILOT_ARM_NOTICE) {
            Request::Arm
        } else if self.line.contains(PILOT_MODE_NOTICE) {
            Request::SelectMode
        } else {
            return;
        };
        if self.pending() != Some(req) {
            self.due = Some((req, now + self.cfg.reaction_s));
        }
    }

    /// Works the RC if an action is due at `now`, and says what it did, for the SITL's log:
    /// "armed in GUIDED", "arming refused: PreArm: Need Position Estimate", "selected
    /// OFFBOARD" (a refusal's STATUSTEXT goes out with the FC's next outputs). A request
    /// for an armed vehicle is dropped: someone else is flying it.
    pub fn act(&mut self, now: f64, fc: &mut FlightController) -> Option<String> {
        let (req, at) = self.due?;
        if now < at {
            return None;
        }
        if fc.armed() {
            self.due = None;
            return None;
        }
        let mode = flight_mode(fc.autopilot());
        match req {
            Request::SelectMode if fc.mode() == mode => {
                self.due = None;
                None
            }
            Request::SelectMode if fc.pilot_set_mode(now, mode) => {
                self.due = None;
                Some(format!("selected {}", mode.name()))
            }
            Request::SelectMode => {
                self.due = Some((req, now + self.cfg.retry_s));
                Some(format!("{} refused", mode.name()))
            }
            // Only in the daemon's mode: it asks again when the vehicle is back in it.
            Request::Arm if fc.mode() != mode => {
                self.due = None;
                Some(format!(
                    "not arming in {}: not {}",
                    fc.mode_name(),
                    mode.name()
                ))
            }
            Request::Arm => match fc.pilot_arm(now) {
                Ok(()) => {
                    self.due = None;
                    Some(format!("armed in {}", mode.name()))
                }
                Err(why) => {
                    self.due = Some((req, now + self.cfg.retry_s));
                    Some(format!("arming refused: {why}"))
                }
            },
        }
    }
}

#[cfg(test)]
mod tests {
    //! The pilot with the daemon's own FC session (`auto_arm = false`) and the FC
    //! personality in lockstep: the session gets to Flying, only the pilot arms, and the
    //! pilot never touches the vehicle once it is armed.

    use super::*;
    use crate::personality::FcConfig;
    use cmufc_core::fc_session::{FcSession, Phase, SessionConfig, Setpoints};
    use cmufc_core::geo::GeoOrigin;
    use cmufc_core::proto::{COMP_AUTOPILOT, COMP_ONBOARD, MavHeader, MavMessage};
    use mavlink::dialects::ardupilotmega::{
        MavCmd, MavFrame, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
    };

    const COMPANION: MavHeader = MavHeader {
        system_id: 1,
        component_id: COMP_ONBOARD,
        sequence: 0,
    };
    const FC: MavHeader = MavHeader {
        system_id: 1,
        component_id: COMP_AUTOPILOT,
        sequence: 0,
    };

    fn velocity(v: [f64; 3]) -> MavMessage {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            vx: v[0] as f32,
            vy: v[1] as f32,
            vz: v[2] as f32,
            type_mask: PositionTargetTypemask::from_bits_truncate(
                cmufc_core::agent::VELOCITY_ONLY_MASK,
            ),
            target_system: 1,
            target_component: COMP_AUTOPILOT,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        })
    }

    /// What one lockstep flight saw.
    struct Flight {
        session: FcSession,
        fc: FlightController,
        /// The pilot's acts with their times.
        acts: Vec<(f64, String)>,
        /// Commands the session sent.
        commands: Vec<MavCmd>,
        /// Mode changes while armed, (time, mode name).
        armed_modes: Vec<(f64, &'static str)>,
    }

    /// The session, the FC and the pilot for `t_end` s at 100 Hz, the vehicle tracking the
    /// FC's demand exactly.
    fn fly(fc_cfg: FcConfig, t_end: f64) -> Flight {
        let mut scfg = SessionConfig::new(1, 10.0);
        scfg.auto_arm = false;
        let mut session = FcSession::new(scfg);
        let mut fc = FlightController::new(fc_cfg);
        let mut pilot = Pilot::new(PilotConfig::default());
        let (mut pos, dt, origin) = ([0.0f64; 3], 0.01, GeoOrigin::default());
        let (mut acts, mut commands, mut armed_modes) = (vec![], vec![], vec![]);
        let mut last_mode = fc.mode_name();
        for step in 0..(t_end / dt) as u64 {
            let t = step as f64 * dt;
            let mut from_fc = fc.poll(t, pos, [0.0; 3], &origin);
            let (cmds, events) = session.poll(t);
            let mut to_fc = cmds;
            let sp = match session.setpoints(t) {
                Setpoints::Hold => Some([0.0; 3]),
                Setpoints::Climb => {
                    let h = session.relative_alt_m().unwrap_or(0.0);
                    Some([0.0, 0.0, -(0.8 * (10.0 - h)).clamp(0.5, 2.5)])
                }
                Setpoints::Formation => Some([1.0, 0.0, 0.0]),
                Setpoints::None => None,
            };
            if let Some(v) = sp.filter(|_| step % 5 == 0) {
                to_fc.push(velocity(v));
                session.note_setpoint_sent(t);
            }
            for m in &to_fc {
                if let MavMessage::COMMAND_LONG(c) = m {
                    commands.push(c.command);
                }
                from_fc.extend(fc.handle(t, &COMPANION, m));
            }
            for e in events {
                let (cmufc_core::fc_session::Event::Info(s)
                | cmufc_core::fc_session::Event::Warn(s)) = e;
                // The daemon sends a long notice in 50-byte chunks split at a space
                // (ASCII here); the pilot puts them together.
                match s.get(..50).and_then(|h| h.rfind(' ')) {
                    Some(cut) if s.len() > 50 => {
                        pilot.hear(t, &s[..cut]);
                        pilot.hear(t, &format!("..{}", &s[cut + 1..]));
                    }
                    _ => pilot.hear(t, &s),
                }
            }
            if let Some(a) = pilot.act(t, &mut fc) {
                acts.push((t, a));
            }
            for m in &from_fc {
                session.handle(t, &FC, m);
            }
            if fc.armed() && fc.mode_name() != last_mode {
                armed_modes.push((t, fc.mode_name()));
            }
            last_mode = fc.mode_name();
            let v = fc.velocity_demand(t).unwrap_or([0.0; 3]);
            for i in 0..3 {
                pos[i] += v[i] * dt;
            }
        }
        Flight {
            session,
            fc,
            acts,
            commands,
            armed_modes,
        }
    }

    #[test]
    fn px4_the_pilot_arms_in_offboard_and_the_daemon_climbs() {
        // Given a PX4 vehicle and a daemon that never arms
        let f = fly(FcConfig::px4(1), 30.0);
        // Then the daemon set OFFBOARD itself, the pilot armed once, and it flies
        assert_eq!(*f.session.phase(), Phase::Flying, "{:?}", f.acts);
        assert!(f.commands.contains(&MavCmd::MAV_CMD_DO_SET_MODE));
        assert!(!f.commands.contains(&MavCmd::MAV_CMD_COMPONENT_ARM_DISARM));
        assert_eq!(f.acts.len(), 1, "{:?}", f.acts);
        assert_eq!(f.acts[0].1, "armed in OFFBOARD");
        // And nobody changed the mode of the armed vehicle
        assert!(f.armed_modes.is_empty(), "{:?}", f.armed_modes);
        assert_eq!(f.fc.mode_name(), "OFFBOARD");
    }

    #[test]
    fn ardupilot_the_pilot_arms_after_the_ekf_and_the_daemon_takes_off() {
        // Given ArduPilot whose EKF is ready at 8 s, RC arming allowed in GUIDED
        let cfg = FcConfig {
            ekf_ready_after_s: 8.0,
            guided_rc_arming: true,
            ..FcConfig::ardupilot(1)
        };
        let f = fly(cfg, 40.0);
        // Then the pilot was refused until the EKF was ready, then armed; the daemon sent
        // NAV_TAKEOFF itself and flies
        assert_eq!(*f.session.phase(), Phase::Flying, "{:?}", f.acts);
        let notes: Vec<&str> = f.acts.iter().map(|a| a.1.as_str()).collect();
        assert!(notes.len() >= 2, "{notes:?}");
        assert!(
            notes[..notes.len() - 1]
                .iter()
                .all(|n| *n == "arming refused: PreArm: Need Position Estimate"),
            "{notes:?}"
        );
        assert_eq!(notes.last(), Some(&"armed in GUIDED"));
        let (t_armed, _) = f.acts.last().unwrap();
        assert!(*t_armed >= 8.0);
        assert!(f.commands.contains(&MavCmd::MAV_CMD_NAV_TAKEOFF));
        assert!(!f.commands.contains(&MavCmd::MAV_CMD_COMPONENT_ARM_DISARM));
        assert!(f.armed_modes.is_empty(), "{:?}", f.armed_modes);
    }

    #[test]
    fn ardupilot_without_guid_options_the_pilot_keeps_trying_and_nothing_flies() {
        // Given ArduPilot with GUID_OPTIONS = 0: GUIDED cannot be armed from the RC
        let f = fly(FcConfig::ardupilot(1), 20.0);
        // Then every try is refused, and the daemon waits in Arm without arming
        assert!(!f.acts.is_empty());
        assert!(
            f.acts
                .iter()
                .all(|a| a.1 == "arming refused: Arm: Mode not armable"),
            "{:?}",
            f.acts
        );
        assert_eq!(*f.session.phase(), Phase::Arm);
        assert!(!f.fc.armed());
    }

    #[test]
    fn a_mode_request_is_answered_with_the_mode_switch_after_the_reaction_time() {
        // Given PX4 disarmed in Hold with a setpoint stream, and a pilot
        let mut fc = FlightController::new(FcConfig::px4(1));
        let mut pilot = Pilot::new(PilotConfig::default());
        fc.handle(0.0, &COMPANION, &velocity([0.0; 3]));
        // When the daemon's notice arrives in two chunks
        pilot.hear(0.0, "OFFBOARD could not be set: waiting for the pilot");
        assert_eq!(pilot.pending(), None);
        pilot.hear(0.0, "..to select it");
        assert_eq!(pilot.pending(), Some(Request::SelectMode));
        // Then nothing happens before the reaction time, and OFFBOARD at it
        assert_eq!(pilot.act(1.9, &mut fc), None);
        fc.handle(2.0, &COMPANION, &velocity([0.0; 3]));
        assert_eq!(
            pilot.act(2.0, &mut fc).as_deref(),
            Some("selected OFFBOARD")
        );
        assert_eq!(fc.mode_name(), "OFFBOARD");
        assert!(!fc.armed());
        // And a request for an armed vehicle is dropped without touching it
        fc.handle(2.0, &COMPANION, &velocity([0.0; 3]));
        assert!(fc.pilot_arm(2.0).is_ok());
        assert!(fc.pilot_set_mode(2.0, Mode::Px4(Px4Mode::Posctl)));
        pilot.hear(
            3.0,
            "armed in POSCTL: waiting for the pilot to select OFFBOARD",
        );
        assert_eq!(pilot.act(10.0, &mut fc), None);
        assert_eq!(fc.mode_name(), "POSCTL");
    }
}
