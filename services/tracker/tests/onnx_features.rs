//! Correspondence by learned dense features (the DIFT-like backend) against the small model of
//! that signature the project generates (`scripts/models/make_test_features.py`: a fixed random
//! convolution, which describes each pixel by its neighbourhood's texture): the annotated points of a
//! textured reference land on a shifted copy of it, and a file that is not such a model is
//! refused naming it.

use std::path::PathBuf;

use opencv::core::{BORDER_REFLECT, CV_8UC1, Mat, Scalar, Size};
use opencv::imgproc;
use opencv::prelude::*;
use pp_tracker::onnx_features::{OnnxCorrespondence, OnnxFeatureParams};
use pp_tracker::tracking::{Correspondence, Support};

fn params(model: PathBuf) -> OnnxFeatureParams {
    OnnxFeatureParams {
        model,
        min_similarity: 0.6,
        ratio: 0.8,
        threads: 1,
    }
}

fn model() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/test_features.onnx")
}

/// A smooth random texture, 160x120.
fn texture() -> Mat {
    let mut noise = Mat::new_rows_cols_with_default(120, 160, CV_8UC1, Scalar::all(0.0)).unwrap();
    opencv::core::randu(&mut noise, &Scalar::all(0.0), &Scalar::all(255.0)).unwrap();
    let mut smooth = Mat::default();
    imgproc::gaussian_blur_def(&noise, &mut smooth, Size::new(5, 5), 1.5).unwrap();
    smooth
}

/// `m` moved by (dx, dy) pixels (the border reflected).
fn shifted(m: &Mat, dx: f64, dy: f64) -> Mat {
    let t = Mat::from_slice_2d(&[[1.0, 0.0, dx], [0.0, 1.0, dy]]).unwrap();
    let mut out = Mat::default();
    imgproc::warp_affine(
        m,
        &mut out,
        &t,
        m.size().unwrap(),
        imgproc::INTER_LINEAR,
        BORDER_REFLECT,
        Scalar::all(0.0),
    )
    .unwrap();
    out
}

#[test]
fn the_points_of_a_texture_land_on_its_shifted_copy() {
    let reference = texture();
    let points = vec![[40.0f32, 30.0], [100.0, 60.0], [120.5, 90.25]];
    let mut c =
        OnnxCorrespondence::new(&params(model()), &[(reference.clone(), points.clone())]).unwrap();
    for (dx, dy) in [(7.0, -4.0), (-12.0, 9.0)] {
        let moved = shifted(&reference, dx, dy);
        let placed = c
            .transfer(0, &moved, Support::Around, &Mat::default())
            .unwrap();
        for (p, q) in points.iter().zip(&placed) {
            let q = q.expect("placed");
            let err =
                ((q[0] - p[0] - dx as f32).powi(2) + (q[1] - p[1] - dy as f32).powi(2)).sqrt();
            assert!(err < 0.5, "({dx}, {dy}): {p:?} -> {q:?}, {err} px off");
        }
    }
}

#[test]
fn a_point_on_something_else_is_not_placed() {
    let reference = texture();
    let mut c =
        OnnxCorrespondence::new(&params(model()), &[(reference, vec![[80.0, 60.0]])]).unwrap();
    // Another texture altogether (finer, another draw): nothing is similar enough.
    let mut other = Mat::new_rows_cols_with_default(120, 160, CV_8UC1, Scalar::all(0.0)).unwrap();
    opencv::core::randn(&mut other, &Scalar::all(128.0), &Scalar::all(40.0)).unwrap();
    let placed = c
        .transfer(0, &other, Support::Around, &Mat::default())
        .unwrap();
    assert!(placed[0].is_none(), "{placed:?}");
}

#[test]
fn a_file_that_is_not_such_a_model_is_refused_naming_it() {
    // The point tracker's model has other inputs and outputs.
    let tracker_model =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/test_point_tracker.onnx");
    let e = OnnxCorrespondence::new(&params(tracker_model.clone()), &[(texture(), vec![])])
        .err()
        .expect("a model of another signature");
    let msg = e.to_string();
    assert!(
        msg.contains(&tracker_model.display().to_string()) && msg.contains("\"image\""),
        "{msg}"
    );
}

/// The shipped correspondence model (`models/correspondence`, made by `correspondence/`):
/// ONNX Runtime gives the features PyTorch gave on its parity fixture, its card pins the file,
/// and every cell's vector is a unit one.
#[test]
fn the_shipped_correspondence_model_gives_pytorchs_features() {
    use pp_runtime::onnx::{BoundRun, ExecutionProvider, OnnxModel};
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/correspondence");
    let onnx = dir.join("correspondence.onnx");
    let card: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("correspondence.card.json")).unwrap())
            .unwrap();
    let bytes = std::fs::read(&onnx).unwrap();
    let sha: String = sha2::Digest::finalize(sha2::Digest::chain_update(
        <sha2::Sha256 as sha2::Digest>::new(),
        &bytes,
    ))
    .iter()
    .map(|b| format!("{b:02x}"))
    .collect();
    assert_eq!(
        card["onnx_sha256"].as_str().unwrap(),
        sha,
        "the card's file"
    );
    let fixture =
        pp_geometry::npz::read_npz(&std::fs::read(dir.join("correspondence.parity.npz")).unwrap())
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
    let mut run = BoundRun::new(m, ("image", &image.shape), ("features", &features.shape)).unwrap();
    for (d, v) in run.input().iter_mut().zip(&image.data) {
        *d = *v as f32;
    }
    let out = run.run().unwrap();
    let worst = out
        .iter()
        .zip(&features.data)
        .map(|(a, b)| (f64::from(*a) - b).abs())
        .fold(0.0, f64::max);
    assert!(worst < 1e-4, "ONNX Runtime differs from PyTorch by {worst}");
    let (c, cells) = (features.shape[1], features.shape[2] * features.shape[3]);
    for cell in 0..cells {
        let norm: f64 = (0..c)
            .map(|k| out[k * cells + cell].powi(2) as f64)
            .sum::<f64>()
            .sqrt();
        assert!((norm - 1.0).abs() < 1e-3, "cell {cell}: norm {norm}");
    }
}
