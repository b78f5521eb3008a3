//! `retroloc survey`: every marker's pose from walks under them
//! (`retroloc_core::survey`), written as a map with each marker's
//! uncertainty, and a report of what the walk could not settle.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};
use retroloc_core::detect::{Detector, DetectorConfig, GrayFrame};
use retroloc_core::map::wxyz_from_rotation;
use retroloc_core::survey::{
    CeilingPrior, Survey, SurveyConfig, SurveyFrame, check_anchors, survey,
};
use retroloc_core::{BuildingMap, CameraModel};
use retroloc_proto::MapFile;
use retroloc_proto::figures::round_decimals;
use retroloc_tools::files::{read_camera, read_map};
use retroloc_tools::pairs::{PairPaths, list_pairs, load_pair};
use retroloc_tools::recording::read_recording;
use serde::Serialize;

/// Arguments of `retroloc survey`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Every folder is one walk of <stem>_on.png / <stem>_off.png pairs, in \
stem order. Every file is one walk of detection lines (FORMATS.md §8), in line order: a \
session recording (the wearable's `--record`; an admin downloads it from \
GET /v1/buildings/{building}/recordings/{id}), or `retroloc detect`'s output. START.json holds the marker types, the floors and at least the anchors (three or \
more markers whose pose is known, held fixed); its other markers, if any, are where the walk \
starts from and are measured anew (those that moved are listed). The written map holds every \
marker surveyed, each with an `uncertainty` (one sigma of its position per axis and of its \
rotation; docs/FORMATS.md), and the start map's markers the walk did not see, as they were.

Examples:
  retroloc survey walk/ --camera camera.json --map start.json --anchors 17,100,183 -o map.json
  retroloc survey walk1/ walk2/ --camera camera.json --map current.json --anchors 17,100,183 \\
      -o map.json --truth true-map.json --json
  retroloc survey rec_3f9a1c2b7d40.ndjson --camera camera.json --map start.json --anchors 17,100,183 \\
      -o map.json"
)]
pub struct Args {
    /// One walk each: a folder of frame pairs, or a file of detection
    /// lines (FORMATS.md §8), such as a session recording the server kept.
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
    /// Camera file (camera.json, or OpenCV calibration YAML/JSON).
    #[arg(long)]
    camera: PathBuf,
    /// The start map: marker types, floors, the anchors, and any marker
    /// roughly placed.
    #[arg(long)]
    map: PathBuf,
    /// IDs of the anchors, comma-separated (three or more).
    #[arg(long, value_delimiter = ',', required = true)]
    anchors: Vec<u64>,
    /// Where to write the surveyed map.
    #[arg(short, long)]
    out: PathBuf,
    /// A map with the markers' true poses (`retroloc sim`'s map.json): the
    /// report adds each marker's error and their summary.
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Print the report as JSON on stdout (else as text on stderr).
    #[arg(long)]
    json: bool,
    /// The camera's output gamma (as `retroloc detect`).
    #[arg(long)]
    gamma: Option<f64>,
    /// Hold each floor's markers near one horizontal ceiling plane (the
    /// plane through the floor's anchors), facing down: one sigma of a
    /// marker's height about it, millimetres (a ceiling flat to a few
    /// millimetres; leave it out for a ceiling of several heights).
    #[arg(long, value_name = "SIGMA_MM")]
    ceiling_plane: Option<f64>,
    /// With --ceiling-plane: one sigma of a marker's tilt from facing
    /// straight down, degrees.
    #[arg(
        long,
        value_name = "SIGMA_DEG",
        default_value_t = 0.5,
        requires = "ceiling_plane"
    )]
    ceiling_tilt: f64,
    /// A marker whose position's one sigma exceeds this on any axis,
    /// millimetres, is too weakly constrained to place: listed, and left
    /// out of the written map (or left as the start map had it).
    #[arg(long, value_name = "MM", default_value_t = 20.0)]
    reject_sigma_mm: f64,
    /// Do not estimate the corners' bias (by default each marker type's
    /// corners may sit a fraction of a pixel out from the true ones, an
    /// unknown of the adjustment).
    #[arg(long)]
    no_corner_bias: bool,
    /// The cells' centres are fitted beside the corners with their sigmas
    /// this many times the detector's (a walk read from pairs has cells; a
    /// recording or detection lines have corners only): at their own
    /// sigmas their bias outweighs the corners, left out the markers' size
    /// rests on the corners' bias model alone (docs/ACCURACY.md, "Survey").
    #[arg(long, value_name = "F", default_value_t = 6.0)]
    cell_sigma_factor: f64,
    /// Fit the corners alone, leaving the cells' centres out.
    #[arg(long)]
    corners_only: bool,
    /// Most Levenberg–Marquardt iterations of one adjustment (without a
    /// ceiling prior a floor's bowl is a weak mode that takes many).
    #[arg(long, value_name = "N", default_value_t = SurveyConfig::default().max_iterations)]
    max_iterations: usize,
}

