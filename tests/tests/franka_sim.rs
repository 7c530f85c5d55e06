//! The controller and the bridge's `fci` backend against franka-sim, a MuJoCo server speaking
//! the FCI protocol on loopback with the FR3's motion limits and communication constraints
//! enforced (issue: controller and Franka bridge). The test process plays camera, tracker and
//! policy (it publishes the KeypointFrames and ActionFrames of each 6 Hz cycle) and, where the
//! watchdog is not under test, the watchdog's verdicts.

mod common;

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::{bin, signal, wait_with_deadline};
use pp_runtime::ipc::{FramePublisher, FrameSubscriber, Ipc};
use pp_runtime::monotonic_ns;
use pp_runtime::testing::TestDeployment;
use shared_types::{
    ActionFrame, CycleStamps, Heartbeat, KeypointFrame, Pose, RobotMode, RobotState, SafetyState,
    SafetyVerdict, ServiceId, ServiceState, TargetCommand, TrackingStatus, command_flags,
    robot_errors,
};

const CYCLE: Duration = Duration::from_micros(166_667);

/// A child whose output lines are collected, for assertions on what it said.
struct Logged {
    child: Child,
    lines: Arc<Mutex<Vec<String>>>,
}

impl Logged {
    fn spawn(mut cmd: Command) -> Logged {
        let mut child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn");
        let lines = Arc::new(Mutex::new(Vec::new()));
        for stream in [
            Box::new(child.stdout.take().unwrap()) as Box<dyn std::io::Read + Send>,
            Box::new(child.stderr.take().unwrap()),
        ] {
            let lines = lines.clone();
            std::thread::spawn(move || {
                for l in BufReader::new(stream).lines().map_while(Result::ok) {
                    lines.lock().unwrap().push(l);
                }
            });
        }
        Logged { child, lines }
    }

    fn text(&self) -> String {
        self.lines.lock().unwrap().join("\n")
    }

    fn wait_for_line(&self, timeout: Duration, what: &str) -> bool {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if self.lines.lock().unwrap().iter().any(|l| l.contains(what)) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        false
    }

    fn stop(&mut self) -> std::process::ExitStatus {
        signal(&self.child, libc::SIGTERM);
        wait_with_deadline(&mut self.child, Duration::from_secs(10))
    }
}

impl Drop for Logged {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn franka_sim_program() -> PathBuf {
    let default = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../.deps/franka-sim/bin/run-franka-sim-server");
    let p = std::env::var_os("FRANKA_SIM")
        .map(PathBuf::from)
        .unwrap_or(default);
    assert!(p.exists(), "{} missing: run scripts/setup.sh", p.display());
    p
}

fn fr3_model() -> PathBuf {
    let default = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.deps/fr3.xml");
    std::env::var_os("FR3_MJCF")
        .map(PathBuf::from)
        .unwrap_or(default)
}

/// A free TCP port on loopback (the FCI command port of this test's franka-sim).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn start_franka_sim(port: u16) -> Logged {
    start_franka_sim_with(port, false)
}

/// With `hand`, franka-sim also serves a Franka Hand on its fixed port 1338.
fn start_franka_sim_with(port: u16, hand: bool) -> Logged {
    // The real FCI controller is a machine of its own: give the simulated one CPU 0 and the
    // highest CFS weight, while the bridge's 1 kHz loop runs at FIFO on CPU 1. Not a real-time
    // class: franka-sim (Python) needs 85-95 % of a CPU here, and under SCHED_RR that crosses
    // the kernel's real-time budget (sched_rt_runtime_us, 95 %), which then stalls it for up to
    // 53 ms here; those stalls cost 3-6 % of command cycles and left joint-jerk spikes in the
    // Cartesian IK that franka-sim judges, one of which aborted a CI run by reflex. At nice -20
    // it lost no cycle in the same runs. On both CPUs at RR it starved the other services.
    let mut cmd = Command::new("/usr/bin/nice");
    cmd.args(["-n", "-20"]);
    if std::path::Path::new("/usr/bin/taskset").exists() {
        cmd.args(["/usr/bin/taskset", "-c", "0"]);
    }
    cmd.arg(franka_sim_program());
    cmd.args(["--enforce-motion-limits", "--enforce-comm-constraints"]);
    if !hand {
        cmd.arg("--no-gripper");
    }
    cmd.arg("--port")
        .arg(port.to_string())
        .env("FR3_MJCF", fr3_model())
        .env("FRANKA_REALTIME", "ignore");
    let sim = Logged::spawn(cmd);
    if hand {
        assert!(
            sim.wait_for_line(Duration::from_secs(60), "Gripper server listening"),
            "franka-sim's hand did not start:\n{}",
            sim.text()
        );
    }
    assert!(
        sim.wait_for_line(
            Duration::from_secs(60),
            "Server ready for new client connection"
        ),
        "franka-sim did not start:\n{}",
        sim.text()
    );
    sim
}

fn start_service(name: &str, config: &std::path::Path) -> Logged {
    let mut cmd = Command::new(bin(&format!("pp-{name}")));
    cmd.arg("--config").arg(config);
    Logged::spawn(cmd)
}

