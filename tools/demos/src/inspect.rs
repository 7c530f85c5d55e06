//! `pp-demos inspect`: a dataset's summary on the terminal, and per demo a PNG of its 3D tracks
//! (x, y and z over time of robot point 0 and of every object point; closed-gripper spans
//! shaded, frames not valid marked) for a person to look at.

use std::fmt::Write as _;
use std::path::Path;

use opencv::core::{CV_8UC3, Mat, Point, Scalar};
use opencv::imgcodecs;
use opencv::imgproc::{self, FONT_HERSHEY_SIMPLEX, LINE_AA};

use crate::DemoError;
use crate::dataset::Dataset;
use crate::process::GRIPPER_CLOSED;

/// The summary `inspect` prints.
pub fn summary(d: &Dataset) -> String {
    let m = &d.meta;
    let mut s = String::new();
    let f = d.frames();
    let pct = |k: usize| 100.0 * k as f64 / f.max(1) as f64;
    let valid = d.valid.iter().filter(|&&v| v).count();
    let hand = d.hand_valid.iter().filter(|&&v| v).count();
    let closed = d
        .gripper
        .iter()
        .filter(|&&g| f64::from(g) == GRIPPER_CLOSED)
        .count();
    let _ = writeln!(
        s,
        "dataset {} v{}: task {}, {} demos, {} frames at {:.2} Hz (demos at {:.1} Hz, every {}), hands: {}",
        m.format,
        m.version,
        m.task,
        m.demos.len(),
        f,
        m.demo_fps / m.subsample as f64,
        m.demo_fps,
        m.subsample,
        m.hands
    );
    let _ = writeln!(
        s,
        "object points {}: {}",
        m.point_names.len(),
        m.point_names.join(", ")
    );
    let _ = writeln!(
        s,
        "valid {valid} ({:.1} %), hand found {hand} ({:.1} %), gripper closed {closed} ({:.1} %)",
        pct(valid),
        pct(hand),
        pct(closed)
    );
    let _ = writeln!(
        s,
        "normalisation: min {:?} m, max {:?} m; calibration sha256 {}",
        d.norm.min_m.map(|v| (v * 1e4).round() / 1e4),
        d.norm.max_m.map(|v| (v * 1e4).round() / 1e4),
        &d.calibration_sha256[..d.calibration_sha256.len().min(16)]
    );
    let _ = writeln!(
        s,
        "demo          frames  video frames  hand reused  objects unknown  valid %"
    );
    for (e, demo) in m.demos.iter().enumerate() {
        let r = d.demo_range(e);
        let v = d.valid[r.clone()].iter().filter(|&&v| v).count();
        let _ = writeln!(
            s,
            "{:<12} {:>7} {:>13} {:>12} {:>16} {:>8.1}",
            demo.name,
            r.len(),
            demo.raw_frames,
            demo.hand_reused,
            demo.objects_unknown,
            100.0 * v as f64 / r.len().max(1) as f64
        );
    }
    s
}

const W: i32 = 960;
const PANEL_H: i32 = 200;
const LEFT: i32 = 70;
const RIGHT: i32 = 20;
const TOP: i32 = 30;

fn colour(i: usize) -> Scalar {
    // Distinct hues (BGR), robot point 0 black.
    const C: [(f64, f64, f64); 10] = [
        (180., 119., 31.),
        (14., 127., 255.),
        (44., 160., 44.),
        (40., 39., 214.),
        (189., 103., 148.),
        (75., 86., 140.),
        (194., 119., 227.),
        (127., 127., 127.),
        (34., 189., 188.),
        (207., 190., 23.),
    ];
    let (b, g, r) = C[i % C.len()];
    Scalar::new(b, g, r, 0.0)
}

