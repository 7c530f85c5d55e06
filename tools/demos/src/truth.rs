//! A processed dataset against the simulator's ground truth: the demonstrations'
//! `landmarks.json` carry, per frame, the hand's 3D landmarks and the object points' sites
//! (`landmarks_3d`, `object_points_3d`), which processing never reads. The truth of a frame is
//! the same human-to-robot conversion applied to the true landmarks, and the true sites.

use std::path::Path;

use pp_geometry::human::{HAND_POINTS, hand_to_robot};
use pp_geometry::robot_points::GripperState;
use serde::Deserialize;

use crate::DemoError;
use crate::dataset::Dataset;
use crate::hands::recorded::FILE_NAME;
use crate::process::{GRIPPER_CLOSED, GRIPPER_OPEN};

#[derive(Deserialize)]
struct TruthFile {
    frames: Vec<TruthFrame>,
}

#[derive(Deserialize)]
struct TruthFrame {
    landmarks_3d: Vec<[f64; 3]>,
    object_points_3d: Vec<[f64; 3]>,
}

/// Errors of a dataset (or part of one) against the truth.
#[derive(Debug, Clone, Default)]
pub struct Accuracy {
    /// Robot point 0, per frame, metres.
    pub robot_point0_m: Vec<f64>,
    /// Frames whose gripper state matches the truth, of all frames.
    pub gripper_equal: usize,
    pub frames: usize,
    /// Every valid object point, per point-frame, metres.
    pub object_m: Vec<f64>,
    /// Frames `valid` (hand found and every object point known).
    pub valid: usize,
}

/// Percentile `p` (0..=1) of `v`, NaN when empty.
pub fn percentile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * p).round() as usize]
}

impl Accuracy {
    pub fn merge(&mut self, other: &Accuracy) {
        self.robot_point0_m.extend(&other.robot_point0_m);
        self.gripper_equal += other.gripper_equal;
        self.frames += other.frames;
        self.object_m.extend(&other.object_m);
        self.valid += other.valid;
    }

    pub fn gripper_share(&self) -> f64 {
        self.gripper_equal as f64 / self.frames.max(1) as f64
    }

    pub fn valid_share(&self) -> f64 {
        self.valid as f64 / self.frames.max(1) as f64
    }

    /// One table row: robot point 0 median and p95 (mm), gripper agreement, object points
    /// median and p95 (mm), valid frames.
    pub fn row(&self) -> String {
        format!(
            "{:>6} {:>13.2} {:>12.2} {:>9.1} {:>13.2} {:>13.2} {:>8.1}",
            self.frames,
            1e3 * percentile(&self.robot_point0_m, 0.5),
            1e3 * percentile(&self.robot_point0_m, 0.95),
            100.0 * self.gripper_share(),
            1e3 * percentile(&self.object_m, 0.5),
            1e3 * percentile(&self.object_m, 0.95),
            100.0 * self.valid_share(),
        )
    }

    pub const HEADER: &'static str =
        "frames robot0 p50 mm robot0 p95 mm gripper % object p50 mm object p95 mm  valid %";
}

/// The accuracy of each demo of `d`, judged against the `landmarks.json` of its source
/// directory.
pub fn judge(d: &Dataset) -> Result<Vec<(String, Accuracy)>, DemoError> {
    let n = d.object_count();
    (0..d.meta.demos.len())
        .map(|e| {
            let dir = Path::new(&d.source_demo[e]);
            let path = dir.join(FILE_NAME);
            let bytes = std::fs::read(&path)
                .map_err(|e| DemoError::input(&path, format!("cannot read: {e}")))?;
            let truth: TruthFile = serde_json::from_slice(&bytes)
                .map_err(|e| DemoError::input(&path, format!("no simulator ground truth: {e}")))?;
            let lm = |k: usize| -> Result<[[f64; 3]; HAND_POINTS], DemoError> {
                let f = truth
                    .frames
                    .get(k)
                    .ok_or_else(|| DemoError::input(&path, format!("no frame {k}")))?;
                f.landmarks_3d.clone().try_into().map_err(|_| {
                    DemoError::input(
                        &path,
                        format!("frames[{k}]: expected {HAND_POINTS} landmarks"),
                    )
                })
            };
            let first = lm(0)?;
            let mut acc = Accuracy::default();
            for k in d.demo_range(e) {
                let src = d.source_frame[k] as usize;
                let r = hand_to_robot(&first, &lm(src)?)
                    .map_err(|e| DemoError::input(&path, format!("frames[{src}]: {e}")))?;
                let p0 = d.robot_points[k][0].map(f64::from);
                acc.robot_point0_m.push(
                    (0..3)
                        .map(|a| (p0[a] - r.robot_points[0][a]).powi(2))
                        .sum::<f64>()
                        .sqrt(),
                );
                let want = match r.gripper {
                    GripperState::Closed => GRIPPER_CLOSED,
                    GripperState::Open => GRIPPER_OPEN,
                };
                acc.gripper_equal += usize::from(f64::from(d.gripper[k]) == want);
                let sites = &truth.frames[src].object_points_3d;
                if sites.len() != n {
                    return Err(DemoError::input(
                        &path,
                        format!(
                            "frames[{src}]: {} object points, the dataset has {n}",
                            sites.len()
                        ),
                    ));
                }
                for (i, site) in sites.iter().enumerate() {
                    if d.object_valid[k * n + i] {
                        let p = d.object_points[k * n + i].map(f64::from);
                        acc.object_m
                            .push((0..3).map(|a| (p[a] - site[a]).powi(2)).sum::<f64>().sqrt());
                    }
                }
                acc.valid += usize::from(d.valid[k]);
                acc.frames += 1;
            }
            Ok((d.meta.demos[e].name.clone(), acc))
        })
        .collect()
}
