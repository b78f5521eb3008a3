//! The subcommands, one module each with its `Args` and its `run`. A new
//! subcommand is a new module, a variant of [`Command`] and a match arm.

pub mod coverage;
pub mod demo;
pub mod detect;
pub mod ids;
pub mod loadgen;
pub mod locate;
pub mod marker;
pub mod progress;
pub mod replay;
pub mod run;
pub mod sheet;
pub mod sim;
pub mod survey;
pub mod thin;

use std::io::Write;

/// The subcommands of `retroloc`.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// How well a map's markers cover each floor: the share read by at
    /// least 1, 2 and 3 markers at the wearer's worst height and tilt.
    Coverage(coverage::CoverageArgs),
    /// Run the whole system on this machine: a server, the paper building
    /// and simulated wearables streaming to it, with an accuracy summary.
    Demo(demo::Args),
    /// Find and decode the markers of every frame pair of a folder.
    Detect(detect::Args),
    /// Choose marker IDs that are far apart, or check the IDs of a map.
    Ids(ids::Args),
    /// Load-test a server: many simulated wearables sending at a rate.
    Loadgen(loadgen::Args),
    /// Locate the camera (floor, position, orientation) in every frame pair
    /// of a folder.
    Locate(locate::Args),
    /// Draw one marker as an SVG at true size, to cut or print.
    Marker(marker::Args),
    /// Lay out the markers of a map on printable pages (SVG).
    MarkerSheet(sheet::Args),
    /// Where to put markers on a floor: the widest grid spacing that
    /// reaches a coverage target, written as a map.
    Plan(coverage::PlanArgs),
    /// Be the wearable: capture, LED sync, pairing, streaming to a server
    /// (hardware, or the simulator with --sim).
    Run(Box<run::Args>),
    /// Render a scene's frame pairs with ground truth into a directory.
    Sim(sim::Args),
    /// Measure every marker's pose from walks under them, from three or
    /// more anchors, by bundle adjustment: a map with uncertainties.
    Survey(survey::Args),
    /// Compare every pair of a folder read whole and through the thin
    /// encoding: bytes on the wire, and the server's detections.
    #[command(name = "uplink", visible_alias = "thin")]
    Thin(thin::Args),
}

impl Command {
    /// Runs the subcommand, writing its results to `out`.
    pub fn run(self, out: &mut dyn Write) -> anyhow::Result<()> {
        match self {
            Command::Coverage(args) => coverage::run_coverage(&args, out),
            Command::Demo(args) => demo::run(&args, out),
            Command::Detect(args) => detect::run(&args, out),
            Command::Ids(args) => ids::run(&args, out),
            Command::Loadgen(args) => loadgen::run(&args, out),
            Command::Locate(args) => locate::run(&args, out),
            Command::Marker(args) => marker::run(&args, out),
            Command::MarkerSheet(args) => sheet::run(&args, out),
            Command::Plan(args) => coverage::run_plan(&args, out),
            Command::Run(args) => run::run(&args, out),
            Command::Sim(args) => sim::run(&args, out),
            Command::Survey(args) => survey::run(&args, out),
            Command::Thin(args) => thin::run(&args, out),
        }
    }
}

/// A `--gamma` flag checked before any file is read: the same range a
/// camera file's `gamma` may take.
fn checked_gamma(gamma: Option<f64>) -> anyhow::Result<Option<f64>> {
    use retroloc_core::camera::{GAMMA_RANGE, is_valid_gamma};
    match gamma {
        Some(g) if !is_valid_gamma(g) => anyhow::bail!(
            "--gamma must lie between {} and {}, not {g}",
            GAMMA_RANGE.start(),
            GAMMA_RANGE.end()
        ),
        other => Ok(other),
    }
}

/// The camera with a `--gamma` flag, when given, in place of its file's.
fn with_gamma_flag(
    camera: retroloc_core::CameraModel,
    gamma: Option<f64>,
) -> anyhow::Result<retroloc_core::CameraModel> {
    Ok(match gamma {
        Some(g) => camera.with_gamma(g)?,
        None => camera,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use retroloc_core::CameraModel;

    #[test]
    fn the_gamma_flag_replaces_the_files_and_keeps_the_camera() {
        let file = CameraModel::reference().with_gamma(1.8).unwrap();
        assert_eq!(with_gamma_flag(file.clone(), None).unwrap(), file);
        let flagged = with_gamma_flag(file.clone(), Some(1.0)).unwrap();
        assert_eq!(flagged.gamma, Some(1.0));
        assert_eq!((flagged.fx, flagged.dist), (file.fx, file.dist));
        assert!(checked_gamma(Some(0.0)).is_err());
        assert!(checked_gamma(Some(f64::NAN)).is_err());
        assert_eq!(checked_gamma(None).unwrap(), None);
    }
}
