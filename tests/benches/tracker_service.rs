//! Tracker latency through the service, from the frame stamps: `pp-tracker` on the simulator's
//! *bread on plate* episode (seed 7, 10 object points, LK with surface corners, the hand's
//! state), fed stereo frames and robot states over iceoryx2 at 15 Hz by this process, nothing
//! else running; the latency of a frame is its KeypointFrame's `t_tracked` minus its
//! `t_camera_publish`. Peer in the same run: the same service with `object_points = 0` (the
//! robot points only: receive, interpolate the arm's state, publish).
//!
//!   cargo build --release --bins && cargo bench -p pp_system_tests --bench tracker_service
//!   [-- --frames 150]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use pp_runtime::ipc::Ipc;
use pp_runtime::testing::TestDeployment;
use pp_sim::cameras::CameraRig;
use pp_sim::scene::SceneSpec;
use pp_sim::script::{Outcome, PlanPlayer, Variation, plan};
use pp_sim::tasks::{Split, Task};
use pp_sim::world::{World, home_pose};
use shared_types::{KeypointFrame, RobotState, StereoFrame, TrackingStatus};

const W: usize = 640;
const H: usize = 480;
const SEED: u64 = 7;

/// A release binary of the workspace (`cargo build --release --bins`).
fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("bench executable path");
    let dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target/release");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} not built: cargo build --release --bins",
        path.display()
    );
    path
}

struct Frame {
    images: [Vec<u8>; 2],
    state: RobotState,
}

