//! `camera.json` (FORMATS.md §3).

use retroloc_core::camera::{CameraModel, Distortion};
use serde::{Deserialize, Serialize};

/// The camera file: image size, intrinsics, OpenCV distortion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraFile {
    /// Image width in pixels.
    #[serde(deserialize_with = "crate::whole::de")]
    pub width: u32,
    /// Image height in pixels.
    #[serde(deserialize_with = "crate::whole::de")]
    pub height: u32,
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point u.
    pub cx: f64,
    /// Principal point v.
    pub cy: f64,
    /// OpenCV `[k1, k2, p1, p2, k3]` (shorter: missing terms 0; absent: none;
    /// 8 terms: the rational model).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dist: Option<Vec<f64>>,
    /// Extension of FORMATS.md §3: the encoding gamma of the camera's 8-bit
    /// output (absent: the detector's default, 2.2; 1.0 for a linear
    /// sensor). Written only when stated, so files of gamma-2.2 cameras
    /// stay as FORMATS.md shows them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gamma: Option<f64>,
}

/// A camera file that parses but cannot describe a camera.
#[derive(Debug, thiserror::Error)]
pub enum CameraFileError {
    /// Not JSON of the camera file's shape.
    #[error("{path}: {message}")]
    Parse {
        /// Where in the document.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// Numbers that describe no camera.
    #[error(transparent)]
    Invalid(#[from] retroloc_core::Error),
}

impl CameraFile {
    /// Parses and validates a camera file.
    pub fn parse(text: &str) -> Result<CameraModel, CameraFileError> {
        let de = &mut serde_json::Deserializer::from_str(text);
        let file: CameraFile =
            serde_path_to_error::deserialize(de).map_err(|e| CameraFileError::Parse {
                path: e.path().to_string(),
                message: e.inner().to_string(),
            })?;
        Ok(file.to_model()?)
    }

    /// The core camera model.
    pub fn to_model(&self) -> retroloc_core::Result<CameraModel> {
        let dist = Distortion::from_opencv(self.dist.as_deref().unwrap_or(&[]))?;
        let model = CameraModel::new(
            self.width,
            self.height,
            [self.fx, self.fy, self.cx, self.cy],
            dist,
        )?;
        match self.gamma {
            Some(g) => model.with_gamma(g),
            None => Ok(model),
        }
    }

    /// The file form of a camera model.
    pub fn from_model(c: &CameraModel) -> Self {
        CameraFile {
            width: c.width,
            height: c.height,
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
            dist: Some(c.dist.to_opencv()),
            gamma: c.gamma,
        }
    }
}

/// Parses a camera in any accepted form: `camera.json`, or OpenCV's
/// calibration output (YAML, or JSON with `camera_matrix`). The error names
/// the field at fault. Texts longer than
/// [`crate::opencv::MAX_TEXT_BYTES`] are refused unread.
pub fn parse_any_camera(text: &str) -> Result<CameraModel, String> {
    let max = crate::opencv::MAX_TEXT_BYTES;
    if text.len() > max {
        return Err(format!(
            "the camera file is {} bytes; at most {max} are read",
            text.len()
        ));
    }
    if text.contains("camera_matrix") {
        return crate::opencv::parse_opencv_calibration(text).map_err(|e| e.to_string());
    }
    CameraFile::parse(text).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_example_parses() {
        let c = CameraFile::parse(
            r#"{"width": 640, "height": 480,
 "fx": 382.0, "fy": 382.0, "cx": 319.5, "cy": 239.5,
 "dist": [-0.28, 0.09, 0.0, 0.0, -0.012]}"#,
        )
        .unwrap();
        assert_eq!(c, CameraModel::reference());
        let back = serde_json::to_string(&CameraFile::from_model(&c)).unwrap();
        assert_eq!(CameraFile::parse(&back).unwrap(), c);
    }

    #[test]
    fn gamma_is_an_optional_extension() {
        let text = r#"{"width": 8, "height": 6, "fx": 5, "fy": 5, "cx": 3.5, "cy": 2.5}"#;
        let plain = CameraFile::parse(text).unwrap();
        assert_eq!(plain.gamma, None);
        // Not stated, not written: the file stays as FORMATS.md shows it.
        let back = serde_json::to_string(&CameraFile::from_model(&plain)).unwrap();
        assert!(!back.contains("gamma"), "{back}");
        let linear = CameraFile::parse(
            r#"{"width": 8, "height": 6, "fx": 5, "fy": 5, "cx": 3.5, "cy": 2.5, "gamma": 1.0}"#,
        )
        .unwrap();
        assert_eq!(linear.gamma, Some(1.0));
        let back = serde_json::to_string(&CameraFile::from_model(&linear)).unwrap();
        assert_eq!(CameraFile::parse(&back).unwrap(), linear);
        for bad in ["0", "-2.2", "7"] {
            let e = CameraFile::parse(&format!(
                r#"{{"width": 8, "height": 6, "fx": 5, "fy": 5, "cx": 3.5, "cy": 2.5, "gamma": {bad}}}"#
            ))
            .unwrap_err();
            assert!(e.to_string().contains("gamma"), "{e}");
        }
    }

    #[test]
    fn short_and_absent_dist() {
        let c = CameraFile::parse(
            r#"{"width": 8, "height": 6, "fx": 5, "fy": 5, "cx": 3.5, "cy": 2.5, "dist": [-0.1]}"#,
        )
        .unwrap();
        assert_eq!(c.dist.k1, -0.1);
        let c = CameraFile::parse(
            r#"{"width": 8, "height": 6, "fx": 5, "fy": 5, "cx": 3.5, "cy": 2.5}"#,
        )
        .unwrap();
        assert_eq!(c.dist, Distortion::default());
    }

    #[test]
    fn errors_name_the_fault() {
        let e = CameraFile::parse(r#"{"width": 8, "height": 6, "fx": "a"}"#).unwrap_err();
        assert!(e.to_string().starts_with("fx:"), "{e}");
        let e = CameraFile::parse(
            r#"{"width": 8, "height": 6, "fx": -5, "fy": 5, "cx": 3.5, "cy": 2.5}"#,
        )
        .unwrap_err();
        assert!(e.to_string().contains("fx must be positive"), "{e}");
    }
}
