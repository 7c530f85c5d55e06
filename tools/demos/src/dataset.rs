//! The dataset file: one NPZ per task (numpy's `np.load` and PyTorch read it without custom
//! code), all demonstrations concatenated along the frame axis, as diffusion-policy style
//! replay buffers lay them out (`episode_ends`).
//!
//! | key | shape | dtype | what |
//! |---|---|---|---|
//! | `meta` | () | str | JSON: `format` "pointpolicy-dataset", `version` 1, task, point names and rigid groups, views, demo rate, subsampling, the hands backend, per demo its directory and counts, the command that made it |
//! | `robot_points` | (F, 9, 3) | f4 | the 9 robot points (base frame, m) the hand stands for |
//! | `object_points` | (F, N, 3) | f4 | the task's object points (base frame, m) |
//! | `gripper` | (F,) | f4 | -1 open, 1 closed |
//! | `ee_pose` | (F, 7) | f4 | the end-effector pose: x, y, z, qx, qy, qz, qw |
//! | `hand_valid` | (F,) | bool | the hand was found and triangulated on this frame (else the last good one is reused) |
//! | `object_valid` | (F, N) | bool | the object point was known (seen, or placed by the tracker's prediction) |
//! | `valid` | (F,) | bool | `hand_valid` and every `object_valid` |
//! | `episode_ends` | (E,) | i8 | one past each demo's last frame |
//! | `source_frame` | (F,) | i4 | the frame's index in its demo's videos |
//! | `source_demo` | (E,) | str | each demo's directory |
//! | `calibration_sha256` | () | str | the cameras' calibration file the points are in |
//! | `norm_min`, `norm_max` | (3,) | f8 | per-axis min and max of every robot and object point (DESIGN 6) |
//! | `gripper_min`, `gripper_max` | () | f8 | -2 and 2 (DESIGN 6) |
//!
//! F frames in all, E demos, N object points. Frames are at the control rate (`meta.demo_fps /
//! meta.subsample`).

use std::path::{Path, PathBuf};

use nalgebra::Isometry3;
use pp_geometry::normalize::NormStats;
use pp_geometry::npz::{NpyArray, NpzWriter, read_npz};
use serde::{Deserialize, Serialize};
use shared_types::method::ROBOT_POINTS;

use crate::DemoError;
use crate::process::DemoTrack;

pub const FORMAT: &str = "pointpolicy-dataset";
pub const VERSION: u32 = 1;

/// What a demo was, in `meta`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoSummary {
    pub name: String,
    pub dir: String,
    pub raw_frames: usize,
    pub frames: usize,
    pub hand_reused: usize,
    pub objects_unknown: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    pub format: String,
    pub version: u32,
    pub task: String,
    pub point_names: Vec<String>,
    pub groups: Vec<Vec<usize>>,
    pub views: Vec<String>,
    pub demo_fps: f64,
    pub subsample: usize,
    pub hands: String,
    pub calibration: String,
    pub annotation: String,
    pub command: String,
    pub demos: Vec<DemoSummary>,
}

/// A whole dataset in memory (what the file holds).
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub meta: DatasetMeta,
    pub robot_points: Vec<[[f32; 3]; ROBOT_POINTS]>,
    /// Row-major (F, N, 3).
    pub object_points: Vec<[f32; 3]>,
    pub gripper: Vec<f32>,
    pub ee_pose: Vec<[f32; 7]>,
    pub hand_valid: Vec<bool>,
    /// Row-major (F, N).
    pub object_valid: Vec<bool>,
    pub valid: Vec<bool>,
    pub episode_ends: Vec<i64>,
    pub source_frame: Vec<i32>,
    pub source_demo: Vec<String>,
    pub calibration_sha256: String,
    pub norm: NormStats,
}