/// One marker of the report.
#[derive(Debug, Serialize)]
struct MarkerLine {
    id: u64,
    #[serde(rename = "type")]
    marker_type: String,
    floor: String,
    anchor: bool,
    position_m: [f64; 3],
    rotation_wxyz: [f64; 4],
    position_sigma_mm: [f64; 3],
    rotation_sigma_deg: f64,
    frames: usize,
    rms_sigmas: f64,
    distance_to_anchor_m: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    moved_mm: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    error_mm: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    rotation_error_deg: Option<f64>,
}

/// Errors against the truth, overall and by distance from the nearest
/// anchor.
#[derive(Debug, Serialize)]
struct TruthSummary {
    markers: usize,
    position_mean_mm: f64,
    position_max_mm: f64,
    rotation_mean_deg: f64,
    rotation_max_deg: f64,
    wrong_type: usize,
    by_distance: Vec<DistanceBand>,
}

#[derive(Debug, Serialize)]
struct DistanceBand {
    from_m: f64,
    to_m: f64,
    markers: usize,
    position_mean_mm: f64,
    position_max_mm: f64,
}

#[derive(Debug, Serialize)]
struct Report {
    pairs: usize,
    pairs_solved: usize,
    markers: usize,
    points: usize,
    points_dropped: usize,
    iterations: usize,
    rms_px: f64,
    variance_factor: f64,
    /// The corners' outward bias estimated by type, pixels.
    corner_bias_px: Vec<TypeBias>,
    detect_s: f64,
    survey_s: f64,
    seen_too_few: Vec<u64>,
    weakly_constrained: Vec<u64>,
    moved: Vec<MovedLine>,
    duplicates: Vec<DuplicateLine>,
    unplaced: Vec<u64>,
    too_weak: Vec<u64>,
    not_seen: Vec<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    truth: Option<TruthSummary>,
    marker_list: Vec<MarkerLine>,
}

#[derive(Debug, Serialize)]
struct TypeBias {
    #[serde(rename = "type")]
    marker_type: String,
    /// At the image centre.
    centre_px: f64,
    /// At the end of the half diagonal (a corner of the image).
    edge_px: f64,
}

#[derive(Debug, Serialize)]
struct MovedLine {
    id: u64,
    by_mm: f64,
}

#[derive(Debug, Serialize)]
struct DuplicateLine {
    id: u64,
    kept_m: [f64; 3],
    other_m: [f64; 3],
    pairs: usize,
}

/// The frames of every walk, in the order given: a folder's pairs
/// detected, a file's lines read (a session recording).
fn read_walks(
    walks: &[PathBuf],
    camera: &CameraModel,
    start: &BuildingMap,
    gamma: Option<f64>,
    known: Option<&BuildingMap>,
) -> Result<Vec<SurveyFrame>> {
    let mut frames = Vec::new();
    let mut dirs: Vec<PathBuf> = Vec::new();
    for walk in walks {
        if walk.is_file() {
            frames.extend(detect_walks(
                &std::mem::take(&mut dirs),
                camera,
                start,
                gamma,
                known,
            )?);
            frames.extend(read_recording(walk)?);
        } else {
            dirs.push(walk.clone());
        }
    }
    frames.extend(detect_walks(&dirs, camera, start, gamma, known)?);
    Ok(frames)
}

