//! `retroloc coverage` (how well an existing map's markers cover each
//! floor) and `retroloc plan` (where to put markers on a floor, a rectangle
//! or a GeoJSON outline, to reach a coverage target with the fewest): both report, per floor, the
//! share of the floor where at least 1, 2 and 3 markers are read at the
//! worst of the wearer's heights and tilts (`retroloc_core::coverage`), and
//! can draw it as a PNG heat map.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use nalgebra::{Isometry3, Translation3};
use retroloc_core::coverage::{Coverage, Outline, Viewing, floor_coverage_within, marker_extent};
use retroloc_core::map::{Floor, NamedMarkerType, PlacedMarker, rotation_from_wxyz};
use retroloc_core::{BuildingMap, CameraModel, CellGrid, MarkerType};
use retroloc_proto::MapFile;
use retroloc_tools::files::{read_camera, read_map};
use serde::Serialize;

/// How the wearer holds the camera, shared by both commands.
#[derive(Debug, clap::Args)]
pub struct ViewingArgs {
    /// Lowest and highest camera height above the floor, metres.
    #[arg(long, value_delimiter = ',', default_values_t = [1.2, 1.9])]
    heights_m: Vec<f64>,
    /// Largest tilt of the camera from straight up, degrees (the worst of 8
    /// directions counts).
    #[arg(long, default_value_t = 25.0)]
    tilt_deg: f64,
    /// Grid step of the coverage, metres.
    #[arg(long, default_value_t = 0.1)]
    step_m: f64,
}

impl ViewingArgs {
    fn viewing(&self) -> Result<Viewing> {
        let &[lo, hi] = self.heights_m.as_slice() else {
            bail!("--heights-m takes two heights, low then high (1.2,1.9)");
        };
        if !(lo.is_finite() && hi.is_finite() && 0.0 < lo && lo <= hi) {
            bail!("--heights-m must be two heights, low then high, above 0 (not {lo},{hi})");
        }
        if !(0.0..=80.0).contains(&self.tilt_deg) {
            bail!(
                "--tilt-deg must lie between 0 and 80, not {}",
                self.tilt_deg
            );
        }
        if !(0.01..=5.0).contains(&self.step_m) {
            bail!("--step-m must lie between 0.01 and 5, not {}", self.step_m);
        }
        Ok(Viewing {
            heights_m: [lo, hi],
            max_tilt_deg: self.tilt_deg,
        })
    }
}

/// Arguments of `retroloc coverage`.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
A marker counts as read where it faces the camera, lies wholly in the image (8 px from its \
border) and its cells are 2.5 px or more, at the worst of the heights and tilts given: the \
lowest and highest camera, upright and tilted in 8 directions, the image turned 0 and 45 \
degrees. Each floor is looked at over its markers' extent grown by 1 m.

Example:
  retroloc coverage map.json --camera camera.json --heatmap coverage.png")]
