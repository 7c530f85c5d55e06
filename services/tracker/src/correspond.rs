//! Correspondence by OpenCV features: SIFT (default) or ORB keypoints of the reference image and
//! of the new frame, matched with Lowe's ratio test; each annotated point is carried over by the
//! transform (RANSAC) of the matches around it: affine where there are enough of them, a
//! similarity otherwise. Local, so that objects that moved independently (bread and plate to new
//! positions) each get their own transform. Then the reference patch around the point is aligned
//! to the frame from that transform (OpenCV's ECC, affine): keypoints sit a few pixels apart
//! and off the point, so the transform alone misses it by a few pixels where the view of the
//! surface changed (a drawer front seen more obliquely); the patch itself pins it.

use opencv::calib3d;
use opencv::core::{DMatch, KeyPoint, Mat, Point2f, Ptr, Vector, no_array};
use opencv::features2d::{BFMatcher, Feature2D, ORB, SIFT};
use opencv::imgproc;
use opencv::prelude::*;

use crate::tracking::{Correspondence, Support, VisionError, apply_affine};

/// Which OpenCV features.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Features {
    Sift,
    Orb,
    /// Learned dense features (`[tracker.onnx_features]`, [`crate::onnx_features`]).
    Onnx,
}

/// Settings (`[tracker.correspondence]`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CorrespondenceParams {
    #[serde(default = "default_features")]
    pub features: Features,
    /// Lowe's ratio: best match distance below this share of the second best.
    #[serde(default = "default_ratio")]
    pub ratio: f32,
    /// Matches whose reference keypoint lies within this of a point carry it, pixels.
    #[serde(default = "default_radius")]
    pub radius_px: f32,
    /// RANSAC inliers needed to place a point.
    #[serde(default = "default_min_inliers")]
    pub min_inliers: usize,
    #[serde(default = "default_ransac")]
    pub ransac_px: f64,
    /// On the first frame, inliers from the point's own body (its outline in the reference)
    /// that confirm its place; with fewer, its reference patch must align there instead. The
    /// table and the cabinet around a body's reference place match themselves, and would
    /// place a body that is not there (or has gone) where it was.
    #[serde(default = "default_min_on_body")]
    pub min_on_body: usize,
}

fn default_features() -> Features {
    Features::Sift
}
fn default_ratio() -> f32 {
    0.8
}
fn default_radius() -> f32 {
    40.0
}
fn default_min_inliers() -> usize {
    5
}
fn default_ransac() -> f64 {
    2.0
}
fn default_min_on_body() -> usize {
    1
}

impl Default for CorrespondenceParams {
    fn default() -> Self {
        CorrespondenceParams {
            features: default_features(),
            ratio: default_ratio(),
            radius_px: default_radius(),
            min_inliers: default_min_inliers(),
            ransac_px: default_ransac(),
            min_on_body: default_min_on_body(),
        }
    }
}

/// Half the side of the reference patch aligned around each point, pixels.
const PATCH_HALF: i32 = 10;
/// Least ECC correlation of an aligned patch that moves a point.
const MIN_ECC: f64 = 0.85;
/// The farthest the alignment may move a point from where the transform put it, pixels: further
/// is another place that happens to look alike.
const MAX_ALIGN_SHIFT_PX: f64 = 6.0;

struct Reference {
    gray: Mat,
    keypoints: Vector<KeyPoint>,
    descriptors: Mat,
    points: Vec<[f32; 2]>,
    /// Per keypoint, the body whose outline (the hull of its annotated points) holds it.
    keypoint_body: Vec<Option<usize>>,
}

