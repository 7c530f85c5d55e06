//! One demonstration to its point tracks: per frame of its videos, the person's hand
//! (landmarks in both views, triangulated, turned into the robot it stands for) and the object
//! points (the tracker's [`ObjectTracker`], built as the tracker service builds it, from the
//! task's annotation, with the person's hand as the known occluder and carrier); then every
//! `subsample`-th frame is kept (the reference records at 20 Hz and keeps every 3rd).
//!
//! A frame whose hand is not found in both views, or does not triangulate, reuses the last
//! good landmarks (the reference's rule), and is counted; frames before the first good one take
//! the first.

use std::path::PathBuf;
use std::time::Instant;

use nalgebra::Isometry3;
use pp_geometry::human::{HAND_POINTS, hand_to_robot};
use pp_geometry::robot_points::GripperState;
use pp_tracker::config::TrackerConfig;
use pp_tracker::objects::ObjectTracker;
use pp_tracker::occluder::{Hand, HandShape};
use pp_tracker::setup::build_object_tracker;
use shared_types::method::{CHUNK_LEN, HISTORY_LEN, MAX_OBJECT_POINTS, ROBOT_POINTS};

use crate::DemoError;
use crate::hands::{HandLandmarks, triangulate_hand};
use crate::input::{DemoDir, DemoSet};
use crate::video::StereoVideo;

/// The reference's subsampling: demonstrations at 20 Hz, every 3rd frame kept (DESIGN 10).
pub const DEFAULT_SUBSAMPLE: usize = 3;

/// Gripper values in the dataset (DESIGN 10).
pub const GRIPPER_OPEN: f64 = -1.0;
pub const GRIPPER_CLOSED: f64 = 1.0;

/// One kept frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackFrame {
    /// Its index in the videos.
    pub source_frame: usize,
    pub robot_points: [[f64; 3]; ROBOT_POINTS],
    /// The end-effector pose the hand stands for (base frame).
    pub ee: Isometry3<f64>,
    /// [`GRIPPER_OPEN`] or [`GRIPPER_CLOSED`].
    pub gripper: f64,
    /// The hand was found and triangulated on this frame (not reused).
    pub hand_valid: bool,
    pub object_points: [[f64; 3]; MAX_OBJECT_POINTS],
    /// Bit i: object point i was known on this frame (seen, or placed by the tracker's
    /// prediction: carried, pushed, resting).
    pub object_valid: u32,
}

/// A processed demonstration.
#[derive(Debug, Clone)]
pub struct DemoTrack {
    pub name: String,
    pub dir: PathBuf,
    /// Frames of its videos, and their rate (as the container declares it).
    pub raw_frames: usize,
    pub fps: f64,
    /// Video frames whose hand was not found or did not triangulate (landmarks reused).
    pub hand_reused: usize,
    /// Video frames on which some object point was not known.
    pub objects_unknown: usize,
    pub frames: Vec<TrackFrame>,
}

/// Milliseconds each stage took, per stereo frame.
#[derive(Debug, Clone, Default)]
pub struct StageTimes {
    pub decode_ms: Vec<f64>,
    pub hands_ms: Vec<f64>,
    pub robot_ms: Vec<f64>,
    pub objects_ms: Vec<f64>,
}

