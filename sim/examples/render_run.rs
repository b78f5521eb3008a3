//! Renders a run of a scene into a directory and prints its summary:
//! `cargo run -p retroloc-sim --example render_run -- SCENE OUTDIR [FRAMES] [SEED]`.

use std::path::PathBuf;
use std::time::Instant;

use retroloc_sim::{RunOptions, Scene, write_run};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let scene_name = args.first().map_or("paper", String::as_str);
    let out = PathBuf::from(args.get(1).map_or("sim-out", String::as_str));
    let frames = args.get(2).map(|s| s.parse()).transpose()?;
    let seed = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let scene = Scene::load(scene_name)?;
    let opts = RunOptions {
        frames,
        seed,
        ..RunOptions::default()
    };
    let start = Instant::now();
    let summary = write_run(&scene, &out, &opts, &mut |done, total| {
        eprint!("\r{done}/{total}");
    })?;
    eprintln!();
    println!(
        "{} pairs, {} visible markers, {} occluded, in {:.2} s",
        summary.pairs,
        summary.visible_markers,
        summary.occluded_markers,
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
