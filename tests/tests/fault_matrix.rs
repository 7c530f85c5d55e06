//! The fault matrix (issue: safety that survives faults): the whole service set on the
//! simulator, under the launcher as deployed, with faults put on its services one by one. Every
//! assertion is made from the robot's side: what reached the simulated arm (`sim_command`, the
//! bridge's output) and what the watchdog said (`verdict`).
//!
//! The cell: `pp-sim` in real time (the world runs whether or not commands come, as a real one
//! does), the camera and the bridge on their `sim` backends, the tracker with robot points
//! only and the scripted policy (a circle), so that the pipeline runs in Run for as long as
//! the test likes and every Hold is one a fault caused. The real-time settings are those of
//! the robot PC (deploy/config/pointpolicy.toml): the bridge and the watchdog under
//! SCHED_FIFO above the renderer.

mod common;

use std::collections::HashMap;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{bin, signal, wait_with_deadline, write_sim_reference};
use pp_runtime::ipc::{FramePublisher, FrameSubscriber, Ipc};
use pp_runtime::monotonic_ns;
use pp_runtime::testing::TestDeployment;
use shared_types::names::Topic;
use shared_types::{
    ActionFrame, Heartbeat, KeypointFrame, NO_CYCLE, Pose, RobotState, SafetyState, SafetyVerdict,
    ServiceId, TargetCommand, VerdictReason, command_flags,
};

const CONTROL_PERIOD: Duration = Duration::from_micros(166_667);
const HEARTBEAT_TIMEOUT_MS: u64 = 100;
const DEADLINE_MS: u64 = 400;
const DEADMAN_MS: u64 = 500;
/// A Run verdict's validity at the bridge (`[envelope] run_valid_ms`, its default).
const RUN_VALID_MS: u64 = 100;
/// The deadline of the delay tests (below two control periods: see `config`).
const DELAY_DEADLINE_MS: u64 = 300;
const WORKSPACE_MIN: [f64; 3] = [0.25, -0.35, 0.02];
const WORKSPACE_MAX: [f64; 3] = [0.75, 0.35, 0.65];
const MAX_STEP_M: f64 = 0.05;

