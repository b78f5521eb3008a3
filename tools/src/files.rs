//! Reading the project's files (`retroloc_proto::files`) and writing
//! drawings, with errors that name the file and the fault.

use std::path::{Path, PathBuf};

use svg::Document;

use crate::error::ToolError;

pub use retroloc_proto::files::{read_camera, read_map, read_truth};

/// Writes an SVG document to `path`.
pub fn write_svg(path: &Path, document: &Document) -> Result<(), ToolError> {
    svg::save(path, document).map_err(|source| ToolError::Write {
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
}
