//! The `[envelope]` section: the one place the envelope's limits and the life of a Run verdict
//! are configured. The controller and the bridge read the same section.

use pp_runtime::config::{FieldError, Validate, check_range};
use serde::Deserialize;

use crate::envelope::{ARM_READ_SLACK_M, ARM_READ_SLACK_RAD, EnvelopeLimits};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvelopeConfig {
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
    /// Largest distance of a target from where the arm is measured, metres: a target the arm
    /// has not followed is no base for the next step.
    #[serde(default = "default_from_arm")]
    pub max_from_arm_m: f64,
    /// Largest rotation of a target from the arm's measured orientation, radians.
    #[serde(default = "default_turn_from_arm")]
    pub max_turn_from_arm_rad: f64,
    /// A Run verdict lets targets through for this long after it arrives, milliseconds; the
    /// watchdog sends one at least every 20 ms (`[watchdog] verdict_hz` >= 50), so the default
    /// is five verdict periods at the slowest.
    #[serde(default = "default_run_valid")]
    pub run_valid_ms: f64,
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
fn default_from_arm() -> f64 {
    // Three steps: the arm follows each target within a cycle on its jerk-limited profile
    // and lags by under a step while it moves.
    0.15
}
fn default_turn_from_arm() -> f64 {
    0.6
}
fn default_run_valid() -> f64 {
    100.0
}

impl Default for EnvelopeConfig {
    fn default() -> Self {
        EnvelopeConfig {
            workspace_min_m: default_min(),
            workspace_max_m: default_max(),
            max_translation_step_m: default_step(),
            max_rotation_step_rad: default_rot(),
            max_from_arm_m: default_from_arm(),
            max_turn_from_arm_rad: default_turn_from_arm(),
            run_valid_ms: default_run_valid(),
        }
    }
}

impl EnvelopeConfig {
    pub fn limits(&self) -> EnvelopeLimits {
        EnvelopeLimits {
            workspace_min_m: self.workspace_min_m,
            workspace_max_m: self.workspace_max_m,
            max_translation_step_m: self.max_translation_step_m,
            max_rotation_step_rad: self.max_rotation_step_rad,
            max_from_arm_m: self.max_from_arm_m,
            max_turn_from_arm_rad: self.max_turn_from_arm_rad,
        }
    }

    pub fn run_valid_ns(&self) -> u64 {
        (self.run_valid_ms * 1e6) as u64
    }
}

impl Validate for EnvelopeConfig {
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
        // Below twice the read slack, a step from the arm would be clamped to nothing.
        check_range(
            "max_translation_step_m",
            self.max_translation_step_m,
            2.0 * ARM_READ_SLACK_M,
            0.2,
        )?;
        check_range(
            "max_rotation_step_rad",
            self.max_rotation_step_rad,
            2.0 * ARM_READ_SLACK_RAD,
            1.0,
        )?;
        // At least a step (and the read slack) from the arm: else the arm could not move.
        check_range(
            "max_from_arm_m",
            self.max_from_arm_m,
            self.max_translation_step_m + ARM_READ_SLACK_M,
            0.5,
        )?;
        check_range(
            "max_turn_from_arm_rad",
            self.max_turn_from_arm_rad,
            self.max_rotation_step_rad + ARM_READ_SLACK_RAD,
            2.0,
        )?;
        check_range("run_valid_ms", self.run_valid_ms, 40.0, 500.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pp_runtime::config::ConfigFile;

    fn section(text: &str) -> Result<EnvelopeConfig, pp_runtime::config::ConfigError> {
        let text = format!("[deployment]\nname = \"t\"\n[envelope]\n{text}");
        ConfigFile::parse(std::path::Path::new("cell.toml"), &text)?.section("envelope")
    }

    #[test]
    fn the_defaults_are_valid_and_a_bound_below_a_step_is_named() {
        let c = section("").unwrap();
        assert_eq!(c.limits(), EnvelopeConfig::default().limits());
        let e = section("max_translation_step_m = 0.1\nmax_from_arm_m = 0.08\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("envelope.max_from_arm_m"), "{e}");
        assert!(!e.contains('\n'), "one line: {e}");
        let e = section("run_valid_ms = 1000\n").unwrap_err().to_string();
        assert!(e.contains("envelope.run_valid_ms"), "{e}");
    }
}
