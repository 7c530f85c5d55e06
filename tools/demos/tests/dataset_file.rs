//! The dataset file as its users read it: numpy (`np.load`, no custom code) sees the
//! documented arrays with their shapes and values; `pp-demos inspect` prints the summary and
//! draws one PNG per demo.

mod common;

use std::process::Command;

use opencv::prelude::*;

use pp_demos::dataset::Dataset;
use pp_sim::tasks::Task;

#[test]
fn numpy_reads_the_dataset_and_inspect_draws_each_demo() {
    let root = common::scratch("file");
    let task_dir = common::sim_demos(&root, Task::CloseDrawer, 1, 300);
    let out = root.join("close_drawer.npz");
    let o = common::pp_demos(&[&"process", &task_dir, &"--out", &out]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let d = Dataset::load(&out).unwrap();

    // Debian's python3 with its numpy (scripts/setup.sh).
    let script = r#"
import json, sys, numpy as np
d = np.load(sys.argv[1])
meta = json.loads(str(d["meta"]))
f, n = d["robot_points"].shape[0], len(meta["point_names"])
assert d["robot_points"].shape == (f, 9, 3) and d["robot_points"].dtype == np.float32
assert d["object_points"].shape == (f, n, 3)
assert d["gripper"].shape == (f,) and set(np.unique(d["gripper"])) <= {-1.0, 1.0}
assert d["valid"].dtype == np.bool_ and d["object_valid"].shape == (f, n)
assert d["episode_ends"][-1] == f
pts = np.concatenate([d["robot_points"].reshape(-1, 3), d["object_points"].reshape(-1, 3)])
assert np.allclose(pts.min(0), d["norm_min"]) and np.allclose(pts.max(0), d["norm_max"])
print(meta["task"], f, n, float(d["robot_points"][5, 0, 2]), str(d["source_demo"][0]))
"#;
    let py = Command::new("/usr/bin/python3")
        .arg("-c")
        .arg(script)
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let said = String::from_utf8_lossy(&py.stdout);
    let fields: Vec<&str> = said.split_whitespace().collect();
    assert_eq!(fields[0], "close_drawer");
    assert_eq!(fields[1].parse::<usize>().unwrap(), d.frames());
    assert_eq!(fields[2], "6");
    assert_eq!(
        fields[3].parse::<f32>().unwrap(),
        d.robot_points[5][0][2],
        "numpy reads the values Rust wrote"
    );
    assert_eq!(fields[4], task_dir.join("demo_000").display().to_string());

    let plots = root.join("plots");
    let o = common::pp_demos(&[&"inspect", &out, &"--plots", &plots]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("task close_drawer, 1 demos"), "{text}");
    assert!(text.contains("demo_000"), "{text}");
    let png = opencv::imgcodecs::imread_def(plots.join("demo_000.png")).unwrap();
    assert_eq!((png.cols(), png.rows()), (960, 690));
    std::fs::remove_dir_all(&root).ok();
}
