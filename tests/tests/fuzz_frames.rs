//! Every frame consumer under frames a faulty or hostile writer leaves in shared memory
//! (`pp_system_tests::fuzz::mutate_frame`: all random bytes, or a genuine frame with words set
//! to NaN, infinities, the ends of the integers). What each consumer does with a frame, as
//! its service does it, must never panic (the release build checks overflows), and what the
//! control side lets through must stay inside the envelope:
//!
//! - the bridge: signed commands and verdicts (the MAC passes, so the checks behind it are
//!   what is tried; one in eight keeps a broken MAC): an accepted target is inside the
//!   workspace, a step from the last one, near the arm, and never while stopped;
//! - the controller's envelope: whatever it does not reject is inside the workspace;
//! - the watchdog's judge: heartbeats, key points, commands and robot states in any order;
//! - the tracker's robot-state history and its KeypointFrame from a stereo header;
//! - the policy (the shipped bread model under ONNX Runtime): a KeypointFrame becomes an
//!   action or a fault, and an action's target is finite;
//! - the recorder: every frame into the messages it writes, as JSON.
//!
//! CI runs 20 000 inputs per consumer (2 000 for the policy); the long run is
//! `PP_FUZZ_ITERATIONS=1000000 cargo nextest run --release --profile fuzz -p pp_system_tests
//! --test fuzz_frames` (docs/benchmarks.md has its table). The service processes themselves, under
//! random frames on every topic they read, are in `random_frames.rs`.

use std::path::Path;

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use pp_runtime::auth::{KEY_LEN, Key};
use pp_runtime::config::ConfigFile;
use pp_safety::EnvelopeConfig;
use pp_safety::envelope::CHECK_TOLERANCE;
use pp_system_tests::fuzz::{XorShift, iterations, mutate_frame};
use shared_types::{
    ActionFrame, CycleStamps, Heartbeat, KeypointFrame, Pose, RobotState, SafetyState,
    SafetyVerdict, ServiceId, StereoFrame, TargetCommand,
};

const CI_INPUTS: u64 = 20_000;
const MS: u64 = 1_000_000;
/// The skeleton deployment's arm home.
const HOME: [f64; 3] = [0.5, 0.0, 0.35];

fn skeleton() -> ConfigFile {
    ConfigFile::parse(
        Path::new("deploy/config/skeleton.toml"),
        include_str!("../../deploy/config/skeleton.toml"),
    )
    .expect("the skeleton deployment")
}

fn pose_at(p: [f64; 3]) -> Pose {
    Pose {
        position_m: p,
        orientation_xyzw: [1.0, 0.0, 0.0, 0.0],
    }
}

fn iso(p: &Pose) -> Isometry3<f64> {
    let [x, y, z, w] = p.orientation_xyzw;
    Isometry3::from_parts(
        Translation3::from(p.position_m),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)),
    )
}

fn zeroed<T: shared_types::PlainData>() -> T {
    // SAFETY: plain data, every bit pattern (all zeroes too) a value.
    unsafe { std::mem::zeroed() }
}

/// A nearby target: the kind of command the controller sends.
fn near(rng: &mut XorShift, around: [f64; 3], by_m: f64) -> [f64; 3] {
    let mut p = around;
    for v in &mut p {
        *v += (rng.below(2001) as f64 / 1000.0 - 1.0) * by_m;
    }
    p
}

fn in_box(p: &[f64; 3], min: &[f64; 3], max: &[f64; 3]) -> bool {
    (0..3).all(|a| p[a] >= min[a] - CHECK_TOLERANCE && p[a] <= max[a] + CHECK_TOLERANCE)
}

/// A bridge process's life under the fuzz: its peers' epochs and sequence numbers.
struct BridgeLife {
    bridge: pp_franka_bridge::Bridge,
    arm: Pose,
    vseq: u64,
    cseq: u64,
    wd_epoch: u64,
    ctl_epoch: u64,
    /// The last accepted target and its episode.
    previous: Option<(Pose, u64)>,
}

impl BridgeLife {
    fn start(limits: pp_franka_bridge::BridgeLimits, now: u64) -> BridgeLife {
        let mut bridge = pp_franka_bridge::Bridge::new(limits);
        let arm = pose_at(HOME);
        bridge.on_measured(iso(&arm));
        BridgeLife {
            bridge,
            arm,
            vseq: 0,
            cseq: 0,
            wd_epoch: now - 2_000 * MS,
            ctl_epoch: now - 1_000 * MS,
            previous: None,
        }
    }
}

