//! Online point tracking per view: OpenCV's pyramidal Lucas-Kanade with a forward-backward
//! check (track forward, track the result back, keep the point only if it comes home within
//! `fb_max_px`) and an appearance check (the patch at the new position must still look like the
//! point's template, normalised cross-correlation at least `min_ncc`: a hand passing in front
//! drags LK along consistently, forward and back, but does not look like the drawer). A point
//! that fails stays where it was last seen and is tried again on the next frame, so a point
//! occluded for a while is picked up when it reappears. The template is renewed (when it still
//! matches at `refresh_ncc`) only for points their rigid body confirms, so slow changes of view
//! (a bottle turning) are followed but a finger creeping over a point is not. A template keeps
//! only the pixels of the point's body (its points' hull in the first frame, grown by
//! `BODY_MARGIN_PX`): what lies behind the edge of a small body changes when it moves.
//!
//! Allocation-free per frame after the first: the pyramids, point vectors and status buffers
//! are kept and reused (OpenCV reallocates a Mat only when its size changes).

use opencv::core::{Mat, Point2f, Size, TermCriteria, TermCriteria_Type, Vector};
use opencv::prelude::*;
use opencv::video;

use crate::occluder::{OUTLINE_MAX, convex_hull, hull_contains};
use crate::patch::{Mask, Patch, full_mask};
use crate::tracking::{PointTracker, TrackedPoint, VisionError};

/// Lucas-Kanade settings (`[tracker.lk]`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LkParams {
    /// Side of the search window, pixels (odd).
    #[serde(default = "default_window")]
    pub window_px: i32,
    /// Pyramid levels above the full image.
    #[serde(default = "default_levels")]
    pub levels: i32,
    /// Largest forward-backward disagreement that still counts as tracked, pixels.
    #[serde(default = "default_fb")]
    pub fb_max_px: f32,
    /// Least normalised cross-correlation with the point's template that counts as seen.
    #[serde(default = "default_min_ncc")]
    pub min_ncc: f32,
    /// Correlation above which the template is renewed from the current frame.
    #[serde(default = "default_refresh_ncc")]
    pub refresh_ncc: f32,
    /// A point not seen is looked for by its template this far around where it is expected
    /// (its last place, or its body's prediction), pixels; found when it correlates at
    /// `refresh_ncc`. 0: never.
    #[serde(default = "default_search")]
    pub search_px: i32,
}

fn default_search() -> i32 {
    12
}

/// A point's appearance template: 15 x 15 pixels.
const TEMPLATE: usize = 15;
type Template = Patch<TEMPLATE>;

/// How far a body's outline reaches past the hull of its points, pixels: the annotated points
/// lie inside the object, near its edges.
const BODY_MARGIN_PX: f32 = 2.0;
/// Fewer pixels of the body than this in a point's window (a third), and the template keeps
/// the whole window: a sliver is no appearance to match.
const MIN_MASKED: u32 = (TEMPLATE * TEMPLATE / 3) as u32;

/// The pixels of the window of the point at `p` that lie on the body whose points in this view
/// are `body` (its hull grown by `BODY_MARGIN_PX`); the whole window for a body of fewer than
/// 3 points or one that leaves too little of it.
fn body_mask(p: Point2f, body: &mut [Point2f]) -> Mask<TEMPLATE> {
    if body.len() < 3 {
        return full_mask();
    }
    let mut hull = [Point2f::default(); OUTLINE_MAX];
    let n = convex_hull(body, &mut hull);
    if n < 3 {
        return full_mask();
    }
    let c = hull[..n].iter().fold(Point2f::default(), |a, q| a + *q) / n as f32;
    for q in &mut hull[..n] {
        let d = *q - c;
        let len = d.x.hypot(d.y).max(1e-3);
        *q += d * (BODY_MARGIN_PX / len);
    }
    let half = (TEMPLATE / 2) as i32;
    let (x0, y0) = (p.x.round() as i32 - half, p.y.round() as i32 - half);
    let mut mask = [0u16; TEMPLATE];
    let mut count = 0;
    for (r, bits) in mask.iter_mut().enumerate() {
        for col in 0..TEMPLATE {
            let px = Point2f::new((x0 + col as i32) as f32, (y0 + r as i32) as f32);
            if hull_contains(&hull[..n], px) {
                *bits |= 1 << col;
                count += 1;
            }
        }
    }
    if count < MIN_MASKED {
        full_mask()
    } else {
        mask
    }
}