impl Dataset {
    /// The dataset of `tracks` (each demo's kept frames); `meta.demos` is filled from them,
    /// the normalisation statistics computed over every robot and object point (DESIGN 6).
    pub fn from_tracks(
        mut meta: DatasetMeta,
        tracks: &[DemoTrack],
        calibration_sha256: &str,
    ) -> Result<Dataset, DemoError> {
        let n = meta.point_names.len();
        let (mut robot_points, mut object_points, mut gripper, mut ee_pose) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut hand_valid, mut object_valid, mut valid) = (Vec::new(), Vec::new(), Vec::new());
        let (mut episode_ends, mut source_frame, mut source_demo) =
            (Vec::new(), Vec::new(), Vec::new());
        meta.demos.clear();
        for t in tracks {
            for f in &t.frames {
                let known = |i: usize| f.object_valid & (1 << i) != 0;
                robot_points.push(f.robot_points.map(|p| p.map(|v| v as f32)));
                object_points.extend(f.object_points[..n].iter().map(|p| p.map(|v| v as f32)));
                gripper.push(f.gripper as f32);
                ee_pose.push(pose7(&f.ee));
                hand_valid.push(f.hand_valid);
                object_valid.extend((0..n).map(known));
                valid.push(f.hand_valid && (0..n).all(known));
                source_frame.push(f.source_frame as i32);
            }
            episode_ends.push(robot_points.len() as i64);
            source_demo.push(t.dir.display().to_string());
            meta.demos.push(DemoSummary {
                name: t.name.clone(),
                dir: t.dir.display().to_string(),
                raw_frames: t.raw_frames,
                frames: t.frames.len(),
                hand_reused: t.hand_reused,
                objects_unknown: t.objects_unknown,
            });
        }
        // At f64 from the stored f32: the statistics are of the values the policy reads.
        let points: Vec<[f64; 3]> = robot_points
            .iter()
            .flatten()
            .chain(&object_points)
            .map(|p: &[f32; 3]| p.map(f64::from))
            .collect();
        let norm = NormStats::from_points(&points)
            .map_err(|e| DemoError::Model(format!("normalisation statistics: {e}")))?;
        Ok(Dataset {
            meta,
            robot_points,
            object_points,
            gripper,
            ee_pose,
            hand_valid,
            object_valid,
            valid,
            episode_ends,
            source_frame,
            source_demo,
            calibration_sha256: calibration_sha256.to_owned(),
            norm,
        })
    }

    pub fn frames(&self) -> usize {
        self.robot_points.len()
    }

    pub fn object_count(&self) -> usize {
        self.meta.point_names.len()
    }

    /// Frame range of demo `e`.
    pub fn demo_range(&self, e: usize) -> std::ops::Range<usize> {
        let start = if e == 0 {
            0
        } else {
            self.episode_ends[e - 1] as usize
        };
        start..self.episode_ends[e] as usize
    }

    /// The NPZ file's bytes.
    pub fn to_npz(&self) -> Vec<u8> {
        let (f, n) = (self.frames(), self.object_count());
        let e = self.episode_ends.len();
        let mut w = NpzWriter::default();
        let meta = serde_json::to_string(&self.meta).expect("meta serialises");
        w.text("meta", &[], &[&meta]);
        w.array(
            "robot_points",
            &[f, ROBOT_POINTS, 3],
            self.robot_points.as_flattened().as_flattened(),
        );
        w.array(
            "object_points",
            &[f, n, 3],
            self.object_points.as_flattened(),
        );
        w.array("gripper", &[f], &self.gripper);
        w.array("ee_pose", &[f, 7], self.ee_pose.as_flattened());
        w.array("hand_valid", &[f], &self.hand_valid);
        w.array("object_valid", &[f, n], &self.object_valid);
        w.array("valid", &[f], &self.valid);
        w.array("episode_ends", &[e], &self.episode_ends);
        w.array("source_frame", &[f], &self.source_frame);
        let demos: Vec<&str> = self.source_demo.iter().map(String::as_str).collect();
        w.text("source_demo", &[e], &demos);
        w.text("calibration_sha256", &[], &[&self.calibration_sha256]);
        w.array("norm_min", &[3], &self.norm.min_m);
        w.array("norm_max", &[3], &self.norm.max_m);
        w.array("gripper_min", &[], &[self.norm.gripper_min]);
        w.array("gripper_max", &[], &[self.norm.gripper_max]);
        w.finish()
    }

    /// Writes the file whole or not at all: into a temporary file beside it, then renamed.
    pub fn save(&self, path: &Path) -> Result<(), DemoError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| DemoError::io(dir, e))?;
        }
        let tmp = temporary_beside(path);
        let result = std::fs::write(&tmp, self.to_npz())
            .and_then(|()| std::fs::rename(&tmp, path))
            .map_err(|e| DemoError::io(path, e));
        if result.is_err() {
            std::fs::remove_file(&tmp).ok();
        }
        result
    }

    /// Reads a dataset file back, checking its format and shapes.
    pub fn load(path: &Path) -> Result<Dataset, DemoError> {
        let bytes =
            std::fs::read(path).map_err(|e| DemoError::input(path, format!("cannot read: {e}")))?;
        let arrays = read_npz(&bytes).map_err(|e| DemoError::input(path, e))?;
        let get = |key: &str| {
            arrays.get(key).ok_or_else(|| {
                DemoError::input(path, format!("no array `{key}`: not a {FORMAT} file"))
            })
        };
        let text = |key: &str| -> Result<String, DemoError> {
            get(key)?
                .text
                .first()
                .cloned()
                .ok_or_else(|| DemoError::input(path, format!("`{key}` is not text")))
        };
        let meta: DatasetMeta = serde_json::from_str(&text("meta")?)
            .map_err(|e| DemoError::input(path, format!("`meta`: {e}")))?;
        if meta.format != FORMAT || meta.version != VERSION {
            return Err(DemoError::input(
                path,
                format!(
                    "`meta`: expected {FORMAT:?} version {VERSION}, found {:?} version {}",
                    meta.format, meta.version
                ),
            ));
        }
        let n = meta.point_names.len();
        let f = get("robot_points")?.shape.first().copied().unwrap_or(0);
        let shaped = |key: &str, shape: &[usize]| -> Result<&NpyArray, DemoError> {
            let a = get(key)?;
            if a.shape != shape {
                return Err(DemoError::input(
                    path,
                    format!("`{key}`: shape {:?}, expected {shape:?}", a.shape),
                ));
            }
            Ok(a)
        };
        let f32s = |a: &NpyArray| a.data.iter().map(|&v| v as f32).collect::<Vec<_>>();
        let bools = |a: &NpyArray| a.data.iter().map(|&v| v != 0.0).collect::<Vec<_>>();
        let robot = f32s(shaped("robot_points", &[f, ROBOT_POINTS, 3])?);
        let objects = f32s(shaped("object_points", &[f, n, 3])?);
        let ee = f32s(shaped("ee_pose", &[f, 7])?);
        let e = meta.demos.len();
        let vec3 = |v: &NpyArray| -> [f64; 3] { [v.data[0], v.data[1], v.data[2]] };
        let scalar = |key: &str| -> Result<f64, DemoError> { Ok(shaped(key, &[])?.data[0]) };
        Ok(Dataset {
            robot_points: robot
                .chunks_exact(ROBOT_POINTS * 3)
                .map(|c| std::array::from_fn(|i| [c[3 * i], c[3 * i + 1], c[3 * i + 2]]))
                .collect(),
            object_points: objects
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect(),
            gripper: f32s(shaped("gripper", &[f])?),
            ee_pose: ee
                .chunks_exact(7)
                .map(|c| std::array::from_fn(|i| c[i]))
                .collect(),
            hand_valid: bools(shaped("hand_valid", &[f])?),
            object_valid: bools(shaped("object_valid", &[f, n])?),
            valid: bools(shaped("valid", &[f])?),
            episode_ends: shaped("episode_ends", &[e])?
                .data
                .iter()
                .map(|&v| v as i64)
                .collect(),
            source_frame: shaped("source_frame", &[f])?
                .data
                .iter()
                .map(|&v| v as i32)
                .collect(),
            source_demo: shaped("source_demo", &[e])?.text.clone(),
            calibration_sha256: text("calibration_sha256")?,
            norm: NormStats {
                format: pp_geometry::normalize::FORMAT.into(),
                version: 1,
                min_m: vec3(shaped("norm_min", &[3])?),
                max_m: vec3(shaped("norm_max", &[3])?),
                gripper_min: scalar("gripper_min")?,
                gripper_max: scalar("gripper_max")?,
            },
            meta,
        })
    }
}

fn pose7(ee: &Isometry3<f64>) -> [f32; 7] {
    let t = ee.translation.vector;
    let q = ee.rotation.quaternion();
    [t.x, t.y, t.z, q.i, q.j, q.k, q.w].map(|v| v as f32)
}

/// `<name>.tmp-<pid>` beside `path`.
fn temporary_beside(path: &Path) -> PathBuf {
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(format!(".tmp-{}", std::process::id()));
    path.with_file_name(name)
}
