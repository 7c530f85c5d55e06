//! The `sim` service: the world behind iceoryx2, in the pipeline's own layouts.
//!
//! - publishes both rendered views on `sim_stereo` (StereoFrame, rendered straight into the
//!   loaned shared-memory sample) for the camera's `sim` backend;
//! - publishes the hand's state on `sim_robot_state` (RobotState) for the bridge's `sim` backend;
//! - takes `sim_command` (TargetCommand layout: `pose`, `gripper_close`, and `seq`, the
//!   bridge's accepted command it stands for) from that backend.
//!
//! Lockstep: the world advances one control cycle (1/6 s of physics) per new command `seq`,
//! then publishes state and images: deterministic for a seed, whatever the machine's speed. A
//! command that does not come (a pipeline that holds, or one still starting) is waited for
//! `lockstep_timeout_ms`, then the world advances on the last target and counts a stalled
//! cycle: the run is deterministic when no cycle stalled, and the summary says how many did.
//! Real time: physics follows the wall clock in 1 ms steps, state at `state_rate_hz`, images at
//! `render_hz`; when rendering falls behind, the real-time factor in the summary says so.

use std::time::Duration;

use nalgebra::{Isometry3, Vector3};
use pp_geometry::{isometry_from_pose, pose_from_isometry};
use pp_runtime::epoch::EpochSeen;
use pp_runtime::ipc::{FramePublisher, FrameSubscriber};
use pp_runtime::{
    Beats, Health, Next, Result, RuntimeError, ServiceSection, Task, Wakes, Woke, monotonic_ns,
    serve,
};
use shared_types::{
    ActionFrame, CycleStamps, Epoch, KeypointFrame, NO_CYCLE, RobotMode, RobotState,
    ServiceCounters, ServiceId, ServiceState, StereoFrame, TargetCommand, command_flags,
};

use shared_types::names::Topic;

use crate::cameras::CameraRig;
use crate::config::{Mode, SimConfig};
use crate::episode::{Summary, steps_in_cycle};
use crate::scene::{Embodiment, Instance, SceneSpec};
use crate::world::World;

fn service_error(what: &str, e: impl std::error::Error + Send + Sync + 'static) -> RuntimeError {
    RuntimeError::failed(what, e)
}

/// What the service did, for its log line and `summary_path`.
#[derive(Debug, Default)]
struct Report {
    episodes: Vec<Summary>,
    cycles: u64,
    stalled_cycles: u64,
    frames: u64,
    render_ns: Vec<u64>,
    wall_start_ns: u64,
    sim_s: f64,
    /// Path length of the hand over the run (m): commands reached it.
    hand_travel_m: f64,
}

