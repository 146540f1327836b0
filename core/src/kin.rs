//! The kinematic state of one UAV in the plane of the shared local NED frame: what the law,
//! the self-repair and the agent exchange about a vehicle. A leaf module, so that `law` and
//! `repair` both use it without importing each other.

use crate::geo::Ne;

/// Position and velocity of one UAV in the shared local NED frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kin {
    /// Position, metres.
    pub pos: Ne,
    /// Velocity, m/s.
    pub vel: Ne,
}

/// Reported velocities closer together on the sender's clock than this are not
/// differenced (quantisation), seconds.
const ACCEL_MIN_DT_S: f64 = 0.05;
/// A gap longer than this starts the estimate afresh, seconds.
const ACCEL_MAX_DT_S: f64 = 1.0;
/// Time constant of the estimate's low-pass, seconds: GPS velocity noise of 0.1 m/s at
/// 10 Hz differences to about 1.4 m/s^2; the filter takes that to about 0.6 m/s^2.
const ACCEL_TAU_S: f64 = 0.3;

/// A vehicle's horizontal acceleration, estimated from the velocities it reports, stamped
/// on its own clock (`time_boot_ms`), so that radio jitter does not enter. NED, m/s^2.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AccelEstimate {
    last: Option<(Ne, u32)>,
    acc: Ne,
}

impl AccelEstimate {
    /// Takes the velocity `vel` (m/s) reported at `time_ms` on the sender's clock; the
    /// estimate is bounded by `a_max` (m/s^2). Non-finite input resets it.
    pub fn update(&mut self, vel: Ne, time_ms: u32, a_max: f64) {
        if !(vel.x.is_finite() && vel.y.is_finite()) {
            *self = Self::default();
            return;
        }
        let Some((v0, t0)) = self.last else {
            self.last = Some((vel, time_ms));
            return;
        };
        let dt = f64::from(time_ms.wrapping_sub(t0)) / 1000.0;
        if dt < ACCEL_MIN_DT_S {
            return;
        }
        if dt > ACCEL_MAX_DT_S {
            *self = Self {
                last: Some((vel, time_ms)),
                acc: Ne::zeros(),
            };
            return;
        }
        let raw = (vel - v0) / dt;
        self.acc += (raw - self.acc) * (dt / ACCEL_TAU_S).min(1.0);
        self.acc = self.acc.cap_magnitude(a_max.max(0.0));
        self.last = Some((vel, time_ms));
    }

    /// The current estimate, m/s^2 (zero before two reports).
    pub fn get(&self) -> Ne {
        self.acc
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::ne;

    #[test]
    fn a_steady_ramp_is_estimated_and_bounded() {
        let mut a = AccelEstimate::default();
        for k in 0..30u32 {
            a.update(ne(-3.0 * f64::from(k) * 0.1, 10.0), k * 100, 8.0);
        }
        assert!((a.get() - ne(-3.0, 0.0)).norm() < 0.05, "{:?}", a.get());
        let mut b = AccelEstimate::default();
        for k in 0..30u32 {
            b.update(ne(-30.0 * f64::from(k) * 0.1, 0.0), k * 100, 8.0);
        }
        assert!((b.get().norm() - 8.0).abs() < 1e-9);
    }

    #[test]
    fn a_gap_or_garbage_starts_afresh() {
        let mut a = AccelEstimate::default();
        a.update(ne(0.0, 0.0), 0, 8.0);
        a.update(ne(1.0, 0.0), 100, 8.0);
        assert!(a.get().x > 0.0);
        a.update(ne(5.0, 0.0), 5_000, 8.0);
        assert_eq!(a.get(), ne(0.0, 0.0));
        a.update(ne(f64::NAN, 0.0), 5_100, 8.0);
        assert_eq!(a, AccelEstimate::default());
        // The sender's clock wraps: still 0.1 s.
        let mut w = AccelEstimate::default();
        w.update(ne(0.0, 0.0), u32::MAX - 49, 8.0);
        w.update(ne(0.2, 0.0), 50, 8.0);
        assert!(w.get().x > 0.0);
    }
}
