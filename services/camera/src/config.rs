//! The `[camera]` section.

use pp_runtime::ServiceSection;
use pp_runtime::config::{FieldError, Validate, check_range, required};
use pp_runtime::realtime::RealtimeConfig;
use serde::Deserialize;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// Synthetic test pattern (no device).
    Pattern,
    /// The simulator's rendered views (`pp-sim`); set `fps` to the simulator's `render_hz`.
    Sim,
    /// One recording per view (`[camera.file]`), one frame per tick.
    File,
    /// A V4L2 capture node per view (`[camera.v4l2]`).
    V4l2,
    /// A recording of `pp-recorder` played back (`[camera.mcap]`): its views and, by default, its
    /// robot states, so that a deployment without the arm re-runs perception on a recorded run.
    Mcap,
}

/// Which recorded frames a replay publishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReplayFrames {
    /// Every frame the recording holds.
    All,
    /// Only those the live tracker published points for: the tracker sees what it saw live
    /// (a frame it missed while busy is not replayed), so the two runs can be compared.
    Tracked,
}

/// When a replay publishes the next frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReplayPace {
    /// Once the tracker has published the points of the last one (or `answer_timeout_ms`
    /// passed): as fast as the tracker goes, no frame lost on the way.
    Lockstep,
    /// At `fps`, whatever the tracker does (a timing check).
    Rate,
}

/// `[camera.mcap]`: the recording of the `mcap` backend.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct McapConfig {
    /// One file of `pp-recorder` (`<deployment>_<time>_<index>.mcap`), or a recorder's folder:
    /// its newest file.
    pub path: String,
    #[serde(default = "default_replay_frames")]
    pub frames: ReplayFrames,
    #[serde(default = "default_replay_pace")]
    pub pace: ReplayPace,
    /// Publish the recorded robot states too (the deployment then runs no bridge: one
    /// publisher per topic), each before the first frame captured after it.
    #[serde(default = "default_true")]
    pub robot_state: bool,
    /// Lockstep: how long to wait for the tracker's points of a frame before going on (counted
    /// late). Before the first answer the first frame is sent again at this period: the
    /// tracker may still be starting.
    #[serde(default = "default_answer_timeout_ms")]
    pub answer_timeout_ms: f64,
}

fn default_replay_frames() -> ReplayFrames {
    ReplayFrames::All
}

fn default_replay_pace() -> ReplayPace {
    ReplayPace::Lockstep
}

fn default_true() -> bool {
    true
}

fn default_answer_timeout_ms() -> f64 {
    2000.0
}

/// `[camera.v4l2]`: the devices of the `v4l2` backend.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct V4l2Config {
    /// One per view, e.g. `["/dev/video0", "/dev/video2"]`.
    pub devices: Vec<String>,
}

/// `[camera.file]`: the recordings of the `file` backend.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileConfig {
    /// One per view: a video file or an image-sequence pattern (`frames/%04d.png`).
    pub paths: Vec<String>,
    /// Start again at the end (otherwise the last image repeats, flagged DROPPED).
    #[serde(default, rename = "loop")]
    pub loop_playback: bool,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    #[serde(default = "default_backend")]
    pub backend: Backend,
    /// Frames per second of the stereo stream (30 for a RealSense D435 colour stream).
    #[serde(default = "default_fps")]
    pub fps: f64,
    /// The `file` backend's recordings (required with `backend = "file"`).
    #[serde(default)]
    pub file: Option<FileConfig>,
    /// The `v4l2` backend's devices (required with `backend = "v4l2"`).
    #[serde(default)]
    pub v4l2: Option<V4l2Config>,
    /// The `mcap` backend's recording (required with `backend = "mcap"`).
    #[serde(default)]
    pub mcap: Option<McapConfig>,
    #[serde(default)]
    pub realtime: RealtimeConfig,
}

fn default_backend() -> Backend {
    Backend::Pattern
}

fn default_fps() -> f64 {
    30.0
}

/// The backend `backend` names, with the section it needs: no frame source can be built
/// without its settings.
#[derive(Debug, Clone, Copy)]
pub enum Source<'a> {
    Pattern,
    Sim,
    File(&'a FileConfig),
    V4l2(&'a V4l2Config),
    Mcap(&'a McapConfig),
}

impl CameraConfig {
    /// The configured backend and its section; the error names the missing section.
    pub fn source(&self) -> Result<Source<'_>, FieldError> {
        Ok(match self.backend {
            Backend::Pattern => Source::Pattern,
            Backend::Sim => Source::Sim,
            Backend::File => Source::File(required(
                &self.file,
                "file",
                "expected a [camera.file] section with `paths` for backend \"file\"",
            )?),
            Backend::V4l2 => Source::V4l2(required(
                &self.v4l2,
                "v4l2",
                "expected a [camera.v4l2] section with `devices` for backend \"v4l2\"",
            )?),
            Backend::Mcap => Source::Mcap(required(
                &self.mcap,
                "mcap",
                "expected a [camera.mcap] section with `path` for backend \"mcap\"",
            )?),
        })
    }
}

impl Validate for CameraConfig {
    fn validate(&self) -> Result<(), FieldError> {
        check_range("fps", self.fps, 1.0, 120.0)?;
        self.source()?;
        if let Some(f) = &self.file
            && f.paths.len() != shared_types::method::VIEWS
        {
            return Err(FieldError::new(
                "file.paths",
                format!(
                    "expected {} paths, one per view, found {}",
                    shared_types::method::VIEWS,
                    f.paths.len()
                ),
            ));
        }
        if let Some(v) = &self.v4l2
            && v.devices.len() != shared_types::method::VIEWS
        {
            return Err(FieldError::new(
                "v4l2.devices",
                format!(
                    "expected {} devices, one per view, found {}",
                    shared_types::method::VIEWS,
                    v.devices.len()
                ),
            ));
        }
        if let Some(m) = &self.mcap {
            check_range(
                "mcap.answer_timeout_ms",
                m.answer_timeout_ms,
                10.0,
                600_000.0,
            )?;
        }
        self.realtime.validate_nested()
    }
}

impl ServiceSection for CameraConfig {
    fn realtime(&self) -> &RealtimeConfig {
        &self.realtime
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pp_runtime::config::ConfigFile;

    fn camera(section: &str) -> Result<CameraConfig, pp_runtime::config::ConfigError> {
        let text = format!("[deployment]\nname = \"t\"\n[camera]\n{section}");
        ConfigFile::parse(std::path::Path::new("cell.toml"), &text)?.section("camera")
    }

    #[test]
    fn each_backend_comes_with_its_section_or_the_missing_one_is_named() {
        let c = camera(
            "backend = \"v4l2\"\n[camera.v4l2]\ndevices = [\"/dev/video0\", \"/dev/video2\"]\n",
        )
        .unwrap();
        match c.source().unwrap() {
            Source::V4l2(v) => assert_eq!(v.devices[1], "/dev/video2"),
            other => panic!("expected the v4l2 devices, found {other:?}"),
        }
        let c = camera("backend = \"mcap\"\n[camera.mcap]\npath = \"runs/\"\n").unwrap();
        assert!(matches!(c.source().unwrap(), Source::Mcap(m) if m.path == "runs/"));
        assert!(matches!(
            camera("").unwrap().source().unwrap(),
            Source::Pattern
        ));
        for (backend, key) in [
            ("v4l2", "camera.v4l2"),
            ("file", "camera.file"),
            ("mcap", "camera.mcap"),
        ] {
            let e = camera(&format!("backend = \"{backend}\"\n")).unwrap_err();
            assert_eq!(e.key.as_deref(), Some(key), "{e}");
        }
    }
}
