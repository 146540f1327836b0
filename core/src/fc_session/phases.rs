//! One step of the set-up and end phases per poll: streams, position, PX4's proof of life,
//! mode, arming, take-off and the end mode, each towards its goal as the FC's HEARTBEAT
//! confirms it.

use super::pursuit::{Outcome, Pursuit};
use super::{
    ARM_RETRY_INTERVAL_S, Autopilot, CLIMB_TOLERANCE_M, FcSession, GUIDED_STOP_S,
    MAX_SETPOINT_GAP_S, Mode, PILOT_ARM_NOTICE, PILOT_MODE_NOTICE, Phase, RESUME_TOLERANCE_M,
    mode_name,
};
use crate::commands::Command;
use crate::proto::MavMessage;
use mavlink::MessageData;
use mavlink::dialects::ardupilotmega::{GLOBAL_POSITION_INT_DATA, LOCAL_POSITION_NED_DATA};

/// Messages requested with SET_MESSAGE_INTERVAL, in order.
pub(super) const STREAMS: [u32; 2] = [GLOBAL_POSITION_INT_DATA::ID, LOCAL_POSITION_NED_DATA::ID];

impl FcSession {
    pub(super) fn step(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        match self.phase {
            Phase::RequestStreams => self.step_streams(now, out),
            Phase::WaitPosition => self.step_wait_position(now, out),
            Phase::PreStream if self.prestream_done(now) => {
                self.info("setpoint stream established: requesting OFFBOARD".into());
                self.enter(now, Phase::SetMode);
            }
            Phase::SetMode => self.step_set_mode(now, out),
            Phase::Arm => self.step_arm(now, out),
            Phase::Takeoff => self.step_takeoff(now, out),
            Phase::Climb if self.climb_done() && self.position_fresh(now) => {
                self.info(format!("at H = {} m: flying", self.cfg.altitude_m));
                self.enter(now, Phase::Flying);
            }
            Phase::Ending => self.step_ending(now, out),
            _ => {}
        }
    }

    pub(super) fn step_streams(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        match self.outcome.take() {
            Some(Outcome::Accepted) => self.stream_idx += 1,
            Some(_) => {
                self.interval_failed = true;
                self.stream_idx += 1;
            }
            None => {}
        }
        if self.pending.is_some() {
            return;
        }
        if let Some(&id) = STREAMS.get(self.stream_idx) {
            let interval_us = (1e6 / self.cfg.position_hz.clamp(10.0, 100.0)) as f32;
            self.send(now, out, Command::set_message_interval(id, interval_us));
            return;
        }
        if self.interval_failed {
            if self.autopilot == Some(Autopilot::ArduPilot) {
                self.warn("SET_MESSAGE_INTERVAL failed: using REQUEST_DATA_STREAM".into());
                self.request_data_stream(now, out);
            } else {
                self.warn("SET_MESSAGE_INTERVAL failed: relying on PX4's default streams".into());
            }
        }
        self.enter(now, Phase::WaitPosition);
    }

    pub(super) fn step_wait_position(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        if self.position_fresh(now) {
            self.info("valid position estimate".into());
            // A restarted daemon: the vehicle is already armed in our mode and flying at
            // H. Resume the formation at once: no hold stream (it would brake the vehicle),
            // no mode request, no arming.
            let target = self.flight_mode();
            let resume = self
                .beat
                .is_some_and(|b| b.armed && self.shows(target, b.custom_mode))
                && self.fix.is_some_and(|f| {
                    (f.relative_alt_m - self.cfg.altitude_m).abs() <= RESUME_TOLERANCE_M
                });
            if resume {
                let alt = self.fix.map_or(0.0, |f| f.relative_alt_m);
                self.info(format!(
                    "armed in {} at {alt:.1} m: resuming the formation",
                    self.name(target)
                ));
                self.enter(now, Phase::Flying);
                return;
            }
            let next = match self.autopilot {
                Some(Autopilot::Px4) => Phase::PreStream,
                _ => Phase::SetMode,
            };
            self.enter(now, next);
            return;
        }
        let last = self.fallback_at.map_or(self.since, |t| t.max(self.since));
        if now - last < self.cfg.stream_fallback_s {
            return;
        }
        let first = !self.noticed;
        self.noticed = true;
        if self.autopilot == Some(Autopilot::ArduPilot) {
            if first {
                self.warn(format!(
                    "no position after {} s: requesting REQUEST_DATA_STREAM POSITION",
                    self.cfg.stream_fallback_s
                ));
            }
            self.request_data_stream(now, out);
        } else if first {
            self.warn("no GLOBAL_POSITION_INT with a fix yet: waiting".into());
        }
    }

    pub(super) fn step_set_mode(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        if self.setpoints_lapsed(now) {
            return;
        }
        let Some(b) = self.beat else { return };
        let target = self.flight_mode();
        if self.shows(target, b.custom_mode) {
            self.info(format!("{} confirmed by HEARTBEAT", self.name(target)));
            self.enter(now, Phase::Arm);
            return;
        }
        if b.armed {
            // Armed in another mode: the pilot is flying. Never take over.
            if !self.noticed {
                self.noticed = true;
                let cur = mode_name(self.autopilot, b.custom_mode);
                let msg = format!("armed in {cur}: {PILOT_MODE_NOTICE} {}", self.name(target));
                self.info(msg);
            }
            return;
        }
        if self.mode_left_to_pilot {
            return;
        }
        let timeout = self.cfg.command_timeout_s;
        if self.pursue(now, out, target.set_mode(), false, None, timeout) == Pursuit::Exhausted {
            self.mode_exhausted(now, target);
        }
    }

