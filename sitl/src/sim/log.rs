//! Where a run's frames go: the observer of [`super::run_logged`].

/// Which link a logged frame crossed, seen from the vehicle whose log it goes into.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogLink {
    /// From the vehicle's FC to its agent.
    FcIn,
    /// From the agent to its FC.
    FcOut,
    /// Delivered to the agent by the radio.
    PeerIn,
    /// Sent by the agent to its peers.
    PeerOut,
    /// The agent's decisions (`NAMED_VALUE_FLOAT`, logged only).
    Decision,
}

/// Where a run's frames go, per vehicle (slot index), with their time in microseconds of
/// simulated time.
pub trait FrameLog {
    /// False to skip the work of building decision records.
    fn enabled(&self) -> bool;
    /// One frame.
    fn record(&mut self, vehicle: usize, t_us: u64, link: LogLink, frame: &[u8]);
    /// Once per simulated second: `t` of `duration` seconds simulated. A long run's
    /// caller can show its progress here; the run does not depend on it.
    fn progress(&mut self, _t: f64, _duration: f64) {}
}

/// Logs nothing.
pub struct NoLog;
impl FrameLog for NoLog {
    fn enabled(&self) -> bool {
        false
    }
    fn record(&mut self, _: usize, _: u64, _: LogLink, _: &[u8]) {}
}
