//! Setting up a cell: each camera's pose in the robot's base frame from one image of an ArUco
//! board placed at a known pose ([`pp_geometry::board`]), the way the reference does it
//! (`DICT_4X4_50`, `solvePnP`), with the camera's intrinsics given: its own, or measured from
//! a ChArUco board by [`intrinsics`].
//!
//! Per view: OpenCV's ArUco detector (sub-pixel corners), each marker's corners then met by
//! lines fitted to its four edges ([`edges`]: unbiased where the detector's L-corner refinement
//! is not); every detected marker that the board file has gives its 4 corners' base-frame
//! positions and pixels; `solvePnP` (iterative, from the planar homography's start) then
//! Levenberg-Marquardt refinement gives `base_to_camera`.
//! The reprojection error is reported per marker (RMS of its corners) and per camera (RMS of
//! all). A view with too few markers, or an error over the threshold, is refused.

#![forbid(unsafe_code)]

pub mod annotate;
pub mod edges;
pub mod intrinsics;
pub mod local_server;

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use opencv::core::{Mat, Point2f, Point3d, Ptr, Vector};
use opencv::prelude::*;
use opencv::{aruco, calib3d, imgcodecs, imgproc};
use pp_geometry::board::{ArucoBoard, dictionary_code};
use pp_geometry::camera::Camera;

/// What stops a calibration: one line naming the file and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    #[error("{path}: {message}")]
    Input { path: PathBuf, message: String },
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

pub(crate) fn input(path: &Path, message: impl Into<String>) -> CalibrateError {
    CalibrateError::Input {
        path: path.to_owned(),
        message: message.into(),
    }
}

/// Thresholds of a calibration.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Fewest board markers a view must show (4 corners each).
    pub min_markers: usize,
    /// Largest RMS reprojection error of a view, pixels.
    pub max_error_px: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            min_markers: 4,
            max_error_px: 1.0,
        }
    }
}

/// One marker's fit.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MarkerError {
    pub id: u32,
    pub rms_px: f64,
}

/// One camera's result.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ViewResult {
    pub camera: String,
    pub image: PathBuf,
    #[serde(skip)]
    pub base_to_camera: Isometry3<f64>,
    pub markers: Vec<MarkerError>,
    pub rms_px: f64,
    /// Markers the detector found that the board file does not have (another board in view).
    pub unknown_ids: Vec<i32>,
    /// Markers whose corners are their edges' (the others keep the detector's: a side not
    /// found, e.g. cut by the image's border).
    pub edge_refined: usize,
}

/// A marker found in an image: its id and its 4 corner pixels.
pub type MarkerCorners = (u32, [Point2f; 4]);

/// The markers of `board` in a grey image, and the ids not on the board.
pub fn detect(
    grey: &Mat,
    board: &ArucoBoard,
) -> Result<(Vec<MarkerCorners>, Vec<i32>), CalibrateError> {
    let code = dictionary_code(&board.dictionary).expect("validated by the board file");
    let dict = aruco::get_predefined_dictionary_i32(code)?;
    let mut params: Ptr<aruco::DetectorParameters> = aruco::DetectorParameters::create()?;
    params.set_corner_refinement_method(aruco::CORNER_REFINE_SUBPIX);
    // A 5 x 5 px window: it must stay inside one of the marker's bit cells (about 7 px at 40 px
    // a marker), or the refinement pulls the corner towards the cell's other edges.
    params.set_corner_refinement_win_size(2);
    params.set_corner_refinement_min_accuracy(0.01);
    params.set_corner_refinement_max_iterations(100);
    let mut corners = Vector::<Vector<Point2f>>::new();
    let mut ids = Vector::<i32>::new();
    let mut rejected = Vector::<Vector<Point2f>>::new();
    aruco::detect_markers(grey, &dict, &mut corners, &mut ids, &params, &mut rejected)?;
    let (mut found, mut unknown) = (Vec::new(), Vec::new());
    for (c, id) in corners.iter().zip(ids.iter()) {
        if id >= 0 && board.marker(id as u32).is_some() {
            found.push((id as u32, [c.get(0)?, c.get(1)?, c.get(2)?, c.get(3)?]));
        } else {
            unknown.push(id);
        }
    }
    found.sort_by_key(|(id, _)| *id);
    Ok((found, unknown))
}

