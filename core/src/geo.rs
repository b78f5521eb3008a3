//! A building anchored to the Earth: the floor frame's origin at a WGS84
//! latitude, longitude and height, its `x` axis at a bearing from true
//! north, and the floors' common `x`, `y`, `z` (with each floor's
//! elevation) a local east-north-up tangent frame turned by that bearing.
//! [`GeoAnchor::geodetic`] gives a floor point's latitude, longitude and
//! ellipsoidal height (ENU to Earth-centred to geodetic on the WGS84
//! ellipsoid, the conversion PROJ's `topocentric` makes; no kept Rust crate
//! offers a local tangent frame, so it is written out here and checked
//! against PROJ's figures).

/// WGS84 semi-major axis, metres.
const A: f64 = 6_378_137.0;
/// WGS84 flattening.
const F: f64 = 1.0 / 298.257_223_563;

/// Where a building's floor frame sits on the Earth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeoAnchor {
    /// Latitude of the frame's origin, degrees north.
    pub latitude_deg: f64,
    /// Longitude of the frame's origin, degrees east.
    pub longitude_deg: f64,
    /// Ellipsoidal (WGS84) height of the origin, metres; a floor point's is
    /// this plus its floor's elevation plus its `z`, and the Earth's
    /// curvature.
    pub height_m: f64,
    /// Bearing of the frame's `x` axis, degrees clockwise from true north.
    pub bearing_deg: f64,
}

/// A point on the Earth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geodetic {
    /// Degrees north.
    pub latitude_deg: f64,
    /// Degrees east.
    pub longitude_deg: f64,
    /// Ellipsoidal height, metres.
    pub height_m: f64,
}

impl GeoAnchor {
    /// The east and north components of the floor vector `(x, y)`, metres.
    pub fn east_north(&self, x: f64, y: f64) -> (f64, f64) {
        let (s, c) = self.bearing_deg.to_radians().sin_cos();
        // x points at the bearing, y a quarter turn to its left.
        (x * s - y * c, x * c + y * s)
    }

    /// The bearing (degrees clockwise from true north, 0 to 360) of a
    /// floor direction given as radians counter-clockwise from the
    /// floor's `x` axis.
    pub fn bearing_of(&self, floor_angle_rad: f64) -> f64 {
        (self.bearing_deg - floor_angle_rad.to_degrees()).rem_euclid(360.0)
    }

    /// The floor point `(x, y)` at `up_m` above the frame's origin (its
    /// floor's elevation plus its `z`) on the Earth.
    pub fn geodetic(&self, x: f64, y: f64, up_m: f64) -> Geodetic {
        let (east, north) = self.east_north(x, y);
        let (lat, lon) = (
            self.latitude_deg.to_radians(),
            self.longitude_deg.to_radians(),
        );
        let (sl, cl) = lat.sin_cos();
        let (so, co) = lon.sin_cos();
        let [x0, y0, z0] = ecef(lat, lon, self.height_m);
        // The ENU axes in Earth-centred coordinates.
        let e = [-so, co, 0.0];
        let n = [-sl * co, -sl * so, cl];
        let u = [cl * co, cl * so, sl];
        let p = [
            x0 + east * e[0] + north * n[0] + up_m * u[0],
            y0 + east * e[1] + north * n[1] + up_m * u[1],
            z0 + east * e[2] + north * n[2] + up_m * u[2],
        ];
        let (lat, lon, h) = geodetic_of(p);
        Geodetic {
            latitude_deg: lat.to_degrees(),
            longitude_deg: lon.to_degrees(),
            height_m: h,
        }
    }
}

/// Earth-centred, Earth-fixed coordinates of a geodetic point (radians).
fn ecef(lat: f64, lon: f64, h: f64) -> [f64; 3] {
    let e2 = F * (2.0 - F);
    let (sl, cl) = lat.sin_cos();
    let n = A / (1.0 - e2 * sl * sl).sqrt();
    [
        (n + h) * cl * lon.cos(),
        (n + h) * cl * lon.sin(),
        (n * (1.0 - e2) + h) * sl,
    ]
}

