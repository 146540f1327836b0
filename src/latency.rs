//! The daemon's control timing, reported when it stops: how long a formation setpoint
//! took to leave after the FC position that triggered it arrived (a fixed-size histogram,
//! so a long flight costs no memory), and the formation setpoint rate achieved.
//!
//! The latency runs from the instant the FC link's reader thread took the
//! `GLOBAL_POSITION_INT` off the socket to the return of the setpoint's send: the hop to the
//! async core, the agent's tick (the law) and the send. Ticks the 10 ms watchdog started
//! (no position arrived when the control period fell due) have no such latency and are
//! counted apart.

use std::time::{Duration, Instant};

/// Width of the fine buckets, microseconds, up to [`FINE_US`].
const FINE_STEP_US: u64 = 1;
/// End of the fine buckets, microseconds.
const FINE_US: u64 = 2_000;
/// Width of the coarse buckets, microseconds, from [`FINE_US`] to [`COARSE_US`].
const COARSE_STEP_US: u64 = 100;
/// End of the coarse buckets, microseconds; slower samples go into the last bucket.
const COARSE_US: u64 = 200_000;
const BUCKETS: usize =
    (FINE_US / FINE_STEP_US + (COARSE_US - FINE_US) / COARSE_STEP_US + 1) as usize;

/// A latency histogram of fixed size: 1 µs buckets to 2 ms, 100 µs buckets to 200 ms, then
/// one overflow bucket.
#[derive(Clone)]
pub struct Histogram {
    /// Samples per bucket.
    counts: Vec<u32>,
    /// Samples.
    samples: u64,
    /// Slowest sample, microseconds.
    max_us: u64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self {
            counts: vec![0; BUCKETS],
            samples: 0,
            max_us: 0,
        }
    }
}

fn bucket(us: u64) -> usize {
    if us < FINE_US {
        (us / FINE_STEP_US) as usize
    } else if us < COARSE_US {
        ((FINE_US / FINE_STEP_US) + (us - FINE_US) / COARSE_STEP_US) as usize
    } else {
        BUCKETS - 1
    }
}

/// The upper edge of bucket `b`, microseconds (what a percentile in it reports).
fn upper_us(b: usize) -> u64 {
    let fine = (FINE_US / FINE_STEP_US) as usize;
    if b == BUCKETS - 1 {
        u64::MAX
    } else if b < fine {
        (b as u64 + 1) * FINE_STEP_US
    } else {
        FINE_US + (b - fine + 1) as u64 * COARSE_STEP_US
    }
}

impl Histogram {
    /// One sample.
    pub fn record(&mut self, d: Duration) {
        let us = d.as_micros().min(u128::from(u64::MAX)) as u64;
        self.counts[bucket(us)] += 1;
        self.samples += 1;
        self.max_us = self.max_us.max(us);
    }

    /// Samples recorded.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// The `q` quantile (0..=1), microseconds, to the bucket's upper edge (1 µs below 2 ms,
    /// 100 µs above; never above the slowest sample).
    pub fn quantile_us(&self, q: f64) -> Option<u64> {
        if self.samples == 0 {
            return None;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.samples as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (b, &c) in self.counts.iter().enumerate() {
            seen += u64::from(c);
            if seen >= rank {
                return Some(upper_us(b).min(self.max_us));
            }
        }
        Some(self.max_us)
    }

    /// The slowest sample, microseconds.
    pub fn max_us(&self) -> Option<u64> {
        (self.samples > 0).then_some(self.max_us)
    }
}

impl std::fmt::Display for Histogram {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        let us = |v: Option<u64>| v.map_or("-".to_string(), |v| format!("{v} us"));
        write!(
            f,
            "p50 {}, p99 {}, max {}",
            us(self.quantile_us(0.5)),
            us(self.quantile_us(0.99)),
            us(self.max_us()),
        )
    }
}