fn k_mat(k: &Matrix3<f64>) -> opencv::Result<Mat> {
    Mat::from_slice_2d(&[
        [k[(0, 0)], k[(0, 1)], k[(0, 2)]],
        [k[(1, 0)], k[(1, 1)], k[(1, 2)]],
        [k[(2, 0)], k[(2, 1)], k[(2, 2)]],
    ])
}

/// The pose of `camera` (its intrinsics) from one image of `board`.
pub fn calibrate_view(
    camera: &Camera,
    image: &Path,
    board: &ArucoBoard,
    limits: &Limits,
) -> Result<ViewResult, CalibrateError> {
    let bgr = imgcodecs::imread(image, imgcodecs::IMREAD_COLOR)?;
    if bgr.empty() {
        return Err(input(image, "cannot read the image"));
    }
    let size = [bgr.cols() as u32, bgr.rows() as u32];
    if size != camera.image_size {
        return Err(input(
            image,
            format!(
                "the image is {}x{}, camera {} is calibrated at {}x{}",
                size[0], size[1], camera.name, camera.image_size[0], camera.image_size[1]
            ),
        ));
    }
    let mut grey = Mat::default();
    imgproc::cvt_color_def(&bgr, &mut grey, imgproc::COLOR_BGR2GRAY)?;
    let (mut found, unknown_ids) = detect(&grey, board)?;
    let edge_refined = refine_by_edges(&grey, &mut found)?;
    if found.len() < limits.min_markers {
        return Err(input(
            image,
            format!(
                "{} markers of the board ({}) seen, at least {} needed{}",
                found.len(),
                board.dictionary,
                limits.min_markers,
                if unknown_ids.is_empty() {
                    String::new()
                } else {
                    format!(" ({} markers of ids not on the board)", unknown_ids.len())
                }
            ),
        ));
    }
    let mut object = Vector::<Point3d>::new();
    let mut pixels = Vector::<opencv::core::Point2d>::new();
    for (id, corners) in &found {
        let m = board.marker(*id).expect("detected on the board");
        for (p, c) in m.corners_m.iter().zip(corners) {
            object.push(Point3d::new(p[0], p[1], p[2]));
            pixels.push(opencv::core::Point2d::new(f64::from(c.x), f64::from(c.y)));
        }
    }
    let k = k_mat(&camera.k)?;
    let dist = Mat::from_slice(&camera.dist)?.try_clone()?;
    let mut rvec = Mat::default();
    let mut tvec = Mat::default();
    let ok = calib3d::solve_pnp(
        &object,
        &pixels,
        &k,
        &dist,
        &mut rvec,
        &mut tvec,
        false,
        calib3d::SOLVEPNP_ITERATIVE,
    )?;
    if !ok {
        return Err(input(image, "solvePnP found no pose for the markers seen"));
    }
    calib3d::solve_pnp_refine_lm_def(&object, &pixels, &k, &dist, &mut rvec, &mut tvec)?;
    let mut projected = Vector::<opencv::core::Point2d>::new();
    calib3d::project_points_def(&object, &rvec, &tvec, &k, &dist, &mut projected)?;
    let mut markers = Vec::new();
    let mut total = 0.0;
    for (i, (id, _)) in found.iter().enumerate() {
        let mut sum = 0.0;
        for j in 0..4 {
            let (a, b) = (projected.get(4 * i + j)?, pixels.get(4 * i + j)?);
            sum += (a.x - b.x).powi(2) + (a.y - b.y).powi(2);
        }
        total += sum;
        markers.push(MarkerError {
            id: *id,
            rms_px: (sum / 4.0).sqrt(),
        });
    }
    let rms_px = (total / (4 * found.len()) as f64).sqrt();
    if rms_px > limits.max_error_px {
        return Err(input(
            image,
            format!(
                "reprojection error {rms_px:.2} px over {} markers, the limit is {} px",
                found.len(),
                limits.max_error_px
            ),
        ));
    }
    let mut rot = Mat::default();
    calib3d::rodrigues_def(&rvec, &mut rot)?;
    let r = Matrix3::from_fn(|i, j| *rot.at_2d::<f64>(i as i32, j as i32).expect("3x3"));
    let t = Vector3::new(
        *tvec.at::<f64>(0)?,
        *tvec.at::<f64>(1)?,
        *tvec.at::<f64>(2)?,
    );
    let base_to_camera = Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
    );
    Ok(ViewResult {
        camera: camera.name.clone(),
        image: image.to_owned(),
        base_to_camera,
        markers,
        rms_px,
        unknown_ids,
        edge_refined,
    })
}

