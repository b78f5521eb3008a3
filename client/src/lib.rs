//! retroloc-client: the library behind the `retroloc` command-line tool.
//!
//! Printable markers and sheets (SVG at true size), ID selection reports and
//! file loading; the binary's subcommands are thin wrappers over these.

pub mod capture;
pub mod debug_draw;
pub mod demo;
pub mod error;
pub mod evaluate;
pub mod files;
pub mod hw;
pub mod id_choice;
pub mod loadgen;
pub mod locate_eval;
pub mod mounting;
pub mod numbers;
pub mod pairs;
pub mod sheet;
pub mod sim_wearable;
pub mod stream;
pub mod svg_text;
pub mod tile;

pub use error::ClientError;
pub use sheet::{Paper, SheetOptions};
pub use tile::{Tile, TileStyle};
