//! Scripted human demonstrations of all three tasks: recorded, replayed through OpenCV, their
//! landmark and annotation files validated against the calibration.

use std::path::Path;

use opencv::prelude::*;
use opencv::videoio;
use pp_geometry::calibration::Calibration;
use pp_sim::demo::{ANNOTATION_FORMAT, Codec, DemoOptions, LANDMARKS_FORMAT, record};
use pp_sim::human::LANDMARKS;
use pp_sim::scene::Instance;
use pp_sim::tasks::Task;
use serde_json::Value;

fn read_json(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

fn frames_of(path: &Path) -> usize {
    let mut cap = videoio::VideoCapture::from_file(path, videoio::CAP_ANY).unwrap();
    assert!(cap.is_opened().unwrap(), "OpenCV opens {}", path.display());
    let mut frame = opencv::core::Mat::default();
    let mut n = 0;
    while cap.read(&mut frame).unwrap() && !frame.empty() {
        assert_eq!(
            (frame.cols(), frame.rows(), frame.channels()),
            (640, 480, 3)
        );
        n += 1;
    }
    n
}

fn check_task(out: &Path, task: Task, codec: Codec) {
    let opts = DemoOptions {
        task,
        instance: Instance::Train,
        distractors: false,
        count: 1,
        seed: 40,
        codec,
    };
    let demos = record(out, &opts).unwrap();
    let calibration = Calibration::load(&out.join("calibration.json")).unwrap();
    assert_eq!(demos.len(), 1);
    let demo = &demos[0];
    assert!(
        demo.success,
        "{task:?}: the scripted human performs the task"
    );

    let lm = read_json(&demo.dir.join("landmarks.json"));
    assert_eq!(lm["format"], LANDMARKS_FORMAT);
    let frames = lm["frames"].as_array().unwrap();
    assert_eq!(frames.len(), demo.frames);
    let (mut open, mut closed) = (0, 0);
    for f in frames {
        let p3: Vec<[f64; 3]> = serde_json::from_value(f["landmarks_3d"].clone()).unwrap();
        assert_eq!(p3.len(), LANDMARKS.len());
        let pinch = f["pinch_m"].as_f64().unwrap();
        if pinch < 0.07 {
            closed += 1
        } else {
            open += 1
        }
        for (view, cam) in calibration.cameras.iter().enumerate() {
            let p2: Vec<[f64; 2]> =
                serde_json::from_value(f["landmarks_2d"][view].clone()).unwrap();
            let vis: Vec<bool> = serde_json::from_value(f["visible"][view].clone()).unwrap();
            assert_eq!((p2.len(), vis.len()), (9, 9));
            for i in 0..9 {
                if vis[i] {
                    assert!(
                        (0.0..=639.0).contains(&p2[i][0]) && (0.0..=479.0).contains(&p2[i][1]),
                        "{:?}",
                        p2[i]
                    );
                    let px = cam.project(&p3[i].into()).unwrap();
                    assert!((px.x - p2[i][0]).abs() < 1e-6 && (px.y - p2[i][1]).abs() < 1e-6);
                }
            }
            assert!(
                vis.iter().filter(|v| **v).count() >= 5,
                "the hand is mostly in view"
            );
        }
    }
    assert!(
        open > 5 && closed > 5,
        "{task:?}: the hand opens and pinches ({open} open, {closed} closed frames)"
    );

    for cam in &calibration.cameras {
        let n = frames_of(&demo.dir.join(format!("{}.avi", cam.name)));
        assert_eq!(n, demo.frames, "{}: every frame replays", cam.name);
    }

    let reference = out.join(task.name()).join("reference");
    let ann = read_json(&reference.join("annotation.json"));
    assert_eq!(ann["format"], ANNOTATION_FORMAT);
    let names = ann["point_names"].as_array().unwrap();
    assert_eq!(names.len(), task.object_points().len());
    for view in ann["views"].as_array().unwrap() {
        let image = reference.join(view["image"].as_str().unwrap());
        let img = opencv::imgcodecs::imread_def(&image).unwrap();
        assert_eq!((img.cols(), img.rows()), (640, 480));
        let pts: Vec<[f64; 2]> = serde_json::from_value(view["points"].clone()).unwrap();
        assert_eq!(pts.len(), names.len());
        assert!(
            pts.iter()
                .all(|p| (0.0..640.0).contains(&p[0]) && (0.0..480.0).contains(&p[1])),
            "{pts:?}"
        );
    }
}

#[test]
fn demos_of_all_three_tasks_replay_and_validate() {
    let out = std::env::temp_dir().join(format!("pp-sim-demos-{}", std::process::id()));
    check_task(&out, Task::CloseDrawer, Codec::Mjpg);
    check_task(&out, Task::BreadOnPlate, Codec::Ffv1);
    check_task(&out, Task::BottleUpright, Codec::Mjpg);
    std::fs::remove_dir_all(&out).ok();
}
