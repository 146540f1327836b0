//! Parameters of the law: Table 1 of the paper, and every value the paper leaves open.
//!
//! Every field carries its unit, its default and its valid range. Defaults are Table 1
//! where Table 1 gives a value; the rest are the decisions recorded in `docs/algorithm.md`.
//! [`LawParams::validate`] checks ranges once, at start-up.

use serde::{Deserialize, Serialize};

/// Parameters of the radio channel (Eq. 4-10).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChannelParams {
    /// Carrier frequency, Hz. Default 2.4e9 (so lambda = 0.125 m). Range (1e8, 1e11].
    pub carrier_hz: f64,
    /// UAV transmit power P_uav, dBm (Table 1: 36). Range [-30, 60].
    pub uav_power_dbm: f64,
    /// Path-loss exponent alpha of the UAV-UAV link (Eq. 4, 10). Default 2 (free space,
    /// air-to-air line of sight). Range [1.5, 6].
    pub alpha_uav: f64,
    /// Path-loss exponent alpha of the ground-interferer-to-UAV link (Eq. 5). Default 2.
    /// Range [1.5, 6].
    pub alpha_ground: f64,
    /// Transmit antenna gain G_i, dBi. Default 0. Range [-20, 30].
    pub tx_gain_dbi: f64,
    /// Receive antenna gain G_j, dBi. Default 0. Range [-20, 30].
    pub rx_gain_dbi: f64,
    /// System loss factor L_m, dB (>= 0). Default 0.
    pub loss_db: f64,
    /// Noise power sigma^2, dBm. Default -100. Range [-140, -40].
    pub noise_dbm: f64,
    /// SINR threshold SINR_th, dB. Default 10. Range [-10, 40].
    pub sinr_threshold_db: f64,
    /// LoS-probability parameter a (Eq. 6), urban (Al-Hourani et al. 2014). Default 9.61.
    pub los_a: f64,
    /// LoS-probability parameter b (Eq. 6), per degree of elevation. Default 0.16.
    pub los_b: f64,
    /// NLoS additional attenuation factor kappa (Eq. 5), linear, in (0, 1]. Default 0.2.
    pub nlos_kappa: f64,
}

impl Default for ChannelParams {
    fn default() -> Self {
        Self {
            carrier_hz: 2.4e9,
            uav_power_dbm: 36.0,
            alpha_uav: 2.0,
            alpha_ground: 2.0,
            tx_gain_dbi: 0.0,
            rx_gain_dbi: 0.0,
            loss_db: 0.0,
            noise_dbm: -100.0,
            sinr_threshold_db: 10.0,
            los_a: 9.61,
            los_b: 0.16,
            nlos_kappa: 0.2,
        }
    }
}