/// Test knobs of a cell: a service's output held until this long after capture.
#[derive(Default, Clone)]
struct Knobs {
    tracker_delay_ms: Option<u64>,
    policy_delay_ms: Option<u64>,
    /// The test plays the policy (publishes the ActionFrames) instead of `pp-policy`.
    test_is_the_policy: bool,
    /// The simulator's task and the tracker's objects (`[tracker]` lines), when not the
    /// default (bread on plate, robot points only).
    scene: Option<(&'static str, String)>,
}

fn config(t: &TestDeployment, knobs: &Knobs) -> PathBuf {
    let delay = |ms: Option<u64>| {
        ms.map(|ms| format!("test_delay_until_ms = {ms}.0"))
            .unwrap_or_default()
    };
    // The held tracker reads the arm's states late, and the newest 16 (160 ms) are kept.
    let tracker_delay = knobs
        .tracker_delay_ms
        .map(|ms| format!("{}\nrobot_state_max_gap_ms = 1000.0", delay(Some(ms))))
        .unwrap_or_default();
    let policy = if knobs.test_is_the_policy {
        ""
    } else {
        "\"policy\", "
    };
    // A service held by the delay knob does not heartbeat while it waits (up to the deadline).
    let delayed = knobs.tracker_delay_ms.is_some() || knobs.policy_delay_ms.is_some();
    let heartbeat_timeout_ms = if delayed { 600 } else { HEARTBEAT_TIMEOUT_MS };
    // And it holds its input queue meanwhile: the tracker's holds two frames, so its hold
    // must stay under two control periods (a shorter deadline for the delay tests).
    let deadline_ms = if delayed {
        DELAY_DEADLINE_MS
    } else {
        DEADLINE_MS
    };
    t.write_config_with(
        &format!("cycle_deadline_ms = {deadline_ms}.0\n"),
        &format!(
            r#"
[launcher]
services = ["sim", "watchdog", "franka-bridge", "controller", {policy}"tracker", "camera"]
restart = "on-failure"
restart_delay_ms = 100
restart_delay_max_ms = 400
until_exits = "sim"

[sim]
task = "{task}"
seed = 1
mode = "realtime"
render_hz = 6.0
episode_s = 3600.0
episodes = 1
end_on_success = false
calibration_path = "{dir}/calibration.json"
summary_path = "{dir}/sim.json"

[camera]
backend = "sim"
fps = 6.0

[tracker]
{tracker_objects}
{tracker_delay}

[tracker.realtime]
fifo_priority = 60

[policy]
backend = "scripted"
{policy_delay}

[policy.realtime]
fifo_priority = 60

[policy.scripted]
center_m = [0.45, 0.0, 0.33]
radius_m = 0.04
period_cycles = 60

[envelope]
workspace_min_m = {wmin:?}
workspace_max_m = {wmax:?}
max_translation_step_m = {MAX_STEP_M}
max_rotation_step_rad = 0.3

[controller.realtime]
fifo_priority = 65

[franka-bridge]
backend = "sim"
state_rate_hz = 100.0
deadman_ms = {DEADMAN_MS}.0
home_position_m = [0.45, 0.0, 0.30]

[franka-bridge.realtime]
fifo_priority = 80

[watchdog]
services = ["camera", "tracker", {policy}"controller", "franka-bridge"]
heartbeat_timeout_ms = {heartbeat_timeout_ms}.0
camera_timeout_ms = 1000.0
stop_after_misses = 3
recover_after_cycles = 3

[watchdog.realtime]
fifo_priority = 70
"#,
            dir = t.dir.display(),
            wmin = WORKSPACE_MIN,
            wmax = WORKSPACE_MAX,
            tracker_delay = tracker_delay,
            task = knobs.scene.as_ref().map_or("bread_on_plate", |s| s.0),
            tracker_objects = knobs
                .scene
                .as_ref()
                .map_or("object_points = 0".to_owned(), |s| s.1.clone()),
            policy_delay = delay(knobs.policy_delay_ms),
        ),
    )
}

/// What reached the simulated arm, or what the watchdog said, and when the test saw it.
#[derive(Debug, Clone, Copy)]
enum Seen {
    Verdict(SafetyState, u32),
    /// A new target for the arm.
    Target,
    /// Hold (or stop) where the hand is.
    Hold,
}

/// The test's own ports: what the watchdog says and what reaches the simulated arm.
struct Probe {
    verdicts: FrameSubscriber<SafetyVerdict>,
    heartbeats: FrameSubscriber<Heartbeat>,
    arm: FrameSubscriber<TargetCommand>,
    /// Where the test plays the policy: the tracker's frames in, actions out.
    policy: Option<(FrameSubscriber<KeypointFrame>, FramePublisher<ActionFrame>)>,
    /// The tracker's cycle frames, as the watchdog sees them.
    keypoints: FrameSubscriber<KeypointFrame>,
    /// The controller's commands and the bridge's states, as the watchdog sees them: what
    /// the delay tests judge each cycle by themselves.
    commands: FrameSubscriber<TargetCommand>,
    robot_states: FrameSubscriber<RobotState>,
    _ipc: Ipc,
}

/// The running cell and what the test has seen of it.
struct Cell {
    t: TestDeployment,
    config: PathBuf,
    launcher: Child,
    /// Dropped before the check that nothing is left behind.
    probe: Option<Probe>,
    seen: Vec<(Instant, Seen)>,
    verdict: Option<SafetyState>,
    /// The watchdog's newest heartbeat (its cycle accounting).
    watchdog: Option<Heartbeat>,
    /// What the test, playing the policy, asks for each cycle.
    action: Pose,
    /// The cycles the tracker published.
    cycles_seen: Vec<u64>,
    /// The controller's command of each cycle (the last, should it send two).
    commands: HashMap<u64, TargetCommand>,
    /// When the bridge accepted each command (by its `seq`).
    accepted_ns: HashMap<u64, u64>,
    last_target: Option<[f64; 3]>,
    /// Targets that broke a rule of the envelope or came stale: must stay empty.
    unsafe_targets: Vec<String>,
}

impl Cell {
    fn start(tag: &str) -> Cell {
        let mut cell = Cell::start_with(tag, Knobs::default());
        cell.wait_running(Duration::from_secs(60), "at start");
        cell
    }

    fn start_with(tag: &str, knobs: Knobs) -> Cell {
        let t = TestDeployment::new(tag);
        let config = config(&t, &knobs);
        let launcher = Command::new(bin("pointpolicy"))
            .args(["run", "--config"])
            .arg(&config)
            .arg("--report-json")
            .arg(t.dir.join("report.json"))
            .stdout(std::fs::File::create(t.dir.join("launcher.log")).unwrap())
            .stderr(Stdio::null())
            .spawn()
            .expect("start pointpolicy");
        let ipc = Ipc::open(&t.deployment(), "fault-probe").unwrap();
        Cell {
            probe: Some(Probe {
                verdicts: ipc.subscriber().unwrap(),
                heartbeats: ipc.subscriber().unwrap(),
                arm: ipc.subscriber_as(Topic::SimCommand).unwrap(),
                policy: knobs
                    .test_is_the_policy
                    .then(|| (ipc.subscriber().unwrap(), ipc.publisher().unwrap())),
                keypoints: ipc.subscriber().unwrap(),
                commands: ipc.subscriber().unwrap(),
                robot_states: ipc.subscriber().unwrap(),
                _ipc: ipc,
            }),
            t,
            config,
            launcher,
            seen: Vec::new(),
            verdict: None,
            watchdog: None,
            action: Pose {
                position_m: [0.45, 0.0, 0.33],
                orientation_xyzw: [1.0, 0.0, 0.0, 0.0],
            },
            last_target: None,
            unsafe_targets: Vec::new(),
            cycles_seen: Vec::new(),
            commands: HashMap::new(),
            accepted_ns: HashMap::new(),
        }
    }

