//! Object points of a stereo stream: placed on the episode's first frame by correspondence with
//! the annotated reference images, then followed as rigid bodies.
//!
//! Per frame: each view's point tracker moves the points, [`BodyCorners`] moves each body's
//! surface corners, and what the robot's hand or a nearer body hides ([`Occlusion`]) is set
//! aside. Then each body (a group of the annotation; its shape is its points triangulated from
//! the reference pair) gets a pose, in this order:
//!
//! 1. **measured**: a triangulated rigid fit of its points, or its predicted pose, refined on
//!    every pixel of its points and corners in either view ([`refine_body_pose`]), against the
//!    prediction kept unless the fit explains clearly more pixels; 4 pixels must agree;
//! 2. **carried**: held by the gripper (attached at the grasp), it moves with the hand;
//! 3. **pushed**: the open hand against it moves it across the table;
//! 4. **resting**: where it was, for [`REST_FRAMES`] frames (while the hand is over it, for good).
//!
//! A measured body reports all its points visible, at the pose; 2-4 report them in
//! `predicted_mask`. Pixels off the pose are moved onto it. The status is Ok when every point is
//! visible, Degraded while `min_visible` are visible or predicted, Lost below; Initialising until
//! correspondence succeeds. Points in no group are triangulated on their own.

use std::sync::{Arc, Mutex};

use nalgebra::{Isometry3, Vector2, Vector3};
use opencv::core::Mat;
use pp_geometry::body_pose::{Observation, Prior, refine_body_pose, reprojection_px};
use pp_geometry::camera::Camera;
use pp_geometry::rigid::kabsch;
use pp_geometry::triangulate::{TriangulationSettings, triangulate};
use shared_types::TrackingStatus;
use shared_types::method::{IMAGE_HEIGHT, IMAGE_WIDTH, MAX_OBJECT_POINTS, VIEWS};

use crate::body::{BodyCorners, BodyParams};
use crate::lk::LkParams;
use crate::occluder::{Hand, Occlusion};
use crate::reacquire::{Placements, Reacquirer, SharedCorrespondence};
use crate::tracking::{
    Correspondence, PointTracker, Support, TrackedPoint, VisionError, rgb_to_gray,
};

/// How strongly a body's pose is held to its last one: a millimetre (or a milliradian) of
/// departure weighs as a tenth of a pixel of reprojection error, nothing against what two views
/// measure, but it keeps a body that one view alone sees from sliding along that view's line
/// of sight.
const POSE_PRIOR_PX_PER_M: f64 = 100.0;

/// The predicted pose of a body is kept over a fit when it explains at least this share of the
/// pixels the fit explains.
const PREDICTION_MARGIN: f64 = 0.8;

/// A body on the table that the hand does not hold may be pushed along, but it seldom turns:
/// a degree of turn weighs as 5 pixels.
const TURN_PRIOR_PX_PER_RAD: f64 = 300.0;

/// A body whose first frame is within this share of its reference size is the annotated
/// instance, not another one.
const SAME_SIZE: f64 = 0.03;

/// A point placed within this of its reference pixel did not move, pixels.
const STILL_PX: f32 = 1.0;

/// A closed hand holds the bodies that have a point within this of its TCP.
const GRASP_REACH_M: f64 = 0.06;

/// An open hand pushes the bodies within this of its TCP (the fingers reach 5 cm beyond the
/// TCP's line, and a push is made with the fingertips).
const PUSH_REACH_M: f64 = 0.03;

/// How strongly a carried body is held to where the hand takes it: the arm's state places the
/// hand to a millimetre, so a millimetre off weighs as a pixel.
const CARRIED_PRIOR_PX_PER_M: f64 = 1000.0;

/// A body let go of settles onto what is under it only if the hand held it within this of the
/// attitude it had at the start (resting on the table), radians: then its points are as high
/// above its base as they were then. A body turned over (a bottle stood up) rests where it was.
const SETTLE_TILT_RAD: f64 = 0.17;

/// A body neither seen nor carried is taken to rest where it was for this many frames (a
/// hand that let go of it, or passes in front), then it is lost.
pub const REST_FRAMES: u32 = 10;

/// A view that has had no corners on a measured body for this many frames gets them from
/// the pose however it was measured.
const RENEW_BLIND_FRAMES: u32 = 15;

/// Judgement thresholds (`[tracker]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Thresholds {
    pub max_reprojection_px: f64,
    pub min_visible: usize,
    /// Largest distance of a point from its body's rigid fit, metres.
    pub rigid_tolerance_m: f64,
    /// While a body is lost, its points are searched for again by correspondence every this
    /// many frames (it is the costly step: tens of milliseconds).
    pub reacquire_every: u32,
}

/// What a frame gave.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectReport {
    pub points_m: [[f64; 3]; MAX_OBJECT_POINTS],
    pub reprojection_px: [f32; MAX_OBJECT_POINTS],
    pub visible_mask: u32,
    pub count: usize,
    pub status: TrackingStatus,
    /// Bit i: point i is not seen but placed by prediction: carried by the hand that holds its
    /// body (the hand's motion applied to the body's last pose), or resting where its body was
    /// last known, for up to [`REST_FRAMES`] frames.
    pub predicted_mask: u32,
    /// The per-view pixels of each point (for tests and tools).
    pub pixels: [[TrackedPoint; MAX_OBJECT_POINTS]; VIEWS],
}

pub struct ObjectTracker {
    cameras: [Camera; VIEWS],
    count: usize,
    thresholds: Thresholds,
    settings: TriangulationSettings,
    correspondence: SharedCorrespondence,
    /// Looks for lost bodies on a worker thread (`reacquire.rs`).
    reacquirer: Reacquirer,
    /// Frames processed since the start.
    frames: u64,
    trackers: [Box<dyn PointTracker>; VIEWS],
    gray: [Mat; VIEWS],
    started: bool,
    last: ObjectReport,
    /// Each point's position in the reference pair (None: it did not triangulate there).
    shape: [Option<Vector3<f64>>; MAX_OBJECT_POINTS],
    /// Each point's pixel in each view's reference image.
    reference_pixels: [[[f32; 2]; MAX_OBJECT_POINTS]; VIEWS],
    /// The same from the annotated reference pair; `shape` is refitted from it on each
    /// episode's first frame (another instance of the object has another size).
    reference_shape: [Option<Vector3<f64>>; MAX_OBJECT_POINTS],
    /// Point index -> its group; points of no group are not fitted.
    group_of: [Option<usize>; MAX_OBJECT_POINTS],
    groups: usize,
    /// Bit g: body g was neither measured nor carried on the last frame, and not under the
    /// hand: correspondence looks for it again.
    lost_groups: u32,
    /// Each body's last measured pose (reference pair -> now).
    poses: [Option<Isometry3<f64>>; MAX_OBJECT_POINTS],
    /// The bodies' surfaces (corner features), fitted together with their points.
    corners: BodyCorners,
    /// One body's observations (its points' pixels, then its corners'), and which point each
    /// is (None: a corner); reused every frame.
    obs: Vec<Observation>,
    owner: Vec<Option<usize>>,
    /// The robot's hand on this frame (and its TCP on the last), and what it and the bodies
    /// hide.
    hand: Option<Hand>,
    last_tcp: Option<Isometry3<f64>>,
    occlusion: Occlusion,
    /// A body the hand holds: its pose relative to the hand's TCP; whether the hand held one
    /// on the last frame.
    held: [Option<Isometry3<f64>>; MAX_OBJECT_POINTS],
    was_grasped: bool,
    /// Bit g: the hand let go of body g (since it last closed): unseen, it has settled onto
    /// what is under it ([`Self::settled`]).
    released: u32,
    /// Frames since each body was last measured or carried, and since each of its views last
    /// had corners.
    since_known: [u32; MAX_OBJECT_POINTS],
    since_corners: [[u32; VIEWS]; MAX_OBJECT_POINTS],
    since_reacquire: u32,
    /// How many times a lost body was searched for (counted for the service's report).
    pub reacquisitions: u64,
    /// Each point's 15 x 15 patch in each view's reference image (None: at its border), to
    /// judge how well a first frame's placement looks like the reference.
    reference_patches: [[Option<crate::patch::Patch<15>>; MAX_OBJECT_POINTS]; VIEWS],
}

