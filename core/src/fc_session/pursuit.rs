//! The command in flight: one COMMAND_LONG at a time, re-sent with a rising `confirmation`
//! while unacknowledged, and the pursuit of a phase's goal through refusals, missing ACKs
//! and acceptances that no HEARTBEAT confirms.

use super::FcSession;
use crate::commands::{self, Command};
use crate::proto::MavMessage;
use mavlink::dialects::ardupilotmega::{MavCmd, MavResult};

/// The command awaiting its COMMAND_ACK.
#[derive(Debug, Clone, Copy)]
pub(super) struct Pending {
    /// The command (ACKs are matched on its id; its parameters are re-transmitted).
    pub(super) command: Command,
    /// Last transmission, s.
    pub(super) sent_at: f64,
    /// Transmissions so far (1 + retries).
    pub(super) sends: u32,
}

/// How the last command of the current phase ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Outcome {
    /// MAV_RESULT_ACCEPTED.
    Accepted,
    /// Any other final result.
    Refused(MavResult),
    /// No ACK after `command_retries` re-transmissions.
    NoAck,
}

/// Progress towards the current phase's goal (reset on every phase change).
#[derive(Debug, Clone, Copy)]
pub(super) struct Goal {
    /// Refusals, timeouts and unconfirmed acceptances so far.
    pub(super) failures: u32,
    /// Commands issued (not counting re-transmissions).
    pub(super) rounds: u32,
    /// No new attempt before this time, s.
    pub(super) next_at: f64,
    /// Accepted: a HEARTBEAT must confirm it before this time, s.
    pub(super) confirm_by: Option<f64>,
}

pub(super) const FRESH_GOAL: Goal = Goal {
    failures: 0,
    rounds: 0,
    next_at: f64::NEG_INFINITY,
    confirm_by: None,
};

/// Result of one step towards a goal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Pursuit {
    /// Still trying.
    Waiting,
    /// ACCEPTED, and the ACK is the confirmation.
    Accepted,
    /// The budget is spent.
    Exhausted,
}

/// "MAV_CMD_X (n)", for events.
pub(super) fn cmd_name(cmd: MavCmd) -> String {
    format!("{cmd:?} ({})", cmd as u32)
}

/// Refusals that no retry will change.
pub(super) fn is_permanent(r: MavResult) -> bool {
    matches!(
        r,
        MavResult::MAV_RESULT_UNSUPPORTED
            | MavResult::MAV_RESULT_COMMAND_INT_ONLY
            | MavResult::MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME
    )
}

impl FcSession {
    pub(super) fn service_pending(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        let (sysid, retries) = (self.cfg.sysid, self.cfg.command_retries);
        let Some(p) = self.pending.as_mut() else {
            return;
        };
        if now - p.sent_at < self.cfg.command_timeout_s {
            return;
        }
        if p.sends <= retries {
            let confirmation = u8::try_from(p.sends).unwrap_or(u8::MAX);
            out.push(p.command.to_message(sysid, confirmation));
            p.sends += 1;
            p.sent_at = now;
        } else {
            let (cmd, sends) = (p.command.cmd, p.sends);
            self.pending = None;
            self.outcome = Some(Outcome::NoAck);
            self.warn(format!(
                "{}: no COMMAND_ACK after {sends} sends",
                cmd_name(cmd)
            ));
        }
    }

    /// One step towards a goal reached by `command`. The caller checks the goal itself (from
    /// HEARTBEAT) first; here refusals wait `retry_s`, an ACCEPTED not confirmed by a
    /// HEARTBEAT within `fc_heartbeat_timeout_s` counts as a failure, and the budget is
    /// `deadline` if given, else `command_retries` failures (a missing ACK ends it).
    pub(super) fn pursue(
        &mut self,
        now: f64,
        out: &mut Vec<MavMessage>,
        command: Command,
        ack_confirms: bool,
        deadline: Option<f64>,
        retry_s: f64,
    ) -> Pursuit {
        match self.outcome.take() {
            Some(Outcome::Accepted) if ack_confirms => return Pursuit::Accepted,
            Some(Outcome::Accepted) => {
                self.goal.confirm_by = Some(now + self.cfg.fc_heartbeat_timeout_s);
            }
            Some(Outcome::Refused(r)) => {
                self.goal.failures += 1;
                self.goal.next_at = now + retry_s;
                if is_permanent(r) {
                    return Pursuit::Exhausted;
                }
            }
            Some(Outcome::NoAck) => {
                self.goal.failures += 1;
                self.goal.next_at = now;
                if deadline.is_none() {
                    return Pursuit::Exhausted;
                }
            }
            None => {}
        }
        if self.goal.confirm_by.is_some_and(|t| now > t) {
            self.warn(format!(
                "{} ACCEPTED but no HEARTBEAT confirms it after {} s",
                cmd_name(command.cmd),
                self.cfg.fc_heartbeat_timeout_s
            ));
            self.goal.failures += 1;
            self.goal.confirm_by = None;
            self.goal.next_at = now;
        }
        let spent = match deadline {
            Some(t) => now > t,
            None => self.goal.failures > self.cfg.command_retries,
        };
        if spent {
            return Pursuit::Exhausted;
        }
        if self.pending.is_none() && self.goal.confirm_by.is_none() && now >= self.goal.next_at {
            self.goal.rounds += 1;
            self.send(now, out, command);
        }
        Pursuit::Waiting
    }

    /// Sends `command` as the one in flight (`confirmation` 0: a new command).
    pub(super) fn send(&mut self, now: f64, out: &mut Vec<MavMessage>, command: Command) {
        out.push(command.to_message(self.cfg.sysid, 0));
        self.pending = Some(Pending {
            command,
            sent_at: now,
            sends: 1,
        });
        self.outcome = None;
    }

    /// ArduPilot's REQUEST_DATA_STREAM POSITION fallback at `position_hz`.
    pub(super) fn request_data_stream(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        let rate_hz = self.cfg.position_hz.clamp(10.0, 100.0) as u16;
        out.push(commands::request_position_stream(self.cfg.sysid, rate_hz));
        self.fallback_at = Some(now);
    }
}