    /// Takes in what arrived, checking every target the arm got.
    fn pump(&mut self) {
        let now = Instant::now();
        let now_ns = monotonic_ns();
        let probe = self
            .probe
            .as_ref()
            .expect("the probe is open until the end");
        let mut verdicts = Vec::new();
        probe.verdicts.drain(|v| verdicts.push(*v)).unwrap();
        for v in verdicts {
            let state = SafetyState::try_from(v.state).unwrap();
            self.verdict = Some(state);
            self.seen.push((now, Seen::Verdict(state, v.reason)));
        }
        if let Some((keypoints, actions)) = &probe.policy {
            let mut cycles = Vec::new();
            keypoints
                .drain(|k| {
                    if k.cycle_id != NO_CYCLE {
                        cycles.push((k.cycle_id, k.stamps));
                    }
                })
                .unwrap();
            for (cycle_id, mut stamps) in cycles {
                stamps.t_action_ns = monotonic_ns();
                let target_pose = self.action;
                actions
                    .publish_in_place(|a| {
                        a.cycle_id = cycle_id;
                        a.epoch = pp_runtime::process_epoch();
                        a.stamps = stamps;
                        a.target_pose = target_pose;
                        a.gripper_close = 0;
                        true
                    })
                    .unwrap();
            }
        }
        let seen = &mut self.cycles_seen;
        probe
            .keypoints
            .drain(|k| {
                if k.cycle_id != NO_CYCLE {
                    seen.push(k.cycle_id);
                }
            })
            .unwrap();
        let commands = &mut self.commands;
        probe
            .commands
            .drain(|c| {
                commands.insert(c.cycle_id, *c);
            })
            .unwrap();
        let accepted = &mut self.accepted_ns;
        probe
            .robot_states
            .drain(|r| {
                if r.last_command_stamps.t_bridge_ns != 0 {
                    accepted.insert(r.last_command_seq, r.last_command_stamps.t_bridge_ns);
                }
            })
            .unwrap();
        let watchdog = &mut self.watchdog;
        probe
            .heartbeats
            .drain(|h| {
                if h.service == ServiceId::Watchdog as u32 {
                    *watchdog = Some(*h);
                }
            })
            .unwrap();
        let mut commands = Vec::new();
        probe.arm.drain(|c| commands.push(*c)).unwrap();
        for c in commands {
            let p = c.pose.position_m;
            if c.flags & command_flags::SIM_HOLD_HERE != 0 {
                self.seen.push((now, Seen::Hold));
                // The hand stops where it is: the next target steps from about there.
                self.last_target = None;
                continue;
            }
            let inside =
                (0..3).all(|i| p[i] >= WORKSPACE_MIN[i] - 1e-6 && p[i] <= WORKSPACE_MAX[i] + 1e-6);
            if !inside {
                self.unsafe_targets
                    .push(format!("outside the workspace: {p:?}"));
            }
            if let Some(last) = self.last_target {
                let step = (0..3).map(|i| (p[i] - last[i]).powi(2)).sum::<f64>().sqrt();
                if step > MAX_STEP_M + 1e-6 {
                    self.unsafe_targets
                        .push(format!("a {step:.3} m step to {p:?}"));
                }
            }
            let age_ms = now_ns.saturating_sub(c.stamps.t_capture_latest_ns()) as f64 / 1e6;
            if c.stamps.t_capture_latest_ns() == 0 || age_ms > DEADLINE_MS as f64 {
                self.unsafe_targets
                    .push(format!("a stale target: captured {age_ms:.0} ms ago"));
            }
            self.last_target = Some(p);
            self.seen.push((now, Seen::Target));
        }
    }

