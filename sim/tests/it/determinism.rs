//! Same seed, same bytes (whatever the thread count); different seeds differ.

use retroloc_sim::Scene;

fn render_in_pool(
    scene: &Scene,
    threads: usize,
    index: usize,
    seed: u64,
) -> retroloc_sim::RenderedPair {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(|| scene.render_pair(index, seed).unwrap())
}

#[test]
fn same_seed_same_bytes_on_any_number_of_threads() {
    let scene = Scene::builtin("hostile").unwrap();
    let a = render_in_pool(&scene, 1, 4, 42);
    let b = render_in_pool(&scene, 3, 4, 42);
    assert!(
        a.on == b.on && a.off == b.off,
        "pixels differ between 1 and 3 threads"
    );
    assert_eq!(a.truth, b.truth);
    let c = scene.render_pair(4, 42).unwrap();
    assert!(a.on == c.on && a.off == c.off);
}

#[test]
fn different_seeds_differ() {
    let scene = Scene::builtin("paper").unwrap();
    let a = scene.render_pair(3, 1).unwrap();
    let b = scene.render_pair(3, 2).unwrap();
    let differing = a.on.iter().zip(&b.on).filter(|(x, y)| x != y).count();
    assert!(differing > a.on.len() / 4, "only {differing} pixels differ");
    assert!(a.off != b.off);
    // The walk itself does not depend on the seed; the noise does.
    assert_eq!(a.truth.position_m, b.truth.position_m);
    // Random poses do.
    let two = Scene::builtin("two-floor").unwrap();
    assert_ne!(two.pose(3, 1).unwrap(), two.pose(3, 2).unwrap());
    // Frames differ from each other.
    let c = scene.render_pair(4, 1).unwrap();
    assert_ne!(a.truth.position_m, c.truth.position_m);
}
