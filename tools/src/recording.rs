//! A session recording as `retroloc survey` reads it: the FORMATS.md §8
//! lines a server kept of a session (`GET
//! /v1/buildings/{building}/recordings/{id}`), or that `retroloc detect`
//! printed, one walk's frames in their order.

use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use retroloc_core::survey::SurveyFrame;
use retroloc_proto::DetectionsLine;

/// The frames of the recording in `path`, in line order. Fails, naming
/// the file and line, on a line that is not a §8 line or a detection that
/// is not a marker; an empty file is refused.
pub fn read_recording(path: &Path) -> Result<Vec<SurveyFrame>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let frames = parse_recording(&text).with_context(|| path.display().to_string())?;
    if frames.is_empty() {
        bail!("{}: no detection lines", path.display());
    }
    Ok(frames)
}

/// The frames of a recording's text.
pub fn parse_recording(text: &str) -> Result<Vec<SurveyFrame>> {
    let mut frames = Vec::new();
    for (n, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let at = || format!("line {}", n + 1);
        let parsed: DetectionsLine = serde_json::from_str(line)
            .map_err(|e| anyhow!("not a detection line (FORMATS.md §8): {e}"))
            .with_context(at)?;
        let detections = parsed
            .detections
            .iter()
            .enumerate()
            .map(|(i, r)| {
                r.to_detection()
                    .map_err(|e| anyhow!("detections[{i}]: {e}"))
            })
            .collect::<Result<Vec<_>>>()
            .with_context(at)?;
        frames.push(SurveyFrame {
            stem: parsed.frame,
            detections,
        });
    }
    Ok(frames)
}

#[cfg(test)]
mod tests {
    use super::*;

    const LINE: &str = r#"{"frame": "000001", "capture_ms": 1765630012624, "detections": [{"id": 17, "grid": 4, "corners_px": [[301.21, 188.03], [352.9, 187.62], [353.31, 239.44], [301.58, 239.8]], "score": 0.93, "corner_sigma_px": [0.02, 0.02, 0.03, 0.02]}]}"#;

    #[test]
    fn lines_become_frames_in_order() {
        let text = format!("{LINE}\n\n{}\n", LINE.replace("000001", "000002"));
        let frames = parse_recording(&text).unwrap();
        assert_eq!(frames.len(), 2);
        assert_eq!(frames[1].stem, "000002");
        let d = &frames[0].detections[0];
        assert_eq!((d.id, d.grid), (17, 4));
        assert_eq!(d.corners_px[2].x, 353.31);
        assert_eq!(d.corner_sigma_px[2], 0.03);
    }

    #[test]
    fn a_bad_line_is_named() {
        let text = format!("{LINE}\n{{\"frame\": 3}}\n");
        let e = format!("{:#}", parse_recording(&text).unwrap_err());
        assert!(e.starts_with("line 2: not a detection line"), "{e}");
        let bad_id = LINE.replace("\"id\": 17", "\"id\": 99999");
        let e = format!("{:#}", parse_recording(&bad_id).unwrap_err());
        assert!(
            e.starts_with("line 1: detections[0]: id 99999 grid 4"),
            "{e}"
        );
    }
}