/// The episode rendered beforehand, with the arm's state at each frame.
fn episode(frames: usize) -> Vec<Frame> {
    let task = Task::BreadOnPlate;
    let spec = SceneSpec::new(task);
    let mut world = World::new(spec, CameraRig::stereo()).expect("scene");
    let placement = world.reset(SEED, Split::Train);
    let player = PlanPlayer::new(
        home_pose(),
        plan(
            &placement,
            spec.instance,
            Outcome::Success,
            &Variation::none(),
            &home_pose(),
        ),
    );
    (0..frames)
        .map(|k| {
            let (mut a, mut b) = (vec![0u8; W * H * 3], vec![0u8; W * H * 3]);
            world.render(0, &mut a).expect("render");
            world.render(1, &mut b).expect("render");
            // SAFETY: RobotState is plain data: all zeros is a valid value.
            let mut state: RobotState = unsafe { std::mem::zeroed() };
            state.ee_pose = pp_geometry::pose_from_isometry(&world.ee_pose());
            state.gripper_width_m = world.gripper_width();
            state.gripper_grasped = world.grasped() as u32;
            let (pose, close) = player.at(k as f64 / 15.0);
            world.command(pose, close);
            world.step(66);
            Frame {
                images: [a, b],
                state,
            }
        })
        .collect()
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// Runs `pp-tracker` with `tracker_section` over the episode; the latency of each frame (ms).
fn run(t: &TestDeployment, tracker_section: &str, episode: &[Frame]) -> Vec<f64> {
    let config = t.write_config(tracker_section);
    let ipc = Ipc::open(&t.deployment(), "bench").expect("ipc");
    let stereo = ipc.publisher::<StereoFrame>().expect("stereo publisher");
    let robot = ipc.publisher::<RobotState>().expect("robot publisher");
    let keypoints = ipc.subscriber::<KeypointFrame>().expect("keypoints");
    let mut tracker: Child = Command::new(bin("pp-tracker"))
        .arg("--config")
        .arg(&config)
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("pp-tracker");
    let mut latencies = Vec::with_capacity(episode.len());
    // The first frame is published until the service answers (it starts up meanwhile).
    let mut k = 0;
    let started = Instant::now();
    while k < episode.len() {
        let f = &episode[k];
        let now = pp_runtime::monotonic_ns();
        robot
            .publish_in_place(|s| {
                *s = f.state;
                s.seq = k as u64 + 1;
                s.t_ns = now;
                true
            })
            .expect("robot state");
        stereo
            .publish_in_place(|s| {
                s.header.frame_seq = k as u64;
                s.header.cycle_id = shared_types::NO_CYCLE;
                s.header.width = W as u32;
                s.header.height = H as u32;
                s.header.view_flags = [0; 2];
                s.images[0].copy_from_slice(&f.images[0]);
                s.images[1].copy_from_slice(&f.images[1]);
                s.header.stamps = Default::default();
                s.header.stamps.t_capture_ns = [now; 2];
                s.header.stamps.t_camera_publish_ns = pp_runtime::monotonic_ns();
                true
            })
            .expect("stereo frame");
        let deadline = Instant::now() + Duration::from_millis(if k == 0 { 200 } else { 1000 });
        let mut answered = false;
        while Instant::now() < deadline && !answered {
            keypoints
                .drain(|kp| {
                    if kp.frame_seq == k as u64 {
                        answered = true;
                        let ms =
                            (kp.stamps.t_tracked_ns - kp.stamps.t_camera_publish_ns) as f64 / 1e6;
                        // The first frame initialises by correspondence (SIFT, off the
                        // per-frame path); every later one is tracked.
                        if k > 0 && kp.tracking != TrackingStatus::Initialising as u32 {
                            latencies.push(ms);
                        }
                    }
                })
                .expect("keypoints");
            std::thread::sleep(Duration::from_micros(200));
        }
        assert!(
            answered || k == 0,
            "pp-tracker did not answer frame {k} within a second"
        );
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "pp-tracker did not start"
        );
        if answered {
            k += 1;
            // 15 Hz, as the accuracy tests and the library bench.
            std::thread::sleep(Duration::from_millis(66));
        }
    }
    // SAFETY: kill(2) on the child's pid; SIGTERM asks the service to stop.
    unsafe { libc::kill(tracker.id() as i32, libc::SIGTERM) };
    let _ = tracker.wait();
    latencies
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let frames: usize = args
        .iter()
        .position(|a| a == "--frames")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(150);
    let t = TestDeployment::new("trkbench");
    let reference = t.dir.join("reference");
    let made = Command::new(bin("pp-sim"))
        .args([
            "demos",
            "--task",
            "bread-on-plate",
            "--count",
            "0",
            "--seed",
        ])
        .arg(SEED.to_string())
        .arg("--out")
        .arg(&reference)
        .output()
        .expect("pp-sim demos");
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let episode = episode(frames);
    let objects = format!(
        "[tracker]\nobject_points = 10\ncalibration = \"{}\"\nannotation = \"{}\"\n",
        path(&reference.join("calibration.json")),
        path(&reference.join("bread_on_plate/reference/annotation.json"))
    );
    let deployed = deployed_realtime();
    let mut as_deployed = run(&t, &format!("{objects}{deployed}"), &episode);
    let mut default_scheduling = run(&t, &objects, &episode);
    let mut robot_only = run(
        &t,
        &format!("[tracker]\nobject_points = 0\n{deployed}"),
        &episode,
    );
    let rows = [
        (
            "10 object points, as deployed (realtime)",
            quantiles(&mut as_deployed),
        ),
        (
            "10 object points, default scheduling",
            quantiles(&mut default_scheduling),
        ),
        ("robot points only, as deployed", quantiles(&mut robot_only)),
    ];
    println!(
        "tracker service bench: bread_on_plate seed {SEED}, 2 views 640x480 at 15 Hz, {} frames a run",
        as_deployed.len()
    );
    println!(
        "realtime as deploy/config/pointpolicy.toml: {}",
        deployed.lines().skip(1).collect::<Vec<_>>().join(", ")
    );
    println!(
        "{:<44} {:>8} {:>8}",
        "pp-tracker, t_tracked - t_camera_publish (ms)", "p50", "p99"
    );
    for (name, (p50, p99)) in rows {
        println!("{name:<44} {p50:>8.2} {p99:>8.2}");
    }
    let ((o50, o99), (r50, r99)) = (rows[0].1, rows[2].1);
    println!(
        "{:<44} {:>8.2} {:>8.2}",
        "objects minus robot-only, as deployed",
        o50 - r50,
        o99 - r99
    );
    println!("{:<44} {:>8} {:>8.2}", "goal p99 (issue 5)", "", 5.0);
}

fn quantiles(v: &mut [f64]) -> (f64, f64) {
    (percentile(v, 0.5), percentile(v, 0.99))
}

/// The `[tracker.realtime]` section of the installed configuration's template, so that the
/// bench measures the service as it is deployed.
fn deployed_realtime() -> String {
    let template: toml::Table = include_str!("../../deploy/config/pointpolicy.toml")
        .parse()
        .expect("deploy/config/pointpolicy.toml");
    let realtime = template["tracker"]["realtime"]
        .as_table()
        .expect("deploy/config/pointpolicy.toml: [tracker.realtime]");
    format!("[tracker.realtime]\n{realtime}")
}

fn path(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}
