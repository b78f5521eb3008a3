//! Times the ray table and one pair of a scene:
//! `cargo run -p retroloc-sim --example timing -- [SCENE]`.

use std::time::Instant;

use retroloc_sim::{RayTable, Scene};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let name = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "paper".to_string());
    let scene = Scene::load(&name)?;
    let start = Instant::now();
    let table = RayTable::build(&scene.camera, scene.conditions.supersampling);
    println!("ray table: {:.3} s", start.elapsed().as_secs_f64());
    for i in 0..3 {
        let start = Instant::now();
        let pair = scene.render_pair_with(&table, i, 7)?;
        println!(
            "pair {i}: {:.3} s, {} markers",
            start.elapsed().as_secs_f64(),
            pair.truth.markers.len()
        );
    }
    Ok(())
}
