//! Object points of a stereo stream: placed on the episode's first frame by correspondence with
//! the annotated reference images, tracked per view, triangulated, judged.
//!
//! Per frame, a point counts as visible when both views track it, its triangulation reprojects
//! within `max_reprojection_px` in each view, and it agrees with its rigid body: the points of
//! one object (a group) keep the shape they have in the annotated reference pair (triangulated
//! once from it), so a robust rigid fit (Kabsch, the worst point dropped while it is more than
//! `rigid_tolerance_m` off) finds a point that slid onto the gripper or the table. A point that
//! is not visible takes the position its body's fit predicts (or keeps its last one when the
//! body cannot be fitted), with its visibility bit cleared, and its trackers are moved there so
//! it is picked up again when it reappears. The status is Ok when every point is visible,
//! Degraded down to `min_visible`, Lost below it; Initialising until correspondence succeeds.

use nalgebra::{Isometry3, Vector2, Vector3};
use opencv::core::Mat;
use pp_geometry::camera::Camera;
use pp_geometry::rigid::kabsch;
use pp_geometry::triangulate::{TriangulationSettings, triangulate};
use shared_types::TrackingStatus;
use shared_types::method::{IMAGE_HEIGHT, IMAGE_WIDTH, MAX_OBJECT_POINTS, VIEWS};

use crate::tracking::{Correspondence, PointTracker, TrackedPoint, VisionError, rgb_to_gray};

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
    /// The per-view pixels of each point (for tests and tools).
    pub pixels: [[TrackedPoint; MAX_OBJECT_POINTS]; VIEWS],
}

