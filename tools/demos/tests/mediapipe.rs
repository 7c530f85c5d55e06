//! The `mediapipe` backend: the ONNX conversions of MediaPipe's palm detector and hand-landmark
//! model agree with the .tflite models on fixed inputs (to 1e-3, the fixture the conversion
//! script wrote from TensorFlow Lite), and on two real hand photos (Debian's opencv-doc, 640x480)
//! the Rust glue finds MediaPipe's own Python solution's 21 landmarks to 2 px, and its
//! handedness.

use std::path::{Path, PathBuf};

use opencv::imgcodecs;
use opencv::imgproc;
use opencv::prelude::*;
use pp_demos::hands::mediapipe::{Handedness, LANDMARKS, MediaPipeHands};
use pp_geometry::npz::read_npz;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn hands() -> MediaPipeHands {
    MediaPipeHands::load(&repo().join("models/mediapipe")).unwrap()
}

#[test]
fn the_onnx_models_agree_with_the_tflite_models_on_fixed_inputs() {
    let fx = read_npz(&std::fs::read(repo().join("models/mediapipe/parity.npz")).unwrap()).unwrap();
    let mut h = hands();
    let worst = |ours: &[f32], theirs: &[f64]| {
        assert_eq!(ours.len(), theirs.len());
        ours.iter()
            .zip(theirs)
            .map(|(a, b)| (f64::from(*a) - b).abs())
            .fold(0.0, f64::max)
    };
    let input: Vec<f32> = fx["palm_detection_full/input"]
        .data
        .iter()
        .map(|&v| v as f32)
        .collect();
    let (boxes, scores) = h.run_palm(&input).unwrap();
    let (b, s) = (
        worst(&boxes, &fx["palm_detection_full/Identity"].data),
        worst(&scores, &fx["palm_detection_full/Identity_1"].data),
    );
    assert!(
        b < 1e-3 && s < 1e-3,
        "palm detector: boxes {b:e}, scores {s:e}"
    );
    let input: Vec<f32> = fx["hand_landmark_full/input"]
        .data
        .iter()
        .map(|&v| v as f32)
        .collect();
    let out = h.run_landmarks(&input).unwrap();
    for (i, name) in ["Identity", "Identity_1", "Identity_2", "Identity_3"]
        .iter()
        .enumerate()
    {
        let w = worst(&out[i], &fx[&format!("hand_landmark_full/{name}")].data);
        assert!(w < 1e-3, "hand landmarks {name}: {w:e}");
    }
}

#[test]
fn on_two_hand_photos_the_landmarks_are_mediapipes_own_to_2_px() {
    let dir = repo().join("tools/demos/tests/fixtures/hands");
    let expected: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("mediapipe_python.json")).unwrap()).unwrap();
    let mut h = hands();
    for photo in ["handSrc.jpg", "handDst.jpg"] {
        let bgr = imgcodecs::imread_def(dir.join(photo)).unwrap();
        let mut rgb = opencv::core::Mat::default();
        imgproc::cvt_color_def(&bgr, &mut rgb, imgproc::COLOR_BGR2RGB).unwrap();
        let (w, ht) = (rgb.cols() as usize, rgb.rows() as usize);
        let found = h
            .detect(rgb.data_bytes().unwrap(), w, ht)
            .unwrap()
            .unwrap_or_else(|| panic!("{photo}: no hand"));
        let want = &expected[photo];
        let mut worst = 0.0f64;
        for i in 0..LANDMARKS {
            let [x, y] = [
                want["landmarks_px"][i][0].as_f64().unwrap(),
                want["landmarks_px"][i][1].as_f64().unwrap(),
            ];
            let [u, v] = found.landmarks_px[i].map(f64::from);
            worst = worst.max((u - x).hypot(v - y));
        }
        println!(
            "{photo}: worst landmark {worst:.2} px, left score {:.3}",
            found.left_score
        );
        assert!(
            worst <= 2.0,
            "{photo}: a landmark {worst:.2} px from MediaPipe's"
        );
        let label = if found.handedness == Handedness::Right {
            "Right"
        } else {
            "Left"
        };
        assert_eq!(label, want["handedness"], "{photo}");
        // MediaPipe reports the label's own score: 1 - p for "Right".
        let score = want["handedness_score"].as_f64().unwrap();
        assert!(
            (1.0 - f64::from(found.left_score) - score).abs() < 0.1,
            "{photo}: score {score}"
        );
    }
}