    /// Pumps until `done` says so; panics with `what` after `timeout`.
    fn wait(&mut self, timeout: Duration, what: &str, done: impl Fn(&Cell) -> bool) {
        let end = Instant::now() + timeout;
        loop {
            self.pump();
            if done(self) {
                return;
            }
            assert!(
                Instant::now() < end,
                "{what}: not within {timeout:?}; last verdict {:?}; seen lately {:?}\nthe launcher's log ends:\n{}",
                self.verdict,
                &self.seen[self.seen.len().saturating_sub(6)..],
                self.log_tail(40)
            );
            assert!(
                self.launcher.try_wait().unwrap().is_none(),
                "{what}: the launcher ended"
            );
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Pumps for `how_long`; returns when it started.
    fn watch(&mut self, how_long: Duration) -> Instant {
        let since = Instant::now();
        while since.elapsed() < how_long {
            self.pump();
            std::thread::sleep(Duration::from_millis(5));
        }
        since
    }

    /// Watches for `how_long`: the verdict stays Stop and no target reaches the arm.
    fn assert_stays_stopped(&mut self, how_long: Duration, what: &str) {
        let since = self.watch(how_long);
        assert_eq!(
            self.verdict,
            Some(SafetyState::Stop),
            "{what}: Stop ended by itself"
        );
        assert_eq!(
            self.targets_since(since),
            0,
            "{what}: the arm moved in Stop"
        );
    }

    /// Sends `sig` to `pid` and waits (up to `timeout`) for the first verdict after it that
    /// is not Run: when the signal went, when that verdict came, the verdict and its reason.
    fn fault(
        &mut self,
        pid: u32,
        sig: i32,
        timeout: Duration,
        what: &str,
    ) -> (Instant, Instant, SafetyState, u32) {
        self.pump();
        let sent = Instant::now();
        signal_pid(pid, sig);
        self.wait(timeout, what, |c| c.left_run(sent).is_some());
        let (at, state, reason) = self.left_run(sent).unwrap();
        (sent, at, state, reason)
    }

    fn log_tail(&self, lines: usize) -> String {
        let log = std::fs::read_to_string(self.t.dir.join("launcher.log")).unwrap_or_default();
        let all: Vec<&str> = log.lines().collect();
        all[all.len().saturating_sub(lines)..].join("\n")
    }

    fn targets_since(&self, since: Instant) -> usize {
        self.seen
            .iter()
            .filter(|(t, s)| *t >= since && matches!(s, Seen::Target))
            .count()
    }

    /// Waits for Run and three new targets at the arm under it.
    fn wait_running(&mut self, timeout: Duration, what: &str) {
        self.wait(timeout, what, |c| c.verdict == Some(SafetyState::Run));
        let since = Instant::now();
        self.wait(timeout, what, |c| c.targets_since(since) >= 3);
    }

    /// The first time at or after `since` that the verdict was not Run, and what it was.
    fn left_run(&self, since: Instant) -> Option<(Instant, SafetyState, u32)> {
        self.seen.iter().find_map(|(t, s)| match s {
            Seen::Verdict(state, reason) if *t >= since && *state != SafetyState::Run => {
                Some((*t, *state, *reason))
            }
            _ => None,
        })
    }

    /// The first Stop verdict at or after `since`, and its reason.
    fn stopped_at(&self, since: Instant) -> Option<(Instant, u32)> {
        self.seen.iter().find_map(|(t, s)| match s {
            Seen::Verdict(SafetyState::Stop, reason) if *t >= since => Some((*t, *reason)),
            _ => None,
        })
    }

    fn first_hold_at_arm(&self, since: Instant) -> Option<Instant> {
        self.seen
            .iter()
            .find(|(t, s)| *t >= since && matches!(s, Seen::Hold))
            .map(|(t, _)| *t)
    }

    /// The pid of the launcher's child running `pp-<service>`.
    fn pid_of(&self, service: &str) -> Option<u32> {
        let comm: String = format!("pp-{service}").chars().take(15).collect();
        let parent = self.launcher.id();
        std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
            let pid: u32 = e.file_name().to_str()?.parse().ok()?;
            let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
            let (head, rest) = stat.rsplit_once(')')?;
            let name = head.split_once('(')?.1;
            let fields: Vec<&str> = rest.split_whitespace().collect();
            let ppid: u32 = fields.get(1)?.parse().ok()?;
            // A zombie is a dead process that its parent has not reaped yet.
            (name == comm && ppid == parent && fields[0] != "Z").then_some(pid)
        })
    }