impl Reference {
    /// Which body each keypoint lies on: inside the convex hull of a body's points (bodies of
    /// fewer than 3 points have no outline, and hold no keypoint).
    fn locate_keypoints(&mut self, bodies: &[Option<usize>]) -> Result<(), VisionError> {
        self.keypoint_body = vec![None; self.keypoints.len()];
        let count = bodies.iter().flatten().map(|&b| b + 1).max().unwrap_or(0);
        for body in 0..count {
            let pixels: Vector<Point2f> = self
                .points
                .iter()
                .zip(bodies)
                .filter(|(_, b)| **b == Some(body))
                .map(|(p, _)| Point2f::new(p[0], p[1]))
                .collect();
            if pixels.len() < 3 {
                continue;
            }
            let mut hull = Vector::<Point2f>::new();
            imgproc::convex_hull(&pixels, &mut hull, false, true)?;
            for (k, kp) in self.keypoints.iter().enumerate() {
                if self.keypoint_body[k].is_none()
                    && imgproc::point_polygon_test(&hull, kp.pt(), false)? >= 0.0
                {
                    self.keypoint_body[k] = Some(body);
                }
            }
        }
        Ok(())
    }
}

pub struct FeatureCorrespondence {
    params: CorrespondenceParams,
    detector: Ptr<Feature2D>,
    matcher: BFMatcher,
    references: Vec<Reference>,
    /// Each point's body, where its body has an outline (for [`Support::OnBody`]).
    bodies: Vec<Option<usize>>,
}

impl FeatureCorrespondence {
    /// `references`: per view, the reference image (gray) and its annotated points.
    pub fn new(
        params: CorrespondenceParams,
        references: &[(Mat, Vec<[f32; 2]>)],
    ) -> Result<FeatureCorrespondence, VisionError> {
        let (detector, norm): (Ptr<Feature2D>, i32) = match params.features {
            Features::Sift => (
                SIFT::create(0, 3, 0.02, 10.0, 1.6)?.into(),
                opencv::core::NORM_L2,
            ),
            Features::Orb => (ORB::create_def()?.into(), opencv::core::NORM_HAMMING),
            Features::Onnx => {
                return Err(VisionError::Onnx(
                    "learned features are the onnx_features backend, not OpenCV's".into(),
                ));
            }
        };
        let mut c = FeatureCorrespondence {
            params,
            detector,
            matcher: BFMatcher::new(norm, false)?,
            references: Vec::new(),
            bodies: Vec::new(),
        };
        for (gray, points) in references {
            let (keypoints, descriptors) = c.describe(gray, &Mat::default())?;
            c.references.push(Reference {
                gray: gray.clone(),
                keypoints,
                descriptors,
                points: points.clone(),
                keypoint_body: Vec::new(),
            });
        }
        Ok(c)
    }

    fn describe(&mut self, gray: &Mat, mask: &Mat) -> Result<(Vector<KeyPoint>, Mat), VisionError> {
        let mut keypoints = Vector::new();
        let mut descriptors = Mat::default();
        self.detector
            .detect_and_compute(gray, mask, &mut keypoints, &mut descriptors, false)?;
        Ok((keypoints, descriptors))
    }
}

/// Matches around a point needed for an affine transform (6 unknowns); fewer give a similarity.
const AFFINE_MATCHES: usize = 8;

