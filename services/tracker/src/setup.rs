//! Building the object tracker: from the service's configuration ([`instance_trackers`]: the
//! calibration and the annotation files it names, one tracker per annotated instance), or from
//! files already loaded ([`build_object_tracker`]: the demonstration tool, which finds them in
//! the demo directory).
//! One construction for both, so a demonstration is tracked exactly as the robot's cameras are.
//! Every mistake names the deployment file (or the annotation), the key, and the file.

use std::path::Path;

use opencv::imgcodecs;
use opencv::prelude::*;
use pp_geometry::calibration::Calibration;
use pp_runtime::config::{ConfigError, FieldError};

use crate::annotation::Annotation;
use crate::config::{Matching, ObjectFiles, PointTracking, TrackerConfig};
use crate::correspond::FeatureCorrespondence;
use crate::lk::LkTracker;
use crate::objects::{ObjectTracker, Thresholds};
use crate::onnx_features::OnnxCorrespondence;
use crate::onnx_tracker::OnnxTracker;
use crate::tracking::{Correspondence, PointTracker};

/// A mistake found while building the tracker: the `[tracker]` key it concerns (relative to
/// the section) and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SetupError {
    pub key: String,
    pub message: String,
}

fn setup_error(key: &str, message: impl Into<String>) -> SetupError {
    SetupError {
        key: key.to_owned(),
        message: message.into(),
    }
}

/// A check of the section (a backend without its settings) as a set-up mistake.
fn field(e: FieldError) -> SetupError {
    SetupError {
        key: e.key,
        message: e.message,
    }
}

fn error(config: &Path, key: &str, message: impl Into<String>) -> ConfigError {
    ConfigError {
        path: config.to_owned(),
        key: Some(format!("tracker.{key}")),
        message: message.into(),
    }
}

/// One object tracker per annotated instance of `cfg` (its `annotation`, then its
/// `other_instances`), for [`crate::instances::InstanceChoice`].
pub fn instance_trackers(
    config: &Path,
    cfg: &TrackerConfig,
    files: ObjectFiles<'_>,
) -> Result<Vec<(std::path::PathBuf, ObjectTracker)>, ConfigError> {
    let cal_path = files.calibration;
    let calibration =
        Calibration::load(cal_path).map_err(|e| error(config, "calibration", e.to_string()))?;
    let primary = std::iter::once((files.annotation, "annotation".to_owned()));
    let others = cfg
        .other_instances
        .iter()
        .enumerate()
        .map(|(i, p)| (p.as_path(), format!("other_instances[{i}]")));
    primary
        .chain(others)
        .map(|(path, key)| {
            let annotation =
                Annotation::load(path).map_err(|e| error(config, &key, e.to_string()))?;
            let tracker = build_object_tracker(cfg, &calibration, cal_path, &annotation, path)
                .map_err(|e| error(config, &e.key, e.message))?;
            Ok((path.to_owned(), tracker))
        })
        .collect()
}

/// The object tracker of `cfg`'s settings for `annotation` (loaded from `ann_path`) seen by the
/// cameras of `calibration` (from `cal_path`); the paths are for the messages.
pub fn build_object_tracker(
    cfg: &TrackerConfig,
    calibration: &Calibration,
    cal_path: &Path,
    annotation: &Annotation,
    ann_path: &Path,
) -> Result<ObjectTracker, SetupError> {
    let n = cfg.object_points as usize;
    if annotation.len() != n {
        return Err(setup_error(
            "object_points",
            format!(
                "{n}, but {} annotates {} points",
                ann_path.display(),
                annotation.len()
            ),
        ));
    }
    let mut cameras = Vec::new();
    let mut references = Vec::new();
    for v in &annotation.views {
        let cam = calibration.camera(&v.camera).ok_or_else(|| {
            setup_error(
                "annotation",
                format!(
                    "{}: camera {:?} is not in {}",
                    ann_path.display(),
                    v.camera,
                    cal_path.display()
                ),
            )
        })?;
        cameras.push(cam.clone());
        let gray = imgcodecs::imread(&v.image, imgcodecs::IMREAD_GRAYSCALE)
            .map_err(|e| setup_error("annotation", format!("{}: {e}", v.image.display())))?;
        if gray.empty() {
            return Err(setup_error(
                "annotation",
                format!("{}: not an image OpenCV reads", v.image.display()),
            ));
        }
        references.push((
            gray,
            v.points
                .iter()
                .map(|p| [p[0] as f32, p[1] as f32])
                .collect::<Vec<_>>(),
        ));
    }
    let correspondence: Box<dyn Correspondence> = match cfg.matching().map_err(field)? {
        Matching::Onnx(params) => Box::new(
            OnnxCorrespondence::new(params, &references)
                .map_err(|e| setup_error("onnx_features.model", e.to_string()))?,
        ),
        Matching::Classical(params) => Box::new(
            FeatureCorrespondence::new(*params, &references)
                .map_err(|e| setup_error("correspondence", e.to_string()))?,
        ),
    };
    let tracking = cfg.point_tracking().map_err(field)?;
    let point_tracker = || -> Result<Box<dyn PointTracker>, SetupError> {
        Ok(match tracking {
            PointTracking::Lk(params) => {
                Box::new(LkTracker::new(*params).map_err(|e| setup_error("lk", e.to_string()))?)
            }
            PointTracking::Onnx(params) => Box::new(
                OnnxTracker::new(params).map_err(|e| setup_error("onnx.model", e.to_string()))?,
            ),
        })
    };
    let thresholds = Thresholds {
        max_reprojection_px: cfg.max_reprojection_px,
        min_visible: cfg.min_visible.map_or(n.div_ceil(2), |m| m as usize),
        rigid_tolerance_m: cfg.rigid_tolerance_m,
        reacquire_every: cfg.reacquire_every,
    };
    let [c0, c1]: [_; 2] = cameras.try_into().map_err(|_| {
        setup_error(
            "annotation",
            format!("{}: expected two views", ann_path.display()),
        )
    })?;
    ObjectTracker::new(
        [c0, c1],
        n,
        thresholds,
        correspondence,
        [point_tracker()?, point_tracker()?],
        [&references[0].1, &references[1].1],
        &annotation.groups,
    )
    .with_table_height(cfg.table_height_m)
    .with_corners(cfg.lk, cfg.body)
    .and_then(|t| t.with_reference_images([&references[0].0, &references[1].0]))
    .map_err(|e| setup_error("body", e.to_string()))
}
