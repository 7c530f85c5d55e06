//! `pp-recorder`: every topic -> MCAP files (and the live view).

use std::sync::atomic::Ordering;
use std::time::Duration;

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
    // Read on a timer, not woken by each frame: the publishers on the control path notify
    // no one more, and this process wakes at the poll rate rather than at every frame.
    let stereo = ctx.ipc.polled_subscriber::<StereoFrame>()?;
    let keypoints = ctx.ipc.polled_subscriber::<KeypointFrame>()?;
    let actions = ctx.ipc.polled_subscriber::<ActionFrame>()?;
    let robot = ctx.ipc.polled_subscriber::<RobotState>()?;
    let commands = ctx.ipc.polled_subscriber::<TargetCommand>()?;
    let verdicts = ctx.ipc.polled_subscriber::<SafetyVerdict>()?;
    let heartbeats = ctx.ipc.polled_subscriber::<Heartbeat>()?;
    let mut beat = ctx.heartbeat()?;
    let waitset = ctx.ipc.waitset()?;
    let _poll_tick = attach_tick(&waitset, Duration::from_secs_f64(cfg.poll_ms / 1e3), "poll")?;
    let beat_tick = attach_tick(&waitset, ctx.deployment.heartbeat_period(), "heartbeat")?;
    let (writer, handoff) =
        Writer::start(&cfg, ctx.deployment.name.as_str()).map_err(|e| RuntimeError::Io {
            path: cfg.folder.clone(),
            source: e,
        })?;
    ctx.ready(cfg.realtime(), &beat);

    let last_cycle = std::cell::Cell::new(NO_CYCLE);
    let mut failed_said = false;
    let (mut robot_seq, mut robot_epoch) = (None::<u64>, 0u64);
    // Every topic, oldest first; at each poll and once more at the end.
    let mut read_all = || -> Result<()> {
        stereo.drain(|f| handoff.image(f))?;
        keypoints.drain(|k| {
            last_cycle.set(k.cycle_id);
            handoff.record(Record::Keypoints(*k));
        })?;
        actions.drain(|a| handoff.record(Record::Action(*a)))?;
        robot.drain(|s| {
            // The bridge numbers its states: a gap is states the topic's buffer overwrote
            // before this poll (the recorder starved), counted as records dropped.
            let lost = robot_seq
                .filter(|&last| s.epoch == robot_epoch && s.seq > last + 1)
                .map_or(0, |last| s.seq - last - 1);
            handoff
                .status
                .records_dropped
                .fetch_add(lost, Ordering::Relaxed);
            (robot_seq, robot_epoch) = (Some(s.seq), s.epoch);
            handoff.record(Record::Robot(*s));
        })?;
        commands.drain(|c| handoff.record(Record::Command(*c)))?;
        verdicts.drain(|v| handoff.record(Record::Verdict(*v)))?;
        heartbeats.drain(|h| handoff.record(Record::Heartbeat(*h)))?;
        Ok(())
    };
    run_loop(&waitset, |id| {
        read_all()?;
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
            beat.send(state, last_cycle.get(), &counters, 0)?;
        }
        Ok(())
    })?;
    // What came since the last poll: the services stopped before the recorder, their last
    // frames are in the buffers.
    read_all()?;
    let status = handoff.status.clone();
    drop(handoff);
    writer.finish();
    beat.stopping(last_cycle.get(), &status.counters());
    Ok(())
}
