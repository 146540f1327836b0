//! What the companion broadcasts every peer period: its position, swarm status and slot,
//! its heartbeat (at 1 Hz, and at once when it changes), its last setpoint, the silent
//! vehicles it keeps clear of, and its silent plan.

use super::*;

/// The silent plan ([`crate::gossip::SilentPlan`]) goes to the peers this often, s: it
/// changes once a flight, and a peer that joins late hears it within this.
const PLAN_SHARE_S: f64 = 2.0;

/// Our slot (north, east, m) and scale (`z`), as `DEBUG_VECT` "SLOT": for GCS plots and
/// the SITL's formation-error metric.
fn slot_vect(now: f64, o: &StepOutput) -> MavMessage {
    let mut name = [0u8; 10];
    name[..4].copy_from_slice(b"SLOT");
    MavMessage::DEBUG_VECT(DEBUG_VECT_DATA {
        time_usec: (now * 1e6) as u64,
        x: o.slot_pos.x as f32,
        y: o.slot_pos.y as f32,
        z: o.scale as f32,
        name: name.into(),
    })
}

/// A velocity setpoint older than this is not shared with the peers, s.
const CMD_SHARE_S: f64 = 1.0;

/// The setpoint is shared again when it moved this far from the one last shared, m/s...
const CMD_SHARE_CHANGE_MPS: f32 = 0.3;

/// ... or this long after, s (within the others' `agent::ghosts::CMD_FRESH_S`).
const CMD_SHARE_EVERY_S: f64 = 0.5;

