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
//! This module orchestrates; [`placement`] places the bodies by correspondence (the first frame,
//! a lost body found again), [`measure`] measures one on a frame, and [`hand`] says what the
//! robot's hand does to one (carries, pushes, lets go of it).
//!
//! A measured body reports all its points visible, at the pose; 2-4 report them in
//! `predicted_mask`. Pixels off the pose are moved onto it. The status is Ok when every point is
//! visible, Degraded while `min_visible` are visible or predicted, Lost below; Initialising until
//! correspondence succeeds. Points on no body are triangulated on their own.

mod hand;
mod measure;
mod placement;

use std::sync::{Arc, Mutex};

use nalgebra::{Isometry3, Vector2, Vector3};
use opencv::core::Mat;
use pp_geometry::body_pose::Observation;
use pp_geometry::camera::Camera;
use pp_geometry::triangulate::{TriangulationSettings, triangulate};
use shared_types::TrackingStatus;
use shared_types::method::{IMAGE_HEIGHT, IMAGE_WIDTH, MAX_OBJECT_POINTS, VIEWS};

use crate::body::{BodyCorners, BodyParams};
use crate::lk::LkParams;
use crate::occluder::{Hand, Occlusion};
use crate::reacquire::{Reacquirer, SharedCorrespondence};
use crate::tracking::{Correspondence, PointTracker, TrackedPoint, VisionError, rgb_to_gray};
use hand::{GRASP_REACH_M, Shapes};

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

/// How strongly a carried body is held to where the hand takes it: the arm's state places the
/// hand to a millimetre, so a millimetre off weighs as a pixel.
const CARRIED_PRIOR_PX_PER_M: f64 = 1000.0;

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

/// One rigid body of the annotation (a group of its points) between frames.
#[derive(Debug, Clone, Copy, Default)]
struct Body {
    /// Its last pose (reference pair -> now): measured, carried, pushed or resting.
    pose: Option<Isometry3<f64>>,
    /// Held by the hand: its pose relative to the hand's TCP.
    held: Option<Isometry3<f64>>,
    /// The hand let go of it (since the hand last closed): unseen, it has settled onto what
    /// is under it ([`Shapes::settled`]).
    released: bool,
    /// Neither measured nor carried on the last frame, and not under the hand:
    /// correspondence looks for it again.
    lost: bool,
    /// Frames since it was last measured or carried, and since each view last had corners
    /// on it.
    since_known: u32,
    since_corners: [u32; VIEWS],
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
    /// Point index -> its body; points on no body are not fitted.
    body_of: [Option<usize>; MAX_OBJECT_POINTS],
    /// Each body's state between frames.
    bodies: Vec<Body>,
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
    /// Whether the hand held a body on the last frame.
    was_grasped: bool,
    since_reacquire: u32,
    /// How many times a lost body was searched for (counted for the service's report).
    pub reacquisitions: u64,
    /// First-frame placements dropped because the two views' places did not triangulate.
    pub disagreeing_placements: u64,
    /// Each point's 15 x 15 patch in each view's reference image (None: at its border), to
    /// judge how well a first frame's placement looks like the reference.
    reference_patches: [[Option<crate::patch::Patch<15>>; MAX_OBJECT_POINTS]; VIEWS],
}

impl ObjectTracker {
    /// `reference_pixels`: the annotated points of each view's reference image; `bodies`: the
    /// points of each rigid body (the annotation's groups; a point on none is never fitted).
    pub fn new(
        cameras: [Camera; VIEWS],
        count: usize,
        thresholds: Thresholds,
        correspondence: Box<dyn Correspondence>,
        trackers: [Box<dyn PointTracker>; VIEWS],
        reference_pixels: [&[[f32; 2]]; VIEWS],
        bodies: &[Vec<usize>],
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
        let mut body_of = [None; MAX_OBJECT_POINTS];
        for (b, members) in bodies.iter().enumerate() {
            for &i in members.iter().filter(|&&i| i < count) {
                body_of[i] = Some(b);
            }
        }
        let mut correspondence = correspondence;
        correspondence.set_bodies(&body_of[..count]);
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
            body_of,
            bodies: vec![Body::default(); bodies.len()],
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
            occlusion: Occlusion::new(bodies.len(), 0.0),
            was_grasped: false,
            since_reacquire: 0,
            reacquisitions: 0,
            disagreeing_placements: 0,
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
        self.occlusion = Occlusion::new(self.bodies.len(), table_height_m);
        self
    }

