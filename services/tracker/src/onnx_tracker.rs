//! A learned point tracker behind [`PointTracker`]: an ONNX model with CoTracker3 online's
//! signature, run by ONNX Runtime (ort), window 16, step 1.
//!
//!   inputs:  video   float32 [1, T, 3, H, W]  RGB 0..255, oldest frame first
//!            queries float32 [1, N, 3]        (frame index in the window, x, y), pixels
//!   outputs: tracks     float32 [1, T, N, 2]  x, y per frame of the window
//!            visibility float32 [1, T, N]     probability the point is seen
//!
//! Each frame slides the window by one and runs the model on it; the newest row of `tracks`
//! places the points. The queries are the points where they were last placed, at the window's
//! newest frame before this one (a reseed or a prediction moves a query). Until the window is
//! full the first frame stands in for the missing older ones. The official checkpoint is
//! exported to this signature by `scripts/models/export_cotracker3_online.py`; the tests run a
//! model of the same signature that `scripts/models/make_test_point_tracker.py` writes
//! (`services/tracker/models/test_point_tracker.onnx`, it keeps each point where it is asked).
//!
//! The frames come as the tracker's grey images and are given to the model as three equal
//! channels. Buffers are allocated once, at the first frame; ONNX Runtime allocates its outputs.

use std::path::PathBuf;

use opencv::core::Mat;
use opencv::prelude::*;
use ort::value::TensorRef;

use crate::onnx::{Model, load, onnx_error};
use crate::tracking::{PointTracker, TrackedPoint, VisionError};

/// The window of CoTracker3 online.
pub const WINDOW: usize = 16;

/// Settings (`[tracker.onnx]`).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnnxTrackerParams {
    /// The model file.
    pub model: PathBuf,
    /// Visibility above which a point counts as seen.
    #[serde(default = "default_visible")]
    pub visible_above: f32,
    #[serde(default = "default_threads")]
    pub threads: usize,
}

fn default_visible() -> f32 {
    0.5
}
fn default_threads() -> usize {
    1
}

pub struct OnnxTracker {
    model: Model,
    visible_above: f32,
    /// The window, oldest frame first: `WINDOW` planes of width x height grey values (f32).
    frames: Vec<f32>,
    /// Where the newest frame goes (the window is a ring over `frames`).
    newest: usize,
    /// The model's input: the window in order, three channels.
    video: Vec<f32>,
    queries: Vec<f32>,
    out: Vec<TrackedPoint>,
    size: (usize, usize),
    started: bool,
}

impl OnnxTracker {
    /// Loads the model; a file that is not a model with this signature is an error naming it.
    pub fn new(params: &OnnxTrackerParams) -> Result<OnnxTracker, VisionError> {
        let model = load(
            &params.model,
            params.threads,
            "CoTracker3 online's signature",
            &["video", "queries"],
            &["tracks", "visibility"],
        )?;
        Ok(OnnxTracker {
            model,
            visible_above: params.visible_above,
            frames: Vec::new(),
            newest: 0,
            video: Vec::new(),
            queries: Vec::new(),
            out: Vec::new(),
            size: (0, 0),
            started: false,
        })
    }

    /// Copies `gray` into the window's slot `slot`.
    fn store(&mut self, slot: usize, gray: &Mat) -> Result<(), VisionError> {
        let (w, h) = self.size;
        if gray.cols() as usize != w || gray.rows() as usize != h {
            return Err(onnx_error(&self.model.path, "the frame size changed"));
        }
        let plane = &mut self.frames[slot * w * h..(slot + 1) * w * h];
        let bytes = gray.data_bytes()?;
        for (d, s) in plane.iter_mut().zip(bytes) {
            *d = f32::from(*s);
        }
        Ok(())
    }

