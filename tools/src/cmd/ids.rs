//! `retroloc ids`: print a set of marker IDs far apart in every rotation, or
//! check how far apart the IDs of a map are.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Result, bail};
use retroloc_tools::files::read_map;
use retroloc_tools::id_choice::{self, Choice, GridReport};
use serde::Serialize;

/// Arguments of `retroloc ids`.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
One misread cell turns a marker into another valid ID, so a deployment should use IDs \
whose cell grids differ in several cells, in every rotation. A 4x4 grid holds at most 256 \
IDs at distance 3 (the coding bound A(12, 3) = 256).

Examples:
  retroloc ids --grid 4 --count 200 --min-distance 3
  retroloc ids --check map.json")]
pub struct Args {
    /// Grid size N of the markers (3 to 8).
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(3..=8))]
    grid: u32,
    /// How many IDs to choose.
    #[arg(long, required_unless_present = "check")]
    count: Option<usize>,
    /// Least number of cells in which any two grids differ, in every
    /// rotation. With --check: warn below this distance.
    #[arg(long, default_value_t = id_choice::DEFAULT_MIN_DISTANCE)]
    min_distance: u32,
    /// When fewer than --count IDs fit, print those found (with a warning)
    /// instead of failing.
    #[arg(long)]
    best_effort: bool,
    /// Print one JSON object instead of one ID per line.
    #[arg(long)]
    json: bool,
    /// Try at most this many candidate IDs (large grids hold up to 2^60).
    #[arg(long, default_value_t = 1 << 20)]
    max_scan: u64,
    /// Instead of choosing IDs, report per grid size the markers of this map
    /// and their closest pair.
    #[arg(long, value_name = "MAP", conflicts_with_all = ["count", "best_effort", "max_scan"])]
    check: Option<PathBuf>,
}

/// Runs `retroloc ids`.
pub fn run(args: &Args, out: &mut dyn Write) -> Result<()> {
    match (&args.check, args.count) {
        (Some(map), _) => check(args, map, out),
        (None, Some(count)) => choose(args, count, out),
        (None, None) => bail!("give --count N to choose IDs, or --check MAP to check a map"),
    }
}

/// The JSON form of a choice.
#[derive(Serialize)]
struct ChoiceJson<'a> {
    grid: u32,
    min_distance: u32,
    requested: usize,
    count: usize,
    ids: &'a [u64],
}

fn choose(args: &Args, count: usize, out: &mut dyn Write) -> Result<()> {
    let choice: Choice = id_choice::choose(args.grid, count, args.min_distance, args.max_scan)?;
    if choice.is_short() {
        if !args.best_effort {
            bail!("{}", choice.shortfall());
        }
        eprintln!("warning: {}", choice.shortfall());
    }
    if args.json {
        let json = ChoiceJson {
            grid: choice.grid,
            min_distance: choice.min_distance,
            requested: choice.requested,
            count: choice.ids.len(),
            ids: &choice.ids,
        };
        serde_json::to_writer(&mut *out, &json)?;
        writeln!(out)?;
    } else {
        for id in &choice.ids {
            writeln!(out, "{id}")?;
        }
    }
    Ok(())
}

/// The JSON form of one grid size's report.
#[derive(Serialize)]
struct GridJson {
    grid: u32,
    markers: usize,
    min_distance: Option<u32>,
    closest_pair: Option<[u64; 2]>,
}

fn check(args: &Args, map_path: &std::path::Path, out: &mut dyn Write) -> Result<()> {
    let map = read_map(map_path)?;
    let reports = id_choice::check_map(&map)?;
    if args.json {
        let json: Vec<GridJson> = reports
            .iter()
            .map(|r| GridJson {
                grid: r.grid,
                markers: r.ids.len(),
                min_distance: r.closest.map(|c| c.distance),
                closest_pair: r.closest.map(|c| [c.a, c.b]),
            })
            .collect();
        serde_json::to_writer(&mut *out, &json)?;
        writeln!(out)?;
    } else {
        for r in &reports {
            writeln!(out, "{}", summary(r))?;
        }
    }
    for r in &reports {
        if let Some(c) = r.closest.filter(|c| c.distance < args.min_distance) {
            eprintln!(
                "warning: {}: grid {g}: IDs {} and {} differ in only {} cell(s) in some rotation \
                 (below {}): misreading them can turn one into the other; choose IDs with \
                 `retroloc ids --grid {g} --count {} --min-distance {}`",
                map_path.display(),
                c.a,
                c.b,
                c.distance,
                args.min_distance,
                r.ids.len(),
                args.min_distance,
                g = r.grid,
            );
        }
    }
    Ok(())
}

/// `grid 4: 12 markers, minimum distance 3 (IDs 17 and 42)`.
fn summary(r: &GridReport) -> String {
    let plural = if r.ids.len() == 1 { "" } else { "s" };
    match r.closest {
        Some(c) => format!(
            "grid {}: {} marker{plural}, minimum distance {} (IDs {} and {})",
            r.grid,
            r.ids.len(),
            c.distance,
            c.a,
            c.b
        ),
        None => format!("grid {}: {} marker{plural}, no pairs", r.grid, r.ids.len()),
    }
}