/// Gains and limits of the formation law (Eq. 3, 12-20) and of the parts the paper leaves
/// open (adaptive scaling, the virtual leader, the safety layer).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LawParams {
    /// v_max (Eq. 3), m/s. Table 1: 30. Range (0, 100].
    pub v_max: f64,
    /// a_max (Eq. 3), m/s^2. Table 1: 30. Range (0, 100].
    pub a_max: f64,
    /// Cap on the commanded formation acceleration, m/s^2 (<= a_max). Default 4: keeps the
    /// velocity reference smooth enough for a multicopter to follow.
    pub a_formation: f64,
    /// k_att, attraction gain of Eq. 14, 1/s^2. Table 1: 0.1.
    pub k_att: f64,
    /// k_rep, repulsion gain of Eq. 15, m^4/s^2. Table 1: 1500.
    pub k_rep: f64,
    /// k_rep^v, speed-steering gain of Eq. 16, m/s. Table 1: 100.
    pub k_rep_v: f64,
    /// l_o, radius of influence of obstacles (Eq. 13, 15, 16), metres from the edge.
    /// Table 1: 100.
    pub l_o: f64,
    /// l_min, safe radius of a UAV (Eq. 11), metres. Table 1: 10.
    pub l_min: f64,
    /// c1, consensus stiffness of Eq. 18, 1/s^2. Default 0.2.
    pub c1: f64,
    /// c2, consensus damping of Eq. 18, 1/s. Default 0.5.
    pub c2: f64,
    /// c3, leader-tracking stiffness of Eq. 19, 1/s^2. Default 0.3.
    pub c3: f64,
    /// c4, leader-tracking damping of Eq. 19, 1/s. Default 0.8.
    pub c4: f64,
    /// m_i, UAV mass of Eq. 20, kg. Default 1: forces are then specific (m/s^2).
    pub mass_kg: f64,
    /// Cruise speed of the virtual leader, m/s. Default 10.
    pub cruise_speed: f64,
    /// Formation lag (largest distance of a UAV from its slot) at which the leader starts
    /// to slow, metres. Default 15.
    pub lag_slow_m: f64,
    /// Formation lag at which the leader stops, metres. Default 60.
    pub lag_stop_m: f64,
    /// Largest slot acceleration the leader's speed allows in the formation's turns, m/s^2:
    /// the leader slows ahead of a turn so that every slot's v^2 kappa (1 + kappa r) stays
    /// within it (docs/algorithm.md §3.13). Default 1.
    pub turn_accel: f64,
    /// Stretch of a designed link, its length over min(R_c,a, R_c,b), at which the leader
    /// starts to slow; it stops at a stretch of 1, where the link is lost. Default 0.7.
    /// Range (0, 1).
    pub stretch_slow: f64,
    /// Margin on R_c for adaptive scaling: the longest designed link is kept under
    /// `scale_margin * min R_c`. Default 0.8. Range (0, 1].
    pub scale_margin: f64,
    /// How far ahead the scaling evaluates R_c along the leader's path, seconds. Default 12.
    pub lookahead_s: f64,
    /// Fastest rate at which the longest designed link may shrink, m/s. Default 12.
    pub shrink_rate: f64,
    /// Fastest rate at which the longest designed link may grow back, m/s. Default 3.
    pub grow_rate: f64,
    /// Extra clearance the safety layer keeps beyond l_min, metres. Default 4.
    pub safety_margin_m: f64,
    /// Deceleration the safety layer assumes the vehicle can brake with, m/s^2. Default 8.
    pub safety_brake: f64,
    /// Velocity response lag the safety layer allows for, seconds. Default 0.4.
    pub safety_lag_s: f64,
    /// Farthest the safety layer may push the vehicle off its slot while keeping clear of
    /// other UAVs; beyond it the vehicle holds and alarms (`crate::push`), metres.
    /// Default 100.
    pub safety_push_max_m: f64,
    /// Largest difference kept between the velocity reference and the measured velocity,
    /// m/s (anti-windup of item 9). Default 4.
    pub windup_limit: f64,
}

impl Default for LawParams {
    fn default() -> Self {
        Self {
            v_max: 30.0,
            a_max: 30.0,
            a_formation: 4.0,
            k_att: 0.1,
            k_rep: 1500.0,
            k_rep_v: 100.0,
            l_o: 100.0,
            l_min: 10.0,
            c1: 0.2,
            c2: 0.5,
            c3: 0.3,
            c4: 0.8,
            mass_kg: 1.0,
            cruise_speed: 10.0,
            lag_slow_m: 15.0,
            lag_stop_m: 60.0,
            turn_accel: 1.0,
            stretch_slow: 0.7,
            scale_margin: 0.8,
            lookahead_s: 12.0,
            shrink_rate: 12.0,
            grow_rate: 3.0,
            safety_margin_m: 4.0,
            safety_brake: 8.0,
            safety_lag_s: 0.4,
            safety_push_max_m: 100.0,
            windup_limit: 4.0,
        }
    }
}

/// A parameter outside its valid range: the key and the reason.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key}: {reason}")]
pub struct ParamError {
    /// Dotted key of the offending parameter, e.g. `law.v_max`.
    pub key: String,
    /// Why the value is refused, with the valid range.
    pub reason: String,
}

