//! `pp-camera`: publishes StereoFrames at the configured rate.

#![forbid(unsafe_code)]

use std::time::Duration;

use pp_camera::backend::CaptureError;
use pp_camera::config::{McapConfig, ReplayPace, Source};
use pp_camera::file::FileCamera;
use pp_camera::pattern::TestPattern;
use pp_camera::replay::Replay;
use pp_camera::v4l2::{V4l2Camera, V4l2Opener};
use pp_camera::{
    CameraBackend, CameraConfig, CycleMarker, FrameHealth, capture_into, copy_sim_frame,
    flag_pairing,
};
use pp_runtime::ipc::{FramePublisher, FrameSubscriber};
use pp_runtime::{
    Beats, Health, Next, Result, RuntimeError, ServiceContext, ServiceSection, Task, Wakes, Woke,
    exit_on_error, monotonic_ns, serve,
};
use shared_types::names::Topic;
use shared_types::{KeypointFrame, RobotState, ServiceId, StereoFrame};

fn main() {
    exit_on_error(ServiceId::Camera, run);
}

fn run() -> Result<()> {
    let (ctx, cfg) = pp_runtime::start::<CameraConfig>(ServiceId::Camera)?;
    let mut inputs = Inputs {
        sim: None,
        answers: None,
    };
    let feed = match cfg.source().map_err(|e| ctx.field_error("camera", e))? {
        Source::Pattern => Feed::Device(Box::new(TestPattern::new())),
        Source::Sim => {
            inputs.sim = Some(ctx.ipc.subscriber_as(Topic::SimStereo)?);
            Feed::Sim
        }
        Source::Mcap(m) => {
            inputs.answers = Some(ctx.ipc.subscriber()?);
            Feed::Replay(Box::new(Playback::open(&ctx, m)?))
        }
        Source::V4l2(v) => {
            let opener = V4l2Opener { fps: cfg.fps };
            // A device missing or busy at start: exit 1, restarted with back-off (it may come).
            Feed::Device(Box::new(
                V4l2Camera::open(opener, &v.devices)
                    .map_err(|e| RuntimeError::failed("v4l2", e))?,
            ))
        }
        Source::File(f) => match FileCamera::open(&f.paths, f.loop_playback) {
            Ok(c) => Feed::Device(Box::new(c)),
            // A recording that cannot be played is a mistake in the file: exit 2, no restart.
            Err(CaptureError::Device { view, message }) => {
                return Err(ctx.config_error(format!("camera.file.paths[{view}]"), message));
            }
        },
    };
    let mut camera = Camera {
        out: ctx.ipc.publisher()?,
        feed,
        marker: CycleMarker::new(cfg.fps, ctx.deployment.control_rate_hz),
        // Two views more than half a frame period apart do not show one instant.
        pairing_tolerance_ns: (0.5e9 / cfg.fps) as u64,
        frame_period: Duration::from_secs_f64(1.0 / cfg.fps),
        health: FrameHealth::default(),
        frame_seq: 0,
    };
    tracing::info!(
        backend = camera.feed.name(),
        fps = cfg.fps,
        frames_per_cycle = camera.marker.frames_per_cycle(),
        "capturing"
    );
    serve(&ctx, cfg.realtime(), &inputs, &mut camera)?;
    Ok(())
}

/// Where the frames come from: what wakes the camera differs, what it does with a frame (the
/// cycle mark, the pairing check, the health) does not.
enum Feed {
    /// A device backend, captured on the frame-rate tick.
    Device(Box<dyn CameraBackend>),
    /// The simulator's frames, one StereoFrame each, as they arrive.
    Sim,
    /// A recording played back.
    Replay(Box<Playback>),
}

impl Feed {
    fn name(&self) -> &'static str {
        match self {
            Feed::Device(backend) => backend.name(),
            Feed::Sim => "sim",
            Feed::Replay(_) => "mcap",
        }
    }
}

struct Inputs {
    /// The simulator's frames (the sim feed).
    sim: Option<FrameSubscriber<StereoFrame>>,
    /// The tracker's points of each replayed frame (the replay's lockstep).
    answers: Option<FrameSubscriber<KeypointFrame>>,
}

