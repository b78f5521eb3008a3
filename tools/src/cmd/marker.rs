//! `retroloc marker`: draw one marker as an SVG at true size, with its ID
//! and type outside it and crop marks to cut on.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use retroloc_core::MarkerType;
use retroloc_core::map::NamedMarkerType;
use retroloc_tools::files::write_svg;
use retroloc_tools::numbers::MM_PER_M;
use retroloc_tools::tile::{Tile, TileStyle, tile_document};

/// The marker types of FORMATS.md §2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum StandardType {
    /// 160 mm edge, 10 mm frame, 4x4 grid, 10 mm cells.
    Small,
    /// 280 mm edge, 10 mm frame, 4x4 grid, 20 mm cells.
    Large,
}

impl StandardType {
    /// The type's name and shape.
    pub fn named(self) -> NamedMarkerType {
        let (name, shape) = match self {
            StandardType::Small => ("small", MarkerType::SMALL),
            StandardType::Large => ("large", MarkerType::LARGE),
        };
        NamedMarkerType {
            name: name.into(),
            shape,
        }
    }
}

/// Arguments of `retroloc marker`.
#[derive(Debug, clap::Args)]
#[command(
    group(clap::ArgGroup::new("shape")
        .args(["marker_type", "edge_mm", "frame_mm", "cell_mm", "grid"])
        .multiple(true)
        .required(true)),
    after_help = "\
The SVG is at true size (width and height in mm, viewBox in millimetres): print it at 100 % \
or send it to a cutter. Black is retro-reflective film: the square frame and the set cells. \
Crop marks outside the corners lie on the lines of the marker's edges.

A custom type gives all four of --edge-mm --frame-mm --cell-mm --grid, or starts from --type \
and overrides some of them.

Examples:
  retroloc marker 17 --type small
  retroloc marker 300 --edge-mm 200 --frame-mm 12 --cell-mm 12 --grid 5 -o m300.svg"
)]
pub struct Args {
    /// Marker ID: 0 to 2^(N*N-4) - 1 (0 to 4095 on a 4x4 grid).
    id: u64,
    /// A marker type of FORMATS.md §2.
    #[arg(long = "type", value_enum, value_name = "TYPE")]
    marker_type: Option<StandardType>,
    /// Outer edge of the frame, millimetres.
    #[arg(long)]
    edge_mm: Option<f64>,
    /// Width of the frame, millimetres.
    #[arg(long)]
    frame_mm: Option<f64>,
    /// Edge of each cell square, millimetres.
    #[arg(long)]
    cell_mm: Option<f64>,
    /// Grid size N (3 to 8).
    #[arg(long)]
    grid: Option<u32>,
    // The help names placeholders in angle brackets, which rustdoc would
    // take for HTML in a doc comment.
    #[arg(
        short,
        long,
        help = "Output file, `-` for standard output [default: marker-<ID>-<TYPE>.svg]"
    )]
    output: Option<PathBuf>,
}

impl Args {
    /// The marker type the flags describe: the standard type, with any
    /// custom field overriding it (then named `custom`).
    fn marker_type(&self) -> Result<NamedMarkerType> {
        let overrides = [
            self.edge_mm.is_some(),
            self.frame_mm.is_some(),
            self.cell_mm.is_some(),
            self.grid.is_some(),
        ];
        let base = match self.marker_type {
            Some(t) => t.named(),
            None => {
                let names = ["--edge-mm", "--frame-mm", "--cell-mm", "--grid"];
                let missing: Vec<&str> = names
                    .iter()
                    .zip(overrides)
                    .filter(|(_, given)| !given)
                    .map(|(n, _)| *n)
                    .collect();
                if !missing.is_empty() {
                    bail!(
                        "a custom marker type needs {} too (or --type small|large to start from)",
                        missing.join(", ")
                    );
                }
                NamedMarkerType {
                    name: "custom".into(),
                    shape: MarkerType::SMALL,
                }
            }
        };
        if !overrides.contains(&true) {
            return Ok(base);
        }
        let s = base.shape;
        let edge_m = self.edge_mm.map_or(s.edge_m, |v| v / MM_PER_M);
        let frame_m = self.frame_mm.map_or(s.frame_m, |v| v / MM_PER_M);
        let cell_m = self.cell_mm.map_or(s.cell_m, |v| v / MM_PER_M);
        let grid = self.grid.unwrap_or(s.grid);
        let shape = MarkerType::new(edge_m, frame_m, grid, cell_m)?;
        Ok(NamedMarkerType {
            name: "custom".into(),
            shape,
        })
    }
}

/// Runs `retroloc marker`.
pub fn run(args: &Args, out: &mut dyn Write) -> Result<()> {
    let marker = args.marker_type()?;
    let lines = vec![
        Tile::title_line(args.id, &marker),
        Tile::geometry_line(&marker),
    ];
    let type_name = marker.name.clone();
    let tile = Tile::new(args.id, marker, lines, TileStyle::default())
        .with_context(|| format!("marker {} ({type_name})", args.id))?;
    let doc = tile_document(&tile);
    let path = args
        .output
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("marker-{}-{type_name}.svg", args.id)));
    if path.as_os_str() == "-" {
        svg::write(&mut *out, &doc)?;
        writeln!(out)?;
    } else {
        write_svg(&path, &doc)?;
        writeln!(out, "{}", path.display())?;
    }
    Ok(())
}
