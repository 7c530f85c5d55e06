//! The annotation file: the task's object points, marked once by the user on one reference
//! image per view. JSON, paths relative to the file:
//!
//! ```json
//! {
//!   "format": "pointpolicy-annotation", "version": 1, "task": "bread_on_plate",
//!   "point_names": ["bread_left", "bread_right", "..."],
//!   "groups": [[0, 1, 2, 3, 4, 5], [6, 7, 8, 9]],
//!   "views": [
//!     {"camera": "cam_left",  "image": "cam_left.png",  "points": [[348.4, 215.7], "..."]},
//!     {"camera": "cam_right", "image": "cam_right.png", "points": [[301.0, 198.2], "..."]}
//!   ]
//! }
//! ```
//!
//! One point list per view, in the same order; `camera` names the calibration's camera. `groups`
//! (optional) lists the points of each rigid body (the tracker checks and predicts points by
//! their body); without it, all points form one body. Extra
//! keys (the simulator adds `ground_truth_3d`) are ignored. Every mistake is one line naming the
//! file and the field.

use std::path::{Path, PathBuf};

use serde::Deserialize;

pub const FORMAT: &str = "pointpolicy-annotation";
pub const VERSION: u32 = 1;

/// A mistake in an annotation file: which file, which field, what was wrong.
pub type AnnotationError = pp_geometry::file_error::FileError;

/// One view's reference image and its points (pixels, OpenCV convention).
#[derive(Debug, Clone, PartialEq)]
pub struct ViewAnnotation {
    pub camera: String,
    pub image: PathBuf,
    pub points: Vec<[f64; 2]>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Annotation {
    pub task: String,
    pub point_names: Vec<String>,
    pub views: Vec<ViewAnnotation>,
    pub groups: Vec<Vec<usize>>,
}

#[derive(Deserialize)]
struct FileRepr {
    format: String,
    version: u32,
    task: String,
    point_names: Vec<String>,
    views: Vec<ViewRepr>,
    #[serde(default)]
    groups: Option<Vec<Vec<usize>>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ViewRepr {
    camera: String,
    image: String,
    points: Vec<[f64; 2]>,
}

impl Annotation {
    pub fn load(path: &Path) -> Result<Annotation, AnnotationError> {
        let bytes = std::fs::read(path).map_err(|e| AnnotationError {
            path: path.to_owned(),
            field: String::new(),
            message: format!("cannot read: {e}"),
        })?;
        Annotation::parse(path, &bytes)
    }

    /// An annotation from `bytes`, the contents of `path` (named in errors; its images are
    /// looked for beside it).
    pub fn parse(path: &Path, bytes: &[u8]) -> Result<Annotation, AnnotationError> {
        let err = |field: &str, message: String| AnnotationError {
            path: path.to_owned(),
            field: field.to_owned(),
            message,
        };
        let mut de = serde_json::Deserializer::from_slice(bytes);
        let f: FileRepr = serde_path_to_error::deserialize(&mut de).map_err(|e| {
            let field = e.path().to_string();
            err(
                if field == "." { "" } else { &field },
                e.into_inner().to_string(),
            )
        })?;
        if f.format != FORMAT {
            return Err(err(
                "format",
                format!("expected {FORMAT:?}, found {:?}", f.format),
            ));
        }
        if f.version != VERSION {
            return Err(err(
                "version",
                format!("expected {VERSION}, found {}", f.version),
            ));
        }
        let n = f.point_names.len();
        if n == 0 || n > shared_types::method::MAX_OBJECT_POINTS {
            return Err(err(
                "point_names",
                format!(
                    "expected 1 to {} points, found {n}",
                    shared_types::method::MAX_OBJECT_POINTS
                ),
            ));
        }
        if f.views.len() != shared_types::method::VIEWS {
            return Err(err(
                "views",
                format!(
                    "expected {} views, found {}",
                    shared_types::method::VIEWS,
                    f.views.len()
                ),
            ));
        }
        let dir = path.parent().unwrap_or(Path::new("."));
        let mut views = Vec::new();
        for (i, v) in f.views.into_iter().enumerate() {
            if v.points.len() != n {
                return Err(err(
                    &format!("views[{i}].points"),
                    format!(
                        "expected {n} points (one per name), found {}",
                        v.points.len()
                    ),
                ));
            }
            let (w, h) = (
                shared_types::method::IMAGE_WIDTH as f64,
                shared_types::method::IMAGE_HEIGHT as f64,
            );
            if let Some((j, p)) = v.points.iter().enumerate().find(|(_, p)| {
                !(p[0].is_finite()
                    && p[1].is_finite()
                    && p[0] >= 0.0
                    && p[1] >= 0.0
                    && p[0] < w
                    && p[1] < h)
            }) {
                return Err(err(
                    &format!("views[{i}].points[{j}]"),
                    format!("{p:?} is outside the {w}x{h} image"),
                ));
            }
            let image = dir.join(&v.image);
            if !image.is_file() {
                return Err(err(
                    &format!("views[{i}].image"),
                    format!("{} does not exist", image.display()),
                ));
            }
            views.push(ViewAnnotation {
                camera: v.camera,
                image,
                points: v.points,
            });
        }
        let groups = match f.groups {
            None => vec![(0..n).collect()],
            Some(groups) => {
                let mut seen = vec![false; n];
                for (g, members) in groups.iter().enumerate() {
                    for (k, &i) in members.iter().enumerate() {
                        if i >= n || seen[i] {
                            let why = if i >= n {
                                format!("point {i} does not exist ({n} points)")
                            } else {
                                format!("point {i} is in two groups")
                            };
                            return Err(err(&format!("groups[{g}][{k}]"), why));
                        }
                        seen[i] = true;
                    }
                }
                groups
            }
        };
        Ok(Annotation {
            task: f.task,
            point_names: f.point_names,
            views,
            groups,
        })
    }

