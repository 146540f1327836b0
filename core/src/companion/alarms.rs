//! What the companion reports beside its setpoints: the mission fence's cuts and breaches,
//! the identity alarms (the agent's, and one identity heard from two addresses), the bound on the safety layer's push, and the agent's refusals, as
//! records, announcements and status texts.

use super::*;
use crate::swarm_id::SwarmId;

impl Companion {
    /// The velocity command `v` (local NED, m/s) bounded by the fence, from the own state;
    /// None without a fence or an own state (then `v` goes out as it is: nothing moves the
    /// vehicle without a fresh own state anyway).
    pub(super) fn fenced(&self, v: [f64; 3]) -> Option<Limited> {
        let fence = self.fence.as_ref()?;
        let own = self.agent.own_state()?;
        Some(fence.limit_moving(own.kin.pos, own.kin.vel, -own.down, v))
    }

    /// What the fence did to a setpoint just sent: the counters, the `FENCE` and
    /// `FENCE_CUT` decisions, and the announcements, at most every `fence.alarm_every_s`.
    pub(super) fn fence_report(&mut self, now: f64, l: Option<&Limited>) {
        let Some(l) = l else { return };
        let every = self.cfg.fence.alarm_every_s;
        let due = |t: Option<f64>| t.is_none_or(|t| now - t >= every);
        if l.cut_mps > 0.0 {
            self.stats.fence_cut += 1;
            if self.cfg.decisions {
                self.decision(Decision::FenceCut(l.cut_mps).to_msg(ms(now)));
            }
        }
        match (l.breach, self.sup.breached) {
            (Some(b), was) => {
                if !was {
                    self.sup.breached = true;
                    self.stats.fence_breaches += 1;
                    if self.cfg.decisions {
                        self.decision(Decision::Fence(true).to_msg(ms(now)));
                    }
                }
                if due(self.sup.last_breach_alarm) {
                    self.sup.last_breach_alarm = Some(now);
                    let mut s = String::from("FENCE BREACH: ");
                    if b.outside_m > 0.0 {
                        s.push_str(&format!("{:.0} m outside the mission fence", b.outside_m));
                    }
                    if b.above_m > 0.0 {
                        if b.outside_m > 0.0 {
                            s.push_str(", ");
                        }
                        s.push_str(&format!("{:.0} m above its ceiling", b.above_m));
                    }
                    s.push_str("; holding, flying back in only");
                    self.event(MavSeverity::MAV_SEVERITY_CRITICAL, s);
                }
            }
            (None, true) => {
                self.sup.breached = false;
                if self.cfg.decisions {
                    self.decision(Decision::Fence(false).to_msg(ms(now)));
                }
                self.event(
                    MavSeverity::MAV_SEVERITY_NOTICE,
                    "back inside the mission fence".into(),
                );
            }
            (None, false) => {
                if l.cut_mps > 0.0 && due(self.sup.last_cut_alarm) {
                    self.sup.last_cut_alarm = Some(now);
                    self.event(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        format!(
                            "mission fence: command cut by {:.1} m/s to stop inside",
                            l.cut_mps
                        ),
                    );
                }
            }
        }
    }

    /// The identity alarms the agent raised or ended (`agent::identity`): STATUSTEXT
    /// CRITICAL to the GCS and the peers, and `ID_ALARM` / `ID_CLEAR` records.
    pub(super) fn identity_alarms(&mut self, now: f64) {
        for a in self.agent.take_alarms() {
            match a {
                IdentityAlarm::Raised { id, first, .. } => {
                    if first {
                        self.stats.identity_alarms += 1;
                        if self.cfg.decisions {
                            self.decision(Decision::IdAlarm(id).to_msg(ms(now)));
                        }
                    }
                    self.event(MavSeverity::MAV_SEVERITY_CRITICAL, a.to_string());
                }
                IdentityAlarm::Cleared { id } => {
                    if self.cfg.decisions {
                        self.decision(Decision::IdClear(id).to_msg(ms(now)));
                    }
                    self.event(MavSeverity::MAV_SEVERITY_NOTICE, a.to_string());
                }
            }
        }
    }

    /// Vehicles the agent took for silent in the air, or heard again (`agent::ghosts`):
    /// STATUSTEXT WARNING to the GCS and the peers, and `SILENT` / `HEARD` records.
    pub(super) fn ghost_report(&mut self, now: f64) {
        for e in self.agent.take_ghost_events() {
            match e {
                GhostEvent::Silent {
                    id,
                    segment: (a, b),
                    half_width,
                    returns,
                } => {
                    self.stats.silent_vehicles += 1;
                    if self.cfg.decisions {
                        self.decision(Decision::Silent(id).to_msg(ms(now)));
                    }
                    let home = returns.map_or(String::new(), |r| {
                        format!(
                            "; its FC returns home to N {:.0} E {:.0} at {:.1} m/s after {:.1} s",
                            r.home.x, r.home.y, r.speed, r.depart_s
                        )
                    });
                    self.event(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        format!(
                            "vehicle {id} silent in the air: keeping clear of {half_width:.0} m \
                             around N {:.0} E {:.0} to N {:.0} E {:.0}{home}",
                            a.x, a.y, b.x, b.y
                        ),
                    );
                }
                GhostEvent::Heard { id } => {
                    if self.cfg.decisions {
                        self.decision(Decision::Heard(id).to_msg(ms(now)));
                    }
                    self.event(
                        MavSeverity::MAV_SEVERITY_NOTICE,
                        format!("vehicle {id} heard again"),
                    );
                }
            }
        }
    }

