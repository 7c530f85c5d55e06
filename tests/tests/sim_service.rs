//! The `sim` service on its own, driven over its iceoryx2 topics like the camera's and the
//! bridge's `sim` backends drive it: lockstep advances once per new command (and after the
//! timeout without one), real time follows the wall clock.

mod common;

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{bin, signal, wait_with_deadline};
use nalgebra::{Isometry3, Vector3};
use pp_geometry::{isometry_from_pose, pose_from_isometry};
use pp_runtime::ipc::{FramePublisher, FrameSubscriber, Ipc};
use pp_runtime::testing::TestDeployment;
use shared_types::names::Topic;
use shared_types::{CycleStamps, RobotState, StereoFrame, TargetCommand};

/// The simulator under test; killed if the test fails before it stops it (a `pp-sim` left
/// rendering slows every test after it).
struct Sim(Option<Child>);

impl Drop for Sim {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn start(config: &std::path::Path) -> Sim {
    Sim(Some(
        Command::new(bin("pp-sim"))
            .arg("--config")
            .arg(config)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start pp-sim"),
    ))
}

fn home() -> Isometry3<f64> {
    Isometry3::from_parts(
        Vector3::new(0.45, 0.0, 0.30).into(),
        pp_geometry::backtrack::reference_reset_orientation(),
    )
}

fn command(seq: u64, target: &Isometry3<f64>) -> TargetCommand {
    TargetCommand {
        seq,
        epoch: pp_runtime::process_epoch(),
        cycle_id: seq,
        stamps: CycleStamps::default(),
        pose: pose_from_isometry(target),
        gripper_close: 0,
        flags: 0,
        mac: [0; 16],
    }
}

struct Probe {
    frames: FrameSubscriber<StereoFrame>,
    states: FrameSubscriber<RobotState>,
    commands: FramePublisher<TargetCommand>,
}

impl Probe {
    /// The ports the camera's and the bridge's `sim` backends use.
    fn on(ipc: &Ipc) -> Probe {
        Probe {
            frames: ipc.subscriber_as(Topic::SimStereo).unwrap(),
            states: ipc.subscriber_as(Topic::SimRobotState).unwrap(),
            commands: ipc.publisher_as(Topic::SimCommand).unwrap(),
        }
    }

    /// New frames (their sequence numbers) and the newest state, over `window`.
    fn watch(&self, window: Duration) -> (Vec<u64>, usize, Option<RobotState>) {
        let end = Instant::now() + window;
        let (mut frames, mut states, mut last) = (Vec::new(), 0, None);
        while Instant::now() < end {
            self.frames
                .drain(|f| frames.push(f.header.frame_seq))
                .unwrap();
            self.states
                .drain(|s| {
                    states += 1;
                    last = Some(*s);
                })
                .unwrap();
            std::thread::sleep(Duration::from_millis(2));
        }
        (frames, states, last)
    }

