//! What each vehicle puts on the shared radio: its peer frames and their bytes per second
//! (issue 16: the gossip's cost per vehicle, measured at every formation size).
//!
//! Counted where the frames leave a vehicle for the peer radio, once per frame however many
//! receive it (one broadcast on a shared channel), as encoded MAVLink 2 bytes (header,
//! payload, CRC and signature). A vehicle's rate runs from its first peer frame to its last,
//! so that a vehicle lost early does not dilute the others.

use serde::Serialize;

/// Counts each vehicle's peer frames as they leave it.
#[derive(Debug, Clone, Default)]
pub struct RadioLoadMeter {
    bytes: Vec<u64>,
    frames: Vec<u64>,
    span: Vec<Option<(f64, f64)>>,
    /// Frames and bytes by message name, every vehicle together (where known).
    by_message: std::collections::BTreeMap<&'static str, (u64, u64)>,
}

impl RadioLoadMeter {
    /// A meter for `n` vehicles (slot order).
    pub fn new(n: usize) -> Self {
        Self {
            bytes: vec![0; n],
            frames: vec![0; n],
            span: vec![None; n],
            by_message: Default::default(),
        }
    }

    /// Vehicle `k` sent one `message` frame of `len` bytes at `t`, s.
    pub fn sent_message(&mut self, k: usize, t: f64, len: usize, message: &'static str) {
        self.sent(k, t, len, 1);
        let e = self.by_message.entry(message).or_default();
        e.0 += 1;
        e.1 += len as u64;
    }

    /// Vehicle `k` sent `frames` peer frames of `len` bytes in all at `t`, s.
    pub fn sent(&mut self, k: usize, t: f64, len: usize, frames: u64) {
        self.add(k, len as u64, frames, (t, t));
    }

    /// Adds what `other` counted for its vehicle `from` to our vehicle `k` (a log read in
    /// parts, or one vehicle's log among a formation's).
    pub fn absorb(&mut self, k: usize, other: &RadioLoadMeter, from: usize) {
        if let (Some(&b), Some(&f), Some(Some(span))) = (
            other.bytes.get(from),
            other.frames.get(from),
            other.span.get(from),
        ) {
            self.add(k, b, f, *span);
        }
        for (name, (fr, by)) in &other.by_message {
            let e = self.by_message.entry(name).or_default();
            e.0 += fr;
            e.1 += by;
        }
    }

    /// Adds `bytes` and `frames` sent by vehicle `k` over `(from, to)`, s.
    fn add(&mut self, k: usize, bytes: u64, frames: u64, (from, to): (f64, f64)) {
        let (Some(b), Some(f), Some(s)) = (
            self.bytes.get_mut(k),
            self.frames.get_mut(k),
            self.span.get_mut(k),
        ) else {
            return;
        };
        *b += bytes;
        *f += frames;
        *s = Some(s.map_or((from, to), |(x, y)| (x.min(from), y.max(to))));
    }

    /// The rates per vehicle, over the vehicles that sent for at least a second; None when
    /// none did.
    pub fn summary(&self) -> Option<RadioLoad> {
        let rates: Vec<(f64, f64)> = (0..self.bytes.len())
            .filter_map(|k| {
                let (a, b) = self.span[k]?;
                let dt = b - a;
                (dt >= 1.0).then(|| (self.bytes[k] as f64 / dt, self.frames[k] as f64 / dt))
            })
            .collect();
        if rates.is_empty() {
            return None;
        }
        let n = rates.len() as f64;
        let mean = |f: fn(&(f64, f64)) -> f64| rates.iter().map(f).sum::<f64>() / n;
        let max = |f: fn(&(f64, f64)) -> f64| rates.iter().map(f).fold(0.0, f64::max);
        // Per message, per vehicle: over the vehicles' summed sending time.
        let time: f64 = self.span.iter().flatten().map(|(a, b)| b - a).sum();
        let mut messages: Vec<MessageLoad> = self
            .by_message
            .iter()
            .map(|(&name, &(f, b))| MessageLoad {
                name: name.to_string(),
                bytes_per_s: b as f64 / time,
                frames_per_s: f as f64 / time,
            })
            .collect();
        messages.sort_by(|a, b| b.bytes_per_s.total_cmp(&a.bytes_per_s));
        Some(RadioLoad {
            messages,
            vehicles: rates.len(),
            mean_bytes_per_s: mean(|r| r.0),
            max_bytes_per_s: max(|r| r.0),
            mean_frames_per_s: mean(|r| r.1),
            max_frames_per_s: max(|r| r.1),
        })
    }
}

