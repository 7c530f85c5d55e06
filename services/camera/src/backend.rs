//! The camera device trait: nothing above it knows which backend runs.

/// One captured view.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shot {
    /// `CLOCK_MONOTONIC` time of the exposure (or the best estimate the backend has).
    pub t_capture_ns: u64,
    /// [`shared_types::view_flags`] the backend found (dropped, frozen).
    pub flags: u32,
}

#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    #[error("view {view}: {message}")]
    Device { view: usize, message: String },
}

pub trait CameraBackend {
    /// Writes view `view`'s newest image, RGB8 row-major, into `out` (exactly one view's bytes).
    fn capture(&mut self, view: usize, out: &mut [u8]) -> Result<Shot, CaptureError>;

    /// A short name for logs and the report.
    fn name(&self) -> &'static str;
}
