//! Recorded hand landmarks: the demonstration's `landmarks.json`, as an external hand tracker
//! (or the simulator) writes it. Only the per-view 2D landmarks and their visibility are read;
//! the file's 3D landmarks, where it has them, are ground truth for judging and never used.
//!
//! ```json
//! {"format": "pointpolicy-hand-landmarks", "version": 1, "task": "bread_on_plate",
//!  "fps": 20.0, "views": ["cam_left", "cam_right"], "image_size": [640, 480],
//!  "frames": [{"landmarks_2d": [[[u, v], ...9], [...9]], "visible": [[true, ...9], [...9]]}, ...]}
//! ```
//!
//! A landmark outside its image or unseen has `visible` false (its pixel may be null).

use std::path::{Path, PathBuf};

use pp_geometry::human::HAND_POINTS;
use serde::Deserialize;
use shared_types::method::VIEWS;

use super::{HandLandmarks, ViewHand};
use crate::DemoError;
use crate::input::DemoDir;

pub const FORMAT: &str = "pointpolicy-hand-landmarks";
pub const VERSION: u32 = 1;
pub const FILE_NAME: &str = "landmarks.json";

#[derive(Deserialize)]
struct FileRepr {
    format: String,
    version: u32,
    task: String,
    views: Vec<String>,
    image_size: [u32; 2],
    frames: Vec<FrameRepr>,
}

#[derive(Deserialize)]
struct FrameRepr {
    landmarks_2d: Vec<Vec<[Option<f64>; 2]>>,
    visible: Vec<Vec<bool>>,
}

/// The `recorded` backend.
#[derive(Default)]
pub struct RecordedHands {
    frames: Vec<[Option<ViewHand>; VIEWS]>,
}

impl RecordedHands {
    pub fn new() -> RecordedHands {
        RecordedHands::default()
    }
}

fn load(
    path: &Path,
    task: &str,
    views: [&str; VIEWS],
    frames: usize,
) -> Result<Vec<[Option<ViewHand>; VIEWS]>, DemoError> {
    let bytes =
        std::fs::read(path).map_err(|e| DemoError::input(path, format!("cannot read: {e}")))?;
    parse(path, &bytes, task, views, frames)
}

/// A demonstration's recorded landmarks in `bytes`, read from `path` (named in errors), for
/// the demonstration of `task` seen by `views` in videos of `frames` frames.
pub fn parse(
    path: &Path,
    bytes: &[u8],
    task: &str,
    views: [&str; VIEWS],
    frames: usize,
) -> Result<Vec<[Option<ViewHand>; VIEWS]>, DemoError> {
    let err = |field: &str, message: String| {
        DemoError::input(
            path,
            if field.is_empty() {
                message
            } else {
                format!("field `{field}`: {message}")
            },
        )
    };
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let f: FileRepr = serde_path_to_error::deserialize(&mut de)
        .map_err(|e| err(&e.path().to_string(), e.into_inner().to_string()))?;
    if f.format != FORMAT || f.version != VERSION {
        return Err(err(
            "format",
            format!(
                "expected {FORMAT:?} version {VERSION}, found {:?} version {}",
                f.format, f.version
            ),
        ));
    }
    if f.task != task {
        return Err(err(
            "task",
            format!("{:?}, but the annotation is of {task:?}", f.task),
        ));
    }
    if f.views != views {
        return Err(err(
            "views",
            format!("{:?}, but the annotation's cameras are {views:?}", f.views),
        ));
    }
    if f.image_size != [640, 480] {
        return Err(err(
            "image_size",
            format!("{:?}, the videos are 640x480", f.image_size),
        ));
    }
    if f.frames.len() != frames {
        return Err(err(
            "frames",
            format!("{} frames, but the videos have {frames}", f.frames.len()),
        ));
    }
    f.frames
        .iter()
        .enumerate()
        .map(|(k, fr)| {
            if fr.landmarks_2d.len() != VIEWS || fr.visible.len() != VIEWS {
                return Err(err(
                    &format!("frames[{k}]"),
                    format!("expected {VIEWS} views"),
                ));
            }
            let mut out = [None; VIEWS];
            for v in 0..VIEWS {
                let (px, vis) = (&fr.landmarks_2d[v], &fr.visible[v]);
                if px.len() != HAND_POINTS || vis.len() != HAND_POINTS {
                    return Err(err(
                        &format!("frames[{k}].landmarks_2d[{v}]"),
                        format!("expected {HAND_POINTS} landmarks"),
                    ));
                }
                let mut hand = ViewHand {
                    px: [[0.0; 2]; HAND_POINTS],
                    visible: [false; HAND_POINTS],
                };
                for i in 0..HAND_POINTS {
                    if let [Some(u), Some(w)] = px[i]
                        && vis[i]
                    {
                        if !(u.is_finite() && w.is_finite()) {
                            return Err(err(
                                &format!("frames[{k}].landmarks_2d[{v}][{i}]"),
                                "not a finite pixel".into(),
                            ));
                        }
                        hand.px[i] = [u, w];
                        hand.visible[i] = true;
                    }
                }
                out[v] = hand.visible.iter().any(|&s| s).then_some(hand);
            }
            Ok(out)
        })
        .collect()
}

impl HandLandmarks for RecordedHands {
    fn name(&self) -> &'static str {
        "recorded"
    }

    fn start(
        &mut self,
        demo: &DemoDir,
        task: &str,
        views: [&str; VIEWS],
        frames: usize,
    ) -> Result<(), DemoError> {
        let path: PathBuf = demo.dir.join(FILE_NAME);
        self.frames = load(&path, task, views, frames)?;
        Ok(())
    }

    fn detect(
        &mut self,
        k: usize,
        _images: [&[u8]; VIEWS],
    ) -> Result<[Option<ViewHand>; VIEWS], DemoError> {
        self.frames
            .get(k)
            .copied()
            .ok_or_else(|| DemoError::Model(format!("recorded hands: no frame {k}")))
    }
}