fn check(key: &str, v: f64, lo: f64, hi: f64, incl_lo: bool) -> Result<(), ParamError> {
    let ok_lo = if incl_lo { v >= lo } else { v > lo };
    if v.is_finite() && ok_lo && v <= hi {
        Ok(())
    } else {
        let l = if incl_lo { '[' } else { '(' };
        Err(ParamError {
            key: key.to_string(),
            reason: format!("{v} is outside the valid range {l}{lo}, {hi}]"),
        })
    }
}

impl ChannelParams {
    /// Checks every value against its documented range.
    pub fn validate(&self, prefix: &str) -> Result<(), ParamError> {
        let k = |s: &str| format!("{prefix}{s}");
        check(&k("carrier_hz"), self.carrier_hz, 1e8, 1e11, false)?;
        check(&k("uav_power_dbm"), self.uav_power_dbm, -30.0, 60.0, true)?;
        check(&k("alpha_uav"), self.alpha_uav, 1.5, 6.0, true)?;
        check(&k("alpha_ground"), self.alpha_ground, 1.5, 6.0, true)?;
        check(&k("tx_gain_dbi"), self.tx_gain_dbi, -20.0, 30.0, true)?;
        check(&k("rx_gain_dbi"), self.rx_gain_dbi, -20.0, 30.0, true)?;
        check(&k("loss_db"), self.loss_db, 0.0, 60.0, true)?;
        check(&k("noise_dbm"), self.noise_dbm, -140.0, -40.0, true)?;
        check(
            &k("sinr_threshold_db"),
            self.sinr_threshold_db,
            -10.0,
            40.0,
            true,
        )?;
        check(&k("los_a"), self.los_a, 0.0, 100.0, false)?;
        check(&k("los_b"), self.los_b, 0.0, 10.0, false)?;
        check(&k("nlos_kappa"), self.nlos_kappa, 0.0, 1.0, false)?;
        Ok(())
    }
}

impl LawParams {
    /// Checks every value against its documented range.
    pub fn validate(&self, prefix: &str) -> Result<(), ParamError> {
        let k = |s: &str| format!("{prefix}{s}");
        check(&k("v_max"), self.v_max, 0.0, 100.0, false)?;
        check(&k("a_max"), self.a_max, 0.0, 100.0, false)?;
        check(&k("a_formation"), self.a_formation, 0.0, self.a_max, false)?;
        check(&k("k_att"), self.k_att, 0.0, 100.0, true)?;
        check(&k("k_rep"), self.k_rep, 0.0, 1e7, true)?;
        check(&k("k_rep_v"), self.k_rep_v, 0.0, 1e5, true)?;
        check(&k("l_o"), self.l_o, 0.0, 1e4, false)?;
        check(&k("l_min"), self.l_min, 0.0, 1e3, false)?;
        for (n, v) in [
            ("c1", self.c1),
            ("c2", self.c2),
            ("c3", self.c3),
            ("c4", self.c4),
        ] {
            check(&k(n), v, 0.0, 100.0, true)?;
        }
        check(&k("mass_kg"), self.mass_kg, 0.0, 1e4, false)?;
        check(
            &k("cruise_speed"),
            self.cruise_speed,
            0.0,
            self.v_max,
            false,
        )?;
        check(&k("lag_slow_m"), self.lag_slow_m, 0.0, 1e4, false)?;
        check(
            &k("lag_stop_m"),
            self.lag_stop_m,
            self.lag_slow_m,
            1e4,
            false,
        )?;
        check(&k("turn_accel"), self.turn_accel, 0.0, 100.0, false)?;
        check(&k("stretch_slow"), self.stretch_slow, 0.0, 0.999, false)?;
        check(&k("scale_margin"), self.scale_margin, 0.0, 1.0, false)?;
        check(&k("lookahead_s"), self.lookahead_s, 0.0, 120.0, true)?;
        check(&k("shrink_rate"), self.shrink_rate, 0.0, 1e3, false)?;
        check(&k("grow_rate"), self.grow_rate, 0.0, 1e3, false)?;
        check(&k("safety_margin_m"), self.safety_margin_m, 0.0, 1e3, true)?;
        check(
            &k("safety_brake"),
            self.safety_brake,
            0.0,
            self.a_max,
            false,
        )?;
        check(&k("safety_lag_s"), self.safety_lag_s, 0.0, 10.0, true)?;
        check(
            &k("safety_push_max_m"),
            self.safety_push_max_m,
            self.l_min,
            1e5,
            true,
        )?;
        check(&k("windup_limit"), self.windup_limit, 0.0, 100.0, false)?;
        Ok(())
    }