    /// Waits up to `timeout` for the first frame; returns how long it took.
    fn first_frame(&self, timeout: Duration) -> Option<Duration> {
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            let mut got = false;
            self.frames.drain(|_| got = true).unwrap();
            if got {
                return Some(t0.elapsed());
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        None
    }
}

fn stop(mut sim: Sim) {
    let mut child = sim.0.take().expect("running");
    signal(&child, libc::SIGTERM);
    let status = wait_with_deadline(&mut child, Duration::from_secs(10));
    assert_eq!(status.code(), Some(0), "pp-sim stops cleanly on SIGTERM");
}

#[test]
fn lockstep_advances_once_per_new_command_and_after_the_timeout() {
    let t = TestDeployment::new("simlock");
    let config = t.write_config(
        "[sim]\ntask = \"bread_on_plate\"\nmode = \"lockstep\"\nlockstep_timeout_ms = 3000\n",
    );
    {
        let ipc = Ipc::open(&t.deployment(), "probe").unwrap();
        let p = Probe::on(&ipc);
        let child = start(&config);
        // The first advance without a command comes after the timeout (the service's opening
        // frame may go out before this probe's subscriber exists).
        let waited = p
            .first_frame(Duration::from_secs(20))
            .expect("a frame after the timeout");
        let (_, _, state) = p.watch(Duration::from_millis(300));
        let start_y = state.map_or(0.0, |s| s.ee_pose.position_m[1]);

        let target = Isometry3::from_parts(
            (home().translation.vector + Vector3::new(0.0, 0.1, 0.0)).into(),
            home().rotation,
        );
        p.commands.publish(&command(1, &target)).unwrap();
        let t0 = Instant::now();
        let (frames, _, state) = p.watch(Duration::from_millis(800));
        assert_eq!(
            frames.len(),
            1,
            "one cycle per command (first frame after {waited:?})"
        );
        let s = state.expect("a state with the frame");
        assert_eq!(s.last_command_seq, 1);
        let moved = s.ee_pose.position_m[1] - start_y;
        assert!(
            moved > 0.01 && moved < 0.1,
            "one cycle moves the hand part of the way: {moved} m"
        );
        assert!(t0.elapsed() < Duration::from_millis(1000));

        // The same command again: no new cycle before the timeout (3 s after the last one).
        p.commands.publish(&command(1, &target)).unwrap();
        let (frames, _, _) = p.watch(Duration::from_millis(1200));
        assert!(
            frames.is_empty(),
            "a repeated command does not advance the world"
        );

        // Without a command, the world advances after the timeout, on the last target.
        let (frames, _, state) = p.watch(Duration::from_millis(3000));
        assert!(!frames.is_empty(), "the timeout advances the world");
        let s = state.unwrap();
        assert!(isometry_from_pose(&s.ee_pose).translation.y > start_y + moved);
        stop(child);
    }
    assert_eq!(t.leftovers(), Vec::<std::path::PathBuf>::new());
}

#[test]
fn real_time_follows_the_wall_clock() {
    let t = TestDeployment::new("simrt");
    let config = t.write_config("[sim]\ntask = \"close_drawer\"\nmode = \"realtime\"\nrender_hz = 4.0\nstate_rate_hz = 100.0\n");
    {
        let ipc = Ipc::open(&t.deployment(), "probe").unwrap();
        let p = Probe::on(&ipc);
        let child = start(&config);
        p.first_frame(Duration::from_secs(20))
            .expect("frames in real time");
        let target = Isometry3::from_parts(
            (home().translation.vector + Vector3::new(0.05, 0.0, -0.1)).into(),
            home().rotation,
        );
        p.commands.publish(&command(1, &target)).unwrap();
        let (frames, states, state) = p.watch(Duration::from_secs(3));
        assert!(
            frames.len() >= 6,
            "about 4 frames a second: {}",
            frames.len()
        );
        assert!(frames.windows(2).all(|w| w[1] > w[0]));
        assert!(states >= 100, "state at about 100 Hz: {states} in 3 s");
        let s = state.unwrap();
        let err =
            (isometry_from_pose(&s.ee_pose).translation.vector - target.translation.vector).norm();
        assert!(
            err < 0.01,
            "the hand reaches the target in real time: {err} m off"
        );
        stop(child);
    }
    assert_eq!(t.leftovers(), Vec::<std::path::PathBuf>::new());
}

/// `instance = "drawn"`: each episode shows the next drawn instance, and the summary says which.
#[test]
fn drawn_instances_change_with_each_episode() {
    let t = TestDeployment::new("simdrawn");
    let summary = t.dir.join("sim.json");
    let config = t.write_config(&format!(
        "[sim]\ntask = \"bottle_upright\"\ninstance = \"drawn\"\ninstance_seed = 1000300\n\
         mode = \"lockstep\"\nlockstep_timeout_ms = 10\nepisode_s = 1.0\nepisodes = 3\n\
         summary_path = {:?}\n",
        summary.display().to_string()
    ));
    let mut child = start(&config).0.take().unwrap();
    let status = wait_with_deadline(&mut child, Duration::from_secs(60));
    assert_eq!(status.code(), Some(0), "pp-sim ends after its episodes");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let shown: Vec<_> = json["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            (
                e["instance"].as_str().unwrap().to_owned(),
                e["instance_seed"].as_u64(),
            )
        })
        .collect();
    assert_eq!(
        shown,
        (0..3)
            .map(|k| ("drawn".to_owned(), Some(1000300 + k)))
            .collect::<Vec<_>>()
    );
    assert_eq!(t.leftovers(), Vec::<std::path::PathBuf>::new());
}
