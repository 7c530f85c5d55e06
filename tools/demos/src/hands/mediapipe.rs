//! MediaPipe Hands in Rust with ONNX Runtime: the palm detector and the hand-landmark model of
//! PyPI's `mediapipe` 0.10.21 wheel, converted to ONNX (`models/mediapipe/`, made by
//! `scripts/models/convert_mediapipe_hands.py`), and the glue of MediaPipe's hand graph (its
//! settings; the reference runs `Hands(static_image_mode=True, max_num_hands=1,
//! min_detection_confidence=0.5)` on every frame):
//!
//! 1. the frame letterboxed into 192x192 (aspect kept, zero border), values in [0, 1];
//! 2. the palm detector: 2016 SSD anchors (4 layers, strides 8, 16, 16, 16, min scale
//!    0.1484375, max 0.75, two anchors per cell, fixed size), boxes and 7 keypoints decoded
//!    against them (scale 192), sigmoid scores of at least 0.5, weighted non-maximum
//!    suppression (IoU 0.3); the best palm only (one hand);
//! 3. the hand's region: the palm box turned so that wrist (keypoint 0) to middle-finger knuckle
//!    (keypoint 2) points up, shifted half its height towards the fingers, squared on its long
//!    side and grown 2.6 times;
//! 4. that region warped to 224x224 (edges replicated), the landmark model: 21 landmarks in the
//!    crop, a presence score (at least 0.5), handedness; the landmarks projected back into the
//!    frame.

use std::path::Path;

use opencv::core::{
    BORDER_CONSTANT, BORDER_REPLICATE, CV_32FC3, Mat, Point2f, Scalar, Size, Vector,
};
use opencv::imgproc;
use opencv::prelude::*;
use ort::value::TensorRef;
use pp_geometry::human::HAND_POINTS;
use pp_runtime::onnx::{ExecutionProvider, OnnxModel};
use shared_types::method::{IMAGE_HEIGHT, IMAGE_WIDTH, VIEWS};

use super::{HandLandmarks, ViewHand};
use crate::DemoError;
use crate::input::DemoDir;

/// The palm detector's input side, pixels.
pub const PALM_SIZE: usize = 192;
/// The landmark model's input side, pixels.
pub const LANDMARK_SIZE: usize = 224;
pub const ANCHORS: usize = 2016;
/// MediaPipe's hand landmarks.
pub const LANDMARKS: usize = 21;

/// The reference's `min_detection_confidence`.
pub const MIN_DETECTION_SCORE: f32 = 0.5;
/// MediaPipe's hand presence threshold.
pub const MIN_PRESENCE: f32 = 0.5;
const NMS_IOU: f32 = 0.3;
const ROI_SCALE: f32 = 2.6;
const ROI_SHIFT_Y: f32 = -0.5;

pub const PALM_MODEL: &str = "palm_detection_full.onnx";
pub const LANDMARK_MODEL: &str = "hand_landmark_full.onnx";

/// Which hand MediaPipe says it is (its labels assume a mirrored, selfie-view image).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Handedness {
    Left,
    Right,
}

/// One hand found in an image.
#[derive(Debug, Clone, PartialEq)]
pub struct Detected {
    /// The 21 landmarks, pixels of the image.
    pub landmarks_px: [[f32; 2]; LANDMARKS],
    pub presence: f32,
    pub handedness: Handedness,
    /// The model's handedness output: the probability of MediaPipe's first label, "Left"
    /// (its `handedness.txt`: Left, Right; binary classification).
    pub left_score: f32,
    pub palm_score: f32,
}

#[derive(Debug, Clone, Copy)]
struct Palm {
    /// Normalised to the letterboxed square: centre, size; keypoints.
    cx: f32,
    cy: f32,
    w: f32,
    h: f32,
    keypoints: [[f32; 2]; 7],
    score: f32,
}

/// The region of interest of the landmark model: centre and side in pixels, rotation (rad).
#[derive(Debug, Clone, Copy)]
struct Roi {
    cx: f32,
    cy: f32,
    side: f32,
    rotation: f32,
}

