//! The correspondence model's pipeline, end to end and small: `pp-sim correspondence` renders
//! drawn instances with their ground truth, `correspondence.train` trains a few steps (with a
//! checkpoint and a resume), then a second stage from its weights with narrower targets, as
//! the shipped model was made; `correspondence.export` writes the ONNX model, its card (both
//! stages' commands) and its parity fixture; ONNX Runtime gives PyTorch's features of the fixture, and the tracker's
//! `onnx_features` backend takes the model and places a view's points on that view again.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::bin;
use opencv::core::Mat;
use opencv::prelude::*;
use pp_runtime::onnx::{BoundRun, ExecutionProvider, OnnxModel};
use pp_tracker::onnx_features::{OnnxCorrespondence, OnnxFeatureParams};
use pp_tracker::tracking::{Correspondence, Support};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn python(args: &[&str]) -> String {
    let o = Command::new("/usr/bin/python3")
        .args(args)
        .current_dir(repo())
        .output()
        .expect("Debian's python3 (scripts/setup.sh installs python3-torch)");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(o.status.success(), "python3 {args:?}:\n{text}");
    text
}

#[test]
fn views_train_export_and_run_under_the_trackers_backend() {
    let dir = std::env::temp_dir().join(format!("pp-corr-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let (views, run, model) = (dir.join("views"), dir.join("run"), dir.join("model"));
    let fine = dir.join("fine");
    let o = Command::new(bin("pp-sim"))
        .args([
            "correspondence",
            "--task",
            "bread-on-plate",
            "--from",
            "0",
            "--count",
            "5",
            "--out",
        ])
        .arg(&views)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = |p: &Path| p.display().to_string();
    let train = |steps: &str, resume: bool| {
        let mut args = vec![
            "-m".to_owned(),
            "correspondence.train".into(),
            "--views".into(),
            s(&views),
            "--out".into(),
            s(&run),
            "--steps".into(),
            steps.into(),
            "--validate-every".into(),
            "4".into(),
            "--checkpoint-every".into(),
            "4".into(),
        ];
        if resume {
            args.push("--resume".into());
        }
        python(&args.iter().map(String::as_str).collect::<Vec<_>>())
    };
    train("4", false);
    let resumed = train("8", true);
    assert!(resumed.contains("resumed at step 4"), "{resumed}");
    let log = std::fs::read_to_string(run.join("train_log.csv")).unwrap();
    assert_eq!(
        log.lines().count(),
        3,
        "a header and two validations:\n{log}"
    );

    python(&[
        "-m",
        "correspondence.train",
        "--views",
        &s(&views),
        "--out",
        &s(&fine),
        "--steps",
        "4",
        "--validate-every",
        "4",
        "--sigma",
        "0.06",
        "--sigma-end",
        "0.04",
        "--init",
        &s(&run.join("descriptor.pt")),
    ]);
    python(&[
        "-m",
        "correspondence.export",
        "--run",
        &s(&fine),
        "--views",
        &s(&views),
        "--out",
        &s(&model),
    ]);
    let onnx = model.join("correspondence.onnx");
    let card: serde_json::Value =
        serde_json::from_slice(&std::fs::read(model.join("correspondence.card.json")).unwrap())
            .unwrap();
    assert_eq!(card["steps"], 4);
    assert_eq!(card["stride"], 4);
    let stages = card["commands"].as_array().unwrap();
    assert_eq!(stages.len(), 2, "{stages:?}");
    assert_eq!(stages[0]["steps"], 8);
    let second = stages[1]["command"].as_str().unwrap();
    assert!(
        second.contains("--init") && second.contains("--sigma-end 0.04"),
        "{second}"
    );

    // ONNX Runtime gives what PyTorch gave.
    let fixture = pp_geometry::npz::read_npz(
        &std::fs::read(model.join("correspondence.parity.npz")).unwrap(),
    )
    .unwrap();
    let (image, features) = (&fixture["image"], &fixture["features"]);
    let m = OnnxModel::load(
        &onnx,
        1,
        ExecutionProvider::Cpu,
        "features",
        &["image"],
        &["features"],
    )
    .unwrap();
    let mut run_model =
        BoundRun::new(m, ("image", &image.shape), ("features", &features.shape)).unwrap();
    for (d, v) in run_model.input().iter_mut().zip(&image.data) {
        *d = *v as f32;
    }
    let out = run_model.run().unwrap();
    let worst = out
        .iter()
        .zip(&features.data)
        .map(|(a, b)| (f64::from(*a) - b).abs())
        .fold(0.0, f64::max);
    assert!(worst < 1e-4, "ONNX Runtime differs from PyTorch by {worst}");

    // The tracker's backend takes it: a view's own points land where they are.
    let rows = image.shape[2] as i32;
    let grey: Vec<u8> = image.data[..(image.shape[2] * image.shape[3])]
        .iter()
        .map(|v| *v as u8)
        .collect();
    let gray = Mat::new_rows_cols_with_data(rows, image.shape[3] as i32, &grey)
        .unwrap()
        .try_clone()
        .unwrap();
    let points = vec![[60.0f32, 50.0], [150.0, 90.0]];
    let mut c = OnnxCorrespondence::new(
        &OnnxFeatureParams {
            model: onnx,
            min_similarity: 0.5,
            ratio: 1.0,
            threads: 1,
        },
        &[(gray.clone(), points.clone())],
    )
    .unwrap();
    let placed = c
        .transfer(0, &gray, Support::Around, &Mat::default())
        .unwrap();
    for (p, q) in points.iter().zip(&placed) {
        let q = q.unwrap_or_else(|| panic!("{p:?} not placed on its own view"));
        assert!((p[0] - q[0]).hypot(p[1] - q[1]) < 2.0, "{p:?} -> {q:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