/// Where the reference patch around `p` lies in `gray`, aligned by ECC from the affine
/// `transform` (reference to frame pixels, 2x3 f64); None where the patch is cut by the border,
/// the alignment fails or it correlates below `MIN_ECC`.
fn align(
    reference: &Mat,
    p: [f32; 2],
    gray: &Mat,
    transform: &Mat,
) -> Result<Option<[f64; 2]>, VisionError> {
    let (x0, y0) = (
        p[0].round() as i32 - PATCH_HALF,
        p[1].round() as i32 - PATCH_HALF,
    );
    let side = 2 * PATCH_HALF + 1;
    if x0 < 0 || y0 < 0 || x0 + side > reference.cols() || y0 + side > reference.rows() {
        return Ok(None);
    }
    let patch = Mat::roi(reference, opencv::core::Rect::new(x0, y0, side, side))?;
    // The transform in the patch's own pixels: frame = A (patch + origin) + b.
    let at = |r: i32, c: i32| -> Result<f64, opencv::Error> { Ok(*transform.at_2d::<f64>(r, c)?) };
    let (ox, oy) = (f64::from(x0), f64::from(y0));
    let mut warp = Mat::from_slice_2d(&[
        [
            at(0, 0)? as f32,
            at(0, 1)? as f32,
            (at(0, 0)? * ox + at(0, 1)? * oy + at(0, 2)?) as f32,
        ],
        [
            at(1, 0)? as f32,
            at(1, 1)? as f32,
            (at(1, 0)? * ox + at(1, 1)? * oy + at(1, 2)?) as f32,
        ],
    ])?;
    let criteria = opencv::core::TermCriteria::new(
        opencv::core::TermCriteria_Type::COUNT as i32 + opencv::core::TermCriteria_Type::EPS as i32,
        50,
        1e-5,
    )?;
    // ECC reports a patch it cannot align (flat, or diverging) as an error: no alignment.
    let Ok(ecc) = opencv::video::find_transform_ecc(
        &patch,
        gray,
        &mut warp,
        opencv::video::MOTION_AFFINE,
        criteria,
        &no_array(),
        3,
    ) else {
        return Ok(None);
    };
    if ecc < MIN_ECC {
        return Ok(None);
    }
    let w =
        |r: i32, c: i32| -> Result<f64, opencv::Error> { Ok(f64::from(*warp.at_2d::<f32>(r, c)?)) };
    let (dx, dy) = (f64::from(p[0]) - ox, f64::from(p[1]) - oy);
    Ok(Some([
        w(0, 0)? * dx + w(0, 1)? * dy + w(0, 2)?,
        w(1, 0)? * dx + w(1, 1)? * dy + w(1, 2)?,
    ]))
}

impl Correspondence for FeatureCorrespondence {
    fn transfer(
        &mut self,
        view: usize,
        gray: &Mat,
        support: Support,
        mask: &Mat,
    ) -> Result<Vec<Option<[f32; 2]>>, VisionError> {
        let (keypoints, descriptors) = self.describe(gray, mask)?;
        let r = &self.references[view];
        let mut out = vec![None; r.points.len()];
        if descriptors.rows() < 2 || r.descriptors.rows() < 2 {
            return Ok(out);
        }
        let mut knn: Vector<Vector<DMatch>> = Vector::new();
        self.matcher.knn_train_match(
            &r.descriptors,
            &descriptors,
            &mut knn,
            2,
            &no_array(),
            false,
        )?;
        let mut pairs: Vec<(Point2f, Point2f, Option<usize>)> = Vec::new();
        for m in knn.iter() {
            if m.len() < 2 {
                continue;
            }
            let (a, b) = (m.get(0)?, m.get(1)?);
            if a.distance < self.params.ratio * b.distance {
                let k = a.query_idx as usize;
                let from = r.keypoints.get(k)?.pt();
                let to = keypoints.get(a.train_idx as usize)?.pt();
                pairs.push((from, to, r.keypoint_body.get(k).copied().flatten()));
            }
        }
        for (i, p) in r.points.iter().enumerate() {
            // On its body: a point of a body without an outline is not placed.
            let body = match support {
                Support::Around => None,
                Support::OnBody => match self.bodies.get(i).copied().flatten() {
                    Some(b) => Some(b),
                    None => continue,
                },
            };
            // The nearest matches first, widening until enough support the transform.
            for radius in [self.params.radius_px, 2.0 * self.params.radius_px] {
                let near: Vec<&(Point2f, Point2f, Option<usize>)> = pairs
                    .iter()
                    .filter(|(f, _, on)| {
                        (f.x - p[0]).hypot(f.y - p[1]) <= radius && (body.is_none() || *on == body)
                    })
                    .collect();
                if near.len() < self.params.min_inliers {
                    continue;
                }
                let from: Vector<Point2f> = near.iter().map(|(f, ..)| *f).collect();
                let to: Vector<Point2f> = near.iter().map(|(_, t, _)| *t).collect();
                let mut inliers = Mat::default();
                let estimate = if near.len() >= AFFINE_MATCHES {
                    calib3d::estimate_affine_2d
                } else {
                    calib3d::estimate_affine_partial_2d
                };
                let m = estimate(
                    &from,
                    &to,
                    &mut inliers,
                    calib3d::RANSAC,
                    self.params.ransac_px,
                    2000,
                    0.995,
                    10,
                )?;
                if m.empty() {
                    continue;
                }
                let count = opencv::core::count_non_zero(&inliers)? as usize;
                if count < self.params.min_inliers {
                    continue;
                }
                // Around, the body's own appearance must confirm the place: inliers from its
                // outline in the reference, or else its patch aligned there. The background
                // alone says where the body was, not that it is there.
                let mut confirmed = true;
                if let (Support::Around, Some(own)) =
                    (support, self.bodies.get(i).copied().flatten())
                {
                    let mut on_body = 0usize;
                    for (k, (.., on)) in near.iter().enumerate() {
                        if *on == Some(own) && *inliers.at_2d::<u8>(k as i32, 0)? != 0 {
                            on_body += 1;
                        }
                    }
                    confirmed = on_body >= self.params.min_on_body;
                }
                let [u, v] = apply_affine(&m, *p)?.map(f64::from);
                let aligned = align(&r.gray, *p, gray, &m)?
                    .filter(|q| (q[0] - u).hypot(q[1] - v) <= MAX_ALIGN_SHIFT_PX);
                if !confirmed && aligned.is_none() {
                    continue;
                }
                let [u, v] = aligned.unwrap_or([u, v]);
                out[i] = Some([u as f32, v as f32]);
                break;
            }
        }
        Ok(out)
    }

