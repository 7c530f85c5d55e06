//! The `[recorder]` section.

use std::path::PathBuf;

use pp_runtime::ServiceSection;
use pp_runtime::config::{FieldError, Validate, check_range};
use pp_runtime::realtime::RealtimeConfig;
use serde::Deserialize;

/// How the views are stored: JPEG (small, what a lab keeps) or PNG (lossless, for replay that
/// must give the live run's points again).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ImageFormat {
    Jpeg,
    Png,
}

impl ImageFormat {
    /// The name Foxglove's `CompressedImage.format` takes.
    pub fn as_str(self) -> &'static str {
        match self {
            ImageFormat::Jpeg => "jpeg",
            ImageFormat::Png => "png",
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecorderConfig {
    /// Where the MCAP files go (relative to the folder the service runs in); created if absent.
    #[serde(default = "default_folder")]
    pub folder: PathBuf,
    /// A file is closed and the next one begun past this size...
    #[serde(default = "default_rotate_mb")]
    pub rotate_mb: f64,
    /// The folder's recordings are kept under this many megabytes: before a file is begun,
    /// the oldest go (counted in the heartbeat and the report).
    #[serde(default = "default_max_total_mb")]
    pub max_total_mb: f64,
    /// ... or this age.
    #[serde(default = "default_rotate_s")]
    pub rotate_s: f64,
    /// MCAP chunk size: a recorder killed mid-run leaves its file readable up to the last
    /// chunk written.
    #[serde(default = "default_chunk_kb")]
    pub chunk_kb: u32,
    /// The open chunk is written out at least this often, so a kill loses at most this much.
    #[serde(default = "default_flush_ms")]
    pub flush_ms: f64,
    #[serde(default = "default_image_format")]
    pub image_format: ImageFormat,
    /// How often the topics are read, ms. Within the topics' buffers: 64 robot states (64 ms at
    /// FCI's 1 kHz state rate), two stereo frames (66 ms at 30 fps).
    #[serde(default = "default_poll_ms")]
    pub poll_ms: f64,
    /// JPEG quality, 1-100.
    #[serde(default = "default_jpeg_quality")]
    pub jpeg_quality: u32,
    /// The cameras' calibration (the tracker's file): with it the points and the predicted
    /// chunk are drawn on the views, and the cameras are placed in 3D. Read when the first
    /// tracked frame comes (the simulator writes its own at start).
    #[serde(default)]
    pub calibration: Option<PathBuf>,
    #[serde(default)]
    pub live: LiveView,
    #[serde(default)]
    pub realtime: RealtimeConfig,
}

/// Foxglove's WebSocket server with the recording's channels.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LiveView {
    #[serde(default)]
    pub enabled: bool,
    /// The loopback unless set: the runtime's data is not for the whole network by default.
    #[serde(default = "default_host")]
    pub host: String,
    #[serde(default = "default_port")]
    pub port: u16,
    /// A client must give this as `?token=` in its address (the Foxglove app's connection
    /// URL); unset, any client of the allowed origins (the loopback, Foxglove's web app) may
    /// connect.
    #[serde(default)]
    pub token: Option<String>,
}

impl Default for LiveView {
    fn default() -> Self {
        LiveView {
            enabled: false,
            host: default_host(),
            port: default_port(),
            token: None,
        }
    }
}

fn default_folder() -> PathBuf {
    PathBuf::from("recordings")
}
fn default_poll_ms() -> f64 {
    10.0
}

fn default_rotate_mb() -> f64 {
    1024.0
}
fn default_max_total_mb() -> f64 {
    // Twenty files at the default rotation: hours of recording, far from a full disk.
    20_480.0
}
fn default_rotate_s() -> f64 {
    3600.0
}
fn default_chunk_kb() -> u32 {
    1024
}
fn default_flush_ms() -> f64 {
    1000.0
}
fn default_image_format() -> ImageFormat {
    ImageFormat::Jpeg
}
fn default_jpeg_quality() -> u32 {
    90
}
fn default_host() -> String {
    "127.0.0.1".into()
}
fn default_port() -> u16 {
    8765
}

impl Validate for RecorderConfig {
    fn validate(&self) -> Result<(), FieldError> {
        if self.folder.as_os_str().is_empty() {
            return Err(FieldError::new("folder", "expected a folder, found \"\""));
        }
        check_range("rotate_mb", self.rotate_mb, 1.0, 1.0e6)?;
        // Below the rotation size, each new file removes every older one: allowed, the
        // file being written is never removed.
        check_range("max_total_mb", self.max_total_mb, 1.0, 1.0e9)?;
        check_range("poll_ms", self.poll_ms, 1.0, 15.0)?;
        check_range("rotate_s", self.rotate_s, 1.0, 1.0e6)?;
        check_range("chunk_kb", self.chunk_kb, 16, 65_536)?;
        check_range("flush_ms", self.flush_ms, 10.0, 60_000.0)?;
        check_range("jpeg_quality", self.jpeg_quality, 1, 100)?;
        if self.live.host.is_empty() {
            return Err(FieldError::new(
                "live.host",
                "expected an address to listen on, found \"\"",
            ));
        }
        self.realtime.validate_nested()
    }
}

impl ServiceSection for RecorderConfig {
    fn realtime(&self) -> &RealtimeConfig {
        &self.realtime
    }
}
