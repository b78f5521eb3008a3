//! retroloc-tools: the library behind the developer command line
//! `retroloc`. Printable markers and sheets (SVG at true size), ID
//! selection reports, frame-pair folders, offline evaluation against the
//! simulator's ground truth, the simulated camera and LED rig and the
//! simulated wearable, the local demo server and the load generator. The
//! binary's subcommands (`src/cmd/`) are thin wrappers over these.
//!
//! The wearable itself is `retroloc-client`; this crate links the server and
//! the simulator, which a wearable never does.

pub mod debug_draw;
pub mod demo;
pub mod error;
pub mod evaluate;
pub mod files;
pub mod id_choice;
pub mod loadgen;
pub mod locate_eval;
pub mod mounting;
pub mod numbers;
pub mod pairs;
pub mod recording;
pub mod sheet;
pub mod sim_rig;
pub mod sim_wearable;
pub mod svg_text;
pub mod thin_wire;
pub mod tile;

#[cfg(test)]
mod sim_rig_tests;

pub use error::ToolError;
pub use sheet::{Paper, SheetOptions};
pub use tile::{Tile, TileStyle};
