//! Correspondence by OpenCV features: SIFT (default) or ORB keypoints of the reference image and
//! of the new frame, matched with Lowe's ratio test; each annotated point is carried over by the
//! similarity transform (RANSAC) of the matches around it. Local, so that objects that moved
//! independently (bread and plate to new positions) each get their own transform.

use opencv::calib3d;
use opencv::core::{DMatch, KeyPoint, Mat, Point2f, Ptr, Vector, no_array};
use opencv::features2d::{BFMatcher, Feature2D, ORB, SIFT};
use opencv::prelude::*;

use crate::tracking::{Correspondence, VisionError};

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

impl Default for CorrespondenceParams {
    fn default() -> Self {
        CorrespondenceParams {
            features: default_features(),
            ratio: default_ratio(),
            radius_px: default_radius(),
            min_inliers: default_min_inliers(),
            ransac_px: default_ransac(),
        }
    }
}

struct Reference {
    keypoints: Vector<KeyPoint>,
    descriptors: Mat,
    points: Vec<[f32; 2]>,
}

pub struct FeatureCorrespondence {
    params: CorrespondenceParams,
    detector: Ptr<Feature2D>,
    matcher: BFMatcher,
    references: Vec<Reference>,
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
        };
        for (gray, points) in references {
            let (keypoints, descriptors) = c.describe(gray)?;
            c.references.push(Reference {
                keypoints,
                descriptors,
                points: points.clone(),
            });
        }
        Ok(c)
    }

    fn describe(&mut self, gray: &Mat) -> Result<(Vector<KeyPoint>, Mat), VisionError> {
        let mut keypoints = Vector::new();
        let mut descriptors = Mat::default();
        self.detector.detect_and_compute(
            gray,
            &no_array(),
            &mut keypoints,
            &mut descriptors,
            false,
        )?;
        Ok((keypoints, descriptors))
    }
}

impl Correspondence for FeatureCorrespondence {
    fn transfer(&mut self, view: usize, gray: &Mat) -> Result<Vec<Option<[f32; 2]>>, VisionError> {
        let (keypoints, descriptors) = self.describe(gray)?;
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
        let mut pairs: Vec<(Point2f, Point2f)> = Vec::new();
        for m in knn.iter() {
            if m.len() < 2 {
                continue;
            }
            let (a, b) = (m.get(0)?, m.get(1)?);
            if a.distance < self.params.ratio * b.distance {
                let from = r.keypoints.get(a.query_idx as usize)?.pt();
                let to = keypoints.get(a.train_idx as usize)?.pt();
                pairs.push((from, to));
            }
        }
        for (i, p) in r.points.iter().enumerate() {
            // The nearest matches first, widening until enough support the transform.
            for radius in [self.params.radius_px, 2.0 * self.params.radius_px] {
                let near: Vec<&(Point2f, Point2f)> = pairs
                    .iter()
                    .filter(|(f, _)| (f.x - p[0]).hypot(f.y - p[1]) <= radius)
                    .collect();
                if near.len() < self.params.min_inliers {
                    continue;
                }
                let from: Vector<Point2f> = near.iter().map(|(f, _)| *f).collect();
                let to: Vector<Point2f> = near.iter().map(|(_, t)| *t).collect();
                let mut inliers = Mat::default();
                let m = calib3d::estimate_affine_partial_2d(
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
                let at =
                    |r: i32, c: i32| -> Result<f64, opencv::Error> { Ok(*m.at_2d::<f64>(r, c)?) };
                let (x, y) = (f64::from(p[0]), f64::from(p[1]));
                let u = at(0, 0)? * x + at(0, 1)? * y + at(0, 2)?;
                let v = at(1, 0)? * x + at(1, 1)? * y + at(1, 2)?;
                out[i] = Some([u as f32, v as f32]);
                break;
            }
        }
        Ok(out)
    }

    fn name(&self) -> &'static str {
        match self.params.features {
            Features::Sift => "sift",
            Features::Orb => "orb",
            Features::Onnx => "onnx",
        }
    }
}