    fn set_bodies(&mut self, bodies: &[Option<usize>]) {
        for r in &mut self.references {
            if let Err(e) = r.locate_keypoints(bodies) {
                // Without outlines no match is on a body: a lost body is then found again only
                // by its own trackers.
                tracing::warn!("correspondence: no body outlines: {e}");
                r.keypoint_body.clear();
            }
        }
        self.bodies = bodies.to_vec();
    }

    fn name(&self) -> &'static str {
        match self.params.features {
            Features::Sift => "sift",
            Features::Orb => "orb",
            Features::Onnx => "onnx",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{CV_8UC1, Scalar, Size};
    use opencv::imgproc;

    /// A textured image: blurred noise.
    fn texture() -> Mat {
        let mut noise =
            Mat::new_rows_cols_with_default(200, 200, CV_8UC1, Scalar::all(0.0)).unwrap();
        opencv::core::randu(&mut noise, &Scalar::all(0.0), &Scalar::all(255.0)).unwrap();
        let mut out = Mat::default();
        imgproc::gaussian_blur_def(&noise, &mut out, Size::new(7, 7), 2.0).unwrap();
        out
    }

    fn affine(m: [[f64; 3]; 2]) -> Mat {
        Mat::from_slice_2d(&m).unwrap()
    }

    #[test]
    fn alignment_pins_a_point_the_transform_misses() {
        let reference = texture();
        // The frame: the reference foreshortened along x and sheared, as a surface seen more
        // obliquely, and shifted.
        let truth = [[0.85, 0.08, 12.0], [-0.03, 1.02, 7.0]];
        let mut frame = Mat::default();
        imgproc::warp_affine_def(&reference, &mut frame, &affine(truth), Size::new(200, 200))
            .unwrap();
        let p = [90.0f32, 100.0];
        let want = [
            truth[0][0] * 90.0 + truth[0][1] * 100.0 + truth[0][2],
            truth[1][0] * 90.0 + truth[1][1] * 100.0 + truth[1][2],
        ];
        // A similarity from the matches: right shift, no foreshortening: 3-4 px off here.
        let guess = affine([[0.93, 0.0, 12.0], [0.0, 0.93, 9.0]]);
        let off = |q: [f64; 2]| (q[0] - want[0]).hypot(q[1] - want[1]);
        let start = [0.93 * 90.0 + 12.0, 0.93 * 100.0 + 9.0];
        assert!(
            off(start) > 3.0,
            "the guess is already close: {}",
            off(start)
        );
        let got = align(&reference, p, &frame, &guess)
            .unwrap()
            .expect("aligned");
        assert!(off(got) < 0.3, "{got:?} against {want:?}");
    }

    /// Blurred noise of `rows` x `cols`.
    fn noise(rows: i32, cols: i32) -> Mat {
        let mut n = Mat::new_rows_cols_with_default(rows, cols, CV_8UC1, Scalar::all(0.0)).unwrap();
        opencv::core::randu(&mut n, &Scalar::all(0.0), &Scalar::all(255.0)).unwrap();
        let mut out = Mat::default();
        imgproc::gaussian_blur_def(&n, &mut out, Size::new(5, 5), 1.5).unwrap();
        out
    }

    /// `table` with `body` pasted at (x, y).
    fn scene(table: &Mat, body: Option<(&Mat, i32, i32)>) -> Mat {
        let mut out = table.try_clone().unwrap();
        if let Some((b, x, y)) = body {
            let mut roi =
                Mat::roi_mut(&mut out, opencv::core::Rect::new(x, y, b.cols(), b.rows())).unwrap();
            b.copy_to(&mut roi).unwrap();
        }
        out
    }

    #[test]
    fn a_lost_body_is_placed_by_what_lies_on_it_and_not_by_the_still_table() {
        let (table, body) = (noise(300, 400), noise(90, 90));
        let reference = reference_scene(&table, &body);
        let points = vec![
            [85.0f32, 85.0],
            [125.0, 85.0],
            [125.0, 125.0],
            [85.0, 125.0],
        ];
        let mut c = FeatureCorrespondence::new(
            CorrespondenceParams::default(),
            &[(reference, points.clone())],
        )
        .unwrap();
        c.set_bodies(&[Some(0); 4]);
        // The body moved by (180, 90); the table where it was is bare.
        let moved = scene(&table, Some((&body, 240, 150)));
        let placed = c
            .transfer(0, &moved, Support::OnBody, &Mat::default())
            .unwrap();
        for (p, q) in points.iter().zip(&placed) {
            let q = q.expect("placed on its body");
            let err = (q[0] - p[0] - 180.0).hypot(q[1] - p[1] - 90.0);
            assert!(err < 1.0, "{p:?} placed at {q:?}");
        }
        // The body gone: around its points only the table matches, and it matches itself, at
        // home. Nothing of the body confirms that place (no inlier on its outline, its patch
        // does not align on bare table), so neither way places a point.
        let gone = scene(&table, None);
        let around = c
            .transfer(0, &gone, Support::Around, &Mat::default())
            .unwrap();
        assert!(
            around.iter().all(Option::is_none),
            "the still table placed the gone body: {around:?}"
        );
        let on_body = c
            .transfer(0, &gone, Support::OnBody, &Mat::default())
            .unwrap();
        assert!(on_body.iter().all(Option::is_none), "{on_body:?}");
        // The body where it was: placed at home, by the table and the body together.
        let home = c
            .transfer(
                0,
                &reference_scene(&table, &body),
                Support::Around,
                &Mat::default(),
            )
            .unwrap();
        for (p, q) in points.iter().zip(&home) {
            let q = q.expect("placed at home");
            assert!(
                (q[0] - p[0]).hypot(q[1] - p[1]) < 1.0,
                "{p:?} placed at {q:?}"
            );
        }
    }

    fn reference_scene(table: &Mat, body: &Mat) -> Mat {
        scene(table, Some((body, 60, 60)))
    }

    #[test]
    fn a_flat_patch_or_one_cut_by_the_border_is_not_aligned() {
        let flat = Mat::new_rows_cols_with_default(100, 100, CV_8UC1, Scalar::all(90.0)).unwrap();
        let identity = affine([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]);
        assert!(
            align(&flat, [50.0, 50.0], &flat, &identity)
                .unwrap()
                .is_none()
        );
        let t = texture();
        assert!(align(&t, [5.0, 50.0], &t, &identity).unwrap().is_none());
    }
}
