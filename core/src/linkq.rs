//! Link quality a vehicle measures for itself (issue 15, docs/algorithm.md §3.26).
//!
//! - [`SeqDelivery`]: the share of a peer's frames that arrive, from the MAVLink sequence
//!   numbers of its stream. Every radio gives this, whatever else it reports.
//! - [`LinkReport`]: what a radio reports of itself (its noise-plus-interference floor,
//!   each peer's RSSI), in one `DATA96` frame from the vehicle's own radio component
//!   ([`COMP_RADIO`]); the SITL's radio hub sends it, and a field radio adapter does.
//! - [`FloorEstimate`]: the vehicle's own floor, estimated from those reports.

use crate::proto::MavMessage;
use crate::swarm_id::SwarmId;
use mavlink::dialects::ardupilotmega::DATA96_DATA;

/// Component id of the vehicle's radio (MAV_COMP_ID_TELEMETRY_RADIO): the sender of its
/// [`LinkReport`]s, under the vehicle's own system id.
pub const COMP_RADIO: u8 = 68;

/// `DATA96.type` of a [`LinkReport`].
pub const LINK_REPORT_TYPE: u8 = 0xC1;

/// Schema version of a [`LinkReport`] (its first byte) whose peers are all in bank 0:
/// one byte of system id per peer.
pub const LINK_REPORT_VERSION: u8 = 1;

/// Schema version of a [`LinkReport`] with a peer outside bank 0 (`swarm_id`): two bytes
/// of identity per peer.
pub const LINK_REPORT_VERSION_WIDE: u8 = 2;

/// Peers one report carries: (96 - 4) / 3.
pub const LINK_REPORT_MAX_PEERS: usize = 30;

/// Peers one wide report carries: (96 - 4) / 4.
pub const LINK_REPORT_MAX_PEERS_WIDE: usize = 23;

/// A value the radio does not report (an `i16` field).
const NONE_I16: i16 = i16::MIN;

/// What a radio reports of itself, in one `DATA96` frame (`type` [`LINK_REPORT_TYPE`],
/// from (own system id, [`COMP_RADIO`])). Little endian, levels in 0.1 dBm:
///
/// | bytes | field |
/// |---|---|
/// | 0 | version, [`LINK_REPORT_VERSION`] |
/// | 1-2 | `floor`: noise plus interference at the receiver, i16, 0.1 dBm; i16::MIN: not reported |
/// | 3 | n, peers that follow (at most [`LINK_REPORT_MAX_PEERS`]) |
/// | 4 + 3k | system id of peer k |
/// | 5 + 3k - 6 + 3k | its RSSI, mean over the report's period, i16, 0.1 dBm |
///
/// `DATA96.len` is 4 + 3n. With a peer outside bank 0 the version is
/// [`LINK_REPORT_VERSION_WIDE`] and each peer takes 4 bytes: its [`SwarmId`] (u16) at
/// 4 + 4k, its RSSI at 6 + 4k; at most [`LINK_REPORT_MAX_PEERS_WIDE`], `len` 4 + 4n.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkReport {
    /// Noise plus interference at the receiver, dBm.
    pub floor_dbm: Option<f64>,
    /// (identity, RSSI dBm) of each peer heard over the report's period.
    pub rssi: Vec<(SwarmId, f64)>,
}

/// Why a link report was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BadReport {
    /// Another `DATA96` type, or another schema version.
    NotALinkReport,
    /// Its length disagrees with its peer count, or a level is outside [-160, 30] dBm.
    Malformed,
}

fn level(v: f64) -> i16 {
    (v * 10.0).round().clamp(-1600.0, 300.0) as i16
}

fn unlevel(x: i16) -> Result<Option<f64>, BadReport> {
    if x == NONE_I16 {
        return Ok(None);
    }
    let v = f64::from(x) / 10.0;
    if (-160.0..=30.0).contains(&v) {
        Ok(Some(v))
    } else {
        Err(BadReport::Malformed)
    }
}

impl LinkReport {
    /// The report as its `DATA96` frame (the first [`LINK_REPORT_MAX_PEERS`] peers).
    pub fn to_msg(&self) -> MavMessage {
        let mut data = [0u8; 96];
        let wide = self.rssi.iter().any(|(id, _)| id.bank() != 0);
        let (version, w, max) = if wide {
            (LINK_REPORT_VERSION_WIDE, 4, LINK_REPORT_MAX_PEERS_WIDE)
        } else {
            (LINK_REPORT_VERSION, 3, LINK_REPORT_MAX_PEERS)
        };
        data[0] = version;
        let floor = self.floor_dbm.map_or(NONE_I16, level);
        data[1..3].copy_from_slice(&floor.to_le_bytes());
        let n = self.rssi.len().min(max);
        data[3] = n as u8;
        for (k, &(id, r)) in self.rssi.iter().take(n).enumerate() {
            let at = 4 + w * k;
            if wide {
                data[at..at + 2].copy_from_slice(&id.get().to_le_bytes());
            } else {
                data[at] = id.sysid();
            }
            data[at + w - 2..at + w].copy_from_slice(&level(r).to_le_bytes());
        }
        MavMessage::DATA96(DATA96_DATA {
            mavtype: LINK_REPORT_TYPE,
            len: (4 + w * n) as u8,
            data,
        })
    }

