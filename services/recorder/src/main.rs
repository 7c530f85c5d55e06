//! `pp-recorder`: every topic -> MCAP files (and the live view).

use std::sync::atomic::Ordering;

use pp_recorder::RecorderConfig;
use pp_recorder::writer::{Record, Writer};
use pp_runtime::ipc::attach_tick;
use pp_runtime::{Result, RuntimeError, ServiceSection, exit_on_error, run_loop};
use shared_types::{
    ActionFrame, Heartbeat, KeypointFrame, NO_CYCLE, RobotState, SafetyVerdict, ServiceId,
    ServiceState, StereoFrame, TargetCommand,
};

fn main() {
    exit_on_error(ServiceId::Recorder, run);
}

fn run() -> Result<()> {
    let (ctx, cfg) = pp_runtime::start::<RecorderConfig>(ServiceId::Recorder)?;
    // Before any thread starts: they all inherit it.
    pp_recorder::writer::lowest_priority();
    let stereo = ctx.ipc.subscriber::<StereoFrame>()?;
    let keypoints = ctx.ipc.subscriber::<KeypointFrame>()?;
    let actions = ctx.ipc.subscriber::<ActionFrame>()?;
    let robot = ctx.ipc.subscriber::<RobotState>()?;
    let commands = ctx.ipc.subscriber::<TargetCommand>()?;
    let verdicts = ctx.ipc.subscriber::<SafetyVerdict>()?;
    let heartbeats = ctx.ipc.subscriber::<Heartbeat>()?;
    let mut beat = ctx.heartbeat()?;
    let waitset = ctx.ipc.waitset()?;
    // Attached for their wake-ups; every input is drained at every one.
    let _guards = [
        stereo.attach_to(&waitset)?,
        keypoints.attach_to(&waitset)?,
        actions.attach_to(&waitset)?,
        robot.attach_to(&waitset)?,
        commands.attach_to(&waitset)?,
        verdicts.attach_to(&waitset)?,
        heartbeats.attach_to(&waitset)?,
    ];
    let beat_tick = attach_tick(&waitset, ctx.deployment.heartbeat_period(), "heartbeat")?;
    let (writer, handoff) =
        Writer::start(&cfg, ctx.deployment.name.as_str()).map_err(|e| RuntimeError::Io {
            path: cfg.folder.clone(),
            source: e,
        })?;
    ctx.ready(cfg.realtime(), &beat);

    let mut last_cycle = NO_CYCLE;
    let mut failed_said = false;
    run_loop(&waitset, |id| {
        stereo.drain(|f| handoff.image(f))?;
        keypoints.drain(|k| {
            last_cycle = k.cycle_id;
            handoff.record(Record::Keypoints(*k));
        })?;
        actions.drain(|a| handoff.record(Record::Action(*a)))?;
        robot.drain(|s| handoff.record(Record::Robot(*s)))?;
        commands.drain(|c| handoff.record(Record::Command(*c)))?;
        verdicts.drain(|v| handoff.record(Record::Verdict(*v)))?;
        heartbeats.drain(|h| handoff.record(Record::Heartbeat(*h)))?;
        if id.has_event_from(&beat_tick) {
            let s = &handoff.status;
            let failed = s.failed.load(Ordering::Relaxed);
            if failed && !failed_said {
                tracing::warn!("Degraded: recording stopped (see the writer's error above)");
                failed_said = true;
            }
            let counters = s.counters();
            let state = if failed {
                ServiceState::Degraded
            } else {
                ServiceState::Running
            };
            beat.send(state, last_cycle, &counters, 0)?;
        }
        Ok(())
    })?;
    let status = handoff.status.clone();
    drop(handoff);
    writer.finish();
    beat.stopping(last_cycle, &status.counters());
    Ok(())
}
