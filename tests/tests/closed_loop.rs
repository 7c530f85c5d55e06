//! The method's job, done by the whole service set: camera `sim` -> tracker -> policy `onnx`
//! (the shipped model of the task) -> controller -> bridge `sim` -> pp-sim, three episodes per
//! task from held-out positions (evaluation seeds 11000-11002, never a demo's nor tuned on),
//! and three on instances no model was trained on, the tracker given only the training
//! instance's annotation and the learned correspondence model (the `unseen` row: seeds
//! 14000-14002, instances drawn from 1 010 000-1 010 002); the services started once for the
//! three; at least two must succeed per task and row. The 30-episode tables:
//! `scripts/eval.py`, docs/eval/.

use std::path::Path;
use std::process::Command;

fn evaluate(task: &str, row: &str) -> serde_json::Value {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let release = root.join("target/release/pointpolicy");
    assert!(
        release.exists(),
        "the closed loop runs the release build: scripts/test.sh builds it (cargo build --release --workspace --bins)"
    );
    let out = format!("target/test-eval/{task}_{row}");
    let o = Command::new("python3")
        .current_dir(&root)
        .arg("scripts/eval.py")
        .args([
            "--tasks",
            task,
            "--rows",
            row,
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

fn check(task: &str, row: &str) {
    let report = evaluate(task, row);
    let row = &report["rows"][0];
    assert_eq!(row["episodes"], 3);
    let successes = row["successes"].as_u64().unwrap();
    assert!(
        successes >= 2,
        "{task}: {successes} of 3 {row} episodes succeeded (failed seeds {}; pictures in target/test-eval/{task}_{row}/failures)",
        row["failed_seeds"]
    );
}

#[test]
fn the_trained_policy_closes_the_drawer_from_held_out_positions() {
    check("close_drawer", "held_out");
}

#[test]
fn the_trained_policy_puts_the_bread_on_the_plate_from_held_out_positions() {
    check("bread_on_plate", "held_out");
}

#[test]
fn the_trained_policy_stands_the_bottle_up_from_held_out_positions() {
    check("bottle_upright", "held_out");
}

#[test]
fn one_annotation_closes_a_drawer_never_seen() {
    check("close_drawer", "unseen");
}

#[test]
fn one_annotation_puts_bread_never_seen_on_a_plate_never_seen() {
    check("bread_on_plate", "unseen");
}

#[test]
fn one_annotation_stands_up_a_bottle_never_seen() {
    check("bottle_upright", "unseen");
}
