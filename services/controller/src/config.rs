//! The `[controller]` section: the safety envelope's limits.

use pp_runtime::ServiceSection;
use pp_runtime::config::{FieldError, Validate, check_range};
use pp_runtime::realtime::RealtimeConfig;
use serde::Deserialize;

use crate::envelope::EnvelopeLimits;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Workspace box in the base frame, metres.
    #[serde(default = "default_min")]
    pub workspace_min_m: [f64; 3],
    #[serde(default = "default_max")]
    pub workspace_max_m: [f64; 3],
    /// Largest translation between two consecutive targets (one cycle), metres.
    #[serde(default = "default_step")]
    pub max_translation_step_m: f64,
    /// Largest rotation between two consecutive targets, radians.
    #[serde(default = "default_rot")]
    pub max_rotation_step_rad: f64,
    /// Consecutive actions that must ask for a gripper change before it is sent.
    #[serde(default = "default_debounce")]
    pub gripper_debounce_cycles: u32,
    /// After a gripper change the arm holds its target until the gripper reports it is there,
    /// for this long at most (0: the arm does not wait). The Franka Hand takes about 0.5 s
    /// from open to closed on a 5 cm object.
    #[serde(default = "default_gripper_wait")]
    pub gripper_wait_max_ms: f64,
    /// Width from which an opening gripper counts as open, metres (the Franka Hand opens to
    /// 0.08).
    #[serde(default = "default_gripper_open")]
    pub gripper_open_m: f64,
    #[serde(default)]
    pub realtime: RealtimeConfig,
}

fn default_min() -> [f64; 3] {
    [0.25, -0.35, 0.05]
}
fn default_max() -> [f64; 3] {
    [0.75, 0.35, 0.65]
}
fn default_step() -> f64 {
    0.05
}
fn default_rot() -> f64 {
    0.3
}
fn default_debounce() -> u32 {
    2
}
fn default_gripper_wait() -> f64 {
    2000.0
}
fn default_gripper_open() -> f64 {
    0.07
}

impl ControllerConfig {
    /// The envelope's limits: an action from a capture older than the deployment's
    /// `cycle_deadline` is stale.
    pub fn limits(&self, cycle_deadline: std::time::Duration) -> EnvelopeLimits {
        EnvelopeLimits {
            workspace_min_m: self.workspace_min_m,
            workspace_max_m: self.workspace_max_m,
            max_translation_step_m: self.max_translation_step_m,
            max_rotation_step_rad: self.max_rotation_step_rad,
            stale_after_ns: cycle_deadline.as_nanos() as u64,
            gripper_debounce_cycles: self.gripper_debounce_cycles,
            gripper_wait_max_ns: (self.gripper_wait_max_ms * 1e6) as u64,
            gripper_open_m: self.gripper_open_m,
        }
    }
}

impl Validate for ControllerConfig {
    fn validate(&self) -> Result<(), FieldError> {
        for i in 0..3 {
            check_range(
                &format!("workspace_min_m[{i}]"),
                self.workspace_min_m[i],
                -1.5,
                1.5,
            )?;
            check_range(
                &format!("workspace_max_m[{i}]"),
                self.workspace_max_m[i],
                self.workspace_min_m[i],
                1.5,
            )?;
        }
        check_range(
            "max_translation_step_m",
            self.max_translation_step_m,
            0.0,
            0.2,
        )?;
        check_range(
            "max_rotation_step_rad",
            self.max_rotation_step_rad,
            0.0,
            1.0,
        )?;
        check_range(
            "gripper_debounce_cycles",
            self.gripper_debounce_cycles,
            1,
            60,
        )?;
        check_range(
            "gripper_wait_max_ms",
            self.gripper_wait_max_ms,
            0.0,
            10_000.0,
        )?;
        check_range("gripper_open_m", self.gripper_open_m, 0.0, 0.1)?;
        self.realtime.validate_nested()
    }
}

impl ServiceSection for ControllerConfig {
    fn realtime(&self) -> &RealtimeConfig {
        &self.realtime
    }
}
