//! The `[watchdog]` section.

use pp_runtime::ServiceSection;
use pp_runtime::config::{FieldError, Validate, check_range};
use pp_runtime::realtime::RealtimeConfig;
use serde::Deserialize;
use shared_types::ServiceId;

use crate::judge::JudgeLimits;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WatchdogConfig {
    /// Services whose heartbeat must be fresh for Run.
    #[serde(default = "default_services")]
    pub services: Vec<String>,
    #[serde(default = "default_hb_timeout")]
    pub heartbeat_timeout_ms: f64,
    #[serde(default = "default_camera_timeout")]
    pub camera_timeout_ms: f64,
    #[serde(default = "default_stop_after")]
    pub stop_after_misses: u32,
    #[serde(default = "default_recover")]
    pub recover_after_cycles: u32,
    /// How long past a cycle's deadline the bridge's report of accepting its command may
    /// come: the bridge reports with its robot state (100 Hz by default), so one state period
    /// and the delivery.
    #[serde(default = "default_acceptance_report")]
    pub acceptance_report_ms: f64,
    /// Verdict rate (DESIGN 3: at least 50 Hz; also sent on every change).
    #[serde(default = "default_verdict_hz")]
    pub verdict_hz: f64,
    #[serde(default)]
    pub realtime: RealtimeConfig,
}

fn default_services() -> Vec<String> {
    ["camera", "tracker", "policy", "controller", "franka-bridge"]
        .map(String::from)
        .to_vec()
}
fn default_hb_timeout() -> f64 {
    100.0
}
fn default_camera_timeout() -> f64 {
    500.0
}
fn default_stop_after() -> u32 {
    3
}
fn default_recover() -> u32 {
    3
}
fn default_acceptance_report() -> f64 {
    15.0
}
fn default_verdict_hz() -> f64 {
    50.0
}

impl WatchdogConfig {
    /// The judge's limits; `cycle_deadline` is the deployment's (`[deployment]`).
    pub fn limits(&self, cycle_deadline: std::time::Duration) -> JudgeLimits {
        let ns = |ms: f64| (ms * 1e6) as u64;
        JudgeLimits {
            expected: self
                .services
                .iter()
                .filter_map(|s| ServiceId::from_name(s))
                .collect(),
            heartbeat_timeout_ns: ns(self.heartbeat_timeout_ms),
            deadline_ns: cycle_deadline.as_nanos() as u64,
            acceptance_report_ns: ns(self.acceptance_report_ms),
            camera_timeout_ns: ns(self.camera_timeout_ms),
            stop_after_misses: self.stop_after_misses,
            recover_after_cycles: self.recover_after_cycles,
        }
    }
}

impl Validate for WatchdogConfig {
    fn validate(&self) -> Result<(), FieldError> {
        for (i, s) in self.services.iter().enumerate() {
            match ServiceId::from_name(s) {
                // The recorder is off the control path: a full disk must not hold the arm.
                Some(ServiceId::Watchdog | ServiceId::Recorder) | None => {
                    return Err(FieldError::new(
                        format!("services[{i}]"),
                        format!(
                            "expected one of camera, tracker, policy, controller, franka-bridge, sim; found {s:?}"
                        ),
                    ));
                }
                Some(_) => {}
            }
        }
        // Without the bridge's heartbeat a bridge fault would never be a Stop: the one service
        // no deployment may leave out.
        if !self.services.iter().any(|s| s == "franka-bridge") {
            return Err(FieldError::new(
                "services",
                format!(
                    "expected the list to include \"franka-bridge\" (a lost bridge must stop the arm); found {:?}",
                    self.services
                ),
            ));
        }
        check_range(
            "heartbeat_timeout_ms",
            self.heartbeat_timeout_ms,
            20.0,
            5000.0,
        )?;
        check_range("camera_timeout_ms", self.camera_timeout_ms, 50.0, 10_000.0)?;
        check_range("stop_after_misses", self.stop_after_misses, 1, 1000)?;
        check_range("recover_after_cycles", self.recover_after_cycles, 1, 1000)?;
        check_range("verdict_hz", self.verdict_hz, 50.0, 1000.0)?;
        check_range(
            "acceptance_report_ms",
            self.acceptance_report_ms,
            1.0,
            100.0,
        )?;
        self.realtime.validate_nested()
    }
}

impl ServiceSection for WatchdogConfig {
    fn realtime(&self) -> &RealtimeConfig {
        &self.realtime
    }
}