#[test]
fn the_bridge_accepts_only_targets_inside_its_envelope_whatever_the_frames_bytes() {
    let file = skeleton();
    let d = file.deployment().unwrap();
    let envelope: EnvelopeConfig = file.section("envelope").unwrap();
    let cfg: pp_franka_bridge::BridgeConfig = file.section("franka-bridge").unwrap();
    let limits = cfg.limits(&envelope, d.cycle_deadline);
    let env = limits.envelope;
    let (watchdog, controller) = (Key::from_bytes([1; KEY_LEN]), Key::from_bytes([2; KEY_LEN]));
    let mut rng = XorShift(0x5eed_b41d_6e00_0001);
    let mut now = 1_000_000 * MS;
    let mut life = BridgeLife::start(limits.clone(), now);
    let (mut accepted, mut refused) = (0u64, 0u64);
    let n = iterations(CI_INPUTS);
    for i in 0..n {
        // A frame that passed its MAC can end this bridge's use (a Stop, a sequence number
        // or an epoch no true peer reaches again): a bridge lives 256 inputs, then another
        // starts, as after a restart and the operator's reset.
        if i % 256 == 0 {
            life = BridgeLife::start(limits.clone(), now);
        }
        now += rng.below(20) as u64 * MS / 4;
        // One frame in four as a faulty or hostile writer leaves it; of those, seven in eight
        // signed (the MAC passes: the checks behind it are tried).
        let mutated = rng.below(4) == 0;
        let signed = !mutated || rng.below(8) != 0;
        let b = &mut life.bridge;
        if rng.below(2) == 0 {
            life.vseq += 1;
            let mut v = SafetyVerdict {
                seq: life.vseq,
                epoch: life.wd_epoch,
                t_ns: now - MS,
                cycle_id: life.vseq,
                state: if rng.below(64) == 0 {
                    SafetyState::Hold
                } else {
                    SafetyState::Run
                } as u32,
                reason: 0,
                source: 0,
                _reserved: 0,
                mac: [0; 16],
            };
            if mutated {
                mutate_frame(&mut v, &mut rng);
            }
            if signed {
                watchdog.sign(&mut v);
            }
            // As the bridge's task does it.
            if watchdog.verify(&v) {
                let state = SafetyState::try_from(v.state).unwrap_or(SafetyState::Stop);
                let stopping = v.reason == shared_types::VerdictReason::WatchdogStopping as u32;
                b.on_verdict(state, v.seq, v.t_ns, v.epoch, stopping, now);
            }
        } else {
            life.cseq += 1;
            let reference = b
                .target_pose()
                .map(|t| t.translation.vector.into())
                .unwrap_or(life.arm.position_m);
            let mut c = TargetCommand {
                seq: life.cseq,
                epoch: life.ctl_epoch,
                cycle_id: life.cseq,
                stamps: CycleStamps {
                    t_capture_ns: [now - 30 * MS; 2],
                    t_command_ns: now - MS,
                    ..CycleStamps::default()
                },
                pose: pose_at(near(&mut rng, reference, 0.025)),
                gripper_close: 0,
                flags: 0,
                mac: [0; 16],
            };
            if mutated {
                mutate_frame(&mut c, &mut rng);
            }
            if signed {
                controller.sign(&mut c);
            }
            let stopped = b.stopped();
            let taken = controller.verify(&c) && b.on_command(&c, now).is_ok();
            if taken {
                accepted += 1;
                let p = c.pose.position_m;
                assert!(!stopped, "input {i}: a command taken in Stop: {c:?}");
                assert!(
                    in_box(&p, &env.workspace_min_m, &env.workspace_max_m),
                    "input {i}: outside the workspace: {c:?}"
                );
                let from_arm =
                    (iso(&c.pose).translation.vector - iso(&life.arm).translation.vector).norm();
                assert!(
                    from_arm <= env.max_from_arm_m + CHECK_TOLERANCE,
                    "input {i}: {from_arm} m from the arm: {c:?}"
                );
                if let Some((last, episode)) = life.previous
                    && episode == c.stamps.episode
                {
                    let step =
                        (iso(&c.pose).translation.vector - iso(&last).translation.vector).norm();
                    assert!(
                        step <= env.max_translation_step_m + CHECK_TOLERANCE,
                        "input {i}: a step of {step} m: {c:?}"
                    );
                }
                life.previous = Some((c.pose, c.stamps.episode));
            } else {
                refused += 1;
            }
        }
        // The arm: where the motion sends it (it gets there within a cycle here).
        if let pp_franka_bridge::Motion::Follow { target, .. } = life.bridge.motion(now) {
            assert!(target.translation.vector.iter().all(|v| v.is_finite()));
            life.arm = pp_geometry::pose::pose_from_isometry(&target);
            life.bridge.on_measured(target);
        }
    }
    eprintln!("fuzz bridge: {n} inputs, {accepted} commands accepted, {refused} refused");
    // About one input in fifteen: half are verdicts, and a signed frame of a later epoch or
    // sequence number ends a bridge's use until the next one starts.
    assert!(
        accepted > n / 20,
        "{accepted} commands accepted: the fuzz tries only refusals"
    );
}

