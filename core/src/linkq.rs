//! Link quality a vehicle measures for itself (issue 15, docs/algorithm.md §3.26).
//!
//! [`SeqDelivery`]: the share of a peer's frames that arrive, from the MAVLink sequence
//! numbers of its stream. Every radio gives this, whatever else it reports.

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

#[cfg(test)]
mod tests {
    use super::*;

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
}
