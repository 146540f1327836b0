//! The radio channel and the communication range R_c (paper Sec. 2.2.2, Eq. 4-10).
//!
//! Powers are handled in milliwatts internally; the public parameters are in dB/dBm.
//! Eq. 10 is used in its consistent form (ALGORITHM.md item 1): the SINR threshold
//! multiplies the whole noise-plus-interference term,
//! `R_c = lambda/(4 pi) * (G_i G_j P_i / (L_m SINR_th (sigma^2 + P_iK)))^(1/alpha)`.

use crate::geo::Ne;
use crate::params::ChannelParams;
use serde::{Deserialize, Serialize};

/// Speed of light, m/s.
const C: f64 = 299_792_458.0;

/// A ground interference source (paper Sec. 2): position in the local NED frame (on the
/// ground, down = 0) and transmit power P_k.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interferer {
    /// Horizontal position, local NED (north, east), metres.
    pub pos: Ne,
    /// Transmit power P_k, dBm.
    pub power_dbm: f64,
}

/// dBm to mW.
#[inline]
pub fn dbm_to_mw(dbm: f64) -> f64 {
    10f64.powf(dbm / 10.0)
}

/// mW to dBm.
#[inline]
pub fn mw_to_dbm(mw: f64) -> f64 {
    10.0 * mw.log10()
}

/// Precomputed channel model: build once from [`ChannelParams`], then evaluate cheaply.
#[derive(Debug, Clone)]
pub struct Channel {
    /// Wavelength lambda, metres.
    pub lambda: f64,
    /// beta_0 = (lambda / 4 pi)^2, path gain at 1 m (Eq. 5).
    beta0: f64,
    /// G_i G_j P_i / L_m of a UAV transmitter, mW (Eq. 4).
    uav_eirp_mw: f64,
    /// sigma^2, mW.
    noise_mw: f64,
    /// SINR_th, linear.
    sinr_th: f64,
    alpha_uav: f64,
    alpha_ground: f64,
    los_a: f64,
    los_b: f64,
    kappa: f64,
    /// Precomputed `lambda / 4 pi * (eirp / sinr_th)^(1/alpha_uav)`, so that
    /// `R_c = rc_coeff * (sigma^2 + I)^(-1/alpha_uav)`.
    rc_coeff: f64,
}

impl Channel {
    /// Builds the model from validated parameters.
    pub fn new(p: &ChannelParams) -> Self {
        let lambda = C / p.carrier_hz;
        let k = lambda / (4.0 * std::f64::consts::PI);
        let uav_eirp_mw = dbm_to_mw(p.uav_power_dbm + p.tx_gain_dbi + p.rx_gain_dbi - p.loss_db);
        let sinr_th = 10f64.powf(p.sinr_threshold_db / 10.0);
        Self {
            lambda,
            beta0: k * k,
            uav_eirp_mw,
            noise_mw: dbm_to_mw(p.noise_dbm),
            sinr_th,
            alpha_uav: p.alpha_uav,
            alpha_ground: p.alpha_ground,
            los_a: p.los_a,
            los_b: p.los_b,
            kappa: p.nlos_kappa,
            rc_coeff: k * (uav_eirp_mw / sinr_th).powf(1.0 / p.alpha_uav),
        }
    }

    /// Eq. 4: power received from a UAV transmitter at distance `d` metres, mW.
    pub fn uav_rx_power_mw(&self, d: f64) -> f64 {
        let g = (self.lambda / (4.0 * std::f64::consts::PI * d.max(1e-3))).powf(self.alpha_uav);
        g * self.uav_eirp_mw
    }

    /// Eq. 6: line-of-sight probability at elevation angle `theta_deg` (degrees).
    #[inline]
    pub fn los_probability(&self, theta_deg: f64) -> f64 {
        1.0 / (1.0 + self.los_a * (-self.los_b * (theta_deg - self.los_a)).exp())
    }

    /// Eq. 5 with Eq. 7: mean interference power from one ground source at a UAV flying at
    /// `altitude` metres above it, horizontal offset `dh` metres, mW.
    #[inline]
    pub fn interference_mw(&self, horizontal_m: f64, altitude: f64, power_mw: f64) -> f64 {
        let d2 = horizontal_m * horizontal_m + altitude * altitude;
        let d = d2.sqrt().max(1.0);
        // Eq. 7: theta = arcsin(H / d), in degrees for Eq. 6.
        let theta = (altitude / d).clamp(-1.0, 1.0).asin().to_degrees();
        let p_los = self.los_probability(theta);
        let path = if self.alpha_ground == 2.0 {
            1.0 / d2.max(1.0)
        } else {
            d.powf(-self.alpha_ground)
        };
        // Eq. 5 (with Eq. 8: P_NLoS = 1 - P_LoS).
        power_mw * self.beta0 * path * (p_los + (1.0 - p_los) * self.kappa)
    }

    /// Eq. 9: total interference P_iK at position `p`, altitude `altitude`, mW.
    pub fn total_interference_mw(&self, p: Ne, altitude: f64, sources: &[InterfererMw]) -> f64 {
        sources
            .iter()
            .map(|s| self.interference_mw((p - s.pos).norm(), altitude, s.power_mw))
            .sum()
    }

    /// Eq. 10 (consistent form): communication range R_c for a receiver that sees
    /// interference `interference_mw`, metres.
    #[inline]
    pub fn comm_range_for(&self, interference_mw: f64) -> f64 {
        let n = self.noise_mw + interference_mw.max(0.0);
        if self.alpha_uav == 2.0 {
            self.rc_coeff / n.sqrt()
        } else {
            self.rc_coeff * n.powf(-1.0 / self.alpha_uav)
        }
    }