    /// The report a `DATA96` frame carries, or why it is none.
    pub fn from_msg(d: &DATA96_DATA) -> Result<Self, BadReport> {
        let (w, max) = match d.data[0] {
            LINK_REPORT_VERSION if d.mavtype == LINK_REPORT_TYPE => (3, LINK_REPORT_MAX_PEERS),
            LINK_REPORT_VERSION_WIDE if d.mavtype == LINK_REPORT_TYPE => {
                (4, LINK_REPORT_MAX_PEERS_WIDE)
            }
            _ => return Err(BadReport::NotALinkReport),
        };
        let n = usize::from(d.data[3]);
        if n > max || usize::from(d.len) != 4 + w * n {
            return Err(BadReport::Malformed);
        }
        let floor_dbm = unlevel(i16::from_le_bytes([d.data[1], d.data[2]]))?;
        let mut rssi = Vec::with_capacity(n);
        for k in 0..n {
            let at = 4 + w * k;
            let x = i16::from_le_bytes([d.data[at + w - 2], d.data[at + w - 1]]);
            let id = if w == 4 {
                SwarmId::try_from(u16::from_le_bytes([d.data[at], d.data[at + 1]])).ok()
            } else {
                SwarmId::new(0, d.data[at])
            };
            // A level out of range spoils the report; a number that names no vehicle
            // (system id 0 or 255) names no member either.
            if let (Some(r), Some(id)) = (unlevel(x)?, id) {
                rssi.push((id, r));
            }
        }
        Ok(Self { floor_dbm, rssi })
    }
}

/// Time constant of the floor estimate, s: the floor changes as the vehicle flies (at
/// 10 m/s, 20 m per time constant, under the shadowing's decorrelation distance).
pub const FLOOR_TAU_S: f64 = 2.0;

/// The vehicle's own noise-plus-interference floor, from its radio's reports: an
/// exponentially weighted mean over [`FLOOR_TAU_S`] in dB, with the weighted spread of the
/// reports around it (measurement noise and the change along the path).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FloorEstimate {
    /// (mean dBm, mean square deviation dB^2, agent time of the latest report).
    state: Option<(f64, f64, f64)>,
}

impl FloorEstimate {
    /// A report of `floor_dbm` at `now`.
    pub fn observe(&mut self, floor_dbm: f64, now: f64) {
        self.state = Some(match self.state {
            None => (floor_dbm, 0.0, now),
            Some((m, v, t)) => {
                let w = 1.0 - (-(now - t).max(0.0) / FLOOR_TAU_S).exp();
                let d = floor_dbm - m;
                (m + w * d, (1.0 - w) * (v + w * d * d), now)
            }
        });
    }

    /// (floor dBm, its standard deviation dB), if any report arrived.
    pub fn get(&self) -> Option<(f64, f64)> {
        self.state.map(|(m, v, _)| (m, v.sqrt()))
    }

    /// Agent time of the latest report, s.
    pub fn last(&self) -> Option<f64> {
        self.state.map(|(.., t)| t)
    }
}

/// Time constant of the delivery estimate, s: a few seconds of frames at 10 Hz.
pub const DELIVERY_TAU_S: f64 = 5.0;

/// Frames expected before a delivery ratio is reported.
pub const DELIVERY_MIN_FRAMES: f64 = 10.0;

/// A sequence number this far behind the latest is a reordered or repeated frame, not a
/// gap (MAVLink's is one byte).
const REORDER_WINDOW: u8 = 128;

/// The delivery of one sender's stream (one system and component), from its sequence
/// numbers: frames received over frames sent, exponentially weighted over
/// [`DELIVERY_TAU_S`] of agent time.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SeqDelivery {
    /// Latest sequence number, and the agent time it arrived, s.
    last: Option<(u8, f64)>,
    /// Weighted frames received.
    received: f64,
    /// Weighted frames sent (received plus the gaps).
    expected: f64,
}

