//! `backend = "python"`: a policy written in Python (`python/pointpolicy`). `pp-policy` checks
//! the section, then replaces itself (`exec`) with the Python host, `<interpreter> -m
//! pointpolicy policy --config <file>`: the same process id, so the launcher and systemd
//! supervise, signal and restart the Python process as they would the Rust one, and its
//! heartbeats carry that pid. The host opens the policy's ports itself; nothing of the Rust
//! service stays running in between.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};

use serde::Deserialize;

/// `[policy.python]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PythonPolicyConfig {
    /// The interpreter that has the `pointpolicy` package (scripts/setup.sh: the project's
    /// venv, `.deps/python-venv/bin/python`); a bare name is looked up on `PATH`.
    #[serde(default = "default_interpreter")]
    pub interpreter: PathBuf,
    /// `"package.module:Class"` or `"path/to/file.py:Class"`: a `pointpolicy.Policy`.
    pub policy: String,
    /// Keyword arguments of the class; read by the Python host only.
    #[serde(default)]
    pub options: Option<toml::Table>,
}

fn default_interpreter() -> PathBuf {
    PathBuf::from("python3")
}

impl PythonPolicyConfig {
    /// `module:Class` or `file.py:Class`, both parts present.
    pub fn policy_is_well_formed(&self) -> bool {
        self.policy
            .rsplit_once(':')
            .is_some_and(|(m, c)| !m.is_empty() && !c.is_empty())
    }
}

/// Becomes the Python host. Returns only if the interpreter could not be started.
pub fn exec_host(cfg: &PythonPolicyConfig, config_file: &Path) -> std::io::Error {
    tracing::info!(interpreter = %cfg.interpreter.display(), policy = %cfg.policy,
        "handing the process to the Python policy host");
    std::process::Command::new(&cfg.interpreter)
        .args(["-m", "pointpolicy", "policy", "--config"])
        .arg(config_file)
        .exec()
}
