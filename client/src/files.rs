//! Reading the project's files and writing drawings, with errors that name
//! the file and the fault.

use std::path::{Path, PathBuf};

use retroloc_core::BuildingMap;
use svg::Document;

use crate::error::ClientError;

/// Reads, validates and compiles a map file (FORMATS.md §4).
pub fn read_map(path: &Path) -> Result<BuildingMap, ClientError> {
    let text = std::fs::read_to_string(path).map_err(|source| ClientError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    retroloc_proto::parse_map(&text).map_err(|source| ClientError::Map {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads and validates a camera file: `camera.json` (FORMATS.md §3), or
/// OpenCV's calibration output (`.yml`/`.yaml`, or JSON with
/// `camera_matrix`).
pub fn read_camera(path: &Path) -> Result<retroloc_core::CameraModel, ClientError> {
    let text = std::fs::read_to_string(path).map_err(|source| ClientError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    retroloc_proto::camera::parse_any_camera(&text).map_err(|message| ClientError::Camera {
        path: path.to_path_buf(),
        message,
    })
}

/// Reads the ground truth `<stem>.json` that `retroloc sim` writes beside
/// each pair (FORMATS.md §7), for scoring with `--eval`.
pub fn read_truth(dir: &Path, stem: &str) -> Result<retroloc_proto::GroundTruth, ClientError> {
    let path = dir.join(format!("{stem}.json"));
    let text = std::fs::read_to_string(&path).map_err(|source| ClientError::Read {
        path: path.clone(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|source| ClientError::Truth { path, source })
}

/// Writes an SVG document to `path`.
pub fn write_svg(path: &Path, document: &Document) -> Result<(), ClientError> {
    svg::save(path, document).map_err(|source| ClientError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// The files of a document of `pages` pages written to `output`: `output`
/// itself for one page; `<stem>-1.<ext>`, `<stem>-2.<ext>`, ... beside it for
/// several.
pub fn page_paths(output: &Path, pages: usize) -> Vec<PathBuf> {
    if pages <= 1 {
        return vec![output.to_path_buf()];
    }
    let stem = output
        .file_stem()
        .map_or_else(|| "sheet".into(), |s| s.to_string_lossy().into_owned());
    let ext = output
        .extension()
        .map_or_else(|| "svg".into(), |e| e.to_string_lossy().into_owned());
    (1..=pages)
        .map(|i| output.with_file_name(format!("{stem}-{i}.{ext}")))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn several_pages_are_numbered_beside_the_output() {
        assert_eq!(
            page_paths(Path::new("out/sheet.svg"), 1),
            [PathBuf::from("out/sheet.svg")]
        );
        assert_eq!(
            page_paths(Path::new("out/sheet.svg"), 2),
            [
                PathBuf::from("out/sheet-1.svg"),
                PathBuf::from("out/sheet-2.svg")
            ]
        );
        assert_eq!(
            page_paths(Path::new("pages"), 2)[1],
            PathBuf::from("pages-2.svg")
        );
    }

    #[test]
    fn errors_name_the_file() {
        let e = read_map(Path::new("/nonexistent/map.json")).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("cannot read /nonexistent/map.json: "),
            "{e}"
        );
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("map.json");
        std::fs::write(&p, "{").unwrap();
        let e = read_map(&p).unwrap_err().to_string();
        assert!(e.starts_with(&format!("{}: ", p.display())), "{e}");
        assert!(e.contains("EOF while parsing"), "{e}");
    }
}
