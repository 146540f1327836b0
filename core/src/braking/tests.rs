use super::*;
use crate::geo::ne;

/// A vehicle that follows its setpoint `delay_s` late and at most at `a` m/s^2.
struct RateLimited {
    a: f64,
    delay_s: f64,
    v: Ne,
    queue: VecDeque<(f64, Ne)>,
}

impl RateLimited {
    fn new(a: f64, delay_s: f64) -> Self {
        Self {
            a,
            delay_s,
            v: Ne::zeros(),
            queue: VecDeque::new(),
        }
    }

    fn step(&mut self, t: f64, dt: f64, cmd: Ne) {
        self.queue.push_back((t, cmd));
        let mut c = None;
        while self
            .queue
            .front()
            .is_some_and(|&(ts, _)| ts <= t - self.delay_s)
        {
            c = self.queue.pop_front().map(|(_, c)| c);
        }
        if let Some(c) = c {
            self.queue.push_front((t - self.delay_s, c));
            let d = c - self.v;
            let s = self.a * dt;
            self.v += if d.norm() > s { d * (s / d.norm()) } else { d };
        }
    }
}

/// Flies `vehicle` through steps of the horizontal command (20 Hz setpoints, 50 Hz
/// velocity reports) and returns the monitor.
fn fly(vehicle: &mut RateLimited, steps: &[(f64, Ne)]) -> ResponseMonitor {
    let mut m = ResponseMonitor::new(10.0, 12.0);
    let dt = 0.02;
    let mut t = 0.0;
    for &(hold, cmd) in steps {
        let end = t + hold;
        while t < end {
            if ((t / dt).round() as i64) % 2 == 0 {
                m.sent(t, cmd);
            }
            vehicle.step(t, dt, cmd);
            t += dt;
            m.observed(t, vehicle.v);
        }
    }
    m
}

fn steps() -> Vec<(f64, Ne)> {
    vec![
        (2.0, ne(0.0, 0.0)),
        (12.0, ne(10.0, 0.0)),
        (12.0, ne(0.0, 0.0)),
        (6.0, ne(0.0, -4.0)),
        (6.0, ne(3.0, 3.0)),
        (6.0, ne(0.0, 0.0)),
    ]
}

#[test]
fn fc_limits_give_the_shaping_delay_and_latency() {
    // A shaping delay of 0.25 s.
    let b = FcLimits {
        accel: Some(2.5),
        ramp_s: Some(0.25),
        speed: None,
    }
    .braking()
    .unwrap();
    assert_eq!(b.brake, 2.5);
    assert!((b.lag_s - (0.25 + FC_LATENCY_S)).abs() < 1e-12);
    // From 10 m/s: 4.5 + 20 = 24.5 m (the recording stops in 24 m).
    assert!((b.stop_distance(10.0) - 24.5).abs() < 1e-9);
    // No shaping known: the conservative fallback.
    let b = FcLimits {
        accel: Some(3.0),
        ..Default::default()
    }
    .braking()
    .unwrap();
    assert!((b.lag_s - (FALLBACK_RAMP_S + FC_LATENCY_S)).abs() < 1e-12);
    assert_eq!(FcLimits::default().braking(), None);
    let nan = FcLimits {
        accel: Some(f64::NAN),
        ..Default::default()
    };
    assert_eq!(nan.braking(), None);
}

#[test]
fn min_takes_less_braking_and_more_lag() {
    let a = Braking {
        brake: 8.0,
        lag_s: 0.4,
    };
    let b = Braking {
        brake: 2.5,
        lag_s: 0.2,
    };
    assert_eq!(
        a.min(b),
        Braking {
            brake: 2.5,
            lag_s: 0.4
        }
    );
}

#[test]
fn a_vehicle_that_follows_at_once_refutes_nothing() {
    // 40 ms late (a 50 Hz loop), then at once.
    let mut v = RateLimited::new(1e6, 0.04);
    let m = fly(&mut v, &steps());
    assert_eq!(m.refuted(), 0);
    assert_eq!(
        m.envelope(),
        Some(Braking {
            brake: 8.0,
            lag_s: 0.2
        })
    );
    assert!(m.windows >= 3, "{}", m.windows);
}

#[test]
fn the_envelope_never_promises_more_than_the_vehicle_brakes() {
    for (a, delay) in [(2.5, 0.3), (1.2, 0.5), (4.0, 0.2), (0.9, 1.2)] {
        let mut v = RateLimited::new(a, delay);
        let m = fly(&mut v, &steps());
        let e = m.envelope().unwrap_or(WORST);
        let truth = Braking {
            brake: a,
            lag_s: delay,
        };
        // At the speeds flown (an envelope says nothing of speeds never flown: there the
        // FC's own acceleration limit bounds it, Braking::min).
        for speed in [2.0, 5.0, 10.0] {
            // The true stop, less the refutation tolerance the monitor allows.
            assert!(
                e.stop_distance(speed) >= truth.stop_distance(speed) - REFUTE_TOLERANCE_M,
                "a {a} delay {delay}: envelope {e:?} at {speed} m/s"
            );
        }
        // And it learnt: not far below the truth.
        assert!(
            e.stop_distance(10.0) <= 1.6 * truth.stop_distance(10.0),
            "a {a} delay {delay}: {e:?}"
        );
    }
}

#[test]
fn bad_input_is_ignored_and_a_gap_closes_the_window() {
    let mut m = ResponseMonitor::new(10.0, 12.0);
    m.sent(0.0, ne(5.0, 0.0));
    m.sent(f64::NAN, ne(5.0, 0.0));
    m.sent(0.1, ne(f64::INFINITY, 0.0));
    m.observed(0.0, ne(0.0, 0.0));
    m.observed(0.02, ne(f64::NAN, 0.0));
    m.observed(0.04, ne(0.0, 0.0));
    assert!(m.window.is_some());
    // The FC link stalls: the window closes, nothing is refuted on stale data.
    m.observed(3.0, ne(0.0, 0.0));
    assert!(m.window.is_none());
    assert_eq!(m.refuted(), 0);
    assert_eq!(m.windows, 1);
}

#[test]
fn a_setpoint_above_the_speed_cap_refutes_nothing() {
    // The FC caps at 10 m/s; the companion asks for 14.
    let mut v = RateLimited::new(1e6, 0.0);
    let mut m = ResponseMonitor::new(10.0, 10.0);
    let dt = 0.05;
    for k in 0..400 {
        let t = f64::from(k) * dt;
        m.sent(t, ne(14.0, 0.0));
        v.step(t, dt, ne(10.0, 0.0));
        m.observed(t + dt, v.v);
    }
    assert_eq!(m.refuted(), 0);
}
