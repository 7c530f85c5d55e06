//! What the demonstration tests share: a scratch directory, the simulator's demos, and a
//! synthetic demo (a still scene and a still hand) whose files a test can spoil one at a time.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use opencv::core::{Mat, Size};
use opencv::prelude::*;
use opencv::{imgcodecs, videoio};
use pp_geometry::calibration::Calibration;
use pp_sim::demo::{Codec, DemoOptions, record};
use pp_sim::scene::Instance;
use pp_sim::tasks::Task;
use serde_json::json;

pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pp-demos-{}-{name}", std::process::id()));
    std::fs::remove_dir_all(&d).ok();
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub fn pp_demos(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_pp-demos"));
    for a in args {
        c.arg(a);
    }
    c.output().unwrap()
}

/// `count` scripted demonstrations of `task` (seeds `seed + 1 ..`), the calibration and the
/// reference under `root`; returns the task's directory.
pub fn sim_demos(root: &Path, task: Task, count: usize, seed: u64) -> PathBuf {
    record(
        root,
        &DemoOptions {
            task,
            instance: Instance::Train,
            distractors: false,
            count,
            seed,
            codec: Codec::Mjpg,
        },
    )
    .unwrap();
    root.join(task.name())
}

/// A still right hand above the table (base frame, metres), MediaPipe's landmarks 0-8.
pub const STILL_HAND: [[f64; 3]; 9] = [
    [0.45, 0.0, 0.47],
    [0.45, -0.028, 0.44],
    [0.45, -0.03, 0.385],
    [0.45, -0.042, 0.35],
    [0.45, -0.046, 0.305],
    [0.45, 0.03, 0.385],
    [0.45, 0.042, 0.35],
    [0.45, 0.046, 0.325],
    [0.45, 0.046, 0.305],
];

/// Writes `<task dir>/<name>/`: each view's reference image repeated `frames[view]` times,
/// and a `landmarks.json` of `landmark_frames` frames of the still hand.
pub fn synthetic_demo(
    task_dir: &Path,
    name: &str,
    frames: [usize; 2],
    landmark_frames: usize,
) -> PathBuf {
    let calibration =
        Calibration::load(&task_dir.parent().unwrap().join("calibration.json")).unwrap();
    let dir = task_dir.join(name);
    std::fs::create_dir_all(&dir).unwrap();
    for (view, cam) in calibration.cameras.iter().enumerate() {
        let image =
            imgcodecs::imread_def(task_dir.join("reference").join(format!("{}.png", cam.name)))
                .unwrap();
        let mut w = videoio::VideoWriter::new(
            dir.join(format!("{}.avi", cam.name)),
            videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap(),
            20.0,
            Size::new(640, 480),
            true,
        )
        .unwrap();
        for _ in 0..frames[view] {
            w.write(&image).unwrap();
        }
        w.release().unwrap();
    }
    let px: Vec<Vec<[f64; 2]>> = calibration
        .cameras
        .iter()
        .map(|c| {
            STILL_HAND
                .iter()
                .map(|p| {
                    let q = c.project(&(*p).into()).unwrap();
                    [q.x, q.y]
                })
                .collect()
        })
        .collect();
    let task = task_dir.file_name().unwrap().to_str().unwrap();
    let visible = [[true; 9]; 2];
    let frame = json!({"landmarks_2d": px, "visible": visible});
    let file = json!({
        "format": "pointpolicy-hand-landmarks", "version": 1, "task": task, "fps": 20.0,
        "views": calibration.cameras.iter().map(|c| c.name.clone()).collect::<Vec<_>>(),
        "image_size": [640, 480], "frames": vec![frame; landmark_frames],
    });
    std::fs::write(
        dir.join("landmarks.json"),
        serde_json::to_string(&file).unwrap(),
    )
    .unwrap();
    dir
}

/// Frames of a video as OpenCV reads them.
pub fn video_frames(path: &Path) -> usize {
    let mut cap = videoio::VideoCapture::from_file(path, videoio::CAP_ANY).unwrap();
    let mut m = Mat::default();
    let mut n = 0;
    while cap.read(&mut m).unwrap() && !m.empty() {
        n += 1;
    }
    n
}
