//! `pp-controller`: ActionFrame + SafetyVerdict + RobotState -> TargetCommand.

use nalgebra::Isometry3;
use pp_controller::{ControllerConfig, SafetyEnvelope};
use pp_geometry::isometry_from_pose;
use pp_runtime::epoch::PeerEpoch;
use pp_runtime::ipc::{FramePublisher, FrameSubscriber};
use pp_runtime::latch::StopLatch;
use pp_runtime::{
    Beats, Health, Next, Result, ServiceSection, Task, Wakes, Woke, exit_on_error, monotonic_ns,
    serve,
};
use shared_types::{
    ActionFrame, Epoch, NO_CYCLE, RobotState, SafetyState, SafetyVerdict, ServiceCounters,
    ServiceId, ServiceState, TargetCommand,
};

fn main() {
    exit_on_error(ServiceId::Controller, run);
}

fn run() -> Result<()> {
    let (ctx, cfg) = pp_runtime::start::<ControllerConfig>(ServiceId::Controller)?;
    let mut envelope = SafetyEnvelope::new(cfg.limits(ctx.deployment.cycle_deadline));
    // A Stop outlives this process: one latched before it started stands until the operator
    // resets it, whatever the verdicts say meanwhile.
    let latch = StopLatch::of(&ctx.deployment);
    if latch.read().is_some() {
        envelope.latched_stop();
        tracing::warn!(latch = %latch.path().display(),
            "starting in Stop: a Stop is latched (pointpolicy reset clears it)");
    }
    let inputs = Inputs {
        actions: ctx.ipc.subscriber()?,
        verdicts: ctx.ipc.subscriber()?,
        robot: ctx.ipc.subscriber()?,
    };
    let mut controller = Controller {
        envelope,
        latch,
        out: ctx.ipc.publisher()?,
        epoch: ctx.epoch,
        // Until the watchdog speaks, the system holds.
        verdict: SafetyState::Hold,
        counters: ServiceCounters::default(),
        seq: 0,
        last_cycle: NO_CYCLE,
        episode: 0,
        policy_epoch: PeerEpoch::default(),
    };
    serve(&ctx, cfg.realtime(), &inputs, &mut controller)?;
    Ok(())
}

struct Inputs {
    actions: FrameSubscriber<ActionFrame>,
    verdicts: FrameSubscriber<SafetyVerdict>,
    /// Read with each action, not a wake-up of its own.
    robot: FrameSubscriber<RobotState>,
}

#[derive(Clone, Copy, PartialEq)]
enum Wake {
    Action,
    Verdict,
}

struct Controller {
    envelope: SafetyEnvelope,
    latch: StopLatch,
    out: FramePublisher<TargetCommand>,
    epoch: Epoch,
    verdict: SafetyState,
    counters: ServiceCounters,
    seq: u64,
    last_cycle: u64,
    episode: u64,
    /// A restarted policy only counts (its cycles are the camera's; a restarted camera is the
    /// envelope's to follow).
    policy_epoch: PeerEpoch,
}

impl Controller {
    /// Every queued action becomes one command (a hold, a clamp or the target itself).
    fn on_actions(&mut self, inputs: &Inputs) -> Result<()> {
        let state = inputs.robot.latest()?;
        if let Some(r) = &state {
            self.envelope
                .observe_gripper(r.gripper_width_m, r.gripper_grasped != 0);
        }
        let measured: Option<Isometry3<f64>> = state.map(|r| isometry_from_pose(&r.ee_pose));
        inputs.actions.try_drain(|action| {
            if action.stamps.episode != self.episode {
                // The robot was put back at its start: the step reference is its pose now.
                self.episode = action.stamps.episode;
                self.envelope.new_episode();
            }
            self.counters.resyncs += self.policy_epoch.restarted(action.epoch) as u64;
            let d = self
                .envelope
                .decide(action, self.verdict, measured.as_ref(), monotonic_ns());
            self.seq += 1;
            let mut stamps = action.stamps;
            stamps.t_command_ns = monotonic_ns();
            let cmd = TargetCommand {
                seq: self.seq,
                epoch: self.epoch,
                cycle_id: action.cycle_id,
                stamps,
                pose: d.pose,
                gripper_close: d.gripper_close,
                flags: d.flags,
            };
            let c = &mut self.counters;
            c.handled += 1;
            c.resyncs += d.camera_restarted as u64;
            c.rejected += d.rejected() as u64;
            c.clamped += d.clamped() as u64;
            self.last_cycle = action.cycle_id;
            self.out.publish(&cmd)
        })?;
        Ok(())
    }
}

impl Task for Controller {
    type Inputs = Inputs;
    type Wake = Wake;

    fn wakes<'i>(&self, inputs: &'i Inputs, wakes: &mut Wakes<'i, Wake>) {
        wakes.frames(&inputs.actions, Wake::Action);
        wakes.frames(&inputs.verdicts, Wake::Verdict);
    }

    fn on_wake(&mut self, inputs: &Inputs, woke: Woke<Wake>, _: &mut Beats) -> Result<Next> {
        match woke {
            Woke::Task(Wake::Verdict) => {
                if let Some(v) = inputs.verdicts.latest()? {
                    // An unknown state on the wire is treated as the safest one.
                    self.verdict = SafetyState::try_from(v.state).unwrap_or(SafetyState::Stop);
                }
            }
            Woke::Task(Wake::Action) => self.on_actions(inputs)?,
            Woke::Heartbeat => {
                // One `stat` at the heartbeat rate while stopped: the operator's reset ends it.
                if self.envelope.stopped()
                    && self.verdict != SafetyState::Stop
                    && !self.latch.is_latched()
                {
                    self.envelope.reset_stop();
                    tracing::warn!(
                        "the Stop latch was reset: commands again once the verdict is Run"
                    );
                }
            }
        }
        Ok(Next::Wait)
    }

    fn health(&self) -> Health {
        let state = if self.envelope.stopped() {
            ServiceState::Degraded
        } else {
            ServiceState::Running
        };
        Health::of(state, self.last_cycle, self.counters)
    }
}
