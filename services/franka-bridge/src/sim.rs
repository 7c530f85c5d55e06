//! The `sim` backend: the simulator's Franka Hand (`pp-sim`) stands in for the arm.
//!
//! Each newly accepted command goes to the simulator once, on `sim_command`, numbered by the
//! bridge's count of accepted commands and stamped with the bridge's epoch (the simulator's
//! lockstep advances one control cycle per number; a restarted bridge counts from 1 again);
//! a Hold or Stop goes once as `SIM_HOLD_HERE`. The measured state comes back on
//! `sim_robot_state` and is what the bridge publishes. A simulator that falls silent for
//! [`SILENCE_FAULT_NS`] after it was heard is a lost connection, as with the real arm.

use nalgebra::Isometry3;
use pp_geometry::{isometry_from_pose, pose_from_isometry};
use pp_runtime::ipc::{FramePublisher, FrameSubscriber, Ipc};
use shared_types::names::Topic;
use shared_types::{CycleStamps, RobotState, TargetCommand, command_flags, robot_errors};

use crate::{Measured, Motion, RobotBackend};

/// The simulator publishes at least every lockstep timeout (2 s by default); past this it is gone.
pub const SILENCE_FAULT_NS: u64 = 5_000_000_000;

pub struct SimArm {
    commands: FramePublisher<TargetCommand>,
    states: FrameSubscriber<RobotState>,
    last: Measured,
    heard_ns: Option<u64>,
    sent_seq: u64,
    /// The stamps of the last command sent (a hold repeats them: it belongs to that cycle).
    sent_stamps: CycleStamps,
    close: bool,
    holding: bool,
    fault: Option<String>,
}

impl SimArm {
    pub fn new(ipc: &Ipc, home: Isometry3<f64>) -> pp_runtime::Result<SimArm> {
        Ok(SimArm {
            commands: ipc.publisher_as(Topic::SimCommand)?,
            states: ipc.subscriber_as(Topic::SimRobotState)?,
            last: Measured {
                ee: home,
                q_rad: [0.0; 7],
                dq_rad_s: [0.0; 7],
                gripper_width_m: 0.08,
                gripper_grasped: false,
                error_flags: 0,
            },
            heard_ns: None,
            sent_seq: 0,
            sent_stamps: CycleStamps::default(),
            close: false,
            holding: false,
            fault: None,
        })
    }

    fn send(&mut self, seq: u64, pose: &Isometry3<f64>, close: bool, flags: u32) {
        let cmd = TargetCommand {
            seq,
            epoch: pp_runtime::process_epoch(),
            cycle_id: seq,
            stamps: self.sent_stamps,
            pose: pose_from_isometry(pose),
            gripper_close: close as u32,
            flags,
            // The simulator's topic: nothing judges by it.
            mac: [0; 16],
        };
        if let Err(e) = self.commands.publish(&cmd) {
            self.fault = Some(format!("sim_command: {e}"));
        }
    }
}

impl RobotBackend for SimArm {
    fn step(&mut self, now_ns: u64, motion: &Motion) -> Measured {
        match self.states.latest() {
            Ok(Some(s)) => {
                self.heard_ns = Some(now_ns);
                self.last.ee = isometry_from_pose(&s.ee_pose);
                self.last.gripper_width_m = s.gripper_width_m;
                self.last.gripper_grasped = s.gripper_grasped != 0;
            }
            Ok(None) => {}
            Err(e) => self.fault = Some(format!("sim_robot_state: {e}")),
        }
        if self
            .heard_ns
            .is_some_and(|t| now_ns.saturating_sub(t) > SILENCE_FAULT_NS)
            && self.fault.is_none()
        {
            self.fault = Some("the simulator fell silent".into());
        }
        match *motion {
            Motion::Follow {
                target,
                gripper_close,
                accepted,
                stamps,
            } => {
                if accepted != self.sent_seq {
                    self.sent_stamps = stamps;
                    self.send(accepted, &target, gripper_close, 0);
                    self.sent_seq = accepted;
                    self.close = gripper_close;
                    self.holding = false;
                }
            }
            Motion::Hold | Motion::Stop => {
                if !self.holding {
                    let ee = self.last.ee;
                    self.send(self.sent_seq, &ee, self.close, command_flags::SIM_HOLD_HERE);
                    self.holding = true;
                }
            }
        }
        if self.fault.is_some() {
            self.last.error_flags |= robot_errors::CONNECTION_LOST;
        }
        self.last
    }

    fn name(&self) -> &'static str {
        "sim"
    }

    fn fault_reason(&self) -> Option<&str> {
        self.fault.as_deref()
    }
}
