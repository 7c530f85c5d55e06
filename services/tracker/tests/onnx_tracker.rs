//! The ONNX point tracker (CoTracker3 online's signature) against the small model of that
//! signature the project generates (`scripts/models/make_test_point_tracker.py`: it keeps each
//! point where it is asked): the window slides, the points come back where they were queried,
//! a reseed moves a query, and a file that is not such a model is refused naming it.

use std::path::PathBuf;

use opencv::core::{CV_8UC1, Mat, Scalar};
use pp_tracker::onnx_tracker::{OnnxTracker, OnnxTrackerParams, WINDOW};
use pp_tracker::tracking::{PointTracker, TrackedPoint, VisionError};

fn model() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/test_point_tracker.onnx")
}

fn params(model: PathBuf) -> OnnxTrackerParams {
    OnnxTrackerParams {
        model,
        visible_above: 0.5,
        threads: 1,
    }
}

fn frame(k: i32) -> Mat {
    let mut m = Mat::new_rows_cols_with_default(120, 160, CV_8UC1, Scalar::all(0.0)).unwrap();
    opencv::core::randu(
        &mut m,
        &Scalar::all(0.0),
        &Scalar::all(255.0 - f64::from(k)),
    )
    .unwrap();
    m
}

#[test]
fn the_window_slides_and_the_points_come_back_where_they_were_queried() {
    let mut t = OnnxTracker::new(&params(model())).unwrap();
    let start = [
        TrackedPoint {
            x: 10.0,
            y: 20.0,
            visible: true,
        },
        TrackedPoint {
            x: 80.5,
            y: 60.25,
            visible: true,
        },
        TrackedPoint {
            x: 150.0,
            y: 110.0,
            visible: true,
        },
    ];
    t.start(&frame(0), &start).unwrap();
    // More frames than the window: it fills, then slides.
    for k in 1..(2 * WINDOW as i32 + 3) {
        let out = t.track(&frame(k), 0).unwrap();
        assert_eq!(out.len(), 3);
        for (o, s) in out.iter().zip(&start) {
            assert!(
                (o.x - s.x).abs() < 1e-4 && (o.y - s.y).abs() < 1e-4,
                "frame {k}: {o:?}"
            );
            assert!(o.visible, "frame {k}: the model says every point visible");
        }
    }
    t.reseed(1, 33.0, 44.0);
    let out = t.track(&frame(50), 0).unwrap();
    assert_eq!(
        (out[1].x, out[1].y),
        (33.0, 44.0),
        "a reseed moves the query"
    );
    assert_eq!((out[0].x, out[0].y), (10.0, 20.0));
}

#[test]
fn a_point_outside_the_image_is_not_visible() {
    let mut t = OnnxTracker::new(&params(model())).unwrap();
    t.start(
        &frame(0),
        &[TrackedPoint {
            x: 5.0,
            y: 5.0,
            visible: true,
        }],
    )
    .unwrap();
    t.reseed(0, -3.0, 5.0);
    assert!(!t.track(&frame(1), 0).unwrap()[0].visible);
}

#[test]
fn a_file_that_is_not_such_a_model_is_refused_naming_it() {
    let missing = PathBuf::from("/nonexistent/cotracker.onnx");
    let e = OnnxTracker::new(&params(missing))
        .err()
        .expect("missing file");
    assert!(e.to_string().contains("/nonexistent/cotracker.onnx"), "{e}");

    let junk = std::env::temp_dir().join(format!("pp-junk-{}.onnx", std::process::id()));
    std::fs::write(&junk, b"not a model").unwrap();
    let e = OnnxTracker::new(&params(junk.clone()))
        .err()
        .expect("junk file");
    assert!(matches!(e, VisionError::Onnx(_)));
    assert!(e.to_string().contains(&junk.display().to_string()), "{e}");
    std::fs::remove_file(&junk).unwrap();
}

#[test]
fn tracking_before_start_is_an_error() {
    let mut t = OnnxTracker::new(&params(model())).unwrap();
    assert!(matches!(
        t.track(&frame(0), 0),
        Err(VisionError::NotStarted)
    ));
}