pub struct CoverageArgs {
    /// The building map (map.json).
    map: PathBuf,
    /// Camera file (camera.json, or OpenCV calibration YAML/JSON).
    #[arg(long)]
    camera: PathBuf,
    #[command(flatten)]
    viewing: ViewingArgs,
    /// The area to look at, `x0,y0,x1,y1` in the floor frame, metres
    /// (every floor); default: each floor's markers' extent grown by 1 m.
    #[arg(long, value_delimiter = ',', value_name = "X0,Y0,X1,Y1")]
    area_m: Option<Vec<f64>>,
    /// A floor's outline (GeoJSON in metres, as `plan --outline`): its
    /// coverage is counted over the floor inside it. `FLOOR=FILE` for a
    /// floor of several; `FILE` alone for a map of one floor. Repeatable.
    #[arg(long, value_name = "[FLOOR=]GEOJSON", conflicts_with = "area_m")]
    outline: Vec<String>,
    /// Write a heat map of each floor: FILE for one floor, FILE with the
    /// floor's ID before the extension for several.
    #[arg(long, value_name = "FILE")]
    heatmap: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Arguments of `retroloc plan`.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
The floor is a rectangle from (0, 0) (--width-m, --depth-m) or a GeoJSON outline in metres \
(--outline: a Polygon or MultiPolygon, bare or in a Feature or FeatureCollection, its holes off \
the floor). Markers go on a square grid on the ceiling, facing down, centred on the floor's \
extent, wherever the grid point is over the floor; plan tries spacings from 4 m down by 5 cm \
and keeps the widest (the fewest markers) whose coverage with at least --min-markers markers \
reaches --target-pct of the floor. IDs are chosen far apart (retroloc ids).

Examples:
  retroloc plan --width-m 12 --depth-m 8 --ceiling-m 2.7 --camera camera.json -o map.json
  retroloc plan --outline floor.geojson --ceiling-m 3 --camera camera.json -o map.json")]
pub struct PlanArgs {
    /// Floor width along x, metres.
    #[arg(long, required_unless_present = "outline", requires = "depth_m")]
    width_m: Option<f64>,
    /// Floor depth along y, metres.
    #[arg(long, required_unless_present = "outline", requires = "width_m")]
    depth_m: Option<f64>,
    /// The floor's outline: GeoJSON, coordinates in metres in the floor's
    /// frame (instead of --width-m and --depth-m).
    #[arg(long, value_name = "GEOJSON", conflicts_with_all = ["width_m", "depth_m"])]
    outline: Option<PathBuf>,
    /// Ceiling height above the floor, metres.
    #[arg(long)]
    ceiling_m: f64,
    /// Camera file (camera.json, or OpenCV calibration YAML/JSON).
    #[arg(long)]
    camera: PathBuf,
    /// Marker types: `small` (16 cm, 1 cm cells), `large` (28 cm, 2 cm
    /// cells), or both, comma-separated (`small,large`: alternating like a
    /// chequerboard).
    #[arg(long, default_value = "small", value_delimiter = ',')]
    marker: Vec<String>,
    /// Least markers read at every point counted as covered.
    #[arg(long, default_value_t = 2)]
    min_markers: usize,
    /// Share of the floor that must be covered, percent.
    #[arg(long, default_value_t = 95.0)]
    target_pct: f64,
    /// Building identifier of the map.
    #[arg(long, default_value = "planned")]
    building: String,
    #[command(flatten)]
    viewing: ViewingArgs,
    /// Where to write the map.
    #[arg(short = 'o', long)]
    out: PathBuf,
    /// Write the chosen layout's heat map.
    #[arg(long, value_name = "FILE")]
    heatmap: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// One floor's figures.
#[derive(Debug, Serialize)]
struct FloorReport {
    floor: String,
    markers: usize,
    area_m2: f64,
    markers_per_m2: f64,
    /// Shares covered by at least 1, 2 and 3 markers, percent.
    at_least_1_pct: f64,
    at_least_2_pct: f64,
    at_least_3_pct: f64,
    points: usize,
}

/// `area_m2`: the floor's (default: the coverage's rectangle).
fn report(
    map: &BuildingMap,
    floor_index: usize,
    c: &Coverage,
    area_m2: Option<f64>,
) -> FloorReport {
    let [x0, y0, x1, y1] = c.area_m;
    let area = area_m2.unwrap_or((x1 - x0) * (y1 - y0));
    let markers = map
        .markers
        .iter()
        .filter(|m| m.floor_index == floor_index)
        .count();
    let pct = |k| (c.share_at_least(k) * 1000.0).round() / 10.0;
    FloorReport {
        floor: map.floors[floor_index].id.clone(),
        markers,
        area_m2: (area * 100.0).round() / 100.0,
        markers_per_m2: (markers as f64 / area.max(1e-9) * 1000.0).round() / 1000.0,
        at_least_1_pct: pct(1),
        at_least_2_pct: pct(2),
        at_least_3_pct: pct(3),
        points: c.points_on_floor(),
    }
}

fn print_reports(reports: &[FloorReport], json: bool, out: &mut dyn Write) -> Result<()> {
    if json {
        writeln!(
            out,
            "{}",
            serde_json::to_string(&serde_json::json!({ "floors": reports }))?
        )?;
        return Ok(());
    }
    for r in reports {
        writeln!(
            out,
            "floor {}: {} markers over {:.1} m² ({:.3} per m²); read by ≥1: {:.1} %, ≥2: {:.1} %, ≥3: {:.1} % of {} points",
            r.floor,
            r.markers,
            r.area_m2,
            r.markers_per_m2,
            r.at_least_1_pct,
            r.at_least_2_pct,
            r.at_least_3_pct,
            r.points
        )?;
    }
    Ok(())
}

/// The heat map of a coverage: one square of 8 px a grid point, red where
/// no marker reads, orange for 1, yellow for 2, green for 3 or more, light
/// grey off the floor.
fn write_heatmap(path: &Path, c: &Coverage) -> Result<()> {
    const PX: u32 = 8;
    let (w, h) = (c.columns as u32 * PX, c.rows as u32 * PX);
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        // Row 0 is y0: drawn at the bottom, as on a plan.
        let (col, row) = ((x / PX) as usize, c.rows - 1 - (y / PX) as usize);
        let k = row * c.columns + col;
        if !c.on_floor[k] {
            // Off the floor (outside its outline): light grey.
            return image::Rgb([225, 225, 225]);
        }
        image::Rgb(match c.counts[k] {
            0 => [200, 40, 40],
            1 => [240, 150, 40],
            2 => [230, 220, 60],
            _ => [60, 170, 80],
        })
    });
    img.save(path)
        .with_context(|| format!("writing the heat map {}", path.display()))
}

