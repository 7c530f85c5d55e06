//! The `file` backend on real recordings written with OpenCV: frames advance, a repeated frame
//! is flagged FROZEN, the end is DROPPED (or loops), and a recording that cannot be played is
//! refused with its name; the service exits 2 naming the key.

use std::path::{Path, PathBuf};
use std::process::Command;

use opencv::core::{Mat, Scalar, Size};
use opencv::prelude::*;
use opencv::{imgproc, videoio};
use pp_camera::CameraBackend;
use pp_camera::file::FileCamera;
use shared_types::method::IMAGE_BYTES;
use shared_types::view_flags;

fn dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pp-camera-file-{}-{tag}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A 640x480 MJPG recording whose frame k shows a square at x = 40 k; `repeat` repeats frame 2.
fn record(path: &Path, frames: usize, repeat: bool, size: (i32, i32)) {
    let fourcc = videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    let mut w =
        videoio::VideoWriter::new(path, fourcc, 30.0, Size::new(size.0, size.1), true).unwrap();
    assert!(w.is_opened().unwrap());
    let mut k = 0;
    for i in 0..frames {
        let mut img = Mat::new_rows_cols_with_default(
            size.1,
            size.0,
            opencv::core::CV_8UC3,
            Scalar::new(30.0, 60.0, 90.0, 0.0),
        )
        .unwrap();
        let x = 40 * k;
        imgproc::rectangle_def(
            &mut img,
            opencv::core::Rect::new(x, 100, 60, 60),
            Scalar::new(250.0, 250.0, 250.0, 0.0),
        )
        .unwrap();
        w.write(&img).unwrap();
        if !(repeat && i == 2) {
            k += 1;
        }
    }
    w.release().unwrap();
}

#[test]
fn frames_advance_a_repeat_is_frozen_and_the_end_is_dropped_or_loops() {
    let d = dir("play");
    let (a, b) = (d.join("left.avi"), d.join("right.avi"));
    record(&a, 5, true, (640, 480));
    record(&b, 5, false, (640, 480));
    let paths = [
        a.to_string_lossy().into_owned(),
        b.to_string_lossy().into_owned(),
    ];
    let mut cam = FileCamera::open(&paths, false).unwrap();
    let mut img = vec![0u8; IMAGE_BYTES];
    let mut prev = vec![0u8; IMAGE_BYTES];
    let mut flags = Vec::new();
    for k in 0..5 {
        let shot = cam.capture(0, &mut img).unwrap();
        flags.push(shot.flags);
        if k > 0 && shot.flags == 0 {
            assert_ne!(img, prev, "frame {k} shows the next image");
        }
        prev.copy_from_slice(&img);
    }
    assert_eq!(
        flags,
        vec![0, 0, 0, view_flags::FROZEN, 0],
        "the repeated frame is flagged"
    );
    let end = cam.capture(0, &mut img).unwrap();
    assert_eq!(end.flags, view_flags::DROPPED);
    assert_eq!(img, prev, "the last image repeats at the end");
    assert_eq!(cam.delivered(0), 5);

    let mut looping = FileCamera::open(&paths, true).unwrap();
    let mut first = vec![0u8; IMAGE_BYTES];
    looping.capture(1, &mut first).unwrap();
    for _ in 0..4 {
        looping.capture(1, &mut img).unwrap();
    }
    let again = looping.capture(1, &mut img).unwrap();
    assert_eq!(again.flags, 0, "a looping recording starts again");
    assert_eq!(img, first);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn a_missing_or_wrongly_sized_recording_is_named() {
    let d = dir("bad");
    let small = d.join("small.avi");
    record(&small, 3, false, (320, 240));
    let good = d.join("good.avi");
    record(&good, 3, false, (640, 480));
    let missing = d.join("missing.avi").to_string_lossy().into_owned();
    let err = FileCamera::open(
        &[missing.clone(), good.to_string_lossy().into_owned()],
        false,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(
        err.contains("missing.avi") && err.contains("cannot open"),
        "{err}"
    );
    let err = FileCamera::open(
        &[
            good.to_string_lossy().into_owned(),
            small.to_string_lossy().into_owned(),
        ],
        false,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(err.contains("small.avi: frames are 320x240"), "{err}");

    // The service: exit 2 with the file and the key.
    let config = d.join("deploy.toml");
    std::fs::write(&config, format!("[deployment]\nname = \"fileerr{}\"\n[camera]\nbackend = \"file\"\n[camera.file]\npaths = [\"{missing}\", \"{}\"]\n", std::process::id(), good.display())).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_pp-camera"))
        .arg("--config")
        .arg(&config)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("deploy.toml: key `camera.file.paths[0]`")
            && stderr.contains("missing.avi"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&d).ok();
}
