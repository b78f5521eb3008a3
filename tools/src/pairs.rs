//! Frame-pair folders (FORMATS.md §5): `<stem>_on.png` + `<stem>_off.png`
//! (or `.pgm`), stems in string order, every other file ignored.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use retroloc_proto::frame::{FrameError, decode_gray};

/// A pair's files.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PairPaths {
    /// The stem (`000001`).
    pub stem: String,
    /// The LED-on image.
    pub on: PathBuf,
    /// The LED-off image.
    pub off: PathBuf,
}

/// A decoded pair: two 8-bit frames of one size, row-major, packed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoadedPair {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// LED-on pixels.
    pub on: Vec<u8>,
    /// LED-off pixels.
    pub off: Vec<u8>,
}

/// What can be wrong with a pair folder or a frame.
#[derive(Debug, thiserror::Error)]
pub enum PairError {
    /// The folder or a file could not be read (the cause follows in the
    /// error chain).
    #[error("cannot read {path}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Not a frame by the one rule of `retroloc_proto::frame` (a PNG or
    /// binary PGM, 8- or 16-bit gray).
    #[error("{path}: frame {source}")]
    Frame {
        /// The file.
        path: PathBuf,
        /// Why.
        source: FrameError,
    },
    /// A frame whose size is not the camera's.
    #[error("{path}: frame is {got_w}x{got_h} but the camera is {want_w}x{want_h}")]
    WrongSize {
        /// The file.
        path: PathBuf,
        /// Its width.
        got_w: u32,
        /// Its height.
        got_h: u32,
        /// Expected width.
        want_w: u32,
        /// Expected height.
        want_h: u32,
    },
    /// The two frames of a pair differ in size.
    #[error("{on} is {on_w}x{on_h} but {off} is {off_w}x{off_h}")]
    PairSizes {
        /// LED-on file.
        on: PathBuf,
        /// Its width.
        on_w: u32,
        /// Its height.
        on_h: u32,
        /// LED-off file.
        off: PathBuf,
        /// Its width.
        off_w: u32,
        /// Its height.
        off_h: u32,
    },
    /// Half a pair.
    #[error("{path}: no matching {missing} frame")]
    Orphan {
        /// The file that is there.
        path: PathBuf,
        /// `"_on"` or `"_off"`.
        missing: &'static str,
    },
}

/// The pairs of a folder in stem order. A lone `_on` or `_off` file is an
/// error: a pair folder with half a pair is damaged.
pub fn list_pairs(dir: &Path) -> Result<Vec<PairPaths>, PairError> {
    let io = |source| PairError::Io {
        path: dir.to_path_buf(),
        source,
    };
    let mut halves: BTreeMap<String, (Option<PathBuf>, Option<PathBuf>)> = BTreeMap::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let path = entry.map_err(io)?.path();
        let Some(name) = path.file_name().and_then(|n| n.to_str()).map(str::to_owned) else {
            continue;
        };
        let Some(base) = name
            .strip_suffix(".png")
            .or_else(|| name.strip_suffix(".pgm"))
        else {
            continue;
        };
        if let Some(stem) = base.strip_suffix("_on") {
            halves.entry(stem.to_string()).or_default().0 = Some(path);
        } else if let Some(stem) = base.strip_suffix("_off") {
            halves.entry(stem.to_string()).or_default().1 = Some(path);
        }
    }
    halves
        .into_iter()
        .filter_map(|(stem, pair)| match pair {
            (Some(on), Some(off)) => Some(Ok(PairPaths { stem, on, off })),
            (Some(path), None) => Some(Err(PairError::Orphan {
                path,
                missing: "_off",
            })),
            (None, Some(path)) => Some(Err(PairError::Orphan {
                path,
                missing: "_on",
            })),
            (None, None) => None,
        })
        .collect()
}