/// `FILE` for one floor; `FILE` with `-<floor>` before its extension for
/// several.
fn heatmap_path(path: &Path, floor: &str, floors: usize) -> PathBuf {
    if floors == 1 {
        return path.to_path_buf();
    }
    let stem = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("coverage");
    let ext = path.extension().and_then(|s| s.to_str()).unwrap_or("png");
    path.with_file_name(format!("{stem}-{floor}.{ext}"))
}

/// Runs `retroloc coverage`.
pub fn run_coverage(args: &CoverageArgs, out: &mut dyn Write) -> Result<()> {
    let viewing = args.viewing.viewing()?;
    let area_flag = match args.area_m.as_deref() {
        None => None,
        Some(&[x0, y0, x1, y1])
            if x0 < x1 && y0 < y1 && [x0, y0, x1, y1].iter().all(|v| v.is_finite()) =>
        {
            Some([x0, y0, x1, y1])
        }
        Some(other) => bail!("--area-m takes x0,y0,x1,y1 with x0 < x1 and y0 < y1, not {other:?}"),
    };
    let map = read_map(&args.map)?;
    let camera = read_camera(&args.camera)?;
    let mut outlines: Vec<Option<Outline>> = vec![None; map.floors.len()];
    for spec in &args.outline {
        let (fi, path) = match spec.split_once('=') {
            Some((floor, path)) => {
                let fi = map
                    .floors
                    .iter()
                    .position(|f| f.id == floor)
                    .with_context(|| format!("--outline {spec}: the map has no floor {floor:?}"))?;
                (fi, path)
            }
            None if map.floors.len() == 1 => (0, spec.as_str()),
            None => bail!(
                "--outline {spec}: the map has {} floors; name one (--outline FLOOR=FILE)",
                map.floors.len()
            ),
        };
        outlines[fi] = Some(read_outline(Path::new(path))?);
    }
    let mut reports = Vec::new();
    for (fi, outline) in outlines.iter().enumerate() {
        let outline = outline.as_ref();
        let Some(area) = outline
            .map(Outline::extent)
            .or(area_flag)
            .or_else(|| marker_extent(&map, fi, 1.0))
        else {
            continue;
        };
        let c = floor_coverage_within(
            &map,
            &camera,
            fi,
            &viewing,
            area,
            args.viewing.step_m,
            outline,
        );
        if let Some(path) = &args.heatmap {
            write_heatmap(
                &heatmap_path(path, &map.floors[fi].id, map.floors.len()),
                &c,
            )?;
        }
        reports.push(report(&map, fi, &c, outline.map(Outline::area_m2)));
    }
    if reports.is_empty() {
        bail!("{}: the map has no markers", args.map.display());
    }
    print_reports(&reports, args.json, out)
}

