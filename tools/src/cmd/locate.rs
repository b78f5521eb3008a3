//! `retroloc locate`: the camera's fix (floor, position, orientation) for
//! every pair of a folder as JSON lines (FORMATS.md §6), each pair alone or
//! as one user's tracked stream, scored against the ground truth on demand.

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};
use nalgebra::Isometry3;
use retroloc_core::BuildingMap;
use retroloc_core::detect::{GrayFrame, ThinFrames};
use retroloc_core::locator::{Locator, LocatorConfig};
use retroloc_core::map::wxyz_from_rotation;
use retroloc_core::pose::{DroppedMarker, Fix, NoFix, SolverConfig};
use retroloc_core::smooth::{MeasuredPosition, SmootherConfig, TrackedPair, smooth_recording};
use retroloc_core::track::{FixUse, TrackState, TrackerConfig};
use retroloc_proto::LocateLine;
use retroloc_proto::figures::{
    LINE_QUATERNION_DECIMALS, METRE_DECIMALS, PIXEL_DECIMALS, round_decimals,
};
use retroloc_proto::locate::DroppedLine;
use retroloc_tools::files::{read_camera, read_map, read_truth};
use retroloc_tools::locate_eval::LocateScore;
use retroloc_tools::pairs::{PairPaths, list_pairs, load_pair};
use retroloc_tools::thin_wire::ThinWire;

/// Arguments of `retroloc locate`.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Prints one JSON object per pair, in stem order (FORMATS.md §6), with the extensions \
accuracy_m (95 % horizontal radius, metres), zones and dropped (detections not used, with why).

Without --track every pair is solved on its own. With --track the pairs are one user's \
stream: the pair at time t gets the track's prediction as the solver's prior, and the line \
gives the tracked pose. Time: pairs whose stems are all numbers (as `retroloc sim` writes \
them) are at stem / --rate-hz seconds, so missing stems are gaps; other stems are taken one \
1/--rate-hz apart in stem order. A pair without an accepted fix prints the track carried \
forward, marked \"coasted\" (and \"stale\" after a second without fixes), while the track \
lives; a pair without fix and without track prints null fields and a reason.

With --smooth (an extension; implies --track) the folder is a recording, and each position \
leans on the pairs after it too: the track's accepted fixes are smoothed forward and \
backward (a constant-acceleration Rauch-Tung-Striebel smoother whose jerk density per axis \
is the one under which the fixes are most likely, reported on stderr). Pairs the track \
coasted through between two fixes get interpolated positions and orientations (still marked \
\"coasted\"). Orientation at a fix stays the track's, and the accuracy radius is never below \
the track's at the fix, or between fixes the larger of theirs (the fixes' errors are partly \
shared between pairs: the markers' survey error, the calibration). Before a stretch's first \
fix and after its last (coasting into a gap the track goes stale in) the lines stay the \
track's. The lines are printed when the whole folder is read.

Examples:
  retroloc locate --map out/paper/map.json --camera out/paper/camera.json out/paper
  retroloc locate --map out/paper/map.json --camera out/paper/camera.json out/paper --track --eval
  retroloc locate --map out/paper/map.json --camera out/paper/camera.json out/paper --smooth --eval")]
pub struct Args {
    /// Folder of <stem>_on.png / <stem>_off.png pairs.
    dir: PathBuf,
    /// Building map (map.json).
    #[arg(long)]
    map: PathBuf,
    /// Camera file (camera.json, or OpenCV calibration YAML/JSON).
    #[arg(long)]
    camera: PathBuf,
    /// Treat the pairs as one user's stream and track it.
    #[arg(long)]
    track: bool,
    /// Treat the folder as one user's recording: track it, then smooth
    /// every position with the pairs before and after it (implies
    /// --track).
    #[arg(long)]
    smooth: bool,
    /// Frame rate of the stream with --track, pairs per second.
    #[arg(long, default_value_t = 15.0)]
    rate_hz: f64,
    /// Score against the <stem>.json ground truth beside each pair
    /// (written by `retroloc sim`) and print a summary on stderr.
    #[arg(long)]
    eval: bool,
    /// How far the map's marker positions may be off (the survey's one
    /// sigma per axis), millimetres; the accuracy radius includes it
    /// (default 0: the map is exact).
    #[arg(long, default_value_t = 0.0)]
    placement_sigma_mm: f64,
    /// How far the camera file's focal length may be off (one sigma),
    /// percent; the accuracy radius includes it (default 0: the
    /// calibration is exact).
    #[arg(long, default_value_t = 0.0)]
    focal_sigma_pct: f64,
    /// The camera's output gamma, through which the detector takes its
    /// sub-pixel edges on linear light. Default: the camera file's
    /// `gamma`, else 2.2 (most cameras; 1.0 is a linear sensor).
    #[arg(long)]
    gamma: Option<f64>,
    /// Do not look for the map's markers that did not read where the
    /// first fix puts them (the guided search; on by default).
    #[arg(long)]
    no_guided: bool,
    /// Locate each pair as a server does a thin wearable's: segmented as
    /// the wearable does, sent as a thin frame-pair message (the candidates
    /// and the pixels around them) and located from that.
    #[arg(long)]
    thin: bool,
    #[command(flatten)]
    thin_encoding: super::thin::ThinArgs,
}

