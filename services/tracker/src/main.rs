//! `pp-tracker`: StereoFrame + RobotState -> KeypointFrame.

#![forbid(unsafe_code)]

use pp_geometry::isometry_from_pose;
use pp_runtime::clock::sleep_until_ns;
use pp_runtime::epoch::{EpochSeen, PeerEpoch};
use pp_runtime::ipc::{FramePublisher, FrameSubscriber};
use pp_runtime::{
    Beats, Health, Next, Result, RuntimeError, ServiceSection, Task, Wakes, Woke, exit_on_error,
    serve,
};
use pp_tracker::history::RobotHistory;
use pp_tracker::instances::InstanceChoice;
use pp_tracker::occluder::Hand;
use pp_tracker::{TrackerConfig, build_keypoints, fill_objects, setup};
use shared_types::{
    KeypointFrame, NO_CYCLE, RobotState, ServiceCounters, ServiceId, ServiceState, StereoFrame,
    TrackingStatus,
};

/// Running with the arm's state and the objects in hand; Degraded without either.
fn health(has_robot_state: bool, lost: bool) -> ServiceState {
    if has_robot_state && !lost {
        ServiceState::Running
    } else {
        ServiceState::Degraded
    }
}

fn main() {
    exit_on_error(ServiceId::Tracker, run);
}

fn run() -> Result<()> {
    let (ctx, cfg) = pp_runtime::start::<TrackerConfig>(ServiceId::Tracker)?;
    opencv::core::set_num_threads(cfg.opencv_threads as i32)
        .map_err(|e| RuntimeError::failed("opencv threads", e))?;
    let files = cfg
        .object_files()
        .map_err(|e| ctx.field_error("tracker", e))?;
    let objects = match files {
        Some(files) => Some(InstanceChoice::new(setup::instance_trackers(
            &ctx.config,
            &cfg,
            files,
        )?)),
        None => None,
    };
    let delay_ns = cfg.test_delay_until_ms.map(|ms| (ms * 1e6) as u64);
    if let Some(ms) = cfg.test_delay_until_ms {
        tracing::warn!(
            ms,
            "test knob: each cycle's points held until this long after capture"
        );
    }
    let inputs = Inputs {
        stereo: ctx.ipc.subscriber()?,
        robot: ctx.ipc.subscriber()?,
    };
    let mut tracker = Tracker {
        objects,
        out: ctx.ipc.publisher()?,
        history: RobotHistory::new(),
        max_gap_ns: (cfg.robot_state_max_gap_ms * 1e6) as u64,
        delay_ns,
        lost: false,
        episode: 0,
        counters: ServiceCounters::default(),
        last_cycle: NO_CYCLE,
        camera_epoch: PeerEpoch::default(),
        bridge_epoch: PeerEpoch::default(),
    };
    serve(&ctx, cfg.realtime(), &inputs, &mut tracker)?;
    Ok(())
}

struct Inputs {
    stereo: FrameSubscriber<StereoFrame>,
    robot: FrameSubscriber<RobotState>,
}

#[derive(Clone, Copy, PartialEq)]
enum Wake {
    Stereo,
    Robot,
}

struct Tracker {
    /// The objects' tracker (none when the deployment tracks no object points).
    objects: Option<InstanceChoice>,
    out: FramePublisher<KeypointFrame>,
    history: RobotHistory,
    max_gap_ns: u64,
    /// The test knob `test_delay_until_ms`.
    delay_ns: Option<u64>,
    lost: bool,
    /// The episode of the frames (the simulator's evaluation); a new one starts the objects
    /// afresh from the annotation, as a restarted tracker would, without a restart.
    episode: u64,
    counters: ServiceCounters,
    last_cycle: u64,
    /// A restarted camera or bridge starts its counts again; the tracker works by time stamps,
    /// so it only counts the restart.
    camera_epoch: PeerEpoch,
    bridge_epoch: PeerEpoch,
}