pub struct ObjectTracker {
    cameras: [Camera; VIEWS],
    count: usize,
    thresholds: Thresholds,
    settings: TriangulationSettings,
    correspondence: Box<dyn Correspondence>,
    trackers: [Box<dyn PointTracker>; VIEWS],
    gray: [Mat; VIEWS],
    started: bool,
    last: ObjectReport,
    /// Each point's position in the reference pair (None: it did not triangulate there).
    shape: [Option<Vector3<f64>>; MAX_OBJECT_POINTS],
    /// Point index -> its group; points of no group are not fitted.
    group_of: [Option<usize>; MAX_OBJECT_POINTS],
    groups: usize,
    /// Bit g: body g could not be fitted on the last frame.
    lost_groups: u32,
    since_reacquire: u32,
    /// How many times a lost body was searched for (counted for the service's report).
    pub reacquisitions: u64,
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
            if let Ok(t) = triangulate(&[&cameras[0], &cameras[1]], &px, &settings) {
                if t.max_reprojection_px() <= thresholds.max_reprojection_px {
                    *s = Some(t.point);
                }
            }
        }
        let mut group_of = [None; MAX_OBJECT_POINTS];
        for (g, members) in groups.iter().enumerate() {
            for &i in members.iter().filter(|&&i| i < count) {
                group_of[i] = Some(g);
            }
        }
        ObjectTracker {
            shape,
            group_of,
            groups: groups.len(),
            lost_groups: 0,
            since_reacquire: 0,
            reacquisitions: 0,
            cameras,
            count,
            thresholds,
            settings,
            correspondence,
            trackers,
            gray: [Mat::default(), Mat::default()],
            started: false,
            last: ObjectReport {
                points_m: [[0.0; 3]; MAX_OBJECT_POINTS],
                reprojection_px: [0.0; MAX_OBJECT_POINTS],
                visible_mask: 0,
                count,
                status: TrackingStatus::Initialising,
                pixels: [[TrackedPoint::default(); MAX_OBJECT_POINTS]; VIEWS],
            },
        }
    }

    /// Forgets the episode: the next frame is initialised again by correspondence.
    pub fn reset(&mut self) {
        self.started = false;
        self.last.status = TrackingStatus::Initialising;
        self.last.visible_mask = 0;
    }

    pub fn is_started(&self) -> bool {
        self.started
    }

    /// Processes one stereo pair (row-major RGB8 views).
    pub fn process(&mut self, images: [&[u8]; VIEWS]) -> Result<&ObjectReport, VisionError> {
        for (view, rgb) in images.iter().enumerate() {
            rgb_to_gray(rgb, IMAGE_WIDTH, IMAGE_HEIGHT, &mut self.gray[view])?;
        }
        if !self.started {
            self.initialise()?;
        } else {
            for view in 0..VIEWS {
                let tracked = self.trackers[view].track(&self.gray[view])?;
                self.last.pixels[view][..self.count].copy_from_slice(&tracked[..self.count]);
            }
        }
        if self.started {
            self.triangulate_all();
            self.since_reacquire += 1;
            if self.lost_groups != 0 && self.since_reacquire >= self.thresholds.reacquire_every {
                self.reacquire()?;
            }
        }
        Ok(&self.last)
    }

    /// Correspondence on this frame; tracking starts once enough points are placed in both views.
    fn initialise(&mut self) -> Result<(), VisionError> {
        let mut placed = [[TrackedPoint::default(); MAX_OBJECT_POINTS]; VIEWS];
        for (view, row) in placed.iter_mut().enumerate() {
            let points = self.correspondence.transfer(view, &self.gray[view])?;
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
        let both = (0..self.count)
            .filter(|&i| placed[0][i].visible && placed[1][i].visible)
            .count();
        if both < self.thresholds.min_visible {
            self.last.status = TrackingStatus::Initialising;
            self.last.visible_mask = 0;
            return Ok(());
        }
        for view in 0..VIEWS {
            self.trackers[view].start(&self.gray[view], &placed[view][..self.count])?;
        }
        self.last.pixels = placed;
        self.started = true;
        Ok(())
    }

    /// Correspondence again for the points of lost bodies: they are moved to where the
    /// reference says they are, and tracked from there on the next frame.
    fn reacquire(&mut self) -> Result<(), VisionError> {
        self.since_reacquire = 0;
        self.reacquisitions += 1;
        let mut placed = [[None; MAX_OBJECT_POINTS]; VIEWS];
        for (view, row) in placed.iter_mut().enumerate() {
            for (i, p) in self
                .correspondence
                .transfer(view, &self.gray[view])?
                .into_iter()
                .take(self.count)
                .enumerate()
            {
                row[i] = p;
            }
        }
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
        Ok(())
    }

    /// The robust rigid fit of each group: clears the bits of points off their body, predicts
    /// every point of a fitted body that is not visible, and moves its trackers there.
    fn enforce_rigidity(&mut self, mut mask: u32) -> u32 {
        self.lost_groups = 0;
        for g in 0..self.groups {
            let mut members = [0usize; MAX_OBJECT_POINTS];
            let mut n = 0;
            for i in 0..self.count {
                if self.group_of[i] == Some(g) && self.shape[i].is_some() && mask & (1 << i) != 0 {
                    members[n] = i;
                    n += 1;
                }
            }
            let Some(fit) = self.robust_fit(&mut members, &mut n) else {
                // No three points agree on where the body is: none of them can be trusted.
                self.lost_groups |= 1 << g;
                for i in 0..self.count {
                    if self.group_of[i] == Some(g) {
                        mask &= !(1 << i);
                    }
                }
                continue;
            };
            let mut inliers = 0u32;
            for &i in &members[..n] {
                inliers |= 1 << i;
                for t in &mut self.trackers {
                    t.confirm(i);
                }
            }
            for i in 0..self.count {
                if self.group_of[i] != Some(g) {
                    continue;
                }
                if inliers & (1 << i) != 0 {
                    continue;
                }
                mask &= !(1 << i);
                let Some(p0) = self.shape[i] else { continue };
                let p = fit * nalgebra::Point3::from(p0);
                self.last.points_m[i] = p.coords.into();
                for view in 0..VIEWS {
                    if let Some(px) = self.cameras[view].project(&p.coords) {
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
            }
        }
        mask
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

    fn triangulate_all(&mut self) {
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
        let mask = self.enforce_rigidity(mask);
        let visible = mask.count_ones() as usize;
        self.last.visible_mask = mask;
        self.last.status = if visible == self.count {
            TrackingStatus::Ok
        } else if visible >= self.thresholds.min_visible {
            TrackingStatus::Degraded
        } else {
            TrackingStatus::Lost
        };
    }
}
