//! The `[camera]` section.

use pp_runtime::ServiceSection;
use pp_runtime::config::{FieldError, Validate, check_range};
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
    #[serde(default)]
    pub realtime: RealtimeConfig,
}

fn default_backend() -> Backend {
    Backend::Pattern
}

fn default_fps() -> f64 {
    30.0
}

impl Validate for CameraConfig {
    fn validate(&self) -> Result<(), FieldError> {
        check_range("fps", self.fps, 1.0, 120.0)?;
        match (&self.backend, &self.file) {
            (Backend::File, None) => {
                return Err(FieldError::new(
                    "file",
                    "expected a [camera.file] section with `paths` for backend \"file\"",
                ));
            }
            (_, Some(f)) if f.paths.len() != shared_types::method::VIEWS => {
                return Err(FieldError::new(
                    "file.paths",
                    format!(
                        "expected {} paths, one per view, found {}",
                        shared_types::method::VIEWS,
                        f.paths.len()
                    ),
                ));
            }
            _ => {}
        }
        match (&self.backend, &self.v4l2) {
            (Backend::V4l2, None) => {
                return Err(FieldError::new(
                    "v4l2",
                    "expected a [camera.v4l2] section with `devices` for backend \"v4l2\"",
                ));
            }
            (_, Some(v)) if v.devices.len() != shared_types::method::VIEWS => {
                return Err(FieldError::new(
                    "v4l2.devices",
                    format!(
                        "expected {} devices, one per view, found {}",
                        shared_types::method::VIEWS,
                        v.devices.len()
                    ),
                ));
            }
            _ => {}
        }
        self.realtime.validate_nested()
    }
}

impl ServiceSection for CameraConfig {
    fn realtime(&self) -> &RealtimeConfig {
        &self.realtime
    }
}
