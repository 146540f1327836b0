//! `cmufc run`: one daemon for one vehicle. It wires the FC link, the peer link and the
//! field log to one [`Companion`] (the FC session, the agent and the supervisor policy),
//! on a clock paced by the FC.
//!
//! Time: the daemon's `now` follows the FC's own `time_boot_ms` (continuous, monotonic,
//! offset to start at the daemon's start), extrapolated between messages at the FC clock's
//! measured rate. Beside a sped-up SITL, control and peer rates therefore stay in the
//! vehicle's simulated time; beside a real FC the rate is 1.

use crate::config::DaemonConfig;
use crate::link::{FcLink, PeerLink};
use crate::logfile::TlogFile;
use crate::simlog::Sidecar;
use cmufc_core::agent::Reject;
use cmufc_core::companion::{Companion, Dest, Link, LinkCounters, Notice};
use cmufc_core::law::LawContext;
use cmufc_core::proto::{self, COMP_AUTOPILOT, MavHeader, MavMessage};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// Told at every start of a daemon whose peer link is not signed (tracing and STATUSTEXT).
pub const UNSIGNED_WARNING: &str =
    "peer link UNSIGNED: any node on the radio network can forge formation frames";

/// The watchdog wakes the loop at least this often, wall seconds, whatever the companion's
/// timeout: a clock rate measured wrong must not starve the session's timeouts.
pub const WATCHDOG_MAX_S: f64 = 0.05;

/// How long the loop sleeps at `now` until the companion's next pass falls due at
/// `deadline` (companion seconds turned into wall seconds at the FC clock's `rate`): at most
/// [`WATCHDOG_MAX_S`], at least 1 ms.
fn watchdog_wait(now: f64, deadline: f64, rate: f64) -> Duration {
    let s = (deadline - now) / rate.max(1e-3);
    Duration::from_secs_f64(s.clamp(0.001, WATCHDOG_MAX_S))
}

/// The daemon's clock, paced by the FC's `time_boot_ms`.
#[derive(Debug, Clone)]
pub struct FcClock {
    start: Instant,
    /// (FC time s, wall instant) of the latest FC timestamp.
    anchor: Option<(f64, Instant)>,
    /// (FC time s, wall instant) at which the rate estimate started.
    first: Option<(f64, Instant)>,
    /// Daemon time minus FC time, s.
    offset: f64,
    /// FC seconds per wall second.
    rate: f64,
    last_now: f64,
}

impl FcClock {
    /// A clock that runs at wall rate until the FC's first timestamp.
    pub fn new(start: Instant) -> Self {
        Self {
            start,
            anchor: None,
            first: None,
            offset: 0.0,
            rate: 1.0,
            last_now: 0.0,
        }
    }

    /// Daemon time at wall instant `at`, seconds. Never goes backwards.
    pub fn now(&mut self, at: Instant) -> f64 {
        let t = match self.anchor {
            None => at.saturating_duration_since(self.start).as_secs_f64(),
            Some((fc, w)) => {
                self.offset + fc + at.saturating_duration_since(w).as_secs_f64() * self.rate
            }
        };
        self.last_now = self.last_now.max(t);
        // Whole microseconds: the field log stores times in µs, and a replay must see the
        // same clock the law saw.
        (self.last_now * 1e6).round() / 1e6
    }

    /// Feeds an FC timestamp (`time_boot_ms` / 1000) that arrived at `at`. A jump ahead of
    /// more than twice the elapsed time (at the measured rate) plus 10 s is ignored: one
    /// corrupted but CRC-valid frame must not throw the clock hours ahead. A real jump
    /// is believed once that much time has passed.
    pub fn on_fc_time(&mut self, fc_s: f64, at: Instant) {
        if !fc_s.is_finite() {
            return;
        }
        if let Some((prev, w)) = self.anchor {
            let wall = at.saturating_duration_since(w).as_secs_f64();
            if fc_s > prev + 10.0 + 2.0 * wall * self.rate.max(1.0) {
                tracing::debug!(fc_s, prev, "implausible FC time jump ignored");
                return;
            }
        }
        let now = self.now(at);
        let reboot = self.anchor.is_some_and(|(prev, _)| fc_s < prev - 1.0);
        if self.anchor.is_none() || reboot {
            self.offset = now - fc_s;
            self.first = Some((fc_s, at));
            self.rate = 1.0;
        } else if let Some((f0, w0)) = self.first {
            let wall = at.saturating_duration_since(w0).as_secs_f64();
            if wall >= 1.0 {
                self.rate = ((fc_s - f0) / wall).clamp(0.05, 100.0);
            }
        }
        self.anchor = Some((fc_s, at));
    }