impl SeqDelivery {
    /// A frame numbered `seq` arrived at `now`.
    pub fn observe(&mut self, seq: u8, now: f64) {
        let Some((last, t)) = self.last else {
            self.last = Some((seq, now));
            self.received = 1.0;
            self.expected = 1.0;
            return;
        };
        let step = seq.wrapping_sub(last);
        if step == 0 || step > REORDER_WINDOW {
            // Repeated, or overtaken by a later frame: it was counted as a gap; count it
            // received now (a reordering is not a loss).
            if step != 0 {
                self.received = (self.received + 1.0).min(self.expected);
            }
            return;
        }
        let decay = (-(now - t).max(0.0) / DELIVERY_TAU_S).exp();
        self.received = self.received * decay + 1.0;
        self.expected = self.expected * decay + f64::from(step);
        self.last = Some((seq, now));
    }

    /// Frames received over frames sent, once [`DELIVERY_MIN_FRAMES`] were expected.
    pub fn ratio(&self) -> Option<f64> {
        (self.expected >= DELIVERY_MIN_FRAMES).then(|| self.received / self.expected)
    }

    /// Agent time of the latest frame, s.
    pub fn last_heard(&self) -> Option<f64> {
        self.last.map(|(_, t)| t)
    }
}

/// Time constant of [`PathLossFit`]'s forgetting, s.
pub const PATHLOSS_TAU_S: f64 = 60.0;
/// Least spread of 10 log10(d) over the fit's pairs (dB) before it gives an exponent: pairs
/// all at one distance say nothing of the slope.
const PATHLOSS_MIN_SPREAD_DB: f64 = 1.0;

/// The UAV-UAV path-loss exponent, fitted to each peer's RSSI against its GPS distance
/// (issue 15): `RSSI = c - 10 alpha log10(d)` by least squares, exponentially forgotten over
/// [`PATHLOSS_TAU_S`]. Logged as `ALPHA_UAV`; the law keeps its configured `alpha_uav`.
#[derive(Debug, Clone, Default)]
pub struct PathLossFit {
    /// Weighted sums: (w, x, y, xx, xy) with x = 10 log10 d, y = RSSI dBm.
    sums: [f64; 5],
    last: Option<f64>,
}

impl PathLossFit {
    /// One peer's `rssi_dbm` at `distance_m` (> 1 m), at agent time `now` s.
    pub fn observe(&mut self, rssi_dbm: f64, distance_m: f64, now: f64) {
        if !(rssi_dbm.is_finite() && distance_m.is_finite() && distance_m > 1.0) {
            return;
        }
        let keep = self
            .last
            .map_or(1.0, |t| (-(now - t).max(0.0) / PATHLOSS_TAU_S).exp());
        self.last = Some(now);
        let x = 10.0 * distance_m.log10();
        for (s, v) in self
            .sums
            .iter_mut()
            .zip([1.0, x, rssi_dbm, x * x, x * rssi_dbm])
        {
            *s = *s * keep + v;
        }
    }

