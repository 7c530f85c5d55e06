//! The simulator's demonstrations of all three tasks, processed as a lab's are (the 2D hand
//! landmarks triangulated, the object points tracked from the annotation with the person's
//! hand as occluder), judged against the simulator's ground truth (the same human-to-robot
//! conversion of the true 3D landmarks, the true object-point sites). Two demos per task here
//! (the first two of the shipped datasets); the 25 of each task: `scripts/make_datasets.sh`,
//! table in docs/benchmarks.md.

mod common;

use pp_demos::dataset::{Dataset, DatasetMeta, FORMAT, VERSION};
use pp_demos::hands::recorded::RecordedHands;
use pp_demos::input::DemoSet;
use pp_demos::process::{DEFAULT_SUBSAMPLE, ProcessOptions, StageTimes, process_demo};
use pp_demos::truth::{Accuracy, judge, percentile};
use pp_runtime::config::ConfigFile;
use pp_sim::tasks::Task;
use pp_tracker::config::TrackerConfig;

fn accuracy_of(task: Task) -> Accuracy {
    let root = common::scratch(task.name());
    // The first two demos of the shipped datasets (scripts/make_datasets.sh: seeds 1001-1002).
    let task_dir = common::sim_demos(&root, task, 2, 1000);
    let set = DemoSet::open(&task_dir, None, None, Some(task.name())).unwrap();
    let tracker = ConfigFile::read(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../deploy/config/sim.toml"
    )))
    .unwrap()
    .section::<TrackerConfig>("tracker")
    .unwrap();
    let opts = ProcessOptions {
        subsample: DEFAULT_SUBSAMPLE,
        tracker,
    };
    let mut hands = RecordedHands::new();
    let mut times = StageTimes::default();
    let tracks: Vec<_> = set
        .demos
        .iter()
        .map(|d| process_demo(&set, d, &mut hands, &opts, &mut times).unwrap())
        .collect();
    for t in &tracks {
        assert_eq!(
            t.frames.len(),
            t.raw_frames.div_ceil(3),
            "every 3rd frame is kept"
        );
        assert_eq!(t.frames[1].source_frame, 3);
    }
    let meta = DatasetMeta {
        format: FORMAT.into(),
        version: VERSION,
        task: set.task.clone(),
        point_names: set.annotation.point_names.clone(),
        groups: set.annotation.groups.clone(),
        views: set.view_names().map(str::to_owned).to_vec(),
        demo_fps: 20.0,
        subsample: 3,
        hands: "recorded".into(),
        calibration: String::new(),
        annotation: String::new(),
        command: String::new(),
        demos: Vec::new(),
    };
    let d = Dataset::from_tracks(meta, &tracks, &set.calibration_sha256).unwrap();
    let mut all = Accuracy::default();
    for (_, a) in judge(&d).unwrap() {
        all.merge(&a);
    }
    std::fs::remove_dir_all(&root).ok();
    println!("{:?}: {}", task, all.row());
    all
}

fn check(task: Task) {
    let a = accuracy_of(task);
    let mm = |v: &[f64], p: f64| 1e3 * percentile(v, p);
    assert!(
        mm(&a.robot_point0_m, 0.5) <= 3.0 && mm(&a.robot_point0_m, 0.95) <= 10.0,
        "{task:?}: robot point 0 {}",
        a.row()
    );
    assert!(a.gripper_share() >= 0.98, "{task:?}: gripper {}", a.row());
    assert!(
        mm(&a.object_m, 0.5) <= 5.0 && mm(&a.object_m, 0.95) <= 15.0,
        "{task:?}: object points {}",
        a.row()
    );
    assert!(
        a.valid_share() >= 0.95,
        "{task:?}: valid frames {}",
        a.row()
    );
    assert!(
        a.object_m.len() >= a.frames * 5,
        "{task:?}: the object points are judged"
    );
}

#[test]
fn close_drawer_demos_match_the_simulators_truth() {
    check(Task::CloseDrawer);
}

#[test]
fn bread_on_plate_demos_match_the_simulators_truth() {
    check(Task::BreadOnPlate);
}

#[test]
fn bottle_upright_demos_match_the_simulators_truth() {
    check(Task::BottleUpright);
}