pub fn run() -> Result<()> {
    let (ctx, cfg) = pp_runtime::start::<SimConfig>(ServiceId::Sim)?;
    let spec = SceneSpec {
        task: cfg.task(),
        instance: cfg.instance(0),
        distractors: cfg.distractors,
        embodiment: Embodiment::Robot,
        board: cfg.board,
        charuco: cfg.charuco,
        ..SceneSpec::new(cfg.task())
    };
    let rig = CameraRig::stereo();
    // The ChArUco board's poses, before each camera in turn, and how long each is held.
    let charuco_poses: Vec<_> = if cfg.charuco {
        rig.cameras
            .iter()
            .flat_map(|c| crate::charuco::poses(&c.camera()))
            .collect()
    } else {
        Vec::new()
    };
    let calibration = rig.calibration();
    if let Some(path) = &cfg.calibration_path {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)
                .map_err(|e| service_error(&dir.display().to_string(), e))?;
        }
        calibration
            .save(path)
            .map_err(|e| service_error("calibration", e))?;
    }
    let mut world = World::new(spec, rig.clone()).map_err(|e| service_error("scene", e))?;
    let placement = world.reset(cfg.seed, cfg.split());
    // Render once before READY: the EGL context and the texture upload happen here, not in
    // the first cycle.
    let mut scratch =
        vec![0u8; shared_types::method::IMAGE_WIDTH * shared_types::method::IMAGE_HEIGHT * 3];
    world
        .render(0, &mut scratch)
        .map_err(|e| service_error("render", e))?;
    drop(scratch);

    let inputs = Inputs {
        commands: ctx.ipc.subscriber_as(Topic::SimCommand)?,
        // What the pipeline made of the last frames, for the picture of a failed episode.
        observers: match &cfg.failure_frames_dir {
            Some(_) => Some((ctx.ipc.subscriber()?, ctx.ipc.subscriber()?)),
            None => None,
        },
    };
    let now = monotonic_ns();
    let mut report = Report {
        wall_start_ns: now,
        ..Report::default()
    };
    report.render_ns.reserve(1 << 16);
    // The deployment's control rate: the physics of a cycle, and the lockstep's pace.
    let rate_hz = ctx.deployment.control_rate_hz;
    let mut sim = Sim {
        out: Outputs {
            images: ctx.ipc.publisher_as(Topic::SimStereo)?,
            states: ctx.ipc.publisher_as(Topic::SimRobotState)?,
            epoch: ctx.epoch,
            state_seq: 0,
            frame_seq: 0,
            last_position: world.ee_pose().translation.vector,
            travel_m: 0.0,
            charuco_poses,
            charuco_hold_ns: (cfg.charuco_hold_s * 1e9) as u64,
        },
        world,
        rig,
        calibration,
        report,
        rate_hz,
        min_period_ns: if cfg.lockstep_paced {
            (1e9 / rate_hz) as u64
        } else {
            0
        },
        timeout_ns: (cfg.lockstep_timeout_ms * 1e6) as u64,
        render_period_ns: (1e9 / cfg.render_hz) as u64,
        episode: 0,
        counters: ServiceCounters::default(),
        applied_seq: 0,
        bridge_epoch: pp_runtime::epoch::PeerEpoch::default(),
        pending: None,
        stamps: CycleStamps::default(),
        last_advance_ns: now,
        cycle_start_ns: 0,
        next_render_ns: now,
        cycle: 0,
        stalled_before: 0,
        rt_steps: 0,
        success_since: None,
        last_keypoints: None,
        last_action: None,
        cfg,
    };
    tracing::info!(task = spec.task.name(), mode = ?sim.cfg.mode, seed = sim.cfg.seed, ?placement, "simulating");
    // Lockstep: the first images and state, so that the pipeline has something to act on.
    if sim.cfg.mode == Mode::Lockstep {
        sim.publish(true)?;
    }
    let realtime = sim.cfg.realtime().clone();
    let stop = serve(&ctx, &realtime, &inputs, &mut sim)?;
    sim.report.hand_travel_m = sim.out.travel_m;
    let finished = stop == pp_runtime::StopReason::Requested;
    if !finished && (sim.cycle > 0 || sim.report.episodes.is_empty()) {
        let mut last = Summary::of(&sim.world, sim.cycle);
        last.stalled_cycles = sim.report.stalled_cycles - sim.stalled_before;
        sim.report.sim_s += last.time_s;
        sim.report.episodes.push(last);
    }
    finish(&sim.cfg, &sim.report, rate_hz)
}

struct Inputs {
    /// The bridge's `sim` backend: the accepted command each cycle.
    commands: FrameSubscriber<TargetCommand>,
    /// The pipeline's points and actions (read at each wake-up, only for failure frames).
    observers: Option<(FrameSubscriber<KeypointFrame>, FrameSubscriber<ActionFrame>)>,
}

#[derive(Clone, Copy, PartialEq)]
enum Wake {
    Command,
    /// The physics tick (realtime), or the lockstep's look at a stall.
    Step,
}

/// The publishers and what they number.
struct Outputs {
    images: FramePublisher<StereoFrame>,
    states: FramePublisher<RobotState>,
    epoch: Epoch,
    state_seq: u64,
    frame_seq: u64,
    last_position: Vector3<f64>,
    /// Path length of the hand (m).
    travel_m: f64,
    charuco_poses: Vec<Isometry3<f64>>,
    charuco_hold_ns: u64,
}

impl Outputs {
    fn state(&mut self, world: &World, seq: u64, stamps: &CycleStamps) -> Result<()> {
        self.state_seq += 1;
        let p = world.ee_pose().translation.vector;
        self.travel_m += (p - self.last_position).norm();
        self.last_position = p;
        self.states.publish(&RobotState {
            seq: self.state_seq,
            epoch: self.epoch,
            t_ns: monotonic_ns(),
            ee_pose: pose_from_isometry(&world.ee_pose()),
            q_rad: [0.0; 7],
            dq_rad_s: [0.0; 7],
            gripper_width_m: world.gripper_width(),
            gripper_grasped: world.grasped() as u32,
            mode: RobotMode::Moving as u32,
            error_flags: 0,
            last_command_seq: seq,
            last_command_stamps: *stamps,
            // The simulator's own topic: the bridge publishes the target it follows.
            target_pose: pose_from_isometry(&world.ee_pose()),
            has_target: 0,
            in_control: 1,
        })
    }