/// One message's share of a vehicle's radio load.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MessageLoad {
    /// MAVLink message name.
    pub name: String,
    /// B/s per vehicle.
    pub bytes_per_s: f64,
    /// Frames per second per vehicle.
    pub frames_per_s: f64,
}

/// Each vehicle's load on the shared radio ([`RadioLoadMeter`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RadioLoad {
    /// Vehicles counted.
    pub vehicles: usize,
    /// Peer bytes a vehicle sends per second, mean over the vehicles, B/s.
    pub mean_bytes_per_s: f64,
    /// The same, the busiest vehicle, B/s.
    pub max_bytes_per_s: f64,
    /// Peer frames a vehicle sends per second, mean over the vehicles.
    pub mean_frames_per_s: f64,
    /// The same, the busiest vehicle.
    pub max_frames_per_s: f64,
    /// By message, busiest first, where the source knows (the simulator).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub messages: Vec<MessageLoad>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_run_over_each_senders_own_span() {
        let mut m = RadioLoadMeter::new(3);
        // Vehicle 0: 100 B at 10 Hz for 10 s; vehicle 1: 50 B at 10 Hz for 2 s (lost
        // early); vehicle 2 silent; a slot out of range is ignored.
        for k in 0..=100 {
            m.sent(0, k as f64 * 0.1, 100, 1);
        }
        for k in 0..=20 {
            m.sent(1, k as f64 * 0.1, 50, 1);
        }
        m.sent(7, 0.0, 1000, 1);
        let r = m.summary().unwrap();
        assert_eq!(r.vehicles, 2);
        assert!((r.max_bytes_per_s - 1010.0).abs() < 1e-9, "{r:?}");
        assert!(
            (r.mean_bytes_per_s - (1010.0 + 525.0) / 2.0).abs() < 1e-9,
            "{r:?}"
        );
        assert!((r.max_frames_per_s - 10.5).abs() < 1e-9, "{r:?}");
        assert!(RadioLoadMeter::new(2).summary().is_none());
        assert!(r.messages.is_empty());
        // By message: per vehicle over the senders' summed time.
        let mut m = RadioLoadMeter::new(2);
        for k in 0..=10 {
            m.sent_message(0, k as f64, 30, "HEARTBEAT");
            m.sent_message(1, k as f64, 60, "GLOBAL_POSITION_INT");
        }
        let r = m.summary().unwrap();
        assert_eq!(r.messages[0].name, "GLOBAL_POSITION_INT");
        assert!(
            (r.messages[0].bytes_per_s - 660.0 / 20.0).abs() < 1e-9,
            "{r:?}"
        );
        assert!((r.mean_frames_per_s - 1.1).abs() < 1e-9, "{r:?}");
        // Two single-vehicle meters (two logs) make the same formation meter.
        let (mut a, mut b) = (RadioLoadMeter::new(1), RadioLoadMeter::new(1));
        for k in 0..=10 {
            a.sent_message(0, k as f64, 30, "HEARTBEAT");
            b.sent_message(0, k as f64, 60, "GLOBAL_POSITION_INT");
        }
        let mut both = RadioLoadMeter::new(2);
        both.absorb(0, &a, 0);
        both.absorb(1, &b, 0);
        assert_eq!(both.summary(), Some(r));
    }
}