impl ObjectTracker {
    /// `reference_pixels`: the annotated points of each view's reference image; `groups`: the
    /// points of each rigid body (a point in no group is never fitted).
    pub fn new(
        cameras: [Camera; VIEWS],
        count: usize,
        thresholds: Thresholds,
        correspondence: Box<dyn Correspondence>,
        trackers: [Box<dyn PointTracker>; VIEWS],
        reference_pixels: [&[[f32; 2]]; VIEWS],
        groups: &[Vec<usize>],
    ) -> ObjectTracker {
        assert!(count <= MAX_OBJECT_POINTS);
        let settings = TriangulationSettings::default();
        let mut shape = [None; MAX_OBJECT_POINTS];
        for (i, s) in shape.iter_mut().enumerate().take(count) {
            let (a, b) = (reference_pixels[0][i], reference_pixels[1][i]);
            let px = [
                Vector2::new(f64::from(a[0]), f64::from(a[1])),
                Vector2::new(f64::from(b[0]), f64::from(b[1])),
            ];
            if let Ok(t) = triangulate(&[&cameras[0], &cameras[1]], &px, &settings)
                && t.max_reprojection_px() <= thresholds.max_reprojection_px
            {
                *s = Some(t.point);
            }
        }
        let mut group_of = [None; MAX_OBJECT_POINTS];
        for (g, members) in groups.iter().enumerate() {
            for &i in members.iter().filter(|&&i| i < count) {
                group_of[i] = Some(g);
            }
        }
        let mut correspondence = correspondence;
        correspondence.set_bodies(&group_of[..count]);
        let correspondence: SharedCorrespondence = Arc::new(Mutex::new(correspondence));
        ObjectTracker {
            shape,
            reference_shape: shape,
            reference_pixels: {
                let mut px = [[[0.0f32; 2]; MAX_OBJECT_POINTS]; VIEWS];
                for (view, row) in px.iter_mut().enumerate() {
                    for (i, p) in reference_pixels[view].iter().take(count).enumerate() {
                        row[i] = *p;
                    }
                }
                px
            },
            group_of,
            groups: groups.len(),
            lost_groups: 0,
            poses: [None; MAX_OBJECT_POINTS],
            corners: BodyCorners::new(
                LkParams::default(),
                BodyParams {
                    corners: 0,
                    ..BodyParams::default()
                },
                Vec::new(),
            )
            .expect("no corners to make"),
            obs: Vec::new(),
            owner: Vec::new(),
            hand: None,
            last_tcp: None,
            occlusion: Occlusion::new(groups.len(), 0.0),
            held: [None; MAX_OBJECT_POINTS],
            was_grasped: false,
            released: 0,
            since_known: [0; MAX_OBJECT_POINTS],
            since_corners: [[0; VIEWS]; MAX_OBJECT_POINTS],
            since_reacquire: 0,
            reacquisitions: 0,
            reference_patches: [[None; MAX_OBJECT_POINTS]; VIEWS],
            cameras,
            count,
            thresholds,
            settings,
            reacquirer: Reacquirer::new(correspondence.clone(), count),
            frames: 0,
            correspondence,
            trackers,
            gray: [Mat::default(), Mat::default()],
            started: false,
            last: ObjectReport {
                points_m: [[0.0; 3]; MAX_OBJECT_POINTS],
                reprojection_px: [0.0; MAX_OBJECT_POINTS],
                visible_mask: 0,
                predicted_mask: 0,
                count,
                status: TrackingStatus::Initialising,
                pixels: [[TrackedPoint::default(); MAX_OBJECT_POINTS]; VIEWS],
            },
        }
    }

    /// The table top's height in the base frame (0 unless given): bodies hide what lies behind
    /// the space from their points down to it.
    pub fn with_table_height(mut self, table_height_m: f64) -> Self {
        self.occlusion = Occlusion::new(self.groups, table_height_m);
        self
    }

    /// Fits each body to corner features of its surface too ([`BodyCorners`]), tracked with
    /// `lk`'s window and checks.
    pub fn with_corners(mut self, lk: LkParams, params: BodyParams) -> Result<Self, VisionError> {
        let shapes = (0..self.groups)
            .map(|g| {
                (0..self.count)
                    .filter(|&i| self.group_of[i] == Some(g))
                    .filter_map(|i| self.shape[i])
                    .collect()
            })
            .collect();
        self.corners = BodyCorners::new(lk, params, shapes)?;
        let per_body = 2 * MAX_OBJECT_POINTS + VIEWS * params.corners;
        self.obs = Vec::with_capacity(per_body);
        self.owner = Vec::with_capacity(per_body);
        Ok(self)
    }

    pub fn is_started(&self) -> bool {
        self.started
    }

    /// What the last frame gave.
    pub fn last_report(&self) -> &ObjectReport {
        &self.last
    }

    /// Keeps each point's patch of the reference images (grey, one per view), for
    /// [`Self::resemblance`].
    pub fn with_reference_images(mut self, images: [&Mat; VIEWS]) -> Result<Self, VisionError> {
        for view in 0..VIEWS {
            for i in 0..self.count {
                let [x, y] = self.reference_pixels[view][i];
                self.reference_patches[view][i] =
                    crate::patch::Patch::<15>::at(images[view], opencv::core::Point2f::new(x, y))?;
            }
        }
        Ok(self)
    }

