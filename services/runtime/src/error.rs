//! The runtime's error type.

use std::path::PathBuf;

pub type Result<T, E = RuntimeError> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// A configuration file could not be used; the message names the file and the key.
    #[error("{0}")]
    Config(#[from] crate::config::ConfigError),

    #[error("command line: {0}")]
    Usage(String),

    /// iceoryx2 refused to create or open something; `what` says which port of which service.
    #[error("iceoryx2: {what}: {detail}")]
    Ipc { what: String, detail: String },

    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },

    #[error("{0}")]
    Service(String),
}

impl RuntimeError {
    pub fn ipc(what: impl Into<String>, detail: impl std::fmt::Debug) -> Self {
        RuntimeError::Ipc {
            what: what.into(),
            detail: format!("{detail:?}"),
        }
    }
}
