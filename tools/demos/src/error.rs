//! One error type for the tool. A mistake in what it was given (a file missing, unreadable, of
//! another task or camera set, too short) is [`DemoError::Input`]: one line naming the file and
//! what is wrong, exit status 2; anything else is exit status 1.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// The input is wrong: `path` and what is wrong with it.
    #[error("{}: {message}", path.display())]
    Input { path: PathBuf, message: String },
    #[error("{}: {message}", path.display())]
    Io { path: PathBuf, message: String },
    #[error("opencv: {0}")]
    OpenCv(#[from] opencv::Error),
    #[error("object tracking: {0}")]
    Tracking(#[from] pp_tracker::tracking::VisionError),
    #[error("{0}")]
    Model(String),
}

impl DemoError {
    pub fn input(path: &Path, message: impl Into<String>) -> DemoError {
        DemoError::Input {
            path: path.to_owned(),
            message: message.into(),
        }
    }

    pub fn io(path: &Path, e: impl std::fmt::Display) -> DemoError {
        DemoError::Io {
            path: path.to_owned(),
            message: e.to_string(),
        }
    }

    /// The process exit status: 2 for a mistake in the input (running again cannot fix it).
    pub fn exit_status(&self) -> i32 {
        match self {
            DemoError::Input { .. } => 2,
            _ => 1,
        }
    }
}