    /// Both views rendered straight into the loaned sample.
    fn images(&mut self, world: &mut World, report: &mut Report, episode_id: u64) -> Result<()> {
        let mut failed = None;
        let t0 = monotonic_ns();
        if !self.charuco_poses.is_empty() {
            let held = (t0 / self.charuco_hold_ns) as usize % self.charuco_poses.len();
            world.place_charuco(&self.charuco_poses[held]);
        }
        let (frame_seq, epoch) = (self.frame_seq + 1, self.epoch);
        self.images.publish_in_place(|frame| {
            for view in 0..2 {
                if let Err(e) = world.render(view, &mut frame.images[view]) {
                    failed = Some(e);
                    return false;
                }
            }
            frame.header.frame_seq = frame_seq;
            frame.header.cycle_id = NO_CYCLE;
            frame.header.stamps = CycleStamps {
                t_capture_ns: [t0; 2],
                t_camera_publish_ns: monotonic_ns(),
                episode: episode_id,
                cycle_epoch: epoch,
                ..CycleStamps::default()
            };
            frame.header.view_flags = [0; 2];
            frame.header.width = shared_types::method::IMAGE_WIDTH as u32;
            frame.header.height = shared_types::method::IMAGE_HEIGHT as u32;
            true
        })?;
        if let Some(e) = failed {
            return Err(service_error("render", e));
        }
        self.frame_seq = frame_seq;
        report.frames += 1;
        if report.render_ns.len() < report.render_ns.capacity() {
            report.render_ns.push(monotonic_ns() - t0);
        }
        Ok(())
    }
}

struct Sim {
    cfg: SimConfig,
    world: World,
    /// For the world of an episode with another instance.
    rig: CameraRig,
    out: Outputs,
    calibration: pp_geometry::calibration::Calibration,
    report: Report,
    rate_hz: f64,
    /// Lockstep: the shortest cycle (`lockstep_paced`), 0 when unpaced.
    min_period_ns: u64,
    timeout_ns: u64,
    render_period_ns: u64,
    episode: u64,
    counters: ServiceCounters,
    applied_seq: u64,
    bridge_epoch: pp_runtime::epoch::PeerEpoch,
    /// The newest command not yet applied (lockstep: waiting for its cycle).
    pending: Option<TargetCommand>,
    stamps: CycleStamps,
    last_advance_ns: u64,
    cycle_start_ns: u64,
    next_render_ns: u64,
    /// The episode's cycles.
    cycle: u64,
    /// The run's stalled cycles when this episode began.
    stalled_before: u64,
    /// Realtime: the 1 ms physics steps taken.
    rt_steps: u64,
    /// Since when the episode has been a success (s of episode time), for `end_on_success`.
    success_since: Option<f64>,
    last_keypoints: Option<KeypointFrame>,
    last_action: Option<Box<ActionFrame>>,
}

impl Sim {
    /// The state, and the images with it or not.
    fn publish(&mut self, images: bool) -> Result<()> {
        self.out
            .state(&self.world, self.applied_seq, &self.stamps)?;
        if images {
            self.out
                .images(&mut self.world, &mut self.report, self.episode + 1)?;
        }
        Ok(())
    }

    /// Oldest first: the newest command wins; a hold applies at once and never advances.
    fn on_commands(&mut self, commands: &FrameSubscriber<TargetCommand>) -> Result<()> {
        let mut hold = None;
        let current = self.episode + 1;
        commands.drain(|c| {
            let seen = self.bridge_epoch.see(c.epoch, pp_runtime::monotonic_ns());
            if seen.refused() {
                // A dead bridge's command: not followed.
                return;
            }
            if seen == EpochSeen::Restarted {
                // A restarted bridge numbers its commands from 1 again.
                self.applied_seq = 0;
                self.pending = None;
                self.counters.resyncs += 1;
            }
            // A command of an episode that is over (still in flight at the reset) is not for
            // this one.
            if c.stamps.episode != 0 && c.stamps.episode != current {
                return;
            }
            if c.flags & command_flags::SIM_HOLD_HERE != 0 {
                hold = Some(c.gripper_close != 0);
            } else if c.seq > self.applied_seq {
                self.pending = Some(*c);
            }
        })?;
        if let Some(close) = hold {
            let here = self.world.ee_pose();
            self.world.command(here, close);
            self.pending = None;
        }
        Ok(())
    }

    fn apply_pending(&mut self, c: TargetCommand) {
        apply(&mut self.world, &c);
        self.applied_seq = c.seq;
        self.stamps = c.stamps;
        self.counters.handled += 1;
    }

