//! The braking envelope the safety layer flies ([`crate::braking`]): the more conservative of
//! `[law]`, the FC's limits and the vehicle's response, updated every pass.

use super::*;

impl Companion {
    /// The braking envelope from `[law]`, the FC's limits and the vehicle's response, the
    /// more conservative in each term; passed to the law, logged (`BRAKE`, `BRAKE_LAG`)
    /// and announced when it changes.
    pub(super) fn update_braking(&mut self, now: f64) {
        // Announced once the FC is heard (before it, a text has nowhere to go).
        if !self.cfg.learn_braking || self.session.autopilot().is_none() {
            return;
        }
        let ctx = self.agent.context().clone();
        let law = &ctx.mission.law;
        let configured = Braking {
            brake: law.safety_brake,
            lag_s: law.safety_lag_s,
        };
        let limits = self.session.fc_limits();
        if let Some(cap) = limits.and_then(|l| l.speed)
            && !self.speed_cap_set
        {
            self.speed_cap_set = true;
            self.response.set_speed_cap(cap);
        }
        let fc = match limits {
            Some(l) => l.braking().unwrap_or(UNREAD_FC),
            None => UNREAD_FC,
        };
        let seen = self.response.envelope().unwrap_or(braking::WORST);
        let b = configured.min(fc).min(seen);
        if b == self.braking {
            return;
        }
        self.braking = b;
        self.agent.set_braking(b);
        if let Some(f) = self.fence.as_mut() {
            f.assume(b.brake, b.lag_s);
        }
        if self.cfg.decisions {
            self.decision(Decision::Brake(b.brake).to_msg(ms(now)));
            self.decision(Decision::BrakeLag(b.lag_s).to_msg(ms(now)));
        }
        let why = format!(
            "braking {:.2} m/s², lag {:.2} s (stop from {:.0} m/s in {:.1} m): [law] {:.2}/{:.2}, FC {:.2}/{:.2}{}, seen {:.2}/{:.2}",
            b.brake,
            b.lag_s,
            law.cruise_speed,
            b.stop_distance(law.cruise_speed),
            configured.brake,
            configured.lag_s,
            fc.brake,
            fc.lag_s,
            if limits.and_then(|l| l.braking()).is_none() {
                " (unread)"
            } else {
                ""
            },
            seen.brake,
            seen.lag_s,
        );
        self.event(MavSeverity::MAV_SEVERITY_INFO, why);
    }
}