    /// FC seconds per wall second, as measured.
    pub fn rate(&self) -> f64 {
        self.rate
    }
}

/// Counters reported when the daemon stops.
#[derive(Debug, Default, Clone)]
pub struct Report {
    /// Formation setpoints sent.
    pub setpoints: u64,
    /// Hold or climb setpoints sent.
    pub other_setpoints: u64,
    /// Control ticks without a fresh own state (nothing sent).
    pub stale_ticks: u64,
    /// The final session phase.
    pub phase: String,
    /// What the FC link's decoder saw.
    pub fc_decode: cmufc_core::proto::DecodeStats,
    /// What the peer link's decoder saw.
    pub peer_decode: cmufc_core::proto::DecodeStats,
    /// Inputs the agent rejected at its boundary.
    pub rejects: cmufc_core::agent::Rejects,
    /// Whether the peer link signs and verifies (docs/security.md).
    pub signing: bool,
    /// What the peer link's signature checks decided (zeros with signing off).
    pub peer_auth: cmufc_core::signing::AuthStats,
    /// Records written to the field log.
    pub log_records: u64,
    /// Bytes of log lost to write errors.
    pub log_dropped_bytes: u64,
    /// FC position to formation setpoint latency, and the formation setpoint rate.
    pub timing: crate::latency::SetpointTiming,
}

/// The daemon's links and its field log: every frame out goes through here, and every
/// frame in and every decision is logged here.
struct Io {
    sysid: u8,
    /// Our companion's component id: our bank's (`swarm_id`), 191 in bank 0.
    comp: u8,
    fc: FcLink,
    peers: PeerLink,
    tlog: Option<TlogFile>,
    base_us: u64,
    buf: Vec<u8>,
    /// Peer frames refused as a flood, not logged (`LinkCounters::unlogged_floods`).
    unlogged_floods: u64,
}

impl Io {
    fn t_us(&self, now: f64) -> u64 {
        self.base_us + (now * 1e6).round() as u64
    }
    fn log(&mut self, now: f64, header: MavHeader, msg: &MavMessage) {
        let t = self.t_us(now);
        if let Some(l) = self.tlog.as_mut() {
            self.buf.clear();
            proto::encode(header, msg, &mut self.buf);
            l.record(t, &self.buf);
        }
    }
    fn send_fc(&mut self, now: f64, msg: &MavMessage) {
        let h = self.fc.send(self.sysid, self.comp, msg);
        self.log(now, h, msg);
    }
    fn send_peers(&mut self, now: f64, msg: &MavMessage) {
        let t = self.t_us(now);
        let bytes = self.peers.queue(self.sysid, self.comp, msg);
        if let Some(l) = self.tlog.as_mut() {
            l.record(t, bytes);
        }
    }
    /// The peer link's counters (signatures, CRC, two sources), as the log holds them.
    fn link_counters(&self) -> LinkCounters {
        let (two_sources, two_sources_id) = self.peers.two_sources();
        LinkCounters {
            auth: self.peers.auth.lock().map(|a| *a).unwrap_or_default(),
            crc_errors: self.peers.stats.lock().map(|s| s.crc_errors).unwrap_or(0),
            two_sources,
            two_sources_id,
            unlogged_floods: self.unlogged_floods,
        }
        .logged()
    }

    /// Hands the companion the peer link's counters, logging those that changed (`LK_*`
    /// input records, which replay feeds back).
    fn feed_link_counters(&mut self, now: f64, comp: &mut Companion, last: &mut LinkCounters) {
        let c = self.link_counters();
        for m in c.records_since(last, (now * 1000.0) as u32) {
            self.decision(now, &m);
        }
        *last = c;
        comp.set_link_counters(c);
    }
    /// A decision: logged only, never sent.
    fn decision(&mut self, now: f64, msg: &MavMessage) {
        let h = MavHeader {
            system_id: u32::from(self.sysid),
            component_id: self.comp,
            sequence: 0,
        };
        self.log(now, h, msg);
    }
}

