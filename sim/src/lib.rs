//! retroloc-sim: renders the infrared LED-on and LED-off frames of an upward
//! camera under a ceiling of retro-reflective markers, with exact ground
//! truth.
//!
//! A [`Scene`] holds the true map and camera, the ceilings, a
//! [`Trajectory`] and the [`Conditions`]; [`Scene::render_pair`] renders one
//! frame pair by inverse mapping with supersampling, and [`write_run`]
//! writes a whole run (FORMATS.md §5, §7). See docs/SIM.md for the physics
//! and the scene file.

pub mod conditions;
pub mod error;
pub mod frame;
pub mod light;
pub mod live;
pub mod occluder;
pub mod output;
pub mod perturb;
pub mod rays;
pub mod render;
pub mod scene;
pub mod scenes;
pub mod sensor;
pub mod survey;
pub mod trajectory;
pub mod truth;

pub use conditions::Conditions;
pub use error::SimError;
pub use frame::RenderedPair;
pub use live::{ExposeScratch, LiveLight, PoseLayers};
pub use output::{RunOptions, RunSummary, write_pair, write_run};
pub use rays::RayTable;
pub use scene::{Scene, SceneFile};
pub use trajectory::{CameraPose, Trajectory};
