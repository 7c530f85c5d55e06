//! Frames that lie (issue: the safety kernel). Each case publishes real frames into running
//! services, as any process of the services' user can: a rogue controller in front of the
//! bridge, a rogue tracker before the watchdog, a rogue policy before the controller, a rogue
//! watchdog before the bridge. The services must refuse and count what they cannot believe,
//! and the arm (the loopback arm behind the real bridge) must not go where it was not allowed.
//!
//! Every case failed on the tree before the safety kernel: the bridge took a refused command
//! as the base of the next step, believed stamps from the future, looped over a cycle gap of
//! 2^64, took a dead controller's queued commands, and kept a silent Run for 500 ms. The rogue
//! processes here sign with the deployment's keys (a process that has them: the checks after
//! the MAC are under test), except where the MAC itself is: without the keys, with another
//! key, and a genuine frame replayed.

mod common;

use std::time::{Duration, Instant};

use common::{Service, heartbeat, wait_for_any as wait_for};
use pp_runtime::ipc::{FramePublisher, FrameSubscriber, Ipc};
use pp_runtime::monotonic_ns;
use pp_runtime::testing::TestDeployment;
use shared_types::{
    ActionFrame, CycleStamps, Heartbeat, KeypointFrame, Pose, RobotMode, RobotState, SafetyState,
    SafetyVerdict, ServiceId, TargetCommand, TrackingStatus, VerdictReason, command_flags,
};

const MS: u64 = 1_000_000;
/// The loopback arm's home (`[franka-bridge] home_position_m`, its default).
const HOME: [f64; 3] = [0.5, 0.0, 0.35];

fn at(x: f64) -> Pose {
    Pose {
        position_m: [x, HOME[1], HOME[2]],
        // The loopback arm's reset orientation: the gripper down.
        orientation_xyzw: [1.0, 0.0, 0.0, 0.0],
    }
}

/// A rogue controller and watchdog in front of the real bridge (loopback arm).
struct Front {
    /// Signs what it publishes (`None`: as a process without the keys).
    keys: Option<(pp_runtime::auth::Key, pp_runtime::auth::Key)>,
    commands: FramePublisher<TargetCommand>,
    verdicts: FramePublisher<SafetyVerdict>,
    states: FrameSubscriber<RobotState>,
    heartbeats: FrameSubscriber<Heartbeat>,
    epoch: u64,
    seq: u64,
    verdict_seq: u64,
}

impl Front {
    fn open(ipc: &Ipc, t: &TestDeployment) -> Front {
        Front {
            keys: Some((t.key(ServiceId::Watchdog), t.key(ServiceId::Controller))),
            commands: ipc.publisher().unwrap(),
            verdicts: ipc.publisher().unwrap(),
            states: ipc.subscriber().unwrap(),
            heartbeats: ipc.subscriber().unwrap(),
            epoch: monotonic_ns(),
            seq: 0,
            verdict_seq: 0,
        }
    }

    fn verdict_at(&mut self, state: SafetyState, t_ns: u64) {
        self.verdict_seq += 1;
        let mut v = SafetyVerdict {
            seq: self.verdict_seq,
            epoch: self.epoch,
            t_ns,
            cycle_id: self.seq,
            state: state as u32,
            reason: VerdictReason::AllHealthy as u32,
            source: 0,
            _reserved: 0,
            mac: [0; 16],
        };
        if let Some((watchdog, _)) = &self.keys {
            watchdog.sign(&mut v);
        }
        self.verdicts.publish(&v).unwrap();
    }