#[derive(Clone, Copy, PartialEq)]
enum Wake {
    /// The frame-rate tick.
    Frame,
    SimFrame,
    Answer,
}

struct Camera {
    out: FramePublisher<StereoFrame>,
    feed: Feed,
    marker: CycleMarker,
    pairing_tolerance_ns: u64,
    frame_period: Duration,
    health: FrameHealth,
    frame_seq: u64,
}

impl Camera {
    /// One frame of a device backend.
    fn capture(&mut self) -> Result<()> {
        let Feed::Device(backend) = &mut self.feed else {
            return Ok(());
        };
        let (marker, health, seq) = (&mut self.marker, &mut self.health, self.frame_seq);
        let tolerance = self.pairing_tolerance_ns;
        let mut failed = None;
        self.out.publish_in_place(|frame| {
            match capture_into(backend.as_mut(), marker, seq, frame) {
                Ok(()) => {
                    let flawed = flag_pairing(frame, tolerance);
                    health.published(frame, flawed);
                    true
                }
                Err(e) => {
                    failed = Some(e);
                    false
                }
            }
        })?;
        self.frame_seq += 1;
        if let Some(e) = failed
            && self.health.failed()
        {
            tracing::error!("capture failed: {e}");
        }
        Ok(())
    }

    /// Every simulator frame queued, each once.
    fn copy_sim(&mut self, input: &FrameSubscriber<StereoFrame>) -> Result<()> {
        input.try_drain(|src| {
            let (marker, health, seq) = (&mut self.marker, &mut self.health, self.frame_seq);
            let tolerance = self.pairing_tolerance_ns;
            self.out.publish_in_place(|frame| {
                copy_sim_frame(src, marker, seq, frame);
                let flawed = flag_pairing(frame, tolerance);
                health.published(frame, flawed);
                true
            })?;
            self.frame_seq += 1;
            Ok(())
        })?;
        Ok(())
    }
}

impl Task for Camera {
    type Inputs = Inputs;
    type Wake = Wake;

    fn wakes<'i>(&self, inputs: &'i Inputs, wakes: &mut Wakes<'i, Wake>) {
        if let Some(sim) = &inputs.sim {
            wakes.frames(sim, Wake::SimFrame);
        }
        if let Some(answers) = &inputs.answers {
            wakes.frames(answers, Wake::Answer);
        }
        if !matches!(self.feed, Feed::Sim) {
            wakes.every(self.frame_period, "frame", Wake::Frame);
        }
    }

    fn on_wake(&mut self, inputs: &Inputs, woke: Woke<Wake>, _: &mut Beats) -> Result<Next> {
        match (&mut self.feed, woke) {
            (Feed::Device(_), Woke::Task(Wake::Frame)) => self.capture()?,
            (Feed::Sim, Woke::Task(Wake::SimFrame)) => {
                if let Some(sim) = &inputs.sim {
                    self.copy_sim(sim)?;
                }
            }
            (Feed::Replay(playback), woke) => {
                if let Some(answers) = &inputs.answers {
                    return playback.on_wake(answers, woke, &self.out, &mut self.health);
                }
            }
            _ => {}
        }
        Ok(Next::Wait)
    }

    fn health(&self) -> Health {
        Health::of(
            self.health.state,
            self.health.last_cycle,
            self.health.counters,
        )
    }
}

/// A recording played back ([`Replay`]): in lockstep, each frame once the tracker has published
/// the points of the last; at the recording's end the service exits 0 (a deployment that
/// replays sets `until_exits = "camera"`).
struct Playback {
    replay: Replay,
    /// The recorded robot states, published where no bridge runs.
    states: Option<FramePublisher<RobotState>>,
    lockstep: bool,
    timeout_ns: u64,
    /// The frame whose points the lockstep waits for: its name and when it went out.
    awaiting: Option<((u64, u64), u64)>,
    answered: u64,
    /// Before the tracker's first answer the first frame goes out again (it may have been
    /// published before the tracker subscribed); the frame itself, kept to send it again.
    first: Option<Box<StereoFrame>>,
}

