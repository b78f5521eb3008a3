//! Pose from detections: the camera's place, orientation and floor in a
//! building, from the markers of one frame pair and the building's map.
//!
//! The stages, one module each:
//!
//! - [`mod@ippe`]: one plane (one marker) from normalized image points, both
//!   solutions of its two-fold ambiguity (Collins & Bartoli's IPPE);
//! - [`single`]: one detected marker through the camera model, both
//!   solutions with their pixel errors;
//! - `project`, `lm`: projection through the lens model with its analytic
//!   Jacobian, and the Levenberg–Marquardt refinement on SE(3);
//! - `consensus`: hypotheses from every marker, outlier tests over markers;
//! - `covariance`: the fix's 6x6 covariance in the floor frame and its
//!   accuracy radius;
//! - [`fix`]: what a solve returns ([`Fix`]) or why it could not ([`NoFix`]);
//! - [`solver`]: the [`Solver`] that runs them, resolves the floor and the
//!   zones;
//! - `testing` (with the `testing` feature, and in the crate's own tests):
//!   synthetic scenes for tests, benchmarks and load generators.

mod consensus;
mod covariance;
pub mod fix;
pub mod ippe;
mod lm;
pub(crate) mod project;
pub mod single;
pub mod solver;
#[cfg(any(test, feature = "testing"))]
pub mod testing;

pub use fix::{Ambiguity, DropReason, DroppedMarker, Fix, FloorCount, NoFix, PoseCandidate};
pub use ippe::{PlanarPose, PlanePoint, ippe};
pub use single::{MarkerPose, MarkerPoseError, marker_poses};
pub use solver::{Solver, SolverConfig, WarmStart};
