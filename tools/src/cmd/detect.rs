//! `retroloc detect`: the markers of every pair of a folder as JSON lines
//! (FORMATS.md §8), optionally drawn for a person, and scored against the
//! ground truth when the folder holds it.

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use retroloc_core::Detection;
use retroloc_core::detect::{DetectOutput, Detector, DetectorConfig, GrayFrame, ThinFrames};
use retroloc_core::locate::{LocateOptions, locate_pair, locate_thin};
use retroloc_core::pose::{Solver, SolverConfig};
use retroloc_proto::detections::RejectedRecord;
use retroloc_proto::{DetectionRecord, DetectionsLine};
use retroloc_tools::debug_draw::DebugImage;
use retroloc_tools::evaluate::{DetectionScore, LARGE_CELL_PX};
use retroloc_tools::files::{read_camera, read_map, read_truth};
use retroloc_tools::pairs::{list_pairs, load_pair};
use retroloc_tools::thin_wire::ThinWire;

/// Arguments of `retroloc detect`.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Prints one JSON object per pair, in stem order. With --camera, edges are fitted in \
undistorted coordinates (more accurate on wide lenses) and frames must have the camera's \
size; with --map, only the map's marker types are sought and only its IDs reported.

Examples:
  retroloc detect out/paper --camera out/paper/camera.json --map out/paper/map.json
  retroloc detect out/paper --camera out/paper/camera.json --debug-png out/debug --eval")]
pub struct Args {
    /// Folder of <stem>_on.png / <stem>_off.png pairs.
    dir: PathBuf,
    /// Camera file (camera.json, or OpenCV calibration YAML/JSON).
    #[arg(long)]
    camera: Option<PathBuf>,
    /// Building map: restricts the shapes and IDs.
    #[arg(long)]
    map: Option<PathBuf>,
    /// Write <stem>_debug.png here: the difference image with accepted
    /// (green; cyan if found by the guided search) and dropped (red,
    /// orange; magenta: predicted but not found) candidates.
    #[arg(long, value_name = "OUTDIR")]
    debug_png: Option<PathBuf>,
    /// Add every dropped candidate and its reason to the JSON lines.
    #[arg(long)]
    debug: bool,
    /// Score against the <stem>.json ground truth beside each pair
    /// (written by `retroloc sim`) and print a summary on stderr.
    #[arg(long)]
    eval: bool,
    /// The camera's output gamma: sub-pixel edges are taken on linear
    /// light through it. Default: the camera file's `gamma`, else 2.2 (most
    /// cameras; 1.0 is a linear sensor). A wrong value pulls the corners
    /// outwards (too low) or inwards (too high) by a fraction of a pixel
    /// (`--eval` prints the bias).
    #[arg(long)]
    gamma: Option<f64>,
    /// With --map and --camera, markers that do not read are looked for
    /// where a fix from those that did puts them (a fit of their known
    /// pattern; reported with "guided": true). This turns that off.
    #[arg(long)]
    no_guided: bool,
    /// Read each pair as a server reads a thin wearable's: segmented as the
    /// wearable does, sent as a thin frame-pair message (the candidates and
    /// the pixels around them) and read from that.
    #[arg(long, requires = "camera")]
    thin: bool,
    #[command(flatten)]
    thin_encoding: super::thin::ThinArgs,
    /// Segment (threshold and label) at full resolution instead of on 2 x 2
    /// bins (the edges and the decode read full resolution either way).
    #[arg(long, conflicts_with = "max_pool_segmentation")]
    full_res_segmentation: bool,
    /// Bins as the greatest of their four smoothed pixels, not their mean
    /// (the half-resolution segmentation's variant 2).
    #[arg(long)]
    max_pool_segmentation: bool,
    /// The survey's geometry: a frame under 4 px wide placed from the
    /// centre of its bar once the marker is read (not at the steepest
    /// rise, which lies outside a thin blurred frame), and the cells'
    /// centroids corrected for the light's gradient; about twice the time.
    #[arg(long)]
    bar_centres: bool,
}

fn record(detections: &[Detection], out: &DetectOutput, debug: bool, stem: &str) -> DetectionsLine {
    DetectionsLine {
        frame: stem.to_string(),
        detections: detections
            .iter()
            .map(DetectionRecord::from_detection)
            .collect(),
        rejected: if debug {
            out.rejected
                .iter()
                .map(|r| RejectedRecord {
                    bbox: r.bbox,
                    reason: r.reason.to_string(),
                })
                .collect()
        } else {
            Vec::new()
        },
        capture_ms: None,
    }
}

