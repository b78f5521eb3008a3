//! `retroloc sim`: render a scene's LED-on/LED-off frame pairs with ground
//! truth into a directory (FORMATS.md §5, §7), over `retroloc_sim`.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Result, bail};
use retroloc_sim::{RunOptions, Scene, write_run};

/// Arguments of `retroloc sim`.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
OUTDIR receives <stem>_on.png, <stem>_off.png and <stem>.json (the ground truth) per pair, \
plus the map.json and camera.json a localizer should use (perturbed by --map-error-mm and \
--focal-error-pct, while the truth stays exact). The same seed gives the same bytes.

Examples:
  retroloc sim paper out/paper --frames 20
  retroloc sim my-scene.json out/mine --seed 7 --map-error-mm 5
  retroloc sim hostile --print-scene > my-scene.json
  retroloc sim --list")]
pub struct Args {
    /// A built-in scene (see --list) or a scene file.
    #[arg(required_unless_present = "list")]
    scene: Option<String>,
    /// Directory to write into (created if needed).
    #[arg(required_unless_present_any = ["list", "print_scene"])]
    out_dir: Option<PathBuf>,
    /// Number of pairs [default: the scene's own].
    #[arg(long)]
    frames: Option<usize>,
    /// Seed of every random choice.
    #[arg(long, default_value_t = RunOptions::default().seed)]
    seed: u64,
    /// Standard deviation of the marker placement error in the written
    /// map.json, per coordinate, millimetres.
    #[arg(long, default_value_t = 0.0)]
    map_error_mm: f64,
    /// Calibration error of the written camera.json, percent of the focal
    /// length.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    focal_error_pct: f64,
    /// Print the names of the built-in scenes and exit.
    #[arg(long)]
    list: bool,
    /// Print SCENE as a scene file (JSON, docs/SIM.md) and exit: a start
    /// for a scene of your own.
    #[arg(long)]
    print_scene: bool,
}

/// Runs `retroloc sim`.
pub fn run(args: &Args, out: &mut dyn Write) -> Result<()> {
    if args.list {
        for name in Scene::builtin_names() {
            writeln!(out, "{name}")?;
        }
        return Ok(());
    }
    if args.print_scene {
        let Some(scene_name) = &args.scene else {
            bail!("--print-scene needs SCENE");
        };
        let file = Scene::load(scene_name)?.to_file();
        serde_json::to_writer_pretty(&mut *out, &file)?;
        writeln!(out)?;
        return Ok(());
    }
    let (Some(scene_name), Some(out_dir)) = (&args.scene, &args.out_dir) else {
        bail!("give SCENE and OUTDIR, or --list");
    };
    if args.frames == Some(0) {
        bail!("--frames must be at least 1");
    }
    if !(args.map_error_mm.is_finite() && args.map_error_mm >= 0.0) {
        bail!(
            "--map-error-mm must be a non-negative number of millimetres, got {}",
            args.map_error_mm
        );
    }
    if !args.focal_error_pct.is_finite() {
        bail!(
            "--focal-error-pct must be a finite number, got {}",
            args.focal_error_pct
        );
    }
    let scene = Scene::load(scene_name)?;
    let opts = RunOptions {
        frames: args.frames,
        seed: args.seed,
        map_error_mm: args.map_error_mm,
        focal_error_pct: args.focal_error_pct,
    };
    let bar = super::progress::progress_bar(
        0,
        "rendering {pos}/{len} pairs [{bar:40}] {elapsed} (eta {eta})",
    );
    let mut progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let result = write_run(&scene, out_dir, &opts, &mut progress);
    bar.finish_and_clear();
    let summary = result?;
    let per_pair = if summary.pairs == 0 {
        0.0
    } else {
        summary.visible_markers as f64 / summary.pairs as f64
    };
    writeln!(
        out,
        "scene {}: {} pairs written to {} ({} marker sightings, {per_pair:.1} per pair; {} occluded)",
        scene.name,
        summary.pairs,
        out_dir.display(),
        summary.visible_markers,
        summary.occluded_markers,
    )?;
    Ok(())
}
