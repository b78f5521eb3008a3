//! JSON Schemas (draft 2020-12) of the files a client sends: `map.json`,
//! `camera.json`, OpenCV's calibration in its JSON form, and a detection
//! record. They describe each file's structure exactly; the rules between
//! fields (a marker's type must be one of the map's, its ID within that
//! type's grid) stay with the parsers, which name the place they break.
//! The server's OpenAPI document embeds them; `retroloc-tests` checks every
//! built-in scene's files against them.

/// `map.json` (FORMATS.md §4).
pub const MAP: &str = include_str!("../schemas/map.schema.json");
/// `camera.json` (FORMATS.md §3).
pub const CAMERA: &str = include_str!("../schemas/camera.schema.json");
/// An OpenCV calibration file in its JSON form (FORMATS.md §3.2).
pub const OPENCV_CALIBRATION: &str = include_str!("../schemas/opencv-calibration.schema.json");
/// One detection record (FORMATS.md §8).
pub const DETECTION: &str = include_str!("../schemas/detection.schema.json");

/// Every schema with its title (the name it has among the OpenAPI
/// document's components).
pub const ALL: [(&str, &str); 4] = [
    ("MapFile", MAP),
    ("CameraFile", CAMERA),
    ("OpenCvCalibration", OPENCV_CALIBRATION),
    ("DetectionRecord", DETECTION),
];

#[cfg(test)]
mod tests {
    #[test]
    fn each_schema_is_json_titled_as_listed() {
        for (title, text) in super::ALL {
            let v: serde_json::Value = serde_json::from_str(text).expect(title);
            assert_eq!(v["title"], title);
            assert_eq!(v["$schema"], "https://json-schema.org/draft/2020-12/schema");
        }
    }
}
