//! The Franka bridge: the last process before the arm. It accepts [`TargetCommand`]s while the
//! watchdog says Run, holds on Hold, ends motion on Stop (latched), holds on its own when
//! commands or verdicts stop coming (the dead-man timer, DESIGN 5), and publishes
//! [`RobotState`] at 100 Hz or more.
//!
//! Robots sit behind [`RobotBackend`]: `fci` (a real FR3 or FER, or franka-sim, through
//! franka-rs) and `loopback`, an ideal arm that follows targets under velocity limits, so the
//! pipeline runs end to end without robot or simulator. The `sim` backend comes with the
//! simulator issue.

pub mod bridge;
pub mod config;
pub mod fci;
pub mod hand;
pub mod loopback;
pub mod sim;

pub use bridge::{Bridge, BridgeLimits, Refusal};
pub use config::BridgeConfig;

use nalgebra::Isometry3;
use shared_types::CycleStamps;

/// What the arm is told to do this step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// Move toward the target pose, gripper to the commanded state.
    Follow {
        target: Isometry3<f64>,
        gripper_close: bool,
        /// How many commands this bridge process accepted up to this target's (the simulator's
        /// lockstep advances once per command; a restarted controller's numbers start again,
        /// this count does not).
        accepted: u64,
        /// The stamps of that command, `t_bridge_ns` set (its episode: the simulator takes
        /// no command of an episode that is over).
        stamps: CycleStamps,
    },
    /// Come to rest and stay.
    Hold,
    /// End motion control.
    Stop,
}

/// The arm's state after a step, as the backend measured it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured {
    pub ee: Isometry3<f64>,
    pub q_rad: [f64; 7],
    pub dq_rad_s: [f64; 7],
    pub gripper_width_m: f64,
    pub gripper_grasped: bool,
    /// [`shared_types::robot_errors`] bits; non-zero is a fault.
    pub error_flags: u64,
}

pub trait RobotBackend {
    /// Advances the arm to `now_ns` under `motion` and reports its state.
    fn step(&mut self, now_ns: u64, motion: &Motion) -> Measured;

    fn name(&self) -> &'static str;

    /// Why the arm faulted, once it has.
    fn fault_reason(&self) -> Option<&str> {
        None
    }
}
