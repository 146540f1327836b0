//! What the links showed: the FC, its streams, the peers, the log folder, signing and the clocks.

use super::*;

/// How a command ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CmdOutcome {
    /// Not sent (yet).
    NotSent,
    /// Sent, waiting for its COMMAND_ACK.
    Waiting,
    /// COMMAND_ACK with this result.
    Acked(MavResult),
    /// No COMMAND_ACK after every retry.
    NoAck,
}

impl CmdOutcome {
    pub(super) fn text(self) -> String {
        match self {
            CmdOutcome::NotSent => "not sent".into(),
            CmdOutcome::Waiting => "no COMMAND_ACK yet".into(),
            CmdOutcome::Acked(MavResult::MAV_RESULT_ACCEPTED) => "accepted".into(),
            CmdOutcome::Acked(r) => format!("refused ({r:?})"),
            CmdOutcome::NoAck => "no COMMAND_ACK".into(),
        }
    }
    pub(super) fn settled(self) -> bool {
        matches!(self, CmdOutcome::Acked(_) | CmdOutcome::NoAck)
    }
}

/// One requested stream, measured in the FC's own time (`time_boot_ms`), as the daemon
/// paces itself by it.
#[derive(Debug, Clone)]
pub struct StreamObs {
    /// Message name.
    pub name: &'static str,
    /// Message id.
    pub id: u32,
    /// The SET_MESSAGE_INTERVAL request.
    pub request: CmdOutcome,
    /// Messages counted since the measurement started.
    pub count: u64,
    /// (time_boot_ms, arrival) of the first and the latest counted message.
    pub first: Option<(u32, Instant)>,
    /// See `first`.
    pub last: Option<(u32, Instant)>,
}

impl StreamObs {
    pub(super) fn new(name: &'static str, id: u32) -> Self {
        Self {
            name,
            id,
            request: CmdOutcome::NotSent,
            count: 0,
            first: None,
            last: None,
        }
    }
    /// Starts the measurement over (the request was answered: the rate may change now).
    pub(super) fn restart(&mut self) {
        self.count = 0;
        self.first = None;
        self.last = None;
    }
    pub(super) fn on_message(&mut self, boot_ms: u32, at: Instant) {
        if self.last.is_some_and(|(ms, _)| boot_ms < ms) {
            // The FC rebooted (or reordered): measure again.
            self.restart();
        }
        self.count += 1;
        self.first.get_or_insert((boot_ms, at));
        self.last = Some((boot_ms, at));
    }
    /// (rate in FC time, rate in wall time, FC-time span in s), once there are two messages.
    pub fn rates(&self) -> Option<(f64, f64, f64)> {
        let ((f_ms, f_at), (l_ms, l_at)) = (self.first?, self.last?);
        let span = f64::from(l_ms - f_ms) / 1000.0;
        let wall = l_at.saturating_duration_since(f_at).as_secs_f64();
        if self.count < 2 || span <= 0.0 {
            return None;
        }
        let n = (self.count - 1) as f64;
        Some((n / span, if wall > 0.0 { n / wall } else { 0.0 }, span))
    }
    pub(super) fn wall_window_s(&self) -> f64 {
        match (self.first, self.last) {
            (Some((_, a)), Some((_, b))) => b.saturating_duration_since(a).as_secs_f64(),
            _ => 0.0,
        }
    }
}

/// What the FC link showed.
#[derive(Debug, Clone)]
pub struct FcObs {
    /// The link opened (Err: why not).
    pub open: Result<(), String>,
    /// Frames received (any sender).
    pub frames: u64,
    /// Of them, signed.
    pub signed: u64,
    /// Reads the decoder could not make sense of (CRC errors: a wrong baud rate shows here).
    pub undecodable: u64,
    /// HEARTBEATs from our autopilot (sysid, component 1).
    pub heartbeats: u64,
    /// The latest of them.
    pub last_hb: Option<(Instant, HEARTBEAT_DATA)>,
    /// Autopilot heartbeats from other (system, component) pairs.
    pub other_autopilots: BTreeSet<(u8, u8)>,
    /// Our FC's heartbeat names an autopilot cmufc does not support.
    pub unsupported: Option<MavAutopilot>,
    /// The latest GLOBAL_POSITION_INT with a fix.
    pub fix: Option<(Instant, GLOBAL_POSITION_INT_DATA)>,
    /// GLOBAL_POSITION_INT without a fix.
    pub no_fix: u64,
    /// The requested streams (GLOBAL_POSITION_INT, LOCAL_POSITION_NED).
    pub streams: Vec<StreamObs>,
    /// REQUEST_DATA_STREAM fallback sent (ArduPilot, SET_MESSAGE_INTERVAL failed).
    pub fallback_sent: bool,
    /// The latest SYSTEM_TIME, with the local Unix time it arrived at (µs).
    pub system_time: Option<(SYSTEM_TIME_DATA, u64)>,
    /// MAV_CMD_REQUEST_MESSAGE for SYSTEM_TIME.
    pub time_request: CmdOutcome,
}