/// The test's own ports: it publishes what camera, tracker and policy would, and watches
/// what controller, bridge and watchdog do.
struct Rig {
    keypoints: FramePublisher<KeypointFrame>,
    actions: FramePublisher<ActionFrame>,
    /// Opened at the first verdict the test gives: the verdict topic takes one publisher,
    /// which is the watchdog's where it runs.
    verdicts_out: Option<FramePublisher<SafetyVerdict>>,
    robot: FrameSubscriber<RobotState>,
    commands: FrameSubscriber<TargetCommand>,
    verdicts: FrameSubscriber<SafetyVerdict>,
    heartbeats: FrameSubscriber<Heartbeat>,
    ipc: Ipc,
    /// The watchdog's key: the test signs the verdicts it gives as the watchdog would.
    watchdog_key: pp_runtime::auth::Key,
    cycle: u64,
    verdict_seq: u64,
    pub last_robot: Option<RobotState>,
    pub commands_seen: Vec<TargetCommand>,
    pub verdicts_seen: Vec<(u64, SafetyVerdict)>,
    pub beats: Vec<Heartbeat>,
}

impl Rig {
    fn new(t: &TestDeployment) -> Rig {
        let ipc = Ipc::open(&t.deployment(), "test-rig").unwrap();
        Rig {
            keypoints: ipc.publisher().unwrap(),
            actions: ipc.publisher().unwrap(),
            verdicts_out: None,
            robot: ipc.subscriber().unwrap(),
            commands: ipc.subscriber().unwrap(),
            verdicts: ipc.subscriber().unwrap(),
            heartbeats: ipc.subscriber().unwrap(),
            ipc,
            watchdog_key: t.key(ServiceId::Watchdog),
            cycle: 0,
            verdict_seq: 0,
            last_robot: None,
            commands_seen: Vec::new(),
            verdicts_seen: Vec::new(),
            beats: Vec::new(),
        }
    }

    fn poll(&mut self) {
        let now = monotonic_ns();
        if let Some(r) = self.robot.latest().unwrap() {
            self.last_robot = Some(r);
        }
        let c = &mut self.commands_seen;
        self.commands.drain(|cmd| c.push(*cmd)).unwrap();
        let v = &mut self.verdicts_seen;
        self.verdicts.drain(|x| v.push((now, *x))).unwrap();
        let b = &mut self.beats;
        self.heartbeats.drain(|h| b.push(*h)).unwrap();
    }

    fn wait_robot(&mut self, timeout: Duration) -> RobotState {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            self.poll();
            if let Some(r) = self.last_robot {
                return r;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        panic!("no RobotState from the bridge");
    }

    /// Acts as the watchdog (for tests where it is not under test).
    fn send_verdict(&mut self, state: SafetyState) {
        self.verdict_seq += 1;
        let mut v = SafetyVerdict {
            seq: self.verdict_seq,
            epoch: pp_runtime::process_epoch(),
            t_ns: monotonic_ns(),
            cycle_id: self.cycle,
            state: state as u32,
            reason: 0,
            source: 0,
            _reserved: 0,
            mac: [0; 16],
        };
        self.watchdog_key.sign(&mut v);
        let ipc = &self.ipc;
        self.verdicts_out
            .get_or_insert_with(|| ipc.publisher().expect("the verdict topic's one publisher"))
            .publish(&v)
            .unwrap();
    }

    /// One cycle: a KeypointFrame (what the watchdog times) and the policy's ActionFrame.
    fn send_cycle(&mut self, target: Pose, captured_ns: u64) {
        self.cycle += 1;
        let stamps = CycleStamps {
            t_capture_ns: [captured_ns; 2],
            t_camera_publish_ns: captured_ns,
            t_tracked_ns: monotonic_ns(),
            ..Default::default()
        };
        let cycle = self.cycle;
        self.keypoints
            .publish_in_place(|k| {
                *k = KeypointFrame {
                    cycle_id: cycle,
                    epoch: pp_runtime::process_epoch(),
                    frame_seq: cycle,
                    stamps,
                    robot_state_seq: 0,
                    robot_points_m: [[0.0; 3]; 9],
                    object_points_m: [[0.0; 3]; 16],
                    object_reprojection_px: [0.0; 16],
                    object_count: 0,
                    object_visible_mask: 0,
                    tracking: TrackingStatus::Ok as u32,
                    gripper_closed: 0,
                    view_flags: [0; 2],
                };
                true
            })
            .unwrap();
        self.send_action(cycle, target, stamps);
    }

    fn send_action(&mut self, cycle: u64, target: Pose, mut stamps: CycleStamps) {
        stamps.t_action_ns = monotonic_ns();
        self.actions
            .publish_in_place(|a| {
                *a = ActionFrame {
                    epoch: pp_runtime::process_epoch(),
                    cycle_id: cycle,
                    stamps,
                    target_pose: target,
                    gripper_close: 0,
                    _reserved: 0,
                    chunk_robot_points_m: [[[0.0; 3]; 9]; 20],
                    chunk_gripper: [0.0; 20],
                };
                true
            })
            .unwrap();
    }
}

fn config(t: &TestDeployment, port: u16, home: [f64; 3], watchdog_services: &str) -> PathBuf {
    let lo = [home[0] - 0.12, home[1] - 0.12, home[2] - 0.10];
    let hi = [home[0] + 0.12, home[1] + 0.12, home[2] + 0.10];
    t.write_config(&format!(
        r#"
[envelope]
workspace_min_m = [{:.4}, {:.4}, {:.4}]
workspace_max_m = [{:.4}, {:.4}, {:.4}]
max_translation_step_m = 0.05
max_rotation_step_rad = 0.2
# The tests give the verdicts themselves, one a cycle, not the watchdog's 50 Hz.
run_valid_ms = 500.0

[franka-bridge]
backend = "fci"
deadman_ms = 300.0
[franka-bridge.fci]
host = "127.0.0.1:{port}"
realtime = "ignore"
state_timeout_ms = 1000.0
limits = [0.2, 0.4, 10.0]
# As deployed (deploy/config/pointpolicy.toml: FIFO 80 on CPU 1): the bridge's 1 kHz loop
# must not wait behind the test's other processes, nor share a CPU with franka-sim's physics.
[franka-bridge.realtime]
fifo_priority = 20
cpus = [1]

[watchdog]
services = [{watchdog_services}]
camera_timeout_ms = 1000.0
heartbeat_timeout_ms = 300.0
"#,
        lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]
    ))
}

