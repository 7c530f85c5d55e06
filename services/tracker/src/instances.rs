//! Several annotated instances of a task's objects (a user annotates a new object once, on a
//! reference pair of its own): on an episode's first frame every instance's tracker places its
//! points by correspondence with its own reference, and the one whose placed points look most
//! like its reference (the mean correlation of their reference patches with the frame) follows
//! the episode; the others are set aside until the next one. Counting placed points does not
//! tell: the matches around a body (the cabinet, the table) place another instance's points as
//! well.

use std::path::{Path, PathBuf};

use shared_types::TrackingStatus;

use crate::objects::{ObjectReport, ObjectTracker};
use crate::occluder::Hand;
use crate::tracking::VisionError;

pub struct InstanceChoice {
    candidates: Vec<(PathBuf, ObjectTracker)>,
    chosen: Option<usize>,
}

impl InstanceChoice {
    /// `candidates`: each instance's annotation file and its tracker; at least one.
    pub fn new(candidates: Vec<(PathBuf, ObjectTracker)>) -> InstanceChoice {
        assert!(!candidates.is_empty(), "at least one annotated instance");
        let chosen = (candidates.len() == 1).then_some(0);
        InstanceChoice { candidates, chosen }
    }

    /// A new episode: every instance starts again, and the choice is made anew.
    pub fn restart(&mut self) {
        for (_, t) in &mut self.candidates {
            t.restart();
        }
        self.chosen = (self.candidates.len() == 1).then_some(0);
    }

    /// The annotation of the instance being followed, once chosen.
    pub fn chosen(&self) -> Option<&Path> {
        self.chosen.map(|i| self.candidates[i].0.as_path())
    }

    /// Processes one stereo pair (see [`ObjectTracker::process`]).
    pub fn process(
        &mut self,
        images: [&[u8]; 2],
        hand: Option<&Hand>,
    ) -> Result<&ObjectReport, VisionError> {
        if let Some(i) = self.chosen {
            return self.candidates[i].1.process(images, hand);
        }
        let mut best: Option<(usize, f32)> = None;
        for (i, (_, tracker)) in self.candidates.iter_mut().enumerate() {
            if tracker.process(images, hand)?.status == TrackingStatus::Initialising {
                continue;
            }
            let score = tracker.resemblance()?;
            if best.is_none_or(|(_, b)| score > b) {
                best = Some((i, score));
            }
        }
        match best {
            Some((i, score)) => {
                self.chosen = Some(i);
                tracing::info!(instance = %self.candidates[i].0.display(), resemblance = score, "instance chosen");
                // Its report of this frame (the trackers keep their last).
                Ok(self.candidates[i].1.last_report())
            }
            None => Ok(self.candidates[0].1.last_report()),
        }
    }
}