/// Each pair's time in seconds: numeric stems (strictly increasing) at
/// `stem / rate_hz`, else the pairs one `1 / rate_hz` apart.
fn pair_times(pairs: &[PairPaths], rate_hz: f64) -> Vec<f64> {
    let numbers: Option<Vec<u64>> = pairs.iter().map(|p| p.stem.parse().ok()).collect();
    match numbers {
        Some(n) if n.windows(2).all(|w| w[0] < w[1]) => {
            n.iter().map(|&i| i as f64 / rate_hz).collect()
        }
        _ => (0..pairs.len()).map(|i| i as f64 / rate_hz).collect(),
    }
}

fn dropped_lines(dropped: &[DroppedMarker]) -> Vec<DroppedLine> {
    dropped
        .iter()
        .map(|d| DroppedLine {
            id: d.id,
            reason: d.reason.to_string(),
        })
        .collect()
}

/// A line with a pose on a floor; markers, rms and dropped left empty.
fn pose_line(
    map: &BuildingMap,
    stem: &str,
    floor_index: usize,
    pose: &Isometry3<f64>,
    accuracy_m: f64,
) -> LocateLine {
    let t = pose.translation.vector;
    let floor = map.floors.get(floor_index);
    LocateLine {
        frame: stem.to_string(),
        floor: floor.map(|f| f.id.clone()),
        position_m: Some([
            round_decimals(t.x, METRE_DECIMALS),
            round_decimals(t.y, METRE_DECIMALS),
            round_decimals(t.z, METRE_DECIMALS),
        ]),
        rotation_wxyz: Some(
            wxyz_from_rotation(&pose.rotation).map(|v| round_decimals(v, LINE_QUATERNION_DECIMALS)),
        ),
        markers: Vec::new(),
        rms_px: None,
        reason: None,
        accuracy_m: Some(round_decimals(accuracy_m, METRE_DECIMALS)),
        zones: floor.map_or_else(Vec::new, |f| {
            f.zones
                .iter()
                .filter(|z| z.contains(t.x, t.y))
                .map(|z| z.id.clone())
                .collect()
        }),
        dropped: Vec::new(),
        coasted: false,
        stale: false,
    }
}

/// The line of a fix of this pair alone.
fn fix_line(map: &BuildingMap, stem: &str, fix: &Fix) -> LocateLine {
    LocateLine {
        markers: fix.markers.clone(),
        rms_px: Some(round_decimals(fix.corner_rms_px, PIXEL_DECIMALS)),
        dropped: dropped_lines(&fix.dropped),
        ..pose_line(
            map,
            stem,
            fix.floor_index,
            &fix.floor_from_camera,
            fix.accuracy_radius_m,
        )
    }
}

/// The line of a pair without fix.
fn no_fix_line(stem: &str, why: &NoFix) -> LocateLine {
    let dropped = match why {
        NoFix::NoKnownMarkers { dropped } | NoFix::Inconsistent { dropped, .. } => {
            dropped_lines(dropped)
        }
        _ => Vec::new(),
    };
    LocateLine {
        frame: stem.to_string(),
        floor: None,
        position_m: None,
        rotation_wxyz: None,
        markers: Vec::new(),
        rms_px: None,
        reason: Some(why.to_string()),
        accuracy_m: None,
        zones: Vec::new(),
        dropped,
        coasted: false,
        stale: false,
    }
}

