//! The `[launcher]` section.

use std::path::PathBuf;

use pp_runtime::config::{FieldError, Validate, check_range};
use serde::Deserialize;
use shared_types::ServiceId;

/// When a child that exited is started again (systemd's `Restart=`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    No,
    /// After a non-zero exit or a signal, except the configuration-error status (2).
    OnFailure,
    /// After any exit, except the configuration-error status.
    Always,
}

/// A child that is not one of the pipeline's services (a recorder, a test node).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExtraChild {
    pub name: String,
    /// Program and arguments; `{config}` is replaced by the deployment file's path.
    pub command: Vec<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LauncherConfig {
    /// Services to start, in order (stopped in reverse order); binary `pp-<name>`.
    #[serde(default = "default_services")]
    pub services: Vec<String>,
    #[serde(default)]
    pub extra: Vec<ExtraChild>,
    #[serde(default = "default_restart")]
    pub restart: RestartPolicy,
    /// First restart delay; doubled on each restart up to `restart_delay_max_ms`.
    #[serde(default = "default_delay")]
    pub restart_delay_ms: u64,
    #[serde(default = "default_delay_max")]
    pub restart_delay_max_ms: u64,
    /// A child that ran this long before exiting restarts with the first delay again.
    #[serde(default = "default_reset_after")]
    pub restart_reset_after_ms: u64,
    /// SIGTERM, then SIGKILL after this long.
    #[serde(default = "default_stop_timeout")]
    pub stop_timeout_ms: u64,
    /// Where the `pp-*` binaries are; default: beside `pointpolicy`.
    #[serde(default)]
    pub bin_dir: Option<PathBuf>,
    /// How often the status block is printed when the output is not a terminal.
    #[serde(default = "default_status_every")]
    pub status_every_ms: u64,
    /// The run ends when this child has exited for good (the simulator after its last
    /// evaluation episode), as it does at `--duration` or Ctrl-C.
    #[serde(default)]
    pub until_exits: Option<String>,
}

pub fn default_services() -> Vec<String> {
    [
        "watchdog",
        "franka-bridge",
        "controller",
        "policy",
        "tracker",
        "camera",
    ]
    .map(String::from)
    .to_vec()
}
fn default_restart() -> RestartPolicy {
    RestartPolicy::OnFailure
}
fn default_delay() -> u64 {
    100
}
fn default_delay_max() -> u64 {
    5000
}
fn default_reset_after() -> u64 {
    10_000
}
fn default_stop_timeout() -> u64 {
    3000
}
fn default_status_every() -> u64 {
    5000
}

impl Validate for LauncherConfig {
    fn validate(&self) -> Result<(), FieldError> {
        for (i, s) in self.services.iter().enumerate() {
            if ServiceId::from_name(s).is_none_or(|s| s == ServiceId::Gateway) {
                return Err(FieldError::new(
                    format!("services[{i}]"),
                    format!(
                        "expected a service name (camera, tracker, policy, controller, franka-bridge, watchdog, sim), found {s:?}"
                    ),
                ));
            }
        }
        if let Some(name) = &self.until_exits
            && !self
                .services
                .iter()
                .chain(self.extra.iter().map(|e| &e.name))
                .any(|s| s == name)
        {
            return Err(FieldError::new(
                "until_exits",
                format!("{name:?} is not a service or extra child of the launcher"),
            ));
        }
        for (i, e) in self.extra.iter().enumerate() {
            if e.command.is_empty() {
                return Err(FieldError::new(
                    format!("extra[{i}].command"),
                    "expected a program and its arguments, found []",
                ));
            }
            if e.name.is_empty() || e.name.len() > 16 {
                return Err(FieldError::new(
                    format!("extra[{i}].name"),
                    "expected 1 to 16 characters",
                ));
            }
        }
        check_range("restart_delay_ms", self.restart_delay_ms, 1, 60_000)?;
        check_range(
            "restart_delay_max_ms",
            self.restart_delay_max_ms,
            self.restart_delay_ms,
            600_000,
        )?;
        check_range("stop_timeout_ms", self.stop_timeout_ms, 10, 60_000)?;
        check_range("status_every_ms", self.status_every_ms, 100, 600_000)?;
        Ok(())
    }
}
