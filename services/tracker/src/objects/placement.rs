//! Placing the bodies by correspondence with the annotated reference: on an episode's first
//! frame (each body's shape for this instance, the placements a still background explains
//! dropped), and again for a lost body where the worker's search found it; and how much a
//! placement looks like the reference.

use nalgebra::{Isometry3, Vector2};
use opencv::core::Mat;
use pp_geometry::affine::fit_shape_map;
use pp_geometry::rigid::consensus_fit;
use pp_geometry::triangulate::triangulate;
use shared_types::TrackingStatus;
use shared_types::method::{IMAGE_HEIGHT, IMAGE_WIDTH, MAX_OBJECT_POINTS, VIEWS};

use super::{ObjectTracker, SAME_SIZE, STILL_PX};

/// How far another instance's point may lie from where the similarity of the kind's reference
/// shape puts it and still keep its own triangulated place, as a share of the body's size: the
/// drawn instances of a kind differ in proportions by up to about a third.
const PROPORTION_SLACK: f64 = 0.35;
use crate::reacquire::Placements;
use crate::tracking::{Support, TrackedPoint, VisionError};

impl ObjectTracker {
    /// Correspondence on this frame; tracking starts once enough points are placed in both views.
    pub(super) fn initialise(&mut self) -> Result<(), VisionError> {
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
        self.drop_disagreeing(&mut placed);
        for view in 0..VIEWS {
            self.trackers[view].start(&self.gray[view], &placed[view][..self.count])?;
            self.corners.start(view, &self.gray[view])?;
        }
        for body in &mut self.bodies {
            body.pose = None;
        }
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
        for b in 0..self.bodies.len() {
            let members: Vec<usize> = (0..self.count)
                .filter(|&i| self.body_of[i] == Some(b))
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

    /// A point placed in both views whose two places do not meet in space (triangulation
    /// residual above `max_reprojection_px`): one view placed it on something else, and which
    /// one is not known, so neither is taken. A point of a body is then placed by its body's
    /// pose, like one hidden in both views.
    fn drop_disagreeing(&mut self, placed: &mut [[TrackedPoint; MAX_OBJECT_POINTS]; VIEWS]) {
        let cams = [&self.cameras[0], &self.cameras[1]];
        for i in 0..self.count {
            let (a, b) = (placed[0][i], placed[1][i]);
            if !(a.visible && b.visible) {
                continue;
            }
            let px = [
                Vector2::new(f64::from(a.x), f64::from(a.y)),
                Vector2::new(f64::from(b.x), f64::from(b.y)),
            ];
            let agree = triangulate(&cams, &px, &self.settings)
                .is_ok_and(|t| t.max_reprojection_px() <= self.thresholds.max_reprojection_px);
            if !agree {
                placed[0][i].visible = false;
                placed[1][i].visible = false;
                self.disagreeing_placements += 1;
            }
        }
    }

    /// Each body's shape for this episode, from its points placed on the first frame. Where
    /// most of them triangulate and agree with the reference shape at its own size, the
    /// annotated instance: the reference shape. Otherwise, where three or more agree with it up
    /// to a similarity within [`PROPORTION_SLACK`] (another instance of the kind is larger or
    /// smaller, and has other proportions: a wider drawer front, a slimmer bottle), their
    /// triangulated places, and the reference shape through the similarity for the rest; the
    /// body starts at the identity pose. A body that does not agree keeps the reference shape
    /// and starts unplaced.
    fn fit_shapes(&mut self, placed: &[[TrackedPoint; MAX_OBJECT_POINTS]; VIEWS]) {
        self.shape = self.reference_shape;
        let cams = [&self.cameras[0], &self.cameras[1]];
        for b in 0..self.bodies.len() {
            let (mut from, mut to, mut idx) = (Vec::new(), Vec::new(), Vec::new());
            for i in (0..self.count).filter(|&i| self.body_of[i] == Some(b)) {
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
            let tolerance = self.thresholds.rigid_tolerance_m;
            let mut kept = [false; MAX_OBJECT_POINTS];
            let n = from.len();
            if let Some(sim) =
                consensus_fit::<MAX_OBJECT_POINTS>(&from, &to, tolerance, true, &mut kept[..n])
                && (sim.scale - 1.0).abs() < SAME_SIZE
                && 2 * kept[..n].iter().filter(|&&k| k).count() > n
            {
                // The annotated instance: its reference shape is the better one (annotated by
                // hand, not triangulated from one first frame).
                continue;
            }
            // Another instance: its points are not the reference's up to a similarity (its
            // proportions differ), so the consensus allows for that.
            let extent = to
                .iter()
                .flat_map(|p| to.iter().map(move |q| p.metric_distance(q)))
                .fold(0.0, f64::max);
            let slack = tolerance.max(PROPORTION_SLACK * extent);
            let Some(sim) =
                consensus_fit::<MAX_OBJECT_POINTS>(&from, &to, slack, true, &mut kept[..n])
            else {
                continue;
            };
            // The instance's shape: the reference's, mapped by the affine map (each axis
            // stretched) that the agreeing points fit best; each measured point alone is a few
            // millimetres off, the map of all of them is not. Where they fix no map, their
            // triangulated places and the similarity for the rest.
            let (mut f, mut t) = (Vec::new(), Vec::new());
            for k in 0..n {
                kept[k] = sim.apply(&from[k]).metric_distance(&to[k]) <= slack;
                if kept[k] {
                    f.push(from[k]);
                    t.push(to[k]);
                }
            }
            let map = fit_shape_map(&f, &t);
            for i in (0..self.count).filter(|&i| self.body_of[i] == Some(b)) {
                if let Some(r) = self.reference_shape[i] {
                    self.shape[i] = Some(map.map_or_else(|| sim.apply(&r), |m| m.apply(&r)));
                }
            }
            if map.is_none() {
                for (k, &i) in idx.iter().enumerate() {
                    if kept[k] {
                        self.shape[i] = Some(to[k]);
                    }
                }
            }
            self.bodies[b].pose = Some(Isometry3::identity());
            let body: Vec<_> = (0..self.count)
                .filter(|&i| self.body_of[i] == Some(b))
                .filter_map(|i| self.shape[i])
                .collect();
            self.corners.set_shape(b, body);
        }
    }

    /// The points of the bodies still lost, moved to where a search placed them in both views.
    pub(super) fn reseed_lost(&mut self, placed: &Placements) {
        for i in 0..self.count {
            let lost = self.body_of[i].is_some_and(|b| self.bodies[b].lost);
            if let (true, Some(a), Some(b)) = (lost, placed[0][i], placed[1][i]) {
                for (view, [x, y]) in [(0, a), (1, b)] {
                    self.trackers[view].reseed(i, x, y);
                    let t = &mut self.last.pixels[view][i];
                    (t.x, t.y) = (x, y);
                }
            }
        }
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
}
