//! The `[franka-bridge]` section.

use pp_runtime::ServiceSection;
use pp_runtime::config::{FieldError, Validate, check_range, required};
use pp_runtime::realtime::RealtimeConfig;
use serde::Deserialize;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    Loopback,
    Fci,
    /// The simulator's hand (`pp-sim`), over the deployment's `sim_*` topics.
    Sim,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeConfig {
    #[serde(default = "default_backend")]
    pub backend: Backend,
    /// RobotState publication rate (DESIGN 3: at least 100 Hz).
    #[serde(default = "default_state_hz")]
    pub state_rate_hz: f64,
    /// No valid command or verdict for this long: hold (DESIGN 5).
    #[serde(default = "default_deadman")]
    pub deadman_ms: f64,
    /// A command the controller sent longer ago than this is refused (not followed, not a
    /// sign of life for the dead-man timer).
    #[serde(default = "default_max_command_age")]
    pub max_command_age_ms: f64,
    /// A Run verdict the watchdog sent longer ago than this is not taken (the last verdict of
    /// a watchdog that died stays on the topic for subscribers that join).
    #[serde(default = "default_max_command_age")]
    pub max_verdict_age_ms: f64,
    /// Start pose of the loopback arm: position, metres; the gripper points down.
    #[serde(default = "default_home")]
    pub home_position_m: [f64; 3],
    /// Loopback arm speed limits.
    #[serde(default = "default_speed")]
    pub max_speed_m_s: f64,
    #[serde(default = "default_rate")]
    pub max_rate_rad_s: f64,
    /// The `fci` backend's robot (required with `backend = "fci"`).
    #[serde(default)]
    pub fci: Option<crate::fci::FciConfig>,
    #[serde(default)]
    pub realtime: RealtimeConfig,
}

fn default_backend() -> Backend {
    Backend::Loopback
}
fn default_state_hz() -> f64 {
    100.0
}
fn default_deadman() -> f64 {
    500.0
}
fn default_max_command_age() -> f64 {
    // The controller's command reaches the bridge in well under a millisecond; a loaded
    // machine's scheduling adds tens. Past this, a control period has gone by.
    150.0
}
fn default_home() -> [f64; 3] {
    [0.5, 0.0, 0.35]
}
fn default_speed() -> f64 {
    0.3
}
fn default_rate() -> f64 {
    1.0
}

/// The arm `backend` names, with the section it needs.
#[derive(Debug, Clone, Copy)]
pub enum Arm<'a> {
    Loopback,
    Sim,
    Fci(&'a crate::fci::FciConfig),
}

impl BridgeConfig {
    /// The bridge's limits under `envelope`; `cycle_deadline` is the deployment's.
    pub fn limits(
        &self,
        envelope: &pp_safety::EnvelopeConfig,
        cycle_deadline: std::time::Duration,
    ) -> crate::BridgeLimits {
        crate::BridgeLimits {
            deadman_ns: (self.deadman_ms * 1e6) as u64,
            max_command_age_ns: (self.max_command_age_ms * 1e6) as u64,
            cycle_deadline_ns: cycle_deadline.as_nanos() as u64,
            max_verdict_age_ns: (self.max_verdict_age_ms * 1e6) as u64,
            run_valid_ns: envelope.run_valid_ns(),
            envelope: envelope.limits(),
        }
    }

    /// The configured arm and its section; the error names the missing section.
    pub fn arm(&self) -> Result<Arm<'_>, FieldError> {
        Ok(match self.backend {
            Backend::Loopback => Arm::Loopback,
            Backend::Sim => Arm::Sim,
            Backend::Fci => Arm::Fci(required(
                &self.fci,
                "fci",
                "expected an [franka-bridge.fci] section with `host` for backend \"fci\"",
            )?),
        })
    }
}

