//! The watchdog: judges every control cycle against its deadline and every service by its
//! heartbeat, and publishes the [`SafetyVerdict`] the controller and the bridge obey (DESIGN 5).
//!
//! - Hold on: a missed deadline, a stale or missing heartbeat, a stale camera stream, a tracker
//!   loss, a service reporting a fault.
//! - Stop on: N consecutive missed deadlines, or a bridge fault. Stop latches: only a restart of
//!   the watchdog (an operator's act) leaves it.
//! - Back to Run after a number of consecutive healthy cycles with nothing holding.

#![forbid(unsafe_code)]

pub mod config;
pub mod judge;

pub use config::WatchdogConfig;
pub use judge::{Beating, Judge, JudgeLimits, Verdict};
