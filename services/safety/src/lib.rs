//! The safety kernel (DESIGN 5): the rules that stand between a policy and the arm, in one
//! library every control-side service (controller, franka-bridge, watchdog) depends on.
//!
//! - [`envelope`]: the workspace box, the step and turn limits, the distance from the arm and
//!   the refusal of non-finite poses; the controller's clamp and the bridge's admission.
//! - [`trust`]: what a frame from shared memory must show before it counts (stamps not from
//!   the future, epochs that only grow, a Run verdict that expires).
//! - [`stop`]: a Stop every control-side service holds and latches itself.
//! - [`config`]: the `[envelope]` section, the one place these limits are configured.

#![forbid(unsafe_code)]

pub mod config;
pub mod envelope;
pub mod stop;
pub mod trust;

pub use config::EnvelopeConfig;
pub use envelope::{Clamped, EnvelopeLimits, Reference, Violation, is_valid_pose};
pub use stop::{LatchSeen, StopKeeper};
pub use trust::{Distrust, VerdictTaken, VerdictWindow, age_ns, is_from_the_future};
