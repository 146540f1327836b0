//! What the FC tells the session: HEARTBEAT (autopilot, mode, armed), the own fix,
//! COMMAND_ACK and STATUSTEXT; and the per-poll watchdogs (FC heartbeat, own position, and
//! control taken by a pilot or GCS).

use super::pursuit::{Outcome, cmd_name};
use super::{Autopilot, Beat, FcSession, Fix, Phase, mode_name};
use mavlink::dialects::ardupilotmega::{
    COMMAND_ACK_DATA, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, MavAutopilot, MavModeFlag,
    MavResult, MavSeverity, MavType, STATUSTEXT_DATA,
};

impl FcSession {
    pub(super) fn on_heartbeat(&mut self, now: f64, d: &HEARTBEAT_DATA) {
        let ap = match (d.mavtype, d.autopilot) {
            (MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER, _) => None,
            (_, MavAutopilot::MAV_AUTOPILOT_PX4) => Some(Autopilot::Px4),
            (_, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA) => Some(Autopilot::ArduPilot),
            _ => None,
        };
        // A GCS, a companion, another autopilot type, or one that contradicts the first.
        let Some(ap) = ap.filter(|&a| self.autopilot.is_none_or(|s| s == a)) else {
            self.stats.not_fc += 1;
            return;
        };
        let armed = d
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        self.beat = Some(Beat {
            t: now,
            custom_mode: d.custom_mode,
            armed,
        });
        self.ever_armed |= armed;
        match self.phase {
            Phase::WaitHeartbeat => {
                self.autopilot = Some(ap);
                self.info(format!("{ap:?} autopilot on system {}", self.cfg.sysid));
                self.enter(now, Phase::RequestStreams);
            }
            Phase::FcLost if !self.ever_armed => {
                // The FC may have rebooted: start over, keeping what it told us.
                self.info("FC heartbeat back before arming: setting up again".into());
                *self = Self {
                    phase: Phase::FcLost,
                    autopilot: self.autopilot,
                    beat: self.beat,
                    fix: self.fix,
                    run: self.run,
                    events: std::mem::take(&mut self.events),
                    stats: self.stats,
                    ..Self::new(self.cfg.clone())
                };
                self.enter(now, Phase::RequestStreams);
            }
            Phase::FcLost if !self.noticed => {
                self.noticed = true;
                self.info("FC heartbeat back; the vehicle was armed, so FcLost stays".into());
            }
            Phase::Takeoff | Phase::Climb | Phase::Flying => self.check_control(now),
            _ => {}
        }
    }

    pub(super) fn on_position(&mut self, now: f64, d: &GLOBAL_POSITION_INT_DATA) {
        let fix = (-900_000_000..=900_000_000).contains(&d.lat)
            && (-1_800_000_000..=1_800_000_000).contains(&d.lon)
            && !(d.lat == 0 && d.lon == 0);
        if !fix {
            self.stats.bad_position += 1;
            return;
        }
        self.fix = Some(Fix {
            t: now,
            relative_alt_m: f64::from(d.relative_alt) * 1e-3,
        });
    }

    pub(super) fn on_ack(&mut self, now: f64, d: &COMMAND_ACK_DATA) {
        let Some(p) = self.pending.as_mut().filter(|p| p.command.cmd == d.command) else {
            self.stats.stray_acks += 1;
            return;
        };
        match d.result {
            MavResult::MAV_RESULT_ACCEPTED => {
                self.pending = None;
                self.outcome = Some(Outcome::Accepted);
            }
            MavResult::MAV_RESULT_IN_PROGRESS => p.sent_at = now,
            r => {
                let cmd = p.command.cmd;
                self.pending = None;
                self.outcome = Some(Outcome::Refused(r));
                self.warn(format!("{} refused: {r:?} ({})", cmd_name(cmd), r as u32));
            }
        }
    }

    pub(super) fn on_statustext(&mut self, d: &STATUSTEXT_DATA) {
        let bytes: &[u8] = &d.text[..];
        let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
        let text = format!("FC: {}", String::from_utf8_lossy(&bytes[..end]));
        if d.severity as u32 <= MavSeverity::MAV_SEVERITY_WARNING as u32 {
            self.warn(text);
        } else {
            self.info(text);
        }
    }

    pub(super) fn watch_fc(&mut self, now: f64) {
        let active = matches!(
            self.phase,
            Phase::RequestStreams
                | Phase::WaitPosition
                | Phase::PreStream
                | Phase::SetMode
                | Phase::Arm
                | Phase::Takeoff
                | Phase::Climb
                | Phase::Flying
                | Phase::Ending
        );
        if active && !self.fc_alive(now) {
            self.warn(format!(
                "no FC HEARTBEAT for {} s in {:?}: not commanding (FcLost)",
                self.cfg.fc_heartbeat_timeout_s, self.phase
            ));
            self.enter(now, Phase::FcLost);
        }
    }

    pub(super) fn watch_position(&mut self, now: f64) {
        if self.phase != Phase::Flying {
            return;
        }
        let fresh = self.position_fresh(now);
        if !fresh && !self.stale_reported {
            self.stale_reported = true;
            self.warn(format!(
                "own position older than {} s: formation setpoints paused",
                self.cfg.position_timeout_s
            ));
        } else if fresh && self.stale_reported {
            self.stale_reported = false;
            self.info("own position fresh again: formation setpoints resume".into());
        }
    }

    /// Goes from Takeoff/Climb/Flying to PilotOverride if the latest HEARTBEAT shows
    /// another mode or disarmed.
    pub(super) fn check_control(&mut self, now: f64) {
        let Some(b) = self.beat else { return };
        let target = self.flight_mode();
        let why = if !b.armed {
            "vehicle disarmed".to_string()
        } else if !self.shows(target, b.custom_mode) {
            let cur = mode_name(self.autopilot, b.custom_mode);
            format!(
                "vehicle left {} for {cur} (pilot or GCS)",
                self.name(target)
            )
        } else {
            return;
        };
        self.warn(format!(
            "{why} in {:?}: stopping commands; the session will not take control back",
            self.phase
        ));
        self.enter(now, Phase::PilotOverride);
    }
}