/// Detects the markers of every pair of `dirs` (any ID of the start map's
/// grids, or with `known` only its IDs), on all cores, in walk order; the
/// markers of `known`, else of the start map, in their own types.
fn detect_walks(
    dirs: &[PathBuf],
    camera: &CameraModel,
    start: &BuildingMap,
    gamma: Option<f64>,
    known: Option<&BuildingMap>,
) -> Result<Vec<SurveyFrame>> {
    if dirs.is_empty() {
        return Ok(Vec::new());
    }
    let mut pairs: Vec<PairPaths> = Vec::new();
    for dir in dirs {
        let list = list_pairs(dir).map_err(|e| anyhow!("{e}"))?;
        if list.is_empty() {
            bail!(
                "{}: no frame pairs (<stem>_on.png / <stem>_off.png)",
                dir.display()
            );
        }
        pairs.extend(list);
    }
    // The survey's geometry: thin frames from their bars, cells corrected
    // for the light (for the markers whose type a map gives).
    let mut config = DetectorConfig {
        shapes: start.shapes(),
        ..DetectorConfig::default()
    }
    .survey_grade();
    if let Some(g) = gamma {
        config.gamma = g as f32;
    }
    let workers = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(pairs.len().max(1));
    let bar = super::progress::progress_bar(
        pairs.len() as u64,
        "detecting {pos}/{len} pairs [{bar:40}] {elapsed}",
    );
    let results: Vec<Result<Vec<(usize, SurveyFrame)>>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers)
            .map(|w| {
                let (pairs, config, bar) = (&pairs, config.clone(), &bar);
                scope.spawn(move || -> Result<Vec<(usize, SurveyFrame)>> {
                    let mut detector = Detector::new(config);
                    detector.set_camera(Some(camera));
                    // A second pass reads the surveyed map's markers
                    // only, with its soft reads of faint ones.
                    match known {
                        Some(map) => detector.set_map(map),
                        None => detector.set_known_shapes(start),
                    }
                    let mut out = Vec::new();
                    for (i, p) in pairs.iter().enumerate().skip(w).step_by(workers) {
                        out.push((i, detect_one(&mut detector, camera, p)?));
                        bar.inc(1);
                    }
                    Ok(out)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(anyhow!("a detection thread failed")))
            })
            .collect()
    });
    bar.finish_and_clear();
    let mut frames: Vec<(usize, SurveyFrame)> = Vec::with_capacity(pairs.len());
    for r in results {
        frames.extend(r?);
    }
    frames.sort_by_key(|(i, _)| *i);
    Ok(frames.into_iter().map(|(_, f)| f).collect())
}

fn detect_one(detector: &mut Detector, camera: &CameraModel, p: &PairPaths) -> Result<SurveyFrame> {
    let pair = load_pair(p, Some((camera.width, camera.height))).map_err(|e| anyhow!("{e}"))?;
    let (w, h) = (pair.width as usize, pair.height as usize);
    let on = GrayFrame::packed(&pair.on, w, h).with_context(|| format!("{}", p.on.display()))?;
    let off = GrayFrame::packed(&pair.off, w, h).with_context(|| format!("{}", p.off.display()))?;
    let detections = detector
        .detect(&on, &off)
        .with_context(|| format!("{}", p.on.display()))?
        .detections
        .clone();

    Ok(SurveyFrame {
        stem: p.stem.clone(),
        detections,
    })
}

/// The written map: the survey's, each surveyed marker with its
/// uncertainty.
fn map_file(result: &Survey) -> MapFile {
    // The survey's map holds each surveyed marker's uncertainty already:
    // only the figures are rounded for the file.
    let mut file = MapFile::from_map(&result.map);
    for m in file.floors.iter_mut().flat_map(|f| f.markers.iter_mut()) {
        m.position_m = m.position_m.map(|v| round_decimals(v, 6));
        m.rotation_wxyz = m.rotation_wxyz.map(|v| round_decimals(v, 9));
        if let Some(u) = &mut m.uncertainty {
            u.position_sigma_m = u.position_sigma_m.map(|v| round_decimals(v, 6));
            u.rotation_sigma_deg = round_decimals(u.rotation_sigma_deg, 4);
        }
    }
    file
}