impl StageTimes {
    pub fn stages(&self) -> [(&'static str, &[f64]); 4] {
        [
            ("decode", &self.decode_ms),
            ("hand landmarks", &self.hands_ms),
            ("triangulate + robot", &self.robot_ms),
            ("object points", &self.objects_ms),
        ]
    }
}

/// What processing takes besides the demonstrations.
pub struct ProcessOptions {
    pub subsample: usize,
    /// The tracker's settings (a deployment's `[tracker]` section; its calibration and
    /// annotation are the demonstrations').
    pub tracker: TrackerConfig,
}

/// Control steps a demonstration needs at least: one history and one chunk.
pub const MIN_STEPS: usize = HISTORY_LEN + CHUNK_LEN;

/// Checks what can be checked before any frame is read: both videos open, have the cameras'
/// size and the same length, and make at least [`MIN_STEPS`] control steps. Returns the frames.
pub fn check_demo(set: &DemoSet, demo: &DemoDir, subsample: usize) -> Result<usize, DemoError> {
    let video = StereoVideo::open(&demo.videos, &set.cameras)?;
    let steps = video.frames().div_ceil(subsample);
    if steps < MIN_STEPS {
        return Err(DemoError::input(
            &demo.dir,
            format!(
                "too short: {} frames make {steps} control steps (every {subsample}th), the \
                 policy needs {MIN_STEPS} (history {HISTORY_LEN} + chunk {CHUNK_LEN})",
                video.frames()
            ),
        ));
    }
    Ok(video.frames())
}

/// The object tracker for `set`'s annotation, as the tracker service builds it.
pub fn object_tracker(set: &DemoSet, cfg: &TrackerConfig) -> Result<ObjectTracker, DemoError> {
    let mut cfg = cfg.clone();
    cfg.object_points = set.annotation.len() as u32;
    build_object_tracker(
        &cfg,
        &set.calibration,
        &set.calibration_path,
        &set.annotation,
        &set.annotation_path,
    )
    .map_err(|e| {
        DemoError::input(
            &set.annotation_path,
            format!("tracker.{}: {}", e.key, e.message),
        )
    })
}

/// Processes one demonstration.
pub fn process_demo(
    set: &DemoSet,
    demo: &DemoDir,
    hands: &mut dyn HandLandmarks,
    opts: &ProcessOptions,
    times: &mut StageTimes,
) -> Result<DemoTrack, DemoError> {
    let raw_frames = check_demo(set, demo, opts.subsample)?;
    let mut video = StereoVideo::open(&demo.videos, &set.cameras)?;
    hands.start(demo, &set.task, set.view_names(), raw_frames)?;
    let mut tracker = object_tracker(set, &opts.tracker)?;
    let n = set.annotation.len();
    let all_points = if n == 32 { u32::MAX } else { (1u32 << n) - 1 };

    let mut images = [Vec::new(), Vec::new()];
    let mut first: Option<[[f64; 3]; HAND_POINTS]> = None;
    let mut last_good: Option<[[f64; 3]; HAND_POINTS]> = None;
    let mut frames = Vec::with_capacity(raw_frames.div_ceil(opts.subsample));
    let (mut hand_reused, mut objects_unknown) = (0, 0);
    let mut k = 0;
    loop {
        let t0 = Instant::now();
        if !video.read(&mut images)? {
            break;
        }
        let t1 = Instant::now();
        let views = hands.detect(k, [&images[0], &images[1]])?;
        let t2 = Instant::now();
        let found = triangulate_hand(&set.cameras, &views);
        let robot = found.and_then(|lm| hand_to_robot(first.as_ref().unwrap_or(&lm), &lm).ok());
        let hand_valid = robot.is_some();
        if hand_valid {
            first = first.or(found);
            last_good = found;
        } else {
            hand_reused += 1;
        }
        // The hand of this frame: found now, or the last one found.
        let robot = robot.or_else(|| {
            let (f, l) = (first.as_ref()?, last_good.as_ref()?);
            hand_to_robot(f, l).ok()
        });
        let occluder = robot.zip(last_good).map(|(r, landmarks)| Hand {
            tcp: r.ee,
            grasped: r.gripper == GripperState::Closed,
            shape: HandShape::Human { landmarks },
        });
        let t3 = Instant::now();
        let report = tracker.process([&images[0], &images[1]], occluder.as_ref())?;
        let t4 = Instant::now();
        let known = (report.visible_mask | report.predicted_mask) & all_points;
        if known != all_points {
            objects_unknown += 1;
        }
        if k % opts.subsample == 0 {
            let mut object_points = [[0.0; 3]; MAX_OBJECT_POINTS];
            object_points[..n].copy_from_slice(&report.points_m[..n]);
            frames.push((k, robot, hand_valid, object_points, known));
        }
        times.decode_ms.push(ms(t1 - t0));
        times.hands_ms.push(ms(t2 - t1));
        times.robot_ms.push(ms(t3 - t2));
        times.objects_ms.push(ms(t4 - t3));
        k += 1;
    }
    // Frames before the first good hand take the first one (the robot starts there).
    let Some(first_robot) = frames.iter().find_map(|f| f.1) else {
        return Err(DemoError::input(
            &demo.dir,
            format!("the hand is found in both views of none of its {k} frames"),
        ));
    };
    let frames = frames
        .into_iter()
        .map(
            |(source_frame, robot, hand_valid, object_points, object_valid)| {
                let r = robot.unwrap_or(first_robot);
                TrackFrame {
                    source_frame,
                    robot_points: r.robot_points,
                    ee: r.ee,
                    gripper: match r.gripper {
                        GripperState::Closed => GRIPPER_CLOSED,
                        GripperState::Open => GRIPPER_OPEN,
                    },
                    hand_valid,
                    object_points,
                    object_valid,
                }
            },
        )
        .collect();
    Ok(DemoTrack {
        name: demo.name.clone(),
        dir: demo.dir.clone(),
        raw_frames: k,
        fps: video.fps(),
        hand_reused,
        objects_unknown,
        frames,
    })
}

fn ms(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1e3
}
