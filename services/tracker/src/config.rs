//! The `[tracker]` section.
//!
//! ```toml
//! [tracker]
//! object_points = 10                          # 0: robot points only
//! calibration = "/etc/pointpolicy/calibration.json"
//! annotation = "/etc/pointpolicy/task/annotation.json"
//! other_instances = ["/etc/pointpolicy/task/small_bottle/annotation.json"]   # optional
//! max_reprojection_px = 2.5
//! rigid_tolerance_m = 0.006
//! reacquire_every = 5
//! table_height_m = 0.0                        # the table top in the base frame
//! point_tracker = "lk"                        # or "onnx": [tracker.onnx] model, visible_above, threads
//! [tracker.lk]                                # window_px, levels, fb_max_px, min_ncc, refresh_ncc, search_px
//! [tracker.correspondence]                    # features = "sift" | "orb" | "onnx", ratio, radius_px, ...
//! [tracker.onnx_features]                     # model, min_similarity, ratio, threads (features = "onnx")
//! [tracker.body]                              # corners (0: none), renew_below, max_miss_px
//! ```

use std::path::{Path, PathBuf};

use pp_runtime::ServiceSection;
use pp_runtime::config::{FieldError, Validate, check_range, required};
use pp_runtime::realtime::RealtimeConfig;
use serde::Deserialize;

use crate::body::BodyParams;
use crate::correspond::CorrespondenceParams;
use crate::correspond::Features;
use crate::lk::LkParams;
use crate::onnx_features::OnnxFeatureParams;
use crate::onnx_tracker::OnnxTrackerParams;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PointTrackerKind {
    #[default]
    Lk,
    Onnx,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerConfig {
    /// Object points of the task (the annotation's count); 0 tracks robot points only.
    #[serde(default)]
    pub object_points: u32,
    /// The cameras' calibration (the project's format); required with object points.
    #[serde(default)]
    pub calibration: Option<PathBuf>,
    /// The task's annotation file; required with object points.
    #[serde(default)]
    pub annotation: Option<PathBuf>,
    /// Annotations of other instances of the task's objects (the same points, marked once on a
    /// reference pair of each): on an episode's first frame the tracker takes the instance whose
    /// reference the frame matches best.
    #[serde(default)]
    pub other_instances: Vec<PathBuf>,
    #[serde(default = "default_max_reprojection")]
    pub max_reprojection_px: f64,
    /// A frame whose capture time is further than this from every robot state the tracker
    /// has (a bridge gone quiet, a state stream that stalled) gets no robot points and no
    /// KeypointFrame: robot points of an old pose would be wrong by the arm's motion since.
    #[serde(default = "default_robot_state_max_gap")]
    pub robot_state_max_gap_ms: f64,
    /// Test only (the fault matrix): hold each cycle's KeypointFrame until this long after
    /// its capture, to put the cycle a set time before or after its deadline.
    #[serde(default)]
    pub test_delay_until_ms: Option<f64>,
    /// Visible points under which tracking is Lost (default: half of them, rounded up).
    #[serde(default)]
    pub min_visible: Option<u32>,
    #[serde(default = "default_rigid_tolerance")]
    pub rigid_tolerance_m: f64,
    #[serde(default = "default_reacquire_every")]
    pub reacquire_every: u32,
    /// The table top's height in the robot's base frame, metres (0: the arm stands on it): a
    /// body is taken to fill the space from its points down to it, for what it hides.
    #[serde(default)]
    pub table_height_m: f64,
    /// Which tracker follows the points in each view: OpenCV's LK, or an ONNX model with
    /// CoTracker3 online's signature (`[tracker.onnx]`).
    #[serde(default)]
    pub point_tracker: PointTrackerKind,
    #[serde(default)]
    pub onnx: Option<OnnxTrackerParams>,
    /// The learned features of `[tracker.correspondence] features = "onnx"`.
    #[serde(default)]
    pub onnx_features: Option<OnnxFeatureParams>,
    #[serde(default)]
    pub lk: LkParams,
    #[serde(default)]
    pub correspondence: CorrespondenceParams,
    #[serde(default)]
    pub body: BodyParams,
    /// OpenCV's worker threads for this service. 1: a frame every 67-167 ms leaves a pool's
    /// threads parked, and waking them costs more than they save on 640x480 (p99 16.6 ms
    /// against 5.5 ms single-threaded in the bench with the service's pauses).
    #[serde(default = "default_opencv_threads")]
    pub opencv_threads: u32,
    #[serde(default)]
    pub realtime: RealtimeConfig,
}

fn default_max_reprojection() -> f64 {
    2.5
}
fn default_rigid_tolerance() -> f64 {
    0.006
}
fn default_robot_state_max_gap() -> f64 {
    // 25 states of the bridge's 100 Hz: far above a loaded machine's jitter, far below a
    // stale stream.
    250.0
}
fn default_reacquire_every() -> u32 {
    5
}
fn default_opencv_threads() -> u32 {
    1
}

/// The point tracker `point_tracker` names, with its settings.
#[derive(Debug, Clone, Copy)]
pub enum PointTracking<'a> {
    Lk(&'a LkParams),
    Onnx(&'a OnnxTrackerParams),
}

/// How the annotated points are found in a live view (`correspondence.features`), with the
/// settings of the kind chosen.
#[derive(Debug, Clone, Copy)]
pub enum Matching<'a> {
    /// OpenCV's features (ORB, SIFT, AKAZE).
    Classical(&'a CorrespondenceParams),
    /// A feature network's descriptors (`[tracker.onnx_features]`).
    Onnx(&'a OnnxFeatureParams),
}

/// The files object points are tracked from.
#[derive(Debug, Clone, Copy)]
pub struct ObjectFiles<'a> {
    pub calibration: &'a Path,
    pub annotation: &'a Path,
}

impl TrackerConfig {
    /// The calibration and the annotation; none when the deployment tracks robot points only.
    pub fn object_files(&self) -> Result<Option<ObjectFiles<'_>>, FieldError> {
        if self.object_points == 0 {
            return Ok(None);
        }
        Ok(Some(ObjectFiles {
            calibration: required(
                &self.calibration,
                "calibration",
                "expected the calibration file for object points",
            )?,
            annotation: required(
                &self.annotation,
                "annotation",
                "expected the annotation file for object points",
            )?,
        }))
    }

    pub fn point_tracking(&self) -> Result<PointTracking<'_>, FieldError> {
        Ok(match self.point_tracker {
            PointTrackerKind::Lk => PointTracking::Lk(&self.lk),
            PointTrackerKind::Onnx => PointTracking::Onnx(required(
                &self.onnx,
                "onnx.model",
                "expected the model file for point_tracker = \"onnx\"",
            )?),
        })
    }

    pub fn matching(&self) -> Result<Matching<'_>, FieldError> {
        Ok(match self.correspondence.features {
            Features::Onnx => Matching::Onnx(required(
                &self.onnx_features,
                "onnx_features.model",
                "expected the model file for correspondence.features = \"onnx\"",
            )?),
            _ => Matching::Classical(&self.correspondence),
        })
    }
}

