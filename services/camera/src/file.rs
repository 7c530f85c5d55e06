//! The `file` backend: one recording per view, anything OpenCV's VideoCapture opens (an AVI or
//! MP4 file, or an image sequence given as a printf pattern such as `frames/%04d.png`), played
//! one frame per camera tick. At the end it starts again (`loop_playback`) or repeats the last
//! image flagged DROPPED. A repeated image (a recording of a frozen driver) is flagged FROZEN.
//! Frames must be 640x480, as the pipeline's: a recording of another size is refused at start.

use opencv::core::Mat;
use opencv::prelude::*;
use opencv::{imgproc, videoio};
use shared_types::method::{IMAGE_BYTES, IMAGE_HEIGHT, IMAGE_WIDTH};
use shared_types::view_flags;

use crate::backend::{CameraBackend, CaptureError, Shot, view_of};

struct Recording {
    path: String,
    capture: videoio::VideoCapture,
    bgr: Mat,
    /// The last image delivered (RGB), to repeat when the recording ends and to see a frozen one.
    last: Vec<u8>,
    delivered: u64,
}

pub struct FileCamera {
    views: Vec<Recording>,
    loop_playback: bool,
}

fn opencv_error(view: usize, path: &str, e: opencv::Error) -> CaptureError {
    CaptureError::Device {
        view,
        message: format!("{path}: {e}"),
    }
}

impl FileCamera {
    /// Opens one recording per view; a missing, unreadable or wrongly sized one is an error
    /// naming it.
    pub fn open(paths: &[String], loop_playback: bool) -> Result<FileCamera, CaptureError> {
        let mut views = Vec::new();
        for (view, path) in paths.iter().enumerate() {
            let capture = videoio::VideoCapture::from_file(path, videoio::CAP_ANY)
                .map_err(|e| opencv_error(view, path, e))?;
            if !capture
                .is_opened()
                .map_err(|e| opencv_error(view, path, e))?
            {
                return Err(CaptureError::Device {
                    view,
                    message: format!(
                        "{path}: OpenCV cannot open it (missing, unreadable, or a format without a decoder)"
                    ),
                });
            }
            let w = capture
                .get(videoio::CAP_PROP_FRAME_WIDTH)
                .map_err(|e| opencv_error(view, path, e))? as usize;
            let h = capture
                .get(videoio::CAP_PROP_FRAME_HEIGHT)
                .map_err(|e| opencv_error(view, path, e))? as usize;
            if (w, h) != (IMAGE_WIDTH, IMAGE_HEIGHT) {
                return Err(CaptureError::Device {
                    view,
                    message: format!(
                        "{path}: frames are {w}x{h}, the pipeline takes {IMAGE_WIDTH}x{IMAGE_HEIGHT}"
                    ),
                });
            }
            views.push(Recording {
                path: path.clone(),
                capture,
                bgr: Mat::default(),
                last: vec![0; IMAGE_BYTES],
                delivered: 0,
            });
        }
        Ok(FileCamera {
            views,
            loop_playback,
        })
    }

    /// Frames delivered from view `view`'s recording so far.
    pub fn delivered(&self, view: usize) -> u64 {
        self.views[view].delivered
    }
}

impl CameraBackend for FileCamera {
    fn capture(&mut self, view: usize, out: &mut [u8]) -> Result<Shot, CaptureError> {
        let loop_playback = self.loop_playback;
        let r = view_of(&mut self.views, view, out)?;
        let t_capture_ns = pp_runtime::monotonic_ns();
        let e = |e| opencv_error(view, &r.path, e);
        let mut got = r.capture.read(&mut r.bgr).map_err(e)? && !r.bgr.empty();
        if !got && loop_playback && r.delivered > 0 {
            r.capture
                .set(videoio::CAP_PROP_POS_FRAMES, 0.0)
                .map_err(|e| opencv_error(view, &r.path, e))?;
            got = r
                .capture
                .read(&mut r.bgr)
                .map_err(|e| opencv_error(view, &r.path, e))?
                && !r.bgr.empty();
        }
        if !got {
            out.copy_from_slice(&r.last);
            return Ok(Shot {
                t_capture_ns,
                flags: view_flags::DROPPED,
            });
        }
        if (r.bgr.cols() as usize, r.bgr.rows() as usize) != (IMAGE_WIDTH, IMAGE_HEIGHT) {
            return Err(CaptureError::Device {
                view,
                message: format!("{}: a frame of {}x{}", r.path, r.bgr.cols(), r.bgr.rows()),
            });
        }
        bgr_into_rgb(&r.bgr, out).map_err(|e| opencv_error(view, &r.path, e))?;
        let frozen = r.delivered > 0 && r.last.as_slice() == &*out;
        r.last.copy_from_slice(out);
        r.delivered += 1;
        Ok(Shot {
            t_capture_ns,
            flags: if frozen { view_flags::FROZEN } else { 0 },
        })
    }

    fn name(&self) -> &'static str {
        "file"
    }
}

/// Converts a 640x480 BGR frame into `out` (row-major RGB8) in place: no buffer in between.
pub(crate) fn bgr_into_rgb(bgr: &Mat, out: &mut [u8]) -> opencv::Result<()> {
    let mut flat =
        Mat::new_rows_cols_with_data_mut(IMAGE_HEIGHT as i32, (IMAGE_WIDTH * 3) as i32, out)?;
    let mut rgb = flat.reshape_mut(3, IMAGE_HEIGHT as i32)?;
    imgproc::cvt_color_def(bgr, &mut rgb, imgproc::COLOR_BGR2RGB)
}