/// Builds the LK pyramid of `gray` (with derivatives, as LK uses it) into `into`, for a search
/// window of `window_px`.
pub(crate) fn build_pyramid(
    gray: &Mat,
    window_px: i32,
    levels: i32,
    into: &mut Vector<Mat>,
) -> Result<(), VisionError> {
    video::build_optical_flow_pyramid(
        gray,
        into,
        Size::new(window_px, window_px),
        levels,
        true,
        opencv::core::BORDER_REFLECT_101,
        opencv::core::BORDER_CONSTANT,
        true,
    )?;
    Ok(())
}

/// Forward-backward LK between two pyramids: what it writes, kept between frames.
pub(crate) struct Flow {
    forward: Vector<Point2f>,
    backward: Vector<Point2f>,
    status_f: Vector<u8>,
    status_b: Vector<u8>,
    err: Vector<f32>,
    criteria: TermCriteria,
}

impl Flow {
    pub fn new() -> Result<Flow, VisionError> {
        Ok(Flow {
            forward: Vector::new(),
            backward: Vector::new(),
            status_f: Vector::new(),
            status_b: Vector::new(),
            err: Vector::new(),
            criteria: TermCriteria::new(
                TermCriteria_Type::COUNT as i32 + TermCriteria_Type::EPS as i32,
                30,
                0.01,
            )?,
        })
    }

    /// Tracks `from` from `prev` to `next`, then the result back (each starting where it was).
    pub fn run(
        &mut self,
        prev: &Vector<Mat>,
        next: &Vector<Mat>,
        from: &Vector<Point2f>,
        window_px: i32,
        levels: i32,
    ) -> Result<(), VisionError> {
        let w = Size::new(window_px, window_px);
        let flags = video::OPTFLOW_USE_INITIAL_FLOW;
        self.forward.clear();
        self.backward.clear();
        for p in from.iter() {
            self.forward.push(p);
            self.backward.push(p);
        }
        video::calc_optical_flow_pyr_lk(
            prev,
            next,
            from,
            &mut self.forward,
            &mut self.status_f,
            &mut self.err,
            w,
            levels,
            self.criteria,
            flags,
            1e-4,
        )?;
        video::calc_optical_flow_pyr_lk(
            next,
            prev,
            &self.forward,
            &mut self.backward,
            &mut self.status_b,
            &mut self.err,
            w,
            levels,
            self.criteria,
            flags,
            1e-4,
        )?;
        Ok(())
    }

    /// Where point `i` (at `from`) went, if both passes found it, it came back within `fb_max_px`
    /// and it is inside the `cols` x `rows` image.
    pub fn tracked(
        &self,
        i: usize,
        from: Point2f,
        cols: f32,
        rows: f32,
        fb_max_px: f32,
    ) -> Result<Option<Point2f>, VisionError> {
        let (f, b) = (self.forward.get(i)?, self.backward.get(i)?);
        let found = self.status_f.get(i)? == 1 && self.status_b.get(i)? == 1;
        let home = (from.x - b.x).hypot(from.y - b.y) <= fb_max_px;
        let inside = f.x >= 0.0 && f.y >= 0.0 && f.x <= cols - 1.0 && f.y <= rows - 1.0;
        Ok((found && home && inside).then_some(f))
    }
}

fn default_min_ncc() -> f32 {
    0.7
}
fn default_refresh_ncc() -> f32 {
    0.9
}

fn default_window() -> i32 {
    21
}
fn default_levels() -> i32 {
    3
}
fn default_fb() -> f32 {
    1.0
}

impl Default for LkParams {
    fn default() -> Self {
        LkParams {
            window_px: default_window(),
            levels: default_levels(),
            fb_max_px: default_fb(),
            min_ncc: default_min_ncc(),
            refresh_ncc: default_refresh_ncc(),
            search_px: default_search(),
        }
    }
}

/// The LK tracker of one view.
pub struct LkTracker {
    params: LkParams,
    prev: Vector<Mat>,
    next: Vector<Mat>,
    points: Vector<Point2f>,
    flow: Flow,
    out: Vec<TrackedPoint>,
    started: bool,
    templates: Vec<Option<Template>>,
    /// Each point's patch in the frame last tracked, and its correlation with the template: what
    /// `confirm` renews the template from.
    seen: Vec<Option<Template>>,
    ncc: Vec<f32>,
    /// Each point's body, and the part of its template window that body covers.
    bodies: Vec<Option<usize>>,
    masks: Vec<Mask<TEMPLATE>>,
}

impl LkTracker {
    pub fn new(params: LkParams) -> Result<LkTracker, VisionError> {
        Ok(LkTracker {
            params,
            prev: Vector::new(),
            next: Vector::new(),
            points: Vector::new(),
            flow: Flow::new()?,
            out: Vec::with_capacity(shared_types::method::MAX_OBJECT_POINTS),
            started: false,
            templates: Vec::new(),
            seen: Vec::new(),
            ncc: Vec::with_capacity(shared_types::method::MAX_OBJECT_POINTS),
            bodies: Vec::new(),
            masks: Vec::new(),
        })
    }