/// The line of a tracked pair: the track's pose, with the fix's markers if
/// the track took the fix, else marked coasted.
fn tracked_line(
    map: &BuildingMap,
    stem: &str,
    fix: &Result<Fix, NoFix>,
    state: Option<&TrackState>,
) -> LocateLine {
    let Some(s) = state else {
        return match fix {
            Ok(f) => fix_line(map, stem, f),
            Err(why) => no_fix_line(stem, why),
        };
    };
    let mut line = pose_line(
        map,
        stem,
        s.floor_index,
        &s.floor_from_camera,
        s.accuracy_radius_m,
    );
    line.stale = s.stale;
    match (fix, s.fix_use) {
        (Ok(f), FixUse::Started | FixUse::Accepted { .. }) => {
            line.markers = f.markers.clone();
            line.rms_px = Some(round_decimals(f.corner_rms_px, PIXEL_DECIMALS));
            line.dropped = dropped_lines(&f.dropped);
        }
        (Ok(f), _) => {
            line.coasted = true;
            line.dropped = f
                .markers
                .iter()
                .map(|&id| DroppedLine {
                    id,
                    reason: "fix rejected by the track's gate".into(),
                })
                .chain(dropped_lines(&f.dropped))
                .collect();
        }
        (Err(_), _) => line.coasted = true,
    }
    line
}

/// A pair of a recording held back for `--smooth`.
struct Recorded {
    t_s: f64,
    line: LocateLine,
    state: Option<TrackState>,
    fix: Option<MeasuredPosition>,
}

/// Prints a line and scores it with `--eval`.
fn emit(
    args: &Args,
    line: &LocateLine,
    score: &mut LocateScore,
    out: &mut dyn Write,
) -> Result<()> {
    serde_json::to_writer(&mut *out, line)?;
    writeln!(out)?;
    if args.eval {
        score.add(
            &read_truth(&args.dir, &line.frame)
                .context("--eval needs the ground truth beside each pair")?,
            line,
        );
    }
    Ok(())
}

/// Replaces the tracked lines' poses (and their radius and zones) by the
/// smoothed ones; returns what to add to the summary line. If the smoother
/// refuses, the lines stay the track's and the summary says so.
fn smooth_lines(map: &BuildingMap, recorded: &mut [Recorded]) -> String {
    let pairs: Vec<TrackedPair<'_>> = recorded
        .iter()
        .map(|r| TrackedPair {
            t_s: r.t_s,
            state: r.state.as_ref(),
            fix: r.fix.as_ref(),
        })
        .collect();
    let config = SmootherConfig {
        radius_sigma_factor: TrackerConfig::default().radius_sigma_factor,
        ..SmootherConfig::default()
    };
    let smoothing = match smooth_recording(&pairs, &config) {
        Ok(s) => s,
        Err(e) => return format!("; not smoothed ({e}): the lines are the track's"),
    };
    let mut smoothed = 0usize;
    for (r, p) in recorded.iter_mut().zip(&smoothing.pairs) {
        let (Some(p), Some(state)) = (p, &r.state) else {
            continue;
        };
        let pose = Isometry3::from_parts(p.position.position_m.into(), p.rotation);
        let fresh = pose_line(
            map,
            &r.line.frame,
            state.floor_index,
            &pose,
            p.accuracy_radius_m,
        );
        r.line.position_m = fresh.position_m;
        r.line.rotation_wxyz = fresh.rotation_wxyz;
        r.line.accuracy_m = fresh.accuracy_m;
        r.line.zones = fresh.zones;
        smoothed += 1;
    }
    let failed = match smoothing.failed_stretches {
        0 => String::new(),
        n => format!(", {n} stretches left as the track's after a numerical failure"),
    };
    if smoothing.likelihood_fixes == 0 {
        return format!(
            "; {smoothed} smoothed (no stretch of four fixes: the positions are the fixes{failed})"
        );
    }
    let [qx, qy, qz] = smoothing.jerk_psd;
    format!(
        "; {smoothed} smoothed (jerk density x {qx:.1e} y {qy:.1e} z {qz:.1e} m²/s⁵, from {} \
         fixes; {} manoeuvres{failed})",
        smoothing.likelihood_fixes, smoothing.manoeuvres
    )
}