/// Latitude, longitude (radians) and height of an Earth-centred point, by
/// fixed-point iteration on the latitude (converged to far below a
/// micrometre near the surface after a few steps).
fn geodetic_of([x, y, z]: [f64; 3]) -> (f64, f64, f64) {
    let e2 = F * (2.0 - F);
    let lon = y.atan2(x);
    let p = x.hypot(y);
    let mut lat = z.atan2(p * (1.0 - e2));
    let mut h = 0.0;
    for _ in 0..8 {
        let sl = lat.sin();
        let n = A / (1.0 - e2 * sl * sl).sqrt();
        h = p / lat.cos() - n;
        lat = z.atan2(p * (1.0 - e2 * n / (n + h)));
    }
    (lat, lon, h)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Floor points `(x, y, up)` and their latitude, longitude and height
    /// as PROJ gives them (pyproj 3.7.2: the pipeline `axisswap order=2,1 |
    /// unitconvert xy_in=deg xy_out=rad | cart ellps=WGS84 | topocentric
    /// ellps=WGS84 lat_0=52.5162746 lon_0=13.3777041 h_0=34`, inverse, on
    /// east = x sin 30° - y cos 30°, north = x cos 30° + y sin 30°).
    const PROJ: [([f64; 3], [f64; 3]); 5] = [
        ([0.0, 0.0, 0.0], [52.516_274_600_0, 13.377_704_100_0, 34.0]),
        ([10.0, 0.0, 1.5], [52.516_352_425_5, 13.377_777_753_5, 35.5]),
        ([0.0, 25.0, 0.0], [52.516_386_931_1, 13.377_385_170_5, 34.0]),
        (
            [120.0, -40.0, 2.7],
            [52.517_028_767_9, 13.379_098_250_1, 36.7013],
        ),
        (
            [-300.0, 450.0, 6.2],
            [52.515_961_533_8, 13.369_753_846_3, 40.2229],
        ),
    ];

    #[test]
    fn floor_points_land_where_proj_puts_them_to_the_millimetre() {
        let anchor = GeoAnchor {
            latitude_deg: 52.516_274_6,
            longitude_deg: 13.377_704_1,
            height_m: 34.0,
            bearing_deg: 30.0,
        };
        // Metres per degree here, to state the errors in metres.
        let m_lat = 111_260.0;
        let m_lon = 67_800.0;
        for ([x, y, up], [lat, lon, h]) in PROJ {
            let g = anchor.geodetic(x, y, up);
            let err_n = (g.latitude_deg - lat) * m_lat;
            let err_e = (g.longitude_deg - lon) * m_lon;
            // PROJ's figures were printed to 0.1 mm in height.
            let err_h = g.height_m - h;
            assert!(
                err_n.abs() < 1e-4 && err_e.abs() < 1e-4 && err_h.abs() < 1.5e-4,
                "({x}, {y}, {up}): {err_e:.2e} m east, {err_n:.2e} m north, {err_h:.2e} m up"
            );
        }
    }

    #[test]
    fn directions_turn_into_bearings() {
        let anchor = GeoAnchor {
            latitude_deg: 0.0,
            longitude_deg: 0.0,
            height_m: 0.0,
            bearing_deg: 30.0,
        };
        assert!((anchor.bearing_of(0.0) - 30.0).abs() < 1e-12, "along x");
        let y = anchor.bearing_of(std::f64::consts::FRAC_PI_2);
        assert!(
            (y - 300.0).abs() < 1e-9,
            "y is a quarter turn left of x: {y}"
        );
        let (e, n) = anchor.east_north(1.0, 0.0);
        assert!((e - 0.5).abs() < 1e-12 && (n - 0.75f64.sqrt()).abs() < 1e-12);
    }
}
