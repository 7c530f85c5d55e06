//! The camera device trait: nothing above it knows which backend runs.

use shared_types::method::IMAGE_BYTES;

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

/// View `view` of a backend's `views`, checked with the buffer `capture` writes it into: the
/// two mistakes a caller can make, said the same way by every backend.
pub fn view_of<'v, T>(
    views: &'v mut [T],
    view: usize,
    out: &[u8],
) -> Result<&'v mut T, CaptureError> {
    if out.len() != IMAGE_BYTES {
        return Err(CaptureError::Device {
            view,
            message: format!("expected {IMAGE_BYTES} bytes, got {}", out.len()),
        });
    }
    let n = views.len();
    views.get_mut(view).ok_or_else(|| CaptureError::Device {
        view,
        message: format!("no such view (the backend has {n})"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_view_the_backend_lacks_or_a_short_buffer_is_an_error_not_a_panic() {
        let mut views = [0u8; 2];
        let mut out = vec![0u8; IMAGE_BYTES];
        assert!(view_of(&mut views, 1, &out).is_ok());
        let e = view_of(&mut views, 2, &out).unwrap_err().to_string();
        assert_eq!(e, "view 2: no such view (the backend has 2)");
        out.pop();
        let e = view_of(&mut views, 0, &out).unwrap_err().to_string();
        assert!(e.contains(&format!("expected {IMAGE_BYTES} bytes")), "{e}");
    }
}