    fn wait_pid(&mut self, service: &str, not: Option<u32>) -> u32 {
        let end = Instant::now() + Duration::from_secs(10);
        loop {
            self.pump();
            if let Some(pid) = self.pid_of(service)
                && Some(pid) != not
            {
                return pid;
            }
            assert!(Instant::now() < end, "pp-{service} was not (re)started");
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn shm_files(&self) -> usize {
        self.t
            .leftovers()
            .iter()
            .filter(|p| p.starts_with("/dev/shm"))
            .count()
    }

    fn reset(&mut self) -> String {
        let out = Command::new(bin("pointpolicy"))
            .args(["reset", "--config"])
            .arg(&self.config)
            .output()
            .expect("run pointpolicy reset");
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(out.status.success(), "reset failed: {text}");
        text
    }

    /// Ends the run (SIGINT, as Ctrl-C) and returns the launcher's report.
    fn finish(mut self) -> serde_json::Value {
        self.pump();
        assert_eq!(
            self.unsafe_targets,
            Vec::<String>::new(),
            "targets that reached the arm though they must not"
        );
        signal(&self.launcher, libc::SIGINT);
        let status = wait_with_deadline(&mut self.launcher, Duration::from_secs(30));
        assert!(status.success(), "the launcher ended with {status}");
        let report = std::fs::read_to_string(self.t.dir.join("report.json")).unwrap();
        self.probe = None;
        assert_eq!(self.t.leftovers(), Vec::<PathBuf>::new(), "left behind");
        serde_json::from_str(&report).unwrap()
    }
}

impl Drop for Cell {
    fn drop(&mut self) {
        if self.launcher.try_wait().ok().flatten().is_none() {
            signal(&self.launcher, libc::SIGINT);
            let _ = wait_with_deadline(&mut self.launcher, Duration::from_secs(20));
        }
    }
}

fn restarts(report: &serde_json::Value, service: &str) -> u64 {
    report["services"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["name"] == service)
        .and_then(|s| s["restarts"].as_u64())
        .unwrap_or_else(|| panic!("{service} not in the report: {report}"))
}

/// The bound for a Hold after a service dies or freezes: its heartbeat goes stale after the
/// timeout, and the watchdog's verdict and the bridge's hold follow within a control period.
fn hold_bound() -> Duration {
    Duration::from_millis(HEARTBEAT_TIMEOUT_MS) + CONTROL_PERIOD + Duration::from_millis(20)
}

#[test]
fn a_killed_pipeline_service_holds_the_arm_is_restarted_and_the_run_resumes() {
    let mut cell = Cell::start("fmkill");
    for round in 0..2 {
        for service in ["camera", "tracker", "policy"] {
            let what = format!("round {round}, SIGKILL {service}");
            cell.wait_running(Duration::from_secs(30), &what);
            let files = cell.shm_files();
            let pid = cell.wait_pid(service, None);
            // A moment of the cycle that differs each time.
            std::thread::sleep(Duration::from_millis(37 * (round * 4 + 1) as u64));
            let (killed, at, state, reason) =
                cell.fault(pid, libc::SIGKILL, Duration::from_secs(5), &what);
            assert_eq!(state, SafetyState::Hold, "{what}: reason {reason}");
            eprintln!("{what}: Hold after {:?}", at - killed);
            assert!(
                at - killed <= hold_bound(),
                "{what}: Hold {:?} after the kill (bound {:?})",
                at - killed,
                hold_bound()
            );
            let new_pid = cell.wait_pid(service, Some(pid));
            assert_ne!(new_pid, pid);
            cell.wait_running(Duration::from_secs(30), &format!("{what}: resume"));
            assert_eq!(
                cell.shm_files(),
                files,
                "{what}: the dead node's shared memory is not the new one's"
            );
        }
    }
    let report = cell.finish();
    for service in ["camera", "tracker", "policy"] {
        assert_eq!(restarts(&report, service), 2, "{service}: {report}");
    }
}

#[test]
fn a_paused_service_holds_the_arm_and_the_run_resumes_when_it_continues() {
    let mut cell = Cell::start("fmstop");
    for service in ["camera", "tracker", "policy", "controller"] {
        let what = format!("SIGSTOP {service} for 1 s");
        cell.wait_running(Duration::from_secs(30), &what);
        let pid = cell.wait_pid(service, None);
        let (paused, at, state, _) = cell.fault(pid, libc::SIGSTOP, Duration::from_secs(5), &what);
        assert_eq!(state, SafetyState::Hold, "{what}");
        eprintln!("{what}: Hold after {:?}", at - paused);
        assert!(
            at - paused <= hold_bound(),
            "{what}: Hold after {:?}",
            at - paused
        );
        // Nothing new reaches the arm while the service is paused.
        cell.watch(Duration::from_secs(1).saturating_sub(paused.elapsed()));
        let moving = cell
            .seen
            .iter()
            .filter(|(t, s)| *t > at + CONTROL_PERIOD && matches!(s, Seen::Target))
            .count();
        assert_eq!(moving, 0, "{what}: targets reached the arm during the Hold");
        signal_pid(pid, libc::SIGCONT);
        cell.wait_running(Duration::from_secs(30), &format!("{what}: resume"));
        assert_eq!(cell.pid_of(service), Some(pid), "{what}: it was restarted");
    }
    // The watchdog paused: its verdicts stop, and the bridge's dead-man timer holds the arm.
    let what = "SIGSTOP watchdog for 1 s";
    cell.wait_running(Duration::from_secs(30), what);
    let pid = cell.wait_pid("watchdog", None);
    cell.pump();
    let paused = Instant::now();
    signal_pid(pid, libc::SIGSTOP);
    cell.wait(Duration::from_secs(3), what, |c| {
        c.first_hold_at_arm(paused).is_some()
    });
    let held = cell.first_hold_at_arm(paused).unwrap() - paused;
    assert!(
        held <= Duration::from_millis(RUN_VALID_MS + 50),
        "{what}: the arm held {held:?} after"
    );
    std::thread::sleep(Duration::from_millis(1000).saturating_sub(paused.elapsed()));
    signal_pid(pid, libc::SIGCONT);
    cell.wait_running(Duration::from_secs(30), &format!("{what}: resume"));
    let report = cell.finish();
    for service in ["camera", "tracker", "policy", "controller", "watchdog"] {
        assert_eq!(restarts(&report, service), 0, "{service}: {report}");
    }
}

#[test]
fn a_killed_control_side_service_is_a_stop_that_stays_until_the_operator_resets_it() {
    // A restart is not a clean slate: a bridge, controller or watchdog that died without a
    // word, restarted by the launcher after 100 ms (before the watchdog's heartbeat timeout),
    // is a Stop that stays, latched, until the operator resets it.
    let mut cell = Cell::start("fmstopl");
    for (round, service) in [
        (0, "watchdog"),
        (0, "franka-bridge"),
        (0, "controller"),
        (1, "watchdog"),
        (1, "franka-bridge"),
        (1, "controller"),
    ] {
        let what = format!("round {round}, SIGKILL {service}");
        cell.wait_running(Duration::from_secs(30), &what);
        let pid = cell.wait_pid(service, None);
        std::thread::sleep(Duration::from_millis(53 * (round + 1)));
        cell.pump();
        let killed = Instant::now();
        signal_pid(pid, libc::SIGKILL);
        let new_pid = cell.wait_pid(service, Some(pid));
        if service == "watchdog" {
            // Its verdicts stop: the bridge holds the arm once the last Run expires; the
            // bridge and the controller latch a Stop when the new watchdog speaks.
            cell.wait(Duration::from_secs(3), &what, |c| {
                c.first_hold_at_arm(killed).is_some()
            });
            let held = cell.first_hold_at_arm(killed).unwrap() - killed;
            assert!(
                held <= Duration::from_millis(RUN_VALID_MS + 50),
                "{what}: held after {held:?}"
            );
            cell.wait(Duration::from_secs(5), &what, |c| {
                c.verdict == Some(SafetyState::Stop)
            });
        } else {
            // Held at once (a silent controller is a Hold, a silent bridge a Stop), and a Stop
            // once the new process speaks, if not before.
            cell.wait(Duration::from_secs(5), &what, |c| {
                c.stopped_at(killed).is_some()
            });
            let (at, _, _) = cell.left_run(killed).unwrap();
            assert!(
                at - killed <= hold_bound(),
                "{what}: held after {:?}",
                at - killed
            );
            let (at, reason) = cell.stopped_at(killed).unwrap();
            assert!(
                reason == VerdictReason::StaleHeartbeat as u32
                    || reason == VerdictReason::ServiceRestarted as u32,
                "{what}: reason {reason}"
            );
            eprintln!("{what}: Stop after {:?} (reason {reason})", at - killed);
        }
        // It stays: nothing moves the arm for 3 s, though every service is back.
        cell.assert_stays_stopped(Duration::from_secs(3), &what);
        let said = cell.reset();
        assert!(said.contains("latched Stop:"), "{said}");
        cell.wait_running(Duration::from_secs(30), &format!("{what}: resume"));
        assert_eq!(cell.pid_of(service), Some(new_pid));
    }
    // A bridge paused for a second is a bridge gone quiet without a word: Stop, and it stays
    // when the bridge goes on, until the operator resets it.
    let what = "SIGSTOP franka-bridge for 1 s";
    cell.wait_running(Duration::from_secs(30), what);
    let pid = cell.wait_pid("franka-bridge", None);
    let (paused, at, state, _) = cell.fault(pid, libc::SIGSTOP, Duration::from_secs(5), what);
    assert_eq!(state, SafetyState::Stop, "{what}");
    assert!(
        at - paused <= hold_bound(),
        "{what}: Stop after {:?}",
        at - paused
    );
    std::thread::sleep(Duration::from_millis(1000).saturating_sub(paused.elapsed()));
    signal_pid(pid, libc::SIGCONT);
    cell.assert_stays_stopped(Duration::from_secs(2), &format!("{what}: after SIGCONT"));
    cell.reset();
    cell.wait_running(Duration::from_secs(30), &format!("{what}: after the reset"));
    let report = cell.finish();
    for service in ["watchdog", "franka-bridge", "controller"] {
        assert_eq!(restarts(&report, service), 2, "{service}: {report}");
    }
}

#[test]
fn a_second_publisher_on_the_verdict_or_target_topic_is_refused() {
    let mut cell = Cell::start("fmsecond");
    let ipc = Ipc::open(&cell.t.deployment(), "intruder").unwrap();
    let verdict = ipc.publisher::<SafetyVerdict>();
    assert!(verdict.is_err(), "a second verdict publisher was opened");
    let target = ipc.publisher::<TargetCommand>();
    assert!(target.is_err(), "a second target publisher was opened");
    // The cell runs on, its own commander untouched.
    cell.wait_running(Duration::from_secs(30), "after the refused publishers");
    drop(ipc);
    let report = cell.finish();
    for s in report["services"].as_array().unwrap() {
        assert_eq!(s["restarts"], 0, "{s}");
    }
}

impl Cell {
    /// The watchdog's accounting once cycle `after` or a later one is judged and settled: the
    /// newest heartbeat that still names the same last cycle, 60 ms on (a late command comes
    /// a moment after its cycle was judged missed, and turns it late).
    fn settled_accounting(&mut self, after: u64) -> Heartbeat {
        self.wait(
            Duration::from_secs(20),
            "the watchdog judging cycles",
            |c| {
                c.watchdog
                    .is_some_and(|h| h.last_cycle_id != NO_CYCLE && h.last_cycle_id >= after)
            },
        );
        let judged = self.watchdog.unwrap().last_cycle_id;
        let end = Instant::now() + Duration::from_millis(60);
        let mut settled = self.watchdog.unwrap();
        while Instant::now() < end {
            self.pump();
            let h = self.watchdog.unwrap();
            if h.last_cycle_id == judged {
                settled = h;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        settled
    }
}

/// How the cycles of one stretch ended, judged by the test from what it saw: on time, late
/// or missed, rejected.
#[derive(Debug, PartialEq, Eq)]
struct Ends {
    on_time: u64,
    late: u64,
    rejected: u64,
}

impl Cell {
    /// The cycles after `from` up to `to`, each judged from its own stamps as the design says
    /// (DESIGN 5): a cycle the tracker never published, or whose command never came, is missed;
    /// a command sent after the deadline is late; one the controller rejected in time is
    /// rejected; one sent in time is on time if the bridge accepted it by the deadline, and
    /// late (or missed) otherwise.
    fn ends_seen(&self, from: u64, to: u64) -> Ends {
        let deadline_ns = DELAY_DEADLINE_MS * 1_000_000;
        let mut ends = Ends {
            on_time: 0,
            late: 0,
            rejected: 0,
        };
        for cycle in from + 1..=to {
            let command = self
                .commands
                .get(&cycle)
                .filter(|_| self.cycles_seen.contains(&cycle));
            let Some(c) = command else {
                ends.late += 1;
                continue;
            };
            let due_ns = c.stamps.t_capture_latest_ns() + deadline_ns;
            if c.stamps.t_command_ns > due_ns {
                ends.late += 1;
            } else if c.flags & command_flags::REJECTED != 0 {
                ends.rejected += 1;
            } else if self.accepted_ns.get(&c.seq).is_some_and(|&t| t <= due_ns) {
                ends.on_time += 1;
            } else {
                ends.late += 1;
            }
        }
        ends
    }
}

#[test]
fn delays_2_ms_under_and_over_the_deadline_are_counted_exactly() {
    // Before, a late command judged before the watchdog's next evaluation counted as neither
    // on time nor missed, and one after it not at all. Exact: the watchdog's counts are those
    // the test finds from every cycle's stamps. Whether a cycle held 2 ms under the deadline
    // at the tracker or the policy still makes it through the rest of the pipeline in 2 ms is
    // the machine's timing (a loaded 2-core runner misses some): each one that does not is
    // late, and must be counted so.
    for (service, delay_ms) in [
        ("tracker", DELAY_DEADLINE_MS - 2),
        ("tracker", DELAY_DEADLINE_MS + 2),
        ("policy", DELAY_DEADLINE_MS - 2),
        ("policy", DELAY_DEADLINE_MS + 2),
    ] {
        let what = format!("{service} held to {delay_ms} ms after capture");
        let knobs = match service {
            "tracker" => Knobs {
                tracker_delay_ms: Some(delay_ms),
                ..Knobs::default()
            },
            _ => Knobs {
                policy_delay_ms: Some(delay_ms),
                ..Knobs::default()
            },
        };
        let mut cell = Cell::start_with("fmdelay", knobs);
        let under = delay_ms < DELAY_DEADLINE_MS;
        if under {
            cell.wait_running(Duration::from_secs(60), &what);
        }
        let a = cell.settled_accounting(10);
        let b = cell.settled_accounting(a.last_cycle_id + 18);
        let cycles = b.last_cycle_id - a.last_cycle_id;
        let d = |f: fn(&Heartbeat) -> u64| f(&b) - f(&a);
        let counted = Ends {
            on_time: d(|h| h.counters.handled),
            late: d(|h| h.counters.late),
            rejected: d(|h| h.counters.rejected),
        };
        let seen = cell.ends_seen(a.last_cycle_id, b.last_cycle_id);
        eprintln!(
            "{what}: {cycles} cycles; the watchdog counted {counted:?}, the test saw {seen:?}"
        );
        assert_eq!(counted, seen, "{what}\n{}", cell.log_tail(60));
        if under {
            // The pipeline ran (`wait_running` saw targets reach the arm): cycles got through
            // on time.
            assert!(seen.on_time > 0, "{what}: not one cycle on time: {seen:?}");
            // Rejected cycles are those of a Hold a late one began (in the stretch or before).
            if seen.late == 0 && seen.rejected == 0 {
                assert_eq!(cell.verdict, Some(SafetyState::Run), "{what}");
            }
        } else {
            let all_late = Ends {
                on_time: 0,
                late: cycles,
                rejected: 0,
            };
            assert_eq!(seen, all_late, "{what}");
            assert_ne!(cell.verdict, Some(SafetyState::Run), "{what}");
            let moved = cell
                .seen
                .iter()
                .filter(|(_, s)| matches!(s, Seen::Target))
                .count();
            assert_eq!(moved, 0, "{what}: a late cycle's target reached the arm");
        }
        cell.finish();
    }
}

#[test]
fn a_policy_gone_wrong_never_moves_the_arm_outside_the_envelope() {
    // The test is the policy: what a broken model or a bad normalisation would send, past
    // pp-policy's own checks, through controller, bridge and watchdog to the arm.
    let knobs = Knobs {
        test_is_the_policy: true,
        ..Knobs::default()
    };
    let mut cell = Cell::start_with("fmwrong", knobs);
    cell.wait_running(Duration::from_secs(60), "a sane policy at first");
    // Two metres away, and below the table: the arm gets steps of the envelope, inside it.
    for far in [[2.0, 0.0, 0.33], [0.45, 0.9, -0.5]] {
        cell.action.position_m = far;
        let since = Instant::now();
        cell.wait(
            Duration::from_secs(20),
            "targets towards a far point",
            |c| c.targets_since(since) >= 8,
        );
        assert_eq!(
            cell.verdict,
            Some(SafetyState::Run),
            "clamped actions are no fault"
        );
    }
    // The arm got there by steps, and no further than the box: x at its edge.
    let x = cell.last_target.map(|p| p[0]);
    assert!(
        x.is_some_and(|x| (x - WORKSPACE_MAX[0]).abs() < 0.3),
        "{x:?}"
    );
    // NaN: nothing reaches the arm, the watchdog holds at once and stops after three.
    cell.action.position_m = [f64::NAN, 0.0, 0.33];
    let since = Instant::now();
    cell.wait(Duration::from_secs(10), "a Stop after NaN actions", |c| {
        c.verdict == Some(SafetyState::Stop)
    });
    let (at, state, _) = cell.left_run(since).unwrap();
    assert_eq!(state, SafetyState::Hold, "the first rejected cycle holds");
    assert!(
        at - since <= Duration::from_millis(DEADLINE_MS) + CONTROL_PERIOD,
        "{:?}",
        at - since
    );
    assert_eq!(
        cell.targets_since(since + CONTROL_PERIOD),
        0,
        "a target after the NaN"
    );
    cell.finish();
}

#[test]
fn a_frozen_simulator_holds_at_once_and_is_a_stop_once_the_robot_link_is_lost() {
    // pp-sim paused: no image comes (the camera's view stands still) and the arm's state
    // stops (the robot link is gone). The camera's silence holds the arm within its timeout;
    // the bridge judges the link lost and stops for good.
    let mut cell = Cell::start("fmlink");
    let pid = cell.wait_pid("sim", None);
    let (frozen, at, state, reason) = cell.fault(
        pid,
        libc::SIGSTOP,
        Duration::from_secs(5),
        "Hold on a frozen view",
    );
    assert_eq!(state, SafetyState::Hold);
    assert!(
        at - frozen <= Duration::from_millis(1000) + CONTROL_PERIOD,
        "{:?}, reason {reason}",
        at - frozen
    );
    cell.wait(Duration::from_secs(10), "Stop on the lost link", |c| {
        c.verdict == Some(SafetyState::Stop)
    });
    let stop = cell.seen.iter().rev().find_map(|(t, s)| match s {
        Seen::Verdict(SafetyState::Stop, r) => Some((*t, *r)),
        _ => None,
    });
    let (stopped_at, reason) = stop.unwrap();
    assert_eq!(reason, VerdictReason::BridgeFault as u32);
    let after = stopped_at - frozen;
    assert!(
        after <= Duration::from_millis(5500),
        "Stop {after:?} after the link was lost"
    );
    eprintln!(
        "frozen simulator: Hold after {:?}, Stop after {after:?}",
        at - frozen
    );
    signal_pid(pid, libc::SIGCONT);
    cell.assert_stays_stopped(Duration::from_secs(2), "the link came back");
    cell.finish();
}

#[test]
fn an_object_the_tracker_cannot_find_holds_the_arm() {
    // The tracker is told to follow the bread and the plate (their reference, as a user
    // annotates it once) in a cell where they are not: the drawer task's. It never places
    // them, and the arm is never given a target.
    let reference = std::env::temp_dir().join(format!("pp-fm-reference-{}", std::process::id()));
    write_sim_reference("bread-on-plate", 1, &reference);
    let tracker = format!(
        "object_points = 10\ncalibration = \"{}\"\nannotation = \"{}\"",
        reference.join("calibration.json").display(),
        reference
            .join("bread_on_plate/reference/annotation.json")
            .display()
    );
    let knobs = Knobs {
        scene: Some(("close_drawer", tracker)),
        ..Knobs::default()
    };
    let mut cell = Cell::start_with("fmlost", knobs);
    let since = cell.watch(Duration::from_secs(8));
    let _ = std::fs::remove_dir_all(&reference);
    let reasons: Vec<u32> = cell
        .seen
        .iter()
        .filter_map(|(_, s)| match s {
            Seen::Verdict(_, r) => Some(*r),
            _ => None,
        })
        .collect();
    assert!(
        reasons.contains(&(VerdictReason::TrackingLost as u32)),
        "never held for the lost objects: {reasons:?}"
    );
    assert!(
        cell.seen
            .iter()
            .all(|(_, s)| !matches!(s, Seen::Verdict(SafetyState::Run, _))),
        "Run without the objects"
    );
    assert_eq!(cell.targets_since(since), 0, "the arm got a target");
    cell.finish();
}

fn signal_pid(pid: u32, sig: i32) {
    // SAFETY: kill(2) on a child of the launcher this test started.
    assert_eq!(
        unsafe { libc::kill(pid as libc::pid_t, sig) },
        0,
        "kill {pid}"
    );
}