/// Runs the daemon until `shutdown` turns true. The links are opened by the caller.
///
/// A thin loop around one [`Companion`]: frames from the two links go in with their
/// arrival time on the FC-paced clock, a pass runs whenever the companion says one is due,
/// and everything it produced goes out (and into the field log) in order.
pub async fn run(
    cfg: DaemonConfig,
    mut fc: FcLink,
    mut peers: PeerLink,
    mut shutdown: watch::Receiver<bool>,
) -> anyhow::Result<Report> {
    let sysid = cfg.sysid;
    let mission = cfg.mission();
    let ctx = Arc::new(LawContext::new(&mission)?);
    if ctx.route_fallback {
        tracing::warn!("no route around the known obstacles: flying the straight line");
    }
    let ccfg = cfg.companion_config();
    let mut comp = Companion::new(ctx, ccfg.clone())?;
    let base_us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64);
    let tlog = if cfg.log.enabled {
        let side = Sidecar::new(base_us, ccfg, mission);
        let stem = format!("vehicle-{}-{}", cfg.id(), base_us / 1_000_000);
        match TlogFile::open(
            &cfg.log.dir,
            &stem,
            (cfg.log.max_file_mb * 1024.0 * 1024.0) as u64,
            serde_json::to_string_pretty(&side)? + "\n",
        ) {
            Ok(t) => {
                tracing::info!("field log: {}", t.path().display());
                Some(t)
            }
            Err(e) => {
                tracing::warn!("field log disabled: {e:#}");
                None
            }
        }
    } else {
        None
    };
    let mut fc_rx = fc.take_rx();
    let mut peer_rx = peers.take_rx();
    let mut radio = match cfg.peers.radio_report_bind {
        Some(a) => crate::link::RadioLink::open(a)
            .map_err(|e| anyhow::anyhow!("binding [peers] radio_report_bind {a}: {e}"))?,
        None => crate::link::RadioLink::none(),
    };
    let mut radio_rx = radio.take_rx();
    let mut io = Io {
        sysid,
        comp: cfg.id().component(),
        fc,
        peers,
        tlog,
        base_us,
        buf: Vec::with_capacity(300),
        unlogged_floods: 0,
    };
    let mut clock = FcClock::new(Instant::now());
    // A replay starts its companion here.
    io.decision(0.0, &cmufc_core::tlog::Decision::Boot.to_msg(0));
    let mut report = Report::default();
    let mut last_phase = comp.phase().clone();
    let mut link_fed = LinkCounters::default();
    // Rescheduled after every pass and every wake-up (see `watchdog_wait`).
    let watchdog = tokio::time::sleep(Duration::from_secs_f64(WATCHDOG_MAX_S));
    tokio::pin!(watchdog);
    tracing::info!(sysid, fc = %cfg.fc.connection, peers = ?cfg.peers.send_to, "daemon started");
    match cfg.peers.radio_report_bind {
        Some(a) => tracing::info!(
            "link quality: each peer's delivery from its MAVLink sequence numbers (DLV_<id>), \
             and the radio's link reports on {a} (FLOOR in the field log; docs/deploy.md)"
        ),
        None => tracing::info!(
            "link quality: each peer's delivery from its MAVLink sequence numbers (DLV_<id> in \
             the field log); no radio link reports ([peers] radio_report_bind not set)"
        ),
    }
    if cfg.signing.key_file.is_none() {
        // Said at every start, here and (the companion's start warning) to the GCS.
        tracing::warn!("{UNSIGNED_WARNING} ([signing] key_file not set; docs/security.md)");
    }

    loop {
        let mut woke = false;
        // When the own FC position that made this pass due arrived, and when this loop
        // took it.
        let mut position_at = None;
        tokio::select! {
            _ = shutdown.changed() => break,
            Some((f, at)) = fc_rx.recv() => {
                if let MavMessage::GLOBAL_POSITION_INT(d) = &f.msg
                    && f.header.system_id == u32::from(sysid)
                    && f.header.component_id == COMP_AUTOPILOT
                {
                    clock.on_fc_time(f64::from(d.time_boot_ms) / 1000.0, at);
                    position_at = Some((at, Instant::now()));
                }
                let now = clock.now(at);
                io.log(now, f.header, &f.msg);
                let _ = comp.handle(now, Link::Fc, &f.header, &f.msg);
            }
            Some((f, at)) = peer_rx.recv() => {
                let now = clock.now(at);
                // A flood is counted, not logged (it would fill the disk); every other
                // frame is, refused or not, so the log shows what arrived.
                if comp.handle(now, Link::Peers, &f.header, &f.msg) == Err(Reject::Flood) {
                    io.unlogged_floods += 1;
                } else {
                    io.log(now, f.header, &f.msg);
                }
            }
            Some((f, at)) = radio_rx.recv() => {
                let now = clock.now(at);
                io.log(now, f.header, &f.msg);
                let _ = comp.handle(now, Link::Radio, &f.header, &f.msg);
            }
            _ = &mut watchdog => { woke = true; }
        }
        let now = clock.now(Instant::now());
        let pass = comp.pass_due(now);
        if pass {
            io.feed_link_counters(now, &mut comp, &mut link_fed);
            let before = comp.stats().setpoints;
            comp.poll(now);
            while let Some(t) = comp.poll_transmit() {
                match t.dest {
                    Dest::Fc => io.send_fc(now, &t.msg),
                    Dest::Peers => io.send_peers(now, &t.msg),
                    Dest::Log => io.decision(now, &t.msg),
                }
            }
            io.peers.flush();
            if comp.stats().setpoints > before {
                report.timing.record(position_at, Instant::now());
            }
            while let Some(n) = comp.poll_notice() {
                match n {
                    Notice::Info(s) => tracing::info!("{s}"),
                    Notice::Warn(s) => tracing::warn!("{s}"),
                }
            }
            if *comp.phase() != last_phase {
                tracing::debug!(from = ?last_phase, to = ?comp.phase(), clock_rate = clock.rate(), "session phase");
                last_phase = comp.phase().clone();
            }
            if let Some(l) = io.tlog.as_mut() {
                l.tick();
            }
        }
        if pass || woke {
            watchdog.as_mut().reset(
                tokio::time::Instant::now() + watchdog_wait(now, comp.poll_timeout(), clock.rate()),
            );
        }
    }
    let stats = comp.stats();
    report.setpoints = stats.setpoints;
    report.other_setpoints = stats.other_setpoints;
    report.stale_ticks = stats.stale_ticks;
    report.phase = format!("{:?}", comp.phase());
    if let Ok(s) = io.fc.stats.lock() {
        report.fc_decode = *s;
    }
    if let Ok(s) = io.peers.stats.lock() {
        report.peer_decode = *s;
    }
    if let Some(l) = io.tlog.as_mut() {
        l.flush();
        report.log_records = l.records;
        report.log_dropped_bytes = l.dropped_bytes;
    }
    report.rejects = comp.agent().rejects;
    tracing::info!("control timing: {}", report.timing);
    report.signing = io.peers.signing();
    if let Ok(a) = io.peers.auth.lock() {
        report.peer_auth = *a;
    }
    tracing::info!(?report, "daemon stopped");
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::MavSeverity;

    #[test]
    fn an_absurd_fc_time_jump_does_not_move_the_clock() {
        let t0 = Instant::now();
        let mut c = FcClock::new(t0);
        c.on_fc_time(100.0, t0);
        let at = t0 + Duration::from_millis(20);
        c.on_fc_time(100.02, at);
        // 49 days ahead in one frame: ignored.
        c.on_fc_time(4_000_000.0, at + Duration::from_millis(20));
        let now = c.now(at + Duration::from_millis(40));
        assert!(now < 1.0, "{now}");
        // A reboot (backwards) is still followed, and the clock never goes back.
        c.on_fc_time(0.5, at + Duration::from_millis(60));
        assert!(c.now(at + Duration::from_millis(80)) >= now);
    }

    fn strs(v: &[MavMessage]) -> Vec<String> {
        v.iter()
            .map(|m| match m {
                MavMessage::STATUSTEXT(t) => t
                    .text
                    .to_str()
                    .unwrap_or("")
                    .trim_end_matches('\0')
                    .to_string(),
                _ => String::new(),
            })
            .collect()
    }

    #[test]
    fn the_watchdog_sleeps_until_the_companion_is_due_and_never_longer_than_its_cap() {
        let close = |a: Duration, b: f64| (a.as_secs_f64() - b).abs() < 1e-6;
        // Given a pass at 1.000 s and the companion due at 1.030 s: 30 ms at FC rate 1.
        assert!(close(watchdog_wait(1.0, 1.03, 1.0), 0.03));
        // Beside a SITL at 5x, a fifth of that.
        assert!(close(watchdog_wait(1.0, 1.03, 5.0), 0.03 / 5.0));
        // An overdue pass wakes it in 1 ms; a far one in at most the cap.
        assert_eq!(watchdog_wait(2.0, 1.0, 1.0), Duration::from_millis(1));
        assert_eq!(
            watchdog_wait(1.0, 1.2, 1.0),
            Duration::from_secs_f64(WATCHDOG_MAX_S)
        );
    }

    #[test]
    fn long_status_texts_are_split_at_spaces_into_50_byte_chunks() {
        let s = "MAV_CMD_DO_SET_MODE (176) refused: MAV_RESULT_TEMPORARILY_REJECTED (1); retrying in 1 s";
        let t = strs(&cmufc_core::tlog::texts(
            MavSeverity::MAV_SEVERITY_WARNING,
            s,
        ));
        assert!(t.len() >= 2, "{t:?}");
        assert!(t.iter().all(|c| c.len() <= 50), "{t:?}");
        assert!(t[1].starts_with(".."));
        let joined = t.join(" ").replace(" ..", " ");
        assert_eq!(joined, s);
        assert_eq!(
            strs(&cmufc_core::tlog::texts(
                MavSeverity::MAV_SEVERITY_INFO,
                "target reached"
            )),
            ["target reached"]
        );
    }
}