    /// How much the last frame looks like the reference where the points were placed: the
    /// mean correlation of each point's reference patch with the frame at its pixel, over the
    /// points seen in both views (-1 with none). The instance that was annotated correlates
    /// highly; another one, placed by the matches around it, does not.
    pub fn resemblance(&self) -> Result<f32, VisionError> {
        let (mut sum, mut n) = (0.0f32, 0);
        for i in 0..self.count {
            if self.last.visible_mask & (1 << i) == 0 {
                continue;
            }
            for view in 0..VIEWS {
                if let Some(patch) = &self.reference_patches[view][i] {
                    let p = self.last.pixels[view][i];
                    sum += patch.ncc(&self.gray[view], opencv::core::Point2f::new(p.x, p.y))?;
                    n += 1;
                }
            }
        }
        Ok(if n == 0 { -1.0 } else { sum / n as f32 })
    }

    /// Starts again as built, for a new episode: the next frame is placed by correspondence with
    /// the reference, each body has its reference shape again, nothing is held, resting or
    /// searched for. The references' features are kept (computing them is most of building).
    pub fn restart(&mut self) {
        self.started = false;
        self.frames = 0;
        self.shape = self.reference_shape;
        self.lost_groups = 0;
        self.poses = [None; MAX_OBJECT_POINTS];
        self.hand = None;
        self.last_tcp = None;
        self.held = [None; MAX_OBJECT_POINTS];
        self.was_grasped = false;
        self.released = 0;
        self.since_known = [0; MAX_OBJECT_POINTS];
        self.since_corners = [[0; VIEWS]; MAX_OBJECT_POINTS];
        self.since_reacquire = 0;
        self.reacquirer.forget();
        if self.corners.enabled() {
            for g in 0..self.groups {
                let body = (0..self.count)
                    .filter(|&i| self.group_of[i] == Some(g))
                    .filter_map(|i| self.shape[i])
                    .collect();
                self.corners.set_shape(g, body);
            }
        }
        self.last.points_m = [[0.0; 3]; MAX_OBJECT_POINTS];
        self.last.reprojection_px = [0.0; MAX_OBJECT_POINTS];
        self.last.visible_mask = 0;
        self.last.predicted_mask = 0;
        self.last.status = TrackingStatus::Initialising;
        self.last.pixels = [[TrackedPoint::default(); MAX_OBJECT_POINTS]; VIEWS];
    }

    /// Processes one stereo pair (row-major RGB8 views).
    /// `hand`: the robot's hand at the frame's capture time, if known: what it hides is not
    /// taken as a measurement.
    pub fn process(
        &mut self,
        images: [&[u8]; VIEWS],
        hand: Option<&Hand>,
    ) -> Result<&ObjectReport, VisionError> {
        self.last_tcp = self.hand.map(|h| h.tcp);
        self.hand = hand.copied();
        // What hides what on this frame: the hand now, the bodies where they were.
        self.occlusion.set_hand(hand.map(Hand::occluder));
        for g in 0..self.groups {
            let mut pts = [Vector3::zeros(); MAX_OBJECT_POINTS];
            let mut n = 0;
            if let Some(pose) = self.poses[g] {
                for i in (0..self.count).filter(|&i| self.group_of[i] == Some(g)) {
                    if let Some(p) = self.shape[i] {
                        pts[n] = (pose * nalgebra::Point3::from(p)).coords;
                        n += 1;
                    }
                }
            }
            self.occlusion
                .set_body(g, &[&self.cameras[0], &self.cameras[1]], &pts[..n]);
        }
        for (view, rgb) in images.iter().enumerate() {
            rgb_to_gray(rgb, IMAGE_WIDTH, IMAGE_HEIGHT, &mut self.gray[view])?;
        }
        if !self.started {
            self.initialise()?;
        } else {
            for view in 0..VIEWS {
                // Where the points were, behind the hand now or a body where it was.
                let mut hidden = 0u32;
                for i in 0..self.count {
                    let body = self.group_of[i].unwrap_or(usize::MAX);
                    let p = Vector3::from(self.last.points_m[i]);
                    if self.occlusion.hides(view, &self.cameras[view], body, &p) {
                        hidden |= 1 << i;
                    }
                }
                let tracked = self.trackers[view].track(&self.gray[view], hidden)?;
                self.last.pixels[view][..self.count].copy_from_slice(&tracked[..self.count]);
                let shared = self.trackers[view].pyramids();
                self.corners.track(view, &self.gray[view], shared)?;
            }
        }
        if self.started {
            self.triangulate_all()?;
            self.frames += 1;
            self.since_reacquire += 1;
            if let Some(placed) = self.reacquirer.take_due(self.frames)? {
                self.reseed_lost(&placed);
            }
            if self.lost_groups != 0
                && self.since_reacquire >= self.thresholds.reacquire_every
                && !self.reacquirer.busy()
            {
                // Applied `reacquire_every` frames from now, whatever the machine's speed.
                let due = self.frames + u64::from(self.thresholds.reacquire_every.max(1));
                if self.reacquirer.request(&self.gray, due)? {
                    self.since_reacquire = 0;
                    self.reacquisitions += 1;
                }
            }
        }
        Ok(&self.last)
    }

    /// Correspondence on this frame; tracking starts once enough points are placed in both views.
    fn initialise(&mut self) -> Result<(), VisionError> {
        let mut placed = [[TrackedPoint::default(); MAX_OBJECT_POINTS]; VIEWS];
        for (view, row) in placed.iter_mut().enumerate() {
            // Nothing on the hand is matched (it stands where it stood in the reference).
            let mut mask = Mat::default();
            if let Some(hand) = &self.hand {
                mask = Mat::new_rows_cols_with_default(
                    IMAGE_HEIGHT as i32,
                    IMAGE_WIDTH as i32,
                    opencv::core::CV_8UC1,
                    opencv::core::Scalar::all(255.0),
                )?;
                let all = opencv::core::Rect::new(0, 0, IMAGE_WIDTH as i32, IMAGE_HEIGHT as i32);
                hand.occluder()
                    .mask_out(&self.cameras[view], all, &mut mask)?;
            }
            let points = self
                .correspondence
                .lock()
                .map_err(|_| {
                    VisionError::Reacquisition("the correspondence backend panicked".into())
                })?
                .transfer(view, &self.gray[view], Support::Around, &mask)?;
            for (i, p) in points.iter().take(self.count).enumerate() {
                if let Some([x, y]) = p {
                    row[i] = TrackedPoint {
                        x: *x,
                        y: *y,
                        visible: true,
                    };
                }
            }
        }
        // A point seen in one view counts: its body is posed from that view by its shape (a
        // small body far from one camera may have too few features there to be placed).
        let placed_count = (0..self.count)
            .filter(|&i| placed[0][i].visible || placed[1][i].visible)
            .count();
        if placed_count < self.thresholds.min_visible {
            self.last.status = TrackingStatus::Initialising;
            self.last.visible_mask = 0;
            return Ok(());
        }
        self.drop_still_views(&mut placed);
        for view in 0..VIEWS {
            self.trackers[view].start(&self.gray[view], &placed[view][..self.count])?;
            self.corners.start(view, &self.gray[view])?;
        }
        self.poses = [None; MAX_OBJECT_POINTS];
        self.fit_shapes(&placed);
        self.last.pixels = placed;
        self.started = true;
        Ok(())
    }

