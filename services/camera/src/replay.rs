//! The `mcap` backend: a recording of `pp-recorder` played back through the pipeline. Each
//! recorded stereo frame is published again with its header (sequence, cycle mark, flags,
//! capture stamps, episode), and before it the recorded robot states up to its capture time and
//! the first one after (the tracker interpolates the arm between the two around a capture), so
//! the tracker sees what it saw live. What the lockstep waits for is in `main.rs` (`Playback`).

use std::path::{Path, PathBuf};

use opencv::core::Mat;
use opencv::imgcodecs;
use opencv::prelude::*;
use pp_recorder::replay::{RecordedFrame, RecordedRun};
use shared_types::method::{IMAGE_HEIGHT, IMAGE_WIDTH, VIEWS};
use shared_types::{RobotState, StereoFrame};

use crate::config::{McapConfig, ReplayFrames};
use crate::file::bgr_into_rgb;

pub struct Replay {
    frames: Vec<RecordedFrame>,
    robot: Vec<RobotState>,
    next_frame: usize,
    next_state: usize,
    bgr: Mat,
}

impl Replay {
    /// Reads the recording; an unreadable one, or one without a frame to play, is an error
    /// naming the file.
    pub fn open(cfg: &McapConfig) -> Result<Replay, String> {
        let path = recording(Path::new(&cfg.path))?;
        let run = RecordedRun::read(&path).map_err(|e| e.to_string())?;
        tracing::info!(path = %path.display(), "recording read");
        if let Some(first) = &run.first_undecodable {
            tracing::warn!(path = %path.display(), skipped = run.undecodable, %first,
                "messages that do not decode were skipped");
        }
        if let Some(why) = &run.truncated {
            tracing::warn!(path = %path.display(), %why, "the recording ends early: replayed to its last whole chunk");
        }
        let recorded = run.frames.len();
        let frames: Vec<RecordedFrame> = match cfg.frames {
            ReplayFrames::All => run.frames,
            ReplayFrames::Tracked => run.frames.into_iter().filter(|f| f.tracked).collect(),
        };
        if frames.is_empty() {
            return Err(format!(
                "{}: no stereo frame to replay ({recorded} recorded, frames = {:?}; a recording made before /camera/frame was written has none)",
                path.display(),
                cfg.frames
            ));
        }
        if cfg.robot_state && run.robot.is_empty() {
            return Err(format!(
                "{}: no robot state recorded (set robot_state = false where a bridge runs)",
                path.display()
            ));
        }
        Ok(Replay {
            frames,
            robot: if cfg.robot_state {
                run.robot
            } else {
                Vec::new()
            },
            next_frame: 0,
            next_state: 0,
            bgr: Mat::default(),
        })
    }

    pub fn frames(&self) -> usize {
        self.frames.len()
    }

    pub fn robot_states(&self) -> usize {
        self.robot.len()
    }

    pub fn done(&self) -> bool {
        self.next_frame >= self.frames.len()
    }

    /// The robot states published before the first frame (to send again with it: a tracker
    /// that subscribed late got only the newest, and only once the topic next published).
    pub fn states_of_first(&self) -> &[RobotState] {
        &self.robot[..self.states_end(0)]
    }

    /// The robot states to publish before the next frame: those captured up to it and the
    /// first after it; each state once, in time order.
    pub fn states_before_next(&mut self) -> &[RobotState] {
        let end = self.states_end(self.next_frame).max(self.next_state);
        let from = self.next_state;
        self.next_state = end;
        &self.robot[from..end]
    }

    /// One past the last state frame `k` needs: the first captured after it (the tracker
    /// interpolates between the two around a capture).
    fn states_end(&self, k: usize) -> usize {
        let Some(frame) = self.frames.get(k) else {
            return self.next_state;
        };
        let t = frame.header.stamps.t_capture_latest_ns();
        let after = self.robot.partition_point(|s| s.t_ns <= t);
        (after + 1).min(self.robot.len())
    }

    /// Fills `frame` with the next recorded frame (views decoded) and moves on. Returns its
    /// `(cycle_epoch, frame_seq)`, the name the tracker's points of it carry.
    pub fn fill_next(&mut self, frame: &mut StereoFrame) -> Result<(u64, u64), String> {
        let recorded = &self.frames[self.next_frame];
        self.next_frame += 1;
        let h = &recorded.header;
        for v in 0..VIEWS {
            // A header over the recorded bytes: no copy before decoding.
            let data = Mat::from_slice(&recorded.views[v])
                .map_err(|e| format!("frame {} view {v}: {e}", h.frame_seq))?;
            imgcodecs::imdecode_to(&data, imgcodecs::IMREAD_COLOR, &mut self.bgr)
                .map_err(|e| format!("frame {} view {v}: {e}", h.frame_seq))?;
            if (self.bgr.cols() as usize, self.bgr.rows() as usize) != (IMAGE_WIDTH, IMAGE_HEIGHT) {
                return Err(format!(
                    "frame {} view {v}: a {} image of {}x{}, the pipeline takes {IMAGE_WIDTH}x{IMAGE_HEIGHT}",
                    h.frame_seq,
                    recorded.format,
                    self.bgr.cols(),
                    self.bgr.rows()
                ));
            }
            bgr_into_rgb(&self.bgr, &mut frame.images[v])
                .map_err(|e| format!("frame {} view {v}: {e}", h.frame_seq))?;
        }
        frame.header = *h;
        frame.header.stamps.t_camera_publish_ns = pp_runtime::monotonic_ns();
        Ok((h.stamps.cycle_epoch, h.frame_seq))
    }
}

/// `path` itself, or where it is a folder (the recorder's), its newest `.mcap` file.
fn recording(path: &Path) -> Result<PathBuf, String> {
    if !path.is_dir() {
        return Ok(path.to_owned());
    }
    let newest = std::fs::read_dir(path)
        .map_err(|e| format!("{}: {e}", path.display()))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().extension().is_some_and(|x| x == "mcap"))
        .filter_map(|e| Some((e.metadata().ok()?.modified().ok()?, e.path())))
        .max();
    newest
        .map(|(_, p)| p)
        .ok_or_else(|| format!("{}: a folder without a .mcap recording", path.display()))
}