#[test]
fn the_controller_lets_through_only_targets_inside_the_workspace() {
    let file = skeleton();
    let d = file.deployment().unwrap();
    let envelope: EnvelopeConfig = file.section("envelope").unwrap();
    let cfg: pp_controller::ControllerConfig = file.section("controller").unwrap();
    let limits = cfg.limits(&envelope, d.cycle_deadline);
    let env = limits.envelope;
    let mut envelope = pp_controller::SafetyEnvelope::new(limits.clone());
    let mut rng = XorShift(0x5eed_c047_0000_0002);
    let mut now = 1_000_000 * MS;
    let (mut through, n) = (0u64, iterations(CI_INPUTS));
    for i in 0..n {
        // A cycle id or an epoch no true peer reaches again ends this controller's use: a new
        // one every 256 inputs, as after a restart.
        if i % 256 == 0 {
            envelope = pp_controller::SafetyEnvelope::new(limits.clone());
        }
        now += rng.below(170) as u64 * MS;
        let mut robot: RobotState = zeroed();
        robot.seq = i;
        robot.t_ns = now - 5 * MS;
        robot.ee_pose = pose_at(near(&mut rng, HOME, 0.05));
        robot.target_pose = robot.ee_pose;
        robot.has_target = rng.below(2) as u32;
        robot.in_control = 1;
        let mut a: ActionFrame = zeroed();
        a.cycle_id = i;
        a.stamps.t_capture_ns = [now - 30 * MS; 2];
        a.stamps.t_action_ns = now - MS;
        a.target_pose = pose_at(near(&mut rng, HOME, 0.3));
        if rng.below(4) != 0 {
            mutate_frame(&mut a, &mut rng);
        }
        if rng.below(4) == 0 {
            mutate_frame(&mut robot, &mut rng);
        }
        let verdict = [
            SafetyState::Run,
            SafetyState::Run,
            SafetyState::Hold,
            SafetyState::Stop,
        ][rng.below(4)];
        let with_robot = rng.below(16) != 0;
        let d = envelope.decide(&a, verdict, with_robot.then_some(&robot), now);
        if verdict == SafetyState::Stop {
            assert!(d.rejected(), "input {i}: a target under Stop: {d:?}");
            envelope.reset_stop();
        }
        if !d.rejected() {
            through += 1;
            assert!(
                pp_safety::is_valid_pose(&d.pose)
                    && in_box(
                        &d.pose.position_m,
                        &env.workspace_min_m,
                        &env.workspace_max_m
                    ),
                "input {i}: {d:?} from {a:?}"
            );
        }
    }
    eprintln!("fuzz controller: {n} inputs, {through} targets let through");
    assert!(
        through > n / 8,
        "{through} let through: the fuzz tries only refusals"
    );
}