    /// Point `i`'s template kept to the pixels of its body, where that is less than the window.
    fn on_body(&self, i: usize) -> Option<Template> {
        let mask = self.masks[i];
        (mask != full_mask())
            .then_some(self.templates[i])
            .flatten()
            .map(|t| t.masked(mask))
    }

    /// Template `i` searched for within `search_px` of `around`: the best place if it
    /// correlates at `refresh_ncc`.
    fn search(
        &self,
        gray: &Mat,
        i: usize,
        around: Point2f,
    ) -> Result<Option<(Point2f, f32)>, VisionError> {
        let r = self.params.search_px;
        if r <= 0 {
            return Ok(None);
        }
        for t in [self.templates[i], self.on_body(i)].into_iter().flatten() {
            let found = t
                .search(gray, around, r)?
                .filter(|&(_, score)| score >= self.params.refresh_ncc);
            if found.is_some() {
                return Ok(found);
            }
        }
        Ok(None)
    }
}

impl PointTracker for LkTracker {
    fn start(&mut self, gray: &Mat, points: &[TrackedPoint]) -> Result<(), VisionError> {
        build_pyramid(
            gray,
            self.params.window_px,
            self.params.levels,
            &mut self.prev,
        )?;
        self.points.clear();
        self.out.clear();
        self.templates.clear();
        self.seen.clear();
        self.ncc.clear();
        self.masks.clear();
        for (i, p) in points.iter().enumerate() {
            let body = self.bodies.get(i).copied().flatten();
            let mut on_body = [Point2f::default(); OUTLINE_MAX];
            let mut n = 0;
            for (j, q) in points.iter().enumerate().filter(|(_, q)| q.visible) {
                if body.is_some()
                    && self.bodies.get(j).copied().flatten() == body
                    && n < OUTLINE_MAX
                {
                    on_body[n] = Point2f::new(q.x, q.y);
                    n += 1;
                }
            }
            self.masks
                .push(body_mask(Point2f::new(p.x, p.y), &mut on_body[..n]));
        }
        for p in points {
            self.ncc.push(1.0);
            self.points.push(Point2f::new(p.x, p.y));
            self.out.push(*p);
            self.templates
                .push(Template::at(gray, Point2f::new(p.x, p.y))?);
            self.seen.push(None);
        }
        self.started = true;
        Ok(())
    }

    fn track(&mut self, gray: &Mat, hidden: u32) -> Result<&[TrackedPoint], VisionError> {
        if !self.started {
            return Err(VisionError::NotStarted);
        }
        build_pyramid(
            gray,
            self.params.window_px,
            self.params.levels,
            &mut self.next,
        )?;
        let (w, levels) = (self.params.window_px, self.params.levels);
        self.flow
            .run(&self.prev, &self.next, &self.points, w, levels)?;
        let (cols, rows) = (gray.cols() as f32, gray.rows() as f32);
        for i in 0..self.points.len() {
            let p = self.points.get(i)?;
            if hidden & (1 << i) != 0 {
                // Whatever LK followed there is the occluder.
                self.ncc[i] = -1.0;
                self.out[i].visible = false;
                self.seen[i] = None;
                continue;
            }
            let tracked = self.flow.tracked(i, p, cols, rows, self.params.fb_max_px)?;
            let flow_ok = tracked.is_some();
            let f = tracked.unwrap_or(p);
            let mut ncc = match self.templates[i] {
                Some(t) if flow_ok => t.ncc(gray, f)?,
                _ => -1.0,
            };
            if flow_ok
                && ncc < self.params.min_ncc
                && let Some(t) = self.on_body(i)
            {
                // The body alone, at the stricter bar: what lay behind its edge may have changed.
                let body = t.ncc(gray, f)?;
                if body >= self.params.refresh_ncc {
                    ncc = body;
                }
            }
            self.ncc[i] = ncc;
            if flow_ok && ncc >= self.params.min_ncc {
                self.points.set(i, f)?;
                self.out[i] = TrackedPoint {
                    x: f.x,
                    y: f.y,
                    visible: true,
                };
            } else if let Some((q, score)) = self.search(gray, i, p)? {
                self.ncc[i] = score;
                self.points.set(i, q)?;
                self.out[i] = TrackedPoint {
                    x: q.x,
                    y: q.y,
                    visible: true,
                };
            } else {
                self.out[i].visible = false;
            }
            let o = self.out[i];
            self.seen[i] = if o.visible {
                Template::at(gray, Point2f::new(o.x, o.y))?
            } else {
                None
            };
        }
        std::mem::swap(&mut self.prev, &mut self.next);
        Ok(&self.out)
    }

