//! Reading the project's files from disk, with errors that name the file
//! and the fault: maps (docs/FORMATS.md §4), cameras (§3, or OpenCV's
//! calibration output) and ground truth (§7).

use std::path::{Path, PathBuf};

use retroloc_core::{BuildingMap, CameraModel};

use crate::{GroundTruth, MapError};

/// A file that cannot be read or is not what it should be.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// The file could not be read.
    #[error("cannot read {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Not a valid map; the map error names the place.
    #[error("{}: {source}", path.display())]
    Map {
        /// The file.
        path: PathBuf,
        /// The fault.
        source: MapError,
    },
    /// Not a valid camera file.
    #[error("{}: {message}", path.display())]
    Camera {
        /// The file.
        path: PathBuf,
        /// The fault, naming the field.
        message: String,
    },
    /// Not a ground-truth file.
    #[error("{}: not a ground-truth file: {source}", path.display())]
    Truth {
        /// The file.
        path: PathBuf,
        /// The parser's words.
        source: serde_json::Error,
    },
}

fn read_text(path: &Path) -> Result<String, FileError> {
    std::fs::read_to_string(path).map_err(|source| FileError::Read {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads, validates and compiles a map file (docs/FORMATS.md §4).
pub fn read_map(path: &Path) -> Result<BuildingMap, FileError> {
    crate::parse_map(&read_text(path)?).map_err(|source| FileError::Map {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads and validates a camera file: `camera.json` (docs/FORMATS.md §3),
/// or OpenCV's calibration output (`.yml`/`.yaml`, or JSON with
/// `camera_matrix`).
pub fn read_camera(path: &Path) -> Result<CameraModel, FileError> {
    crate::camera::parse_any_camera(&read_text(path)?).map_err(|message| FileError::Camera {
        path: path.to_path_buf(),
        message,
    })
}

/// Reads the ground truth `<stem>.json` that `retroloc sim` writes beside
/// each pair (docs/FORMATS.md §7).
pub fn read_truth(dir: &Path, stem: &str) -> Result<GroundTruth, FileError> {
    let path = dir.join(format!("{stem}.json"));
    let text = read_text(&path)?;
    serde_json::from_str(&text).map_err(|source| FileError::Truth { path, source })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_name_the_file() {
        let e = read_map(Path::new("/nonexistent/map.json")).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("cannot read /nonexistent/map.json: "),
            "{e}"
        );
        let dir = std::env::temp_dir().join(format!("retroloc-proto-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("map.json");
        std::fs::write(&p, "{").unwrap();
        let e = read_map(&p).unwrap_err().to_string();
        assert!(e.starts_with(&format!("{}: ", p.display())), "{e}");
        assert!(e.contains("EOF while parsing"), "{e}");
        std::fs::write(&p, "{}").unwrap();
        let e = read_camera(&p).unwrap_err().to_string();
        assert!(e.starts_with(&format!("{}: ", p.display())), "{e}");
        let e = read_truth(&dir, "missing").unwrap_err().to_string();
        assert!(e.starts_with("cannot read "), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
