//! The policy service: on every cycle frame (a [`KeypointFrame`] with a cycle id) it asks its
//! backend for an [`ActionFrame`]: the end-effector target, the gripper command and the predicted
//! 20-step chunk.
//!
//! Backends sit behind [`PolicyBackend`]. Today: `scripted`, a fixed circular trajectory for
//! exercising the pipeline and the arm without a model. The ONNX backend (BAKU with point
//! inputs, history, temporal ensembling) comes with the policy issue.

pub mod config;
pub mod scripted;

use shared_types::{ActionFrame, KeypointFrame};

pub use config::PolicyConfig;

pub trait PolicyBackend {
    /// Fills `action` (all but the stamps and cycle id) from the observation of this cycle.
    fn act(&mut self, obs: &KeypointFrame, action: &mut ActionFrame);

    fn name(&self) -> &'static str;
}

/// Runs `backend` on `obs` and completes the frame: cycle id and stamps. Allocation-free.
pub fn act_on(backend: &mut dyn PolicyBackend, obs: &KeypointFrame, action: &mut ActionFrame) {
    backend.act(obs, action);
    action.cycle_id = obs.cycle_id;
    action.stamps = obs.stamps;
    action._reserved = 0;
    action.stamps.t_action_ns = pp_runtime::monotonic_ns();
}
