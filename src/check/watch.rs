//! The watch loop: what is sent to the FC and the peers while checking, and what is kept of their answers.

use super::*;
use cmufc_core::swarm_id::SwarmId;

/// One command in flight, with its retries.
pub(super) struct Pending {
    pub(super) cmd: MavCmd,
    pub(super) params: [f32; 7],
    pub(super) sent_at: Instant,
    pub(super) sends: u32,
    /// Which stream (index) or None for the SYSTEM_TIME request.
    pub(super) stream: Option<usize>,
}

pub(super) fn peer_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    })
}

pub(super) fn is_supported(ap: MavAutopilot) -> bool {
    matches!(
        ap,
        MavAutopilot::MAV_AUTOPILOT_PX4 | MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
    )
}

/// The FC side of the check: observations, and the stream requests.
pub(super) struct FcWatch {
    pub(super) sysid: u8,
    pub(super) interval_us: f32,
    pub(super) command_s: f64,
    pub(super) retries: u32,
    pub(super) obs: FcObs,
    pub(super) pending: Option<Pending>,
    pub(super) time_asked: bool,
}

impl FcWatch {
    pub(super) fn on_frame(&mut self, (f, at): Received) {
        self.obs.frames += 1;
        if f.signed {
            self.obs.signed += 1;
        }
        let ours =
            f.header.system_id == u32::from(self.sysid) && f.header.component_id == COMP_AUTOPILOT;
        match &f.msg {
            MavMessage::HEARTBEAT(h)
                if !matches!(
                    h.mavtype,
                    MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER
                ) =>
            {
                if ours && is_supported(h.autopilot) {
                    self.obs.heartbeats += 1;
                    self.obs.last_hb = Some((at, h.clone()));
                } else if ours {
                    self.obs.unsupported = Some(h.autopilot);
                } else if is_supported(h.autopilot) {
                    let sys = u8::try_from(f.header.system_id).unwrap_or(0);
                    self.obs
                        .other_autopilots
                        .insert((sys, f.header.component_id));
                }
            }
            _ if !ours => {}
            MavMessage::GLOBAL_POSITION_INT(d) => {
                let fix = (-900_000_000..=900_000_000).contains(&d.lat)
                    && (-1_800_000_000..=1_800_000_000).contains(&d.lon)
                    && !(d.lat == 0 && d.lon == 0);
                if fix {
                    self.obs.fix = Some((at, d.clone()));
                } else {
                    self.obs.no_fix += 1;
                }
                self.count(GLOBAL_POSITION_INT_DATA::ID, d.time_boot_ms, at);
            }
            MavMessage::LOCAL_POSITION_NED(d) => {
                self.count(LOCAL_POSITION_NED_DATA::ID, d.time_boot_ms, at);
            }
            MavMessage::SYSTEM_TIME(d) => self.obs.system_time = Some((d.clone(), unix_us())),
            MavMessage::COMMAND_ACK(a) => {
                let Some(p) = self.pending.as_mut().filter(|p| p.cmd == a.command) else {
                    return;
                };
                if a.result == MavResult::MAV_RESULT_IN_PROGRESS {
                    p.sent_at = at;
                    return;
                }
                let outcome = CmdOutcome::Acked(a.result);
                match p.stream {
                    Some(i) => {
                        self.obs.streams[i].request = outcome;
                        self.obs.streams[i].restart();
                    }
                    None => self.obs.time_request = outcome,
                }
                self.pending = None;
            }
            _ => {}
        }
    }

    pub(super) fn count(&mut self, id: u32, boot_ms: u32, at: Instant) {
        if let Some(s) = self.obs.streams.iter_mut().find(|s| s.id == id)
            && s.request.settled()
        {
            s.on_message(boot_ms, at);
        }
    }

    /// Commands due now.
    pub(super) fn poll(&mut self, now: Instant) -> Vec<MavMessage> {
        let mut out = Vec::new();
        let Some((_, hb)) = &self.obs.last_hb else {
            return out;
        };
        let autopilot = hb.autopilot;
        if let Some(p) = self.pending.as_mut() {
            if age(now, p.sent_at) < self.command_s {
                return out;
            }
            if p.sends <= self.retries {
                let conf = u8::try_from(p.sends).unwrap_or(u8::MAX);
                out.push(commands::command_long(self.sysid, p.cmd, p.params, conf));
                p.sends += 1;
                p.sent_at = now;
                return out;
            }
            match p.stream {
                Some(i) => {
                    self.obs.streams[i].request = CmdOutcome::NoAck;
                    self.obs.streams[i].restart();
                }
                None => self.obs.time_request = CmdOutcome::NoAck,
            }
            self.pending = None;
        }
        if let Some(i) = self
            .obs
            .streams
            .iter()
            .position(|s| s.request == CmdOutcome::NotSent)
        {
            let id = self.obs.streams[i].id;
            let c = Command::set_message_interval(id, self.interval_us);
            self.send(now, &mut out, c.cmd, c.params, Some(i));
            self.obs.streams[i].request = CmdOutcome::Waiting;
            return out;
        }
        let failed = self
            .obs
            .streams
            .iter()
            .any(|s| s.request != CmdOutcome::Acked(MavResult::MAV_RESULT_ACCEPTED));
        if failed
            && autopilot == MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
            && !self.obs.fallback_sent
        {
            self.obs.fallback_sent = true;
            out.push(fallback_stream(self.sysid, self.interval_us));
            for s in &mut self.obs.streams {
                s.restart();
            }
        }
        if !self.time_asked && self.obs.system_time.is_none() {
            self.time_asked = true;
            let c = Command::request_message(SYSTEM_TIME_DATA::ID);
            self.send(now, &mut out, c.cmd, c.params, None);
            self.obs.time_request = CmdOutcome::Waiting;
        }
        out
    }