pub struct MediaPipeHands {
    palm: OnnxModel,
    landmark: OnnxModel,
    anchors: Vec<[f32; 2]>,
    palm_input: Vec<f32>,
    landmark_input: Vec<f32>,
}

/// The anchor centres of MediaPipe's palm detector (its SsdAnchorsCalculator options), in
/// the order of the model's outputs.
pub fn palm_anchors() -> Vec<[f32; 2]> {
    const STRIDES: [usize; 4] = [8, 16, 16, 16];
    let mut anchors = Vec::with_capacity(ANCHORS);
    let mut layer = 0;
    while layer < STRIDES.len() {
        let mut last = layer;
        let mut per_cell = 0;
        while last < STRIDES.len() && STRIDES[last] == STRIDES[layer] {
            // One anchor of aspect 1 at the layer's scale, one at the interpolated scale: with
            // a fixed anchor size only their count matters.
            per_cell += 2;
            last += 1;
        }
        let side = PALM_SIZE.div_ceil(STRIDES[layer]);
        for y in 0..side {
            for x in 0..side {
                for _ in 0..per_cell {
                    anchors.push([
                        (x as f32 + 0.5) / side as f32,
                        (y as f32 + 0.5) / side as f32,
                    ]);
                }
            }
        }
        layer = last;
    }
    anchors
}

fn iou(a: &Palm, b: &Palm) -> f32 {
    let (ax0, ay0, ax1, ay1) = (
        a.cx - a.w / 2.0,
        a.cy - a.h / 2.0,
        a.cx + a.w / 2.0,
        a.cy + a.h / 2.0,
    );
    let (bx0, by0, bx1, by1) = (
        b.cx - b.w / 2.0,
        b.cy - b.h / 2.0,
        b.cx + b.w / 2.0,
        b.cy + b.h / 2.0,
    );
    let iw = (ax1.min(bx1) - ax0.max(bx0)).max(0.0);
    let ih = (ay1.min(by1) - ay0.max(by0)).max(0.0);
    let inter = iw * ih;
    let union = a.w * a.h + b.w * b.h - inter;
    if union <= 0.0 { 0.0 } else { inter / union }
}

/// MediaPipe's weighted non-maximum suppression; the best detection first.
fn weighted_nms(mut palms: Vec<Palm>) -> Vec<Palm> {
    palms.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut out = Vec::new();
    while let Some(top) = palms.first().copied() {
        let (close, rest): (Vec<Palm>, Vec<Palm>) =
            palms.into_iter().partition(|p| iou(p, &top) > NMS_IOU);
        let total: f32 = close.iter().map(|p| p.score).sum();
        let mut merged = top;
        let avg =
            |f: &dyn Fn(&Palm) -> f32| close.iter().map(|p| p.score * f(p)).sum::<f32>() / total;
        // MediaPipe averages the box corners; the centre and size follow from them.
        let (x0, y0) = (avg(&|p| p.cx - p.w / 2.0), avg(&|p| p.cy - p.h / 2.0));
        let (x1, y1) = (avg(&|p| p.cx + p.w / 2.0), avg(&|p| p.cy + p.h / 2.0));
        (merged.cx, merged.cy, merged.w, merged.h) =
            ((x0 + x1) / 2.0, (y0 + y1) / 2.0, x1 - x0, y1 - y0);
        for k in 0..7 {
            merged.keypoints[k] = [avg(&|p| p.keypoints[k][0]), avg(&|p| p.keypoints[k][1])];
        }
        out.push(merged);
        palms = rest;
    }
    out
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x.clamp(-100.0, 100.0)).exp())
}

/// An angle into [-pi, pi).
fn normalise_radians(a: f32) -> f32 {
    use std::f32::consts::PI;
    a - 2.0 * PI * ((a + PI) / (2.0 * PI)).floor()
}

