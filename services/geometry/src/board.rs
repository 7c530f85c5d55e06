//! An ArUco calibration board placed at a known pose in the robot's base frame: the board file
//! `pp-calibrate` reads (and `pp-sim board` writes for the simulator's board).
//!
//! ```json
//! { "format": "pointpolicy-aruco-board", "version": 1,
//!   "dictionary": "DICT_4X4_50", "marker_size_m": 0.04,
//!   "markers": [ { "id": 0, "corners_m": [[x, y, z], [x, y, z], [x, y, z], [x, y, z]] } ] }
//! ```
//!
//! Each marker's four corners are in the base frame, in OpenCV's order: the marker image's
//! top-left, top-right, bottom-right, bottom-left. A file is validated on load (known dictionary,
//! ids unique and inside it, each marker a square of `marker_size_m` to 1 mm); an error names
//! the file and the field.

use std::path::Path;

use nalgebra::{Isometry3, Point3};
use serde::{Deserialize, Serialize};

pub const FORMAT: &str = "pointpolicy-aruco-board";
pub const VERSION: u32 = 1;

/// OpenCV's predefined dictionaries: name, markers in it.
pub const DICTIONARIES: [(&str, u32); 20] = [
    ("DICT_4X4_50", 50),
    ("DICT_4X4_100", 100),
    ("DICT_4X4_250", 250),
    ("DICT_4X4_1000", 1000),
    ("DICT_5X5_50", 50),
    ("DICT_5X5_100", 100),
    ("DICT_5X5_250", 250),
    ("DICT_5X5_1000", 1000),
    ("DICT_6X6_50", 50),
    ("DICT_6X6_100", 100),
    ("DICT_6X6_250", 250),
    ("DICT_6X6_1000", 1000),
    ("DICT_7X7_50", 50),
    ("DICT_7X7_100", 100),
    ("DICT_7X7_250", 250),
    ("DICT_7X7_1000", 1000),
    ("DICT_ARUCO_ORIGINAL", 1024),
    ("DICT_APRILTAG_16h5", 30),
    ("DICT_APRILTAG_25h9", 35),
    ("DICT_APRILTAG_36h11", 587),
];