/// Reads a floor's outline (GeoJSON in metres).
fn read_outline(path: &Path) -> Result<Outline> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    retroloc_proto::outline::parse_outline(&text).with_context(|| path.display().to_string())
}

/// The floor to plan: its extent `[x0, y0, x1, y1]` and, unless it is
/// the whole rectangle, its outline.
struct PlanFloor {
    extent: [f64; 4],
    outline: Option<Outline>,
}

impl PlanFloor {
    fn from_args(args: &PlanArgs) -> Result<PlanFloor> {
        if let Some(path) = &args.outline {
            let outline = read_outline(path)?;
            let extent = outline.extent();
            if extent[2] - extent[0] > 500.0 || extent[3] - extent[1] > 500.0 {
                bail!("{}: the outline is over 500 m across", path.display());
            }
            return Ok(PlanFloor {
                extent,
                outline: Some(outline),
            });
        }
        let (w, d) = (args.width_m.unwrap_or(0.0), args.depth_m.unwrap_or(0.0));
        for (name, v) in [("--width-m", w), ("--depth-m", d)] {
            if !(0.5..=500.0).contains(&v) {
                bail!("{name} must lie between 0.5 and 500 m, not {v}");
            }
        }
        Ok(PlanFloor {
            extent: [0.0, 0.0, w, d],
            outline: None,
        })
    }

    fn contains(&self, x: f64, y: f64) -> bool {
        self.outline.as_ref().is_none_or(|o| o.contains(x, y))
    }

    /// The floor's area, square metres.
    fn area_m2(&self) -> f64 {
        let [x0, y0, x1, y1] = self.extent;
        self.outline
            .as_ref()
            .map_or((x1 - x0) * (y1 - y0), Outline::area_m2)
    }
}

/// A one-floor map with markers of `types` every `spacing_m` on a ceiling
/// `ceiling_m` high over the floor, the grid centred on its extent, a
/// marker wherever a grid point is over the floor, the types alternating
/// like a chequerboard; `None` when the grid needs more markers than `ids`.
fn layout(
    args: &PlanArgs,
    floor: &PlanFloor,
    types: &[NamedMarkerType],
    spacing_m: f64,
    ids: &[u64],
) -> Option<BuildingMap> {
    let [ex0, ey0, ex1, ey1] = floor.extent;
    let (width, depth) = (ex1 - ex0, ey1 - ey0);
    let (nx, ny) = (
        (width / spacing_m).floor() as usize + 1,
        (depth / spacing_m).floor() as usize + 1,
    );
    let (x0, y0) = (
        ex0 + (width - (nx - 1) as f64 * spacing_m) / 2.0,
        ey0 + (depth - (ny - 1) as f64 * spacing_m) / 2.0,
    );
    let points: Vec<(f64, f64, usize)> = (0..ny)
        .flat_map(|j| {
            (0..nx).map(move |i| (x0 + i as f64 * spacing_m, y0 + j as f64 * spacing_m, i + j))
        })
        .filter(|&(x, y, _)| floor.contains(x, y))
        .collect();
    if points.len() > ids.len() || points.is_empty() {
        return None;
    }
    let facing_down = rotation_from_wxyz([0.0, 1.0, 0.0, 0.0]);
    let mut markers = Vec::with_capacity(points.len());
    for &(x, y, parity) in &points {
        let id = ids[markers.len()];
        let type_index = parity % types.len();
        markers.push(PlacedMarker {
            id,
            type_index,
            floor_index: 0,
            floor_from_marker: Isometry3::from_parts(
                Translation3::new(x, y, args.ceiling_m),
                facing_down,
            ),
            cells: CellGrid::encode(types[type_index].shape.grid, id).ok()?,
            uncertainty: None,
        });
    }
    Some(BuildingMap::new(
        args.building.clone(),
        String::new(),
        types.to_vec(),
        vec![Floor {
            id: "1F".into(),
            name: String::new(),
            ordinal: 0,
            elevation_m: 0.0,
            zones: Vec::new(),
        }],
        markers,
    ))
}

