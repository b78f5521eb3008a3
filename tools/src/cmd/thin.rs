//! `retroloc uplink` (alias `thin`): every pair of a folder through the thin encoding
//! against the whole pair: the bytes each takes on the wire, and the
//! server's detections from each (the detector with the map and camera, the
//! map-guided search on), the differences listed.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, anyhow, bail};
use retroloc_core::Detection;
use retroloc_core::detect::{
    Detector, DetectorConfig, DiffQuantizer, GrayFrame, ThinConfig, ThinFrames,
};
use retroloc_core::locate::{LocateOptions, locate_pair, locate_thin};
use retroloc_core::pose::{Solver, SolverConfig};
use retroloc_proto::files::{read_camera, read_map};
use retroloc_tools::pairs::{list_pairs, load_pair};
use retroloc_tools::thin_wire::ThinWire;
use serde::Serialize;

/// Arguments of `retroloc uplink`.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Each pair is segmented as a thin wearable does (the difference, the thresholds, the \
candidates and their quads), written as a thin frame-pair message, parsed and decoded, then \
read as the server reads it; the same pair read whole is the reference. Printed: the thin \
message's bytes and the PNG pair's (the two files' sizes), mean and p95; the detections of \
both, matched by ID, with the largest corner difference; every difference, pair by pair.

Example:
  retroloc sim paper /tmp/acc/paper --frames 100 --seed 1
  retroloc uplink /tmp/acc/paper --map /tmp/acc/paper/map.json --camera /tmp/acc/paper/camera.json

With --compact the pairs go compact (one code a pixel of the difference): the markers read \
are the same but at the margin of reading, and the corners move by a fraction of their own \
noise, so judge them with --tolerance-sigmas (a few); the summary prints the corners' differences (median, p95, largest) in pixels \
and in their sigmas.

The exit status is non-zero when any pair reads differently.")]
pub struct Args {
    /// Folder of <stem>_on.png / <stem>_off.png pairs.
    dir: PathBuf,
    /// Building map (map.json).
    #[arg(long)]
    map: PathBuf,
    /// Camera file (camera.json, or OpenCV calibration YAML/JSON).
    #[arg(long)]
    camera: PathBuf,
    /// Corner difference above which a detection counts as differing,
    /// pixels.
    #[arg(long, default_value_t = 0.01)]
    tolerance_px: f64,
    /// A corner also reads alike when it lies within this many of its own
    /// sigmas (the whole pair's corner sigma): the judge for --compact,
    /// whose corners move by a fraction of their noise.
    #[arg(long)]
    tolerance_sigmas: Option<f64>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    encoding: ThinArgs,
}

/// How a thin wearable sends its pixels: the commands that encode thin
/// pairs take these.
#[derive(Debug, Clone, clap::Args)]
pub struct ThinArgs {
    /// Send the pixels as the quantized linear difference, one byte a pixel
    /// (the compact thin pair: about half the bytes, corners moved by a
    /// fraction of their own noise) instead of both frames as they are.
    #[arg(long)]
    pub compact: bool,
    /// The compact pair's step on its square-root scale, in hundredths (13
    /// to 255): larger sends fewer bytes and moves corners more.
    #[arg(long, requires = "compact", default_value_t = DiffQuantizer::default().step, value_parser = clap::value_parser!(u8).range(13..))]
    pub compact_step: u8,
    /// The compact pair's floor, linear light (0-255 scale): the steps near
    /// zero are those of this difference.
    #[arg(long, requires = "compact", default_value_t = DiffQuantizer::default().floor)]
    pub compact_floor: u8,
    /// The compact pair's steps the same everywhere, instead of coarser
    /// where the LED-off frame is bright, with its shot noise (the ambient
    /// levels of each 16 x 16 block: docs/PROTOCOL.md, "Thin pairs").
    #[arg(long, requires = "compact")]
    pub compact_uniform: bool,
}

impl ThinArgs {
    /// The thin encoder's settings.
    pub fn config(&self) -> ThinConfig {
        ThinConfig {
            difference: self.compact.then_some(DiffQuantizer {
                step: self.compact_step,
                floor: self.compact_floor,
            }),
            ambient_levels: self.compact && !self.compact_uniform,
            ..ThinConfig::default()
        }
    }
}

/// What the run found.
#[derive(Debug, Default, Serialize)]
struct Report {
    pairs: usize,
    thin_bytes: Stats,
    png_bytes: Stats,
    detections_whole: usize,
    detections_thin: usize,
    pairs_alike: usize,
    corner_diff_max_px: f64,
    corner_diff_max_sigmas: f64,
    /// Median and 95th percentile of the corners' differences, pixels and
    /// in their own sigmas.
    corner_diff_px: [f64; 2],
    corner_diff_sigmas: [f64; 2],
    /// Pixels sent a pair, mean.
    pixels_sent_mean: f64,
    differences: Vec<Difference>,
}

/// Mean and 95th percentile of a byte count.
#[derive(Debug, Default, Serialize)]
struct Stats {
    mean: f64,
    p95: usize,
    max: usize,
}

impl Stats {
    fn of(mut v: Vec<usize>) -> Stats {
        if v.is_empty() {
            return Stats::default();
        }
        v.sort_unstable();
        Stats {
            mean: v.iter().sum::<usize>() as f64 / v.len() as f64,
            p95: v[(v.len() * 95).div_ceil(100).saturating_sub(1)],
            max: v[v.len() - 1],
        }
    }
}

/// One pair whose detections differ.
#[derive(Debug, Serialize)]
struct Difference {
    stem: String,
    /// IDs found from the whole pair only (`g`: by the guided search).
    whole_only: Vec<String>,
    /// IDs found from the thin pair only.
    thin_only: Vec<String>,
    /// IDs found by both whose corners differ by more than the tolerance,
    /// with the difference.
    moved: Vec<(u64, f64)>,
}

/// Runs `retroloc uplink`.
pub fn run(args: &Args, out: &mut dyn Write) -> Result<()> {
    let map = read_map(&args.map)?;
    let camera = read_camera(&args.camera)?;
    let pairs = list_pairs(&args.dir)?;
    let server_detector = || {
        let mut d = Detector::new(DetectorConfig::default());
        d.set_camera(Some(&camera));
        d.set_map(&map);
        d
    };
    let (mut whole_detector, mut thin_detector) = (server_detector(), server_detector());
    let mut solvers = [(); 2].map(|()| Solver::new(SolverConfig::default()));
    let mut wire = ThinWire::new(&camera).with_thin_config(args.encoding.config());
    let mut frames = ThinFrames::default();
    let mut report = Report::default();
    let (mut thin_bytes, mut png_bytes) = (Vec::new(), Vec::new());
    let mut corner_diffs = Vec::new();
    let mut pixels_sent = 0usize;
    for p in &pairs {
        let size = |path: &PathBuf| std::fs::metadata(path).map(|m| m.len() as usize);
        png_bytes.push(size(&p.on)? + size(&p.off)?);
        let pair = load_pair(p, Some((camera.width, camera.height))).map_err(|e| anyhow!("{e}"))?;
        let (w, h) = (pair.width as usize, pair.height as usize);
        let on = GrayFrame::packed(&pair.on, w, h)?;
        let off = GrayFrame::packed(&pair.off, w, h)?;
        let context = || format!("{}", p.on.display());
        let whole = locate_pair(
            &mut whole_detector,
            &mut solvers[0],
            &map,
            &camera,
            &on,
            &off,
            &LocateOptions::ALONE,
        )
        .with_context(context)?
        .detections;
        let sent = wire.send(&on, &off).with_context(context)?;
        thin_bytes.push(sent.bytes);
        pixels_sent += sent.pair.pixels.len();
        let thin = locate_thin(
            &mut thin_detector,
            &mut solvers[1],
            &map,
            &camera,
            &sent.pair,
            &mut frames,
            &LocateOptions::ALONE,
        )
        .with_context(context)?
        .detections;
        report.pairs += 1;
        report.detections_whole += whole.len();
        report.detections_thin += thin.len();
        let diff = compare(
            &p.stem,
            &whole,
            &thin,
            (args.tolerance_px, args.tolerance_sigmas),
            &mut corner_diffs,
        );
        match diff {
            None => report.pairs_alike += 1,
            Some(d) => report.differences.push(d),
        }
    }
    report.thin_bytes = Stats::of(thin_bytes);
    report.pixels_sent_mean = pixels_sent as f64 / report.pairs.max(1) as f64;
    let quantile = |v: &mut Vec<f64>, q: f64| {
        v.sort_unstable_by(f64::total_cmp);
        v.get(((v.len() as f64 * q).ceil() as usize).saturating_sub(1))
            .copied()
            .unwrap_or(0.0)
    };
    let (mut px, mut sig): (Vec<f64>, Vec<f64>) = corner_diffs.into_iter().unzip();
    report.corner_diff_max_px = px.iter().copied().fold(0.0, f64::max);
    report.corner_diff_max_sigmas = sig.iter().copied().fold(0.0, f64::max);
    report.corner_diff_px = [quantile(&mut px, 0.5), quantile(&mut px, 0.95)];
    report.corner_diff_sigmas = [quantile(&mut sig, 0.5), quantile(&mut sig, 0.95)];
    report.png_bytes = Stats::of(png_bytes);
    if args.json {
        writeln!(out, "{}", serde_json::to_string(&report)?)?;
    } else {
        write_text(&report, args.tolerance_px, args.tolerance_sigmas, out)?;
    }
    if !report.differences.is_empty() {
        out.flush()?;
        bail!(
            "{} of {} pairs read differently through the thin encoding (listed above)",
            report.differences.len(),
            report.pairs
        );
    }
    Ok(())
}

/// The difference between a pair's detections from the whole pair and from
/// the thin one, if any: an ID found by one only, or by both with a corner
/// that lies beyond `tolerance_px` and, if given, beyond `tolerance_sigmas`
/// of its sigma. Every corner of an ID both found has its difference, in
/// pixels and in sigmas, pushed to `corners`.
fn compare(
    stem: &str,
    whole: &[Detection],
    thin: &[Detection],
    (tolerance_px, tolerance_sigmas): (f64, Option<f64>),
    corners: &mut Vec<(f64, f64)>,
) -> Option<Difference> {
    let label = |d: &Detection| format!("{}{}", d.id, if d.guided { "g" } else { "" });
    let mut thin_left: Vec<&Detection> = thin.iter().collect();
    let mut whole_only = Vec::new();
    let mut moved = Vec::new();
    for d in whole {
        match thin_left
            .iter()
            .position(|t| t.id == d.id && t.guided == d.guided)
        {
            Some(k) => {
                let t = thin_left.swap_remove(k);
                let (mut px, mut differs) = (0.0f64, false);
                for ((a, b), s) in d
                    .corners_px
                    .iter()
                    .zip(&t.corners_px)
                    .zip(&d.corner_sigma_px)
                {
                    let (apart, sigmas) = ((a - b).norm(), (a - b).norm() / s.max(1e-9));
                    corners.push((apart, sigmas));
                    px = px.max(apart);
                    differs |= apart > tolerance_px && tolerance_sigmas.is_none_or(|t| sigmas > t);
                }
                if differs {
                    moved.push((d.id, px));
                }
            }
            None => whole_only.push(label(d)),
        }
    }
    let thin_only: Vec<String> = thin_left.into_iter().map(label).collect();
    (!whole_only.is_empty() || !thin_only.is_empty() || !moved.is_empty()).then(|| Difference {
        stem: stem.to_string(),
        whole_only,
        thin_only,
        moved,
    })
}

fn write_text(
    r: &Report,
    tolerance_px: f64,
    tolerance_sigmas: Option<f64>,
    out: &mut dyn Write,
) -> Result<()> {
    let within = match tolerance_sigmas {
        Some(t) => format!("{tolerance_px} px or {t} sigmas"),
        None => format!("{tolerance_px} px"),
    };
    let mbit = |bytes: f64| bytes * 15.0 * 8.0 / 1e6;
    writeln!(
        out,
        "{} pairs\nthin message bytes: mean {:.0}, p95 {}, max {} ({:.1} Mbit/s at 15 pairs/s)\n\
         PNG pair bytes:     mean {:.0}, p95 {}, max {} ({:.1} Mbit/s at 15 pairs/s); thin is {:.1} times smaller\n\
         detections: {} from the whole pairs, {} from the thin ones; {} of {} pairs alike \
         (same IDs, corners within {within}); largest corner difference {:.2e} px, \
         {:.2} of its corner's sigma",
        r.pairs,
        r.thin_bytes.mean,
        r.thin_bytes.p95,
        r.thin_bytes.max,
        mbit(r.thin_bytes.mean),
        r.png_bytes.mean,
        r.png_bytes.p95,
        r.png_bytes.max,
        mbit(r.png_bytes.mean),
        r.png_bytes.mean / r.thin_bytes.mean.max(1.0),
        r.detections_whole,
        r.detections_thin,
        r.pairs_alike,
        r.pairs,
        r.corner_diff_max_px,
        r.corner_diff_max_sigmas,
    )?;
    for d in &r.differences {
        writeln!(
            out,
            "  {}: whole only {:?}, thin only {:?}, moved {:?}",
            d.stem, d.whole_only, d.thin_only, d.moved
        )?;
    }
    Ok(())
}
