//! A checkpoint of the reference implementation (its `snapshot.pt` key layout: `actor._policy
//! .transformer.h.{i}...`, `actor._action_head.net.{0,2,4}...`, `point_projector.0...`, a
//! 20-entry position table), exported for the runtime: the service runs it as the network the
//! snapshot was made from computes. No reference checkpoint is published; the test makes one
//! in that layout with random weights.

mod common;

use std::process::Command;

use pp_geometry::npz::read_npz;
use pp_runtime::onnx::{BoundRun, ExecutionProvider, OnnxModel};

#[test]
fn a_reference_snapshot_exports_to_a_model_the_service_runs_as_pytorch_does() {
    let dir = common::scratch("reference");
    let python = common::torch_python();
    // The close drawer dataset: 6 object points, 16 tokens (the position table has 20).
    let made = Command::new(&python)
        .arg(common::repo().join("training/make_reference_snapshot.py"))
        .arg(&dir)
        .arg("16")
        .output()
        .unwrap();
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let out = dir.join("model");
    let export = Command::new(&python)
        .arg(common::repo().join("training/export.py"))
        .arg("--reference-snapshot")
        .arg(dir.join("snapshot.pt"))
        .arg("--dataset")
        .arg(common::repo().join("datasets/close_drawer.npz"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        export.status.success(),
        "{}",
        String::from_utf8_lossy(&export.stderr)
    );
    let model = out.join("reference_close_drawer.onnx");
    let card = common::card(&model);
    assert_eq!(card["network"]["block_size"], 20);
    assert_eq!(card["network"]["dim"], 256);
    assert_eq!(card["network"]["layers"], 4);

    // The service's backend loads it (card, statistics and shapes agree) ...
    common::load(&model);
    // ... and ONNX Runtime gives the snapshot's network's chunks.
    let expected = read_npz(&std::fs::read(dir.join("expected.npz")).unwrap()).unwrap();
    let (tokens, chunk) = (&expected["tokens"], &expected["chunk"]);
    let t = tokens.shape[1];
    let onnx = OnnxModel::load(
        &model,
        1,
        ExecutionProvider::Cpu,
        "test",
        &["tokens"],
        &["chunk"],
    )
    .unwrap();
    let mut run = BoundRun::new(onnx, ("tokens", &[1, t, 30]), ("chunk", &[1, t, 60])).unwrap();
    let mut worst = 0.0f64;
    for i in 0..tokens.shape[0] {
        for (d, s) in run
            .input()
            .iter_mut()
            .zip(&tokens.data[i * t * 30..(i + 1) * t * 30])
        {
            *d = *s as f32;
        }
        let out = run.run().unwrap();
        for (a, b) in out.iter().zip(&chunk.data[i * t * 60..(i + 1) * t * 60]) {
            worst = worst.max((f64::from(*a) - b).abs());
        }
    }
    assert!(
        worst < 1e-5,
        "exported reference against its network: {worst:e}"
    );
    // And the parity replay of the exported files holds too.
    let (chunk_err, token_err) = common::replay(&model);
    assert!(
        chunk_err < 1e-5 && token_err < 1e-6,
        "{chunk_err:e} {token_err:e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