impl Validate for TrackerConfig {
    fn validate(&self) -> Result<(), FieldError> {
        check_range(
            "robot_state_max_gap_ms",
            self.robot_state_max_gap_ms,
            5.0,
            2000.0,
        )?;
        if let Some(ms) = self.test_delay_until_ms {
            check_range("test_delay_until_ms", ms, 0.0, 5000.0)?;
        }
        check_range(
            "object_points",
            self.object_points,
            0,
            shared_types::method::MAX_OBJECT_POINTS as u32,
        )?;
        self.object_files()?;
        self.point_tracking()?;
        self.matching()?;
        if let Some(m) = self.min_visible {
            check_range("min_visible", m, 1, self.object_points.max(1))?;
        }
        check_range("max_reprojection_px", self.max_reprojection_px, 0.1, 50.0)?;
        check_range("rigid_tolerance_m", self.rigid_tolerance_m, 0.0005, 0.1)?;
        check_range("reacquire_every", self.reacquire_every, 1, 10_000)?;
        check_range("table_height_m", self.table_height_m, -2.0, 2.0)?;
        check_range("lk.window_px", self.lk.window_px, 5, 101)?;
        check_range("lk.levels", self.lk.levels, 0, 6)?;
        check_range(
            "lk.search_px",
            self.lk.search_px,
            0,
            crate::patch::MAX_RADIUS,
        )?;
        check_range("body.corners", self.body.corners, 0, 512)?;
        check_range("opencv_threads", self.opencv_threads, 1, 256)?;
        check_range("body.renew_below", self.body.renew_below, 0.0, 1.0)?;
        check_range("body.max_miss_px", self.body.max_miss_px, 0.1, 50.0)?;
        self.realtime.validate_nested()
    }
}

impl ServiceSection for TrackerConfig {
    fn realtime(&self) -> &RealtimeConfig {
        &self.realtime
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use pp_runtime::config::ConfigFile;

    use super::*;

    fn section(text: &str) -> Result<TrackerConfig, String> {
        let f = ConfigFile::parse(Path::new("t.toml"), text).map_err(|e| e.to_string())?;
        f.section::<TrackerConfig>("tracker")
            .map_err(|e| e.to_string())
    }

    #[test]
    fn the_onnx_point_tracker_needs_its_model() {
        let e = section("[tracker]\npoint_tracker = \"onnx\"\n").unwrap_err();
        assert!(
            e.contains("t.toml") && e.contains("tracker.onnx.model"),
            "{e}"
        );
        let c =
            section("[tracker]\npoint_tracker = \"onnx\"\n[tracker.onnx]\nmodel = \"m.onnx\"\n")
                .unwrap();
        assert_eq!(c.point_tracker, PointTrackerKind::Onnx);
        assert_eq!(c.onnx.unwrap().visible_above, 0.5);
        assert_eq!(
            section("[tracker]\n").unwrap().point_tracker,
            PointTrackerKind::Lk
        );
    }

    #[test]
    fn learned_features_need_their_model() {
        let e = section("[tracker]\n[tracker.correspondence]\nfeatures = \"onnx\"\n").unwrap_err();
        assert!(e.contains("tracker.onnx_features.model"), "{e}");
        let c = section(
            "[tracker]\n[tracker.correspondence]\nfeatures = \"onnx\"\n[tracker.onnx_features]\nmodel = \"dift.onnx\"\n",
        )
        .unwrap();
        assert_eq!(c.onnx_features.unwrap().ratio, 0.8);
    }

    #[test]
    fn the_table_height_is_in_metres_near_the_base() {
        assert_eq!(section("[tracker]\n").unwrap().table_height_m, 0.0);
        assert_eq!(
            section("[tracker]\ntable_height_m = -0.05\n")
                .unwrap()
                .table_height_m,
            -0.05
        );
        // 740 mm typed as millimetres: refused, naming the key.
        let e = section("[tracker]\ntable_height_m = 740\n").unwrap_err();
        assert!(e.contains("table_height_m"), "{e}");
    }
}
