//! The `[controller]` section: the controller's own rules (the gripper's debounce and wait).
//! The envelope's limits are the `[envelope]` section's (`pp_safety`), shared with the bridge.

use pp_runtime::ServiceSection;
use pp_runtime::config::{FieldError, Validate, check_range};
use pp_runtime::realtime::RealtimeConfig;
use serde::Deserialize;

use crate::envelope::ControllerLimits;
use pp_safety::EnvelopeConfig;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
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
    /// The controller's limits under `envelope`: an action from a capture older than the
    /// deployment's `cycle_deadline` is stale.
    pub fn limits(
        &self,
        envelope: &EnvelopeConfig,
        cycle_deadline: std::time::Duration,
    ) -> ControllerLimits {
        ControllerLimits {
            envelope: envelope.limits(),
            stale_after_ns: cycle_deadline.as_nanos() as u64,
            gripper_debounce_cycles: self.gripper_debounce_cycles,
            gripper_wait_max_ns: (self.gripper_wait_max_ms * 1e6) as u64,
            gripper_open_m: self.gripper_open_m,
        }
    }
}

impl Validate for ControllerConfig {
    fn validate(&self) -> Result<(), FieldError> {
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