impl MediaPipeHands {
    /// Loads the two models from `dir` (models/mediapipe).
    pub fn load(dir: &Path) -> Result<MediaPipeHands, DemoError> {
        let load = |file: &str, outputs: &[&str]| {
            OnnxModel::load(
                &dir.join(file),
                1,
                ExecutionProvider::Cpu,
                "a MediaPipe Hands model",
                &["input_1"],
                outputs,
            )
            .map_err(|e| DemoError::input(&e.path, e.message))
        };
        Ok(MediaPipeHands {
            palm: load(PALM_MODEL, &["Identity", "Identity_1"])?,
            landmark: load(
                LANDMARK_MODEL,
                &["Identity", "Identity_1", "Identity_2", "Identity_3"],
            )?,
            anchors: palm_anchors(),
            palm_input: vec![0.0; PALM_SIZE * PALM_SIZE * 3],
            landmark_input: vec![0.0; LANDMARK_SIZE * LANDMARK_SIZE * 3],
        })
    }

    /// The palm detector's raw outputs (2016 x 18 box values, 2016 scores) on an NHWC input in
    /// [0, 1] (for the conversion's parity test).
    pub fn run_palm(&mut self, input: &[f32]) -> Result<(Vec<f32>, Vec<f32>), DemoError> {
        let path = self.palm.path.clone();
        let err = |e: ort::Error| DemoError::Model(format!("{}: {e}", path.display()));
        let x =
            TensorRef::from_array_view(([1usize, PALM_SIZE, PALM_SIZE, 3], input)).map_err(err)?;
        let out = self
            .palm
            .session
            .run(ort::inputs!["input_1" => x])
            .map_err(err)?;
        let boxes = out["Identity"]
            .try_extract_tensor::<f32>()
            .map_err(err)?
            .1
            .to_vec();
        let scores = out["Identity_1"]
            .try_extract_tensor::<f32>()
            .map_err(err)?
            .1
            .to_vec();
        Ok((boxes, scores))
    }

    /// The landmark model's raw outputs (63 landmark values, presence, handedness, 63 world
    /// landmark values) on an NHWC input in [0, 1].
    pub fn run_landmarks(&mut self, input: &[f32]) -> Result<[Vec<f32>; 4], DemoError> {
        let path = self.landmark.path.clone();
        let err = |e: ort::Error| DemoError::Model(format!("{}: {e}", path.display()));
        let x = TensorRef::from_array_view(([1usize, LANDMARK_SIZE, LANDMARK_SIZE, 3], input))
            .map_err(err)?;
        let out = self
            .landmark
            .session
            .run(ort::inputs!["input_1" => x])
            .map_err(err)?;
        let get = |n: &str| -> Result<Vec<f32>, DemoError> {
            Ok(out[n].try_extract_tensor::<f32>().map_err(err)?.1.to_vec())
        };
        Ok([
            get("Identity")?,
            get("Identity_1")?,
            get("Identity_2")?,
            get("Identity_3")?,
        ])
    }

