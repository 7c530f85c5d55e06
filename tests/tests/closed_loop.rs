//! The method's job, done by the whole service set: camera `sim` -> tracker -> policy `onnx`
//! (the shipped model of the task) -> controller -> bridge `sim` -> pp-sim, three episodes per
//! task from held-out positions (evaluation seeds 11000-11002, never a demo's nor tuned on),
//! the services started once for the three; at least two must succeed per task. The 30-episode
//! tables: `scripts/eval.py`, docs/eval/.

use std::path::Path;
use std::process::Command;

fn evaluate(task: &str) -> serde_json::Value {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let release = root.join("target/release/pointpolicy");
    assert!(
        release.exists(),
        "the closed loop runs the release build: scripts/test.sh builds it (cargo build --release --workspace --bins)"
    );
    let out = format!("target/test-eval/{task}");
    let o = Command::new("python3")
        .current_dir(&root)
        .arg("scripts/eval.py")
        .args([
            "--tasks",
            task,
            "--rows",
            "held_out",
            "--episodes",
            "3",
            "--out",
            &out,
        ])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "eval: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&std::fs::read(root.join(&out).join("eval.json")).unwrap()).unwrap()
}

fn check(task: &str) {
    let report = evaluate(task);
    let row = &report["rows"][0];
    assert_eq!(row["episodes"], 3);
    let successes = row["successes"].as_u64().unwrap();
    assert!(
        successes >= 2,
        "{task}: {successes} of 3 held-out episodes succeeded (failed seeds {}; pictures in target/test-eval/{task}/failures)",
        row["failed_seeds"]
    );
}

#[test]
fn the_trained_policy_closes_the_drawer_from_held_out_positions() {
    check("close_drawer");
}

#[test]
fn the_trained_policy_puts_the_bread_on_the_plate_from_held_out_positions() {
    check("bread_on_plate");
}

#[test]
fn the_trained_policy_stands_the_bottle_up_from_held_out_positions() {
    check("bottle_upright");
}