    /// (alpha, RSSI at 1 m dBm), once the distances spread enough.
    pub fn get(&self) -> Option<(f64, f64)> {
        let [w, x, y, xx, xy] = self.sums;
        if w < 10.0 {
            return None;
        }
        let (mx, my) = (x / w, y / w);
        let var = xx / w - mx * mx;
        if var < PATHLOSS_MIN_SPREAD_DB * PATHLOSS_MIN_SPREAD_DB {
            return None;
        }
        let slope = (xy / w - mx * my) / var;
        Some((-slope, my - slope * mx))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_link_report_round_trips_and_bad_ones_are_refused() {
        let r = LinkReport {
            floor_dbm: Some(-91.3),
            rssi: vec![(SwarmId::from(2u8), -63.0), (SwarmId::from(5u8), -88.7)],
        };
        let MavMessage::DATA96(d) = r.to_msg() else {
            panic!()
        };
        assert_eq!(d.len, 10);
        assert_eq!(LinkReport::from_msg(&d), Ok(r));
        let none = LinkReport {
            floor_dbm: None,
            rssi: vec![],
        };
        let MavMessage::DATA96(d0) = none.to_msg() else {
            panic!()
        };
        assert_eq!(LinkReport::from_msg(&d0), Ok(none));
        let mut bad = d.clone();
        bad.len = 7;
        assert_eq!(LinkReport::from_msg(&bad), Err(BadReport::Malformed));
        let mut bad = d.clone();
        bad.data[3] = 200;
        assert_eq!(LinkReport::from_msg(&bad), Err(BadReport::Malformed));
        let mut bad = d.clone();
        bad.data[1..3].copy_from_slice(&5000i16.to_le_bytes());
        assert_eq!(LinkReport::from_msg(&bad), Err(BadReport::Malformed));
        let mut other = d.clone();
        other.mavtype = 7;
        assert_eq!(LinkReport::from_msg(&other), Err(BadReport::NotALinkReport));
        // A peer in bank 3 (`swarm_id`): the wide schema, two bytes of identity each.
        let far = SwarmId::try_from(3 * 256 + 9u16).unwrap();
        let wide = LinkReport {
            floor_dbm: Some(-91.3),
            rssi: vec![(SwarmId::from(2u8), -63.0), (far, -70.0)],
        };
        let MavMessage::DATA96(dw) = wide.to_msg() else {
            panic!()
        };
        assert_eq!((dw.data[0], dw.len), (LINK_REPORT_VERSION_WIDE, 12));
        assert_eq!(LinkReport::from_msg(&dw), Ok(wide));
        let mut bad = dw.clone();
        bad.len = 10;
        assert_eq!(LinkReport::from_msg(&bad), Err(BadReport::Malformed));
    }

    #[test]
    fn the_floor_estimate_follows_the_reports_and_measures_their_spread() {
        let mut f = FloorEstimate::default();
        assert_eq!(f.get(), None);
        // Reports at 2 Hz, alternating 1 dB either side of -90 dBm, for 20 s.
        for k in 0..40u32 {
            f.observe(
                -90.0 + if k % 2 == 0 { 1.0 } else { -1.0 },
                0.5 * f64::from(k),
            );
        }
        let (m, sd) = f.get().unwrap();
        assert!((m + 90.0).abs() < 0.3 && (sd - 1.0).abs() < 0.3, "{m} {sd}");
        // A step to -80 dBm: within 1 dB after 3 time constants.
        for k in 40..52u32 {
            f.observe(-80.0, 0.5 * f64::from(k));
        }
        assert!((f.get().unwrap().0 + 80.0).abs() < 1.0, "{:?}", f.get());
    }

    /// `n` frames at 10 Hz from `t0`, every `keep`-th one arriving (keep 1: all).
    fn stream(d: &mut SeqDelivery, t0: f64, first: u32, n: u32, lost: impl Fn(u32) -> bool) {
        for k in 0..n {
            let i = first + k;
            if !lost(i) {
                d.observe((i % 256) as u8, t0 + 0.1 * f64::from(k));
            }
        }
    }

    #[test]
    fn a_clean_stream_delivers_everything_across_the_wrap() {
        let mut d = SeqDelivery::default();
        assert_eq!(d.ratio(), None);
        stream(&mut d, 0.0, 200, 600, |_| false);
        assert!((d.ratio().unwrap() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn every_fourth_frame_lost_reads_three_quarters_then_recovers() {
        let mut d = SeqDelivery::default();
        stream(&mut d, 0.0, 0, 600, |i| i % 4 == 3);
        let r = d.ratio().unwrap();
        assert!((r - 0.75).abs() < 0.02, "{r}");
        // Clean again for 4 time constants: back above 0.98.
        stream(&mut d, 60.0, 600, 200, |_| false);
        assert!(d.ratio().unwrap() > 0.98, "{:?}", d.ratio());
    }

    #[test]
    fn reordered_and_repeated_frames_are_not_losses() {
        let mut d = SeqDelivery::default();
        for k in 0..300u32 {
            let t = 0.1 * f64::from(k);
            // Pairs swapped: 1, 0, 3, 2, ...; and each tenth frame twice.
            let i = if k % 2 == 0 { k + 1 } else { k - 1 };
            d.observe((i % 256) as u8, t);
            if k % 10 == 0 {
                d.observe((i % 256) as u8, t);
            }
        }
        assert!(d.ratio().unwrap() > 0.99, "{:?}", d.ratio());
    }

    #[test]
    fn the_path_loss_exponent_is_fitted_from_rssi_against_distance() {
        let mut f = PathLossFit::default();
        assert_eq!(f.get(), None);
        // Free space at 2.4 GHz (alpha 2): -40 dB at 1 m, 36 dBm sent, whole-dB readings.
        for i in 0..200 {
            let d = 20.0 + 2.0 * f64::from(i);
            let rssi = (36.0 - 40.0 - 20.0 * d.log10()).round();
            f.observe(rssi, d, 0.1 * f64::from(i));
        }
        let (alpha, c) = f.get().expect("a fit");
        assert!((alpha - 2.0).abs() < 0.05, "{alpha}");
        assert!((c + 4.0).abs() < 1.0, "{c}");
        // One distance only: no slope.
        let mut flat = PathLossFit::default();
        for i in 0..50 {
            flat.observe(-70.0, 100.0, f64::from(i));
        }
        assert_eq!(flat.get(), None);
        flat.observe(f64::NAN, 50.0, 60.0);
        flat.observe(-60.0, 0.5, 60.0);
        assert_eq!(flat.get(), None);
    }
}