    /// The hand in a row-major RGB8 image of `width` x `height`, if one is found.
    pub fn detect(
        &mut self,
        rgb: &[u8],
        width: usize,
        height: usize,
    ) -> Result<Option<Detected>, DemoError> {
        let image = Mat::new_rows_cols_with_data(height as i32, (width * 3) as i32, rgb)?
            .reshape(3, height as i32)?
            .try_clone()?;
        // 1. Letterbox into the palm detector's square.
        let scale = PALM_SIZE as f32 / width.max(height) as f32;
        let (rw, rh) = (
            (width as f32 * scale).round() as i32,
            (height as f32 * scale).round() as i32,
        );
        let (pad_x, pad_y) = ((PALM_SIZE as i32 - rw) / 2, (PALM_SIZE as i32 - rh) / 2);
        // As MediaPipe warps it (the image's corners onto the letterbox's), zero outside.
        let (w, h) = (width as f32, height as f32);
        let src: Vector<Point2f> = [
            Point2f::new(0.0, 0.0),
            Point2f::new(w, 0.0),
            Point2f::new(0.0, h),
        ]
        .into_iter()
        .collect();
        let (ox, oy) = (pad_x as f32, pad_y as f32);
        let dst: Vector<Point2f> = [
            Point2f::new(ox, oy),
            Point2f::new(ox + rw as f32, oy),
            Point2f::new(ox, oy + rh as f32),
        ]
        .into_iter()
        .collect();
        let m = imgproc::get_affine_transform(&src, &dst)?;
        let mut square = Mat::default();
        imgproc::warp_affine(
            &image,
            &mut square,
            &m,
            Size::new(PALM_SIZE as i32, PALM_SIZE as i32),
            imgproc::INTER_LINEAR,
            BORDER_CONSTANT,
            Scalar::all(0.0),
        )?;
        to_unit_floats(&square, &mut self.palm_input)?;
        let input = std::mem::take(&mut self.palm_input);
        let (boxes, scores) = self.run_palm(&input)?;
        self.palm_input = input;
        // 2. Decode against the anchors, keep the confident ones, suppress overlaps.
        let s = PALM_SIZE as f32;
        let palms: Vec<Palm> = (0..ANCHORS)
            .filter_map(|i| {
                let score = sigmoid(scores[i]);
                if score < MIN_DETECTION_SCORE {
                    return None;
                }
                let r = &boxes[i * 18..(i + 1) * 18];
                let [ax, ay] = self.anchors[i];
                Some(Palm {
                    cx: r[0] / s + ax,
                    cy: r[1] / s + ay,
                    w: r[2] / s,
                    h: r[3] / s,
                    keypoints: std::array::from_fn(|k| {
                        [r[4 + 2 * k] / s + ax, r[5 + 2 * k] / s + ay]
                    }),
                    score,
                })
            })
            .collect();
        let Some(palm) = weighted_nms(palms).into_iter().next() else {
            return Ok(None);
        };
        // Out of the letterbox, into image pixels.
        let (px, py) = (pad_x as f32 / s, pad_y as f32 / s);
        let (sx, sy) = (rw as f32 / s, rh as f32 / s);
        let to_px = |x: f32, y: f32| [(x - px) / sx * width as f32, (y - py) / sy * height as f32];
        let [cx, cy] = to_px(palm.cx, palm.cy);
        let (bw, bh) = (palm.w / sx * width as f32, palm.h / sy * height as f32);
        let wrist = to_px(palm.keypoints[0][0], palm.keypoints[0][1]);
        let knuckle = to_px(palm.keypoints[2][0], palm.keypoints[2][1]);
        // 3. The hand's region.
        let rotation = normalise_radians(
            std::f32::consts::FRAC_PI_2 - (-(knuckle[1] - wrist[1])).atan2(knuckle[0] - wrist[0]),
        );
        let shift = ROI_SHIFT_Y * bh;
        let roi = Roi {
            cx: cx - shift * rotation.sin(),
            cy: cy + shift * rotation.cos(),
            side: bw.max(bh) * ROI_SCALE,
            rotation,
        };
        // 4. The landmarks in the region, back into the image.
        let (c, s_) = (roi.rotation.cos(), roi.rotation.sin());
        let half = roi.side / 2.0;
        let corner =
            |u: f32, v: f32| Point2f::new(roi.cx + c * u - s_ * v, roi.cy + s_ * u + c * v);
        let src: Vector<Point2f> = [
            corner(-half, -half),
            corner(half, -half),
            corner(-half, half),
        ]
        .into_iter()
        .collect();
        let l = LANDMARK_SIZE as f32;
        let dst: Vector<Point2f> = [
            Point2f::new(0.0, 0.0),
            Point2f::new(l, 0.0),
            Point2f::new(0.0, l),
        ]
        .into_iter()
        .collect();
        let m = imgproc::get_affine_transform(&src, &dst)?;
        let mut crop = Mat::default();
        imgproc::warp_affine(
            &image,
            &mut crop,
            &m,
            Size::new(LANDMARK_SIZE as i32, LANDMARK_SIZE as i32),
            imgproc::INTER_LINEAR,
            BORDER_REPLICATE,
            Scalar::all(0.0),
        )?;
        to_unit_floats(&crop, &mut self.landmark_input)?;
        let input = std::mem::take(&mut self.landmark_input);
        let [landmarks, presence, handedness, _world] = self.run_landmarks(&input)?;
        self.landmark_input = input;
        let presence = presence.first().copied().unwrap_or(0.0);
        if presence < MIN_PRESENCE {
            return Ok(None);
        }
        let left_score = handedness.first().copied().unwrap_or(0.0);
        let landmarks_px = std::array::from_fn(|i| {
            let (u, v) = (landmarks[3 * i] / l - 0.5, landmarks[3 * i + 1] / l - 0.5);
            [
                roi.cx + (c * u - s_ * v) * roi.side,
                roi.cy + (s_ * u + c * v) * roi.side,
            ]
        });
        Ok(Some(Detected {
            landmarks_px,
            presence,
            handedness: if left_score > 0.5 {
                Handedness::Left
            } else {
                Handedness::Right
            },
            left_score,
            palm_score: palm.score,
        }))
    }
}

