//! Building the object tracker from the configuration: calibration, annotation, reference
//! images. Every mistake names the deployment file, the key, and the file it points at.

use std::path::Path;

use opencv::imgcodecs;
use opencv::prelude::*;
use pp_geometry::calibration::Calibration;
use pp_runtime::config::ConfigError;

use crate::annotation::Annotation;
use crate::config::PointTrackerKind;
use crate::config::TrackerConfig;
use crate::correspond::{FeatureCorrespondence, Features};
use crate::lk::LkTracker;
use crate::objects::{ObjectTracker, Thresholds};
use crate::onnx_features::OnnxCorrespondence;
use crate::onnx_tracker::OnnxTracker;
use crate::tracking::{Correspondence, PointTracker};

fn error(config: &Path, key: &str, message: impl Into<String>) -> ConfigError {
    ConfigError {
        path: config.to_owned(),
        key: Some(format!("tracker.{key}")),
        message: message.into(),
    }
}

/// The object tracker of `cfg` (which has object points), or the mistake that prevents it.
pub fn object_tracker(config: &Path, cfg: &TrackerConfig) -> Result<ObjectTracker, ConfigError> {
    let cal_path = cfg.calibration.as_ref().expect("validated");
    let ann_path = cfg.annotation.as_ref().expect("validated");
    let calibration =
        Calibration::load(cal_path).map_err(|e| error(config, "calibration", e.to_string()))?;
    let annotation =
        Annotation::load(ann_path).map_err(|e| error(config, "annotation", e.to_string()))?;
    let n = cfg.object_points as usize;
    if annotation.len() != n {
        return Err(error(
            config,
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
            error(
                config,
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
            .map_err(|e| error(config, "annotation", format!("{}: {e}", v.image.display())))?;
        if gray.empty() {
            return Err(error(
                config,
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
    let correspondence: Box<dyn Correspondence> = match cfg.correspondence.features {
        Features::Onnx => Box::new(
            OnnxCorrespondence::new(cfg.onnx_features.as_ref().expect("validated"), &references)
                .map_err(|e| error(config, "onnx_features.model", e.to_string()))?,
        ),
        _ => Box::new(
            FeatureCorrespondence::new(cfg.correspondence, &references)
                .map_err(|e| error(config, "correspondence", e.to_string()))?,
        ),
    };
    let point_tracker = |()| -> Result<Box<dyn PointTracker>, ConfigError> {
        Ok(match cfg.point_tracker {
            PointTrackerKind::Lk => {
                Box::new(LkTracker::new(cfg.lk).map_err(|e| error(config, "lk", e.to_string()))?)
            }
            PointTrackerKind::Onnx => {
                let params = cfg.onnx.as_ref().expect("validated");
                Box::new(
                    OnnxTracker::new(params)
                        .map_err(|e| error(config, "onnx.model", e.to_string()))?,
                )
            }
        })
    };
    let thresholds = Thresholds {
        max_reprojection_px: cfg.max_reprojection_px,
        min_visible: cfg.min_visible.map_or(n.div_ceil(2), |m| m as usize),
        rigid_tolerance_m: cfg.rigid_tolerance_m,
        reacquire_every: cfg.reacquire_every,
    };
    let [c0, c1]: [_; 2] = cameras
        .try_into()
        .map_err(|_| error(config, "annotation", "expected two views"))?;
    ObjectTracker::new(
        [c0, c1],
        n,
        thresholds,
        correspondence,
        [point_tracker(())?, point_tracker(())?],
        [&references[0].1, &references[1].1],
        &annotation.groups,
    )
    .with_table_height(cfg.table_height_m)
    .with_corners(cfg.lk, cfg.body)
    .map_err(|e| error(config, "body", e.to_string()))
}