impl Tracker {
    /// One stereo frame: its KeypointFrame, or a counted rejection without a robot state.
    fn on_frame(&mut self, frame: &StereoFrame) -> Result<()> {
        match self
            .camera_epoch
            .see(frame.header.stamps.cycle_epoch, pp_runtime::monotonic_ns())
        {
            EpochSeen::Same => {}
            EpochSeen::Restarted => self.counters.resyncs += 1,
            EpochSeen::Older | EpochSeen::Future => {
                // A dead camera's frame (a queue drained late): not of now.
                self.counters.rejected += 1;
                return Ok(());
            }
        }
        if frame.header.stamps.episode != self.episode {
            self.episode = frame.header.stamps.episode;
            if let Some(o) = self.objects.as_mut() {
                o.restart();
                self.lost = false;
            }
            tracing::info!(
                episode = self.episode,
                "new episode: objects from the annotation again"
            );
        }
        // The arm at the capture time of the frame.
        let Some(r) = self
            .history
            .at(frame.header.stamps.t_capture_latest_ns(), self.max_gap_ns)
        else {
            // No robot state near the capture (none yet, or the stream stalled): the robot
            // points are unknown, the cycle gets no KeypointFrame.
            self.counters.rejected += 1;
            return Ok(());
        };
        let (objects, lost, delay_ns) = (&mut self.objects, &mut self.lost, self.delay_ns);
        let mut failed = None;
        self.out.publish_in_place(|kp| {
            build_keypoints(frame, &r, kp);
            if let Some(o) = objects.as_mut() {
                let hand = Hand::franka(
                    isometry_from_pose(&r.ee_pose),
                    r.gripper_width_m,
                    r.gripper_grasped != 0,
                );
                match o.process([&frame.images[0], &frame.images[1]], Some(&hand)) {
                    Ok(report) => {
                        *lost = report.status == TrackingStatus::Lost;
                        fill_objects(report, kp);
                    }
                    Err(e) => {
                        failed = Some(e);
                        return false;
                    }
                }
            }
            if let Some(d) = delay_ns
                && frame.header.cycle_id != NO_CYCLE
            {
                sleep_until_ns(frame.header.stamps.t_capture_latest_ns() + d);
            }
            true
        })?;
        if let Some(e) = failed {
            return Err(RuntimeError::failed("object tracking", e));
        }
        self.counters.handled += 1;
        if frame.header.cycle_id != NO_CYCLE {
            self.last_cycle = frame.header.cycle_id;
        }
        Ok(())
    }
}

impl Task for Tracker {
    type Inputs = Inputs;
    type Wake = Wake;

    fn wakes<'i>(&self, inputs: &'i Inputs, wakes: &mut Wakes<'i, Wake>) {
        wakes.frames(&inputs.stereo, Wake::Stereo);
        wakes.frames(&inputs.robot, Wake::Robot);
    }

    fn on_wake(&mut self, inputs: &Inputs, woke: Woke<Wake>, beats: &mut Beats) -> Result<Next> {
        if woke == Woke::Heartbeat {
            return Ok(Next::Wait);
        }
        // The robot state may have arrived in the same wake-up as a frame: read it first.
        inputs.robot.drain(|r| {
            match self.bridge_epoch.see(r.epoch, pp_runtime::monotonic_ns()) {
                EpochSeen::Older | EpochSeen::Future => return,
                seen => self.counters.resyncs += (seen == EpochSeen::Restarted) as u64,
            }
            self.history.push(*r);
        })?;
        if woke.is(Wake::Stereo) {
            inputs.stereo.try_drain(|frame| {
                self.on_frame(frame)?;
                beats.between_inputs(self.health())
            })?;
        }
        Ok(Next::Wait)
    }

    fn health(&self) -> Health {
        let state = health(self.history.newest().is_some(), self.lost);
        Health::of(state, self.last_cycle, self.counters)
    }
}