    fn reseed(&mut self, index: usize, x: f32, y: f32) {
        if index < self.points.len() {
            // Infallible for an index inside the vector.
            let _ = self.points.set(index, Point2f::new(x, y));
            self.out[index].x = x;
            self.out[index].y = y;
        }
    }

    fn confirm(&mut self, index: usize) {
        if index < self.out.len()
            && self.ncc[index] >= self.params.refresh_ncc
            && let Some(seen) = self.seen[index]
        {
            self.templates[index] = Some(seen);
        }
    }

    fn set_bodies(&mut self, bodies: &[Option<usize>]) {
        self.bodies = bodies.to_vec();
    }

    fn pyramids(&self) -> Option<(&Vector<Mat>, &Vector<Mat>)> {
        // After `track` the two are swapped: `prev` holds the frame just tracked.
        self.started.then_some((&self.next, &self.prev))
    }

    fn name(&self) -> &'static str {
        "lk"
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{CV_8UC1, Rect, Scalar};

    fn noise(seed: u64) -> Mat {
        opencv::core::set_rng_seed(seed as i32).unwrap();
        let mut a = Mat::new_rows_cols_with_default(120, 160, CV_8UC1, Scalar::all(0.0)).unwrap();
        opencv::core::randu(&mut a, &Scalar::all(0.0), &Scalar::all(255.0)).unwrap();
        let mut smooth = Mat::default();
        opencv::imgproc::gaussian_blur_def(&a, &mut smooth, Size::new(5, 5), 1.2).unwrap();
        smooth
    }

    /// A textured 40 x 20 px body (from `body`) at (x, y) over `background`.
    fn scene(background: &Mat, body: &Mat, x: i32, y: i32) -> Mat {
        let mut img = background.clone();
        let patch = Mat::roi(body, Rect::new(50, 50, 40, 20)).unwrap();
        let mut dst = Mat::roi_mut(&mut img, Rect::new(x, y, 40, 20)).unwrap();
        patch.copy_to(&mut dst).unwrap();
        img
    }

    /// Four points on the body's top 3 px inside its corners, and one near its left edge.
    fn points(x: f32, y: f32) -> Vec<TrackedPoint> {
        [
            (3.0, 3.0),
            (36.0, 3.0),
            (36.0, 16.0),
            (3.0, 16.0),
            (4.0, 10.0),
        ]
        .iter()
        .map(|&(dx, dy)| TrackedPoint {
            x: x + dx,
            y: y + dy,
            visible: true,
        })
        .collect()
    }

    #[test]
    fn a_point_near_a_body_edge_is_masked_to_the_body() {
        let mut body = points(60.0, 50.0)
            .iter()
            .take(4)
            .map(|p| Point2f::new(p.x, p.y))
            .collect::<Vec<_>>();
        // The point at (64, 60) near the left edge: its window spans x 57..=71, the body's grown
        // hull starts at x 61.
        let mask = body_mask(Point2f::new(64.0, 60.0), &mut body);
        let inside = |r: usize, c: usize| mask[r] & (1 << c) != 0;
        assert!(
            inside(7, 7) && inside(7, 14) && inside(1, 5),
            "the body's pixels count"
        );
        assert!(!inside(7, 0) && !inside(7, 3), "what lies off it does not");
        // Its corner point has too little of its window on the body, and two points make no
        // outline: the whole window counts.
        assert_eq!(body_mask(Point2f::new(63.0, 53.0), &mut body), full_mask());
        assert_eq!(
            body_mask(Point2f::new(64.0, 60.0), &mut body[..2]),
            full_mask()
        );
    }

    #[test]
    fn a_body_moved_over_a_new_background_is_still_seen_at_its_edge() {
        let texture = noise(1);
        let first = scene(&noise(2), &texture, 60, 50);
        // The body 3 px right and 2 down, over another background (it was carried and put
        // down elsewhere on a patterned table).
        let moved = scene(&noise(3), &texture, 63, 52);
        let seen_at_edge = |bodies: Option<&[Option<usize>]>| {
            let mut t = LkTracker::new(LkParams::default()).unwrap();
            if let Some(b) = bodies {
                t.set_bodies(b);
            }
            t.start(&first, &points(60.0, 50.0)).unwrap();
            let out = t.track(&moved, 0).unwrap()[4];
            out.visible && (out.x - 67.0).abs() < 0.5 && (out.y - 62.0).abs() < 0.5
        };
        assert!(
            seen_at_edge(Some(&[Some(0); 5])),
            "the point at the body's edge follows the body"
        );
        assert!(
            !seen_at_edge(None),
            "without its body's outline the template holds the old background and fails"
        );
    }
}