/// Runs `retroloc locate`.
pub fn run(args: &Args, out: &mut dyn Write) -> Result<()> {
    if !(args.rate_hz.is_finite() && args.rate_hz > 0.0) {
        bail!("--rate-hz must be a positive number, not {}", args.rate_hz);
    }
    for (flag, value) in [
        ("--placement-sigma-mm", args.placement_sigma_mm),
        ("--focal-sigma-pct", args.focal_sigma_pct),
    ] {
        if !(value.is_finite() && value >= 0.0) {
            bail!("{flag} must be zero or a positive number, not {value}");
        }
    }
    let gamma = super::checked_gamma(args.gamma)?;
    let map = read_map(&args.map)?;
    let camera = super::with_gamma_flag(read_camera(&args.camera)?, gamma)?;
    let pairs = list_pairs(&args.dir)?;
    let times = pair_times(&pairs, args.rate_hz);
    let mut locator = Locator::new(&LocatorConfig {
        solver: SolverConfig {
            placement_sigma_m: args.placement_sigma_mm / 1000.0,
            focal_sigma_rel: args.focal_sigma_pct / 100.0,
            ..SolverConfig::default()
        },
        tracker: (args.track || args.smooth).then(TrackerConfig::default),
        no_guided: args.no_guided,
        ..LocatorConfig::default()
    });
    let mut wire = args
        .thin
        .then(|| ThinWire::new(&camera).with_thin_config(args.thin_encoding.config()));
    let mut thin_frames = ThinFrames::default();
    // With --smooth the lines wait for the whole folder.
    let mut recorded: Vec<Recorded> = Vec::new();
    let mut score = LocateScore::default();
    let bar = super::progress::progress_bar(
        pairs.len() as u64,
        "locating {pos}/{len} pairs [{bar:40}] {elapsed}",
    );
    let started = Instant::now();
    let mut fixes = 0usize;
    for (p, &t_s) in pairs.iter().zip(&times) {
        let pair = load_pair(p, Some((camera.width, camera.height))).map_err(|e| anyhow!("{e}"))?;
        let (w, h) = (pair.width as usize, pair.height as usize);
        let on =
            GrayFrame::packed(&pair.on, w, h).with_context(|| format!("{}", p.on.display()))?;
        let off =
            GrayFrame::packed(&pair.off, w, h).with_context(|| format!("{}", p.off.display()))?;
        let located = match wire.as_mut() {
            None => locator.locate_pair(&map, &camera, t_s, &on, &off),
            Some(wire) => {
                let sent = wire.send(&on, &off)?;
                locator.locate_thin(&map, &camera, t_s, &sent.pair, &mut thin_frames)
            }
        }
        .with_context(|| format!("{}", p.on.display()))?;
        let (fix, state) = (located.fix, located.track);
        let line = if locator.is_tracking() {
            tracked_line(&map, &p.stem, &fix, state.as_ref())
        } else {
            match &fix {
                Ok(fix) => fix_line(&map, &p.stem, fix),
                Err(why) => no_fix_line(&p.stem, why),
            }
        };
        fixes += usize::from(line.position_m.is_some() && !line.coasted);
        if args.smooth {
            recorded.push(Recorded {
                t_s,
                line,
                state,
                fix: fix.as_ref().ok().map(MeasuredPosition::of_fix),
            });
        } else {
            emit(args, &line, &mut score, out)?;
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let mut smoothed_note = String::new();
    if args.smooth {
        smoothed_note = smooth_lines(&map, &mut recorded);
        for r in &recorded {
            emit(args, &r.line, &mut score, out)?;
        }
    }
    let secs = started.elapsed().as_secs_f64();
    eprintln!(
        "{} pairs, {fixes} fixes, {:.1} pairs/s{smoothed_note}",
        pairs.len(),
        pairs.len() as f64 / secs.max(1e-9)
    );
    if args.eval {
        eprintln!("{}", score.summary());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paths(stems: &[&str]) -> Vec<PairPaths> {
        stems
            .iter()
            .map(|s| PairPaths {
                stem: (*s).to_string(),
                on: PathBuf::from(format!("{s}_on.png")),
                off: PathBuf::from(format!("{s}_off.png")),
            })
            .collect()
    }

    #[test]
    fn numeric_stems_give_the_time_and_others_the_order() {
        assert_eq!(
            pair_times(&paths(&["000000", "000001", "000003"]), 4.0),
            [0.0, 0.25, 0.75]
        );
        assert_eq!(pair_times(&paths(&["a", "b"]), 2.0), [0.0, 0.5]);
        // Stems as strings: "10" before "9", not increasing as numbers.
        assert_eq!(pair_times(&paths(&["10", "9"]), 1.0), [0.0, 1.0]);
    }

    #[test]
    fn a_pair_without_fix_prints_nulls_and_the_reason() {
        let line = no_fix_line("000007", &NoFix::NoDetections);
        assert_eq!(
            serde_json::to_string(&line).unwrap(),
            r#"{"frame":"000007","floor":null,"position_m":null,"rotation_wxyz":null,"markers":[],"reason":"no markers detected"}"#
        );
    }
}