    /// Fits each body to corner features of its surface too ([`BodyCorners`]), tracked with
    /// `lk`'s window and checks.
    pub fn with_corners(mut self, lk: LkParams, params: BodyParams) -> Result<Self, VisionError> {
        let shapes = (0..self.bodies.len())
            .map(|b| self.shapes().points(b).collect())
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

    /// Starts again as built, for a new episode: the next frame is placed by correspondence with
    /// the reference, each body has its reference shape again, nothing is held, resting or
    /// searched for. The references' features are kept (computing them is most of building).
    pub fn restart(&mut self) {
        self.started = false;
        self.frames = 0;
        self.shape = self.reference_shape;
        self.bodies.fill(Body::default());
        self.hand = None;
        self.last_tcp = None;
        self.was_grasped = false;
        self.since_reacquire = 0;
        self.reacquirer.forget();
        if self.corners.enabled() {
            for b in 0..self.bodies.len() {
                let body = self.shapes().points(b).collect();
                self.corners.set_shape(b, body);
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
        for b in 0..self.bodies.len() {
            let mut pts = [Vector3::zeros(); MAX_OBJECT_POINTS];
            let mut n = 0;
            if let Some(pose) = self.bodies[b].pose {
                for p in self.shapes().points(b) {
                    pts[n] = (pose * nalgebra::Point3::from(p)).coords;
                    n += 1;
                }
            }
            self.occlusion
                .set_body(b, &[&self.cameras[0], &self.cameras[1]], &pts[..n]);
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
                    let body = self.body_of[i].unwrap_or(usize::MAX);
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
            if self.bodies.iter().any(|b| b.lost)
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

    /// The bodies' points in their model frames.
    fn shapes(&self) -> Shapes<'_> {
        Shapes {
            shape: &self.shape[..self.count],
            body_of: &self.body_of[..self.count],
        }
    }

    /// Each body's last pose.
    fn poses(&self) -> [Option<Isometry3<f64>>; MAX_OBJECT_POINTS] {
        let mut poses = [None; MAX_OBJECT_POINTS];
        for (p, b) in poses.iter_mut().zip(&self.bodies) {
            *p = b.pose;
        }
        poses
    }

    /// Each body's pose, measured from every pixel of its points and corners in either view
    /// ([`Self::measure`]), or carried by the hand that holds it, pushed by the open hand, or
    /// held where it was last. A measured body reports all its points, at the pose, as visible
    /// (a point hidden behind the hand is where its body is); a predicted one reports them in
    /// `predicted_mask`; a body that is neither reports none. Returns the mask.
    fn pose_bodies(&mut self, mut mask: u32) -> Result<u32, VisionError> {
        self.last.predicted_mask = 0;
        self.attach_grasped();
        for b in 0..self.bodies.len() {
            let body = self.bodies[b];
            let hand = self.hand.filter(|h| h.grasped);
            let carried = hand.zip(body.held).map(|(h, rel)| h.tcp * rel);
            // Not the body it has just let go of: the hand opens around it and leaves it where
            // it stands (a person's hand, which hides more of it, took the stood-up bottle
            // along).
            let pushed = match (self.hand, self.last_tcp, body.pose) {
                (Some(h), Some(before), Some(pose)) if !h.grasped && !body.released => {
                    self.shapes().pushed(b, &pose, &before, &h.tcp)
                }
                _ => None,
            };
            // Where it was, or where it fell to if the hand let go of it.
            let poses = self.poses();
            let table = self.occlusion.table_height_m();
            let was = body.pose.map(|p| {
                if body.released {
                    self.shapes()
                        .settled(b, &p, &poses[..self.bodies.len()], table)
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
            let measured = self.measure(b, mask, predicted, weights)?;
            for i in 0..self.count {
                if self.body_of[i] == Some(b) && self.shape[i].is_some() {
                    mask &= !(1 << i);
                }
            }
            if let (Some((pose, _)), Some(h)) = (measured, hand)
                && body.held.is_some()
            {
                self.bodies[b].held = Some(h.tcp.inverse() * pose);
            }
            // A body the open hand is over (just let go of, or about to take) is hidden by it
            // and moved by nothing else: it rests for as long as the hand stays.
            let under_hand = match (self.hand, body.pose) {
                (Some(h), Some(pose)) => {
                    self.shapes().hand_distance(b, &pose, &h.tcp) < GRASP_REACH_M
                }
                _ => false,
            };
            let known = measured.is_some() || carried.is_some() || pushed.is_some() || under_hand;
            let since_known = if known {
                0
            } else {
                body.since_known.saturating_add(1)
            };
            self.bodies[b].since_known = since_known;
            // Neither seen nor carried, a body rests where it was, for a while.
            let resting = was.filter(|_| since_known <= REST_FRAMES);
            // Unseen and out of the hand's way: worth looking for again by correspondence.
            self.bodies[b].lost = measured.is_none() && carried.is_none() && !under_hand;
            let Some(pose) = measured.map(|(p, _)| p).or(carried).or(pushed).or(resting) else {
                self.bodies[b].lost = true;
                continue;
            };
            self.bodies[b].pose = Some(pose);
            self.renew_corners(b, &pose, measured, carried.is_some())?;
            mask = self.report_body(b, &pose, measured.map_or(0, |(_, m)| m), mask);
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
                for body in &mut self.bodies {
                    body.released |= body.held.is_some();
                    body.held = None;
                }
            }
            Some(h) if !self.was_grasped => {
                for body in &mut self.bodies {
                    body.released = false;
                }
                let poses = self.poses();
                let n = self.bodies.len();
                if let Some(b) = self.shapes().grasped(&poses[..n], &h.tcp) {
                    self.bodies[b].held = self.bodies[b].pose.map(|p| h.tcp.inverse() * p);
                }
            }
            Some(_) => {}
        }
        self.was_grasped = grasped.is_some();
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
        let mask = self.pose_bodies(mask)?;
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
