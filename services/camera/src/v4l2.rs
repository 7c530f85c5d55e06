//! The `v4l2` backend: OpenCV's VideoCapture on a V4L2 node per view (`/dev/video0`; a
//! RealSense D435's colour stream is one), 640x480 at the configured rate.
//!
//! A device missing or busy at start stops the service with a message that says which. A device
//! that fails at run time (unplugged, driver reset) is closed; its view repeats the last image
//! flagged DROPPED, and it is reopened with exponential back-off (100 ms doubling to 5 s), so
//! the watchdog sees a stale camera rather than a service that died.

use std::path::Path;

use opencv::core::Mat;
use opencv::prelude::*;
use opencv::videoio;
use shared_types::method::{IMAGE_BYTES, IMAGE_HEIGHT, IMAGE_WIDTH};
use shared_types::view_flags;

use crate::backend::{CameraBackend, CaptureError, Shot, view_of};

/// Reopen delays: 100 ms, doubling, at most 5 s.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Backoff {
    pub first_ns: u64,
    pub max_ns: u64,
    next_ns: u64,
    due_ns: u64,
}

impl Backoff {
    pub const fn new(first_ns: u64, max_ns: u64) -> Backoff {
        Backoff {
            first_ns,
            max_ns,
            next_ns: first_ns,
            due_ns: 0,
        }
    }

    /// A failure at `now_ns`: the next attempt is due after the current delay, which doubles.
    pub fn failed(&mut self, now_ns: u64) {
        self.due_ns = now_ns + self.next_ns;
        self.next_ns = (self.next_ns * 2).min(self.max_ns);
    }

    /// A success: the delays start again from the first.
    pub fn succeeded(&mut self) {
        self.next_ns = self.first_ns;
        self.due_ns = 0;
    }

    pub fn due(&self, now_ns: u64) -> bool {
        now_ns >= self.due_ns
    }
}

/// Opens a device; a trait so that the reopen logic is tested without hardware.
pub trait Opener {
    fn open(&mut self, device: &str) -> Result<videoio::VideoCapture, String>;
}

/// The real opener: V4L2 through OpenCV, 640x480, `fps`.
pub struct V4l2Opener {
    pub fps: f64,
}

impl Opener for V4l2Opener {
    fn open(&mut self, device: &str) -> Result<videoio::VideoCapture, String> {
        if !Path::new(device).exists() {
            return Err(format!(
                "{device}: no such device (is the camera plugged in? `v4l2-ctl --list-devices`)"
            ));
        }
        let mut cap = videoio::VideoCapture::from_file(device, videoio::CAP_V4L2)
            .map_err(|e| format!("{device}: {e}"))?;
        if !cap.is_opened().map_err(|e| format!("{device}: {e}"))? {
            return Err(format!(
                "{device}: cannot be opened for capture (busy in another process, or not a capture node)"
            ));
        }
        let set = |cap: &mut videoio::VideoCapture, prop, v: f64| {
            cap.set(prop, v).map_err(|e| format!("{device}: {e}"))
        };
        set(&mut cap, videoio::CAP_PROP_FRAME_WIDTH, IMAGE_WIDTH as f64)?;
        set(
            &mut cap,
            videoio::CAP_PROP_FRAME_HEIGHT,
            IMAGE_HEIGHT as f64,
        )?;
        set(&mut cap, videoio::CAP_PROP_FPS, self.fps)?;
        let (w, h) = (
            cap.get(videoio::CAP_PROP_FRAME_WIDTH).unwrap_or(0.0) as usize,
            cap.get(videoio::CAP_PROP_FRAME_HEIGHT).unwrap_or(0.0) as usize,
        );
        if (w, h) != (IMAGE_WIDTH, IMAGE_HEIGHT) {
            return Err(format!(
                "{device}: delivers {w}x{h}, not {IMAGE_WIDTH}x{IMAGE_HEIGHT}"
            ));
        }
        Ok(cap)
    }
}

struct Device {
    path: String,
    capture: Option<videoio::VideoCapture>,
    backoff: Backoff,
    bgr: Mat,
    last: Vec<u8>,
    reopens: u64,
}

pub struct V4l2Camera<O: Opener> {
    opener: O,
    devices: Vec<Device>,
}

impl<O: Opener> V4l2Camera<O> {
    /// Opens every device now; one that cannot be opened is an error naming it.
    pub fn open(mut opener: O, paths: &[String]) -> Result<V4l2Camera<O>, CaptureError> {
        let mut devices = Vec::new();
        for (view, path) in paths.iter().enumerate() {
            let capture = opener
                .open(path)
                .map_err(|message| CaptureError::Device { view, message })?;
            devices.push(Device {
                path: path.clone(),
                capture: Some(capture),
                backoff: Backoff::new(100_000_000, 5_000_000_000),
                bgr: Mat::default(),
                last: vec![0; IMAGE_BYTES],
                reopens: 0,
            });
        }
        Ok(V4l2Camera { opener, devices })
    }

    /// Successful reopens of view `view` so far.
    pub fn reopens(&self, view: usize) -> u64 {
        self.devices[view].reopens
    }

    /// Whether view `view`'s device is open now.
    pub fn is_open(&self, view: usize) -> bool {
        self.devices[view].capture.is_some()
    }