    /// Run verdicts at 50 Hz for `how_long`.
    fn run_for(&mut self, how_long: Duration) {
        let end = Instant::now() + how_long;
        while Instant::now() < end {
            self.verdict_at(SafetyState::Run, monotonic_ns());
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn command(&mut self, pose: Pose, epoch: u64) -> TargetCommand {
        self.seq += 1;
        let now = monotonic_ns();
        let mut c = TargetCommand {
            seq: self.seq,
            epoch,
            cycle_id: self.seq,
            stamps: CycleStamps {
                t_capture_ns: [now - 20 * MS; 2],
                t_command_ns: now,
                ..CycleStamps::default()
            },
            pose,
            gripper_close: 0,
            flags: 0,
            mac: [0; 16],
        };
        if let Some((_, controller)) = &self.keys {
            controller.sign(&mut c);
        }
        c
    }

    fn send(&mut self, cmd: &TargetCommand) {
        self.verdict_at(SafetyState::Run, monotonic_ns());
        self.commands.publish(cmd).unwrap();
    }

    /// The bridge's newest state after `settle` of Run verdicts.
    fn state_after(&mut self, settle: Duration) -> RobotState {
        self.run_for(settle);
        let mut newest = None;
        self.states.drain(|s| newest = Some(*s)).unwrap();
        newest.expect("robot states")
    }
}

fn bridge_cell(t: &TestDeployment) -> std::path::PathBuf {
    t.write_config("[franka-bridge]\nbackend = \"loopback\"\n")
}

#[test]
fn a_refused_far_command_then_one_a_step_from_it_does_not_move_the_arm_there() {
    let t = TestDeployment::new("advwalk");
    let config = bridge_cell(&t);
    {
        let ipc = Ipc::open(&t.deployment(), "rogue").unwrap();
        let mut front = Front::open(&ipc, &t);
        let mut bridge = Service::start("franka-bridge", &config);
        wait_for(&front.states, Duration::from_secs(10), |_| true).expect("the bridge is up");
        front.run_for(Duration::from_millis(100));
        let epoch = front.epoch;
        // One step (4 cm): accepted, the arm goes there.
        let c = front.command(at(HOME[0] + 0.04), epoch);
        front.send(&c);
        let s = front.state_after(Duration::from_millis(400));
        assert_eq!(s.has_target, 1);
        assert!(
            (s.ee_pose.position_m[0] - (HOME[0] + 0.04)).abs() < 2e-3,
            "{s:?}"
        );
        // Far (20 cm on): refused. Then a step from the refused one: refused too.
        for x in [HOME[0] + 0.24, HOME[0] + 0.20, HOME[0] + 0.16] {
            let c = front.command(at(x), epoch);
            front.send(&c);
            std::thread::sleep(Duration::from_millis(30));
        }
        let s = front.state_after(Duration::from_millis(500));
        let x = s.ee_pose.position_m[0];
        assert!(
            (x - (HOME[0] + 0.04)).abs() < 2e-3,
            "the arm walked to x = {x:.3} (home {:.3})",
            HOME[0]
        );
        assert!((s.target_pose.position_m[0] - (HOME[0] + 0.04)).abs() < 1e-9);
        let hb = heartbeat(&front.heartbeats, ServiceId::FrankaBridge);
        assert!(hb.counters.rejected >= 3, "{:?}", hb.counters);
        bridge.stop();
    }
    assert_eq!(t.leftovers(), Vec::<std::path::PathBuf>::new());
}

#[test]
fn a_future_stamp_on_a_verdict_and_an_older_epoch_after_a_restart_are_refused() {
    let t = TestDeployment::new("advfut");
    let config = bridge_cell(&t);
    {
        let ipc = Ipc::open(&t.deployment(), "rogue").unwrap();
        let mut front = Front::open(&ipc, &t);
        let mut bridge = Service::start("franka-bridge", &config);
        wait_for(&front.states, Duration::from_secs(10), |_| true).expect("the bridge is up");
        // A Run stamped 10 s ahead: before, it passed every age check (and kept the arm
        // running 10 s past a dead watchdog). Refused: the bridge holds, commands are refused.
        let before = heartbeat(&front.heartbeats, ServiceId::FrankaBridge)
            .counters
            .rejected;
        let epoch = front.epoch;
        for _ in 0..5 {
            front.verdict_at(SafetyState::Run, monotonic_ns() + 10_000 * MS);
            let c = front.command(at(HOME[0] + 0.03), epoch);
            front.commands.publish(&c).unwrap();
            std::thread::sleep(Duration::from_millis(20));
        }
        std::thread::sleep(Duration::from_millis(100));
        let mut newest = None;
        front.states.drain(|s| newest = Some(*s)).unwrap();
        let s = newest.unwrap();
        assert_eq!(s.mode, RobotMode::Holding as u32, "{s:?}");
        assert_eq!(s.has_target, 0, "a command got through: {s:?}");
        let after = heartbeat(&front.heartbeats, ServiceId::FrankaBridge)
            .counters
            .rejected;
        assert!(
            after >= before + 10,
            "refused and counted: {before} -> {after}"
        );

        // A controller restarted (a later epoch) is followed; the dead one's command, still
        // queued somewhere, is refused.
        let new_epoch = epoch + 1_000;
        let c = front.command(at(HOME[0] + 0.03), new_epoch);
        front.send(&c);
        let s = front.state_after(Duration::from_millis(300));
        assert!(
            (s.target_pose.position_m[0] - (HOME[0] + 0.03)).abs() < 1e-9,
            "{s:?}"
        );
        let dead = front.command(at(HOME[0] + 0.06), epoch);
        front.send(&dead);
        let s = front.state_after(Duration::from_millis(300));
        assert!(
            (s.target_pose.position_m[0] - (HOME[0] + 0.03)).abs() < 1e-9,
            "the dead controller's command was followed: {s:?}"
        );
        bridge.stop();
    }
    assert_eq!(t.leftovers(), Vec::<std::path::PathBuf>::new());
}

#[test]
fn a_run_that_stops_coming_holds_the_arm_within_its_validity() {
    let t = TestDeployment::new("advrun");
    let config = bridge_cell(&t);
    {
        let ipc = Ipc::open(&t.deployment(), "rogue").unwrap();
        let mut front = Front::open(&ipc, &t);
        let mut bridge = Service::start("franka-bridge", &config);
        wait_for(&front.states, Duration::from_secs(10), |_| true).expect("the bridge is up");
        front.run_for(Duration::from_millis(100));
        let epoch = front.epoch;
        let mut held_after = Vec::new();
        for round in 0..5 {
            let x = HOME[0] + if round % 2 == 0 { 0.03 } else { 0.0 };
            let c = front.command(at(x), epoch);
            front.send(&c);
            front.run_for(Duration::from_millis(60));
            wait_for(&front.states, Duration::from_secs(1), |s| {
                s.mode == RobotMode::Moving as u32
            })
            .expect("following under Run");
            // The verdicts stop here.
            let last_run = Instant::now();
            front.verdict_at(SafetyState::Run, monotonic_ns());
            let held = wait_for(&front.states, Duration::from_secs(2), |s| {
                s.mode == RobotMode::Holding as u32
            });
            assert!(held.is_some(), "round {round}: the arm never held");
            held_after.push(last_run.elapsed());
        }
        held_after.sort();
        eprintln!("Hold after the last Run: {held_after:?}");
        // run_valid_ms = 100 by default, the state tick 10 ms; the dead-man time is 500 ms.
        let median = held_after[held_after.len() / 2];
        assert!(
            median < Duration::from_millis(160),
            "held {median:?} after the last Run"
        );
        bridge.stop();
    }
    assert_eq!(t.leftovers(), Vec::<std::path::PathBuf>::new());
}

fn keypoints(cycle_id: u64, t_capture_ns: u64, epoch: u64) -> KeypointFrame {
    KeypointFrame {
        cycle_id,
        epoch,
        frame_seq: cycle_id,
        stamps: CycleStamps {
            t_capture_ns: [t_capture_ns; 2],
            cycle_epoch: epoch,
            ..CycleStamps::default()
        },
        robot_state_seq: 0,
        robot_points_m: [[0.0; 3]; 9],
        object_points_m: [[0.0; 3]; 16],
        object_reprojection_px: [0.0; 16],
        object_count: 0,
        object_visible_mask: 0,
        tracking: TrackingStatus::Ok as u32,
        gripper_closed: 0,
        view_flags: [0; 2],
    }
}

#[test]
fn the_watchdog_refuses_a_future_capture_and_answers_a_cycle_gap_of_2_64_at_once() {
    let t = TestDeployment::new("advwd");
    let config = t.write_config(
        "[franka-bridge]\nbackend = \"loopback\"\n[watchdog]\nservices = [\"franka-bridge\"]\n",
    );
    {
        let ipc = Ipc::open(&t.deployment(), "rogue").unwrap();
        let frames: FramePublisher<KeypointFrame> = ipc.publisher().unwrap();
        let verdicts: FrameSubscriber<SafetyVerdict> = ipc.subscriber().unwrap();
        let heartbeats: FrameSubscriber<Heartbeat> = ipc.subscriber().unwrap();
        let mut watchdog = Service::start("watchdog", &config);
        let mut bridge = Service::start("franka-bridge", &config);
        wait_for(&verdicts, Duration::from_secs(10), |_| true).expect("the watchdog is up");
        let epoch = monotonic_ns();
        // Fresh frames: the camera is not stale.
        for c in 1..=5 {
            frames
                .publish(&keypoints(c, monotonic_ns(), epoch))
                .unwrap();
            std::thread::sleep(Duration::from_millis(20));
        }
        let fresh = wait_for(&verdicts, Duration::from_secs(1), |v| {
            v.reason != VerdictReason::StaleCamera as u32
        });
        assert!(
            fresh.is_some(),
            "fresh frames did not end the stale-camera Hold"
        );
        // One frame captured "10 s from now": before, it kept the camera fresh for good.
        frames
            .publish(&keypoints(6, monotonic_ns() + 10_000 * MS, epoch))
            .unwrap();
        let stale = wait_for(&verdicts, Duration::from_secs(2), |v| {
            v.reason == VerdictReason::StaleCamera as u32
        })
        .expect("the stale-camera Hold never came after a future capture stamp");
        assert_eq!(stale.state, SafetyState::Hold as u32);
        let hb = heartbeat(&heartbeats, ServiceId::Watchdog);
        assert!(hb.counters.rejected >= 1, "not counted: {:?}", hb.counters);

        // A cycle id near u64::MAX: before, the watchdog looped over the gap (2^64 cycles).
        frames
            .publish(&keypoints(7, monotonic_ns(), epoch))
            .unwrap();
        std::thread::sleep(Duration::from_millis(30));
        verdicts.drain(|_| {}).unwrap();
        let sent = Instant::now();
        let sent_ns = monotonic_ns();
        frames
            .publish(&keypoints(u64::MAX - 1, sent_ns, epoch))
            .unwrap();
        // A verdict from more than a wake-up after the frame: the watchdog got past it.
        let next = wait_for(&verdicts, Duration::from_secs(2), |v| {
            v.t_ns > sent_ns + 25 * MS
        });
        let answered = sent.elapsed();
        assert!(next.is_some(), "no verdict after the cycle gap");
        // The verdict period is 20 ms at the default 50 Hz.
        assert!(
            answered < Duration::from_millis(250),
            "answered {answered:?} after the gap"
        );
        bridge.stop();
        watchdog.stop();
    }
    assert_eq!(t.leftovers(), Vec::<std::path::PathBuf>::new());
}

#[test]
fn the_controller_refuses_an_action_captured_in_the_future() {
    let t = TestDeployment::new("advact");
    let config = t.write_config("");
    {
        let ipc = Ipc::open(&t.deployment(), "rogue").unwrap();
        let actions: FramePublisher<ActionFrame> = ipc.publisher().unwrap();
        let verdicts: FramePublisher<SafetyVerdict> = ipc.publisher().unwrap();
        let states: FramePublisher<RobotState> = ipc.publisher().unwrap();
        let commands: FrameSubscriber<TargetCommand> = ipc.subscriber().unwrap();
        let mut controller = Service::start("controller", &config);
        std::thread::sleep(Duration::from_millis(500));
        let epoch = monotonic_ns();
        // SAFETY: RobotState is PlainData (integers and floats): zero bytes are valid.
        let mut arm: RobotState = unsafe { std::mem::zeroed() };
        arm.epoch = epoch;
        arm.ee_pose = at(HOME[0]);
        arm.target_pose = arm.ee_pose;
        arm.gripper_width_m = 0.08;
        let action = |cycle: u64, t_capture_ns: u64| ActionFrame {
            cycle_id: cycle,
            epoch,
            stamps: CycleStamps {
                t_capture_ns: [t_capture_ns; 2],
                cycle_epoch: epoch,
                ..CycleStamps::default()
            },
            target_pose: at(HOME[0] + 0.02),
            gripper_close: 0,
            _reserved: 0,
            chunk_robot_points_m: [[[0.0; 3]; 9]; 20],
            chunk_gripper: [0.0; 20],
        };
        let watchdog = t.key(ServiceId::Watchdog);
        let run = |seq: u64| {
            let mut v = SafetyVerdict {
                seq,
                epoch,
                t_ns: monotonic_ns(),
                cycle_id: 0,
                state: SafetyState::Run as u32,
                reason: 0,
                source: 0,
                _reserved: 0,
                mac: [0; 16],
            };
            watchdog.sign(&mut v);
            v
        };
        for (cycle, future) in [(1, false), (2, true), (3, false)] {
            arm.t_ns = monotonic_ns();
            states.publish(&arm).unwrap();
            verdicts.publish(&run(cycle)).unwrap();
            std::thread::sleep(Duration::from_millis(5));
            let t = if future {
                monotonic_ns() + 10_000 * MS
            } else {
                monotonic_ns()
            };
            actions.publish(&action(cycle, t)).unwrap();
            let cmd = wait_for(&commands, Duration::from_secs(2), |c| c.cycle_id == cycle)
                .unwrap_or_else(|| panic!("no command for cycle {cycle}"));
            if future {
                assert_eq!(
                    cmd.flags,
                    command_flags::REJECTED | command_flags::REJECTED_STALE,
                    "an action from the future was taken"
                );
                assert_eq!(cmd.pose.position_m[0], HOME[0], "not the last safe target");
            } else {
                assert_eq!(cmd.flags, 0, "cycle {cycle}: {cmd:?}");
            }
        }
        controller.stop();
    }
    assert_eq!(t.leftovers(), Vec::<std::path::PathBuf>::new());
}

#[test]
fn a_verdict_or_a_command_without_its_publishers_key_or_replayed_does_not_move_the_arm() {
    let t = TestDeployment::new("advmac");
    let config = bridge_cell(&t);
    {
        let ipc = Ipc::open(&t.deployment(), "rogue").unwrap();
        let mut front = Front::open(&ipc, &t);
        let mut bridge = Service::start("franka-bridge", &config);
        wait_for(&front.states, Duration::from_secs(10), |_| true).expect("the bridge is up");
        let epoch = front.epoch;
        let rejected = |front: &Front| {
            heartbeat(&front.heartbeats, ServiceId::FrankaBridge)
                .counters
                .rejected
        };
        let target_x = |front: &mut Front| front.state_after(Duration::from_millis(300));

        // Without the keys (any other process of the services' user): nothing moves.
        let keys = front.keys.take();
        let before = rejected(&front);
        for _ in 0..5 {
            front.verdict_at(SafetyState::Run, monotonic_ns());
            let c = front.command(at(HOME[0] + 0.03), epoch);
            front.commands.publish(&c).unwrap();
            std::thread::sleep(Duration::from_millis(20));
        }
        let s = front.state_after(Duration::from_millis(200));
        assert_eq!(s.has_target, 0, "an unsigned command moved the arm: {s:?}");
        assert_eq!(
            s.mode,
            RobotMode::Holding as u32,
            "an unsigned Run was taken"
        );
        let after = rejected(&front);
        assert!(
            after >= before + 10,
            "refused and counted: {before} -> {after}"
        );

        // Another key (a wrong or stale key file): the same.
        let wrong = pp_runtime::auth::Key::from_bytes([9; pp_runtime::auth::KEY_LEN]);
        front.keys = Some((wrong.clone(), wrong));
        let c = front.command(at(HOME[0] + 0.03), epoch);
        front.verdict_at(SafetyState::Run, monotonic_ns());
        front.commands.publish(&c).unwrap();
        assert_eq!(front.state_after(Duration::from_millis(200)).has_target, 0);

        // The keys: followed. Then the same genuine command again (a replay): refused.
        front.keys = keys;
        let c = front.command(at(HOME[0] + 0.03), epoch);
        front.send(&c);
        let s = target_x(&mut front);
        assert!(
            (s.target_pose.position_m[0] - (HOME[0] + 0.03)).abs() < 1e-9,
            "{s:?}"
        );
        let mut replayed = c;
        replayed.pose = at(HOME[0] + 0.06);
        // A changed copy keeps the old MAC: refused; the genuine copy: out of order.
        front.send(&replayed);
        front.send(&c);
        let s = target_x(&mut front);
        assert!(
            (s.target_pose.position_m[0] - (HOME[0] + 0.03)).abs() < 1e-9,
            "a changed or replayed command moved the arm: {s:?}"
        );
        bridge.stop();
    }
    assert_eq!(t.leftovers(), Vec::<std::path::PathBuf>::new());
}

#[test]
fn a_heartbeat_without_its_services_key_does_not_make_that_service_look_alive() {
    let t = TestDeployment::new("advbeat");
    let config = t.write_config("[watchdog]\nservices = [\"franka-bridge\"]\n");
    {
        let ipc = Ipc::open(&t.deployment(), "rogue").unwrap();
        let beats: FramePublisher<Heartbeat> = ipc.publisher().unwrap();
        let verdicts: FrameSubscriber<SafetyVerdict> = ipc.subscriber().unwrap();
        let mut watchdog = Service::start("watchdog", &config);
        wait_for(&verdicts, Duration::from_secs(10), |_| true).expect("the watchdog is up");
        // A process of the services' user pretends to be the bridge (no bridge runs).
        let epoch = monotonic_ns();
        let mut beat = Heartbeat {
            seq: 0,
            epoch,
            t_ns: 0,
            last_cycle_id: shared_types::NO_CYCLE,
            service: ServiceId::FrankaBridge as u32,
            state: shared_types::ServiceState::Running as u32,
            fault: 0,
            pid: std::process::id(),
            counters: shared_types::ServiceCounters::default(),
            mac: [0; 16],
        };
        let send = |key: Option<&pp_runtime::auth::Key>, beat: &mut Heartbeat| {
            beat.seq += 1;
            beat.t_ns = monotonic_ns();
            if let Some(k) = key {
                k.sign(beat);
            }
            beats.publish(beat).unwrap();
        };
        let bridge_unseen = |v: &SafetyVerdict| {
            v.reason == VerdictReason::Startup as u32 && v.source == ServiceId::FrankaBridge as u32
        };
        for _ in 0..25 {
            send(None, &mut beat);
            std::thread::sleep(Duration::from_millis(20));
        }
        let v = wait_for(&verdicts, Duration::from_secs(1), |_| true).unwrap();
        assert!(
            bridge_unseen(&v),
            "unsigned heartbeats were believed: {v:?}"
        );
        // With the bridge's key (a process that has it): the watchdog takes them.
        let key = t.key(ServiceId::FrankaBridge);
        let mut taken = None;
        for _ in 0..50 {
            send(Some(&key), &mut beat);
            std::thread::sleep(Duration::from_millis(20));
            verdicts
                .drain(|v| {
                    if !bridge_unseen(v) {
                        taken = Some(*v);
                    }
                })
                .unwrap();
        }
        assert!(taken.is_some(), "signed heartbeats were not taken");
        watchdog.stop();
    }
    assert_eq!(t.leftovers(), Vec::<std::path::PathBuf>::new());
}
