//! Bad input, as a user hands it to `pp-demos process`: each is one line on stderr naming the
//! file and what is wrong, exit status 2, and nothing written (a dataset already at `--out`
//! is left as it was). A good synthetic demo (a still scene, a still hand) is the control.

mod common;

use std::path::{Path, PathBuf};

use pp_sim::tasks::Task;

/// A task directory with one good synthetic demo of 100 frames.
fn good_task(name: &str) -> (PathBuf, PathBuf) {
    let root = common::scratch(name);
    let task_dir = common::sim_demos(&root, Task::BreadOnPlate, 0, 7);
    common::synthetic_demo(&task_dir, "demo_000", [100, 100], 100);
    (root, task_dir)
}

/// Runs `process` on `task_dir` with `extra` arguments; the failure must be exit 2 with one
/// line naming `names` and saying `says`, and the dataset already at `--out` must be intact.
fn refused(task_dir: &Path, extra: &[&str], names: &Path, says: &str) {
    let out = task_dir.parent().unwrap().join("dataset.npz");
    std::fs::write(&out, b"an earlier dataset").unwrap();
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&"process", &task_dir, &"--out", &out];
    for e in extra {
        args.push(e);
    }
    let o = common::pp_demos(&args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    let lines: Vec<&str> = err
        .lines()
        .filter(|l| !l.starts_with("pp-demos: "))
        .collect();
    assert_eq!(lines.len(), 1, "one line: {err}");
    assert!(
        lines[0].contains(&names.display().to_string()),
        "names {}: {err}",
        names.display()
    );
    assert!(lines[0].contains(says), "says {says:?}: {err}");
    assert_eq!(
        std::fs::read(&out).unwrap(),
        b"an earlier dataset",
        "nothing overwritten"
    );
    let leftovers: Vec<_> = std::fs::read_dir(out.parent().unwrap())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(
        leftovers.is_empty(),
        "no temporary file left: {leftovers:?}"
    );
}

#[test]
fn a_good_synthetic_demo_is_processed_and_a_failed_one_skipped() {
    let (root, task_dir) = good_task("good");
    // A demonstration recorded as failed (the reference's naming) is not learnt from.
    let failed = task_dir.join("demo_001_fail");
    std::fs::create_dir_all(&failed).unwrap();
    std::fs::write(failed.join("cam_left.avi"), b"not a video").unwrap();
    let out = root.join("dataset.npz");
    let o = common::pp_demos(&[&"process", &task_dir, &"--out", &out]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let d = pp_demos::dataset::Dataset::load(&out).unwrap();
    assert_eq!(d.frames(), 34, "100 frames, every 3rd");
    assert_eq!(d.meta.demos.len(), 1, "the failed demonstration is skipped");
    assert!(
        d.valid.iter().all(|&v| v),
        "a still scene is tracked throughout"
    );
    std::fs::remove_dir_all(&root).ok();
}

#[test]
fn a_missing_video_is_named() {
    let (root, task_dir) = good_task("missing");
    let video = task_dir.join("demo_000/cam_right.avi");
    std::fs::remove_file(&video).unwrap();
    refused(&task_dir, &[], &video, "missing");
    std::fs::remove_dir_all(&root).ok();
}

#[test]
fn an_unreadable_video_is_named() {
    let (root, task_dir) = good_task("unreadable");
    let video = task_dir.join("demo_000/cam_left.avi");
    std::fs::write(&video, b"not a video at all").unwrap();
    refused(&task_dir, &[], &video, "cannot be read as a video");
    std::fs::remove_dir_all(&root).ok();
}

#[test]
fn views_of_different_lengths_are_refused() {
    let (root, task_dir) = good_task("lengths");
    common::synthetic_demo(&task_dir, "demo_000", [100, 95], 100);
    refused(
        &task_dir,
        &[],
        &task_dir.join("demo_000/cam_right.avi"),
        "95 frames",
    );
    std::fs::remove_dir_all(&root).ok();
}

#[test]
fn a_calibration_of_another_camera_set_is_refused() {
    let (root, task_dir) = good_task("cameras");
    let cal = root.join("calibration.json");
    let text = std::fs::read_to_string(&cal)
        .unwrap()
        .replace("cam_right", "cam_top");
    std::fs::write(&cal, text).unwrap();
    refused(
        &task_dir,
        &[],
        &task_dir.join("reference/annotation.json"),
        "\"cam_right\" is not in the calibration",
    );
    std::fs::remove_dir_all(&root).ok();
}

#[test]
fn an_annotation_of_another_task_is_refused() {
    let (root, task_dir) = good_task("task");
    refused(
        &task_dir,
        &["--task", "close_drawer"],
        &task_dir.join("reference/annotation.json"),
        "field `task`",
    );
    std::fs::remove_dir_all(&root).ok();
}

#[test]
fn landmarks_of_another_task_are_refused() {
    let (root, task_dir) = good_task("landmarks");
    let lm = task_dir.join("demo_000/landmarks.json");
    let text = std::fs::read_to_string(&lm)
        .unwrap()
        .replace("bread_on_plate", "close_drawer");
    std::fs::write(&lm, text).unwrap();
    refused(&task_dir, &[], &lm, "field `task`");
    std::fs::remove_dir_all(&root).ok();
}

#[test]
fn landmarks_of_another_length_are_refused() {
    let (root, task_dir) = good_task("landmark-frames");
    common::synthetic_demo(&task_dir, "demo_000", [100, 100], 90);
    refused(
        &task_dir,
        &[],
        &task_dir.join("demo_000/landmarks.json"),
        "90 frames, but the videos have 100",
    );
    std::fs::remove_dir_all(&root).ok();
}

#[test]
fn a_demo_shorter_than_history_and_chunk_is_refused() {
    let (root, task_dir) = good_task("short");
    // 85 frames at 20 Hz, every 3rd: 29 control steps; a history and a chunk are 30.
    common::synthetic_demo(&task_dir, "demo_001", [85, 85], 85);
    refused(
        &task_dir,
        &[],
        &task_dir.join("demo_001"),
        "too short: 85 frames make 29 control steps",
    );
    std::fs::remove_dir_all(&root).ok();
}