/// The velocity setpoint `v` (NED, m/s) sent to our FC at `t` (s), as the peers hear it:
/// `POSITION_TARGET_LOCAL_NED`, the message an autopilot reports its own setpoint with.
fn commanded(t: f64, v: [f32; 3]) -> MavMessage {
    MavMessage::POSITION_TARGET_LOCAL_NED(POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: ms(t),
        x: 0.0,
        y: 0.0,
        z: 0.0,
        vx: v[0],
        vy: v[1],
        vz: v[2],
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: 0.0,
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::from_bits_truncate(crate::agent::VELOCITY_ONLY_MASK),
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

/// After a change in what our HEARTBEAT says, it goes to the peers in every peer period
/// for this long, s: one lost frame delays the change by a peer period, not by a
/// heartbeat period.
const HEARTBEAT_CHANGE_S: f64 = 0.25;

impl Companion {
    /// Whether the peer period sends `hb`, our HEARTBEAT: at `heartbeat_hz` (MAVLink's
    /// 1 Hz) while it says the same, and at once, for [`HEARTBEAT_CHANGE_S`], when it says
    /// something new (ready, STANDBY, the slots known ready).
    fn heartbeat_due(&mut self, now: f64, hb: &MavMessage) -> bool {
        let MavMessage::HEARTBEAT(h) = hb else {
            return true;
        };
        let said = (h.custom_mode, h.system_status as u8);
        if self.sup.hb_said != Some(said) {
            self.sup.hb_said = Some(said);
            self.sup.hb_changed = now;
        }
        // Half a peer period early: the periods are not exact multiples.
        let every = 1.0 / self.cfg.heartbeat_hz - 0.5 / self.cfg.peer_hz;
        let due = now - self.sup.hb_changed < HEARTBEAT_CHANGE_S
            || self.sup.hb_shared.is_none_or(|t| now - t >= every);
        if due {
            self.sup.hb_shared = Some(now);
        }
        due
    }

    /// The peer period: our position, readiness, swarm status and slot to the peers; the
    /// network picture and the refusal counters to the log.
    pub(super) fn peer_period(&mut self, now: f64) {
        if let Some(m) = self.agent.peer_position(now) {
            self.send(Dest::Peers, m);
        }
        let hb = self.agent.heartbeat(now);
        if self.heartbeat_due(now, &hb) {
            self.send(Dest::Peers, hb);
        }
        if let Some(m) = self.agent.swarm_status(now) {
            self.send(Dest::Peers, m);
        }
        if let Some(o) = self.sup.last_out {
            self.send(Dest::Peers, slot_vect(now, &o));
        }
        // Our radio's floor, when the mission senses the interference (`agent::sensing`).
        if let Some(m) = self.agent.floor_share(now) {
            self.send(Dest::Peers, m);
        }
        // What our FC flies if this companion dies now: the others predict where the
        // vehicle can end up from it (`agent::ghosts`). When it changed by
        // CMD_SHARE_CHANGE_MPS, or every CMD_SHARE_EVERY_S.
        if let Some((v, t)) = self.sup.last_cmd.filter(|&(_, t)| now - t <= CMD_SHARE_S) {
            let due = self.sup.shared_cmd.is_none_or(|(w, at)| {
                now - at >= CMD_SHARE_EVERY_S
                    || (v[0] - w[0]).hypot(v[1] - w[1]) >= CMD_SHARE_CHANGE_MPS
            });
            if due {
                self.sup.shared_cmd = Some((v, now));
                self.send(Dest::Peers, commanded(t, v));
            }
        }
        // The vehicles we keep clear of as silent in the air: those that heard them only
        // through relays keep clear of them too (`agent::ghosts`).
        if self
            .sup
            .silent_shared
            .is_none_or(|t| now - t >= PLAN_SHARE_S)
        {
            let reports: Vec<_> = self
                .agent
                .silent_reports()
                .map(|r| r.to_message())
                .collect();
            if !reports.is_empty() {
                self.sup.silent_shared = Some(now);
            }
            for m in reports {
                self.send(Dest::Peers, m);
            }
        }
        // What our FC does if this companion dies, once its parameters are read.
        if let Some(fs) = self.session.fc_failsafe()
            && self.sup.plan_shared.is_none_or(|t| now - t >= PLAN_SHARE_S)
        {
            self.sup.plan_shared = Some(now);
            let plan = SilentPlan {
                action: fs.action,
                loss_s: fs.loss_s,
                delay_s: fs.delay_s,
                return_speed: fs.return_speed,
                home: self.sup.home,
            };
            self.send(Dest::Peers, plan.to_message());
        }
        self.refusals_text(now);
        let fit = self.agent.take_map_fit();
        if let Some(f) = &fit
            && f.sources.len() != self.sup.map_sources
        {
            self.sup.map_sources = f.sources.len();
            self.notices.push_back(Notice::Info(map_notice(f)));
        }
        if !self.cfg.decisions {
            return;
        }
        if let Some(fit) = fit {
            for d in tlog::map_fit(ms(now), &fit) {
                self.decision(d);
            }
        }
        let view = self.agent.network_view(now);
        for d in tlog::network(ms(now), &view, &self.cfg.agent.slots) {
            self.decision(d);
        }
        if now >= self.sup.next_rejects {
            self.sup.next_rejects = now + REJECTS_EVERY_S;
            let seen = Counters {
                rejects: self.agent.rejects,
                link: self.link,
            };
            if seen != self.sup.last_counters {
                for (i, (_, _, v)) in seen.named().into_iter().enumerate() {
                    self.decision(Decision::Counter(i, v).to_msg(ms(now)));
                }
                if seen.news_against(&self.sup.last_counters) {
                    self.notices.push_back(Notice::Warn(format!(
                        "inputs refused so far: {}",
                        seen.describe()
                    )));
                }
                self.sup.last_counters = seen;
            }
        }
    }
}

/// The console line for a fit that located a different number of sources than the last:
/// each source's position (local NE, m) and fitted power, the residual and the margin.
fn map_notice(f: &crate::radiomap::Fit) -> String {
    let located: Vec<String> = f
        .sources
        .iter()
        .map(|s| format!("N {:.0} E {:.0} m {:.1} dBm", s.pos.x, s.pos.y, s.power_dbm))
        .collect();
    format!(
        "interference map: {} source(s) located from {} floor samples [{}], residual {:.1} dB, R_c margin {:.1} dB",
        f.sources.len(),
        f.samples,
        located.join("; "),
        f.rms_db,
        f.margin_db()
    )
}
