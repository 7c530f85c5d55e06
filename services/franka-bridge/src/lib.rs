//! The Franka bridge: the last process before the arm. It accepts [`TargetCommand`]s while the
//! watchdog says Run, holds on Hold, ends motion on Stop (latched), holds on its own when
//! commands or verdicts stop coming (the dead-man timer, DESIGN 5), and publishes
//! [`RobotState`] at 100 Hz or more.
//!
//! Robots sit behind [`RobotBackend`]: `fci` (a real FR3 or FER, or franka-sim, through
//! franka-rs), `sim` (the MuJoCo simulator's hand, over its topics) and `loopback`, an ideal arm
//! that follows targets under velocity limits, so the pipeline runs end to end without robot or
//! simulator. What every backend shares (the fault latch, the state message, the heartbeat's
//! state) is here, not in `main.rs`.

#![forbid(unsafe_code)]

pub mod bridge;
pub mod config;
pub mod fci;
pub mod hand;
pub mod loopback;
pub mod sim;

pub use bridge::{Bridge, BridgeLimits, HoldCause, Refusal, StopCause};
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

    /// The real-time loop's timing so far, where the backend runs one (lost cycles are the
    /// usual cause of a reflex on a machine that is not real-time).
    fn loop_summary(&self) -> Option<String> {
        None
    }

    /// Ends motion control for good (the service is stopping); the loop's timing over the run.
    fn shutdown(&mut self) -> Option<String> {
        None
    }

    /// Whether the backend commands the arm: it can hold it. False once control has ended
    /// (the `fci` backend after a Stop); the operator's reset needs it true.
    fn in_control(&self) -> bool {
        true
    }
}

/// The bridge's state message after a step: what the backend measured under `motion`, the
/// mode it puts the arm in (Faulted whenever the backend reports an error, Stopped while the
/// bridge is), the last command the bridge accepted, its target, and whether the backend
/// commands the arm (`in_control`).
pub fn robot_state(
    seq: u64,
    epoch: shared_types::Epoch,
    now_ns: u64,
    m: &Measured,
    motion: &Motion,
    bridge: &Bridge,
    in_control: bool,
) -> shared_types::RobotState {
    use shared_types::RobotMode;
    let ee_pose = pp_geometry::pose_from_isometry(&m.ee);
    let target = bridge.target_pose();
    let mode = if m.error_flags != 0 {
        RobotMode::Faulted
    } else if bridge.stopped() {
        RobotMode::Stopped
    } else {
        match motion {
            Motion::Follow { .. } => RobotMode::Moving,
            Motion::Hold => RobotMode::Holding,
            Motion::Stop => RobotMode::Stopped,
        }
    };
    shared_types::RobotState {
        seq,
        epoch,
        t_ns: now_ns,
        ee_pose,
        q_rad: m.q_rad,
        dq_rad_s: m.dq_rad_s,
        gripper_width_m: m.gripper_width_m,
        gripper_grasped: m.gripper_grasped as u32,
        mode: mode as u32,
        error_flags: m.error_flags,
        last_command_seq: bridge.last_command_seq,
        last_command_stamps: bridge.last_command_stamps,
        target_pose: target
            .map(|t| pp_geometry::pose_from_isometry(&t))
            .unwrap_or(ee_pose),
        has_target: target.is_some() as u32,
        in_control: in_control as u32,
    }
}
