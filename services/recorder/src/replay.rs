//! Reading a recording back: the stereo frames (header and both views, still compressed) and
//! the robot states, for the camera's `mcap` backend to publish again, and the tracked frames
//! for a reader that compares runs.
//!
//! The whole file is read at start (a replay is an offline check; a minute of 30 fps JPEG views
//! is about 200 MB). A file that ends inside a chunk (a recorder killed mid-run) is read up to
//! its last whole chunk, and says so in [`RecordedRun::truncated`].

use std::collections::HashSet;
use std::path::Path;

use foxglove::Decode;
use foxglove::schemas::CompressedImage;
use shared_types::method::VIEWS;
use shared_types::{NO_CYCLE, RobotState, StereoHeader};

use crate::messages::{CameraFrame, Cycle, Robot};
use crate::topics;

/// A recorded stereo frame.
#[derive(Debug, Clone)]
pub struct RecordedFrame {
    pub header: StereoHeader,
    /// Each view as recorded (`format`: "jpeg" or "png").
    pub views: [Vec<u8>; VIEWS],
    pub format: String,
    /// The live tracker published a KeypointFrame for it (it was not dropped on the way).
    pub tracked: bool,
}

#[derive(Debug, Default)]
pub struct RecordedRun {
    /// In the order the camera published them.
    pub frames: Vec<RecordedFrame>,
    /// In time order.
    pub robot: Vec<RobotState>,
    /// Every KeypointFrame the live tracker published, in order.
    pub tracked: Vec<Cycle>,
    /// Headers whose views are missing (the recorder stopped between them).
    pub incomplete: usize,
    /// Why reading stopped before the file's end, where it did.
    pub truncated: Option<String>,
    /// Messages of the topics read that did not decode, skipped; the first one's reason.
    pub undecodable: usize,
    pub first_undecodable: Option<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{path}: {message}")]
    File { path: String, message: String },
}

impl RecordedRun {
    pub fn read(path: &Path) -> Result<RecordedRun, ReadError> {
        let bytes = std::fs::read(path).map_err(|e| ReadError::File {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::parse(path, &bytes)
    }

    /// The recording in `bytes`, read from `path` (named in errors).
    pub fn parse(path: &Path, bytes: &[u8]) -> Result<RecordedRun, ReadError> {
        let fail = |message: String| ReadError::File {
            path: path.display().to_string(),
            message,
        };
        let options = mcap::read::Options::IgnoreEndMagic.into();
        // Only what is whole: mcap allocates whatever a length it reads says.
        let (readable, cut) = crate::prescan::readable_prefix(bytes);
        let stream = mcap::MessageStream::new_with_options(&bytes[..readable], options)
            .map_err(|e| fail(format!("not an MCAP file one can read: {e}")))?;
        let image_topics = topics::per_view("image");
        let mut run = RecordedRun::default();
        // Views still wanted by the newest header.
        let mut pending: Option<(RecordedFrame, [bool; VIEWS])> = None;
        for (read, message) in stream.enumerate() {
            let m = match message {
                Ok(m) => m,
                Err(e) if read > 0 => {
                    run.truncated = Some(e.to_string());
                    break;
                }
                Err(e) => return Err(fail(format!("not an MCAP file one can read: {e}"))),
            };
            let topic = m.channel.topic.as_str();
            // A message that does not decode (a NaN the frame held is JSON's null, which reads
            // back as no number; a damaged file) is skipped and counted: one bad frame does
            // not make the rest of the recording unreadable.
            let mut skip = |e: &dyn std::fmt::Display| {
                run.undecodable += 1;
                run.first_undecodable.get_or_insert_with(|| {
                    format!("a {topic} message at log time {}: {e}", m.log_time)
                });
            };
            if topic == topics::CAMERA_FRAME {
                if pending.take().is_some() {
                    run.incomplete += 1;
                }
                let h: CameraFrame = match serde_json::from_slice(&m.data) {
                    Ok(h) => h,
                    Err(e) => {
                        skip(&e);
                        continue;
                    }
                };
                let header = StereoHeader {
                    frame_seq: h.frame_seq,
                    cycle_id: h.cycle_id,
                    stamps: (&h.stamps).into(),
                    view_flags: h.view_flags,
                    width: shared_types::method::IMAGE_WIDTH as u32,
                    height: shared_types::method::IMAGE_HEIGHT as u32,
                };
                let frame = RecordedFrame {
                    header,
                    views: Default::default(),
                    format: String::new(),
                    tracked: false,
                };
                pending = Some((frame, [false; VIEWS]));
            } else if let Some(v) = image_topics.iter().position(|t| t == topic) {
                // Views without a header are from a recording made before headers were written.
                let Some((frame, got)) = pending.as_mut() else {
                    continue;
                };
                let image = match CompressedImage::decode(&m.data[..]) {
                    Ok(i) => i,
                    Err(e) => {
                        skip(&e);
                        continue;
                    }
                };
                frame.views[v] = image.data.to_vec();
                frame.format = image.format;
                got[v] = true;
                if got.iter().all(|g| *g) {
                    run.frames.push(pending.take().expect("pending").0);
                }
            } else if topic == topics::ROBOT_STATE {
                match serde_json::from_slice::<Robot>(&m.data) {
                    Ok(r) => run.robot.push(r.to_state(REPLAY_EPOCH)),
                    Err(e) => skip(&e),
                }
            } else if topic == topics::TRACKER_CYCLE {
                match serde_json::from_slice(&m.data) {
                    Ok(c) => run.tracked.push(c),
                    Err(e) => skip(&e),
                }
            }
        }
        if cut.is_some() {
            run.truncated = cut;
        }
        run.incomplete += usize::from(pending.is_some());
        run.robot.sort_by_key(|s| s.t_ns);
        let tracked: HashSet<(u64, u64)> = run
            .tracked
            .iter()
            .map(|c| (c.stamps.cycle_epoch, c.frame_seq))
            .collect();
        for f in &mut run.frames {
            f.tracked = tracked.contains(&(f.header.stamps.cycle_epoch, f.header.frame_seq));
        }
        Ok(run)
    }

    /// Frames that start a control cycle.
    pub fn cycles(&self) -> usize {
        self.frames
            .iter()
            .filter(|f| f.header.cycle_id != NO_CYCLE)
            .count()
    }
}

/// The bridge epoch replayed states carry (the recording does not keep the bridge's).
pub const REPLAY_EPOCH: u64 = 1;