    /// With fixed cameras, a body that moved since the reference can be matched in one view to
    /// the still background around its old place (the table matches itself): that view puts its
    /// points exactly where the reference had them, and they do not triangulate with the other
    /// view's. Such placements are dropped; the body starts from the other view alone.
    fn drop_still_views(&self, placed: &mut [[TrackedPoint; MAX_OBJECT_POINTS]; VIEWS]) {
        let cams = [&self.cameras[0], &self.cameras[1]];
        for g in 0..self.groups {
            let members: Vec<usize> = (0..self.count)
                .filter(|&i| self.group_of[i] == Some(g))
                .filter(|&i| placed[0][i].visible && placed[1][i].visible)
                .collect();
            if members.len() < 3 {
                continue;
            }
            let consistent = members
                .iter()
                .filter(|&&i| {
                    let px = [
                        Vector2::new(f64::from(placed[0][i].x), f64::from(placed[0][i].y)),
                        Vector2::new(f64::from(placed[1][i].x), f64::from(placed[1][i].y)),
                    ];
                    triangulate(&cams, &px, &self.settings).is_ok_and(|t| {
                        t.max_reprojection_px() <= self.thresholds.max_reprojection_px
                    })
                })
                .count();
            if 2 * consistent > members.len() {
                continue;
            }
            let stayed = |view: usize| {
                members
                    .iter()
                    .filter(|&&i| {
                        let (p, r) = (placed[view][i], self.reference_pixels[view][i]);
                        (p.x - r[0]).hypot(p.y - r[1]) < STILL_PX
                    })
                    .count()
                    * 2
                    > members.len()
            };
            match (stayed(0), stayed(1)) {
                (true, false) => members.iter().for_each(|&i| placed[0][i].visible = false),
                (false, true) => members.iter().for_each(|&i| placed[1][i].visible = false),
                _ => {}
            }
        }
    }

    /// Each body's shape for this episode, from its points placed on the first frame: where
    /// three or more triangulate and agree with the reference shape up to a similarity (this
    /// instance may be larger or smaller), those triangulated places, and the reference shape
    /// through the similarity for the rest; the body starts at the identity pose. A body that
    /// does not agree keeps the reference shape and starts unplaced.
    fn fit_shapes(&mut self, placed: &[[TrackedPoint; MAX_OBJECT_POINTS]; VIEWS]) {
        self.shape = self.reference_shape;
        let cams = [&self.cameras[0], &self.cameras[1]];
        for g in 0..self.groups {
            let (mut from, mut to, mut idx) = (Vec::new(), Vec::new(), Vec::new());
            for i in (0..self.count).filter(|&i| self.group_of[i] == Some(g)) {
                let (a, b) = (placed[0][i], placed[1][i]);
                let Some(r) = self.reference_shape[i] else {
                    continue;
                };
                if !(a.visible && b.visible) {
                    continue;
                }
                let px = [
                    Vector2::new(f64::from(a.x), f64::from(a.y)),
                    Vector2::new(f64::from(b.x), f64::from(b.y)),
                ];
                if let Ok(t) = triangulate(&cams, &px, &self.settings)
                    && t.max_reprojection_px() <= self.thresholds.max_reprojection_px
                {
                    from.push(r);
                    to.push(t.point);
                    idx.push(i);
                }
            }
            let Some((sim, agree)) =
                robust_similarity(&from, &to, self.thresholds.rigid_tolerance_m)
            else {
                continue;
            };
            if (sim.scale - 1.0).abs() < SAME_SIZE {
                // The annotated instance: its reference shape is the better one (annotated by
                // hand, not triangulated from one first frame).
                continue;
            }
            for i in (0..self.count).filter(|&i| self.group_of[i] == Some(g)) {
                if let Some(r) = self.reference_shape[i] {
                    self.shape[i] = Some(sim.scale * (sim.rotation * r) + sim.translation);
                }
            }
            for (k, &i) in idx.iter().enumerate() {
                if agree[k] {
                    self.shape[i] = Some(to[k]);
                }
            }
            self.poses[g] = Some(Isometry3::identity());
            let body: Vec<_> = (0..self.count)
                .filter(|&i| self.group_of[i] == Some(g))
                .filter_map(|i| self.shape[i])
                .collect();
            self.corners.set_shape(g, body);
        }
    }

    /// The points of the bodies still lost, moved to where a search placed them in both views.
    fn reseed_lost(&mut self, placed: &Placements) {
        for i in 0..self.count {
            let lost = self.group_of[i].is_some_and(|g| self.lost_groups & (1 << g) != 0);
            if let (true, Some(a), Some(b)) = (lost, placed[0][i], placed[1][i]) {
                for (view, [x, y]) in [(0, a), (1, b)] {
                    self.trackers[view].reseed(i, x, y);
                    let t = &mut self.last.pixels[view][i];
                    (t.x, t.y) = (x, y);
                }
            }
        }
    }