/// Runs `retroloc plan`.
pub fn run_plan(args: &PlanArgs, out: &mut dyn Write) -> Result<()> {
    let viewing = args.viewing.viewing()?;
    let floor = PlanFloor::from_args(args)?;
    if !(args.ceiling_m > viewing.heights_m[1] && args.ceiling_m <= 50.0) {
        bail!(
            "--ceiling-m must lie above the highest camera ({} m) and at most 50 m",
            viewing.heights_m[1]
        );
    }
    if !(1..=10).contains(&args.min_markers) || !(1.0..=100.0).contains(&args.target_pct) {
        bail!("--min-markers must lie between 1 and 10 and --target-pct between 1 and 100");
    }
    let mut types: Vec<NamedMarkerType> = Vec::new();
    for name in &args.marker {
        let shape = match name.as_str() {
            "small" => MarkerType::SMALL,
            "large" => MarkerType::LARGE,
            other => bail!("--marker must be small, large or small,large, not {other:?}"),
        };
        if types.iter().any(|t| t.name == *name) {
            bail!("--marker names {name:?} twice");
        }
        types.push(NamedMarkerType {
            name: name.clone(),
            shape,
        });
    }
    // Both types are of grid 4: one set of far-apart IDs serves them.
    let grid = types[0].shape.grid;
    let camera: CameraModel = read_camera(&args.camera)?;
    let ids = retroloc_core::ids::choose_far_apart(grid, 4096, 3, 1 << 20)?;
    let area = floor.extent;
    let target = args.target_pct / 100.0;
    let mut best = None;
    // From wide to narrow: the first spacing that reaches the target has
    // the fewest markers.
    let mut spacing = 4.0;
    while spacing >= 0.25 {
        if let Some(map) = layout(args, &floor, &types, spacing, &ids) {
            let c = floor_coverage_within(
                &map,
                &camera,
                0,
                &viewing,
                area,
                args.viewing.step_m,
                floor.outline.as_ref(),
            );
            if c.share_at_least(args.min_markers) >= target {
                best = Some((spacing, map, c));
                break;
            }
        }
        spacing = ((spacing - 0.05) * 100.0).round() / 100.0;
    }
    let Some((spacing, map, c)) = best else {
        bail!(
            "no spacing from 4 m to 0.25 m covers {} % of the floor with {} markers at this camera, height and tilt (with at most {} far-apart IDs of grid {}): try --marker large, a lower --target-pct or --min-markers, or a smaller --tilt-deg",
            args.target_pct,
            args.min_markers,
            ids.len(),
            grid
        );
    };
    let text = serde_json::to_string_pretty(&MapFile::from_map(&map))?;
    std::fs::write(&args.out, text + "\n")
        .with_context(|| format!("writing {}", args.out.display()))?;
    if let Some(path) = &args.heatmap {
        write_heatmap(path, &c)?;
    }
    let r = report(&map, 0, &c, Some(floor.area_m2()));
    if args.json {
        writeln!(
            out,
            "{}",
            serde_json::to_string(&serde_json::json!({ "spacing_m": spacing, "floor": r }))?
        )?;
    } else {
        writeln!(out, "spacing {spacing:.2} m: wrote {}", args.out.display())?;
        print_reports(&[r], false, out)?;
    }
    Ok(())
}
