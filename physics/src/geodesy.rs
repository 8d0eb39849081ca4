//! Where the local frame is on Earth (a mission's `[origin]`), and the map from local ENU
//! metres to latitude, longitude and altitude for a ground station's map (GLOBAL_POSITION_INT,
//! HOME_POSITION).
//!
//! The map is flat-earth: the WGS-84 radii of curvature at the origin's latitude turn north and
//! east metres into degrees, up is added to the altitude. A formation flies within a few hundred
//! metres of its origin, where this is exact to millimetres horizontally; the altitude ignores
//! the Earth's curvature, `d² / 2R`, 8 mm at 320 m and 8 cm at 1 km. Pure functions.

use nalgebra::Vector3;

/// WGS-84 semi-major axis, m.
const WGS84_A_M: f64 = 6_378_137.0;
/// WGS-84 flattening.
const WGS84_F: f64 = 1.0 / 298.257_223_563;
/// Largest |latitude| of an origin: the east-west scale `1 / cos φ` grows without bound at the
/// poles, where a flat map of longitude is meaningless.
pub const MAX_ABS_LATITUDE_DEG: f64 = 85.0;

/// The geodetic position of the local frame's origin (ENU `(0, 0, 0)`, on the ground).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeodeticOrigin {
    /// Latitude, degrees north, |φ| ≤ 85.
    pub lat_deg: f64,
    /// Longitude, degrees east, [-180, 180].
    pub lon_deg: f64,
    /// Altitude of the ground at the origin above mean sea level, m.
    pub alt_m: f64,
}

impl Default for GeodeticOrigin {
    /// PX4's SITL home (`PX4_HOME_LAT/LON/ALT`, Zürich): an arbitrary place, chosen because
    /// ground stations users know it from PX4's own simulator.
    fn default() -> Self {
        Self { lat_deg: 47.397_742, lon_deg: 8.545_594, alt_m: 488.0 }
    }
}

/// An origin that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("origin {field} = {value}: {allowed}")]
pub struct OriginError {
    /// `lat_deg`, `lon_deg` or `alt_m`.
    pub field: &'static str,
    /// The value given.
    pub value: f64,
    /// What is allowed.
    pub allowed: &'static str,
}

/// A point in geodetic coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geodetic {
    /// Latitude, degrees north.
    pub lat_deg: f64,
    /// Longitude, degrees east, wrapped into [-180, 180).
    pub lon_deg: f64,
    /// Altitude above mean sea level, m.
    pub alt_m: f64,
}

impl GeodeticOrigin {
    /// Checks the ranges: |lat| ≤ 85°, |lon| ≤ 180°, altitude between the Dead Sea shore and
    /// the stratosphere (-500 m to 20 km).
    pub fn validate(&self) -> Result<(), OriginError> {
        let check = |field, value: f64, ok: bool, allowed| {
            if value.is_finite() && ok {
                Ok(())
            } else {
                Err(OriginError { field, value, allowed })
            }
        };
        check(
            "lat_deg",
            self.lat_deg,
            self.lat_deg.abs() <= MAX_ABS_LATITUDE_DEG,
            "degrees north within [-85, 85] (the flat-earth map fails at the poles)",
        )?;
        check("lon_deg", self.lon_deg, self.lon_deg.abs() <= 180.0, "degrees east within [-180, 180]")?;
        check("alt_m", self.alt_m, (-500.0..=20_000.0).contains(&self.alt_m), "metres above sea level, -500 to 20000")
    }

    /// Meridian and prime-vertical radii of curvature at the origin's latitude, m.
    fn radii_m(&self) -> (f64, f64) {
        let e2 = WGS84_F * (2.0 - WGS84_F);
        let s = self.lat_deg.to_radians().sin();
        let w = (1.0 - e2 * s * s).sqrt();
        (WGS84_A_M * (1.0 - e2) / (w * w * w), WGS84_A_M / w)
    }

