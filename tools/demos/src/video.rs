//! A demonstration's views, read in step: one frame of each video at a time, as row-major RGB8
//! (the layout of the camera service's `StereoFrame`), each checked against its camera.

use std::path::{Path, PathBuf};

use opencv::core::Mat;
use opencv::prelude::*;
use opencv::{imgproc, videoio};
use pp_geometry::camera::Camera;
use shared_types::method::{IMAGE_HEIGHT, IMAGE_WIDTH, VIEWS};

use crate::DemoError;

pub struct StereoVideo {
    paths: [PathBuf; VIEWS],
    captures: [videoio::VideoCapture; VIEWS],
    frames: usize,
    fps: f64,
    next: usize,
    bgr: Mat,
    rgb: Mat,
}

impl StereoVideo {
    /// Opens one video per view; each must open, have frames of its camera's size (the
    /// runtime's 640x480) and as many frames as the others.
    pub fn open(
        paths: &[PathBuf; VIEWS],
        cameras: &[Camera; VIEWS],
    ) -> Result<StereoVideo, DemoError> {
        let mut frames = [0usize; VIEWS];
        let mut fps = 0.0;
        let mut captures = Vec::with_capacity(VIEWS);
        for v in 0..VIEWS {
            let path = &paths[v];
            // FFmpeg's demuxers: a demonstration is a video file (OpenCV's other back-ends
            // would take a missing file for an image-sequence pattern).
            let cap = videoio::VideoCapture::from_file(path, videoio::CAP_FFMPEG)
                .map_err(|e| DemoError::input(path, format!("cannot be read as a video: {e}")))?;
            if !cap.is_opened()? {
                return Err(DemoError::input(
                    path,
                    "cannot be read as a video (OpenCV cannot open it)",
                ));
            }
            let (w, h) = (
                cap.get(videoio::CAP_PROP_FRAME_WIDTH)? as u32,
                cap.get(videoio::CAP_PROP_FRAME_HEIGHT)? as u32,
            );
            let want = cameras[v].image_size;
            if [w, h] != want || want != [IMAGE_WIDTH as u32, IMAGE_HEIGHT as u32] {
                return Err(DemoError::input(
                    path,
                    format!(
                        "frames are {w}x{h}; camera {:?} is {}x{} in the calibration, the runtime takes {IMAGE_WIDTH}x{IMAGE_HEIGHT}",
                        cameras[v].name, want[0], want[1]
                    ),
                ));
            }
            let n = cap.get(videoio::CAP_PROP_FRAME_COUNT)?;
            if !(n >= 1.0) {
                return Err(DemoError::input(path, "has no frames"));
            }
            frames[v] = n as usize;
            fps = cap.get(videoio::CAP_PROP_FPS)?;
            captures.push(cap);
        }
        let captures: [videoio::VideoCapture; VIEWS] = captures
            .try_into()
            .map_err(|_| DemoError::Model("views".into()))?;
        if frames.iter().any(|&n| n != frames[0]) {
            return Err(DemoError::input(
                &paths[1],
                format!(
                    "{} frames, but {} has {}: the views must be recorded together",
                    frames[1],
                    paths[0].display(),
                    frames[0]
                ),
            ));
        }
        Ok(StereoVideo {
            paths: paths.clone(),
            captures,
            frames: frames[0],
            fps,
            next: 0,
            bgr: Mat::default(),
            rgb: Mat::default(),
        })
    }

    /// Frames per view, as the containers declare them.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Frames per second, as the containers declare it.
    pub fn fps(&self) -> f64 {
        self.fps
    }

    /// Reads the next pair into `out` (row-major RGB8 per view); false at the end of both.
    pub fn read(&mut self, out: &mut [Vec<u8>; VIEWS]) -> Result<bool, DemoError> {
        let mut ended = [false; VIEWS];
        for v in 0..VIEWS {
            let got = self.captures[v].read(&mut self.bgr)? && !self.bgr.empty();
            if !got {
                ended[v] = true;
                continue;
            }
            imgproc::cvt_color_def(&self.bgr, &mut self.rgb, imgproc::COLOR_BGR2RGB)?;
            let bytes = self.rgb.data_bytes()?;
            out[v].clear();
            out[v].extend_from_slice(bytes);
        }
        match ended {
            [true, true] => {
                if self.next != self.frames {
                    return Err(self.short(0));
                }
                Ok(false)
            }
            [false, false] => {
                self.next += 1;
                Ok(true)
            }
            [a, _] => Err(self.short(if a { 0 } else { 1 })),
        }
    }

    fn short(&self, view: usize) -> DemoError {
        DemoError::input(
            &self.paths[view],
            format!(
                "ends after {} frames, its container declares {}{}",
                self.next,
                self.frames,
                if VIEWS > 1 {
                    " (the views must be recorded together)"
                } else {
                    ""
                }
            ),
        )
    }

    pub fn path(&self, view: usize) -> &Path {
        &self.paths[view]
    }
}