    fn judge_success(&mut self) {
        self.success_since = match (self.world.judge().success, self.success_since) {
            (true, None) => Some(self.world.episode().time_s),
            (true, since) => since,
            (false, _) => None,
        };
    }

    /// One control cycle per fresh command, paced at most `control_rate_hz`; a command that
    /// does not come in `lockstep_timeout_ms` is a stalled cycle on the last target.
    fn lockstep(&mut self, now: u64) -> Result<()> {
        // A command that comes sooner than the pace waits (for the next tick) in `pending`.
        let paced = now >= self.cycle_start_ns + self.min_period_ns;
        let fresh = if paced {
            self.pending.take().filter(|c| c.seq > self.applied_seq)
        } else {
            None
        };
        let stalled = fresh.is_none() && now.saturating_sub(self.last_advance_ns) > self.timeout_ns;
        if let Some(c) = fresh {
            self.apply_pending(c);
        }
        if fresh.is_some() || stalled {
            self.cycle_start_ns = now;
            self.report.stalled_cycles += stalled as u64;
            self.world.step(steps_in_cycle(self.cycle, self.rate_hz));
            self.cycle += 1;
            self.report.cycles += 1;
            self.judge_success();
            self.publish(true)?;
            self.last_advance_ns = monotonic_ns();
        }
        Ok(())
    }

    /// Physics after the wall clock, state at each tick, images at `render_hz`.
    fn realtime(&mut self, now: u64, ticked: bool) -> Result<()> {
        if let Some(c) = self.pending.take() {
            self.apply_pending(c);
        }
        if ticked {
            // Catch up with the wall clock, at most 0.1 s per wake-up (a slow render shows as
            // a real-time factor below 1, not as a burst of physics).
            let due = (now - self.report.wall_start_ns) / 1_000_000;
            let steps = due.saturating_sub(self.rt_steps).min(100) as u32;
            self.world.step(steps);
            self.rt_steps += u64::from(steps);
            self.judge_success();
            let render = now >= self.next_render_ns;
            self.publish(render)?;
            if render {
                self.next_render_ns = now + self.render_period_ns;
            }
        }
        Ok(())
    }

    /// The episode is over (its time, or its success held): summarised, the next one set up.
    /// Returns false after the last.
    fn end_episode(&mut self) -> Result<bool> {
        let mut s = Summary::of(&self.world, self.cycle);
        s.time_to_success_s = if s.success { self.success_since } else { None };
        s.stalled_cycles = self.report.stalled_cycles - self.stalled_before;
        self.stalled_before = self.report.stalled_cycles;
        tracing::info!(
            episode = self.episode,
            success = s.success,
            measure = s.measure,
            collisions = s.collisions,
            "episode over"
        );
        if let (false, Some(dir)) = (s.success, &self.cfg.failure_frames_dir) {
            let path = dir.join(format!("{}_seed{}.png", s.task.name(), s.seed));
            if let Err(e) = crate::failure_frame::write(
                &mut self.world,
                &self.calibration,
                &s,
                self.last_keypoints.as_ref(),
                self.last_action.as_deref(),
                &path,
            ) {
                tracing::warn!("failure frame: {e}");
            }
        }
        self.report.sim_s += s.time_s;
        self.report.episodes.push(s);
        self.episode += 1;
        self.success_since = None;
        self.cycle = 0;
        // A command of the last episode waiting for its cycle is not for this one.
        self.pending = None;
        let episodes = self.report.episodes.len();
        if self.cfg.episodes > 0 && episodes >= self.cfg.episodes as usize {
            tracing::info!(episodes, "the last episode is over");
            return Ok(false);
        }
        let instance = self.cfg.instance(self.episode);
        if instance != self.world.spec().instance {
            // Another instance is another model (its shape): a new world, between episodes.
            let spec = SceneSpec {
                instance,
                ..*self.world.spec()
            };
            self.world =
                World::new(spec, self.rig.clone()).map_err(|e| service_error("scene", e))?;
        }
        let placement = self
            .world
            .reset(self.cfg.seed + self.episode, self.cfg.split());
        tracing::info!(
            episode = self.episode,
            ?instance,
            ?placement,
            "next episode"
        );
        // The new episode's first images, at once: the pipeline acts on them.
        if self.cfg.mode == Mode::Lockstep {
            self.publish(true)?;
            self.last_advance_ns = monotonic_ns();
        }
        Ok(true)
    }
}