    /// R_c (Eq. 10) of a UAV at `p`, `altitude` metres above the ground sources, metres.
    pub fn comm_range(&self, p: Ne, altitude: f64, sources: &[InterfererMw]) -> f64 {
        self.comm_range_for(self.total_interference_mw(p, altitude, sources))
    }

    /// SINR of a UAV-UAV frame over `d` metres at a receiver that sees `interference_mw`,
    /// in dB (the radio model of the simulator uses it).
    pub fn sinr_db(&self, d: f64, interference_mw: f64) -> f64 {
        mw_to_dbm(self.uav_rx_power_mw(d)) - mw_to_dbm(self.noise_mw + interference_mw)
    }

    /// The noise power sigma^2, mW.
    pub fn noise_mw(&self) -> f64 {
        self.noise_mw
    }

    /// SINR_th, dB.
    pub fn sinr_threshold_db(&self) -> f64 {
        10.0 * self.sinr_th.log10()
    }

    /// Gradient of the total interference (Eq. 9) with respect to horizontal position,
    /// mW/m, by central differences over +-1 m. Used to fly away from interference.
    pub fn interference_gradient(&self, p: Ne, altitude: f64, sources: &[InterfererMw]) -> Ne {
        let h = 1.0;
        let f = |q: Ne| self.total_interference_mw(q, altitude, sources);
        let dx = Ne::new(h, 0.0);
        let dy = Ne::new(0.0, h);
        Ne::new(
            (f(p + dx) - f(p - dx)) / (2.0 * h),
            (f(p + dy) - f(p - dy)) / (2.0 * h),
        )
    }
}

/// An interferer with its power already in mW (hot-path form of [`Interferer`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InterfererMw {
    /// Horizontal position, local NED, metres.
    pub pos: Ne,
    /// P_k, mW.
    pub power_mw: f64,
}

impl From<&Interferer> for InterfererMw {
    fn from(i: &Interferer) -> Self {
        Self {
            pos: i.pos,
            power_mw: dbm_to_mw(i.power_dbm),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::ne;

    fn ch() -> Channel {
        Channel::new(&ChannelParams::default())
    }

    fn src(dbm: f64) -> Vec<InterfererMw> {
        vec![InterfererMw::from(&Interferer {
            pos: ne(0.0, 0.0),
            power_dbm: dbm,
        })]
    }

    #[test]
    fn wavelength_at_2_4_ghz() {
        assert!((ch().lambda - 0.1249).abs() < 1e-3);
    }

    #[test]
    fn eq6_los_probability_by_hand() {
        // 1 / (1 + 9.61 exp(-0.16 (90 - 9.61))) = 1 / (1 + 9.61 * 2.62e-6)
        let p = ch().los_probability(90.0);
        assert!((p - 0.999_974_8).abs() < 1e-6, "{p}");
        // At theta = a the exponent is 0: 1 / (1 + a)
        let p = ch().los_probability(9.61);
        assert!((p - 1.0 / 10.61).abs() < 1e-12);
    }

    #[test]
    fn eq4_free_space_by_hand() {
        // 36 dBm over 100 m at lambda = 0.12491: (lambda/(4 pi 100))^2 * 3981 mW
        let c = ch();
        let want = (c.lambda / (4.0 * std::f64::consts::PI * 100.0)).powi(2) * 3981.07;
        assert!((c.uav_rx_power_mw(100.0) / want - 1.0).abs() < 1e-4);
    }

    #[test]
    fn eq10_no_interference_is_about_19_8_km() {
        // sqrt(3981 mW / (1e-10 mW * 10)) * lambda / 4 pi
        let r = ch().comm_range(ne(0.0, 0.0), 100.0, &[]);
        assert!((r - 19_850.0).abs() < 100.0, "{r}");
    }

    #[test]
    fn eq10_matches_the_worked_calibration_table() {
        // ALGORITHM.md's table (H = 100 m, alpha = 2, 2.4 GHz, -100 dBm, 10 dB).
        let c = ch();
        for &(dist, dbm, want) in &[
            (50.0, 36.0, 35.0),
            (100.0, 36.0, 45.0),
            (200.0, 36.0, 85.0),
            (400.0, 36.0, 224.0),
            (100.0, 23.0, 202.0),
            (800.0, 23.0, 2253.0),
            (50.0, 10.0, 705.0),
            (400.0, 10.0, 4356.0),
        ] {
            let r = c.comm_range(ne(dist, 0.0), 100.0, &src(dbm));
            assert!(
                (r / want - 1.0).abs() < 0.03,
                "{dist} m, {dbm} dBm: {r:.1} vs {want}"
            );
        }
    }

    #[test]
    fn comm_range_shrinks_toward_the_source_and_with_power() {
        let c = ch();
        let near = c.comm_range(ne(50.0, 0.0), 100.0, &src(36.0));
        let far = c.comm_range(ne(300.0, 0.0), 100.0, &src(36.0));
        let weak = c.comm_range(ne(50.0, 0.0), 100.0, &src(23.0));
        assert!(near < far && near < weak);
    }

    #[test]
    fn interference_gradient_points_at_the_source() {
        let c = ch();
        let g = c.interference_gradient(ne(200.0, 100.0), 100.0, &src(36.0));
        // Interference grows toward the source at the origin: the gradient points back.
        assert!(g.x < 0.0 && g.y < 0.0);
        assert!((g.y / g.x - 0.5).abs() < 0.01);
    }

    #[test]
    fn sinr_at_comm_range_equals_threshold() {
        let c = ch();
        let s = src(36.0);
        let i = c.total_interference_mw(ne(100.0, 0.0), 100.0, &s);
        let r = c.comm_range_for(i);
        assert!((c.sinr_db(r, i) - 10.0).abs() < 1e-6);
    }
}