/// Each marker's corners met by its edges' lines where all four are found; how many were.
/// The lines are fitted in the image as it is: over a marker's 40-odd pixels a lens's
/// distortion bends an edge by far less than the blur's bias this removes.
fn refine_by_edges(grey: &Mat, found: &mut [(u32, [Point2f; 4])]) -> opencv::Result<usize> {
    let img = edges::Grey {
        pixels: grey.data_bytes()?,
        width: grey.cols() as usize,
        height: grey.rows() as usize,
    };
    let search = edges::EdgeSearch::default();
    let mut refined = 0;
    for (_, corners) in found.iter_mut() {
        let start = corners.map(|c| [f64::from(c.x), f64::from(c.y)]);
        if let Some(better) = edges::refine_corners(&img, start, &search) {
            *corners = better.map(|[x, y]| Point2f::new(x as f32, y as f32));
            refined += 1;
        }
    }
    Ok(refined)
}

/// Writes a tool's report, `<out>.report.json` beside the calibration file `out`; returns its
/// path.
pub fn write_report(out: &Path, report: &serde_json::Value) -> Result<PathBuf, String> {
    let path = out.with_extension("report.json");
    std::fs::write(&path, serde_json::to_string_pretty(report).expect("JSON"))
        .map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(path)
}

/// The views of the next stereo frame of a running deployment's camera service (the deployment
/// file `config`), written as PNG files `<dir>/<camera>.png` in the order of `cameras` (the
/// calibration's, which is the camera service's view order). Waits at most `wait`.
pub fn grab_views(
    config: &Path,
    dir: &Path,
    cameras: &[String],
    wait: std::time::Duration,
) -> Result<Vec<PathBuf>, String> {
    use shared_types::StereoFrame;
    use shared_types::method::{IMAGE_HEIGHT, VIEWS};
    let file = pp_runtime::config::ConfigFile::read(config).map_err(|e| e.to_string())?;
    let deployment = file.deployment().map_err(|e| e.to_string())?;
    let ipc = pp_runtime::ipc::Ipc::open(&deployment, "pp-calibrate").map_err(|e| e.to_string())?;
    let frames = ipc.subscriber::<StereoFrame>().map_err(|e| e.to_string())?;
    let deadline = std::time::Instant::now() + wait;
    let mut views: Option<Vec<Vec<u8>>> = None;
    while views.is_none() {
        if std::time::Instant::now() > deadline {
            return Err(format!(
                "{}: no stereo frame from the deployment's camera in {:.0} s (is it running?)",
                config.display(),
                wait.as_secs_f64()
            ));
        }
        frames
            .drain(|f| views = Some(f.images.iter().map(|v| v.to_vec()).collect()))
            .map_err(|e| e.to_string())?;
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let views = views.expect("received");
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let mut paths = Vec::new();
    for (name, rgb) in cameras.iter().zip(&views).take(VIEWS) {
        let write = || -> opencv::Result<PathBuf> {
            let flat = Mat::from_slice(rgb)?;
            let img = flat.reshape(3, IMAGE_HEIGHT as i32)?;
            let mut bgr = Mat::default();
            imgproc::cvt_color_def(&img, &mut bgr, imgproc::COLOR_RGB2BGR)?;
            let path = dir.join(format!("{name}.png"));
            imgcodecs::imwrite_def(&path, &bgr)?;
            Ok(path)
        };
        paths.push(write().map_err(|e| format!("{}: {e}", dir.display()))?);
    }
    Ok(paths)
}
