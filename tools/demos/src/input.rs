//! What the tool reads: a task's directory of demonstrations, as `pp-sim demos` writes it and
//! as a lab records it.
//!
//! ```text
//! <root>/calibration.json                      the cameras (or <task dir>/calibration.json)
//! <root>/<task>/reference/annotation.json      the object points on one reference pair
//! <root>/<task>/<demo>/<camera>.avi            one video per view (.avi, .mp4, .mkv or .mov)
//! <root>/<task>/<demo>/landmarks.json          the hand in 2D per view (the `recorded` hands)
//! ```
//!
//! Every demonstration directory is a subdirectory of the task's other than `reference`, in
//! name order, but for those whose name says `fail` or `ignore` (the reference's convention). The views are the annotation's, in its order; each must be a camera of the
//! calibration. Everything is checked before any frame is processed.

use std::path::{Path, PathBuf};

use pp_geometry::calibration::Calibration;
use pp_geometry::camera::Camera;
use pp_tracker::annotation::Annotation;
use sha2::{Digest, Sha256};
use shared_types::method::VIEWS;

use crate::DemoError;

/// Video containers a demonstration's views may come in.
pub const VIDEO_EXTENSIONS: [&str; 4] = ["avi", "mp4", "mkv", "mov"];

/// A task's demonstrations with their calibration and annotation.
pub struct DemoSet {
    pub task: String,
    pub task_dir: PathBuf,
    pub calibration: Calibration,
    pub calibration_path: PathBuf,
    /// SHA-256 of the calibration file's bytes (stored in the dataset: a policy trained on it
    /// belongs to these cameras).
    pub calibration_sha256: String,
    pub annotation: Annotation,
    pub annotation_path: PathBuf,
    /// The views' cameras, in the annotation's order.
    pub cameras: [Camera; VIEWS],
    pub demos: Vec<DemoDir>,
}

/// One demonstration: its directory and one video per view.
#[derive(Debug, Clone)]
pub struct DemoDir {
    pub name: String,
    pub dir: PathBuf,
    pub videos: [PathBuf; VIEWS],
}

impl DemoSet {
    /// Opens `task_dir`; `calibration` and `annotation` default to the layout above. `task`,
    /// when given, must be the annotation's.
    pub fn open(
        task_dir: &Path,
        calibration: Option<&Path>,
        annotation: Option<&Path>,
        task: Option<&str>,
    ) -> Result<DemoSet, DemoError> {
        if !task_dir.is_dir() {
            return Err(DemoError::input(
                task_dir,
                "not a directory of demonstrations",
            ));
        }
        let calibration_path = match calibration {
            Some(p) => p.to_owned(),
            None => default_calibration(task_dir)?,
        };
        let bytes = std::fs::read(&calibration_path)
            .map_err(|e| DemoError::input(&calibration_path, format!("cannot read: {e}")))?;
        let calibration = Calibration::load(&calibration_path).map_err(|e| {
            DemoError::input(
                &calibration_path,
                strip_path(&e.to_string(), &calibration_path),
            )
        })?;
        let annotation_path = annotation
            .map(Path::to_owned)
            .unwrap_or_else(|| task_dir.join("reference").join("annotation.json"));
        let annotation = Annotation::load(&annotation_path).map_err(|e| {
            DemoError::input(
                &annotation_path,
                strip_path(&e.to_string(), &annotation_path),
            )
        })?;
        if let Some(task) = task
            && task != annotation.task
        {
            return Err(DemoError::input(
                &annotation_path,
                format!(
                    "field `task`: {:?}, but the demonstrations are of {task:?}",
                    annotation.task
                ),
            ));
        }
        if annotation.views.len() != VIEWS {
            return Err(DemoError::input(
                &annotation_path,
                format!(
                    "field `views`: {} views, expected {VIEWS}",
                    annotation.views.len()
                ),
            ));
        }
        let cameras = annotation
            .views
            .iter()
            .map(|v| {
                calibration.camera(&v.camera).cloned().ok_or_else(|| {
                    DemoError::input(
                        &annotation_path,
                        format!(
                            "field `views`: camera {:?} is not in the calibration {} (cameras {:?})",
                            v.camera,
                            calibration_path.display(),
                            calibration.cameras.iter().map(|c| &c.name).collect::<Vec<_>>()
                        ),
                    )
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let cameras: [Camera; VIEWS] = cameras.try_into().expect("VIEWS views");
        let mut dirs: Vec<PathBuf> = std::fs::read_dir(task_dir)
            .map_err(|e| DemoError::input(task_dir, format!("cannot list: {e}")))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                // The reference's convention: a directory named for a failed or ignored
                // demonstration is not one to learn from.
                p.is_dir()
                    && p.file_name().is_some_and(|n| {
                        let n = n.to_string_lossy();
                        n != "reference" && !n.contains("fail") && !n.contains("ignore")
                    })
            })
            .collect();
        dirs.sort();
        if dirs.is_empty() {
            return Err(DemoError::input(
                task_dir,
                "holds no demonstration directory",
            ));
        }
        let demos = dirs
            .into_iter()
            .map(|dir| {
                let videos = cameras
                    .iter()
                    .map(|cam| find_video(&dir, &cam.name))
                    .collect::<Result<Vec<_>, _>>()?;
                Ok(DemoDir {
                    name: dir
                        .file_name()
                        .expect("a directory")
                        .to_string_lossy()
                        .into_owned(),
                    videos: videos.try_into().expect("VIEWS views"),
                    dir,
                })
            })
            .collect::<Result<Vec<_>, DemoError>>()?;
        Ok(DemoSet {
            task: annotation.task.clone(),
            task_dir: task_dir.to_owned(),
            calibration_sha256: hex(&Sha256::digest(&bytes)),
            calibration,
            calibration_path,
            annotation,
            annotation_path,
            cameras,
            demos,
        })
    }

    /// The views' camera names, in order.
    pub fn view_names(&self) -> [&str; VIEWS] {
        std::array::from_fn(|v| self.cameras[v].name.as_str())
    }
}

/// `<task dir>/../calibration.json` (as `pp-sim demos` writes it), else beside the demos.
fn default_calibration(task_dir: &Path) -> Result<PathBuf, DemoError> {
    let candidates = [
        task_dir.parent().map(|p| p.join("calibration.json")),
        Some(task_dir.join("calibration.json")),
    ];
    candidates
        .into_iter()
        .flatten()
        .find(|p| p.is_file())
        .ok_or_else(|| {
            DemoError::input(
                task_dir,
                "no calibration.json beside or above it (give --calibration)",
            )
        })
}

fn find_video(dir: &Path, camera: &str) -> Result<PathBuf, DemoError> {
    VIDEO_EXTENSIONS
        .iter()
        .map(|ext| dir.join(format!("{camera}.{ext}")))
        .find(|p| p.is_file())
        .ok_or_else(|| {
            DemoError::input(
                &dir.join(format!("{camera}.avi")),
                format!(
                    "missing: the video of camera {camera:?} (.{})",
                    VIDEO_EXTENSIONS.join(", .")
                ),
            )
        })
}

/// The loaders' messages start with the path; the error here names it once.
fn strip_path(message: &str, path: &Path) -> String {
    let prefix = format!("{}: ", path.display());
    message.strip_prefix(&prefix).unwrap_or(message).to_owned()
}

pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}
