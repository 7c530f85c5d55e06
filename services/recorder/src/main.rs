//! `pp-recorder`: every topic -> MCAP files (and the live view).

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use pp_recorder::RecorderConfig;
use pp_recorder::writer::{Handoff, Record, Writer, WriterStatus};
use pp_runtime::ipc::PolledSubscriber;
use pp_runtime::{
    Beats, Health, Next, Result, RuntimeError, ServiceSection, StopReason, Task, Wakes, Woke,
    exit_on_error, serve,
};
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
    let inputs = Inputs {
        stereo: ctx.ipc.polled_subscriber()?,
        keypoints: ctx.ipc.polled_subscriber()?,
        actions: ctx.ipc.polled_subscriber()?,
        robot: ctx.ipc.polled_subscriber()?,
        commands: ctx.ipc.polled_subscriber()?,
        verdicts: ctx.ipc.polled_subscriber()?,
        heartbeats: ctx.ipc.polled_subscriber()?,
    };
    let (writer, handoff) =
        Writer::start(&cfg, ctx.deployment.name.as_str()).map_err(|e| RuntimeError::Io {
            path: cfg.folder.clone(),
            source: e,
        })?;
    let mut recorder = Recorder {
        status: handoff.status.clone(),
        handoff: Some(handoff),
        writer: Some(writer),
        poll: Duration::from_secs_f64(cfg.poll_ms / 1e3),
        last_cycle: NO_CYCLE,
        failed_said: false,
        robot_seq: None,
        robot_epoch: 0,
    };
    serve(&ctx, cfg.realtime(), &inputs, &mut recorder)?;
    Ok(())
}

struct Inputs {
    stereo: PolledSubscriber<StereoFrame>,
    keypoints: PolledSubscriber<KeypointFrame>,
    actions: PolledSubscriber<ActionFrame>,
    robot: PolledSubscriber<RobotState>,
    commands: PolledSubscriber<TargetCommand>,
    verdicts: PolledSubscriber<SafetyVerdict>,
    heartbeats: PolledSubscriber<Heartbeat>,
}

#[derive(Clone, Copy, PartialEq)]
enum Wake {
    Poll,
}

struct Recorder {
    /// The writer thread's side; none once finished.
    handoff: Option<Handoff>,
    writer: Option<Writer>,
    status: Arc<WriterStatus>,
    poll: Duration,
    last_cycle: u64,
    failed_said: bool,
    /// The bridge's last state number and epoch: a gap is states lost before a poll.
    robot_seq: Option<u64>,
    robot_epoch: u64,
}

impl Recorder {
    /// Every topic, oldest first; at each wake-up and once more at the end.
    fn read_all(&mut self, inputs: &Inputs) -> Result<()> {
        let Some(handoff) = &self.handoff else {
            return Ok(());
        };
        inputs.stereo.drain(|f| handoff.image(f))?;
        inputs.keypoints.drain(|k| {
            self.last_cycle = k.cycle_id;
            handoff.record(Record::Keypoints(*k));
        })?;
        inputs
            .actions
            .drain(|a| handoff.record(Record::Action(*a)))?;
        inputs.robot.drain(|s| {
            // The bridge numbers its states: a gap is states the topic's buffer overwrote
            // before this poll (the recorder starved), counted as records dropped.
            let lost = self
                .robot_seq
                .filter(|&last| s.epoch == self.robot_epoch && s.seq > last + 1)
                .map_or(0, |last| s.seq - last - 1);
            handoff
                .status
                .records_dropped
                .fetch_add(lost, Ordering::Relaxed);
            (self.robot_seq, self.robot_epoch) = (Some(s.seq), s.epoch);
            handoff.record(Record::Robot(*s));
        })?;
        inputs
            .commands
            .drain(|c| handoff.record(Record::Command(*c)))?;
        inputs
            .verdicts
            .drain(|v| handoff.record(Record::Verdict(*v)))?;
        inputs
            .heartbeats
            .drain(|h| handoff.record(Record::Heartbeat(*h)))?;
        Ok(())
    }
}

impl Task for Recorder {
    type Inputs = Inputs;
    type Wake = Wake;

    fn wakes<'i>(&self, _inputs: &'i Inputs, wakes: &mut Wakes<'i, Wake>) {
        wakes.every(self.poll, "poll", Wake::Poll);
    }

    fn on_wake(&mut self, inputs: &Inputs, woke: Woke<Wake>, _: &mut Beats) -> Result<Next> {
        self.read_all(inputs)?;
        let failed = self.status.failed.load(Ordering::Relaxed);
        if woke == Woke::Heartbeat && failed && !self.failed_said {
            tracing::warn!("Degraded: recording stopped (see the writer's error above)");
            self.failed_said = true;
        }
        Ok(Next::Wait)
    }

    fn health(&self) -> Health {
        let state = if self.status.failed.load(Ordering::Relaxed) {
            ServiceState::Degraded
        } else {
            ServiceState::Running
        };
        Health::of(state, self.last_cycle, self.status.counters())
    }

    fn finish(&mut self, inputs: &Inputs, _reason: StopReason) -> Result<()> {
        // What came since the last poll: the services stopped before the recorder, their last
        // frames are in the buffers.
        self.read_all(inputs)?;
        self.handoff = None;
        if let Some(writer) = self.writer.take() {
            writer.finish();
        }
        Ok(())
    }
}