    /// Captures at a given time (the trait method passes the monotonic clock).
    pub fn capture_at(
        &mut self,
        view: usize,
        out: &mut [u8],
        now_ns: u64,
    ) -> Result<Shot, CaptureError> {
        let d = view_of(&mut self.devices, view, out)?;
        if d.capture.is_none() && d.backoff.due(now_ns) {
            match self.opener.open(&d.path) {
                Ok(c) => {
                    tracing::warn!(device = %d.path, "camera reopened");
                    d.capture = Some(c);
                    d.reopens += 1;
                }
                Err(e) => {
                    tracing::warn!(device = %d.path, "reopen failed: {e}");
                    d.backoff.failed(now_ns);
                }
            }
        }
        let got = match d.capture.as_mut() {
            Some(c) => {
                c.read(&mut d.bgr).unwrap_or(false)
                    && !d.bgr.empty()
                    && d.bgr.cols() as usize == IMAGE_WIDTH
                    && d.bgr.rows() as usize == IMAGE_HEIGHT
            }
            None => false,
        };
        if !got {
            if d.capture.take().is_some() {
                tracing::error!(device = %d.path, "camera lost: reopening with back-off");
                d.backoff.failed(now_ns);
            }
            out.copy_from_slice(&d.last);
            return Ok(Shot {
                t_capture_ns: now_ns,
                flags: view_flags::DROPPED,
            });
        }
        crate::file::bgr_into_rgb(&d.bgr, out).map_err(|e| CaptureError::Device {
            view,
            message: format!("{}: {e}", d.path),
        })?;
        // A frame, not just an open: only now do the reopen delays start again from the first.
        d.backoff.succeeded();
        let frozen = d.last.as_slice() == &*out;
        d.last.copy_from_slice(out);
        Ok(Shot {
            t_capture_ns: now_ns,
            flags: if frozen { view_flags::FROZEN } else { 0 },
        })
    }
}

impl<O: Opener> CameraBackend for V4l2Camera<O> {
    fn capture(&mut self, view: usize, out: &mut [u8]) -> Result<Shot, CaptureError> {
        self.capture_at(view, out, pp_runtime::monotonic_ns())
    }

    fn name(&self) -> &'static str {
        "v4l2"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn back_off_doubles_to_its_ceiling_and_resets_on_success() {
        let mut b = Backoff::new(100, 500);
        assert!(b.due(0));
        b.failed(1000);
        assert!(!b.due(1099) && b.due(1100));
        b.failed(1100);
        assert!(!b.due(1299) && b.due(1300));
        b.failed(1300);
        b.failed(1700);
        assert!(!b.due(2199) && b.due(2200), "capped at 500");
        b.succeeded();
        b.failed(3000);
        assert!(b.due(3100));
    }

    #[test]
    fn a_missing_device_is_named() {
        let e = V4l2Opener { fps: 30.0 }
            .open("/dev/video-pp-missing")
            .unwrap_err();
        assert!(e.contains("/dev/video-pp-missing: no such device"), "{e}");
    }

    #[test]
    fn a_node_that_is_not_a_camera_cannot_be_opened() {
        // /dev/null exists but is no V4L2 capture node: the message says so, not "missing".
        let e = V4l2Opener { fps: 30.0 }.open("/dev/null").unwrap_err();
        assert!(
            e.contains("/dev/null") && !e.contains("no such device"),
            "{e}"
        );
    }

    /// An opener that fails a set number of times, counting attempts (the camera hardware is
    /// what this replaces; the reopen schedule around it is under test).
    struct Flaky {
        attempts: u32,
        fail_first: u32,
    }

    impl Opener for Flaky {
        fn open(&mut self, device: &str) -> Result<videoio::VideoCapture, String> {
            self.attempts += 1;
            if self.attempts <= self.fail_first {
                return Err(format!("{device}: busy"));
            }
            // A VideoCapture that opens nothing: reads fail, as an unplugged device's do.
            videoio::VideoCapture::default().map_err(|e| e.to_string())
        }
    }

    #[test]
    fn a_lost_device_is_reopened_on_the_back_off_schedule() {
        let mut cam = V4l2Camera::open(
            Flaky {
                attempts: 0,
                fail_first: 1,
            },
            &["/dev/video7".into()],
        )
        .err()
        .map(|e| e.to_string());
        assert_eq!(
            cam.take().unwrap(),
            "view 0: /dev/video7: busy",
            "a busy device at start is an error"
        );

        let mut cam = V4l2Camera::open(
            Flaky {
                attempts: 0,
                fail_first: 0,
            },
            &["/dev/video7".into()],
        )
        .unwrap();
        let mut out = vec![0u8; IMAGE_BYTES];
        let ms = 1_000_000;
        // The (dead) device delivers nothing: DROPPED, closed, reopen due in 100 ms.
        assert_eq!(
            cam.capture_at(0, &mut out, 0).unwrap().flags,
            view_flags::DROPPED
        );
        assert!(!cam.is_open(0));
        cam.capture_at(0, &mut out, 50 * ms).unwrap();
        assert_eq!(cam.opener.attempts, 1, "no attempt before the delay");
        cam.capture_at(0, &mut out, 100 * ms).unwrap();
        assert_eq!(cam.opener.attempts, 2, "reopened after 100 ms");
        assert_eq!(cam.reopens(0), 1);
        // It fails again at once: the next delay is 200 ms.
        cam.capture_at(0, &mut out, 250 * ms).unwrap();
        assert_eq!(cam.opener.attempts, 2);
        cam.capture_at(0, &mut out, 300 * ms).unwrap();
        assert_eq!(cam.opener.attempts, 3, "reopened after 200 ms more");
    }
}
