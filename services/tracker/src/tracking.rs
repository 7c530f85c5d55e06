//! The two vision backends behind traits, so that nothing above them knows which runs:
//! [`Correspondence`] places the annotated points on an episode's first frame, [`PointTracker`]
//! follows them frame to frame. OpenCV's features + RANSAC and Lucas-Kanade are the defaults;
//! learned backends (DIFT-like features, CoTracker3 online) implement the same traits.

use opencv::core::Mat;
use opencv::imgproc;
use opencv::prelude::*;

/// A point in one view: pixel position (OpenCV convention) and whether it is currently seen.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrackedPoint {
    pub x: f32,
    pub y: f32,
    pub visible: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    #[error("opencv: {0}")]
    OpenCv(#[from] opencv::Error),
    #[error("the tracker was not started on a first frame")]
    NotStarted,
    #[error("{path}: {message}")]
    Image { path: String, message: String },
    #[error("onnx: {0}")]
    Onnx(String),
    #[error("reacquisition: {0}")]
    Reacquisition(String),
}

/// Follows points from frame to frame in one view.
pub trait PointTracker: Send {
    /// Starts on `gray` (the first frame) with `points`.
    fn start(&mut self, gray: &Mat, points: &[TrackedPoint]) -> Result<(), VisionError>;
    /// The points in the next frame. Bit `i` of `hidden` is set when point `i` is known to be
    /// hidden in this frame (behind the robot's hand or a nearer body): it is reported not
    /// visible, and a tracker that looks for lost points does not look for it.
    fn track(&mut self, gray: &Mat, hidden: u32) -> Result<&[TrackedPoint], VisionError>;
    /// Moves point `index` to (x, y) for the next frame (a prediction from its rigid body, for a
    /// point that was lost or judged an outlier).
    fn reseed(&mut self, index: usize, x: f32, y: f32);
    /// Point `index` was confirmed this frame by its rigid body: a tracker that keeps an
    /// appearance model may renew it from the current frame (never on its own say: an occluder
    /// that creeps over a point would otherwise become the point).
    fn confirm(&mut self, _index: usize) {}
    /// The OpenCV LK pyramids of the frame before the last tracked one and of that one, when
    /// this tracker builds them: others tracking on the same frames use them instead of
    /// building their own.
    fn pyramids(&self) -> Option<(&opencv::core::Vector<Mat>, &opencv::core::Vector<Mat>)> {
        None
    }
    fn name(&self) -> &'static str;
}

/// Transfers one view's annotated points from its reference image to a new frame.
/// What may carry a point to the new frame, for a backend that places a point by what lies
/// around it in the reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Support {
    /// Whatever is near it: the episode's first frame, where the table and the cabinet around
    /// a body help place it (a body seldom moves far from where the reference had it).
    Around,
    /// Only what lies on its body (inside the outline of its points): a lost body looked for
    /// again. The table around a bread that has moved still matches itself, and would put the
    /// bread's points back where the reference had the bread.
    OnBody,
}

pub trait Correspondence: Send {
    /// Each annotated point's position in `gray`, or `None` where it could not be placed.
    /// `mask` (8-bit, `gray`'s size; empty: all of it) is zero where `gray` shows something
    /// other than the scene the reference has (the hand at work): nothing there is matched.
    /// The hand often stands still between the reference and a first frame, and its matches
    /// would hold the points near it where the reference had them.
    fn transfer(
        &mut self,
        view: usize,
        gray: &Mat,
        support: Support,
        mask: &Mat,
    ) -> Result<Vec<Option<[f32; 2]>>, VisionError>;
    /// The rigid body of each annotated point (`bodies[i]`, None: on none), for
    /// [`Support::OnBody`].
    fn set_bodies(&mut self, bodies: &[Option<usize>]) {
        let _ = bodies;
    }
    fn name(&self) -> &'static str;
}

/// Converts a row-major RGB8 image into `gray` (reused: no allocation once sized).
pub fn rgb_to_gray(
    rgb: &[u8],
    width: usize,
    height: usize,
    gray: &mut Mat,
) -> Result<(), VisionError> {
    let flat = Mat::new_rows_cols_with_data(height as i32, (width * 3) as i32, rgb)?;
    let colour = flat.reshape(3, height as i32)?;
    imgproc::cvt_color_def(&colour, gray, imgproc::COLOR_RGB2GRAY)?;
    Ok(())
}

/// `p` under the 2x3 affine transform `m` (CV_64F, as OpenCV's estimators give it).
pub fn apply_affine(m: &Mat, p: [f32; 2]) -> Result<[f32; 2], opencv::Error> {
    let at = |r: i32, c: i32| -> Result<f64, opencv::Error> { Ok(*m.at_2d::<f64>(r, c)?) };
    let (x, y) = (f64::from(p[0]), f64::from(p[1]));
    Ok([
        (at(0, 0)? * x + at(0, 1)? * y + at(0, 2)?) as f32,
        (at(1, 0)? * x + at(1, 1)? * y + at(1, 2)?) as f32,
    ])
}

/// The offset, within half a step, of the peak of the parabola through (-1, a), (0, b), (1, c):
/// a correlation or similarity maximum found on a grid, to a fraction of the grid.
pub fn parabola_peak(a: f32, b: f32, c: f32) -> f32 {
    let d = a - 2.0 * b + c;
    if d.abs() > 1e-6 {
        (0.5 * (a - c) / d).clamp(-0.5, 0.5)
    } else {
        0.0
    }
}