    /// Each group's pose, measured from every pixel of its points and corners in either view
    /// ([`Self::measure`]), or carried by the hand that holds it, or held where it was last.
    /// A measured body reports all its points, at the pose, as visible (a point hidden behind
    /// the hand is where its body is); a carried one reports them in `predicted_mask`; a body
    /// that is neither reports none. Pixels off the pose are moved onto it. Returns the mask.
    fn enforce_rigidity(&mut self, mut mask: u32) -> Result<u32, VisionError> {
        self.lost_groups = 0;
        self.last.predicted_mask = 0;
        self.attach_grasped();
        for g in 0..self.groups {
            let hand = self.hand.filter(|h| h.grasped);
            let carried = hand.zip(self.held[g]).map(|(h, rel)| h.tcp * rel);
            // An open hand against a body pushes it along the table (a drawer shut): it moves
            // as the hand does across the table, when the hand moves towards it (a hand cannot
            // pull what it does not hold, nor push a body on the table into it). Not the body
            // it has just let go of: the hand opens around it and leaves it where it stands
            // (a person's hand, which hides more of it, took the stood-up bottle along).
            let let_go = self.released & (1 << g) != 0;
            let pushed = match (self.hand, self.last_tcp, self.poses[g]) {
                (Some(h), Some(before), Some(pose))
                    if !h.grasped
                        && !let_go
                        && self.hand_distance(g, &pose, &before) < PUSH_REACH_M =>
                {
                    let mut step = h.tcp.translation.vector - before.translation.vector;
                    step.z = 0.0;
                    let mut towards = self.centre(g, &pose) - before.translation.vector;
                    towards.z = 0.0;
                    (step.dot(&towards) > 0.0).then(|| nalgebra::Translation3::from(step) * pose)
                }
                _ => None,
            };
            // Where it was, or where it fell to if the hand let go of it.
            let was = self.poses[g].map(|p| {
                if self.released & (1 << g) != 0 {
                    self.settled(g, &p)
                } else {
                    p
                }
            });
            // Where the body should be: carried or pushed by the hand, or where it was.
            let predicted = carried.or(pushed).or(was);
            let weights = if carried.is_some() {
                (CARRIED_PRIOR_PX_PER_M, CARRIED_PRIOR_PX_PER_M)
            } else {
                (POSE_PRIOR_PX_PER_M, TURN_PRIOR_PX_PER_RAD)
            };
            let measured = self.measure(g, mask, predicted, weights)?;
            for i in 0..self.count {
                if self.group_of[i] == Some(g) && self.shape[i].is_some() {
                    mask &= !(1 << i);
                }
            }
            if let (Some((pose, _)), Some(h)) = (measured, hand)
                && self.held[g].is_some()
            {
                self.held[g] = Some(h.tcp.inverse() * pose);
            }
            // A body the open hand is over (just let go of, or about to take) is hidden by it
            // and moved by nothing else: it rests for as long as the hand stays.
            let under_hand = match (self.hand, self.poses[g]) {
                (Some(h), Some(pose)) => self.hand_distance(g, &pose, &h.tcp) < GRASP_REACH_M,
                _ => false,
            };
            self.since_known[g] =
                if measured.is_some() || carried.is_some() || pushed.is_some() || under_hand {
                    0
                } else {
                    self.since_known[g].saturating_add(1)
                };
            // Neither seen nor carried, a body rests where it was, for a while.
            let resting = was.filter(|_| self.since_known[g] <= REST_FRAMES);
            // Unseen and out of the hand's way: worth looking for again by correspondence.
            if measured.is_none() && carried.is_none() && !under_hand {
                self.lost_groups |= 1 << g;
            }
            let Some(pose) = measured.map(|(p, _)| p).or(carried).or(pushed).or(resting) else {
                self.lost_groups |= 1 << g;
                continue;
            };
            self.poses[g] = Some(pose);
            let cams = [&self.cameras[0], &self.cameras[1]];
            // Corners are placed from the pose, so only where the pose is sure in that view: the
            // view measured the body itself, or the hand carries it (a pose one view measured
            // alone is unsure along that view's lines of sight, which the other view sees
            // across), or that view has been without corners for a long while. Never from a
            // rest: the body may be moving unseen (a drawer the hand pushes).
            let mut per_view = [0usize; VIEWS];
            for o in &self.obs[..measured.map_or(0, |(_, m)| m)] {
                per_view[o.view] += 1;
            }
            let renew = [0, 1].map(|v| {
                per_view[v] >= 4
                    || carried.is_some()
                    || (measured.is_some() && self.since_corners[g][v] > RENEW_BLIND_FRAMES)
            });
            self.corners.update(
                g,
                &pose,
                &cams,
                &self.occlusion,
                [&self.gray[0], &self.gray[1]],
                renew,
            )?;
            for v in 0..VIEWS {
                self.since_corners[g][v] = if self.corners.count(g, v) > 0 {
                    0
                } else {
                    self.since_corners[g][v].saturating_add(1)
                };
            }
            let inliers = measured.map_or(0, |(_, m)| m);
            let mean = if inliers > 0 {
                (self.obs[..inliers]
                    .iter()
                    .map(|o| reprojection_px(&cams, o, &pose))
                    .sum::<f64>()
                    / inliers as f64) as f32
            } else {
                0.0
            };
            for i in 0..self.count {
                let Some(model) = self.shape[i] else { continue };
                if self.group_of[i] != Some(g) {
                    continue;
                }
                let p = (pose * nalgebra::Point3::from(model)).coords;
                self.last.points_m[i] = p.into();
                if measured.is_some() {
                    mask |= 1 << i;
                } else {
                    self.last.predicted_mask |= 1 << i;
                }
                let (mut sum, mut count) = (0.0, 0);
                for view in 0..VIEWS {
                    let inlier = (0..inliers)
                        .find(|&j| self.owner[j] == Some(i) && self.obs[j].view == view);
                    if let Some(j) = inlier {
                        sum += reprojection_px(&cams, &self.obs[j], &pose);
                        count += 1;
                        self.trackers[view].confirm(i);
                        continue;
                    }
                    if let Some(px) = self.cameras[view].project(&p) {
                        let inside = px.x >= 0.0
                            && px.y >= 0.0
                            && px.x < IMAGE_WIDTH as f64
                            && px.y < IMAGE_HEIGHT as f64;
                        if inside {
                            self.trackers[view].reseed(i, px.x as f32, px.y as f32);
                            let t = &mut self.last.pixels[view][i];
                            (t.x, t.y) = (px.x as f32, px.y as f32);
                        }
                    }
                }
                self.last.reprojection_px[i] = if count > 0 {
                    (sum / f64::from(count)) as f32
                } else {
                    mean
                };
            }
        }
        Ok(mask)
    }

    /// The hand that closes on a body carries it: on the frame the gripper reports a grasp,
    /// the body nearest the TCP (within reach) is attached at its pose relative to the hand;
    /// when the grasp ends, it is let go.
    fn attach_grasped(&mut self) {
        let grasped = self.hand.filter(|h| h.grasped);
        match grasped {
            None => {
                for g in (0..self.groups).filter(|&g| self.held[g].is_some()) {
                    self.released |= 1 << g;
                }
                self.held = [None; MAX_OBJECT_POINTS];
            }
            Some(h) if !self.was_grasped => {
                self.released = 0;
                let nearest = (0..self.groups)
                    .filter_map(|g| self.poses[g].map(|p| (g, self.hand_distance(g, &p, &h.tcp))))
                    .filter(|&(_, d)| d < GRASP_REACH_M)
                    .min_by(|a, b| a.1.total_cmp(&b.1));
                if let Some((g, _)) = nearest {
                    self.held[g] = self.poses[g].map(|p| h.tcp.inverse() * p);
                }
            }
            Some(_) => {}
        }
        self.was_grasped = grasped.is_some();
    }

    /// Where body `g`, let go of at `pose`, comes to rest: dropped until its base (as far below
    /// its lowest point as at the start, when it stood on the table) meets what is under it:
    /// the table, or the top of another body whose points surround its centre (the bread let
    /// go of a centimetre above the plate lands on it). Never raised; a body held turned away
    /// from its start attitude stays at `pose`, its base is not known then.
    fn settled(&self, g: usize, pose: &Isometry3<f64>) -> Isometry3<f64> {
        let tilt = (pose.rotation * Vector3::z()).angle(&Vector3::z());
        if tilt > SETTLE_TILT_RAD {
            return *pose;
        }
        let points = |g: usize| {
            (0..self.count)
                .filter(move |&i| self.group_of[i] == Some(g))
                .filter_map(|i| self.shape[i])
        };
        let lowest = |g: usize, pose: &Isometry3<f64>| {
            points(g)
                .map(|p| (pose * nalgebra::Point3::from(p)).z)
                .fold(f64::INFINITY, f64::min)
        };
        let table = self.occlusion.table_height_m();
        let base_below = lowest(g, &Isometry3::identity()) - table;
        let centre = self.centre(g, pose);
        let mut support = table;
        for h in (0..self.groups).filter(|&h| h != g) {
            let Some(other) = self.poses[h] else { continue };
            let c = self.centre(h, &other);
            let (mut reach, mut top) = (0.0f64, f64::NEG_INFINITY);
            for p in points(h).map(|p| (other * nalgebra::Point3::from(p)).coords) {
                reach = reach.max((p.xy() - c.xy()).norm());
                top = top.max(p.z);
            }
            if (centre.xy() - c.xy()).norm() <= reach {
                support = support.max(top);
            }
        }
        let drop = lowest(g, pose) - base_below - support;
        if drop > 0.0 {
            nalgebra::Translation3::new(0.0, 0.0, -drop) * pose
        } else {
            *pose
        }
    }

