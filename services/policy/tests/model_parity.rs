//! A model trained here by the training code (a tiny one, 200 steps) and every shipped model
//! run in the service as in PyTorch: the service builds the tokens training built from the same
//! frames, and ONNX Runtime through its allocation-free path gives PyTorch's chunks to 1e-5,
//! and ONNX Runtime's Python package's.

mod common;

use std::process::Command;

use pp_geometry::npz::read_npz;

#[test]
fn a_model_trained_here_gives_pytorchs_and_onnx_runtime_pythons_chunks() {
    let out = common::scratch("tiny");
    let model = common::train_tiny("datasets/close_drawer.npz", &out);
    for file in ["onnx", "stats.json", "card.json", "parity.npz"] {
        assert!(model.with_extension(file).is_file(), "{file} exported");
    }
    assert!(out.join("loss.png").is_file() && out.join("train_log.csv").is_file());
    let card = common::card(&model);
    assert_eq!(card["task"], "close_drawer");
    assert_eq!(card["tokens"], 16);
    assert_eq!(card["training"]["steps"], 200);

    assert_replays(&model, "tiny");

    // ONNX Runtime's own Python package on the same fixture.
    let python = std::env::var("ORT_PYTHON").expect("ORT_PYTHON (scripts/env.sh)");
    let ort_out = out.join("ort.npz");
    let o = Command::new(python)
        .arg(common::repo().join("training/ort_check.py"))
        .arg(&model)
        .arg(model.with_extension("parity.npz"))
        .arg(&ort_out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let theirs = &read_npz(&std::fs::read(&ort_out).unwrap()).unwrap()["chunk"];
    let torch = &common::fixture(&model)["chunk"];
    let worst = theirs
        .data
        .iter()
        .zip(&torch.data)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        worst < 1e-5,
        "ONNX Runtime's Python against PyTorch: {worst:e}"
    );
    std::fs::remove_dir_all(&out).ok();
}

/// Every task's shipped model (models/<task>/<task>.onnx) loads in the service as configured
/// (card, statistics and shapes checked) and gives its fixture's PyTorch chunks to 1e-5.
#[test]
fn every_shipped_model_loads_and_gives_its_pytorch_chunks() {
    for task in ["close_drawer", "bread_on_plate", "bottle_upright"] {
        let model = common::repo().join(format!("models/{task}/{task}.onnx"));
        assert!(model.is_file(), "{} is shipped", model.display());
        let card = common::card(&model);
        assert_eq!(card["task"], task);
        common::load(&model);
        assert_replays(&model, task);
    }
}

/// The service's tokens of the fixture's frames are training's, and ONNX Runtime in the
/// service gives PyTorch's chunks.
fn assert_replays(model: &std::path::Path, what: &str) {
    let (chunk, tokens) = common::replay(model);
    assert!(
        tokens < 1e-6,
        "{what}: the service's tokens are training's: {tokens:e}"
    );
    assert!(
        chunk < 1e-5,
        "{what}: ONNX Runtime in the service against PyTorch: {chunk:e}"
    );
}