    /// The geodetic position of a local ENU point (flat-earth, see the module documentation).
    pub fn to_geodetic(&self, enu_m: &Vector3<f64>) -> Geodetic {
        let (meridian_m, normal_m) = self.radii_m();
        let lat_deg = self.lat_deg + (enu_m.y / meridian_m).to_degrees();
        let lon_deg = self.lon_deg + (enu_m.x / (normal_m * self.lat_deg.to_radians().cos())).to_degrees();
        // Within a few km of |lon| ≤ 180 one turn brings it back (and leaves it exact otherwise).
        let lon_deg = if lon_deg >= 180.0 {
            lon_deg - 360.0
        } else if lon_deg < -180.0 {
            lon_deg + 360.0
        } else {
            lon_deg
        };
        Geodetic { lat_deg, lon_deg, alt_m: self.alt_m + enu_m.z }
    }
}

impl Geodetic {
    /// Latitude and longitude in MAVLink's 1e-7 degrees.
    pub fn lat_lon_e7(&self) -> (i32, i32) {
        let e7 = |deg: f64| (deg * 1e7).round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32;
        (e7(self.lat_deg), e7(self.lon_deg))
    }

    /// Altitude in MAVLink's millimetres.
    pub fn alt_mm(&self) -> i32 {
        millimetres(self.alt_m)
    }
}

/// Metres in MAVLink's `i32` millimetres, saturating.
pub fn millimetres(m: f64) -> i32 {
    (m * 1000.0).round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_origin_maps_to_itself_and_metres_to_the_known_degree_lengths() {
        let origin = GeodeticOrigin::default();
        let at_origin = origin.to_geodetic(&Vector3::zeros());
        assert_eq!((at_origin.lat_deg, at_origin.lon_deg, at_origin.alt_m), (47.397_742, 8.545_594, 488.0));
        // At 47.4° N a degree of latitude is 111 179 m and one of longitude 75 490 m (WGS-84;
        // tables give 111 132 m and 78 847 m at 45°, 111 229 m and 71 696 m at 50°).
        let north = origin.to_geodetic(&Vector3::new(0.0, 111_179.0, 0.0));
        assert!((north.lat_deg - origin.lat_deg - 1.0).abs() < 1e-5, "{}", north.lat_deg);
        let east = origin.to_geodetic(&Vector3::new(75_490.0, 0.0, 10.0));
        assert!((east.lon_deg - origin.lon_deg - 1.0).abs() < 1e-5, "{}", east.lon_deg);
        assert_eq!(east.alt_m, 498.0);
        // 1 m east in 1e-7 degrees: 1e7 / 75 490 m ≈ 132 units.
        let (_, lon_e7) = origin.to_geodetic(&Vector3::new(1.0, 0.0, 0.0)).lat_lon_e7();
        assert_eq!(lon_e7 - 85_455_940, 132);
    }

    #[test]
    fn longitude_wraps_at_the_antimeridian_and_bad_origins_are_named() {
        let origin = GeodeticOrigin { lat_deg: 0.0, lon_deg: 179.9999, alt_m: 0.0 };
        let across = origin.to_geodetic(&Vector3::new(100.0, 0.0, 0.0));
        assert!(across.lon_deg < -179.99, "{}", across.lon_deg);
        assert!(GeodeticOrigin::default().validate().is_ok());
        let polar = GeodeticOrigin { lat_deg: 89.0, ..GeodeticOrigin::default() };
        assert_eq!(polar.validate().unwrap_err().field, "lat_deg");
        let nan = GeodeticOrigin { alt_m: f64::NAN, ..GeodeticOrigin::default() };
        assert_eq!(nan.validate().unwrap_err().field, "alt_m");
        let far = GeodeticOrigin { lon_deg: 181.0, ..GeodeticOrigin::default() };
        assert_eq!(far.validate().unwrap_err().field, "lon_deg");
    }
}
