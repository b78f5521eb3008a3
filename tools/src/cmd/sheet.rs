//! `retroloc marker-sheet`: the markers of a map on printable pages, each
//! labelled with its ID, type, floor and place.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result};
use retroloc_tools::files::{page_paths, read_map, write_svg};
use retroloc_tools::sheet::{Paper, SheetOptions, sheet_pages};

/// Paper sizes on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PaperArg {
    /// ISO A4, 210 x 297 mm.
    A4,
    /// ISO A3, 297 x 420 mm.
    A3,
}

/// Arguments of `retroloc marker-sheet`.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Every page is an SVG of true paper size (portrait): print it at 100 %; the 50 mm bar in the \
header checks the scale. Each marker is labelled with its ID, type, floor and where it goes: \
its centre x y z in the floor frame (metres), the surface it faces from and its yaw.

When the markers need more than one page, the pages are written beside OUTPUT as \
<stem>-1.svg, <stem>-2.svg, ... (for -o sheet.svg: sheet-1.svg, sheet-2.svg); one page is \
written to OUTPUT itself. The files written are printed, one per line.

Example:
  retroloc marker-sheet --map map.json --paper a3 -o sheet.svg")]
pub struct Args {
    /// The building map (map.json, FORMATS.md §4).
    #[arg(long)]
    map: PathBuf,
    /// Paper size.
    #[arg(long, value_enum, default_value_t = PaperArg::A4)]
    paper: PaperArg,
    /// Printer margin on every side, millimetres: nothing is drawn there.
    #[arg(long, default_value_t = 5.0)]
    margin_mm: f64,
    /// Output file (see below for several pages).
    #[arg(short, long, default_value = "sheet.svg")]
    output: PathBuf,
}

/// Runs `retroloc marker-sheet`.
pub fn run(args: &Args, out: &mut dyn Write) -> Result<()> {
    let map = read_map(&args.map)?;
    let paper = match args.paper {
        PaperArg::A4 => Paper::A4,
        PaperArg::A3 => Paper::A3,
    };
    let opts = SheetOptions {
        margin_mm: args.margin_mm,
        ..SheetOptions::new(paper)
    };
    let pages = sheet_pages(&map, &opts).with_context(|| args.map.display().to_string())?;
    for (path, doc) in page_paths(&args.output, pages.len()).iter().zip(&pages) {
        write_svg(path, doc)?;
        writeln!(out, "{}", path.display())?;
    }
    Ok(())
}