/// OpenCV's number of a predefined dictionary (`cv::aruco::PREDEFINED_DICTIONARY_NAME`).
pub fn dictionary_code(name: &str) -> Option<i32> {
    let i = DICTIONARIES.iter().position(|(n, _)| *n == name)?;
    // APRILTAG_36h10 (19) is not listed: its successor keeps OpenCV's number.
    Some(if name == "DICT_APRILTAG_36h11" {
        20
    } else {
        i as i32
    })
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardMarker {
    pub id: u32,
    pub corners_m: [[f64; 3]; 4],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArucoBoard {
    pub format: String,
    pub version: u32,
    pub dictionary: String,
    pub marker_size_m: f64,
    pub markers: Vec<BoardMarker>,
}

/// A mistake in a board file.
pub type BoardError = crate::file_error::FileError;

/// Writes a board file (pretty JSON).
pub(crate) fn save_json(value: &impl Serialize, path: &Path) -> Result<(), BoardError> {
    let text = serde_json::to_string_pretty(value).expect("a board is JSON");
    std::fs::write(path, text).map_err(|e| BoardError {
        path: path.into(),
        field: String::new(),
        message: e.to_string(),
    })
}

/// A board file's bytes; an error names the file.
pub(crate) fn read_file(path: &Path) -> Result<Vec<u8>, BoardError> {
    std::fs::read(path).map_err(|e| BoardError {
        path: path.into(),
        field: String::new(),
        message: e.to_string(),
    })
}

/// Reads a board file; a field that does not parse is named.
pub(crate) fn parse_json<T: serde::de::DeserializeOwned>(
    path: &Path,
    bytes: &[u8],
) -> Result<T, BoardError> {
    let de = &mut serde_json::Deserializer::from_slice(bytes);
    serde_path_to_error::deserialize(de).map_err(|e| BoardError {
        path: path.into(),
        field: e.path().to_string(),
        message: e.inner().to_string(),
    })
}

/// A printed grid of markers: `rows` x `cols`, ids row by row from `first_id`, squares of
/// `marker_size_m` with `gap_m` between them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridLayout {
    pub rows: u32,
    pub cols: u32,
    pub marker_size_m: f64,
    pub gap_m: f64,
    pub first_id: u32,
}

impl GridLayout {
    /// Width and height of the grid's markers and gaps, metres (no margin).
    pub fn extent_m(&self) -> [f64; 2] {
        let span =
            |n: u32| n as f64 * self.marker_size_m + (n.saturating_sub(1)) as f64 * self.gap_m;
        [span(self.cols), span(self.rows)]
    }

    /// Top-left corner of marker (row, col) in the board's own frame: x right, y down the
    /// printed grid, z into the board (OpenCV's board convention), origin at the grid's top-left.
    pub fn marker_origin_m(&self, row: u32, col: u32) -> [f64; 2] {
        let pitch = self.marker_size_m + self.gap_m;
        [col as f64 * pitch, row as f64 * pitch]
    }
}

impl ArucoBoard {
    /// The board of `layout` in `dictionary`, lying at `board_to_base` (its own frame as
    /// [`GridLayout::marker_origin_m`] defines it).
    pub fn grid(
        dictionary: &str,
        layout: &GridLayout,
        board_to_base: &Isometry3<f64>,
    ) -> ArucoBoard {
        let s = layout.marker_size_m;
        let mut markers = Vec::new();
        for r in 0..layout.rows {
            for c in 0..layout.cols {
                let [x, y] = layout.marker_origin_m(r, c);
                let corner = |dx: f64, dy: f64| {
                    let p = board_to_base * Point3::new(x + dx, y + dy, 0.0);
                    [p.x, p.y, p.z]
                };
                markers.push(BoardMarker {
                    id: layout.first_id + r * layout.cols + c,
                    corners_m: [
                        corner(0.0, 0.0),
                        corner(s, 0.0),
                        corner(s, s),
                        corner(0.0, s),
                    ],
                });
            }
        }
        ArucoBoard {
            format: FORMAT.into(),
            version: VERSION,
            dictionary: dictionary.into(),
            marker_size_m: s,
            markers,
        }
    }

    pub fn marker(&self, id: u32) -> Option<&BoardMarker> {
        self.markers.iter().find(|m| m.id == id)
    }

    pub fn save(&self, path: &Path) -> Result<(), BoardError> {
        save_json(self, path)
    }

    pub fn load(path: &Path) -> Result<ArucoBoard, BoardError> {
        Self::parse(path, &read_file(path)?)
    }

    /// A board file's bytes, read from `path` (named in errors).
    pub fn parse(path: &Path, bytes: &[u8]) -> Result<ArucoBoard, BoardError> {
        let board: ArucoBoard = parse_json(path, bytes)?;
        board.validate().map_err(|(field, message)| BoardError {
            path: path.into(),
            field,
            message,
        })?;
        Ok(board)
    }

    fn validate(&self) -> Result<(), (String, String)> {
        if self.format != FORMAT || self.version != VERSION {
            return Err((
                "format".into(),
                format!(
                    "expected {FORMAT:?} version {VERSION}, found {:?} version {}",
                    self.format, self.version
                ),
            ));
        }
        let Some(&(_, size)) = DICTIONARIES.iter().find(|(n, _)| *n == self.dictionary) else {
            return Err((
                "dictionary".into(),
                format!(
                    "expected one of OpenCV's predefined dictionaries ({}), found {:?}",
                    DICTIONARIES.map(|(n, _)| n).join(", "),
                    self.dictionary
                ),
            ));
        };
        if !(self.marker_size_m > 0.001 && self.marker_size_m < 1.0) {
            return Err((
                "marker_size_m".into(),
                format!("expected 0.001 to 1 m, found {}", self.marker_size_m),
            ));
        }
        if self.markers.is_empty() {
            return Err(("markers".into(), "expected at least one marker".into()));
        }
        for (i, m) in self.markers.iter().enumerate() {
            let field = format!("markers[{i}]");
            if m.id >= size {
                return Err((
                    format!("{field}.id"),
                    format!(
                        "{} has ids 0 to {}, found {}",
                        self.dictionary,
                        size - 1,
                        m.id
                    ),
                ));
            }
            if self.markers[..i].iter().any(|o| o.id == m.id) {
                return Err((format!("{field}.id"), format!("id {} appears twice", m.id)));
            }
            if m.corners_m.iter().flatten().any(|v| !v.is_finite()) {
                return Err((format!("{field}.corners_m"), "not finite".into()));
            }
            for k in 0..4 {
                let a = nalgebra::Vector3::from(m.corners_m[k]);
                let b = nalgebra::Vector3::from(m.corners_m[(k + 1) % 4]);
                let side = (b - a).norm();
                if (side - self.marker_size_m).abs() > 1e-3 {
                    return Err((
                        format!("{field}.corners_m"),
                        format!(
                            "side {k} is {side:.4} m, the board's markers are {} m",
                            self.marker_size_m
                        ),
                    ));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn board() -> ArucoBoard {
        let layout = GridLayout {
            rows: 2,
            cols: 3,
            marker_size_m: 0.05,
            gap_m: 0.01,
            first_id: 0,
        };
        let pose = Isometry3::from_parts(
            Translation3::new(0.5, 0.1, 0.02),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        ArucoBoard::grid("DICT_4X4_50", &layout, &pose)
    }

    #[test]
    fn a_grid_board_round_trips_and_has_square_markers_in_the_base_frame() {
        let b = board();
        assert_eq!(b.markers.len(), 6);
        // Marker 1 is one pitch along the board's x; the board's y runs along -y of the base
        // (rotated pi about x), and it lies at z = 0.02.
        assert!((b.markers[1].corners_m[0][0] - 0.56).abs() < 1e-12);
        assert!((b.markers[3].corners_m[0][1] - 0.04).abs() < 1e-12);
        assert!(
            b.markers
                .iter()
                .all(|m| m.corners_m.iter().all(|c| (c[2] - 0.02).abs() < 1e-12))
        );
        let path = std::env::temp_dir().join(format!("board-{}.json", std::process::id()));
        b.save(&path).unwrap();
        assert_eq!(ArucoBoard::load(&path).unwrap(), b);
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn bad_boards_name_the_field() {
        let path = std::env::temp_dir().join(format!("bad-board-{}.json", std::process::id()));
        type Case = (fn(&mut ArucoBoard), &'static str);
        let cases: [Case; 4] = [
            (|b| b.dictionary = "DICT_9X9_50".into(), "dictionary"),
            (|b| b.markers[2].id = 0, "markers[2].id"),
            (|b| b.markers[1].id = 50, "markers[1].id"),
            (
                |b| b.markers[0].corners_m[2][0] += 0.01,
                "markers[0].corners_m",
            ),
        ];
        for (edit, field) in cases {
            let mut b = board();
            edit(&mut b);
            b.save(&path).unwrap();
            let e = ArucoBoard::load(&path).unwrap_err();
            assert_eq!(e.field, field, "{e}");
        }
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn dictionary_codes_are_opencvs() {
        assert_eq!(dictionary_code("DICT_4X4_50"), Some(0));
        assert_eq!(dictionary_code("DICT_5X5_50"), Some(4));
        assert_eq!(dictionary_code("DICT_ARUCO_ORIGINAL"), Some(16));
        assert_eq!(dictionary_code("DICT_APRILTAG_36h11"), Some(20));
        assert_eq!(dictionary_code("DICT_9X9_50"), None);
    }
}