fn truth_summary(lines: &[MarkerLine], wrong_type: usize) -> Option<TruthSummary> {
    let scored: Vec<&MarkerLine> = lines
        .iter()
        .filter(|l| !l.anchor && l.error_mm.is_some())
        .collect();
    if scored.is_empty() {
        return None;
    }
    let stats = |v: &[&MarkerLine]| {
        let e: Vec<f64> = v.iter().filter_map(|l| l.error_mm).collect();
        (
            e.iter().sum::<f64>() / e.len().max(1) as f64,
            e.iter().copied().fold(0.0, f64::max),
        )
    };
    let (mean, max) = stats(&scored);
    let rot: Vec<f64> = scored.iter().filter_map(|l| l.rotation_error_deg).collect();
    let far = scored
        .iter()
        .map(|l| l.distance_to_anchor_m)
        .fold(0.0, f64::max);
    let band_m = 4.0;
    let by_distance = (0..=(far / band_m) as usize)
        .map(|b| {
            let (lo, hi) = (b as f64 * band_m, (b + 1) as f64 * band_m);
            let v: Vec<&MarkerLine> = scored
                .iter()
                .copied()
                .filter(|l| l.distance_to_anchor_m >= lo && l.distance_to_anchor_m < hi)
                .collect();
            let (m, x) = stats(&v);
            DistanceBand {
                from_m: lo,
                to_m: hi,
                markers: v.len(),
                position_mean_mm: round_decimals(m, 3),
                position_max_mm: round_decimals(x, 3),
            }
        })
        .filter(|b| b.markers > 0)
        .collect();
    Some(TruthSummary {
        markers: scored.len(),
        position_mean_mm: round_decimals(mean, 3),
        position_max_mm: round_decimals(max, 3),
        rotation_mean_deg: round_decimals(rot.iter().sum::<f64>() / rot.len().max(1) as f64, 4),
        rotation_max_deg: round_decimals(rot.iter().copied().fold(0.0, f64::max), 4),
        wrong_type,
        by_distance,
    })
}