    /// The centre of body `g`'s points at `pose`.
    fn centre(&self, g: usize, pose: &Isometry3<f64>) -> Vector3<f64> {
        let (mut sum, mut n) = (Vector3::zeros(), 0.0);
        for i in (0..self.count).filter(|&i| self.group_of[i] == Some(g)) {
            if let Some(p) = self.shape[i] {
                sum += (pose * nalgebra::Point3::from(p)).coords;
                n += 1.0;
            }
        }
        sum / n
    }

    /// How far the hand's TCP at `tcp` is from the surface of body `g` at `pose`: from the
    /// nearest of its points, or from inside their span (a TCP pushing the middle of a drawer's
    /// front is farther from every corner than from the front).
    fn hand_distance(&self, g: usize, pose: &Isometry3<f64>, tcp: &Isometry3<f64>) -> f64 {
        let mut pts = [Vector3::zeros(); MAX_OBJECT_POINTS];
        let mut n = 0;
        for i in (0..self.count).filter(|&i| self.group_of[i] == Some(g)) {
            if let Some(p) = self.shape[i] {
                pts[n] = (pose * nalgebra::Point3::from(p)).coords;
                n += 1;
            }
        }
        if n == 0 {
            return f64::INFINITY;
        }
        let t = tcp.translation.vector;
        let centre = pts[..n].iter().sum::<Vector3<f64>>() / n as f64;
        let radius = pts[..n]
            .iter()
            .map(|p| p.metric_distance(&centre))
            .fold(0.0, f64::max);
        let nearest = pts[..n]
            .iter()
            .map(|p| p.metric_distance(&t))
            .fold(f64::INFINITY, f64::min);
        nearest.min((t.metric_distance(&centre) - radius).max(0.0))
    }

    /// Body `g` measured on this frame: the pose (a triangulated rigid fit of the points that
    /// `mask` has, or the body's last pose, refined on the reprojection error of every pixel of
    /// its points and corners, then again on those it explains), and how many observations
    /// (the first ones of `self.obs`) it explains. None when fewer than 4 agree.
    fn measure(
        &mut self,
        g: usize,
        mask: u32,
        predicted: Option<Isometry3<f64>>,
        (translation_weight, rotation_weight): (f64, f64),
    ) -> Result<Option<(Isometry3<f64>, usize)>, VisionError> {
        let mut members = [0usize; MAX_OBJECT_POINTS];
        let mut n = 0;
        for i in 0..self.count {
            if self.group_of[i] == Some(g) && self.shape[i].is_some() && mask & (1 << i) != 0 {
                members[n] = i;
                n += 1;
            }
        }
        let initial = self.robust_fit(&mut members, &mut n).or(predicted);
        self.obs.clear();
        self.owner.clear();
        for view in 0..VIEWS {
            for i in 0..self.count {
                let (Some(model), px) = (self.shape[i], self.last.pixels[view][i]) else {
                    continue;
                };
                if self.group_of[i] == Some(g) && px.visible {
                    self.obs.push(Observation {
                        view,
                        model,
                        pixel: Vector2::new(f64::from(px.x), f64::from(px.y)),
                    });
                    self.owner.push(Some(i));
                }
            }
        }
        let cams = [&self.cameras[0], &self.cameras[1]];
        self.corners
            .observations(g, &cams, &self.occlusion, predicted.as_ref(), &mut self.obs);
        self.owner.resize(self.obs.len(), None);
        // Nothing to start from (a first frame one view had to be dropped from): each view
        // alone proposes a pose from its points (perspective-n-point); the one most pixels
        // agree with starts the fit.
        let (init, prior) = match (initial, predicted) {
            (Some(init), _) => (
                init,
                predicted.map(|pose| Prior {
                    pose,
                    translation_weight,
                    rotation_weight,
                }),
            ),
            // From one view alone the fit keeps the start's turn: that view cannot tell it.
            (None, None) => match self.pose_from_one_view() {
                Some(pose) => (
                    pose,
                    Some(Prior {
                        pose,
                        translation_weight: POSE_PRIOR_PX_PER_M,
                        rotation_weight: CARRIED_PRIOR_PX_PER_M,
                    }),
                ),
                None => return Ok(None),
            },
            (None, Some(_)) => return Ok(None),
        };
        let (obs, owner) = (&mut self.obs, &mut self.owner);
        let limit = self.thresholds.max_reprojection_px;
        let explained = |pose: &Isometry3<f64>| {
            obs.iter()
                .filter(|o| reprojection_px(&cams, o, pose) <= limit)
                .count()
        };
        let fitted = refine_body_pose(&cams, obs, &init, prior.as_ref(), 10);
        // Two hypotheses: the body moved to where every pixel pulls it, or it is where it
        // should be (still, carried, pushed). Bodies stay put unless something moves them, and
        // an occluder that drags some corners along (the bread lowered onto the plate) pulls a
        // fit off: the prediction wins unless the fit explains clearly more pixels.
        let fitted_count = fitted.map_or(0, |p| explained(&p));
        let predicted_count = predicted.map_or(0, |p| explained(&p));
        let pose = match (fitted, predicted) {
            (Some(f), Some(p)) => {
                if predicted_count as f64 >= PREDICTION_MARGIN * fitted_count as f64 {
                    p
                } else {
                    f
                }
            }
            (Some(f), None) => f,
            (None, Some(p)) if predicted_count >= 4 => p,
            _ => return Ok(None),
        };
        // Keep the pixels the pose explains, and fit on those alone.
        let mut k = 0;
        for j in 0..obs.len() {
            if reprojection_px(&cams, &obs[j], &pose) <= limit {
                obs.swap(k, j);
                owner.swap(k, j);
                k += 1;
            }
        }
        if k < 4 {
            return Ok(None);
        }
        let refined = refine_body_pose(&cams, &obs[..k], &pose, prior.as_ref(), 5);
        // Seen by one view alone, the refit moves a body only across that view's line of
        // sight: the view cannot tell its depth, and a refit toward its pixels, anchored only
        // to the last frame's pose, creeps along that line frame after frame (a bottle stood
        // up, its few corners placed off its curved side; a drawer front the hand hides from
        // the other view as it pushes it shut). Along the line the body keeps where the
        // choice above put it.
        let view = obs[0].view;
        if obs[..k].iter().all(|o| o.view == view) {
            return Ok(refined.map(|mut p| {
                let sight = (pose.translation.vector - self.cameras[view].centre()).normalize();
                let step = p.translation.vector - pose.translation.vector;
                p.translation.vector -= sight * sight.dot(&step);
                (p, k)
            }));
        }
        Ok(refined.map(|p| (p, k)))
    }

