//! The person's hand in each view of a frame, behind one trait with two backends:
//!
//! - [`recorded::RecordedHands`]: the per-view 2D landmarks of the demonstration's
//!   `landmarks.json` (what a lab gets from an external hand tracker; the simulator writes the
//!   exact projections);
//! - [`mediapipe::MediaPipeHands`]: MediaPipe Hands (palm detector and landmark model) run
//!   with ort on the video frames.
//!
//! Either way the 3D hand comes from triangulating the two views ([`triangulate_hand`]), the
//! path real video takes.

pub mod mediapipe;
pub mod recorded;

use nalgebra::Vector2;
use pp_geometry::camera::Camera;
use pp_geometry::human::HAND_POINTS;
use pp_geometry::triangulate::{TriangulationSettings, triangulate};
use shared_types::method::VIEWS;

use crate::DemoError;
use crate::input::DemoDir;

/// MediaPipe's hand landmarks Point Policy uses, in its order: wrist, thumb CMC, MCP, IP, tip,
/// index MCP, PIP, DIP, tip (DESIGN 10: landmarks [0, 5, 6, 7, 8, 1, 2, 3, 4] of the 21 are
/// the same nine; here they keep MediaPipe's numbering 0-8).
pub const LANDMARK_NAMES: [&str; HAND_POINTS] = [
    "wrist",
    "thumb_cmc",
    "thumb_mcp",
    "thumb_ip",
    "thumb_tip",
    "index_mcp",
    "index_pip",
    "index_dip",
    "index_tip",
];

/// A landmark whose two rays miss each other by more than this (reprojection error in either
/// view, pixels) does not triangulate: one view found another hand, or a landmark far off.
pub const HAND_MAX_REPROJECTION_PX: f64 = 8.0;

/// The hand in one view: the nine landmarks' pixels (OpenCV convention) and which were seen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewHand {
    pub px: [[f64; 2]; HAND_POINTS],
    pub visible: [bool; HAND_POINTS],
}

/// A source of hand landmarks.
pub trait HandLandmarks {
    /// The backend's name, as the dataset records it.
    fn name(&self) -> &'static str;

    /// Starts demonstration `demo` of task `task`, whose videos have `frames` frames of the
    /// views `views` (camera names); a mistake in its own files is an input error.
    fn start(
        &mut self,
        demo: &DemoDir,
        task: &str,
        views: [&str; VIEWS],
        frames: usize,
    ) -> Result<(), DemoError>;

    /// The hand in each view of frame `k` (row-major RGB8 images), `None` where no hand is
    /// found.
    fn detect(
        &mut self,
        k: usize,
        images: [&[u8]; VIEWS],
    ) -> Result<[Option<ViewHand>; VIEWS], DemoError>;
}

/// The nine landmarks in 3D (base frame), if each is seen in both views and triangulates.
pub fn triangulate_hand(
    cameras: &[Camera; VIEWS],
    views: &[Option<ViewHand>; VIEWS],
) -> Option<[[f64; 3]; HAND_POINTS]> {
    let [Some(a), Some(b)] = views else {
        return None;
    };
    let settings = TriangulationSettings::default();
    let cams = [&cameras[0], &cameras[1]];
    let mut out = [[0.0; 3]; HAND_POINTS];
    for i in 0..HAND_POINTS {
        if !(a.visible[i] && b.visible[i]) {
            return None;
        }
        let px = [Vector2::from(a.px[i]), Vector2::from(b.px[i])];
        let t = triangulate(&cams, &px, &settings).ok()?;
        if t.max_reprojection_px() > HAND_MAX_REPROJECTION_PX {
            return None;
        }
        out[i] = t.point.into();
    }
    Some(out)
}
