//! TOML configuration: one file per deployment, one section per service.
//!
//! ```toml
//! [deployment]
//! name = "lab-fr3"           # service names live under pointpolicy/<name>/...
//!
//! [camera]                   # each service reads [deployment] and its own section
//! fps = 30
//! ```
//!
//! Every mistake stops the service with one line that names the file, the key and what was
//! expected: a missing file, a TOML syntax error (with its line), an unknown section or key, a
//! wrong type, a value out of range.

use std::fmt;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use serde::de::DeserializeOwned;
use shared_types::DeploymentName;

/// The sections a deployment file may hold: the common one, the launcher's and one per service.
pub const SECTIONS: &[&str] = &[
    "deployment",
    "launcher",
    "camera",
    "tracker",
    "policy",
    "envelope",
    "controller",
    "franka-bridge",
    "watchdog",
    "sim",
    "recorder",
    "hosts",
    "gateway",
];

/// A configuration mistake: which file, which key (dotted, from the top), what was wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigError {
    pub path: PathBuf,
    pub key: Option<String>,
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.key {
            Some(key) => write!(
                f,
                "{}: key `{}`: {}",
                self.path.display(),
                key,
                self.message
            ),
            None => write!(f, "{}: {}", self.path.display(), self.message),
        }
    }
}

impl std::error::Error for ConfigError {}

/// A value out of range, found by [`Validate`]: the key relative to its section.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldError {
    pub key: String,
    pub message: String,
}

impl FieldError {
    pub fn new(key: impl Into<String>, message: impl Into<String>) -> Self {
        FieldError {
            key: key.into(),
            message: message.into(),
        }
    }
}

/// Checks of a section beyond its types.
pub trait Validate {
    fn validate(&self) -> Result<(), FieldError>;
}

/// The section a backend needs: `section`'s settings, or an error at `key` (`message`: what
/// the section must hold). A backend enum built from it carries its settings, so no code after
/// the check can reach a backend without them.
pub fn required<'a, T>(
    section: &'a Option<T>,
    key: &str,
    message: &str,
) -> Result<&'a T, FieldError> {
    section
        .as_ref()
        .ok_or_else(|| FieldError::new(key, message))
}

/// `Ok` when `min <= value <= max`, else an error that says the range and the value found.
pub fn check_range<T: PartialOrd + fmt::Display + Copy>(
    key: &str,
    value: T,
    min: T,
    max: T,
) -> Result<(), FieldError> {
    if value >= min && value <= max {
        Ok(())
    } else {
        Err(FieldError::new(
            key,
            format!("expected a value in {min}..={max}, found {value}"),
        ))
    }
}

/// The `[deployment]` section every service reads.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeploymentSection {
    /// Deployment name: prefix of every service name and of iceoryx2's files.
    pub name: String,
    /// The control cycle rate (DESIGN 4: 6 Hz).
    #[serde(default = "default_control_rate_hz")]
    pub control_rate_hz: f64,
    /// Rate of every service's heartbeat (DESIGN 3: at least 50 Hz).
    #[serde(default = "default_heartbeat_hz")]
    pub heartbeat_hz: f64,
    /// The cycle deadline, from capture to command (DESIGN 4: one control period when unset).
    /// One number for the deployment: the watchdog misses a cycle past it, and the controller
    /// refuses an action from a capture older than it as stale. Two numbers could disagree,
    /// and an action the watchdog would judge on time would be refused, which it counts as a
    /// fault (three in a row stop the arm).
    #[serde(default)]
    pub cycle_deadline_ms: Option<f64>,
    /// Where iceoryx2 keeps its node and service files; its default when unset.
    #[serde(default)]
    pub iceoryx2_root: Option<PathBuf>,
    /// The deployment's own shared-memory folder, which its services see as `/dev/shm`
    /// (`pp_runtime::shm_root`): the units bind it there (`BindPaths=`), the launcher's `run`
    /// and `reset` (as root) bind it themselves. Unset: the host's `/dev/shm`.
    #[serde(default)]
    pub shm_dir: Option<PathBuf>,
    /// Where the control frames' keys are (`<service>.key`, 32 bytes each): when unset,
    /// systemd's `$CREDENTIALS_DIRECTORY` (the units' `LoadCredential=`), which the launcher
    /// also sets for its children (a key set of its own for each run).
    #[serde(default)]
    pub key_dir: Option<PathBuf>,
    /// Where the deployment keeps what outlives its processes (the Stop latch): when unset,
    /// `<name>` under systemd's `$STATE_DIRECTORY` (the units' `StateDirectory=pointpolicy`),
    /// else under `/var/lib/pointpolicy`.
    #[serde(default)]
    pub state_dir: Option<PathBuf>,
}

fn default_control_rate_hz() -> f64 {
    shared_types::method::CONTROL_RATE_HZ
}

fn default_heartbeat_hz() -> f64 {
    50.0
}