fn position(p: &Pose) -> [f64; 3] {
    p.position_m
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn offset(home: &Pose, d: [f64; 3]) -> Pose {
    Pose {
        position_m: [
            home.position_m[0] + d[0],
            home.position_m[1] + d[1],
            home.position_m[2] + d[2],
        ],
        orientation_xyzw: home.orientation_xyzw,
    }
}

fn franka_sim_refused_nothing(sim: &Logged) {
    let log = sim.text().to_lowercase();
    for bad in ["communication_constraints_violation", "reflex", "violation"] {
        assert!(
            !log.contains(bad),
            "franka-sim reported {bad:?}:\n{}",
            sim.text()
        );
    }
}

/// A boot: franka-sim, the bridge (fci) to read the start pose, then the config around it.
fn boot(tag: &str, watchdog_services: &str) -> (TestDeployment, Logged, u16, Rig, Pose) {
    let t = TestDeployment::new(tag);
    let port = free_port();
    let sim = start_franka_sim(port);
    // A first config with a placeholder box, only to learn the start pose.
    let cfg = config(&t, port, [0.3, 0.0, 0.5], watchdog_services);
    let mut rig = Rig::new(&t);
    let mut probe = start_service("franka-bridge", &cfg);
    let home = rig.wait_robot(Duration::from_secs(20)).ee_pose;
    assert_eq!(probe.stop().code(), Some(0), "{}", probe.text());
    rig.last_robot = None;
    (t, sim, port, rig, home)
}

/// How many times a scenario is tried when the host, not the code under test, spoils it.
const ATTEMPTS: usize = 3;
const PAUSE_BETWEEN_ATTEMPTS: Duration = Duration::from_secs(5);

/// Runs `attempt` until one says what the test is about. An attempt is spoiled (`Err`) only
/// when the arm aborted before the event under test because the robot had lost commands (see
/// [`commands_lost`]): libfranka requires a host that keeps the 1 kHz loop in time and a CI
/// VM does not always (a pause of the whole VM for 15 ms every 100 ms aborts these motions
/// here by reflex; pausing only franka-sim's CPU does not). Every assertion of an attempt
/// still fails the test at once, and an arm that faults with its commands received fails it.
fn keeping_time(mut attempt: impl FnMut() -> Result<(), String>) {
    let mut spoiled = Vec::new();
    for n in 1..=ATTEMPTS {
        match attempt() {
            Ok(()) => return,
            Err(why) => {
                println!("attempt {n} spoiled by the host: {why}");
                spoiled.push(why);
                // A VM's noisy spell passes: do not start the next attempt inside it.
                if n < ATTEMPTS {
                    std::thread::sleep(PAUSE_BETWEEN_ATTEMPTS);
                }
            }
        }
    }
    panic!(
        "all {ATTEMPTS} attempts were spoiled by the host losing real time:\n{}",
        spoiled.join("\n")
    );
}

/// The share of the last 100 commands received, where the bridge's fault says the robot
/// aborted the motion with under 95 % of them: the robot's own report (libfranka's
/// `control_command_success_rate` line), not the bridge's reading of it.
fn commands_lost(bridge: &Logged) -> Option<f64> {
    let text = bridge.text();
    let fault = text.lines().find(|l| l.contains("robot fault"))?;
    let (_, rest) = fault.split_once("control_command_success_rate: ")?;
    let rate: f64 = rest
        .split(|c: char| !(c.is_ascii_digit() || c == '.'))
        .next()?
        .parse()
        .ok()?;
    (rate < 0.95).then_some(rate)
}

/// An arm that faulted `when`: a spoiled attempt if the robot had lost commands, else a
/// failure of the test.
fn spoiled(bridge: &Logged, when: &str) -> String {
    match commands_lost(bridge) {
        Some(rate) => {
            let text = bridge.text();
            let said: Vec<&str> = text
                .lines()
                .filter(|l| l.contains("robot fault") || l.contains("at the fault"))
                .collect();
            format!(
                "the arm aborted {when} with {:.0} % of the last 100 commands received; the bridge:\n{}",
                rate * 100.0,
                said.join("\n")
            )
        }
        None => panic!(
            "the arm faulted {when} with its commands received:\n{}",
            bridge.text()
        ),
    }
}

/// Whether the bridge has said it faulted (its heartbeat or its RobotState).
fn bridge_faulted(rig: &Rig) -> bool {
    rig.beats.iter().any(|b| {
        b.service == ServiceId::FrankaBridge as u32 && b.state == ServiceState::Faulted as u32
    }) || rig
        .last_robot
        .is_some_and(|r| r.mode == RobotMode::Faulted as u32)
}

#[test]
fn streams_a_minute_of_6_hz_targets_without_a_reflex_and_settles_within_2_mm() {
    keeping_time(|| {
        let (t, sim, port, mut rig, home) = boot("fsimstream", r#""controller", "franka-bridge""#);
        let cfg = config(
            &t,
            port,
            home.position_m,
            r#""controller", "franka-bridge""#,
        );
        let mut bridge = start_service("franka-bridge", &cfg);
        let mut controller = start_service("controller", &cfg);
        let mut watchdog = start_service("watchdog", &cfg);
        rig.wait_robot(Duration::from_secs(20));

        // Policy-like targets: a walk with steps of up to 4.7 cm a cycle (near the envelope's 5 cm),
        // kept in a box below the start (franka-sim's start pose has the arm high, near
        // full extension, where upward moves approach the singularity), for 60 s at 6 Hz.
        let mut d = [0.0f64; 3];
        let mut rng = 12345u64;
        let mut next = || {
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((rng >> 33) as f64 / (1u64 << 31) as f64) * 2.0 - 1.0
        };
        let start = Instant::now();
        let mut k = 0u32;
        let seconds = std::env::var("PP_STREAM_SECONDS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(60);
        while start.elapsed() < Duration::from_secs(seconds) {
            let due = start + CYCLE * k;
            if let Some(w) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(w);
            }
            k += 1;
            let step = [next() * 0.03, next() * 0.03, next() * 0.02];
            d[0] = (d[0] + step[0]).clamp(-0.08, 0.08);
            d[1] = (d[1] + step[1]).clamp(-0.08, 0.08);
            d[2] = (d[2] + step[2]).clamp(-0.10, 0.0);
            rig.send_cycle(offset(&home, d), monotonic_ns());
            rig.poll();
        }
        // Let the arm settle on the last target, still commanded: silent, the dead-man timer
        // would hold the arm where it is (Hold brakes), short of the target.
        let settle = Instant::now();
        while settle.elapsed() < Duration::from_secs(4) {
            std::thread::sleep(CYCLE);
            rig.send_cycle(offset(&home, d), monotonic_ns());
            rig.poll();
        }
        rig.poll();
        if bridge_faulted(&rig) {
            return Err(spoiled(&bridge, "mid-stream"));
        }
        let robot = rig.last_robot.expect("robot state");
        let accepted: Vec<&TargetCommand> = rig
            .commands_seen
            .iter()
            .filter(|c| c.flags & command_flags::REJECTED == 0)
            .collect();
        assert!(
            accepted.len() as u64 > seconds * 5,
            "only {} of {} commands accepted (the watchdog must run the cycle)\nwatchdog:\n{}\nbridge:\n{}\nfranka-sim:\n{}",
            accepted.len(),
            rig.commands_seen.len(),
            watchdog.text(),
            bridge.text(),
            sim.text()
        );
        let last_target = accepted.last().unwrap().pose;
        let off = distance(position(&robot.ee_pose), position(&last_target));
        assert!(
            off < 0.002,
            "final pose {:.1} mm from the last target: robot {:?} mode {} errors {:#x}, target {:?}\nbridge:\n{}",
            off * 1000.0,
            robot.ee_pose.position_m,
            robot.mode,
            robot.error_flags,
            last_target.position_m,
            bridge.text()
        );
        assert_eq!(robot.error_flags, 0);
        assert_ne!(robot.mode, RobotMode::Faulted as u32);
        assert!(
            rig.beats
                .iter()
                .all(|b| b.state != ServiceState::Faulted as u32),
            "a service faulted"
        );
        assert!(
            rig.verdicts_seen
                .iter()
                .all(|(_, v)| v.state != SafetyState::Stop as u32),
            "the watchdog stopped"
        );

        assert_eq!(watchdog.stop().code(), Some(0));
        assert_eq!(controller.stop().code(), Some(0));
        assert_eq!(bridge.stop().code(), Some(0), "{}", bridge.text());
        let out = bridge.text();
        let stats = out
            .lines()
            .find(|l| l.contains("loop cycles"))
            .unwrap_or_else(|| panic!("no loop statistics:\n{out}"));
        println!("bridge: {stats}");
        franka_sim_refused_nothing(&sim);
        Ok(())
    })
}

#[test]
fn killing_franka_sim_mid_motion_is_a_bridge_fault_and_stop_within_100_ms() {
    keeping_time(|| {
        let (t, mut sim, port, mut rig, home) =
            boot("fsimkill", r#""controller", "franka-bridge""#);
        let cfg = config(
            &t,
            port,
            home.position_m,
            r#""controller", "franka-bridge""#,
        );
        let bridge = start_service("franka-bridge", &cfg);
        let _controller = start_service("controller", &cfg);
        let watchdog = start_service("watchdog", &cfg);
        rig.wait_robot(Duration::from_secs(20));
        // Move for 3 s so the kill lands mid-motion, and on until the watchdog says Run (it needs
        // healthy cycles from every service first, which on a loaded machine takes longer).
        let start = Instant::now();
        let mut k = 0u32;
        let running = |rig: &Rig| {
            rig.verdicts_seen
                .iter()
                .any(|(_, v)| v.state == SafetyState::Run as u32)
        };
        while start.elapsed() < Duration::from_secs(3)
            || (!running(&rig) && start.elapsed() < Duration::from_secs(20))
        {
            let due = start + CYCLE * k;
            if let Some(w) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(w);
            }
            let x = 0.08 * ((k as f64) * 0.4).sin();
            rig.send_cycle(offset(&home, [x, 0.0, 0.0]), monotonic_ns());
            rig.poll();
            k += 1;
        }
        if bridge_faulted(&rig) {
            return Err(spoiled(&bridge, "before the kill"));
        }
        assert!(running(&rig), "never ran in 20 s");
        let killed_at = monotonic_ns();
        signal(&sim.child, libc::SIGKILL);
        let _ = sim.child.wait();
        let mut stop_at = None;
        let end = Instant::now() + Duration::from_secs(3);
        while stop_at.is_none() && Instant::now() < end {
            rig.send_cycle(offset(&home, [0.0; 3]), monotonic_ns());
            for _ in 0..20 {
                rig.poll();
                if let Some((t, _)) = rig
                    .verdicts_seen
                    .iter()
                    .find(|(t, v)| *t >= killed_at && v.state == SafetyState::Stop as u32)
                {
                    stop_at = Some(*t);
                    break;
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        }
        let stop_at = stop_at.unwrap_or_else(|| {
        let beats: Vec<_> = rig.beats.iter().filter(|b| b.service == ServiceId::FrankaBridge as u32).rev().take(3).collect();
        let verdicts: Vec<_> = rig.verdicts_seen.iter().rev().take(3).collect();
        panic!(
            "the watchdog never stopped after franka-sim died\nbridge beats {beats:?}\nverdicts {verdicts:?}\nbridge:\n{}\nwatchdog:\n{}",
            bridge.text(),
            watchdog.text()
        )
    });
        let latency_ms = (stop_at - killed_at) as f64 / 1e6;
        println!("franka-sim killed -> Stop verdict: {latency_ms:.1} ms");
        if let Some(l) = bridge.text().lines().find(|l| l.contains("robot fault")) {
            println!("bridge: {l}");
        }
        let fault = rig.beats.iter().find(|b| {
            b.service == ServiceId::FrankaBridge as u32 && b.state == ServiceState::Faulted as u32
        });
        assert!(fault.is_some(), "the bridge did not report a fault");
        if rig.last_robot.unwrap().error_flags & robot_errors::CONNECTION_LOST == 0 {
            // The fault it reported was another one: the motion ended just before the kill.
            return Err(spoiled(&bridge, "as franka-sim was killed"));
        }
        assert!(
            latency_ms <= 100.0,
            "Stop came {latency_ms:.1} ms after the kill"
        );
        // Stop latches: later healthy cycles change nothing.
        std::thread::sleep(Duration::from_millis(300));
        rig.poll();
        assert_eq!(
            rig.verdicts_seen.last().unwrap().1.state,
            SafetyState::Stop as u32
        );
        Ok(())
    })
}

#[test]
fn the_envelope_rejects_or_clamps_bad_actions_before_they_reach_franka_sim() {
    // The test gives the Run verdicts itself: the envelope, not the watchdog, is under test.
    let (t, sim, port, mut rig, home) = boot("fsimenv", r#""franka-bridge""#);
    let cfg = config(&t, port, home.position_m, r#""franka-bridge""#);
    let bridge = start_service("franka-bridge", &cfg);
    let controller = start_service("controller", &cfg);
    rig.wait_robot(Duration::from_secs(20));
    let run = |rig: &mut Rig, n: u32, target: Pose| {
        for _ in 0..n {
            rig.send_verdict(SafetyState::Run);
            rig.send_cycle(target, monotonic_ns());
            std::thread::sleep(CYCLE);
            rig.poll();
        }
    };
    // Reach Run with good cycles.
    run(&mut rig, 12, offset(&home, [0.0, 0.0, 0.0]));
    let bad = |p: [f64; 3]| Pose {
        position_m: p,
        orientation_xyzw: home.orientation_xyzw,
    };
    let h = home.position_m;
    let cases: [(&str, Pose, u32); 4] = [
        (
            "NaN",
            bad([f64::NAN, h[1], h[2]]),
            command_flags::REJECTED_NON_FINITE,
        ),
        (
            "inf",
            bad([h[0], f64::INFINITY, h[2]]),
            command_flags::REJECTED_NON_FINITE,
        ),
        (
            "50 cm jump",
            bad([h[0], h[1], h[2] + 0.5]),
            command_flags::CLAMPED_TRANSLATION_STEP,
        ),
        (
            "outside the box",
            bad([h[0] + 0.3, h[1], h[2]]),
            command_flags::CLAMPED_WORKSPACE,
        ),
    ];
    for (what, pose, flag) in cases {
        let before = rig.commands_seen.len();
        rig.send_verdict(SafetyState::Run);
        rig.send_cycle(pose, monotonic_ns());
        std::thread::sleep(CYCLE);
        rig.poll();
        let cmd = rig.commands_seen[before..]
            .iter()
            .find(|c| c.cycle_id == rig.cycle)
            .unwrap_or_else(|| panic!("{what}: no command"));
        assert!(
            cmd.flags & flag != 0,
            "{what}: flags {:#x}\nbridge:\n{}",
            cmd.flags,
            bridge.text()
        );
        assert!(
            cmd.pose.is_finite(),
            "{what}: a non-finite pose left the controller"
        );
        let p = cmd.pose.position_m;
        assert!(
            distance(p, h) <= 0.12 * 3f64.sqrt() + 1e-9,
            "{what}: {p:?} outside the box"
        );
        // Back to safe cycles before the next case.
        run(&mut rig, 4, offset(&home, [0.0; 3]));
    }
    // A stale action (captured a second ago), then an accepted cycle whose action comes twice.
    let before = rig.commands_seen.len();
    rig.send_verdict(SafetyState::Run);
    rig.send_cycle(
        offset(&home, [0.02, 0.0, 0.0]),
        monotonic_ns() - 1_000_000_000,
    );
    std::thread::sleep(CYCLE);
    rig.send_verdict(SafetyState::Run);
    rig.send_cycle(offset(&home, [0.02, 0.0, 0.0]), monotonic_ns());
    let repeated = rig.cycle;
    std::thread::sleep(CYCLE);
    rig.send_verdict(SafetyState::Run);
    let stamps = CycleStamps {
        t_capture_ns: [monotonic_ns(); 2],
        ..Default::default()
    };
    rig.send_action(repeated, offset(&home, [0.03, 0.0, 0.0]), stamps);
    std::thread::sleep(CYCLE);
    rig.poll();
    let recent = &rig.commands_seen[before..];
    assert!(
        recent
            .iter()
            .any(|c| c.flags & command_flags::REJECTED_STALE != 0),
        "stale action not rejected: {recent:?}"
    );
    assert!(
        recent
            .iter()
            .any(|c| c.flags & command_flags::REJECTED_OUT_OF_ORDER != 0),
        "repeated cycle not rejected: {:?}",
        recent
            .iter()
            .map(|c| (c.cycle_id, c.flags))
            .collect::<Vec<_>>()
    );
    // The controller counted them.
    std::thread::sleep(Duration::from_millis(100));
    rig.poll();
    let beat = rig
        .beats
        .iter()
        .rev()
        .find(|b| b.service == ServiceId::Controller as u32)
        .unwrap();
    assert!(
        beat.counters.rejected >= 4 && beat.counters.clamped >= 2,
        "{:?}",
        beat.counters
    );
    // Nothing unsafe reached the arm: it stayed in the box, and franka-sim refused nothing.
    let robot = rig.last_robot.unwrap();
    assert!(
        distance(robot.ee_pose.position_m, h) < 0.2,
        "{:?}",
        robot.ee_pose
    );
    assert_eq!(
        robot.error_flags,
        0,
        "bridge:\n{}\nfranka-sim:\n{}",
        bridge.text(),
        sim.text()
    );
    drop(controller);
    franka_sim_refused_nothing(&sim);
}

#[test]
fn the_dead_man_timer_holds_the_arm_when_the_controller_is_sigstopped() {
    keeping_time(|| {
        // No watchdog here: the test sends Run verdicts itself, so only the bridge's own timer
        // can hold the arm.
        let (t, sim, port, mut rig, home) = boot("fsimdead", r#""franka-bridge""#);
        let cfg = config(&t, port, home.position_m, r#""franka-bridge""#);
        let bridge = start_service("franka-bridge", &cfg);
        let mut controller = start_service("controller", &cfg);
        rig.wait_robot(Duration::from_secs(20));
        let mut moving_seen = false;
        for k in 0..30 {
            for _ in 0..8 {
                rig.send_verdict(SafetyState::Run);
                std::thread::sleep(CYCLE / 8);
            }
            rig.send_cycle(
                offset(&home, [0.03 * ((k as f64) * 0.3).sin(), 0.0, 0.0]),
                monotonic_ns(),
            );
            rig.poll();
            moving_seen |= rig
                .last_robot
                .is_some_and(|r| r.mode == RobotMode::Moving as u32);
        }
        if bridge_faulted(&rig) {
            return Err(spoiled(&bridge, "before the controller stopped"));
        }
        assert!(moving_seen, "the arm never followed targets");
        signal(&controller.child, libc::SIGSTOP);
        let stopped_at = Instant::now();
        let mut held_after = None;
        while stopped_at.elapsed() < Duration::from_secs(2) {
            rig.send_verdict(SafetyState::Run);
            rig.send_cycle(offset(&home, [0.05, 0.0, 0.0]), monotonic_ns());
            std::thread::sleep(Duration::from_millis(20));
            rig.poll();
            if held_after.is_none()
                && rig
                    .last_robot
                    .is_some_and(|r| r.mode == RobotMode::Holding as u32)
            {
                held_after = Some(stopped_at.elapsed());
            }
        }
        signal(&controller.child, libc::SIGCONT);
        if held_after.is_none() && bridge_faulted(&rig) {
            return Err(spoiled(&bridge, "while the controller was stopped"));
        }
        let held_after = held_after.unwrap_or_else(|| {
            panic!(
                "the bridge never held after the controller stopped: {:?}",
                rig.last_robot.map(|r| (r.mode, r.error_flags))
            )
        });
        // deadman_ms = 300 in the config, plus a state tick.
        assert!(
            held_after < Duration::from_millis(450),
            "held only after {held_after:?}"
        );
        assert_eq!(controller.stop().code(), Some(0));
        franka_sim_refused_nothing(&sim);
        Ok(())
    })
}

#[test]
fn the_franka_hand_closes_and_opens_on_command() {
    let t = TestDeployment::new("fsimhand");
    let port = free_port();
    let sim = start_franka_sim_with(port, true);
    let mut rig = Rig::new(&t);
    let probe_cfg = config(&t, port, [0.3, 0.0, 0.5], r#""franka-bridge""#);
    let mut probe = start_service("franka-bridge", &probe_cfg);
    let home = rig.wait_robot(Duration::from_secs(20)).ee_pose;
    assert_eq!(probe.stop().code(), Some(0));
    let cfg = config(&t, port, home.position_m, r#""franka-bridge""#);
    let mut text = std::fs::read_to_string(&cfg).unwrap();
    text.push_str("\n[franka-bridge.fci.hand]\nhost = \"127.0.0.1:1338\"\n");
    std::fs::write(&cfg, text).unwrap();
    let bridge = start_service("franka-bridge", &cfg);
    let _controller = start_service("controller", &cfg);
    rig.last_robot = None;
    let end = Instant::now() + Duration::from_secs(20);
    while rig.last_robot.is_none() && Instant::now() < end {
        rig.poll();
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        rig.last_robot.is_some(),
        "no RobotState from the bridge with a hand:\n{}",
        bridge.text()
    );
    let open_width = rig.last_robot.unwrap().gripper_width_m;
    // Close for 3 s (two actions in a row pass the controller's debounce), then open for 3 s.
    let mut widths = Vec::new();
    for close in [true, false] {
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(3) {
            rig.send_verdict(SafetyState::Run);
            rig.cycle += 1;
            let cycle = rig.cycle;
            let stamps = CycleStamps {
                t_capture_ns: [monotonic_ns(); 2],
                ..Default::default()
            };
            rig.actions
                .publish_in_place(|a| {
                    *a = ActionFrame {
                        epoch: pp_runtime::process_epoch(),
                        cycle_id: cycle,
                        stamps,
                        target_pose: home,
                        gripper_close: close as u32,
                        _reserved: 0,
                        chunk_robot_points_m: [[[0.0; 3]; 9]; 20],
                        chunk_gripper: [0.0; 20],
                    };
                    true
                })
                .unwrap();
            std::thread::sleep(CYCLE);
            rig.poll();
        }
        widths.push(rig.last_robot.unwrap().gripper_width_m);
    }
    println!(
        "hand width: open {open_width:.4} m, after closing {:.4} m, after opening {:.4} m",
        widths[0], widths[1]
    );
    assert!(
        widths[0] < open_width - 0.03,
        "the hand did not close: {widths:?} from {open_width}\n{}",
        bridge.text()
    );
    assert!(
        widths[1] > widths[0] + 0.03,
        "the hand did not open again: {widths:?}"
    );
    assert_eq!(rig.last_robot.unwrap().error_flags, 0);
    drop(sim);
}

/// One braking: where and how fast the arm was at the verdict, how far it went on, how long it
/// took to come to rest, where it came to rest.
struct Braking {
    speed_m_s: f64,
    overshoot_m: f64,
    to_rest: Duration,
    rest_from_verdict_m: f64,
    rest_from_last_target_m: f64,
    heartbeat_gap_max: Duration,
}

/// Drives the arm along the box's diagonal at the top speed the envelope lets it reach (each
/// target a 5 cm step on from where the arm is), gives `verdict` half way, and watches for 3 s.
fn brake_from_top_speed(
    rig: &mut Rig,
    states: &FrameSubscriber<RobotState>,
    home: &Pose,
    verdict: SafetyState,
) -> Result<Braking, String> {
    let diagonal = |s: f64| offset(home, [0.08 * s, 0.08 * s, 0.07 * s]);
    let at = |r: &RobotState| position(&r.ee_pose);
    // To the diagonal's start, and at rest there.
    for _ in 0..24 {
        for _ in 0..8 {
            rig.send_verdict(SafetyState::Run);
            std::thread::sleep(CYCLE / 8);
        }
        rig.send_cycle(diagonal(-1.0), monotonic_ns());
        rig.poll();
    }
    if bridge_faulted(rig) {
        return Err("before the run".into());
    }
    states.drain(|_| {}).unwrap();
    // Along it: each target 5 cm on from where the arm is, until the arm is at speed.
    let mut seen: Vec<(u64, [f64; 3], u32)> = Vec::new();
    let mut speed = 0.0;
    let mut last_target = position(&diagonal(-1.0));
    'run: for _ in 0..12 {
        let here = rig.last_robot.map(|r| at(&r)).unwrap_or(last_target);
        let s = ((here[0] - home.position_m[0]) / 0.08 + 0.05 / 0.13).min(1.0);
        last_target = position(&diagonal(s));
        rig.send_cycle(diagonal(s), monotonic_ns());
        for _ in 0..8 {
            rig.send_verdict(SafetyState::Run);
            std::thread::sleep(CYCLE / 8);
            states
                .drain(|r| seen.push((r.t_ns, at(r), r.mode)))
                .unwrap();
            if seen.len() >= 3 {
                let (t1, p1, _) = seen[seen.len() - 3];
                let (t2, p2, _) = seen[seen.len() - 1];
                speed = distance(p1, p2) / ((t2 - t1) as f64 / 1e9);
            }
            // Half way along, at the speed 5 cm targets let the generator reach (it plans to
            // stop at each: sqrt(2 a d), 0.2 m/s at 0.4 m/s^2 and 5 cm, less its jerk ramp).
            if s > 0.0 {
                break 'run;
            }
        }
        rig.poll();
    }
    if bridge_faulted(rig) {
        return Err("while at speed".into());
    }
    let at_verdict = seen.last().map(|s| s.1).ok_or("no robot state")?;
    let verdict_ns = monotonic_ns();
    rig.send_verdict(verdict);
    let mut after: Vec<(u64, [f64; 3], u32)> = Vec::new();
    let watch = Instant::now();
    rig.beats.clear();
    while watch.elapsed() < Duration::from_secs(3) {
        rig.send_verdict(verdict);
        std::thread::sleep(Duration::from_millis(20));
        states
            .drain(|r| after.push((r.t_ns, at(r), r.mode)))
            .unwrap();
        rig.poll();
    }
    if after.iter().any(|s| s.2 == RobotMode::Faulted as u32) {
        return Err("while braking".into());
    }
    let overshoot_m = after
        .iter()
        .map(|s| distance(s.1, at_verdict))
        .fold(0.0, f64::max);
    // At rest: under 5 mm/s from then on (state to state).
    let moving = |w: &[(u64, [f64; 3], u32)]| {
        distance(w[0].1, w[1].1) / ((w[1].0 - w[0].0).max(1) as f64 / 1e9) > 0.005
    };
    let last_moving = after
        .windows(2)
        .rposition(moving)
        .map(|i| after[i + 1].0)
        .unwrap_or(verdict_ns);
    let rest = after.last().ok_or("no state after the verdict")?.1;
    let bridge_beats: Vec<u64> = rig
        .beats
        .iter()
        .filter(|b| b.service == ServiceId::FrankaBridge as u32)
        .map(|b| b.t_ns)
        .collect();
    let gap = bridge_beats
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0]))
        .max()
        .unwrap_or(u64::MAX);
    Ok(Braking {
        speed_m_s: speed,
        overshoot_m,
        to_rest: Duration::from_nanos(last_moving.saturating_sub(verdict_ns)),
        rest_from_verdict_m: distance(rest, at_verdict),
        rest_from_last_target_m: distance(rest, last_target),
        heartbeat_gap_max: Duration::from_nanos(gap),
    })
}

#[test]
fn hold_and_stop_brake_the_arm_from_top_speed_and_keep_it_where_it_was() {
    keeping_time(|| {
        let (t, sim, port, mut rig, home) = boot("fsimbrake", r#""franka-bridge""#);
        let cfg = config(&t, port, home.position_m, r#""franka-bridge""#);
        let bridge = start_service("franka-bridge", &cfg);
        let controller = start_service("controller", &cfg);
        let states = rig.ipc.subscriber::<RobotState>().unwrap();
        rig.wait_robot(Duration::from_secs(20));
        assert!(
            sim.wait_for_line(Duration::from_secs(5), "SetCollisionBehavior"),
            "the bridge did not set the collision thresholds:\n{}",
            sim.text()
        );
        let mut rows = Vec::new();
        for (what, verdict) in [("Hold", SafetyState::Hold), ("Stop", SafetyState::Stop)] {
            let b = match brake_from_top_speed(&mut rig, &states, &home, verdict) {
                Ok(b) => b,
                Err(when) if bridge_faulted(&rig) => {
                    return Err(spoiled(&bridge, &format!("{when} ({what})")));
                }
                Err(why) => panic!("{what}: {why}\nbridge:\n{}", bridge.text()),
            };
            println!(
                "{what}: at {:.3} m/s, on {:.1} mm, at rest after {:.0} ms, {:.1} mm from where the verdict found it, {:.1} mm from the last target; bridge heartbeat gap at most {:.0} ms",
                b.speed_m_s,
                b.overshoot_m * 1e3,
                b.to_rest.as_secs_f64() * 1e3,
                b.rest_from_verdict_m * 1e3,
                b.rest_from_last_target_m * 1e3,
                b.heartbeat_gap_max.as_secs_f64() * 1e3
            );
            assert!(b.speed_m_s > 0.12, "{what}: never at speed");
            // v^2 / 2a on the generator's per-axis budget (0.2 m/s, 0.4 m/s^2, 10 m/s^3 as
            // norms) is 50 mm along the diagonal, with the jerk's ramp about 60.
            assert!(
                b.overshoot_m < 0.08,
                "{what}: went on {:.3} m",
                b.overshoot_m
            );
            assert!(
                b.to_rest < Duration::from_millis(2500),
                "{what}: at rest after {:?}",
                b.to_rest
            );
            // It comes back to where it was at the verdict, not on to its last target.
            assert!(
                b.rest_from_verdict_m < 0.005,
                "{what}: rests {:.3} m from where the verdict found it",
                b.rest_from_verdict_m
            );
            assert!(
                b.rest_from_last_target_m > 0.02,
                "{what}: went on to its target"
            );
            assert!(
                b.heartbeat_gap_max < Duration::from_millis(150),
                "{what}: the bridge's heartbeat paused {:?}",
                b.heartbeat_gap_max
            );
            rows.push(b);
        }
        // After the Stop, the bridge no longer controls the arm: a reset must wait for a restart.
        let s = rig.wait_robot(Duration::from_secs(1));
        assert_eq!(s.in_control, 0, "{s:?}");
        drop(controller);
        franka_sim_refused_nothing(&sim);
        Ok(())
    })
}

#[test]
fn a_bridge_fault_with_no_watchdog_running_is_latched_by_the_bridge_itself() {
    keeping_time(|| {
        // The test gives the verdicts: no watchdog runs when the arm faults.
        let (t, mut sim, port, mut rig, home) = boot("fsimlatch", r#""franka-bridge""#);
        let cfg = config(&t, port, home.position_m, r#""franka-bridge""#);
        let bridge = start_service("franka-bridge", &cfg);
        let _controller = start_service("controller", &cfg);
        rig.wait_robot(Duration::from_secs(20));
        for k in 0..12 {
            for _ in 0..8 {
                rig.send_verdict(SafetyState::Run);
                std::thread::sleep(CYCLE / 8);
            }
            let x = 0.03 * ((k as f64) * 0.5).sin();
            rig.send_cycle(offset(&home, [x, 0.0, 0.0]), monotonic_ns());
            rig.poll();
        }
        if bridge_faulted(&rig) {
            return Err(spoiled(&bridge, "before the kill"));
        }
        let latch = pp_runtime::latch::StopLatch::in_dir(&t.state_dir());
        assert!(!latch.is_latched());
        signal(&sim.child, libc::SIGKILL);
        let _ = sim.child.wait();
        let end = Instant::now() + Duration::from_secs(3);
        while !latch.is_latched() && Instant::now() < end {
            rig.send_verdict(SafetyState::Run);
            std::thread::sleep(Duration::from_millis(20));
        }
        let cause = latch
            .latched()
            .expect("the bridge did not latch its own fault");
        assert_eq!(cause.reason, "BridgeFault", "{cause:?}");
        assert!(cause.by.starts_with("franka-bridge"), "{cause:?}");
        // A watchdog that starts now starts in Stop (the test gives up the verdict topic's
        // one publisher first).
        rig.verdicts_out = None;
        let _watchdog = start_service("watchdog", &cfg);
        let end = Instant::now() + Duration::from_secs(10);
        let mut first = None;
        while first.is_none() && Instant::now() < end {
            rig.poll();
            first = rig
                .verdicts_seen
                .iter()
                .find(|(_, v)| v.epoch != pp_runtime::process_epoch())
                .map(|(_, v)| *v);
            std::thread::sleep(Duration::from_millis(10));
        }
        let first = first.expect("no verdict from the watchdog");
        assert_eq!(first.state, SafetyState::Stop as u32);
        Ok(())
    })
}
