//! The `[sim]` section.
//!
//! ```toml
//! [sim]
//! task = "bread_on_plate"     # close_drawer | bread_on_plate | bottle_upright
//! instance = "train"          # train | novel | drawn: the object instance set
//! instance_seed = 1000000      # drawn: episode k shows the instance drawn from instance_seed + k
//! split = "train"             # train | held_out: where the objects start
//! distractors = false
//! seed = 1                    # episode k starts from seed + k
//! mode = "lockstep"           # lockstep: one control cycle per command; realtime: wall clock
//! render_hz = 6.0             # realtime: stereo frames per second
//! state_rate_hz = 100.0       # realtime: RobotState per second
//! episode_s = 30.0            # an episode's length at most; then the next one starts
//! episodes = 0                # the service ends after this many episodes (0: never)
//! end_on_success = false      # an episode ends once it has succeeded for success_hold_s
//! success_hold_s = 1.0
//! failure_frames_dir = "target/eval/failures"   # a PNG of each failed episode's last frame
//! lockstep_timeout_ms = 300   # lockstep: advance anyway when no command comes (counted)
//! lockstep_paced = true        # lockstep: no faster than [deployment] control_rate_hz
//! calibration_path = "target/sim/calibration.json"   # written at start
//! summary_path = "target/report/sim.json"            # episode summaries, written at exit
//! ```

use std::path::PathBuf;

use pp_runtime::ServiceSection;
use pp_runtime::config::{FieldError, Validate, check_range};
use pp_runtime::realtime::RealtimeConfig;
use serde::Deserialize;

use crate::scene::Instance;
use crate::tasks::{Split, Task};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    Lockstep,
    Realtime,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskName {
    CloseDrawer,
    BreadOnPlate,
    BottleUpright,
}

impl From<TaskName> for Task {
    fn from(t: TaskName) -> Task {
        match t {
            TaskName::CloseDrawer => Task::CloseDrawer,
            TaskName::BreadOnPlate => Task::BreadOnPlate,
            TaskName::BottleUpright => Task::BottleUpright,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InstanceName {
    Train,
    Novel,
    /// A new instance of the kind each episode (`instance_seed`).
    Drawn,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SplitName {
    Train,
    HeldOut,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    pub task: TaskName,
    #[serde(default = "default_instance")]
    pub instance: InstanceName,
    /// `instance = "drawn"`: episode k shows the instance drawn from `instance_seed + k`
    /// (from `pp_sim::scene::UNSEEN_INSTANCES_FROM` on, instances no model trained on).
    pub instance_seed: Option<u64>,
    #[serde(default = "default_split")]
    pub split: SplitName,
    #[serde(default)]
    pub distractors: bool,
    /// The ArUco calibration board above the table (`pp_sim::board`): `pp-calibrate
    /// --deployment` calibrates the cameras from the live frames.
    #[serde(default)]
    pub board: bool,
    /// The ChArUco board (`pp_sim::charuco`) held before each camera in turn, at each of its
    /// poses for `charuco_hold_s`: `pp-intrinsics --deployment` measures the cameras from the
    /// live frames.
    #[serde(default)]
    pub charuco: bool,
    #[serde(default = "default_charuco_hold_s")]
    pub charuco_hold_s: f64,
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "default_mode")]
    pub mode: Mode,
    #[serde(default = "default_render_hz")]
    pub render_hz: f64,
    #[serde(default = "default_state_rate_hz")]
    pub state_rate_hz: f64,
    #[serde(default = "default_episode_s")]
    pub episode_s: f64,
    #[serde(default = "default_lockstep_timeout_ms")]
    pub lockstep_timeout_ms: f64,
    /// Lockstep cycles no faster than the deployment's `control_rate_hz` (its timing what it
    /// is on the robot); off, as fast as commands come (evaluation runs).
    #[serde(default)]
    pub lockstep_paced: bool,
    /// Episodes to run before the service ends (0: until stopped). Episode k starts from
    /// `seed + k`; every frame carries its episode (`CycleStamps::episode`, k + 1).
    #[serde(default)]
    pub episodes: u32,
    /// An episode that has succeeded for `success_hold_s` ends (an evaluation's episode is
    /// judged when it is over, and its time to success is when that success began).
    #[serde(default)]
    pub end_on_success: bool,
    #[serde(default = "default_success_hold_s")]
    pub success_hold_s: f64,
    /// For each failed episode, a PNG of its last stereo frame with the tracked points and the
    /// predicted robot points drawn on it (the service reads the keypoint and action topics).
    #[serde(default)]
    pub failure_frames_dir: Option<PathBuf>,
    pub calibration_path: Option<PathBuf>,
    pub summary_path: Option<PathBuf>,
    #[serde(default)]
    pub realtime: RealtimeConfig,
}

fn default_instance() -> InstanceName {
    InstanceName::Train
}
fn default_split() -> SplitName {
    SplitName::Train
}
fn default_mode() -> Mode {
    Mode::Lockstep
}
fn default_charuco_hold_s() -> f64 {
    2.0
}
fn default_render_hz() -> f64 {
    6.0
}
fn default_state_rate_hz() -> f64 {
    100.0
}
fn default_episode_s() -> f64 {
    30.0
}

fn default_success_hold_s() -> f64 {
    1.0
}
/// Two control periods: a pipeline in Run answers a frame within milliseconds; one that holds
/// (no new command) still sees the world go on, at about the control rate.
fn default_lockstep_timeout_ms() -> f64 {
    300.0
}

impl SimConfig {
    pub fn task(&self) -> Task {
        self.task.into()
    }

    /// The instance of episode `episode` (from 0).
    pub fn instance(&self, episode: u64) -> Instance {
        match self.instance {
            InstanceName::Train => Instance::Train,
            InstanceName::Novel => Instance::Novel,
            InstanceName::Drawn => Instance::Drawn(self.instance_seed.unwrap_or(0) + episode),
        }
    }

    pub fn split(&self) -> Split {
        match self.split {
            SplitName::Train => Split::Train,
            SplitName::HeldOut => Split::HeldOut,
        }
    }
}

impl Validate for SimConfig {
    fn validate(&self) -> Result<(), FieldError> {
        check_range("render_hz", self.render_hz, 0.5, 60.0)?;
        check_range("state_rate_hz", self.state_rate_hz, 10.0, 1000.0)?;
        check_range("episode_s", self.episode_s, 1.0, 3600.0)?;
        check_range(
            "lockstep_timeout_ms",
            self.lockstep_timeout_ms,
            10.0,
            60_000.0,
        )?;
        check_range("success_hold_s", self.success_hold_s, 0.0, 60.0)?;
        check_range("charuco_hold_s", self.charuco_hold_s, 0.1, 60.0)?;
        match (self.instance, self.instance_seed) {
            (InstanceName::Drawn, None) => {
                return Err(FieldError::new(
                    "instance_seed",
                    "instance = \"drawn\" needs the seed of the first episode's instance",
                ));
            }
            (InstanceName::Train | InstanceName::Novel, Some(_)) => {
                return Err(FieldError::new(
                    "instance_seed",
                    "applies to instance = \"drawn\" only",
                ));
            }
            _ => {}
        }
        self.realtime.validate_nested()
    }
}

impl ServiceSection for SimConfig {
    fn realtime(&self) -> &RealtimeConfig {
        &self.realtime
    }
}
