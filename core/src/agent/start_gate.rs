//! The start gate: this vehicle's readiness, the ready mask relayed hop by hop in the
//! companion HEARTBEAT, and the latch that lets the virtual leader move.

use super::{Agent, READY_MASK_MAX, STATUS_FRESH_S};
use crate::proto::MavMessage;
use mavlink::dialects::ardupilotmega::{
    HEARTBEAT_DATA, MavAutopilot, MavModeFlag, MavState, MavType,
};

impl Agent {
    /// Marks this vehicle ready (or not) to fly the formation at `now`.
    pub fn set_ready(&mut self, now: f64, ready: bool) {
        match (ready, self.ready_since) {
            (true, None) => self.ready_since = Some(now),
            (false, _) => self.ready_since = None,
            _ => {}
        }
    }

    /// True once the virtual leader has started.
    pub fn started(&self) -> bool {
        self.started
    }

    /// Slots known ready: ours, and what every peer heard in the last 3 s relayed (so
    /// readiness crosses the formation hop by hop, also to peers out of direct range).
    pub fn ready_mask(&self, now: f64) -> u32 {
        let mut mask = 0u32;
        if self.ready_since.is_some() && self.own_slot < 32 {
            mask |= 1 << self.own_slot;
        }
        for (m, t) in self.peer_ready.iter().flatten() {
            if now - t <= 3.0 {
                mask |= m;
            }
        }
        mask
    }

    /// Opens the start gate when every slot is known ready, or when we have waited
    /// `start_gate_timeout_s` since we became ready. Latched. Up to 32 vehicles, "known
    /// ready" is the relayed ready mask; beyond, it is fresh news of every vehicle (before
    /// the start, news comes only from vehicles that say they are ready: see
    /// [`Agent::accept_peer`]), so a large formation does not sit out the timeout.
    pub(super) fn update_start_gate(&mut self, now: f64) -> bool {
        if self.started {
            return true;
        }
        let Some(since) = self.ready_since else {
            return false;
        };
        // Joining a formation that has already started (a restarted daemon): take the
        // freshest started peer's leader copy as ours, then open the gate.
        let joined = self
            .peer_status
            .iter()
            .flatten()
            .filter(|(st, t)| st.started && now - t <= STATUS_FRESH_S)
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(st, _)| st.clone());
        if let Some(st) = joined {
            self.law.follow(
                f64::from(st.sigma),
                f64::from(st.speed),
                f64::from(st.scale),
                1.0,
                &self.ctx,
            );
            self.started = true;
            self.started_at = Some(now);
            return true;
        }
        let n = self.peer_ready.len();
        let full = if n >= 32 { u32::MAX } else { (1u32 << n) - 1 };
        let all = if n <= READY_MASK_MAX {
            self.ready_mask(now) & full == full
        } else {
            (0..n).all(|v| v == self.own_slot || self.news_fresh(v, now, true))
        };
        if all || now - since >= self.cfg.start_gate_timeout_s {
            self.started = true;
            self.started_at = Some(now);
            if self.ctx.assembly.is_some() {
                self.assembly_from = Some(now);
            }
        }
        self.started
    }

    /// The companion's `HEARTBEAT`: an onboard controller, no autopilot; `system_status`
    /// ACTIVE once ready to fly the formation, STANDBY before.
    /// `custom_mode` carries the slots known ready (see [`Agent::ready_mask`]).
    pub fn heartbeat(&self, now: f64) -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self.ready_mask(now),
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: if self.ready_since.is_some() {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        })
    }
}