    /// Our vehicle stopped or went back to following its setpoints (`crate::follow`): an
    /// `ADRIFT` record and an announcement at each change.
    pub(super) fn adrift_report(&mut self, now: f64) {
        let adrift = self.agent.adrift();
        if adrift == self.sup.was_adrift {
            return;
        }
        self.sup.was_adrift = adrift;
        if self.cfg.decisions {
            self.decision(Decision::Adrift(adrift).to_msg(ms(now)));
        }
        let (severity, text) = if adrift {
            (
                MavSeverity::MAV_SEVERITY_WARNING,
                "ADRIFT: accelerating away from its setpoints",
            )
        } else {
            (
                MavSeverity::MAV_SEVERITY_NOTICE,
                "following its setpoints again",
            )
        };
        self.event(severity, text.into());
    }

    /// The bound on the safety layer's push (`crate::push`): its start and end as
    /// `PUSH_HOLD` records and announcements, again every `fence.alarm_every_s` while it
    /// lasts.
    pub(super) fn push_report(&mut self, now: f64, out: &StepOutput) {
        match (out.push_hold, self.sup.push_held) {
            (true, was) => {
                if !was {
                    self.sup.push_held = true;
                    self.stats.push_holds += 1;
                    if self.cfg.decisions {
                        self.decision(Decision::PushHold(true).to_msg(ms(now)));
                    }
                }
                let every = self.cfg.fence.alarm_every_s;
                if self.sup.last_push_alarm.is_none_or(|t| now - t >= every) || !was {
                    self.sup.last_push_alarm = Some(now);
                    self.event(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        format!(
                            "SAFETY BOUND: pushed {:.0} m off its slot by a vehicle that keeps \
                             following; holding",
                            out.pushed_m
                        ),
                    );
                }
            }
            (false, true) => {
                self.sup.push_held = false;
                if self.cfg.decisions {
                    self.decision(Decision::PushHold(false).to_msg(ms(now)));
                }
                self.event(
                    MavSeverity::MAV_SEVERITY_NOTICE,
                    "safety bound: nothing follows any more; flying the formation again".into(),
                );
            }
            (false, false) => {}
        }
    }

    /// One identity heard from two source addresses (the driver's peer link counts it,
    /// [`LinkCounters::two_sources`]): [`TWO_SOURCES_FRAMES`] such frames within
    /// [`crate::agent::ALARM_WINDOW_S`] raise a CRITICAL alarm and an `ID_ALARM` record,
    /// said again every [`crate::agent::ALARM_CLEAR_S`] while they go on, over after that
    /// long without one.
    pub(super) fn two_sources_alarm(&mut self, now: f64) {
        use crate::agent::{ALARM_CLEAR_S, ALARM_WINDOW_S};
        let (n, raw) = (self.link.two_sources, self.link.two_sources_id);
        // The driver names a member's companion, or 0 before any.
        let who =
            SwarmId::try_from(raw).map_or(format!("sysid {raw}"), |id| id.address().to_string());
        let text = |n: u64| {
            format!(
                "ALARM: {who} heard from two network addresses at once, one forged; \
                 {n} frames"
            )
        };
        if let Some((said, rose, at)) = self.sup.two_src_alarm {
            if n > at {
                self.sup.two_src_alarm = Some((said, now, n));
                if now - said >= ALARM_CLEAR_S {
                    self.sup.two_src_alarm = Some((now, now, n));
                    self.event(MavSeverity::MAV_SEVERITY_CRITICAL, text(n));
                }
            } else if now - rose >= ALARM_CLEAR_S {
                self.sup.two_src_alarm = None;
                self.sup.two_src_window = None;
                self.event(
                    MavSeverity::MAV_SEVERITY_NOTICE,
                    format!("{who}: heard from one address again"),
                );
            }
            return;
        }
        let (start, base) = match self.sup.two_src_window {
            Some((t, b)) if now - t <= ALARM_WINDOW_S => (t, b),
            _ => (now, n),
        };
        self.sup.two_src_window = Some((start, base));
        if n.saturating_sub(base) >= TWO_SOURCES_FRAMES {
            self.sup.two_src_alarm = Some((now, now, n));
            self.stats.identity_alarms += 1;
            if self.cfg.decisions
                && let Ok(id) = SwarmId::try_from(raw)
            {
                self.decision(Decision::IdAlarm(id).to_msg(ms(now)));
            }
            self.event(MavSeverity::MAV_SEVERITY_CRITICAL, text(n));
        }
    }

    /// The refusals (the agent's, but for our own echo, and the peer link's signature and
    /// CRC refusals) to the GCS as STATUSTEXT WARNING, when they moved, at most every
    /// [`REFUSALS_TEXT_EVERY_S`]. Replay reproduces them: the link's counters are logged
    /// as inputs (`LK_*`).
    pub(super) fn refusals_text(&mut self, now: f64) {
        let mut c = Counters {
            rejects: self.agent.rejects,
            link: self.link,
        };
        c.rejects.spoofed_own_id = 0;
        c.link.auth.verified = 0;
        (c.link.two_sources, c.link.two_sources_id) = (0, 0);
        if c == self.sup.refusals_texted
            || self
                .sup
                .last_refusal_text
                .is_some_and(|t| now - t < REFUSALS_TEXT_EVERY_S)
        {
            return;
        }
        self.sup.last_refusal_text = Some(now);
        self.sup.refusals_texted = c;
        let s = format!("inputs refused so far: {}", c.describe());
        for t in tlog::texts(MavSeverity::MAV_SEVERITY_WARNING, &s) {
            self.send(Dest::Fc, t);
        }
    }
}
