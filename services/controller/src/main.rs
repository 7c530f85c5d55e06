//! `pp-controller`: ActionFrame + SafetyVerdict + RobotState -> TargetCommand.

use pp_controller::{ControllerConfig, SafetyEnvelope};
use pp_geometry::isometry_from_pose;
use pp_runtime::epoch::PeerEpoch;
use pp_runtime::ipc::attach_tick;
use pp_runtime::latch::StopLatch;
use pp_runtime::{Result, ServiceSection, exit_on_error, monotonic_ns, run_loop};
use shared_types::{
    ActionFrame, NO_CYCLE, RobotState, SafetyState, SafetyVerdict, ServiceCounters, ServiceId,
    ServiceState, TargetCommand,
};

fn main() {
    exit_on_error(ServiceId::Controller, run);
}

fn run() -> Result<()> {
    let (ctx, cfg) = pp_runtime::start::<ControllerConfig>(ServiceId::Controller)?;
    let mut envelope = SafetyEnvelope::new(cfg.limits(ctx.deployment.cycle_deadline));
    let actions = ctx.ipc.subscriber::<ActionFrame>()?;
    let verdicts = ctx.ipc.subscriber::<SafetyVerdict>()?;
    let robot = ctx.ipc.subscriber::<RobotState>()?;
    let out = ctx.ipc.publisher::<TargetCommand>()?;
    let mut beat = ctx.heartbeat()?;
    let waitset = ctx.ipc.waitset()?;
    let on_action = actions.attach_to(&waitset)?;
    let on_verdict = verdicts.attach_to(&waitset)?;
    let beat_tick = attach_tick(&waitset, ctx.deployment.heartbeat_period(), "heartbeat")?;
    ctx.ready(cfg.realtime(), &beat);

    // A Stop outlives this process: one latched before it started stands until the operator
    // resets it, whatever the verdicts say meanwhile.
    let latch = StopLatch::of(&ctx.deployment);
    if latch.read().is_some() {
        envelope.latched_stop();
        tracing::warn!(latch = %latch.path().display(),
            "starting in Stop: a Stop is latched (pointpolicy reset clears it)");
    }
    // Until the watchdog speaks, the system holds.
    let mut verdict = SafetyState::Hold;
    let mut counters = ServiceCounters::default();
    let mut seq = 0u64;
    let mut last_cycle = NO_CYCLE;
    let mut episode = 0u64;
    // A restarted policy only counts (its cycles are the camera's; a restarted camera is the
    // envelope's to follow).
    let mut policy_epoch = PeerEpoch::default();
    run_loop(&waitset, |id| {
        if id.has_event_from(&on_verdict)
            && let Some(v) = verdicts.latest()?
        {
            // An unknown state on the wire is treated as the safest one.
            verdict = SafetyState::try_from(v.state).unwrap_or(SafetyState::Stop);
        }
        if id.has_event_from(&on_action) {
            let state = robot.latest()?;
            if let Some(r) = &state {
                envelope.observe_gripper(r.gripper_width_m, r.gripper_grasped != 0);
            }
            let measured = state.map(|r| isometry_from_pose(&r.ee_pose));
            actions.try_drain(|action| {
                if action.stamps.episode != episode {
                    // The robot was put back at its start: the step reference is its pose now.
                    episode = action.stamps.episode;
                    envelope.new_episode();
                }
                counters.resyncs += policy_epoch.restarted(action.epoch) as u64;
                let d = envelope.decide(action, verdict, measured.as_ref(), monotonic_ns());
                seq += 1;
                let mut stamps = action.stamps;
                stamps.t_command_ns = monotonic_ns();
                let cmd = TargetCommand {
                    seq,
                    epoch: ctx.epoch,
                    cycle_id: action.cycle_id,
                    stamps,
                    pose: d.pose,
                    gripper_close: d.gripper_close,
                    flags: d.flags,
                };
                counters.handled += 1;
                counters.resyncs += d.camera_restarted as u64;
                counters.rejected += d.rejected() as u64;
                counters.clamped += d.clamped() as u64;
                last_cycle = action.cycle_id;
                out.publish(&cmd)
            })?;
        }
        if id.has_event_from(&beat_tick) {
            // One `stat` at the heartbeat rate while stopped: the operator's reset ends it.
            if envelope.stopped() && verdict != SafetyState::Stop && !latch.is_latched() {
                envelope.reset_stop();
                tracing::warn!("the Stop latch was reset: commands again once the verdict is Run");
            }
            let state = if envelope.stopped() {
                ServiceState::Degraded
            } else {
                ServiceState::Running
            };
            beat.send(state, last_cycle, &counters, 0)?;
        }
        Ok(())
    })?;
    beat.stopping(last_cycle, &counters);
    Ok(())
}
