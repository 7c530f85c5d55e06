//! Online point tracking per view: OpenCV's pyramidal Lucas-Kanade with a forward-backward
//! check (track forward, track the result back, keep the point only if it comes home within
//! `fb_max_px`) and an appearance check (the patch at the new position must still look like the
//! point's template, normalised cross-correlation at least `min_ncc`: a hand passing in front
//! drags LK along consistently, forward and back, but does not look like the drawer). A point
//! that fails stays where it was last seen and is tried again on the next frame, so a point
//! occluded for a while is picked up when it reappears. The template is renewed (when it still
//! matches at `refresh_ncc`) only for points their rigid body confirms, so slow changes of view
//! (a bottle turning) are followed but a finger creeping over a point is not.
//!
//! Allocation-free per frame after the first: the pyramids, point vectors and status buffers
//! are kept and reused (OpenCV reallocates a Mat only when its size changes).

use opencv::core::{Mat, Point2f, Size, TermCriteria, TermCriteria_Type, Vector};
use opencv::prelude::*;
use opencv::video;

use crate::patch::Patch;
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
type Template = Patch<15>;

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
        })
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
        let Some(t) = self.templates[i].filter(|_| r > 0) else {
            return Ok(None);
        };
        Ok(t.search(gray, around, r)?
            .filter(|&(_, score)| score >= self.params.refresh_ncc))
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
            let ncc = match self.templates[i] {
                Some(t) if flow_ok => t.ncc(gray, f)?,
                _ => -1.0,
            };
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

    fn pyramids(&self) -> Option<(&Vector<Mat>, &Vector<Mat>)> {
        // After `track` the two are swapped: `prev` holds the frame just tracked.
        self.started.then_some((&self.next, &self.prev))
    }

    fn name(&self) -> &'static str {
        "lk"
    }
}
