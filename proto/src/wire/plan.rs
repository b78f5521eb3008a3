//! A floor's plan: the image the web map draws under the markers, and where
//! it lies on the floor (docs/PROTOCOL.md, "Floor plans").
//!
//! The image's pixel `(u, v)`, measured from its top-left corner (`v`
//! downwards), lies at the floor point
//! `(x_m, y_m) + R(rotation_deg) · (u · m_per_px, −v · m_per_px)`, with `R`
//! the counter-clockwise rotation in the floor's `x`, `y` ([`PlanPlacement::floor_point`]).

use serde::{Deserialize, Serialize};

/// The kinds of image a plan may be.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum PlanMediaType {
    /// A PNG image.
    #[serde(rename = "image/png")]
    Png,
    /// An SVG drawing (checked to hold no script and no external reference).
    #[serde(rename = "image/svg+xml")]
    Svg,
}

impl PlanMediaType {
    /// The media type's name (`Content-Type`, and the store's column).
    pub fn as_str(self) -> &'static str {
        match self {
            PlanMediaType::Png => "image/png",
            PlanMediaType::Svg => "image/svg+xml",
        }
    }

    /// The media type of a `Content-Type` value (parameters such as
    /// `; charset=utf-8` and the case of the name are ignored).
    pub fn parse(content_type: &str) -> Option<PlanMediaType> {
        let essence = content_type.split(';').next().unwrap_or("").trim();
        if essence.eq_ignore_ascii_case("image/png") {
            Some(PlanMediaType::Png)
        } else if essence.eq_ignore_ascii_case("image/svg+xml") {
            Some(PlanMediaType::Svg)
        } else {
            None
        }
    }
}

/// Where a plan's image lies on its floor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct PlanPlacement {
    /// Metres per image pixel (> 0).
    pub m_per_px: f64,
    /// Floor `x` of the image's top-left corner, metres.
    pub x_m: f64,
    /// Floor `y` of the image's top-left corner, metres.
    pub y_m: f64,
    /// Counter-clockwise angle from the floor's `x` axis to the image's
    /// `u` axis, degrees.
    pub rotation_deg: f64,
}

impl PlanPlacement {
    /// The floor point `[x, y]` (metres) of the image point `(u, v)`
    /// (pixels from the top-left corner, `v` downwards).
    pub fn floor_point(&self, u: f64, v: f64) -> [f64; 2] {
        let (s, c) = self.rotation_deg.to_radians().sin_cos();
        let (a, b) = (u * self.m_per_px, -v * self.m_per_px);
        [self.x_m + c * a - s * b, self.y_m + s * a + c * b]
    }
}

/// A stored plan as listed and as the upload answers: everything but the
/// image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct PlanInfo {
    /// The building.
    pub building: String,
    /// The floor's ID (in the map that was the latest when it was
    /// uploaded).
    pub floor: String,
    /// `image/png` or `image/svg+xml`.
    pub media_type: PlanMediaType,
    /// The image's width, pixels (an SVG's: its `width`, else its
    /// `viewBox` width, in CSS pixels).
    pub width_px: f64,
    /// The image's height, pixels.
    pub height_px: f64,
    /// Metres per image pixel.
    pub m_per_px: f64,
    /// Floor `x` of the image's top-left corner, metres.
    pub x_m: f64,
    /// Floor `y` of the image's top-left corner, metres.
    pub y_m: f64,
    /// Counter-clockwise angle from the floor's `x` axis to the image's
    /// `u` axis, degrees.
    pub rotation_deg: f64,
    /// The image's size, bytes.
    pub size_bytes: u64,
    /// SHA-256 of the image, hex (its `ETag` is this in quotes).
    pub sha256: String,
    /// When it was uploaded, milliseconds since the epoch.
    pub created_ms: u64,
}

impl PlanInfo {
    /// Its placement.
    pub fn placement(&self) -> PlanPlacement {
        PlanPlacement {
            m_per_px: self.m_per_px,
            x_m: self.x_m,
            y_m: self.y_m,
            rotation_deg: self.rotation_deg,
        }
    }

    /// The `ETag` of its image: the SHA-256 in quotes.
    pub fn etag(&self) -> String {
        format!("\"{}\"", self.sha256)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixels_land_where_the_placement_says() {
        let p = PlanPlacement {
            m_per_px: 0.01,
            x_m: 2.0,
            y_m: 10.0,
            rotation_deg: 0.0,
        };
        // The image's y points down: a row lower is a smaller floor y.
        assert_eq!(p.floor_point(0.0, 0.0), [2.0, 10.0]);
        let [x, y] = p.floor_point(100.0, 200.0);
        assert!((x - 3.0).abs() < 1e-12 && (y - 8.0).abs() < 1e-12);
        // A quarter turn counter-clockwise: the image's u runs along +y.
        let q = PlanPlacement {
            rotation_deg: 90.0,
            ..p
        };
        let [x, y] = q.floor_point(100.0, 0.0);
        assert!((x - 2.0).abs() < 1e-12 && (y - 11.0).abs() < 1e-12);
        let [x, y] = q.floor_point(0.0, 100.0);
        assert!((x - 3.0).abs() < 1e-12 && (y - 10.0).abs() < 1e-12);
    }

    #[test]
    fn media_types_parse_from_content_types() {
        assert_eq!(PlanMediaType::parse("image/png"), Some(PlanMediaType::Png));
        assert_eq!(
            PlanMediaType::parse("Image/SVG+XML; charset=utf-8"),
            Some(PlanMediaType::Svg)
        );
        assert_eq!(PlanMediaType::parse("image/jpeg"), None);
        for t in [PlanMediaType::Png, PlanMediaType::Svg] {
            assert_eq!(serde_json::to_value(t).unwrap(), t.as_str());
            assert_eq!(PlanMediaType::parse(t.as_str()), Some(t));
        }
    }
}
