//! The controller service: turns each [`ActionFrame`] into a [`TargetCommand`] through the
//! [`SafetyEnvelope`], obeying the watchdog's verdicts (DESIGN 5). Every action gets a command,
//! so the watchdog can time every cycle; a rejected one repeats the last safe target and says
//! why in its flags.

#![forbid(unsafe_code)]

pub mod config;
pub mod envelope;

pub use config::ControllerConfig;
pub use envelope::{ControllerLimits, Decision, SafetyEnvelope};