impl Validate for BridgeConfig {
    fn validate(&self) -> Result<(), FieldError> {
        check_range("state_rate_hz", self.state_rate_hz, 100.0, 1000.0)?;
        check_range("deadman_ms", self.deadman_ms, 20.0, 5000.0)?;
        check_range("max_command_age_ms", self.max_command_age_ms, 5.0, 1000.0)?;
        check_range("max_verdict_age_ms", self.max_verdict_age_ms, 5.0, 1000.0)?;
        check_range("max_speed_m_s", self.max_speed_m_s, 0.0, 2.0)?;
        check_range("max_rate_rad_s", self.max_rate_rad_s, 0.0, 2.5)?;
        self.arm()?;
        if let Some(f) = &self.fci {
            if f.host.is_empty() {
                return Err(FieldError::new("fci.host", "expected the robot's address"));
            }
            for (name, l) in [
                ("fci.limits", f.limits),
                ("fci.rotation_limits", f.rotation_limits),
            ] {
                if l.iter().any(|v| !v.is_finite() || *v <= 0.0) {
                    return Err(FieldError::new(
                        name,
                        format!(
                            "expected three positive numbers (velocity, acceleration, jerk), found {l:?}"
                        ),
                    ));
                }
            }
            check_range("fci.state_timeout_ms", f.state_timeout_ms, 5.0, 1000.0)?;
            check_range(
                "fci.loop_priority",
                f.loop_priority,
                1,
                pp_runtime::realtime::MAX_FIFO_PRIORITY,
            )?;
            // FR3 Cartesian limits (FR3 datasheet / libfranka): 3 m/s, 9 m/s^2, 4500 m/s^3;
            // rotation 2.5 rad/s, 17 rad/s^2, 8500 rad/s^3.
            check_range("fci.limits[0]", f.limits[0], 0.0, 3.0)?;
            check_range("fci.limits[1]", f.limits[1], 0.0, 9.0)?;
            check_range("fci.limits[2]", f.limits[2], 0.0, 4500.0)?;
            check_range("fci.rotation_limits[0]", f.rotation_limits[0], 0.0, 2.5)?;
            check_range("fci.rotation_limits[1]", f.rotation_limits[1], 0.0, 17.0)?;
            check_range("fci.rotation_limits[2]", f.rotation_limits[2], 0.0, 8500.0)?;
            // Collision thresholds: above the arm's own motion (a few N m), well below its
            // joint torque limits (87 N m on joints 1-4, 12 N m on 5-7).
            for (i, v) in f.collision.joint_torque_nm.iter().enumerate() {
                check_range(
                    &format!("fci.collision.joint_torque_nm[{i}]"),
                    *v,
                    1.0,
                    87.0,
                )?;
            }
            for (i, v) in f.collision.cartesian.iter().enumerate() {
                check_range(&format!("fci.collision.cartesian[{i}]"), *v, 1.0, 100.0)?;
            }
            // FR3 payload: 3 kg.
            check_range("fci.load.mass_kg", f.load.mass_kg, 0.0, 3.0)?;
            for (i, v) in f.load.center_of_mass_m.iter().enumerate() {
                check_range(&format!("fci.load.center_of_mass_m[{i}]"), *v, -0.5, 0.5)?;
            }
            for (i, v) in f.load.inertia_kg_m2.iter().enumerate() {
                check_range(&format!("fci.load.inertia_kg_m2[{i}]"), *v, -1.0, 1.0)?;
            }
            if let Some(h) = &f.hand {
                // Franka Hand: 0.1 m/s at most, 70 N continuous grasp force.
                check_range("fci.hand.speed_m_s", h.speed_m_s, 0.001, 0.1)?;
                check_range("fci.hand.force_n", h.force_n, 1.0, 70.0)?;
            }
            check_range(
                "fci.max_turn_from_start_rad",
                f.max_turn_from_start_rad,
                0.05,
                std::f64::consts::PI,
            )?;
        }
        for (i, c) in self.home_position_m.iter().enumerate() {
            check_range(&format!("home_position_m[{i}]"), *c, -1.5, 1.5)?;
        }
        self.realtime.validate_nested()
    }
}

impl ServiceSection for BridgeConfig {
    fn realtime(&self) -> &RealtimeConfig {
        &self.realtime
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fci::{FciRealtime, Tracking};
    use pp_runtime::config::ConfigFile;

    fn bridge(fci: &str) -> Result<BridgeConfig, pp_runtime::config::ConfigError> {
        let text = format!(
            "[deployment]\nname = \"t\"\n[franka-bridge]\nbackend = \"fci\"\n[franka-bridge.fci]\nhost = \"172.16.0.2\"\n{fci}"
        );
        ConfigFile::parse(std::path::Path::new("cell.toml"), &text)?.section("franka-bridge")
    }

    #[test]
    fn the_fci_modes_are_words_of_their_own_and_a_wrong_one_is_named() {
        let c = bridge("").unwrap();
        let f = c.fci.unwrap();
        assert_eq!(
            (f.realtime, f.tracking),
            (FciRealtime::Enforce, Tracking::Robot)
        );
        let f = bridge("realtime = \"ignore\"\ntracking = \"impedance\"\n")
            .unwrap()
            .fci
            .unwrap();
        assert_eq!(
            (f.realtime, f.tracking),
            (FciRealtime::Ignore, Tracking::Impedance)
        );
        for (line, key) in [
            ("realtime = \"sometimes\"", "franka-bridge.fci.realtime"),
            ("tracking = \"torque\"", "franka-bridge.fci.tracking"),
        ] {
            let e = bridge(line).unwrap_err().to_string();
            assert!(e.starts_with("cell.toml: ") && e.contains(key), "{e}");
            assert!(!e.contains('\n'), "one line: {e}");
        }
    }

    #[test]
    fn the_fci_arm_carries_its_section_and_without_it_the_section_is_named() {
        let c = bridge("").unwrap();
        assert!(matches!(c.arm().unwrap(), Arm::Fci(f) if f.host == "172.16.0.2"));
        let text = "[deployment]\nname = \"t\"\n[franka-bridge]\nbackend = \"fci\"\n";
        let e = ConfigFile::parse(std::path::Path::new("cell.toml"), text)
            .unwrap()
            .section::<BridgeConfig>("franka-bridge")
            .unwrap_err();
        assert_eq!(e.key.as_deref(), Some("franka-bridge.fci"), "{e}");
    }

    #[test]
    fn every_limit_of_the_fci_section_is_range_checked_with_its_key_named() {
        for (line, key) in [
            (
                "rotation_limits = [9.0, 1.0, 20.0]",
                "fci.rotation_limits[0]",
            ),
            (
                "[franka-bridge.fci.collision]\njoint_torque_nm = [20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 500.0]",
                "fci.collision.joint_torque_nm[6]",
            ),
            (
                "[franka-bridge.fci.load]\nmass_kg = 12.0",
                "fci.load.mass_kg",
            ),
            (
                "[franka-bridge.fci.hand]\nhost = \"h\"\nforce_n = 140.0",
                "fci.hand.force_n",
            ),
            (
                "max_turn_from_start_rad = 7.0",
                "fci.max_turn_from_start_rad",
            ),
        ] {
            let e = bridge(line).unwrap_err().to_string();
            assert!(e.contains(key), "{line}: {e}");
            assert!(!e.contains('\n'), "one line: {e}");
        }
        let c = bridge("").unwrap().fci.unwrap();
        assert_eq!(
            c.collision.joint_torque_nm[0], 20.0,
            "libfranka's example values"
        );
        assert_eq!(c.load.mass_kg, 0.0);
    }
}
