//! The picture of a failed evaluation episode: both views as the episode ended, with what the
//! pipeline made of them drawn on: the tracked object points (green when seen, yellow when
//! placed by prediction), the robot points of the observation (blue), and the policy's last
//! predicted chunk of robot point 0 (red, its 20 steps) with its target (red cross). A person
//! sees at once whether tracking or the policy went wrong.

use std::path::Path;

use nalgebra::Vector3;
use opencv::core::{Mat, Point, Scalar};
use opencv::{core, imgcodecs, imgproc};
use pp_geometry::calibration::Calibration;
use shared_types::method::{IMAGE_HEIGHT, IMAGE_WIDTH, ROBOT_POINTS};
use shared_types::{ActionFrame, KeypointFrame};

use crate::demo::rgb_to_bgr_mat;
use crate::episode::Summary;
use crate::world::World;

fn px(cal: &Calibration, view: usize, p: [f64; 3]) -> Option<Point> {
    let q = cal.cameras[view].project(&Vector3::from(p))?;
    Some(Point::new(q.x.round() as i32, q.y.round() as i32))
}

/// Writes the PNG of `world` as it is now to `path`.
pub fn write(
    world: &mut World,
    cal: &Calibration,
    summary: &Summary,
    keypoints: Option<&KeypointFrame>,
    action: Option<&ActionFrame>,
    path: &Path,
) -> Result<(), String> {
    let err = |e: opencv::Error| format!("{}: {e}", path.display());
    let mut rgb = vec![0u8; IMAGE_WIDTH * IMAGE_HEIGHT * 3];
    let mut views = Vec::new();
    for view in 0..2 {
        world.render(view, &mut rgb).map_err(|e| e.to_string())?;
        let mut img = rgb_to_bgr_mat(&rgb, IMAGE_WIDTH as i32, IMAGE_HEIGHT as i32)
            .map_err(|e| e.to_string())?;
        let dot =
            |img: &mut Mat, p: Option<Point>, c: Scalar, r: i32, fill: i32| -> opencv::Result<()> {
                match p {
                    Some(p) => imgproc::circle(img, p, r, c, fill, imgproc::LINE_AA, 0),
                    None => Ok(()),
                }
            };
        if let Some(kp) = keypoints {
            // The count is the tracker's word: never more points than the frame holds.
            for i in 0..(kp.object_count as usize).min(kp.object_points_m.len()) {
                let seen = kp.object_visible_mask & (1 << i) != 0;
                let c = if seen {
                    Scalar::new(0., 200., 0., 0.)
                } else {
                    Scalar::new(0., 220., 255., 0.)
                };
                dot(&mut img, px(cal, view, kp.object_points_m[i]), c, 4, 2).map_err(err)?;
            }
            for p in kp.robot_points_m.iter().take(ROBOT_POINTS) {
                dot(
                    &mut img,
                    px(cal, view, *p),
                    Scalar::new(255., 80., 0., 0.),
                    3,
                    -1,
                )
                .map_err(err)?;
            }
        }
        if let Some(a) = action {
            let mut last = None;
            for step in &a.chunk_robot_points_m {
                let p = px(cal, view, step[0].map(f64::from));
                if let (Some(a), Some(b)) = (last, p) {
                    imgproc::line(
                        &mut img,
                        a,
                        b,
                        Scalar::new(0., 0., 255., 0.),
                        2,
                        imgproc::LINE_AA,
                        0,
                    )
                    .map_err(err)?;
                }
                last = p.or(last);
            }
            if let Some(p) = px(cal, view, a.target_pose.position_m) {
                imgproc::draw_marker(
                    &mut img,
                    p,
                    Scalar::new(0., 0., 255., 0.),
                    imgproc::MARKER_CROSS,
                    14,
                    2,
                    imgproc::LINE_AA,
                )
                .map_err(err)?;
            }
        }
        views.push(img);
    }
    let mut both = Mat::default();
    core::hconcat2(&views[0], &views[1], &mut both).map_err(err)?;
    let text = format!(
        "{} seed {}: failed, measure {:.3} after {:.1} s; green/yellow tracked objects (seen/predicted), blue robot points, red predicted chunk",
        summary.task.name(),
        summary.seed,
        summary.measure,
        summary.time_s
    );
    imgproc::put_text(
        &mut both,
        &text,
        Point::new(8, 18),
        imgproc::FONT_HERSHEY_SIMPLEX,
        0.45,
        Scalar::all(255.0),
        1,
        imgproc::LINE_AA,
        false,
    )
    .map_err(err)?;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    match imgcodecs::imwrite_def(path, &both) {
        Ok(true) => Ok(()),
        Ok(false) => Err(format!(
            "{}: OpenCV could not write the PNG",
            path.display()
        )),
        Err(e) => Err(err(e)),
    }
}