#[test]
fn the_watchdog_judges_any_frame_in_any_order_without_a_panic() {
    let file = skeleton();
    let d = file.deployment().unwrap();
    let cfg: pp_watchdog::WatchdogConfig = file.section("watchdog").unwrap();
    let mut judge = pp_watchdog::Judge::new(cfg.limits(d.cycle_deadline));
    let mut rng = XorShift(0x5eed_3a7c_0000_0003);
    let mut now = 1_000_000 * MS;
    let (mut runs, n) = (0u64, iterations(CI_INPUTS));
    for i in 0..n {
        now += rng.below(20) as u64 * MS;
        let mutated = rng.below(4) != 0;
        match rng.below(4) {
            0 => {
                let mut h: Heartbeat = zeroed();
                h.seq = i;
                h.epoch = 7;
                h.t_ns = now - MS;
                h.service = ServiceId::ALL[rng.below(ServiceId::ALL.len())] as u32;
                h.state = shared_types::ServiceState::Running as u32;
                h.pid = 100 + h.service;
                h.last_cycle_id = i / 4;
                if mutated {
                    mutate_frame(&mut h, &mut rng);
                }
                judge.on_heartbeat(&h, now, |pid| pid < 200);
            }
            1 => {
                let mut kp: KeypointFrame = zeroed();
                kp.cycle_id = i / 4;
                kp.epoch = 8;
                kp.stamps.t_capture_ns = [now - 30 * MS; 2];
                kp.stamps.t_tracked_ns = now - 2 * MS;
                kp.object_count = 3;
                if mutated {
                    mutate_frame(&mut kp, &mut rng);
                }
                judge.on_keypoints(&kp, now);
            }
            2 => {
                let mut c: TargetCommand = zeroed();
                c.seq = i;
                c.epoch = 9;
                c.cycle_id = i / 4;
                c.stamps.t_capture_ns = [now - 40 * MS; 2];
                c.stamps.t_command_ns = now - MS;
                c.pose = pose_at(HOME);
                if mutated {
                    mutate_frame(&mut c, &mut rng);
                }
                judge.on_command(&c, now);
            }
            _ => {
                let mut s: RobotState = zeroed();
                s.seq = i;
                s.epoch = 10;
                s.t_ns = now - MS;
                s.ee_pose = pose_at(HOME);
                s.last_command_seq = i.saturating_sub(2);
                s.last_command_stamps.t_capture_ns = [now - 40 * MS; 2];
                s.last_command_stamps.t_bridge_ns = now - MS;
                if mutated {
                    mutate_frame(&mut s, &mut rng);
                }
                judge.on_robot_state(&s);
            }
        }
        if rng.below(4) == 0 {
            judge.evaluate(now);
            let v = judge.verdict();
            runs += (v.state == SafetyState::Run) as u64;
            if v.state == SafetyState::Stop && rng.below(64) == 0 {
                judge.operator_reset();
            }
        }
    }
    eprintln!("fuzz watchdog: {n} inputs, {runs} Run verdicts");
}

#[test]
fn the_tracker_builds_key_points_from_any_header_and_robot_state() {
    let file = skeleton();
    let cfg: pp_tracker::TrackerConfig = file.section("tracker").unwrap();
    let max_gap_ns = (cfg.robot_state_max_gap_ms * 1e6) as u64;
    let mut history = pp_tracker::history::RobotHistory::new();
    let mut frame: Box<StereoFrame> = shared_types::zeroed_box();
    let mut out: KeypointFrame = zeroed();
    let mut rng = XorShift(0x5eed_7ac6_0000_0004);
    let mut now = 1_000_000 * MS;
    let (mut built, n) = (0u64, iterations(CI_INPUTS));
    for i in 0..n {
        now += rng.below(10) as u64 * MS;
        let mut s: RobotState = zeroed();
        s.seq = i;
        s.t_ns = now;
        s.ee_pose = pose_at(HOME);
        s.gripper_width_m = 0.08;
        if rng.below(4) == 0 {
            mutate_frame(&mut s, &mut rng);
        }
        history.push(s);
        let mut h = frame.header;
        h.frame_seq = i;
        h.stamps.t_capture_ns = [now - 3 * MS; 2];
        if rng.below(2) == 0 {
            mutate_frame(&mut h, &mut rng);
        }
        frame.header = h;
        if let Some(r) = history.at(frame.header.stamps.t_capture_latest_ns(), max_gap_ns) {
            pp_tracker::build_keypoints(&frame, &r, &mut out);
            built += 1;
        }
    }
    eprintln!("fuzz tracker: {n} inputs, {built} KeypointFrames built");
    assert!(built > 0);
}

