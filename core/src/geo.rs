//! Frames and geodesy: the one place where positions change frame.
//!
//! The formation works in one shared local frame, **NED around the mission origin**
//! (north, east in metres; down is not used by the planar law, altitude is held at H).
//! [`Ne`] is that frame's horizontal vector. Geodetic conversion goes through WGS-84 ECEF
//! with the `map_3d` crate.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// A horizontal vector in the mission's local NED frame: `x` = north (m), `y` = east (m).
/// Velocities use the same type in m/s, accelerations in m/s^2.
pub type Ne = Vector2<f64>;

/// Builds an [`Ne`] from north and east components.
#[inline]
pub fn ne(north: f64, east: f64) -> Ne {
    Ne::new(north, east)
}

/// Rotates `v` by +90 degrees in the NE plane (north -> east): the right-hand normal of a
/// heading.
#[inline]
pub fn rot90(v: Ne) -> Ne {
    Ne::new(-v.y, v.x)
}

/// 2D cross product `a x b` (z component), positive when `b` is clockwise from `a` seen from
/// above in NE (north -> east).
#[inline]
pub fn cross(a: Ne, b: Ne) -> f64 {
    a.x * b.y - a.y * b.x
}

/// Geodetic origin of the mission's local NED frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeoOrigin {
    /// Latitude, degrees (WGS-84), in [-90, 90].
    pub lat_deg: f64,
    /// Longitude, degrees (WGS-84), in [-180, 180].
    pub lon_deg: f64,
    /// Altitude of the origin, metres above mean sea level (AMSL).
    pub alt_m: f64,
}

impl Default for GeoOrigin {
    /// PX4 SITL's default home (Zurich), a place every PX4 user recognises.
    fn default() -> Self {
        Self {
            lat_deg: 47.397_742,
            lon_deg: 8.545_594,
            alt_m: 488.0,
        }
    }
}

impl GeoOrigin {
    /// True when latitude and longitude are finite and in range.
    pub fn is_valid(&self) -> bool {
        self.lat_deg.is_finite()
            && self.lon_deg.is_finite()
            && self.alt_m.is_finite()
            && (-90.0..=90.0).contains(&self.lat_deg)
            && (-180.0..=180.0).contains(&self.lon_deg)
    }

    /// Geodetic (degrees, metres AMSL) to local NED metres.
    pub fn to_ned(&self, lat_deg: f64, lon_deg: f64, alt_m: f64) -> [f64; 3] {
        let (n, e, d) = map_3d::geodetic2ned(
            lat_deg.to_radians(),
            lon_deg.to_radians(),
            alt_m,
            self.lat_deg.to_radians(),
            self.lon_deg.to_radians(),
            self.alt_m,
            map_3d::Ellipsoid::WGS84,
        );
        [n, e, d]
    }

    /// Local NED metres to geodetic: (lat degrees, lon degrees, alt metres AMSL).
    pub fn to_geodetic(&self, ned: [f64; 3]) -> (f64, f64, f64) {
        let (lat, lon, alt) = map_3d::ned2geodetic(
            ned[0],
            ned[1],
            ned[2],
            self.lat_deg.to_radians(),
            self.lon_deg.to_radians(),
            self.alt_m,
            map_3d::Ellipsoid::WGS84,
        );
        (lat.to_degrees(), lon.to_degrees(), alt)
    }

    /// MAVLink `GLOBAL_POSITION_INT` encoding (lat/lon in degE7, alt in mm) to local NED.
    pub fn from_mavlink_int(&self, lat_e7: i32, lon_e7: i32, alt_mm: i32) -> [f64; 3] {
        self.to_ned(
            f64::from(lat_e7) * 1e-7,
            f64::from(lon_e7) * 1e-7,
            f64::from(alt_mm) * 1e-3,
        )
    }

    /// Local NED to `GLOBAL_POSITION_INT` encoding (lat/lon degE7, alt mm), rounded.
    pub fn to_mavlink_int(&self, ned: [f64; 3]) -> (i32, i32, i32) {
        let (lat, lon, alt) = self.to_geodetic(ned);
        (
            (lat * 1e7).round() as i32,
            (lon * 1e7).round() as i32,
            (alt * 1e3).round() as i32,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ned_round_trip_through_mavlink_ints_is_centimetre_exact() {
        // Given the default origin and points up to 5 km away
        let o = GeoOrigin::default();
        for &(n, e, d) in &[
            (0.0, 0.0, -100.0),
            (1500.0, -800.0, -100.0),
            (-5000.0, 5000.0, 0.0),
        ] {
            // When they go through the degE7 / mm encoding and back
            let (lat, lon, alt) = o.to_mavlink_int([n, e, d]);
            let back = o.from_mavlink_int(lat, lon, alt);
            // Then the error is below the encoding's resolution (1e-7 deg ~ 1.1 cm)
            assert!((back[0] - n).abs() < 0.012, "north {n} -> {}", back[0]);
            assert!((back[1] - e).abs() < 0.012, "east {e} -> {}", back[1]);
            assert!((back[2] - d).abs() < 0.002, "down {d} -> {}", back[2]);
        }
    }

    #[test]
    fn one_degree_of_latitude_is_about_111_km_north() {
        let o = GeoOrigin::default();
        let p = o.to_ned(o.lat_deg + 0.01, o.lon_deg, o.alt_m);
        assert!((p[0] - 1112.0).abs() < 5.0, "{p:?}");
        assert!(p[1].abs() < 0.01);
    }
}