    /// Of the poses that the points of `self.obs` in each view give alone, the one that
    /// explains most of `self.obs`: per view, a move across the table (a turn about the vertical
    /// and a shift, what a body at rest on the table has undergone since the reference), then
    /// OpenCV's SQPnP (any pose), which wins only by explaining more: a plane of points seen by
    /// one camera has two poses that fit it, and the tilted one is seldom the body on a table.
    fn pose_from_one_view(&self) -> Option<Isometry3<f64>> {
        let cams = [&self.cameras[0], &self.cameras[1]];
        let limit = self.thresholds.max_reprojection_px;
        let mut best: Option<(usize, Isometry3<f64>)> = None;
        for (view, cam) in cams.iter().enumerate() {
            let mut model = opencv::core::Vector::<opencv::core::Point3d>::new();
            let mut pixels = opencv::core::Vector::<opencv::core::Point2d>::new();
            for (o, owner) in self.obs.iter().zip(&self.owner) {
                if o.view == view && owner.is_some() {
                    model.push(opencv::core::Point3d::new(o.model.x, o.model.y, o.model.z));
                    pixels.push(opencv::core::Point2d::new(o.pixel.x, o.pixel.y));
                }
            }
            if model.len() < 4 {
                continue;
            }
            // Correspondence may misplace a point by tens of pixels (a curved side seen at
            // another turn), and one such point pulls a fit of all of them off: on an
            // episode's first frame, with five or more, each point is also left out once. Only
            // then: a body lost later comes here every frame, and the search costs the plain
            // fit once per point, on the core the simulator or the cameras need.
            let mut candidates = vec![table_move(cam, &model, &pixels), pnp(cam, &model, &pixels)];
            if self.frames == 0 && model.len() >= 5 {
                for out in 0..model.len() {
                    let mut m = opencv::core::Vector::<opencv::core::Point3d>::new();
                    let mut u = opencv::core::Vector::<opencv::core::Point2d>::new();
                    for (k, (p, q)) in model.iter().zip(pixels.iter()).enumerate() {
                        if k != out {
                            m.push(p);
                            u.push(q);
                        }
                    }
                    candidates.push(table_move(cam, &m, &u));
                    candidates.push(pnp(cam, &m, &u));
                }
            }
            for pose in candidates.into_iter().flatten() {
                let explained = self
                    .obs
                    .iter()
                    .filter(|o| reprojection_px(&cams, o, &pose) <= limit)
                    .count();
                if best.is_none_or(|(n, _)| explained > n) {
                    best = Some((explained, pose));
                }
            }
        }
        best.map(|(_, pose)| pose)
    }

    /// The rigid fit of a body: every triple of its points proposes a fit (Kabsch from the
    /// reference shape), the one that most points agree with (within the tolerance) wins and is
    /// refitted on them. `members[..n]` becomes those points. None unless 3 or more agree:
    /// then nobody can tell the right points from the wrong ones.
    fn robust_fit(
        &self,
        members: &mut [usize; MAX_OBJECT_POINTS],
        n: &mut usize,
    ) -> Option<Isometry3<f64>> {
        if *n < 3 {
            return None;
        }
        let from = |i: usize| self.shape[i].expect("members have a shape");
        let to = |i: usize| Vector3::from(self.last.points_m[i]);
        let tol = self.thresholds.rigid_tolerance_m;
        let agree = |fit: &Isometry3<f64>, i: usize| {
            (fit * nalgebra::Point3::from(from(i)))
                .coords
                .metric_distance(&to(i))
                <= tol
        };
        let mut best: Option<(u32, Isometry3<f64>)> = None;
        for a in 0..*n {
            for b in a + 1..*n {
                for c in b + 1..*n {
                    let (ia, ib, ic) = (members[a], members[b], members[c]);
                    let Ok(fit) =
                        kabsch(&[from(ia), from(ib), from(ic)], &[to(ia), to(ib), to(ic)])
                    else {
                        continue;
                    };
                    let votes = (0..*n).filter(|&k| agree(&fit, members[k])).count() as u32;
                    if best.is_none_or(|(v, _)| votes > v) {
                        best = Some((votes, fit));
                    }
                }
            }
        }
        let (votes, fit) = best?;
        if votes < 3 {
            return None;
        }
        let mut kept = [0usize; MAX_OBJECT_POINTS];
        let mut m = 0;
        let (mut f, mut t) = (
            [Vector3::zeros(); MAX_OBJECT_POINTS],
            [Vector3::zeros(); MAX_OBJECT_POINTS],
        );
        for &i in &members[..*n] {
            if agree(&fit, i) {
                kept[m] = i;
                (f[m], t[m]) = (from(i), to(i));
                m += 1;
            }
        }
        let refit = kabsch(&f[..m], &t[..m]).ok()?;
        *members = kept;
        *n = m;
        Some(refit)
    }

    fn triangulate_all(&mut self) -> Result<(), VisionError> {
        let cams = [&self.cameras[0], &self.cameras[1]];
        let mut mask = 0u32;
        for i in 0..self.count {
            let (a, b) = (self.last.pixels[0][i], self.last.pixels[1][i]);
            if !(a.visible && b.visible) {
                continue;
            }
            let px = [
                Vector2::new(f64::from(a.x), f64::from(a.y)),
                Vector2::new(f64::from(b.x), f64::from(b.y)),
            ];
            if let Ok(t) = triangulate(&cams, &px, &self.settings) {
                self.last.reprojection_px[i] = t.mean_reprojection_px() as f32;
                if t.max_reprojection_px() <= self.thresholds.max_reprojection_px {
                    self.last.points_m[i] = t.point.into();
                    mask |= 1 << i;
                }
            }
        }
        let mask = self.enforce_rigidity(mask)?;
        // Predicted points (carried by the hand, resting) are known though not seen: they keep
        // tracking from being lost, not from being degraded.
        let visible = mask.count_ones() as usize;
        let known = (mask | self.last.predicted_mask).count_ones() as usize;
        self.last.visible_mask = mask;
        self.last.status = if visible == self.count {
            TrackingStatus::Ok
        } else if known >= self.thresholds.min_visible {
            TrackingStatus::Degraded
        } else {
            TrackingStatus::Lost
        };
        Ok(())
    }
}