impl Validate for DeploymentSection {
    fn validate(&self) -> Result<(), FieldError> {
        DeploymentName::new(&self.name)
            .map_err(|e| FieldError::new("name", format!("expected {e}")))?;
        check_range("control_rate_hz", self.control_rate_hz, 0.5, 60.0)?;
        check_range("heartbeat_hz", self.heartbeat_hz, 50.0, 1000.0)?;
        if let Some(p) = &self.shm_dir
            && !p.is_absolute()
        {
            return Err(FieldError::new(
                "shm_dir",
                format!(
                    "expected an absolute path, found {:?}",
                    p.display().to_string()
                ),
            ));
        }
        if let Some(d) = self.cycle_deadline_ms {
            check_range("cycle_deadline_ms", d, 1.0, 2000.0)?;
        }
        Ok(())
    }
}

/// The validated common part of a deployment.
#[derive(Debug, Clone)]
pub struct Deployment {
    pub name: DeploymentName,
    pub control_rate_hz: f64,
    pub heartbeat_hz: f64,
    /// From capture to command; one control period unless the file sets it.
    pub cycle_deadline: std::time::Duration,
    pub iceoryx2_root: Option<PathBuf>,
    /// The folder bound over `/dev/shm` for the deployment's processes, if the file names one.
    pub shm_dir: Option<PathBuf>,
    /// The deployment's state folder (the Stop latch).
    pub state_dir: PathBuf,
    /// The control frames' keys, if the file or the environment names a folder.
    pub key_dir: Option<PathBuf>,
    /// The file it came from, for messages and for children the launcher starts.
    pub config_path: PathBuf,
    /// The cell's hosts, where the file has `[hosts]` (`crate::hosts`); this process's host
    /// has given its own root, `/dev/shm` folder and state folder to the fields above.
    pub topology: Option<crate::hosts::Topology>,
}

impl Deployment {
    pub fn control_period(&self) -> std::time::Duration {
        std::time::Duration::from_secs_f64(1.0 / self.control_rate_hz)
    }

    pub fn heartbeat_period(&self) -> std::time::Duration {
        std::time::Duration::from_secs_f64(1.0 / self.heartbeat_hz)
    }
}

/// A parsed deployment file, from which sections are taken.
pub struct ConfigFile {
    path: PathBuf,
    table: toml::Table,
}

