//! Writing a run to disk: `map.json` and `camera.json` (perturbed when
//! asked), then for every frame `NNNNNN_on.png`, `NNNNNN_off.png` and
//! `NNNNNN.json` (FORMATS.md §5, §7), rendered in parallel.

use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use retroloc_core::camera::DEFAULT_GAMMA;
use retroloc_proto::{CameraFile, MapFile};
use serde::Serialize;

use crate::error::SimError;
use crate::frame::RenderedPair;
use crate::perturb::{perturb_camera, perturb_map};
use crate::rays::{RayTable, splitmix64};
use crate::scene::Scene;

/// How to write a run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOptions {
    /// Number of pairs; `None` = the scene's default.
    pub frames: Option<usize>,
    /// Seed of every random choice (same seed, same bytes).
    pub seed: u64,
    /// Standard deviation of the marker placement error written to
    /// `map.json`, per coordinate, millimetres (0 = exact).
    pub map_error_mm: f64,
    /// Calibration error written to `camera.json`, percent of the focal
    /// length (0 = exact; see [`perturb_camera`]).
    pub focal_error_pct: f64,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            frames: None,
            seed: 1,
            map_error_mm: 0.0,
            focal_error_pct: 0.0,
        }
    }
}

/// What a run wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunSummary {
    /// Pairs written.
    pub pairs: usize,
    /// Markers in the truth files, summed over the pairs.
    pub visible_markers: usize,
    /// Markers listed as occluded, summed over the pairs.
    pub occluded_markers: usize,
}

/// The stem of frame `index` (`000042`).
pub fn stem(index: usize) -> String {
    format!("{index:06}")
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> SimError + '_ {
    move |source| SimError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<(), SimError> {
    let mut text = serde_json::to_string_pretty(value).map_err(|e| SimError::Json {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    text.push('\n');
    std::fs::write(path, text).map_err(io_error(path))
}

fn write_png(path: &Path, width: u32, height: u32, pixels: &[u8]) -> Result<(), SimError> {
    image::save_buffer_with_format(
        path,
        pixels,
        width,
        height,
        image::ExtendedColorType::L8,
        image::ImageFormat::Png,
    )
    .map_err(|e| SimError::Image {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Writes one rendered pair as `<stem>_on.png`, `<stem>_off.png`, `<stem>.json`.
pub fn write_pair(out_dir: &Path, pair: &RenderedPair) -> Result<(), SimError> {
    let s = stem(pair.index);
    let path = |suffix: &str| -> PathBuf { out_dir.join(format!("{s}{suffix}")) };
    write_png(&path("_on.png"), pair.width, pair.height, &pair.on)?;
    write_png(&path("_off.png"), pair.width, pair.height, &pair.off)?;
    write_json(&path(".json"), &pair.truth)
}

/// The frame index of a file this module writes (`000042_on.png`,
/// `000042_off.png`, `000042.json`), or `None` for any other name.
fn pair_file_index(name: &str) -> Option<usize> {
    let stem = name
        .strip_suffix("_on.png")
        .or_else(|| name.strip_suffix("_off.png"))
        .or_else(|| name.strip_suffix(".json"))?;
    if stem.len() < 6 || !stem.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    stem.parse().ok()
}

/// Removes pair files of an earlier, longer run (indices `>= total`), so
/// the directory holds exactly this run's pairs. Other files are left alone.
fn remove_stale_pairs(out_dir: &Path, total: usize) -> Result<(), SimError> {
    let entries = std::fs::read_dir(out_dir).map_err(io_error(out_dir))?;
    for entry in entries {
        let entry = entry.map_err(io_error(out_dir))?;
        let name = entry.file_name();
        let Some(index) = name.to_str().and_then(pair_file_index) else {
            continue;
        };
        if index >= total {
            let path = entry.path();
            std::fs::remove_file(&path).map_err(io_error(&path))?;
        }
    }
    Ok(())
}

/// Renders and writes a run of `scene` into `out_dir` (created if needed).
/// Pair files of an earlier run beyond this run's length are removed, so a
/// directory never mixes runs. `progress(done, total)` is called on this
/// thread as pairs complete.
pub fn write_run(
    scene: &Scene,
    out_dir: &Path,
    opts: &RunOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<RunSummary, SimError> {
    std::fs::create_dir_all(out_dir).map_err(io_error(out_dir))?;
    let mut rng = ChaCha8Rng::seed_from_u64(splitmix64(opts.seed ^ 0xCA11_B8A7_E000_0001));
    let map = perturb_map(&scene.map, opts.map_error_mm, &mut rng);
    let camera = perturb_camera(&scene.camera, opts.focal_error_pct, &mut rng).map_err(|e| {
        SimError::Perturbation {
            pct: opts.focal_error_pct,
            message: e.to_string(),
        }
    })?;
    write_json(&out_dir.join("map.json"), &MapFile::from_map(&map))?;
    // The sensor's gamma goes into the camera file when it is not the
    // detector's default 2.2, so `detect`, `locate` and the server
    // linearize these frames right without a flag.
    let mut camera_file = CameraFile::from_model(&camera);
    if (scene.conditions.sensor.gamma - DEFAULT_GAMMA).abs() > 1e-9 {
        camera_file.gamma = Some(scene.conditions.sensor.gamma);
    }
    write_json(&out_dir.join("camera.json"), &camera_file)?;

    let total = opts.frames.unwrap_or_else(|| scene.default_frames());
    remove_stale_pairs(out_dir, total)?;
    let table = RayTable::shared(&scene.camera, scene.conditions.supersampling);
    let mut summary = RunSummary {
        pairs: 0,
        visible_markers: 0,
        occluded_markers: 0,
    };
    progress(0, total);
    // Batches of a few frames per thread: parallel, yet progress is
    // reported from this thread.
    let batch = (2 * rayon::current_num_threads()).max(1);
    let indices: Vec<usize> = (0..total).collect();
    for chunk in indices.chunks(batch) {
        let counts = chunk
            .par_iter()
            .map(|&i| {
                let pair = scene.render_pair_with(&table, i, opts.seed)?;
                write_pair(out_dir, &pair)?;
                Ok((pair.truth.markers.len(), pair.truth.occluded.len()))
            })
            .collect::<Result<Vec<(usize, usize)>, SimError>>()?;
        for (visible, occluded) in counts {
            summary.pairs += 1;
            summary.visible_markers += visible;
            summary.occluded_markers += occluded;
        }
        progress(summary.pairs, total);
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_files_are_recognised_by_name() {
        assert_eq!(pair_file_index("000042_on.png"), Some(42));
        assert_eq!(pair_file_index("000042_off.png"), Some(42));
        assert_eq!(pair_file_index("1000000.json"), Some(1_000_000));
        assert_eq!(pair_file_index("map.json"), None);
        assert_eq!(pair_file_index("00042_on.png"), None);
        assert_eq!(pair_file_index("frame1_on.png"), None);
    }
}
