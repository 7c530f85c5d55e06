//! `pp-intrinsics`: each camera's intrinsics (K and distortion) from views of a ChArUco board
//! held at many poses, for cameras that do not report their own.
//!
//!   pp-intrinsics --charuco charuco.json --camera cam_left=left/ --camera cam_right=right/ \
//!       --out cameras.json
//!
//!   pp-intrinsics --charuco charuco.json --camera cam_left=left/ --camera cam_right=right/ \
//!       --deployment lab.toml --count 25 --every-s 2 --out cameras.json
//!
//! A camera's directory holds its views (PNG or JPEG, in name order). With `--deployment`,
//! the views are first taken from that deployment's running camera service, `--count` stereo
//! frames `--every-s` seconds apart while someone moves the board (the cameras in the order of
//! `--camera`, the service's view order), and saved into those directories. Writes a
//! calibration file of the project's format whose extrinsics are placeholders (identity) for
//! `pp-calibrate --intrinsics`, and beside it `<out>.report.json` with each view's corners
//! and error. Exit status 2, one line naming the file: a bad board file, an image that cannot
//! be read or is of another size, too few views showing the board, an error over
//! `--max-error-px`.

#![forbid(unsafe_code)]

use std::path::{Path, PathBuf};

use clap::Parser;
use nalgebra::Isometry3;
use pp_cell::CalibrateError;
use pp_cell::intrinsics::{IntrinsicsLimits, calibrate_intrinsics};
use pp_geometry::calibration::Calibration;
use pp_geometry::camera::Camera;
use pp_geometry::charuco::CharucoBoard;

#[derive(Parser)]
#[command(
    name = "pp-intrinsics",
    about = "Camera intrinsics from views of a ChArUco board"
)]
struct Args {
    /// The ChArUco board file: dictionary, squares, square and marker sizes.
    #[arg(long)]
    charuco: PathBuf,
    /// `<camera>=<directory of its views>`, once per camera.
    #[arg(long = "camera", required = true)]
    cameras: Vec<String>,
    /// A deployment file: take the views from its camera service's live frames first.
    #[arg(long)]
    deployment: Option<PathBuf>,
    /// Live frames to take with `--deployment`.
    #[arg(long, default_value_t = 25)]
    count: usize,
    /// Seconds between live frames (time to move the board).
    #[arg(long, default_value_t = 2.0)]
    every_s: f64,
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = IntrinsicsLimits::default().min_views)]
    min_views: usize,
    #[arg(long, default_value_t = IntrinsicsLimits::default().min_corners)]
    min_corners: usize,
    #[arg(long, default_value_t = IntrinsicsLimits::default().max_error_px)]
    max_error_px: f64,
}

/// The images of a directory, in name order.
fn images_in(dir: &Path) -> Result<Vec<PathBuf>, String> {
    let entries = std::fs::read_dir(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let mut images: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| ["png", "jpg", "jpeg"].contains(&e.to_ascii_lowercase().as_str()))
        })
        .collect();
    images.sort();
    Ok(images)
}

/// `--count` live stereo frames into each camera's directory, `NN.png`.
fn take_live_views(
    args: &Args,
    config: &Path,
    cameras: &[(String, PathBuf)],
) -> Result<(), String> {
    let names: Vec<String> = cameras.iter().map(|(n, _)| n.clone()).collect();
    let scratch = args.out.with_extension("live");
    for i in 0..args.count {
        if i > 0 {
            std::thread::sleep(std::time::Duration::from_secs_f64(args.every_s));
        }
        let frame =
            pp_cell::grab_views(config, &scratch, &names, std::time::Duration::from_secs(10))?;
        for ((name, dir), path) in cameras.iter().zip(&frame) {
            std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
            let to = dir.join(format!("{i:02}.png"));
            std::fs::rename(path, &to).map_err(|e| format!("{}: {e}", to.display()))?;
            println!("{name}: {}", to.display());
        }
    }
    let _ = std::fs::remove_dir(&scratch);
    Ok(())
}

fn run(args: Args) -> Result<(), String> {
    let board = CharucoBoard::load(&args.charuco).map_err(|e| e.to_string())?;
    let limits = IntrinsicsLimits {
        min_views: args.min_views,
        min_corners: args.min_corners,
        max_error_px: args.max_error_px,
    };
    let cameras = args
        .cameras
        .iter()
        .map(|c| match c.split_once('=') {
            Some((name, dir)) => Ok((name.to_owned(), PathBuf::from(dir))),
            None => Err(format!("--camera {c:?}: expected <camera>=<directory>")),
        })
        .collect::<Result<Vec<_>, _>>()?;
    if let Some(config) = &args.deployment {
        take_live_views(&args, config, &cameras)?;
    }
    let mut calibration = Calibration {
        cameras: Vec::new(),
    };
    let mut report = Vec::new();
    for (name, dir) in &cameras {
        let images = images_in(dir)?;
        let r = calibrate_intrinsics(name, &images, &board, &limits).map_err(|e| match e {
            CalibrateError::Input { .. } => e.to_string(),
            CalibrateError::OpenCv(e) => format!("{}: OpenCV: {e}", dir.display()),
        })?;
        println!(
            "{:<12} {} of {} views  fx {:.2} fy {:.2} cx {:.2} cy {:.2} (sd {:.2} {:.2} {:.2} {:.2} px)  reprojection {:.3} px",
            name,
            r.views.len(),
            images.len(),
            r.k[(0, 0)],
            r.k[(1, 1)],
            r.k[(0, 2)],
            r.k[(1, 2)],
            r.sigma_px[0],
            r.sigma_px[1],
            r.sigma_px[2],
            r.sigma_px[3],
            r.rms_px
        );
        calibration.cameras.push(Camera {
            name: name.clone(),
            image_size: r.image_size,
            k: r.k,
            dist: r.dist,
            // Not measured here: pp-calibrate replaces it.
            base_to_camera: Isometry3::identity(),
        });
        report.push(serde_json::json!({
            "camera": name,
            "fx": r.k[(0, 0)], "fy": r.k[(1, 1)], "cx": r.k[(0, 2)], "cy": r.k[(1, 2)],
            "fit": r,
        }));
    }
    calibration.save(&args.out).map_err(|e| e.to_string())?;
    let json = serde_json::json!({
        "charuco": args.charuco,
        "calibration": args.out,
        "extrinsics": "placeholders: run pp-calibrate --intrinsics on this file",
        "cameras": report,
    });
    let report_path = pp_cell::write_report(&args.out, &json)?;
    println!("{} ({})", args.out.display(), report_path.display());
    Ok(())
}

fn main() {
    let args = Args::parse();
    if let Err(e) = run(args) {
        eprintln!("error: pp-intrinsics: {e}");
        std::process::exit(2);
    }
}
