//! The forger of a `spoof` fault ([`crate::faults::SpoofMode`]): what it sends its target
//! under the claimed system id, built from the world's truth as an attacker listening to
//! the GCS stream would know it. Pure: the caller owns time and the random stream.

use crate::faults::{FaultSpec, SpoofMode};
use crate::vehicle::Vehicle;
use cmufc_core::geo::GeoOrigin;
use cmufc_core::gossip::SwarmStatus;
use cmufc_core::proto::MavMessage;
use cmufc_core::swarm_id::SwarmId;
use mavlink::dialects::ardupilotmega::{
    HEARTBEAT_DATA, MavAutopilot, MavModeFlag, MavState, MavType,
};
use rand::RngExt;
use std::collections::VecDeque;

/// One forger's state: when it sends next, and what it recorded (for a replay).
#[derive(Debug, Clone, Default)]
pub struct Spoofer {
    next_t: f64,
    /// The claimed vehicle's positions as it sent them: (sim time, frame).
    recorded: VecDeque<(f64, MavMessage)>,
    /// On a signed network, a replay's capture: the claimed vehicle's genuine position
    /// frames, signed, as heard on the air: (sim time, bytes).
    captured: VecDeque<(f64, Vec<u8>)>,
}

/// The world as the forger sees it.
pub struct Truth<'a> {
    /// Sim time, s (also the companions' clock in the lockstep simulator).
    pub t: f64,
    /// Every vehicle, by slot.
    pub vehicles: &'a [Vehicle],
    /// The mission origin.
    pub origin: &'a GeoOrigin,
    /// The route's length, m.
    pub route_length_m: f64,
    /// The formation's vehicles, by slot.
    pub ids: &'a [SwarmId],
}

impl Spoofer {
    /// On a signed network: a `replay` forger hears genuine frame `bytes` (carrying `msg`)
    /// sent by `sender` at sim time `t`, and keeps the claimed vehicle's positions for
    /// [`Spoofer::signed_replays`]. Every other fault ignores it.
    pub fn capture(
        &mut self,
        f: &FaultSpec,
        t: f64,
        sender: SwarmId,
        msg: &MavMessage,
        bytes: &[u8],
    ) {
        let FaultSpec::Spoof {
            claim,
            mode: SpoofMode::Replay,
            delay_s,
            ..
        } = *f
        else {
            return;
        };
        if sender != claim || !matches!(msg, MavMessage::GLOBAL_POSITION_INT(_)) {
            return;
        }
        self.captured.push_back((t, bytes.to_vec()));
        while self
            .captured
            .front()
            .is_some_and(|(c, _)| t - c > delay_s + 1.0)
        {
            self.captured.pop_front();
        }
    }

    /// On a signed network, what a `replay` forger (no key) sends by sim time `t`: the
    /// claimed vehicle's genuine signed bytes from `delay_s` ago ([`Spoofer::capture`]), at
    /// its rate. None for any other fault.
    pub fn signed_replays(&mut self, f: &FaultSpec, t: f64) -> Vec<Vec<u8>> {
        let FaultSpec::Spoof {
            mode: mode @ SpoofMode::Replay,
            rate_hz,
            delay_s,
            ..
        } = *f
        else {
            return Vec::new();
        };
        let rate = rate_hz.unwrap_or(mode.default_rate_hz());
        let mut out = Vec::new();
        if self.next_t == 0.0 {
            self.next_t = t;
        }
        while self.next_t <= t && out.len() < 1000 {
            self.next_t += 1.0 / rate;
            if let Some((_, b)) = self.captured.iter().find(|(c, _)| t - c <= delay_s) {
                out.push(b.clone());
            }
        }
        out
    }

    /// The frames fault `f` sends by sim time `w.t` (none when it is not a spoof, or its
    /// target or claim is not in the formation).
    pub fn frames(&mut self, f: &FaultSpec, w: &Truth, rng: &mut impl RngExt) -> Vec<MavMessage> {
        let FaultSpec::Spoof {
            target,
            claim,
            mode,
            rate_hz,
            offset_m,
            clock_ahead_s,
            delay_s,
            ..
        } = *f
        else {
            return Vec::new();
        };
        let slot = |id: SwarmId| w.ids.iter().position(|&s| s == id);
        let (Some(ts), Some(cs)) = (slot(target), slot(claim)) else {
            return Vec::new();
        };
        let (tv, cv) = (&w.vehicles[ts], &w.vehicles[cs]);
        // The claimed vehicle's own position, as it would send it now.
        if mode == SpoofMode::Replay {
            self.recorded
                .push_back((w.t, cv.global_position(w.t, w.origin)));
            while self
                .recorded
                .front()
                .is_some_and(|(t, _)| w.t - t > delay_s + 1.0)
            {
                self.recorded.pop_front();
            }
        }
        let rate = rate_hz.unwrap_or(mode.default_rate_hz());
        let mut out = Vec::new();
        if self.next_t == 0.0 {
            self.next_t = w.t;
        }
        while self.next_t <= w.t && out.len() < 1000 {
            self.next_t += 1.0 / rate;
            let ahead = w.t + clock_ahead_s;
            match mode {
                SpoofMode::Beside => out.push(tv.global_position_offset(ahead, w.origin, offset_m)),
                SpoofMode::ClockAhead => out.push(cv.global_position(ahead, w.origin)),
                SpoofMode::Replay => {
                    if let Some((_, m)) = self.recorded.iter().find(|(t, _)| w.t - t <= delay_s) {
                        out.push(m.clone());
                    }
                }
                SpoofMode::Teleport => {
                    let jump = [
                        rng.random_range(-500.0..500.0),
                        rng.random_range(-500.0..500.0),
                    ];
                    out.push(cv.global_position_offset(w.t, w.origin, jump));
                }
                SpoofMode::Flood => {
                    out.push(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                        custom_mode: 0,
                        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                        base_mode: MavModeFlag::empty(),
                        system_status: MavState::MAV_STATE_ACTIVE,
                        mavlink_version: 3,
                    }));
                    out.push(tv.global_position_offset(ahead, w.origin, offset_m));
                }
                SpoofMode::FakeStatus => {
                    let n = w.ids.len();
                    let mut occupant: Vec<u16> = (0..n as u16).collect();
                    occupant.swap(ts, cs);
                    let st = SwarmStatus {
                        started: true,
                        flying: true,
                        adrift: false,
                        arrived: false,
                        epoch: 7,
                        sigma: w.route_length_m as f32,
                        speed: 0.0,
                        scale: 1.0,
                        ages_ds: vec![0; n],
                        occupant,
                        page: None,
                    };
                    out.push(st.to_message());
                }
            }
        }
        out
    }
}
