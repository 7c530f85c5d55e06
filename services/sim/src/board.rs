//! The simulator's ArUco calibration board: a printed grid of OpenCV markers on a thin plate
//! held above the table at a known pose, so that `pp-calibrate` is checked against the
//! simulator's exact calibration (`pp-sim board` renders both views and writes the board file).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use opencv::core::{Mat, Rect, Scalar, Vector};
use opencv::prelude::*;
use opencv::{aruco, imgcodecs};
use pp_geometry::board::{ArucoBoard, GridLayout, dictionary_code};

/// The reference's dictionary.
pub const DICTIONARY: &str = "DICT_4X4_50";

/// 3 x 5 markers of 6 cm, 1.5 cm apart: 36 x 21 cm, each marker about 40 px in the views.
pub const LAYOUT: GridLayout = GridLayout {
    rows: 3,
    cols: 5,
    marker_size_m: 0.06,
    gap_m: 0.015,
    first_id: 0,
};

/// White border around the grid, metres.
pub const MARGIN_M: f64 = 0.02;

/// Texels per metre of the printed board.
const TEXELS_PER_M: f64 = 2000.0;

/// The board's centre in the base frame: above the task objects' area, face up, its rows
/// along the base's -y (the board's own y), the plate 1 mm thick.
const CENTRE_M: [f64; 3] = [0.62, 0.0, 0.12];

/// The grid's frame (x right, y down the printed grid, z into the board) in the base frame.
pub fn board_to_base() -> Isometry3<f64> {
    let [w, h] = LAYOUT.extent_m();
    // pi about x: the board's x is the base's x, its y the base's -y, its z points down into it.
    let rotation = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let centre = Vector3::from(CENTRE_M);
    let top_left = centre - rotation * Vector3::new(w / 2.0, h / 2.0, 0.0);
    Isometry3::from_parts(Translation3::from(top_left), rotation)
}

/// The board file of the simulator's board.
pub fn board() -> ArucoBoard {
    ArucoBoard::grid(DICTIONARY, &LAYOUT, &board_to_base())
}

/// Half sizes of the plate (the grid and its margin), metres.
pub fn half_size_m() -> [f64; 2] {
    let [w, h] = LAYOUT.extent_m();
    [w / 2.0 + MARGIN_M, h / 2.0 + MARGIN_M]
}

/// The printed board as a PNG: white, the markers drawn by OpenCV, the grid's top-left at the
/// image's top-left plus the margin.
pub fn texture_png() -> opencv::Result<Vec<u8>> {
    let [hw, hh] = half_size_m();
    let (w, h) = (
        (2.0 * hw * TEXELS_PER_M).round() as i32,
        (2.0 * hh * TEXELS_PER_M).round() as i32,
    );
    let mut img = Mat::new_rows_cols_with_default(h, w, opencv::core::CV_8UC1, Scalar::all(255.0))?;
    let dict = aruco::get_predefined_dictionary_i32(dictionary_code(DICTIONARY).expect("known"))?;
    let side = (LAYOUT.marker_size_m * TEXELS_PER_M).round() as i32;
    for r in 0..LAYOUT.rows {
        for c in 0..LAYOUT.cols {
            let [x, y] = LAYOUT.marker_origin_m(r, c);
            let px = ((x + MARGIN_M) * TEXELS_PER_M).round() as i32;
            let py = ((y + MARGIN_M) * TEXELS_PER_M).round() as i32;
            let mut marker = Mat::default();
            let id = (LAYOUT.first_id + r * LAYOUT.cols + c) as i32;
            aruco::draw_marker(&dict, id, side, &mut marker, 1)?;
            let mut roi = Mat::roi_mut(&mut img, Rect::new(px, py, side, side))?;
            marker.copy_to(&mut roi)?;
        }
    }
    let mut png = Vector::<u8>::new();
    imgcodecs::imencode(".png", &img, &mut png, &Vector::new())?;
    Ok(png.to_vec())
}

/// The board's `<texture>` and `<material>`.
pub const ASSETS_XML: &str = "    <texture name=\"board\" type=\"2d\" file=\"board.png\"/>\n    <material name=\"board\" texture=\"board\" texrepeat=\"1 1\" specular=\"0\"/>\n";

/// The board's geom: a visual plane (no contact), face up.
pub fn geom_xml() -> String {
    let [hw, hh] = half_size_m();
    let [x, y, z] = CENTRE_M;
    format!(
        "    <geom name=\"aruco_board\" class=\"visual\" type=\"plane\" pos=\"{x} {y} {z}\" size=\"{hw} {hh} 0.01\" material=\"board\"/>\n"
    )
}
