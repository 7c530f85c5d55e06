//! A ChArUco board: a chessboard whose white squares carry ArUco markers, held in front of a
//! camera at many poses to measure its intrinsics (`pp-intrinsics`). Unlike the extrinsics
//! board ([`crate::board`]) its pose is never known: only its geometry is, so the file says
//! nothing about the base frame.
//!
//! ```json
//! { "format": "pointpolicy-charuco-board", "version": 1, "dictionary": "DICT_5X5_100",
//!   "squares_x": 9, "squares_y": 7, "square_m": 0.05, "marker_m": 0.0375 }
//! ```
//!
//! The layout is OpenCV's (`cv::aruco::CharucoBoard`): `squares_x` by `squares_y` squares,
//! the top-left one black, a marker in each white square, ids from 0 row by row. A file is
//! validated on load; an error names the file and the field.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::board::{BoardError, DICTIONARIES, parse_json, read_file, save_json};

pub const FORMAT: &str = "pointpolicy-charuco-board";
pub const VERSION: u32 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CharucoBoard {
    pub format: String,
    pub version: u32,
    pub dictionary: String,
    pub squares_x: u32,
    pub squares_y: u32,
    /// Side of a chessboard square, metres.
    pub square_m: f64,
    /// Side of a marker inside a white square, metres.
    pub marker_m: f64,
}

impl CharucoBoard {
    pub fn new(dictionary: &str, squares: [u32; 2], square_m: f64, marker_m: f64) -> CharucoBoard {
        CharucoBoard {
            format: FORMAT.into(),
            version: VERSION,
            dictionary: dictionary.into(),
            squares_x: squares[0],
            squares_y: squares[1],
            square_m,
            marker_m,
        }
    }

    /// Markers on the board: one per white square.
    pub fn markers(&self) -> u32 {
        self.squares_x * self.squares_y / 2
    }

    /// Inner chessboard corners, the points a view measures.
    pub fn corners(&self) -> u32 {
        (self.squares_x - 1) * (self.squares_y - 1)
    }

    /// Width and height of the squares, metres.
    pub fn extent_m(&self) -> [f64; 2] {
        [
            self.squares_x as f64 * self.square_m,
            self.squares_y as f64 * self.square_m,
        ]
    }

    pub fn save(&self, path: &Path) -> Result<(), BoardError> {
        save_json(self, path)
    }

    pub fn load(path: &Path) -> Result<CharucoBoard, BoardError> {
        Self::parse(path, &read_file(path)?)
    }

    /// A board file's bytes, read from `path` (named in errors).
    pub fn parse(path: &Path, bytes: &[u8]) -> Result<CharucoBoard, BoardError> {
        let board: CharucoBoard = parse_json(path, bytes)?;
        board.validate().map_err(|(field, message)| BoardError {
            path: path.into(),
            field: field.into(),
            message,
        })?;
        Ok(board)
    }

    fn validate(&self) -> Result<(), (&'static str, String)> {
        if self.format != FORMAT || self.version != VERSION {
            return Err((
                "format",
                format!(
                    "expected {FORMAT:?} version {VERSION}, found {:?} version {}",
                    self.format, self.version
                ),
            ));
        }
        let Some(&(_, size)) = DICTIONARIES.iter().find(|(n, _)| *n == self.dictionary) else {
            return Err((
                "dictionary",
                format!(
                    "expected one of OpenCV's predefined dictionaries ({}), found {:?}",
                    DICTIONARIES.map(|(n, _)| n).join(", "),
                    self.dictionary
                ),
            ));
        };
        for (field, n) in [("squares_x", self.squares_x), ("squares_y", self.squares_y)] {
            if !(3..=64).contains(&n) {
                return Err((field, format!("expected 3 to 64 squares, found {n}")));
            }
        }
        if self.markers() > size {
            return Err((
                "dictionary",
                format!(
                    "{} has {size} markers, a {}x{} board needs {}",
                    self.dictionary,
                    self.squares_x,
                    self.squares_y,
                    self.markers()
                ),
            ));
        }
        if !(self.square_m > 0.002 && self.square_m < 1.0) {
            return Err((
                "square_m",
                format!("expected 0.002 to 1 m, found {}", self.square_m),
            ));
        }
        if !(self.marker_m > 0.0 && self.marker_m < self.square_m) {
            return Err((
                "marker_m",
                format!(
                    "expected a marker smaller than its square ({} m), found {}",
                    self.square_m, self.marker_m
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_board_round_trips_and_counts_its_markers_and_corners() {
        let b = CharucoBoard::new("DICT_5X5_100", [9, 7], 0.05, 0.0375);
        assert_eq!((b.markers(), b.corners()), (31, 48));
        let path = std::env::temp_dir().join(format!("charuco-{}.json", std::process::id()));
        b.save(&path).unwrap();
        assert_eq!(CharucoBoard::load(&path).unwrap(), b);
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn bad_boards_name_the_field() {
        let path = std::env::temp_dir().join(format!("bad-charuco-{}.json", std::process::id()));
        type Case = (fn(&mut CharucoBoard), &'static str);
        let cases: [Case; 5] = [
            (|b| b.dictionary = "DICT_9X9_50".into(), "dictionary"),
            // 31 markers do not fit a dictionary of 30.
            (|b| b.dictionary = "DICT_APRILTAG_16h5".into(), "dictionary"),
            (|b| b.squares_y = 2, "squares_y"),
            (|b| b.marker_m = 0.05, "marker_m"),
            (|b| b.square_m = -1.0, "square_m"),
        ];
        for (edit, field) in cases {
            let mut b = CharucoBoard::new("DICT_5X5_100", [9, 7], 0.05, 0.0375);
            edit(&mut b);
            b.save(&path).unwrap();
            let e = CharucoBoard::load(&path).unwrap_err();
            assert_eq!(e.field, field, "{e}");
        }
        std::fs::remove_file(&path).unwrap();
    }
}