impl Task for Sim {
    type Inputs = Inputs;
    type Wake = Wake;

    fn wakes<'i>(&self, inputs: &'i Inputs, wakes: &mut Wakes<'i, Wake>) {
        wakes.frames(&inputs.commands, Wake::Command);
        let step = match self.cfg.mode {
            Mode::Realtime => Duration::from_secs_f64(1.0 / self.cfg.state_rate_hz),
            Mode::Lockstep => Duration::from_millis(5),
        };
        wakes.every(step, "step", Wake::Step);
    }

    fn on_wake(&mut self, inputs: &Inputs, woke: Woke<Wake>, _: &mut Beats) -> Result<Next> {
        let now = monotonic_ns();
        if let Some((keypoints, actions)) = &inputs.observers {
            keypoints.drain(|k| self.last_keypoints = Some(*k))?;
            actions.drain(|a| match self.last_action.as_mut() {
                Some(slot) => **slot = *a,
                None => self.last_action = Some(Box::new(*a)),
            })?;
        }
        if woke.is(Wake::Command) {
            self.on_commands(&inputs.commands)?;
        }
        match self.cfg.mode {
            Mode::Lockstep => self.lockstep(now)?,
            Mode::Realtime => self.realtime(now, woke.is(Wake::Step))?,
        }
        let time_s = self.world.episode().time_s;
        let succeeded = self.cfg.end_on_success
            && self
                .success_since
                .is_some_and(|since| time_s - since >= self.cfg.success_hold_s);
        if (time_s >= self.cfg.episode_s || succeeded) && !self.end_episode()? {
            return Ok(Next::Done);
        }
        Ok(Next::Wait)
    }

    fn health(&self) -> Health {
        Health::of(ServiceState::Running, self.applied_seq, self.counters)
    }
}

/// The hand follows the command's pose; the gripper its close flag.
fn apply(world: &mut World, c: &TargetCommand) {
    if c.pose.is_finite() {
        let target: Isometry3<f64> = isometry_from_pose(&c.pose);
        world.command(target, c.gripper_close != 0);
    }
}

fn percentile(sorted: &[u64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize] as f64 * 1e-6
}

fn finish(cfg: &SimConfig, report: &Report, rate_hz: f64) -> Result<()> {
    let wall_s = (monotonic_ns() - report.wall_start_ns) as f64 * 1e-9;
    let mut render = report.render_ns.clone();
    render.sort_unstable();
    let (p50, p99) = (percentile(&render, 0.5), percentile(&render, 0.99));
    let successes = report.episodes.iter().filter(|e| e.success).count();
    tracing::info!(
        episodes = report.episodes.len(),
        successes,
        cycles = report.cycles,
        stalled_cycles = report.stalled_cycles,
        frames = report.frames,
        stereo_render_p50_ms = p50,
        stereo_render_p99_ms = p99,
        real_time_factor = report.sim_s / wall_s,
        hand_travel_m = report.hand_travel_m,
        "simulation over"
    );
    let Some(path) = &cfg.summary_path else {
        return Ok(());
    };
    let episodes: Vec<_> = report
        .episodes
        .iter()
        .map(|e| {
            serde_json::json!({
                "task": e.task.name(), "instance": instance_name(e.instance),
                "instance_seed": match e.instance { Instance::Drawn(s) => Some(s), _ => None },
                "seed": e.seed, "success": e.success, "measure": e.measure,
                "time_s": e.time_s, "time_to_success_s": e.time_to_success_s,
                "cycles": e.cycles, "stalled_cycles": e.stalled_cycles, "collisions": e.collisions,
                "grasp_assists": e.grasp_assists,
            })
        })
        .collect();
    let json = serde_json::json!({
        "mode": format!("{:?}", cfg.mode).to_lowercase(),
        "cycles_per_s": rate_hz,
        "cycles": report.cycles, "stalled_cycles": report.stalled_cycles, "frames": report.frames,
        "stereo_render_ms": {"p50": p50, "p99": p99},
        "sim_s": report.sim_s, "wall_s": wall_s, "hand_travel_m": report.hand_travel_m,
        "episodes": episodes,
    });
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| service_error(&dir.display().to_string(), e))?;
    }
    std::fs::write(
        path,
        serde_json::to_string_pretty(&json).expect("serialises"),
    )
    .map_err(|e| service_error(&path.display().to_string(), e))
}

fn instance_name(i: Instance) -> &'static str {
    match i {
        Instance::Train => "train",
        Instance::Novel => "novel",
        Instance::Drawn(_) => "drawn",
    }
}