#[test]
fn the_policy_answers_any_keypoint_frame_with_an_action_or_a_fault() {
    use pp_policy::PolicyBackend;
    let model =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/bread_on_plate/bread_on_plate.onnx");
    let card: serde_json::Value =
        serde_json::from_slice(&std::fs::read(model.with_extension("card.json")).unwrap()).unwrap();
    let objects = card["object_points"].as_array().unwrap().len();
    let mut policy = pp_policy::onnx::OnnxPolicy::load(&pp_policy::onnx::OnnxPolicyConfig {
        model: model.clone(),
        object_points: objects as u32,
        task: None,
        threads: 1,
        execution_provider: Default::default(),
        reset_position_m: [0.45, 0.0, 0.30],
    })
    .unwrap_or_else(|e| panic!("{e:?}"));
    let mut rng = XorShift(0x5eed_9011_0000_0005);
    let mut action: ActionFrame = zeroed();
    let (mut acted, mut faults) = (0u64, 0u64);
    let n = iterations(CI_INPUTS / 10);
    for i in 0..n {
        let mut kp: KeypointFrame = zeroed();
        kp.cycle_id = i;
        kp.object_count = objects as u32;
        kp.tracking = shared_types::TrackingStatus::Ok as u32;
        for (k, p) in kp.robot_points_m.iter_mut().enumerate() {
            *p = [0.45 + k as f64 * 0.01, 0.0, 0.30];
        }
        for p in kp.object_points_m.iter_mut().take(objects) {
            *p = near(&mut rng, [0.5, 0.0, 0.05], 0.1);
        }
        if rng.below(4) != 0 {
            mutate_frame(&mut kp, &mut rng);
        }
        if rng.below(32) == 0 {
            policy.reset();
        }
        match pp_policy::act_on(&mut policy, &kp, &mut action) {
            Ok(()) => {
                acted += 1;
                assert!(
                    action.target_pose.is_finite(),
                    "input {i}: a non-finite target from {kp:?}"
                );
            }
            Err(_) => faults += 1,
        }
    }
    eprintln!("fuzz policy: {n} inputs, {acted} actions, {faults} faults");
    assert!(acted > 0 && faults > 0, "{acted} actions, {faults} faults");
}

#[test]
fn the_recorder_writes_any_frame_as_its_messages() {
    use pp_recorder::messages::*;
    let calibration = pp_geometry::calibration::Calibration::parse(
        Path::new("sim.json"),
        include_bytes!("../fuzz/corpus/calibration/sim.json"),
    )
    .unwrap();
    let clock = WallClock::now();
    let mut rng = XorShift(0x5eed_4ec0_0000_0006);
    let n = iterations(CI_INPUTS);
    let mut bytes = 0usize;
    for i in 0..n {
        let mut kp: KeypointFrame = zeroed();
        kp.cycle_id = i;
        kp.object_count = 3;
        mutate_frame(&mut kp, &mut rng);
        let mut a: ActionFrame = zeroed();
        a.cycle_id = i;
        mutate_frame(&mut a, &mut rng);
        let mut s: RobotState = zeroed();
        mutate_frame(&mut s, &mut rng);
        let mut c: TargetCommand = zeroed();
        mutate_frame(&mut c, &mut rng);
        let mut v: SafetyVerdict = zeroed();
        mutate_frame(&mut v, &mut rng);
        let mut h: Heartbeat = zeroed();
        mutate_frame(&mut h, &mut rng);
        let mut header: shared_types::StereoHeader = zeroed();
        mutate_frame(&mut header, &mut rng);
        bytes += encoded(&Cycle::of(&kp));
        bytes += encoded(&Action::of(&a));
        bytes += encoded(&Robot::of(&s));
        bytes += encoded(&Command::of(&c));
        bytes += encoded(&VerdictRecord::of(&v));
        bytes += encoded(&Beat::of(&h));
        bytes += encoded(&CameraFrame::of(&header));
        let _ = points_scene(&clock, &kp);
        let _ = chunk_scene(&clock, &a);
        let _ = hand_transform(&clock, &s);
        let _ = target_transform(&clock, &c);
        for view in 0..shared_types::method::VIEWS {
            let _ = points_on_view(&clock, &calibration, view, &kp);
            let _ = chunk_on_view(&clock, &calibration, view, &a);
        }
    }
    eprintln!("fuzz recorder: {n} inputs of seven frames, {bytes} bytes of JSON");
}

/// The length of a message as the recorder's file encodes it (JSON).
fn encoded<T: serde::Serialize>(m: &T) -> usize {
    serde_json::to_vec(m)
        .expect("a frame's message encodes")
        .len()
}
