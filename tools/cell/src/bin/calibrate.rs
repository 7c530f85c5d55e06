//! `pp-calibrate`: each camera's pose in the robot's base frame from an image of an ArUco board
//! at a known pose.
//!
//!   pp-calibrate --board board.json --intrinsics cameras.json \
//!       --view cam_left=left.png --view cam_right=right.png --out calibration.json
//!
//!   pp-calibrate --board board.json --intrinsics cameras.json --deployment lab.toml --out calibration.json
//!
//! With `--deployment`, the views are the next stereo frame of that deployment's running camera
//! service (saved as `<out>.views/<camera>.png`), one per camera of the intrinsics, in order.
//! `--intrinsics` is a calibration file of the project's format whose K, distortion and image
//! size are the cameras' own (a RealSense reports them; `pp-sim calibration` writes the
//! simulator's); its extrinsics are replaced. Writes the calibration and, beside it,
//! `<out>.report.json` with the reprojection error per camera and per marker.
//! Exit status 2, one line naming the file: a bad board or intrinsics file, an image of another
//! size, too few markers seen, an error over `--max-error-px`.

#![forbid(unsafe_code)]

use std::path::PathBuf;

use clap::Parser;
use pp_cell::{CalibrateError, Limits, calibrate_view};
use pp_geometry::board::ArucoBoard;
use pp_geometry::calibration::Calibration;

#[derive(Parser)]
#[command(
    name = "pp-calibrate",
    about = "Camera extrinsics from an ArUco board at a known pose"
)]
struct Args {
    /// The board file: dictionary, marker size, each marker's corners in the base frame.
    #[arg(long)]
    board: PathBuf,
    /// A calibration file with the cameras' intrinsics (its extrinsics are not used).
    #[arg(long)]
    intrinsics: PathBuf,
    /// `<camera>=<image>`, once per camera to calibrate.
    #[arg(long = "view", required_unless_present = "deployment")]
    views: Vec<String>,
    /// A deployment file: calibrate from its camera service's live frames instead.
    #[arg(long, conflicts_with = "views")]
    deployment: Option<PathBuf>,
    /// How long to wait for a live frame, seconds.
    #[arg(long, default_value_t = 10.0)]
    wait_s: f64,
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = Limits::default().min_markers)]
    min_markers: usize,
    #[arg(long, default_value_t = Limits::default().max_error_px)]
    max_error_px: f64,
}

fn run(args: Args) -> Result<(), String> {
    let board = ArucoBoard::load(&args.board).map_err(|e| e.to_string())?;
    let mut cal = Calibration::load(&args.intrinsics).map_err(|e| e.to_string())?;
    let limits = Limits {
        min_markers: args.min_markers,
        max_error_px: args.max_error_px,
    };
    let mut views = args.views.clone();
    if let Some(config) = &args.deployment {
        let names: Vec<String> = cal.cameras.iter().map(|c| c.name.clone()).collect();
        let dir = args.out.with_extension("views");
        let wait = std::time::Duration::from_secs_f64(args.wait_s);
        let paths = pp_cell::grab_views(config, &dir, &names, wait)?;
        views = names
            .iter()
            .zip(&paths)
            .map(|(n, p)| format!("{n}={}", p.display()))
            .collect();
    }
    let mut report = Vec::new();
    for v in &views {
        let Some((name, image)) = v.split_once('=') else {
            return Err(format!("--view {v:?}: expected <camera>=<image>"));
        };
        let Some(camera) = cal.cameras.iter_mut().find(|c| c.name == name) else {
            return Err(format!(
                "{}: no camera {name:?} (cameras: {})",
                args.intrinsics.display(),
                cal.cameras
                    .iter()
                    .map(|c| c.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        };
        let result =
            calibrate_view(camera, image.as_ref(), &board, &limits).map_err(|e| match e {
                CalibrateError::Input { .. } => e.to_string(),
                CalibrateError::OpenCv(e) => format!("{image}: OpenCV: {e}"),
            })?;
        camera.base_to_camera = result.base_to_camera;
        println!(
            "{:<12} {} markers ({} corners from their edges)  reprojection {:.3} px (worst marker {:.3} px)",
            result.camera,
            result.markers.len(),
            result.edge_refined,
            result.rms_px,
            result.markers.iter().map(|m| m.rms_px).fold(0.0, f64::max)
        );
        report.push(result);
    }
    cal.save(&args.out).map_err(|e| e.to_string())?;
    let json = serde_json::json!({
        "board": args.board,
        "intrinsics": args.intrinsics,
        "calibration": args.out,
        "views": report,
    });
    let report_path = pp_cell::write_report(&args.out, &json)?;
    println!("{} ({})", args.out.display(), report_path.display());
    Ok(())
}

fn main() {
    let args = Args::parse();
    if let Err(e) = run(args) {
        eprintln!("error: pp-calibrate: {e}");
        std::process::exit(2);
    }
}