    /// Stand-off distance the safety layer keeps from UAVs and obstacle edges, metres.
    pub fn safe_distance(&self) -> f64 {
        self.l_min + self.safety_margin_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_match_table_1() {
        let l = LawParams::default();
        l.validate("law.").unwrap();
        ChannelParams::default().validate("channel.").unwrap();
        assert_eq!(
            (l.v_max, l.a_max, l.k_att, l.k_rep),
            (30.0, 30.0, 0.1, 1500.0)
        );
        assert_eq!((l.k_rep_v, l.l_o, l.l_min), (100.0, 100.0, 10.0));
        assert_eq!(ChannelParams::default().uav_power_dbm, 36.0);
    }

    #[test]
    fn out_of_range_value_names_the_key() {
        let l = LawParams {
            scale_margin: 1.5,
            ..LawParams::default()
        };
        let e = l.validate("law.").unwrap_err();
        assert_eq!(e.key, "law.scale_margin");
        assert!(e.reason.contains("1.5"), "{e}");
        let nan = LawParams {
            v_max: f64::NAN,
            ..LawParams::default()
        };
        assert_eq!(nan.validate("").unwrap_err().key, "v_max");
    }
}

/// The 1-based line of `key` (dotted, e.g. `rates.control_hz` or `obstacles[2].radius_m`) in
/// the TOML `text`: the line that sets it, or its table header when the key is not written
/// out (a default). None when the table is not in the text either. For error messages.
pub fn locate_key(text: &str, key: &str) -> Option<usize> {
    let parts: Vec<(&str, Option<usize>)> = key
        .split('.')
        .map(|p| match p.split_once('[') {
            Some((n, rest)) => (n, rest.trim_end_matches(']').parse().ok()),
            None => (p, None),
        })
        .collect();
    let ((leaf, _), tables) = parts.split_last()?;
    let header = tables.iter().map(|t| t.0).collect::<Vec<_>>().join(".");
    let index = tables.last().and_then(|t| t.1);
    let mut in_section = tables.is_empty();
    let mut header_line = None;
    let mut seen = 0;
    for (i, line) in text.lines().enumerate() {
        let l = line.split('#').next().unwrap_or("").trim();
        if l.starts_with('[') {
            let name = l.trim_start_matches('[').trim_end_matches(']').trim();
            in_section = false;
            if name == header {
                let this = seen;
                seen += 1;
                if index.is_none_or(|k| k == this) {
                    in_section = true;
                    header_line = Some(i + 1);
                }
            }
            continue;
        }
        if in_section
            && let Some((k, _)) = l.split_once('=')
            && k.trim() == *leaf
        {
            return Some(i + 1);
        }
    }
    header_line
}

#[cfg(test)]
mod locate_tests {
    use super::locate_key;

    #[test]
    fn finds_keys_in_tables_arrays_and_at_top_level() {
        let t = "sysid = 3\n[rates]\n# c\ncontrol_hz = 1000 # too fast\n[[obstacles]]\nnorth_m = 1\n[[obstacles]]\nnorth_m = 2\nradius_m = -1\n[law]\n";
        assert_eq!(locate_key(t, "sysid"), Some(1));
        assert_eq!(locate_key(t, "rates.control_hz"), Some(4));
        assert_eq!(locate_key(t, "obstacles[1].radius_m"), Some(9));
        assert_eq!(locate_key(t, "obstacles[0].north_m"), Some(6));
        // A key left at its default points at its table.
        assert_eq!(locate_key(t, "law.v_max"), Some(10));
        assert_eq!(locate_key(t, "channel.noise_dbm"), None);
    }
}