/// Runs `retroloc detect`.
pub fn run(args: &Args, out: &mut dyn Write) -> Result<()> {
    let gamma = super::checked_gamma(args.gamma)?;
    let camera = args.camera.as_deref().map(read_camera).transpose()?;
    let camera = camera
        .map(|c| super::with_gamma_flag(c, gamma))
        .transpose()?;
    let map = args.map.as_deref().map(read_map).transpose()?;
    let pairs = list_pairs(&args.dir)?;
    if let Some(dir) = &args.debug_png {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let debug = args.debug || args.debug_png.is_some();
    let mut config = DetectorConfig {
        debug,
        ..DetectorConfig::default()
    };
    if args.full_res_segmentation {
        config.segment.segmentation = retroloc_core::detect::Segmentation::Full;
    } else if args.max_pool_segmentation {
        config.segment.segmentation = retroloc_core::detect::Segmentation::HalfMax;
    }
    if args.bar_centres {
        config = config.survey_grade();
    }
    // Without a camera file the flag is the detector's own gamma.
    if let Some(g) = gamma {
        config.gamma = g as f32;
    }
    let mut wire = match (&camera, args.thin) {
        (Some(camera), true) => Some(
            ThinWire::with_config(
                camera,
                DetectorConfig {
                    debug: false,
                    ..config.clone()
                },
            )
            .with_thin_config(args.thin_encoding.config()),
        ),
        _ => None,
    };
    let mut thin_frames = ThinFrames::default();
    let mut detector = Detector::new(config);
    detector.set_camera(camera.as_ref());
    if let Some(map) = &map {
        detector.set_map(map);
    }
    let guided = !args.no_guided;
    let mut solver = Solver::new(SolverConfig::default());
    let mut score = map
        .as_ref()
        .map_or_else(DetectionScore::default, DetectionScore::with_map);
    let bar = super::progress::progress_bar(
        pairs.len() as u64,
        "detecting {pos}/{len} pairs [{bar:40}] {elapsed}",
    );
    let started = Instant::now();
    let mut found = 0usize;
    for p in &pairs {
        let pair = load_pair(p, camera.as_ref().map(|c| (c.width, c.height)))?;
        let (w, h) = (pair.width as usize, pair.height as usize);
        let on = GrayFrame::packed(&pair.on, w, h)?;
        let off = GrayFrame::packed(&pair.off, w, h)?;
        // With a map and a camera, a fix guides the search for the map's
        // markers that did not read.
        let detections = match (&map, &camera, guided, wire.as_mut()) {
            (Some(map), Some(camera), true, None) => {
                locate_pair(
                    &mut detector,
                    &mut solver,
                    map,
                    camera,
                    &on,
                    &off,
                    &LocateOptions::ALONE,
                )?
                .detections
            }
            (_, _, _, None) => detector.detect(&on, &off)?.detections.clone(),
            (map, camera, guided, Some(wire)) => {
                let sent = wire.send(&on, &off)?;
                match (map, camera, guided) {
                    (Some(map), Some(camera), true) => {
                        locate_thin(
                            &mut detector,
                            &mut solver,
                            map,
                            camera,
                            &sent.pair,
                            &mut thin_frames,
                            &LocateOptions::ALONE,
                        )?
                        .detections
                    }
                    _ => detector
                        .detect_thin(&sent.pair, &mut thin_frames)?
                        .detections
                        .clone(),
                }
            }
        };
        let result = detector.last_output();
        found += detections.len();
        serde_json::to_writer(&mut *out, &record(&detections, result, args.debug, &p.stem))?;
        writeln!(out)?;
        if let Some(dir) = &args.debug_png {
            let mut img = DebugImage::from_pair(pair.width, pair.height, &pair.on, &pair.off);
            for r in &result.rejected {
                img.rejection(r);
            }
            for d in &detections {
                img.detection(d);
            }
            let path = dir.join(format!("{}_debug.png", p.stem));
            img.save(&path)
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
        if args.eval {
            let truth = read_truth(&args.dir, &p.stem)
                .context("--eval needs the ground truth beside each pair")?;
            score.add(
                &truth,
                &detections,
                result.times.total().as_secs_f64() * 1e6,
            );
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let secs = started.elapsed().as_secs_f64();
    eprintln!(
        "{} pairs, {found} detections, {:.1} pairs/s",
        pairs.len(),
        pairs.len() as f64 / secs.max(1e-9)
    );
    if args.eval {
        let s = score.summary();
        eprintln!(
            "eval: {}/{} visible markers found ({:.2} %; {} of them guided), {} wrong IDs, {} partly visible; corner error median {:.3} px, p95 {:.3} px, max {:.3} px, bias outwards {:+.4} px (standard error {:.4}); detector median {:.0} us/pair",
            s.found,
            s.visible,
            s.detected_pct,
            s.guided,
            s.wrong_ids,
            s.partial,
            s.corner_median_px,
            s.corner_p95_px,
            s.corner_max_px,
            s.corner_bias_px,
            s.corner_bias_se_px,
            s.time_median_us
        );
        if s.visible_large_cells > 0 {
            eprintln!(
                "eval: of the visible markers whose cells image at {LARGE_CELL_PX} px or more, {}/{} found ({:.2} %)",
                s.found_large_cells,
                s.visible_large_cells,
                100.0 * s.found_large_cells as f64 / s.visible_large_cells as f64
            );
        }
        if !s.bias_by_frame.is_empty() {
            let bins: Vec<String> = s
                .bias_by_frame
                .iter()
                .map(|b| format!("{:.1} px {:+.3} ({})", b.frame_px, b.bias_px, b.markers))
                .collect();
            eprintln!(
                "eval: read markers' outward corner bias by the width of their frame (markers): {}",
                bins.join(", ")
            );
        }
    }
    Ok(())
}