impl ConfigFile {
    pub fn read(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            path: path.to_owned(),
            key: None,
            message: format!("cannot read the configuration: {e}"),
        })?;
        Self::parse(path, &text)
    }

    pub fn parse(path: &Path, text: &str) -> Result<Self, ConfigError> {
        let table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            let line = e
                .span()
                .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
            let message = e
                .message()
                .lines()
                .next()
                .unwrap_or("invalid TOML")
                .to_owned();
            ConfigError {
                path: path.to_owned(),
                key: None,
                message: match line {
                    Some(l) => format!("line {l}: invalid TOML: {message}"),
                    None => format!("invalid TOML: {message}"),
                },
            }
        })?;
        if let Some(unknown) = table.keys().find(|k| !SECTIONS.contains(&k.as_str())) {
            return Err(ConfigError {
                path: path.to_owned(),
                key: Some(unknown.clone()),
                message: format!("unknown section, expected one of {}", SECTIONS.join(", ")),
            });
        }
        Ok(ConfigFile {
            path: path.to_owned(),
            table,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The `[deployment]` section, which must be present.
    pub fn deployment(&self) -> Result<Deployment, ConfigError> {
        if !self.table.contains_key("deployment") {
            return Err(self.error(
                Some("deployment".into()),
                "missing section, expected [deployment] with a `name`".into(),
            ));
        }
        let mut d: DeploymentSection = self.section("deployment")?;
        let topology = match self.table.get("hosts") {
            None => None,
            Some(hosts) => {
                let local = std::env::var(crate::hosts::HOST_ENV).ok();
                let t = crate::hosts::Topology::parse(&self.path, hosts, local.as_deref())?;
                let own = &t.local().section;
                d.iceoryx2_root = own.iceoryx2_root.clone().or(d.iceoryx2_root);
                d.shm_dir = own.shm_dir.clone().or(d.shm_dir);
                d.state_dir = own.state_dir.clone().or(d.state_dir);
                Some(t)
            }
        };
        Ok(Deployment {
            name: DeploymentName::new(&d.name).expect("validated"),
            control_rate_hz: d.control_rate_hz,
            heartbeat_hz: d.heartbeat_hz,
            cycle_deadline: std::time::Duration::from_secs_f64(
                d.cycle_deadline_ms.unwrap_or(1e3 / d.control_rate_hz) / 1e3,
            ),
            iceoryx2_root: d.iceoryx2_root,
            shm_dir: d.shm_dir,
            key_dir: d
                .key_dir
                .or_else(|| std::env::var_os("CREDENTIALS_DIRECTORY").map(PathBuf::from)),
            state_dir: d.state_dir.unwrap_or_else(|| {
                std::env::var_os("STATE_DIRECTORY")
                    // systemd may list several, separated by colons: the first is the unit's.
                    .and_then(|v| {
                        v.to_str()
                            .and_then(|s| s.split(':').next())
                            .map(PathBuf::from)
                    })
                    .unwrap_or_else(|| PathBuf::from("/var/lib/pointpolicy"))
                    .join(&d.name)
            }),
            config_path: self.path.clone(),
            topology,
        })
    }

    /// Section `name`, typed and validated; an absent section means all defaults.
    pub fn section<S: DeserializeOwned + Validate>(&self, name: &str) -> Result<S, ConfigError> {
        let value = self
            .table
            .get(name)
            .cloned()
            .unwrap_or_else(|| toml::Value::Table(toml::Table::new()));
        let section: S = serde_path_to_error::deserialize(value).map_err(|e| {
            let inner = e.inner().to_string();
            let sub = e.path().to_string();
            // The path includes the offending key itself, unknown fields too.
            let key = if sub == "." || sub.is_empty() {
                name.to_owned()
            } else {
                format!("{name}.{sub}")
            };
            self.error(
                Some(key),
                inner.lines().next().unwrap_or_default().to_owned(),
            )
        })?;
        section
            .validate()
            .map_err(|e| self.error(Some(format!("{name}.{}", e.key)), e.message))?;
        Ok(section)
    }

    fn error(&self, key: Option<String>, message: String) -> ConfigError {
        ConfigError {
            path: self.path.clone(),
            key,
            message,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Camera {
        #[serde(default = "thirty")]
        fps: u32,
        #[serde(default)]
        inner: Inner,
    }

    #[derive(Debug, Default, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Inner {
        #[serde(default)]
        gain: f64,
    }

    fn thirty() -> u32 {
        30
    }

    impl Validate for Camera {
        fn validate(&self) -> Result<(), FieldError> {
            check_range("fps", self.fps, 1, 120)
        }
    }

    fn camera(text: &str) -> Result<Camera, ConfigError> {
        ConfigFile::parse(Path::new("/etc/pp.toml"), text)?.section("camera")
    }

    #[test]
    fn absent_section_takes_defaults() {
        let c = camera("[deployment]\nname = \"a\"\n").unwrap();
        assert_eq!((c.fps, c.inner.gain), (30, 0.0));
        assert_eq!(
            camera("[camera.inner]\ngain = 2.5\n").unwrap().inner.gain,
            2.5
        );
    }

    #[test]
    fn unknown_key_is_named_with_its_section() {
        let e = camera("[camera]\nfsp = 3\n").unwrap_err();
        assert_eq!(e.key.as_deref(), Some("camera.fsp"));
        assert!(
            e.to_string()
                .starts_with("/etc/pp.toml: key `camera.fsp`: unknown field"),
            "{e}"
        );
    }

    #[test]
    fn nested_unknown_key_and_wrong_type_are_named() {
        let e = camera("[camera.inner]\ngian = 1.0\n").unwrap_err();
        assert_eq!(e.key.as_deref(), Some("camera.inner.gian"));
        let e = camera("[camera]\nfps = \"fast\"\n").unwrap_err();
        assert_eq!(e.key.as_deref(), Some("camera.fps"));
        assert!(e.message.contains("invalid type"), "{e}");
    }

    #[test]
    fn out_of_range_says_the_range_and_the_value() {
        let e = camera("[camera]\nfps = 500\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "/etc/pp.toml: key `camera.fps`: expected a value in 1..=120, found 500"
        );
    }

    #[test]
    fn syntax_error_gives_the_line_on_one_line() {
        let e = camera("[camera]\nfps = 30\nname = \n").err().unwrap();
        assert!(e.message.starts_with("line 3: invalid TOML"), "{e}");
        assert!(!e.to_string().contains('\n'));
    }

    #[test]
    fn unknown_section_and_missing_deployment() {
        let e = ConfigFile::parse(Path::new("x.toml"), "[camrea]\n")
            .err()
            .unwrap();
        assert_eq!(e.key.as_deref(), Some("camrea"));
        let f = ConfigFile::parse(Path::new("x.toml"), "[camera]\n").unwrap();
        assert_eq!(
            f.deployment().unwrap_err().key.as_deref(),
            Some("deployment")
        );
        let f =
            ConfigFile::parse(Path::new("x.toml"), "[deployment]\nname = \"Bad Name\"\n").unwrap();
        assert_eq!(
            f.deployment().unwrap_err().key.as_deref(),
            Some("deployment.name")
        );
    }

    #[test]
    fn the_cycle_deadline_is_one_control_period_unless_set() {
        let d = |text: &str| ConfigFile::parse(Path::new("x.toml"), text)?.deployment();
        let default = d("[deployment]\nname = \"a\"\ncontrol_rate_hz = 5.0\n").unwrap();
        assert_eq!(
            default.cycle_deadline,
            std::time::Duration::from_millis(200)
        );
        let set = d("[deployment]\nname = \"a\"\ncycle_deadline_ms = 400.0\n").unwrap();
        assert_eq!(set.cycle_deadline, std::time::Duration::from_millis(400));
        let e = d("[deployment]\nname = \"a\"\ncycle_deadline_ms = 0.0\n").unwrap_err();
        assert_eq!(e.key.as_deref(), Some("deployment.cycle_deadline_ms"));
    }
}