fn report(
    result: &Survey,
    config: &SurveyConfig,
    truth: Option<&BuildingMap>,
    detect_s: f64,
    survey_s: f64,
) -> Report {
    let anchors: Vec<nalgebra::Vector3<f64>> = result
        .markers
        .iter()
        .filter(|m| m.anchor)
        .map(|m| m.marker.floor_from_marker.translation.vector)
        .collect();
    let mut wrong_type = 0;
    let marker_list: Vec<MarkerLine> = result
        .markers
        .iter()
        .map(|m| {
            let t = m.marker.floor_from_marker.translation.vector;
            let true_marker = truth.and_then(|tm| tm.marker(m.marker.id));
            if let Some(tm) = true_marker {
                wrong_type += usize::from(truth.is_some_and(|map| {
                    map.marker_types[tm.type_index].name
                        != result.map.marker_types[m.marker.type_index].name
                }));
            }
            MarkerLine {
                id: m.marker.id,
                marker_type: result.map.marker_types[m.marker.type_index].name.clone(),
                floor: result.map.floors[m.marker.floor_index].id.clone(),
                anchor: m.anchor,
                position_m: [t.x, t.y, t.z].map(|v| round_decimals(v, 6)),
                rotation_wxyz: wxyz_from_rotation(&m.marker.floor_from_marker.rotation)
                    .map(|v| round_decimals(v, 9)),
                position_sigma_mm: m.position_sigma_m().map(|v| round_decimals(v * 1e3, 4)),
                rotation_sigma_deg: round_decimals(m.rotation_sigma_rad().to_degrees(), 4),
                frames: m.frames,
                rms_sigmas: round_decimals(m.rms_sigmas, 3),
                distance_to_anchor_m: round_decimals(
                    anchors
                        .iter()
                        .map(|a| (a - t).xy().norm())
                        .fold(f64::INFINITY, f64::min),
                    3,
                ),
                moved_mm: m.moved_by_m().map(|d| round_decimals(d * 1e3, 3)),
                error_mm: true_marker.map(|tm| {
                    round_decimals(
                        (tm.floor_from_marker.translation.vector - t).norm() * 1e3,
                        4,
                    )
                }),
                rotation_error_deg: true_marker.map(|tm| {
                    round_decimals(
                        tm.floor_from_marker
                            .rotation
                            .angle_to(&m.marker.floor_from_marker.rotation)
                            .to_degrees(),
                        5,
                    )
                }),
            }
        })
        .collect();
    Report {
        pairs: result.frames_total,
        pairs_solved: result.frames_solved,
        markers: result.markers.len(),
        points: result.points,
        points_dropped: result.points_dropped,
        iterations: result.iterations,
        rms_px: round_decimals(result.rms_px, 4),
        variance_factor: round_decimals(result.variance_factor, 4),
        corner_bias_px: result
            .corner_bias_px
            .iter()
            .enumerate()
            .filter_map(|(t, b)| {
                let [centre, r2, r4] = (*b)?;
                Some(TypeBias {
                    marker_type: result.map.marker_types[t].name.clone(),
                    centre_px: round_decimals(centre, 4),
                    edge_px: round_decimals(centre + r2 + r4, 4),
                })
            })
            .collect(),
        detect_s: round_decimals(detect_s, 2),
        survey_s: round_decimals(survey_s, 2),
        seen_too_few: result.seen_too_few(config),
        weakly_constrained: result.weakly_constrained(config),
        moved: result
            .moved(config)
            .into_iter()
            .map(|(id, d)| MovedLine {
                id,
                by_mm: round_decimals(d * 1e3, 2),
            })
            .collect(),
        duplicates: result
            .duplicates
            .iter()
            .map(|d| DuplicateLine {
                id: d.id,
                kept_m: d.kept_m.map(|v| round_decimals(v, 3)),
                other_m: d.other_m.map(|v| round_decimals(v, 3)),
                pairs: d.frames,
            })
            .collect(),
        unplaced: result.unplaced.clone(),
        too_weak: result.too_weak.clone(),
        not_seen: result.not_seen.clone(),
        truth: truth_summary(&marker_list, wrong_type),
        marker_list,
    }
}

fn list(ids: &[u64]) -> String {
    if ids.is_empty() {
        "none".into()
    } else {
        ids.iter()
            .map(u64::to_string)
            .collect::<Vec<_>>()
            .join(", ")
    }
}

fn print_text(r: &Report, out: &Path) {
    eprintln!(
        "{} pairs ({} placed), {} markers, {} points ({} dropped as misreads), {} iterations, rms {:.3} px, variance factor {:.3}; detection {:.1} s, survey {:.1} s",
        r.pairs,
        r.pairs_solved,
        r.markers,
        r.points,
        r.points_dropped,
        r.iterations,
        r.rms_px,
        r.variance_factor,
        r.detect_s,
        r.survey_s
    );
    if !r.corner_bias_px.is_empty() {
        let b: Vec<String> = r
            .corner_bias_px
            .iter()
            .map(|b| {
                format!(
                    "{} {:+.4} px at the centre, {:+.4} px at the corners",
                    b.marker_type, b.centre_px, b.edge_px
                )
            })
            .collect();
        eprintln!("corner bias (outwards, estimated): {}", b.join(", "));
    }
    eprintln!("seen in too few pairs: {}", list(&r.seen_too_few));
    eprintln!("weakly constrained: {}", list(&r.weakly_constrained));
    let moved: Vec<String> = r
        .moved
        .iter()
        .map(|m| format!("{} by {:.1} mm", m.id, m.by_mm))
        .collect();
    eprintln!(
        "moved: {}",
        if moved.is_empty() {
            "none".into()
        } else {
            moved.join(", ")
        }
    );
    for d in &r.duplicates {
        eprintln!(
            "ID {} read in two places: kept at {:?} m, also at {:?} m in {} pairs (left out)",
            d.id, d.kept_m, d.other_m, d.pairs
        );
    }
    eprintln!("read but not placed: {}", list(&r.unplaced));
    eprintln!(
        "too weakly constrained to place (a sigma over --reject-sigma-mm): {}",
        list(&r.too_weak)
    );
    eprintln!("in the start map, not seen: {}", list(&r.not_seen));
    if let Some(t) = &r.truth {
        eprintln!(
            "against the truth ({} markers): position mean {:.3} mm, max {:.3} mm; rotation mean {:.4}°, max {:.4}°; wrong type {}",
            t.markers,
            t.position_mean_mm,
            t.position_max_mm,
            t.rotation_mean_deg,
            t.rotation_max_deg,
            t.wrong_type
        );
        for b in &t.by_distance {
            eprintln!(
                "  {:>4.0}-{:<4.0} m from an anchor: {:>4} markers, mean {:.3} mm, max {:.3} mm",
                b.from_m, b.to_m, b.markers, b.position_mean_mm, b.position_max_mm
            );
        }
    }
    eprintln!("wrote {}", out.display());
}