    pub fn len(&self) -> usize {
        self.point_names.len()
    }

    pub fn is_empty(&self) -> bool {
        self.point_names.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, text: &str) -> PathBuf {
        std::fs::create_dir_all(dir).unwrap();
        std::fs::write(dir.join("a.png"), b"not read here").unwrap();
        let p = dir.join("annotation.json");
        std::fs::write(&p, text).unwrap();
        p
    }

    fn dir(tag: &str) -> PathBuf {
        std::env::temp_dir().join(format!("pp-annotation-{}-{tag}", std::process::id()))
    }

    const GOOD: &str = r#"{"format":"pointpolicy-annotation","version":1,"task":"t","point_names":["a","b"],
      "views":[{"camera":"l","image":"a.png","points":[[1,2],[3,4]]},{"camera":"r","image":"a.png","points":[[5,6],[7,8]]}]}"#;

    #[test]
    fn a_good_file_loads_with_paths_relative_to_it() {
        let d = dir("good");
        let a = Annotation::load(&write(&d, GOOD)).unwrap();
        assert_eq!(a.len(), 2);
        assert_eq!(a.views[1].points[1], [7.0, 8.0]);
        assert_eq!(a.views[0].image, d.join("a.png"));
        assert_eq!(a.groups, vec![vec![0, 1]], "no groups: one body");
    }

    #[test]
    fn each_mistake_names_the_file_and_field() {
        let d = dir("bad");
        let cases = [
            (
                GOOD.replace(",[3,4]]", "]"),
                "field `views[0].points`: expected 2 points",
            ),
            (
                GOOD.replace("[7,8]", "[700,8]"),
                "field `views[1].points[1]`: [700.0, 8.0] is outside",
            ),
            (
                GOOD.replace("a.png\",\"points\":[[5", "b.png\",\"points\":[[5"),
                "field `views[1].image`",
            ),
            (
                GOOD.replace("\"version\":1", "\"version\":2"),
                "field `version`: expected 1, found 2",
            ),
            (
                GOOD.replace("[[1,2]", "[[1,\"x\"]"),
                "field `views[0].points[0][1]`",
            ),
            ("{".to_owned(), "annotation.json"),
            (
                GOOD.replace("\"views\"", "\"groups\":[[0],[0,1]],\"views\""),
                "field `groups[1][0]`: point 0 is in two groups",
            ),
            (
                GOOD.replace("\"views\"", "\"groups\":[[2]],\"views\""),
                "field `groups[0][0]`: point 2 does not exist",
            ),
        ];
        for (text, want) in cases {
            let e = Annotation::load(&write(&d, &text)).unwrap_err().to_string();
            assert!(
                e.contains("annotation.json") && e.contains(want),
                "{e} (wanted {want})"
            );
        }
        let e = Annotation::load(&d.join("missing.json"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing.json: cannot read"), "{e}");
    }
}
