//! Errors of the simulator: one enum whose every variant names the fault's
//! place (the file, the field, the frame) so a command can print one line.

use std::path::PathBuf;

/// Everything that can go wrong in `retroloc-sim`.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A scene name that is neither built in nor a readable file.
    #[error("unknown scene {name:?}: not a file, and not one of the built-in scenes ({builtins})")]
    UnknownScene {
        /// What was asked for.
        name: String,
        /// The built-in names, comma separated.
        builtins: String,
    },
    /// A file or directory could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// A scene file that is not valid JSON of the scene's shape, or whose
    /// numbers cannot describe a scene.
    #[error("{file}: {field}: {message}")]
    Scene {
        /// The scene file (or `builtin:<name>`).
        file: String,
        /// The offending field, as `trajectory.height_m` or `map.floors[0].id`.
        field: String,
        /// What is wrong there.
        message: String,
    },
    /// A frame could not be rendered (for example a pose that is not finite).
    #[error("frame {index}: {message}")]
    Render {
        /// The frame index.
        index: usize,
        /// What went wrong.
        message: String,
    },
    /// The perturbed calibration asked for describes no camera.
    #[error("perturbed camera ({pct} % calibration error): {message}")]
    Perturbation {
        /// The requested calibration error, percent.
        pct: f64,
        /// Why the perturbed camera is invalid.
        message: String,
    },
    /// An image could not be encoded or written.
    #[error("{}: {message}", path.display())]
    Image {
        /// The image file.
        path: PathBuf,
        /// The encoder's reason.
        message: String,
    },
    /// JSON output could not be produced.
    #[error("{}: {message}", path.display())]
    Json {
        /// The JSON file.
        path: PathBuf,
        /// The serializer's reason.
        message: String,
    },
}

impl SimError {
    /// A scene fault at `field` of `file`.
    pub(crate) fn scene(
        file: impl Into<String>,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        SimError::Scene {
            file: file.into(),
            field: field.into(),
            message: message.into(),
        }
    }
}