/// The survey's settings from the flags.
fn survey_config(args: &Args) -> Result<SurveyConfig> {
    let ceiling_plane = match args.ceiling_plane {
        None => None,
        Some(mm)
            if mm.is_finite()
                && mm > 0.0
                && args.ceiling_tilt.is_finite()
                && args.ceiling_tilt > 0.0 =>
        {
            Some(CeilingPrior {
                sigma_m: mm * 1e-3,
                sigma_rad: args.ceiling_tilt.to_radians(),
            })
        }
        Some(_) => bail!("--ceiling-plane and --ceiling-tilt must be positive numbers"),
    };
    if !(args.reject_sigma_mm.is_finite() && args.reject_sigma_mm > 0.0) {
        bail!("--reject-sigma-mm must be a positive number");
    }
    if !(args.cell_sigma_factor.is_finite() && args.cell_sigma_factor > 0.0) {
        bail!(
            "--cell-sigma-factor must be a positive number (--corners-only leaves the cells out)"
        );
    }
    Ok(SurveyConfig {
        estimate_corner_bias: !args.no_corner_bias,
        cell_sigma_factor: (!args.corners_only).then_some(args.cell_sigma_factor),
        reject_sigma_m: args.reject_sigma_mm * 1e-3,
        ceiling_plane,
        max_iterations: args.max_iterations.max(1),
        ..SurveyConfig::default()
    })
}

/// Runs `retroloc survey`.
pub fn run(args: &Args, out: &mut dyn Write) -> Result<()> {
    let gamma = super::checked_gamma(args.gamma)?;
    let start = read_map(&args.map)?;
    let camera = super::with_gamma_flag(read_camera(&args.camera)?, gamma)?;
    let truth = args.truth.as_deref().map(read_map).transpose()?;
    check_anchors(&start, &args.anchors).with_context(|| args.map.display().to_string())?;
    let config = survey_config(args)?;
    let started = Instant::now();
    let frames = read_walks(&args.dirs, &camera, &start, gamma, None)?;
    let mut detect_s = started.elapsed().as_secs_f64();
    let started = Instant::now();
    let mut result = survey(&start, &camera, &frames, &args.anchors, &config)?;
    let mut survey_s = started.elapsed().as_secs_f64();
    // A second pass over the pair folders with the surveyed map: each
    // marker's type is then known, so the detector places a thin frame's
    // sides from its bars (docs/ACCURACY.md, "Survey").
    if args.dirs.iter().any(|d| !d.is_file()) {
        let started = Instant::now();
        let frames = read_walks(&args.dirs, &camera, &start, gamma, Some(&result.map))?;
        detect_s += started.elapsed().as_secs_f64();
        let started = Instant::now();
        result = survey(&start, &camera, &frames, &args.anchors, &config)?;
        survey_s += started.elapsed().as_secs_f64();
    }
    let text = serde_json::to_string_pretty(&map_file(&result))?;
    std::fs::write(&args.out, text + "\n")
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    let r = report(&result, &config, truth.as_ref(), detect_s, survey_s);
    if args.json {
        serde_json::to_writer(&mut *out, &r)?;
        writeln!(out)?;
    } else {
        print_text(&r, &args.out);
    }
    Ok(())
}