/// Decodes one frame file to 8-bit gray (`retroloc_proto::frame`'s rule:
/// 16-bit gray is reduced to 8 bits, colour is refused).
pub fn load_frame(path: &Path) -> Result<(u32, u32, Vec<u8>), PairError> {
    let bytes = std::fs::read(path).map_err(|source| PairError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let frame = decode_gray(&bytes, None).map_err(|source| PairError::Frame {
        path: path.to_path_buf(),
        source,
    })?;
    Ok((frame.width, frame.height, frame.pixels))
}

/// Loads both frames of a pair, checking their sizes against each other and
/// against the camera's, if given.
pub fn load_pair(p: &PairPaths, camera_size: Option<(u32, u32)>) -> Result<LoadedPair, PairError> {
    let (ow, oh, on) = load_frame(&p.on)?;
    let (fw, fh, off) = load_frame(&p.off)?;
    if let Some((want_w, want_h)) = camera_size {
        for (path, w, h) in [(&p.on, ow, oh), (&p.off, fw, fh)] {
            if (w, h) != (want_w, want_h) {
                return Err(PairError::WrongSize {
                    path: path.clone(),
                    got_w: w,
                    got_h: h,
                    want_w,
                    want_h,
                });
            }
        }
    }
    if (ow, oh) != (fw, fh) {
        return Err(PairError::PairSizes {
            on: p.on.clone(),
            on_w: ow,
            on_h: oh,
            off: p.off.clone(),
            off_w: fw,
            off_h: fh,
        });
    }
    Ok(LoadedPair {
        width: ow,
        height: oh,
        on,
        off,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_gray(path: &Path, w: u32, h: u32) {
        image::GrayImage::from_pixel(w, h, image::Luma([7]))
            .save(path)
            .unwrap();
    }

    #[test]
    fn pairs_in_stem_order_other_files_ignored() {
        let d = tempfile::tempdir().unwrap();
        for s in ["000002", "000001", "000010"] {
            write_gray(&d.path().join(format!("{s}_on.png")), 4, 3);
            write_gray(&d.path().join(format!("{s}_off.png")), 4, 3);
        }
        std::fs::write(d.path().join("000001.json"), "{}").unwrap();
        std::fs::write(d.path().join("map.json"), "{}").unwrap();
        let pairs = list_pairs(d.path()).unwrap();
        let stems: Vec<_> = pairs.iter().map(|p| p.stem.as_str()).collect();
        assert_eq!(stems, ["000001", "000002", "000010"]);
        let p = load_pair(&pairs[0], Some((4, 3))).unwrap();
        assert_eq!(p.on, vec![7; 12]);
        let e = load_pair(&pairs[0], Some((640, 480))).unwrap_err();
        assert!(
            e.to_string()
                .contains("frame is 4x3 but the camera is 640x480"),
            "{e}"
        );
    }

    #[test]
    fn damaged_folders_name_the_fault() {
        let d = tempfile::tempdir().unwrap();
        write_gray(&d.path().join("a_on.png"), 4, 3);
        let e = list_pairs(d.path()).unwrap_err();
        assert!(e.to_string().contains("no matching _off frame"), "{e}");
        write_gray(&d.path().join("a_off.png"), 5, 3);
        let pairs = list_pairs(d.path()).unwrap();
        let e = load_pair(&pairs[0], None).unwrap_err();
        assert!(e.to_string().contains("is 4x3 but"), "{e}");
        std::fs::write(d.path().join("a_off.png"), b"not a png").unwrap();
        let e = load_pair(&pairs[0], None).unwrap_err();
        assert!(
            e.to_string().contains("frame is not a PNG or PGM image"),
            "{e}"
        );
        image::RgbImage::new(4, 3)
            .save(d.path().join("a_off.png"))
            .unwrap();
        let e = load_pair(&pairs[0], None).unwrap_err();
        assert!(
            e.to_string()
                .contains("frame is RGB 8-bit, not 8- or 16-bit grayscale"),
            "{e}"
        );
    }
}
