//! Errors of the tools library: one enum with structured fields, so the
//! binary can print one clear line naming the file and the fault.

use std::io;
use std::path::PathBuf;

use crate::numbers::fmt_mm;

/// Everything that can go wrong in the tools library.
#[derive(Debug, thiserror::Error)]
pub enum ToolError {
    /// A file could not be written.
    #[error("cannot write {}: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The operating system's reason.
        source: io::Error,
    },
    /// A file that cannot be read or is not what it should be.
    #[error(transparent)]
    File(#[from] retroloc_proto::files::FileError),
    /// A marker type or ID the pattern cannot represent.
    #[error(transparent)]
    Pattern(#[from] retroloc_core::Error),
    /// A marker (with its cutting guides) larger than the printable area.
    #[error(
        "marker {id} ({type_name}, {} mm) does not fit {paper} paper: it needs \
         {} x {} mm with its cutting guides and label, the printable area is \
         {} x {} mm; use larger paper or a smaller --margin-mm",
        fmt_mm(*edge_mm), fmt_mm(*need_w_mm), fmt_mm(*need_h_mm),
        fmt_mm(*usable_w_mm), fmt_mm(*usable_h_mm)
    )]
    TooBig {
        /// The marker's ID.
        id: u64,
        /// Its type's name.
        type_name: String,
        /// Its outer edge, millimetres.
        edge_mm: f64,
        /// The paper's name.
        paper: String,
        /// Width the marker needs, millimetres.
        need_w_mm: f64,
        /// Height the marker needs, millimetres.
        need_h_mm: f64,
        /// Printable width, millimetres.
        usable_w_mm: f64,
        /// Printable height, millimetres.
        usable_h_mm: f64,
    },
    /// A page margin that leaves nothing to print on.
    #[error("margin {margin_mm} mm leaves no printable area on {paper} paper")]
    BadMargin {
        /// The margin asked for, millimetres.
        margin_mm: f64,
        /// The paper's name.
        paper: String,
    },
    /// A map without any marker to print.
    #[error("the map has no markers to print")]
    NoMarkers,
    /// A pair that does not go through the thin encoding.
    #[error("thin pair: {0}")]
    Thin(String),
}