/// An 8-bit RGB image into row-major floats in [0, 1].
fn to_unit_floats(img: &Mat, out: &mut [f32]) -> Result<(), DemoError> {
    let mut f = Mat::default();
    img.convert_to(&mut f, CV_32FC3, 1.0 / 255.0, 0.0)?;
    let f = if f.is_continuous() { f } else { f.try_clone()? };
    for (dst, px) in out
        .chunks_exact_mut(3)
        .zip(f.data_typed::<opencv::core::Vec3f>()?)
    {
        dst.copy_from_slice(&px.0);
    }
    Ok(())
}

/// The `mediapipe` backend: MediaPipe Hands on each view of each frame.
pub struct MediaPipeBackend {
    hands: MediaPipeHands,
}

impl MediaPipeBackend {
    pub fn load(dir: &Path) -> Result<MediaPipeBackend, DemoError> {
        Ok(MediaPipeBackend {
            hands: MediaPipeHands::load(dir)?,
        })
    }
}

impl HandLandmarks for MediaPipeBackend {
    fn name(&self) -> &'static str {
        "mediapipe"
    }

    fn start(
        &mut self,
        _demo: &DemoDir,
        _task: &str,
        _views: [&str; VIEWS],
        _frames: usize,
    ) -> Result<(), DemoError> {
        Ok(())
    }

    fn detect(
        &mut self,
        _k: usize,
        images: [&[u8]; VIEWS],
    ) -> Result<[Option<ViewHand>; VIEWS], DemoError> {
        let mut out = [None; VIEWS];
        for (view, rgb) in images.iter().enumerate() {
            if let Some(d) = self.hands.detect(rgb, IMAGE_WIDTH, IMAGE_HEIGHT)? {
                let mut hand = ViewHand {
                    px: [[0.0; 2]; HAND_POINTS],
                    visible: [false; HAND_POINTS],
                };
                for i in 0..HAND_POINTS {
                    let [x, y] = d.landmarks_px[i];
                    hand.px[i] = [f64::from(x), f64::from(y)];
                    hand.visible[i] = (0.0..IMAGE_WIDTH as f32).contains(&x)
                        && (0.0..IMAGE_HEIGHT as f32).contains(&y);
                }
                out[view] = Some(hand);
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_palm_detector_has_2016_anchors_on_its_two_grids() {
        let a = palm_anchors();
        assert_eq!(a.len(), ANCHORS);
        // Stride 8: 24 x 24 cells, two anchors each; the first centred in the first cell.
        assert_eq!(a[0], [0.5 / 24.0, 0.5 / 24.0]);
        assert_eq!(a[1], a[0]);
        assert_eq!(a[24 * 24 * 2 - 1], [23.5 / 24.0, 23.5 / 24.0]);
        // Stride 16 (three layers): 12 x 12 cells, six anchors each.
        assert_eq!(a[1152], [0.5 / 12.0, 0.5 / 12.0]);
        assert_eq!(a[2015], [11.5 / 12.0, 11.5 / 12.0]);
    }

    #[test]
    fn overlapping_palms_merge_weighted_by_score_and_a_distant_one_stays() {
        let palm = |cx: f32, score: f32| Palm {
            cx,
            cy: 0.5,
            w: 0.2,
            h: 0.2,
            keypoints: [[cx, 0.5]; 7],
            score,
        };
        let out = weighted_nms(vec![palm(0.50, 0.9), palm(0.52, 0.6), palm(0.9, 0.7)]);
        assert_eq!(out.len(), 2);
        assert!((out[0].cx - (0.9 * 0.50 + 0.6 * 0.52) / 1.5).abs() < 1e-6);
        assert_eq!(out[0].score, 0.9);
        assert_eq!(out[1].cx, 0.9);
    }
}