/// The similarity (rotation, translation, scale) that most of `from -> to` agree with within
/// `tolerance` (every triple proposes one), refitted on those; with the agreeing ones marked.
/// None unless three agree. Runs once per episode (it allocates).
fn robust_similarity(
    from: &[Vector3<f64>],
    to: &[Vector3<f64>],
    tolerance: f64,
) -> Option<(pp_geometry::rigid::Similarity, Vec<bool>)> {
    use pp_geometry::rigid::umeyama;
    let n = from.len();
    let apply = |s: &pp_geometry::rigid::Similarity, p: &Vector3<f64>| {
        s.scale * (s.rotation * p) + s.translation
    };
    let agreeing = |s: &pp_geometry::rigid::Similarity| -> Vec<bool> {
        (0..n)
            .map(|k| apply(s, &from[k]).metric_distance(&to[k]) <= tolerance)
            .collect()
    };
    let mut best: Option<(usize, pp_geometry::rigid::Similarity)> = None;
    for a in 0..n {
        for b in a + 1..n {
            for c in b + 1..n {
                let Ok(s) = umeyama(&[from[a], from[b], from[c]], &[to[a], to[b], to[c]], true)
                else {
                    continue;
                };
                let votes = agreeing(&s).iter().filter(|&&x| x).count();
                if best.as_ref().is_none_or(|(v, _)| votes > *v) {
                    best = Some((votes, s));
                }
            }
        }
    }
    let (votes, s) = best?;
    if votes < 3 {
        return None;
    }
    let keep = agreeing(&s);
    let (f, t): (Vec<_>, Vec<_>) = (0..n)
        .filter(|&k| keep[k])
        .map(|k| (from[k], to[k]))
        .unzip();
    let refit = umeyama(&f, &t, true).ok()?;
    let keep = agreeing(&refit);
    Some((refit, keep))
}

/// The body pose (model -> base frame) that puts `model` on `pixels` in `cam`, by OpenCV's
/// SQPnP. Runs on first frames only (it allocates).
fn pnp(
    cam: &Camera,
    model: &opencv::core::Vector<opencv::core::Point3d>,
    pixels: &opencv::core::Vector<opencv::core::Point2d>,
) -> Option<Isometry3<f64>> {
    use opencv::core::{CV_64F, Mat};
    use opencv::prelude::*;
    let k = Mat::from_slice_2d(&[
        [cam.k[(0, 0)], cam.k[(0, 1)], cam.k[(0, 2)]],
        [cam.k[(1, 0)], cam.k[(1, 1)], cam.k[(1, 2)]],
        [cam.k[(2, 0)], cam.k[(2, 1)], cam.k[(2, 2)]],
    ])
    .ok()?;
    let dist = Mat::from_slice(&cam.dist).ok()?;
    let (mut rvec, mut tvec) = (Mat::default(), Mat::default());
    let solved = opencv::calib3d::solve_pnp(
        model,
        pixels,
        &k,
        &dist,
        &mut rvec,
        &mut tvec,
        false,
        opencv::calib3d::SOLVEPNP_SQPNP,
    )
    .ok()?;
    if !solved || rvec.typ() != CV_64F {
        return None;
    }
    let r = nalgebra::Vector3::new(
        *rvec.at::<f64>(0).ok()?,
        *rvec.at::<f64>(1).ok()?,
        *rvec.at::<f64>(2).ok()?,
    );
    let t = nalgebra::Vector3::new(
        *tvec.at::<f64>(0).ok()?,
        *tvec.at::<f64>(1).ok()?,
        *tvec.at::<f64>(2).ok()?,
    );
    let model_to_camera = Isometry3::from_parts(
        nalgebra::Translation3::from(t),
        nalgebra::UnitQuaternion::from_scaled_axis(r),
    );
    Some(cam.base_to_camera.inverse() * model_to_camera)
}

/// The move across the table (turn `yaw` about the vertical through the points' centre, shift
/// in x and y) that puts `model` on `pixels` in `cam`: Gauss-Newton on the three parameters
/// from twelve starting turns, the shift started where the centre's pixel ray meets the
/// centre's height. Runs on first frames only.
fn table_move(
    cam: &Camera,
    model: &opencv::core::Vector<opencv::core::Point3d>,
    pixels: &opencv::core::Vector<opencv::core::Point2d>,
) -> Option<Isometry3<f64>> {
    let m: Vec<Vector3<f64>> = model.iter().map(|p| Vector3::new(p.x, p.y, p.z)).collect();
    let u: Vec<Vector2<f64>> = pixels.iter().map(|p| Vector2::new(p.x, p.y)).collect();
    let centre = m.iter().sum::<Vector3<f64>>() / m.len() as f64;
    let pose = |q: &Vector3<f64>| {
        Isometry3::from_parts(
            nalgebra::Translation3::new(centre.x + q[1], centre.y + q[2], centre.z),
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q[0]),
        ) * Isometry3::from_parts(nalgebra::Translation3::from(-centre), Default::default())
    };
    let residuals = |q: &Vector3<f64>, out: &mut Vec<f64>| -> bool {
        out.clear();
        let p = pose(q);
        for (mk, uk) in m.iter().zip(&u) {
            let Some(px) = cam.project(&(p * nalgebra::Point3::from(*mk)).coords) else {
                return false;
            };
            out.push(px.x - uk.x);
            out.push(px.y - uk.y);
        }
        true
    };
    // Where the mean pixel's ray meets the plane of the centre's height: the start of the shift.
    let mean_px = u.iter().sum::<Vector2<f64>>() / u.len() as f64;
    let n = cam.undistort(&mean_px);
    let dir = cam.base_to_camera.rotation.inverse() * Vector3::new(n.x, n.y, 1.0);
    let eye = cam.centre();
    if dir.z.abs() < 1e-9 {
        return None;
    }
    let t = (centre.z - eye.z) / dir.z;
    let hit = eye + t * dir;
    let mut best: Option<(f64, Vector3<f64>)> = None;
    let (mut r, mut rp, mut rm) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..12 {
        let mut q = Vector3::new(
            k as f64 * std::f64::consts::PI / 6.0,
            hit.x - centre.x,
            hit.y - centre.y,
        );
        for _ in 0..30 {
            if !residuals(&q, &mut r) {
                break;
            }
            let mut j = nalgebra::DMatrix::<f64>::zeros(r.len(), 3);
            for a in 0..3 {
                let mut d = Vector3::zeros();
                d[a] = 1e-6;
                if !(residuals(&(q + d), &mut rp) && residuals(&(q - d), &mut rm)) {
                    break;
                }
                for i in 0..r.len() {
                    j[(i, a)] = (rp[i] - rm[i]) / 2e-6;
                }
            }
            let rv = nalgebra::DVector::from_column_slice(&r);
            let Some(step) = (j.transpose() * &j)
                .cholesky()
                .map(|c| c.solve(&(-(j.transpose() * rv))))
            else {
                break;
            };
            q += Vector3::new(step[0], step[1], step[2]);
            if step.norm() < 1e-9 {
                break;
            }
        }
        if residuals(&q, &mut r) {
            let cost: f64 = r.iter().map(|x| x * x).sum();
            if best.is_none_or(|(c, _)| cost < c) {
                best = Some((cost, q));
            }
        }
    }
    best.map(|(_, q)| pose(&q))
}