    pub(super) fn send(
        &mut self,
        now: Instant,
        out: &mut Vec<MavMessage>,
        cmd: MavCmd,
        params: [f32; 7],
        stream: Option<usize>,
    ) {
        out.push(commands::command_long(self.sysid, cmd, params, 0));
        self.pending = Some(Pending {
            cmd,
            params,
            sent_at: now,
            sends: 1,
            stream,
        });
    }

    /// Nothing more to learn from the FC: streams measured long enough, time settled.
    pub(super) fn settled(&self) -> bool {
        let streams = self
            .obs
            .streams
            .iter()
            .all(|s| s.request.settled() && s.wall_window_s() >= MIN_STREAM_WINDOW_S);
        let time = self.obs.system_time.is_some() || self.obs.time_request.settled();
        streams && time && self.pending.is_none()
    }
}

pub(super) fn fallback_stream(sysid: u8, interval_us: f32) -> MavMessage {
    commands::request_position_stream(sysid, (1e6 / interval_us).round() as u16)
}

/// The peer side of the check.
pub(super) struct PeerWatch {
    pub(super) id: SwarmId,
    pub(super) vehicles: Vec<SwarmId>,
    pub(super) obs: PeerObs,
    /// Our recent frames, to tell our own echo from another node using our id.
    pub(super) sent: VecDeque<Vec<u8>>,
    pub(super) buf: Vec<u8>,
    /// When the watch began: the clock of the delivery estimates.
    pub(super) t0: std::time::Instant,
}

impl PeerWatch {
    pub(super) fn on_frame(&mut self, (f, at): Received) {
        self.obs.frames += 1;
        if matches!(f.msg, proto::MavMessage::RADIO_STATUS(_)) {
            self.obs.radio_status += 1;
        }
        if f.signed {
            self.obs.signed += 1;
        }
        let Ok(sys) = u8::try_from(f.header.system_id) else {
            return;
        };
        // A member's companion by its system id and bank (`swarm_id`); any other
        // component by its system id in bank 0 (an FC forwarded to the radio).
        let companion = SwarmId::of_companion(f.header.system_id, f.header.component_id);
        let from = companion.or(SwarmId::new(0, sys));
        if sys == self.id.sysid() && companion.is_none_or(|c| c == self.id) {
            self.buf.clear();
            proto::encode(f.header, &f.msg, &mut self.buf);
            if self.sent.iter().any(|s| *s == self.buf) {
                self.obs.own_echo += 1;
            } else {
                self.obs.own_impostor += 1;
            }
        } else if let Some(v) = from.filter(|v| self.vehicles.contains(v)) {
            *self.obs.heard.entry(v).or_default() += 1;
            if companion.is_some() {
                let t = at.saturating_duration_since(self.t0).as_secs_f64();
                self.obs
                    .delivery
                    .entry(v)
                    .or_default()
                    .observe(f.header.sequence, t);
            }
        } else {
            *self.obs.strangers.entry(sys).or_default() += 1;
        }
    }
    pub(super) fn note_sent(&mut self, bytes: &[u8]) {
        // Compared with what comes back re-encoded unsigned (see `on_frame`).
        let plain = match proto::decode(bytes) {
            Ok((f, _)) => {
                let mut b = Vec::new();
                proto::encode(f.header, &f.msg, &mut b);
                b
            }
            Err(_) => bytes.to_vec(),
        };
        self.sent.push_back(plain);
        while self.sent.len() > 64 {
            self.sent.pop_front();
        }
    }
    pub(super) fn all_heard(&self) -> bool {
        self.vehicles
            .iter()
            .all(|v| *v == self.id || self.obs.heard.contains_key(v))
    }
}

pub(super) fn open_hint(e: &str) -> &'static str {
    if e.contains("in use") {
        " (is `cmufc run` already running for this vehicle? stop it first)"
    } else {
        ""
    }
}