impl Playback {
    fn open(ctx: &ServiceContext, m: &McapConfig) -> Result<Playback> {
        // A recording that cannot be played is a mistake in the configuration: exit 2.
        let replay =
            Replay::open(m).map_err(|message| ctx.config_error("camera.mcap.path", message))?;
        tracing::info!(
            path = %m.path,
            frames = replay.frames(),
            robot_states = replay.robot_states(),
            pace = ?m.pace,
            "replaying"
        );
        Ok(Playback {
            replay,
            states: if m.robot_state {
                Some(ctx.ipc.publisher()?)
            } else {
                None
            },
            lockstep: m.pace == ReplayPace::Lockstep,
            timeout_ns: (m.answer_timeout_ms * 1e6) as u64,
            awaiting: None,
            answered: 0,
            first: None,
        })
    }

    /// At every wake-up: the tracker's answers, a frame it did not answer in time, the next
    /// frame when it is due.
    fn on_wake(
        &mut self,
        answers: &FrameSubscriber<KeypointFrame>,
        woke: Woke<Wake>,
        out: &FramePublisher<StereoFrame>,
        health: &mut FrameHealth,
    ) -> Result<Next> {
        if woke.is(Wake::Answer) {
            answers.drain(|kp| {
                let name = (kp.stamps.cycle_epoch, kp.frame_seq);
                if self.awaiting.is_some_and(|(awaited, _)| awaited == name) {
                    self.awaiting = None;
                    self.answered += 1;
                }
            })?;
        }
        if let Some((name, sent)) = self.awaiting
            && monotonic_ns().saturating_sub(sent) > self.timeout_ns
        {
            match self.first.as_deref() {
                Some(frame) if self.answered == 0 => {
                    if let Some(p) = &self.states {
                        let states = self.replay.states_of_first();
                        for s in &states[states.len().saturating_sub(STATES_RESENT)..] {
                            p.publish(s)?;
                        }
                    }
                    out.publish_in_place(|f| {
                        f.header = frame.header;
                        f.images.copy_from_slice(&frame.images);
                        true
                    })?;
                    self.awaiting = Some((name, monotonic_ns()));
                }
                _ => {
                    // The tracker dropped it or is too slow: counted, the replay goes on.
                    health.counters.late += 1;
                    self.awaiting = None;
                }
            }
        }
        let due = if self.lockstep {
            self.awaiting.is_none()
        } else {
            woke.is(Wake::Frame)
        };
        if !due {
            return Ok(Next::Wait);
        }
        if self.replay.done() {
            // Lockstep: the last frame's points are in (or late); the recording is played.
            tracing::info!(
                frames = health.counters.handled,
                answered = self.answered,
                late = health.counters.late,
                rejected = health.counters.rejected,
                "replay finished"
            );
            return Ok(Next::Done);
        }
        if let Some(p) = &self.states {
            for s in self.replay.states_before_next() {
                p.publish(s)?;
            }
        }
        let mut failed = None;
        let mut name = (0, 0);
        let (replay, first, answered) = (&mut self.replay, &mut self.first, self.answered);
        out.publish_in_place(|frame| match replay.fill_next(frame) {
            Ok(n) => {
                name = n;
                // A recording's flags are the live run's; judged there, not again.
                health.published(frame, false);
                if first.is_none() && answered == 0 {
                    *first = Some(copy_frame(frame));
                }
                true
            }
            Err(e) => {
                failed = Some(e);
                false
            }
        })?;
        match failed {
            None if self.lockstep => self.awaiting = Some((name, monotonic_ns())),
            None => {}
            Some(e) => {
                // A view that does not decode is counted and skipped.
                tracing::warn!("replay: {e}");
                health.counters.rejected += 1;
            }
        }
        Ok(Next::Wait)
    }
}

/// The newest robot states sent again with a resent first frame: more than the tracker keeps.
const STATES_RESENT: usize = 40;

/// A copy of a published frame on the heap (1.8 MB: never on a stack).
fn copy_frame(frame: &StereoFrame) -> Box<StereoFrame> {
    let mut copy: Box<StereoFrame> = shared_types::zeroed_box();
    copy.header = frame.header;
    copy.images.copy_from_slice(&frame.images);
    copy
}
