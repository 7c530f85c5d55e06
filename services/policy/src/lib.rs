//! The policy service: on every cycle frame (a [`KeypointFrame`] with a cycle id) it asks its
//! backend for an [`ActionFrame`]: the end-effector target, the gripper command and the predicted
//! 20-step chunk.
//!
//! Backends sit behind [`PolicyBackend`]: `scripted`, a fixed circular trajectory for
//! exercising the pipeline and the arm without a model; `onnx` ([`onnx::OnnxPolicy`]), a Point
//! Policy trained by `training/` and run with ONNX Runtime; `python` ([`python`]), a policy
//! written in Python, to which the process is handed. A cycle the backend cannot act on
//! ([`PolicyFault`]) publishes no action; the heartbeat says Faulted with the fault's code
//! until a cycle succeeds, and the watchdog holds.

#![forbid(unsafe_code)]

pub mod card;
pub mod config;
pub mod onnx;
pub mod python;
pub mod scripted;

use shared_types::{ActionFrame, KeypointFrame};

pub use config::PolicyConfig;

/// Why a cycle got no action; [`PolicyFault::code`] is the heartbeat's `fault`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PolicyFault {
    /// The model's output holds NaN or an infinity.
    NonFinite,
    /// The output is far outside the range the model was trained on, or its points have no
    /// pose (degenerate).
    OutOfRange,
    /// The observation lacks object points the model needs (another count, tracking lost).
    ObjectPoints,
    /// ONNX Runtime failed to run the model.
    Inference,
}

impl PolicyFault {
    pub fn code(self) -> u32 {
        match self {
            PolicyFault::NonFinite => shared_types::policy_faults::NON_FINITE,
            PolicyFault::OutOfRange => shared_types::policy_faults::OUT_OF_RANGE,
            PolicyFault::ObjectPoints => shared_types::policy_faults::OBJECT_POINTS,
            PolicyFault::Inference => shared_types::policy_faults::INFERENCE,
        }
    }
}

pub trait PolicyBackend {
    /// Fills `action` (all but the stamps and cycle id) from the observation of this cycle, or
    /// says why it cannot.
    fn act(&mut self, obs: &KeypointFrame, action: &mut ActionFrame) -> Result<(), PolicyFault>;

    /// Forgets the episode so far (history, ensembled chunks, gripper state): the next cycle
    /// starts a new one.
    fn reset(&mut self) {}

    fn name(&self) -> &'static str;
}

/// Runs `backend` on `obs` and completes the frame: cycle id and stamps. Allocation-free.
pub fn act_on(
    backend: &mut dyn PolicyBackend,
    obs: &KeypointFrame,
    action: &mut ActionFrame,
) -> Result<(), PolicyFault> {
    backend.act(obs, action)?;
    action.cycle_id = obs.cycle_id;
    action.epoch = pp_runtime::process_epoch();
    action.stamps = obs.stamps;
    action._reserved = 0;
    action.stamps.t_action_ns = pp_runtime::monotonic_ns();
    Ok(())
}