/// Writes `<dir>/<demo>.png` for every demo; returns the paths.
pub fn plot_demos(d: &Dataset, dir: &Path) -> Result<Vec<std::path::PathBuf>, DemoError> {
    std::fs::create_dir_all(dir).map_err(|e| DemoError::io(dir, e))?;
    let n = d.object_count();
    let hz = d.meta.demo_fps / d.meta.subsample as f64;
    let mut out = Vec::new();
    for (e, demo) in d.meta.demos.iter().enumerate() {
        let r = d.demo_range(e);
        let h = TOP + 3 * PANEL_H + 60;
        let mut img = Mat::new_rows_cols_with_default(h, W, CV_8UC3, Scalar::all(255.0))?;
        let t_max = (r.len().max(2) - 1) as f64 / hz;
        let x_of = |k: usize| LEFT + ((k as f64 / hz) / t_max * f64::from(W - LEFT - RIGHT)) as i32;
        imgproc::put_text(
            &mut img,
            &format!(
                "{} {}: robot point 0 (black) and {} object points, m; grey: gripper closed; red ticks: not valid",
                d.meta.task, demo.name, n
            ),
            Point::new(LEFT, 20),
            FONT_HERSHEY_SIMPLEX,
            0.45,
            Scalar::all(0.0),
            1,
            LINE_AA,
            false,
        )?;
        for axis in 0..3 {
            let y0 = TOP + axis as i32 * PANEL_H;
            let values = |k: usize| -> Vec<f64> {
                let mut v = vec![f64::from(d.robot_points[k][0][axis])];
                v.extend((0..n).map(|i| f64::from(d.object_points[k * n + i][axis])));
                v
            };
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for k in r.clone() {
                for v in values(k) {
                    lo = lo.min(v);
                    hi = hi.max(v);
                }
            }
            if hi - lo < 0.02 {
                let c = (hi + lo) / 2.0;
                (lo, hi) = (c - 0.01, c + 0.01);
            }
            let y_of = |v: f64| {
                y0 + PANEL_H - 15 - ((v - lo) / (hi - lo) * f64::from(PANEL_H - 30)) as i32
            };
            // Closed-gripper spans and invalid frames.
            for (j, k) in r.clone().enumerate() {
                let (xa, xb) = (x_of(j), x_of(j + 1));
                if f64::from(d.gripper[k]) == GRIPPER_CLOSED {
                    imgproc::rectangle_points(
                        &mut img,
                        Point::new(xa, y0 + 5),
                        Point::new(xb, y0 + PANEL_H - 5),
                        Scalar::all(225.0),
                        -1,
                        imgproc::LINE_8,
                        0,
                    )?;
                }
                if !d.valid[k] {
                    imgproc::line(
                        &mut img,
                        Point::new(xa, y0 + PANEL_H - 8),
                        Point::new(xa, y0 + PANEL_H - 2),
                        Scalar::new(0., 0., 255., 0.),
                        2,
                        imgproc::LINE_8,
                        0,
                    )?;
                }
            }
            imgproc::rectangle_points(
                &mut img,
                Point::new(LEFT, y0 + 5),
                Point::new(W - RIGHT, y0 + PANEL_H - 5),
                Scalar::all(120.0),
                1,
                imgproc::LINE_8,
                0,
            )?;
            for (label, v) in [(hi, hi), (lo, lo)] {
                imgproc::put_text(
                    &mut img,
                    &format!("{label:.3}"),
                    Point::new(5, y_of(v) + 4),
                    FONT_HERSHEY_SIMPLEX,
                    0.4,
                    Scalar::all(60.0),
                    1,
                    LINE_AA,
                    false,
                )?;
            }
            imgproc::put_text(
                &mut img,
                ["x", "y", "z"][axis],
                Point::new(LEFT - 18, y0 + PANEL_H / 2),
                FONT_HERSHEY_SIMPLEX,
                0.6,
                Scalar::all(0.0),
                2,
                LINE_AA,
                false,
            )?;
            for series in (0..=n).rev() {
                let c = if series == 0 {
                    Scalar::all(0.0)
                } else {
                    colour(series - 1)
                };
                let thick = if series == 0 { 2 } else { 1 };
                for (j, k) in r.clone().enumerate().skip(1) {
                    let (a, b) = (values(k - 1)[series], values(k)[series]);
                    imgproc::line(
                        &mut img,
                        Point::new(x_of(j - 1), y_of(a)),
                        Point::new(x_of(j), y_of(b)),
                        c,
                        thick,
                        LINE_AA,
                        0,
                    )?;
                }
            }
        }
        let yb = TOP + 3 * PANEL_H + 20;
        imgproc::put_text(
            &mut img,
            &format!("0 s .. {t_max:.1} s"),
            Point::new(LEFT, yb),
            FONT_HERSHEY_SIMPLEX,
            0.45,
            Scalar::all(0.0),
            1,
            LINE_AA,
            false,
        )?;
        for i in 0..n {
            let x = LEFT + 140 + (i as i32 % 5) * 150;
            let y = yb + (i as i32 / 5) * 18;
            imgproc::line(
                &mut img,
                Point::new(x, y - 4),
                Point::new(x + 20, y - 4),
                colour(i),
                2,
                LINE_AA,
                0,
            )?;
            imgproc::put_text(
                &mut img,
                &d.meta.point_names[i],
                Point::new(x + 25, y),
                FONT_HERSHEY_SIMPLEX,
                0.4,
                Scalar::all(0.0),
                1,
                LINE_AA,
                false,
            )?;
        }
        let path = dir.join(format!("{}.png", demo.name));
        if !imgcodecs::imwrite_def(&path, &img)? {
            return Err(DemoError::io(&path, "OpenCV could not write the PNG"));
        }
        out.push(path);
    }
    Ok(out)
}