/// FC position to setpoint latency and the formation setpoint rate.
#[derive(Clone, Default)]
pub struct SetpointTiming {
    /// From the position's arrival at the FC link's reader thread to the setpoint's send.
    pub arrival: Histogram,
    /// From the control loop taking the position off its channel to the setpoint's send:
    /// the daemon's own work, without the wake-up of its thread.
    pub in_loop: Histogram,
    /// Formation setpoints sent by a watchdog tick (no triggering position).
    untriggered: u64,
    /// First and latest formation setpoint (the rate's span).
    span: Option<(Instant, Instant)>,
    /// Formation setpoints sent.
    sent: u64,
}

impl SetpointTiming {
    /// A formation setpoint left at `sent`. `position` is, for a tick that an FC position
    /// triggered, when it arrived at the reader thread and when the loop took it (None for
    /// a watchdog tick).
    pub fn record(&mut self, position: Option<(Instant, Instant)>, sent: Instant) {
        self.sent += 1;
        self.span = Some(match self.span {
            None => (sent, sent),
            Some((first, _)) => (first, sent),
        });
        match position {
            Some((arrived, taken)) => {
                self.arrival.record(sent.saturating_duration_since(arrived));
                self.in_loop.record(sent.saturating_duration_since(taken));
            }
            None => self.untriggered += 1,
        }
    }

    /// Formation setpoints per second between the first and the latest one.
    pub fn rate_hz(&self) -> Option<f64> {
        let (first, last) = self.span?;
        let s = last.saturating_duration_since(first).as_secs_f64();
        (self.sent >= 2 && s > 0.0).then(|| (self.sent - 1) as f64 / s)
    }
}

impl std::fmt::Display for SetpointTiming {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(
            f,
            "{} formation setpoints at {} Hz; fc position -> setpoint latency over {} ticks: {}; in the control loop: {}; {} watchdog ticks",
            self.sent,
            self.rate_hz()
                .map_or("-".to_string(), |r| format!("{r:.2}")),
            self.arrival.samples(),
            self.arrival,
            self.in_loop,
            self.untriggered,
        )
    }
}

impl std::fmt::Debug for SetpointTiming {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(f, "\"{self}\"")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_come_from_the_histogram_and_watchdog_ticks_are_apart() {
        // Given 98 ticks at 40 µs, one at 900 µs and one at 5 ms, plus two watchdog ticks.
        let mut t = SetpointTiming::default();
        let t0 = Instant::now();
        for us in std::iter::repeat_n(40, 98).chain([900, 5_000]) {
            t.record(Some((t0, t0)), t0 + Duration::from_micros(us));
        }
        t.record(None, t0 + Duration::from_millis(10));
        t.record(None, t0 + Duration::from_millis(20));
        // Then the median and p99 fall in the fine buckets and the max is exact.
        let h = &t.arrival;
        assert_eq!(h.quantile_us(0.5), Some(41));
        assert_eq!(h.quantile_us(0.99), Some(901));
        assert_eq!(h.quantile_us(1.0), Some(5_000));
        assert_eq!(h.samples(), 100);
        assert_eq!(t.untriggered, 2);
        // And 102 setpoints from 40 µs to 20 ms are 101 periods.
        assert!((t.rate_hz().unwrap() - 101.0 / (0.02 - 40e-6)).abs() < 1e-6);
        let s = t.to_string();
        assert!(
            s.contains("p50 41 us") && s.contains("2 watchdog ticks"),
            "{s}"
        );
    }

    #[test]
    fn slow_samples_land_in_coarse_or_overflow_buckets() {
        let mut h = Histogram::default();
        h.record(Duration::from_micros(2_050));
        assert_eq!(h.quantile_us(0.5), Some(2_050));
        h.record(Duration::from_secs(3));
        assert_eq!(h.quantile_us(1.0), Some(3_000_000));
        assert_eq!(Histogram::default().quantile_us(0.5), None);
        assert_eq!(SetpointTiming::default().rate_hz(), None);
    }
}