    /// Runs the model on the window; the newest row of tracks into `out`.
    fn infer(&mut self) -> Result<(), VisionError> {
        let (w, h) = self.size;
        let plane = w * h;
        // The window in order, oldest first, each frame as three equal channels.
        for k in 0..WINDOW {
            let slot = (self.newest + 1 + k) % WINDOW;
            let src = &self.frames[slot * plane..(slot + 1) * plane];
            for c in 0..3 {
                let at = (k * 3 + c) * plane;
                self.video[at..at + plane].copy_from_slice(src);
            }
        }
        let n = self.out.len();
        for (i, p) in self.out.iter().enumerate() {
            self.queries[i * 3] = (WINDOW - 2) as f32;
            self.queries[i * 3 + 1] = p.x;
            self.queries[i * 3 + 2] = p.y;
        }
        let (session, path) = (&mut self.model.session, &self.model.path);
        let video = TensorRef::from_array_view(([1usize, WINDOW, 3, h, w], &self.video[..]))
            .map_err(|e| onnx_error(path, e))?;
        let queries = TensorRef::from_array_view(([1usize, n, 3], &self.queries[..]))
            .map_err(|e| onnx_error(path, e))?;
        let outputs = session
            .run(ort::inputs!["video" => video, "queries" => queries])
            .map_err(|e| onnx_error(path, e))?;
        let (shape, tracks) = outputs["tracks"]
            .try_extract_tensor::<f32>()
            .map_err(|e| onnx_error(path, e))?;
        if shape.len() != 4
            || shape[1] as usize != WINDOW
            || shape[2] as usize != n
            || shape[3] != 2
        {
            return Err(onnx_error(path, format!("tracks of shape {shape:?}")));
        }
        let (vshape, visibility) = outputs["visibility"]
            .try_extract_tensor::<f32>()
            .map_err(|e| onnx_error(path, e))?;
        if vshape.len() != 3 || vshape[1] as usize != WINDOW || vshape[2] as usize != n {
            return Err(onnx_error(path, format!("visibility of shape {vshape:?}")));
        }
        let last = WINDOW - 1;
        for (i, p) in self.out.iter_mut().enumerate() {
            let (x, y) = (tracks[(last * n + i) * 2], tracks[(last * n + i) * 2 + 1]);
            let seen = visibility[last * n + i] > self.visible_above;
            let inside = x >= 0.0 && y >= 0.0 && x <= (w - 1) as f32 && y <= (h - 1) as f32;
            *p = TrackedPoint {
                x,
                y,
                visible: seen && inside && x.is_finite() && y.is_finite(),
            };
        }
        Ok(())
    }
}

impl PointTracker for OnnxTracker {
    fn start(&mut self, gray: &Mat, points: &[TrackedPoint]) -> Result<(), VisionError> {
        let (w, h) = (gray.cols() as usize, gray.rows() as usize);
        if self.size != (w, h) {
            self.size = (w, h);
            self.frames = vec![0.0; WINDOW * w * h];
            self.video = vec![0.0; WINDOW * 3 * w * h];
        }
        // Until the window is full the first frame stands in for the older ones.
        for slot in 0..WINDOW {
            self.store(slot, gray)?;
        }
        self.newest = WINDOW - 1;
        self.out.clear();
        self.out.extend_from_slice(points);
        self.queries = vec![0.0; 3 * points.len()];
        self.started = true;
        Ok(())
    }

    fn track(&mut self, gray: &Mat, hidden: u32) -> Result<&[TrackedPoint], VisionError> {
        if !self.started {
            return Err(VisionError::NotStarted);
        }
        self.newest = (self.newest + 1) % WINDOW;
        self.store(self.newest, gray)?;
        self.infer()?;
        for (i, p) in self.out.iter_mut().enumerate() {
            if hidden & (1 << i) != 0 {
                p.visible = false;
            }
        }
        Ok(&self.out)
    }

    fn reseed(&mut self, index: usize, x: f32, y: f32) {
        if let Some(p) = self.out.get_mut(index) {
            (p.x, p.y) = (x, y);
        }
    }

    fn name(&self) -> &'static str {
        "onnx"
    }
}