    pub(super) fn step_arm(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        if self.setpoints_lapsed(now) {
            return;
        }
        let Some(b) = self.beat else { return };
        let target = self.flight_mode();
        let in_mode = self.shows(target, b.custom_mode);
        if b.armed && in_mode {
            self.info(format!(
                "armed in {}: climbing to {} m",
                self.name(target),
                self.cfg.altitude_m
            ));
            if self.autopilot == Some(Autopilot::ArduPilot) {
                self.enter(now, Phase::Takeoff);
            } else {
                self.climb_by_setpoints = true;
                self.enter(now, Phase::Climb);
            }
            return;
        }
        if !in_mode {
            if !b.armed {
                // ArduPilot resets to STABILIZE early in boot: request the mode again.
                self.reversions += 1;
                let cur = mode_name(self.autopilot, b.custom_mode);
                if self.reversions > self.cfg.command_retries {
                    self.mode_exhausted(now, target);
                } else {
                    self.warn(format!(
                        "mode changed to {cur} before arming: requesting {} again",
                        self.name(target)
                    ));
                }
            }
            if !matches!(self.phase, Phase::Failed(_)) {
                self.enter(now, Phase::SetMode);
            }
            return;
        }
        if !self.cfg.auto_arm {
            if !self.noticed {
                self.noticed = true;
                self.info(format!("in {}: {PILOT_ARM_NOTICE}", self.name(target)));
            }
            return;
        }
        let first = *self.arm_first_at.get_or_insert(now);
        let deadline = Some(first + self.cfg.arm_retry_window_s);
        let arm = Command::arm();
        if self.pursue(now, out, arm, false, deadline, ARM_RETRY_INTERVAL_S) == Pursuit::Exhausted {
            let why = format!(
                "arming not achieved within {} s",
                self.cfg.arm_retry_window_s
            );
            self.fail(now, why);
        }
    }

    pub(super) fn step_takeoff(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        let airborne = self
            .fix
            .is_some_and(|f| f.relative_alt_m > CLIMB_TOLERANCE_M);
        if self.goal.rounds == 0 && airborne {
            self.info("already airborne: climbing with setpoints, no NAV_TAKEOFF".into());
            self.climb_by_setpoints = true;
            self.enter(now, Phase::Climb);
            return;
        }
        let takeoff = Command::takeoff(self.cfg.altitude_m as f32);
        let timeout = self.cfg.command_timeout_s;
        match self.pursue(now, out, takeoff, true, None, timeout) {
            Pursuit::Accepted => {
                self.climb_by_setpoints = false;
                self.enter(now, Phase::Climb);
            }
            Pursuit::Exhausted => self.fail(now, "NAV_TAKEOFF not accepted".into()),
            Pursuit::Waiting => {}
        }
    }

    pub(super) fn step_ending(&mut self, now: f64, out: &mut Vec<MavMessage>) {
        let (Some(end), Some(b)) = (self.end_mode, self.beat) else {
            return;
        };
        if end == self.flight_mode() {
            // ArduPilot's hold: stay in GUIDED, stop, and leave it hovering there.
            if !b.armed {
                self.info("disarmed while ending: done".into());
                self.enter(now, Phase::Done);
            } else if !self.shows(end, b.custom_mode) {
                let cur = mode_name(self.autopilot, b.custom_mode);
                self.warn(format!(
                    "pilot or GCS took over in {cur} while ending: PilotOverride"
                ));
                self.enter(now, Phase::PilotOverride);
            } else if now - self.since >= GUIDED_STOP_S {
                self.info(format!(
                    "stopped: holding in {} at its altitude: done",
                    self.name(end)
                ));
                self.enter(now, Phase::Done);
            }
            return;
        }
        if self.shows(end, b.custom_mode) {
            self.info(format!("{} confirmed by HEARTBEAT: done", self.name(end)));
            self.enter(now, Phase::Done);
        } else if !b.armed {
            self.info("disarmed while ending: done".into());
            self.enter(now, Phase::Done);
        } else if !self.shows(self.flight_mode(), b.custom_mode) {
            let cur = mode_name(self.autopilot, b.custom_mode);
            self.warn(format!(
                "pilot or GCS took over in {cur} while ending: PilotOverride"
            ));
            self.enter(now, Phase::PilotOverride);
        } else {
            let timeout = self.cfg.command_timeout_s;
            if self.pursue(now, out, end.set_mode(), false, None, timeout) == Pursuit::Exhausted {
                let why = format!(
                    "{} not achieved; the FC failsafe takes over",
                    self.name(end)
                );
                self.fail(now, why);
            }
        }
    }

    pub(super) fn mode_exhausted(&mut self, now: f64, target: Mode) {
        let name = self.name(target);
        if self.cfg.auto_arm {
            self.fail(now, format!("{name} could not be set"));
        } else if !self.mode_left_to_pilot {
            self.mode_left_to_pilot = true;
            self.warn(format!("{name} could not be set: {PILOT_MODE_NOTICE} it"));
        }
    }

    /// PX4 before arming: the caller's setpoints stopped, so OFFBOARD would be refused or
    /// left. Back to PreStream.
    pub(super) fn setpoints_lapsed(&mut self, now: f64) -> bool {
        let alive = self.run.is_some_and(|r| now - r.last <= MAX_SETPOINT_GAP_S);
        if self.autopilot != Some(Autopilot::Px4) || alive {
            return false;
        }
        self.warn("hold setpoints stopped before arming: streaming them again first".into());
        self.enter(now, Phase::PreStream);
        true
    }

    pub(super) fn prestream_done(&self, now: f64) -> bool {
        let Some(r) = self.run else { return false };
        let min_count = (2.0 * self.cfg.prestream_s).ceil() as u32 + 1;
        now - r.last <= MAX_SETPOINT_GAP_S
            && r.last - r.first >= self.cfg.prestream_s
            && r.count >= min_count
    }
}