impl Default for FcObs {
    fn default() -> Self {
        Self {
            open: Err("not opened".into()),
            frames: 0,
            signed: 0,
            undecodable: 0,
            heartbeats: 0,
            last_hb: None,
            other_autopilots: BTreeSet::new(),
            unsupported: None,
            fix: None,
            no_fix: 0,
            streams: vec![
                StreamObs::new("GLOBAL_POSITION_INT", GLOBAL_POSITION_INT_DATA::ID),
                StreamObs::new("LOCAL_POSITION_NED", LOCAL_POSITION_NED_DATA::ID),
            ],
            fallback_sent: false,
            system_time: None,
            time_request: CmdOutcome::NotSent,
        }
    }
}

/// Who was heard on the peer link.
#[derive(Debug, Clone, Default)]
pub struct PeerObs {
    /// The socket is bound (Err: why not).
    pub open: Option<Result<(), String>>,
    /// Whether each `send_to` address can be sent to (a route exists, broadcast allowed),
    /// with the local address the kernel would send from.
    pub routes: Vec<(SocketAddr, Result<std::net::IpAddr, String>)>,
    /// Frames received.
    pub frames: u64,
    /// Of them, signed.
    pub signed: u64,
    /// Frames per formation member heard (not us).
    pub heard: BTreeMap<cmufc_core::swarm_id::SwarmId, u64>,
    /// Frames from system ids outside the formation.
    pub strangers: BTreeMap<u8, u64>,
    /// Our own frames coming back (broadcast or multicast loopback).
    pub own_echo: u64,
    /// Frames with our system id that we did not send: another node uses it.
    pub own_impostor: u64,
    /// Delivery of each member's companion stream, from its sequence numbers.
    pub delivery: BTreeMap<cmufc_core::swarm_id::SwarmId, cmufc_core::linkq::SeqDelivery>,
    /// `RADIO_STATUS` frames heard on the FC or peer link (a SiK or RFD900 radio).
    pub radio_status: u64,
}

/// The log folder.
#[derive(Debug, Clone)]
pub struct LogObs {
    /// The folder as configured.
    pub dir: PathBuf,
    /// Absolute, for the report.
    pub abs: PathBuf,
    /// `log.enabled`.
    pub enabled: bool,
    /// A test file could be created, written, synced and removed (Err: why not).
    pub writable: Result<(), String>,
    /// Free space for an unprivileged user, bytes.
    pub free_bytes: Option<u64>,
}

/// MAVLink 2 signing as configured, and what the peer link's signature checks decided.
#[derive(Debug, Clone, Default)]
pub struct SigningObs {
    /// `[signing] key_file`, if set (signing on).
    pub key_file: Option<PathBuf>,
    /// The key loaded: its key id (Err: why not).
    pub key: Option<Result<String, String>>,
    /// Link id in our signatures.
    pub link_id: u8,
    /// `[signing] fc`: the FC link is signed too.
    pub fc: bool,
    /// `[signing] required`: an unsigned peer link fails the check.
    pub required: bool,
    /// The timestamp file, the timestamp stored in it, and whether its folder is writable.
    pub timestamp: Option<(PathBuf, u64, Result<(), String>)>,
    /// The peer link's signature checks.
    pub auth: cmufc_core::signing::AuthStats,
}

/// The local clock.
#[derive(Debug, Clone, Copy)]
pub struct ClockObs {
    /// Unix time now, s.
    pub unix_s: f64,
    /// The kernel says the clock is synchronised (adjtimex: an NTP/chrony discipline).
    pub kernel_synced: Option<bool>,
}
