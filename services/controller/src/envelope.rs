//! The controller's side of the safety envelope (DESIGN 5): every action becomes a target
//! clamped into the envelope by the safety kernel (`pp_safety`), whose admission the bridge
//! holds the same target to; and the controller's own rules: an action that is non-finite,
//! stale, from the future or out of order is rejected, a gripper change is debounced, and the
//! arm waits for the gripper.
//!
//! The step reference is the bridge's: the target it last accepted, as its `RobotState`
//! reports it (`target_pose`), or where the arm is when it has accepted none in this episode.
//! A command the bridge refused is never the base of the next step.

use nalgebra::Isometry3;
use pp_geometry::{GripperState, isometry_from_pose, pose_from_isometry};
use pp_runtime::epoch::{EpochSeen, PeerEpoch};
use pp_safety::{EnvelopeLimits, Reference, Violation, age_ns, is_valid_pose};
use shared_types::command_flags::*;
use shared_types::{ActionFrame, Pose, RobotState, SafetyState};

#[derive(Debug, Clone, PartialEq)]
pub struct ControllerLimits {
    /// The `[envelope]` section's limits, which the bridge holds its commands to as well.
    pub envelope: EnvelopeLimits,
    /// An action whose capture is older than this when it arrives is stale.
    pub stale_after_ns: u64,
    /// A gripper change goes out only once this many consecutive actions ask for it, so one
    /// noisy prediction does not open a grasp.
    pub gripper_debounce_cycles: u32,
    /// After a gripper change the arm holds its target until the gripper is there (closed on
    /// something or shut; open this wide), or this long at most (0: no wait).
    pub gripper_wait_max_ns: u64,
    /// An opening gripper is open from this width, metres.
    pub gripper_open_m: f64,
}

/// What the envelope made of one action.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    pub pose: Pose,
    pub gripper_close: u32,
    /// [`shared_types::command_flags`] bits.
    pub flags: u32,
    /// The action came from a restarted camera (a new cycle epoch): the order of its cycles
    /// started afresh.
    pub camera_restarted: bool,
}

impl Decision {
    pub fn rejected(&self) -> bool {
        self.flags & REJECTED != 0
    }

    /// Altered on its way: clamped into the envelope, a gripper change held back, or the arm
    /// held while the gripper moves.
    pub fn clamped(&self) -> bool {
        self.flags
            & (CLAMPED_WORKSPACE
                | CLAMPED_TRANSLATION_STEP
                | CLAMPED_ROTATION_STEP
                | CLAMPED_NEAR_ARM
                | GRIPPER_DEBOUNCED
                | GRIPPER_WAIT)
            != 0
    }
}

/// The step reference of an action of `episode`, from the bridge's newest state.
pub fn reference_of(robot: &RobotState, episode: u64) -> Option<(Reference, Isometry3<f64>)> {
    if !is_valid_pose(&robot.ee_pose) {
        return None;
    }
    let arm = isometry_from_pose(&robot.ee_pose);
    let target = robot.has_target != 0
        && robot.last_command_stamps.episode == episode
        && is_valid_pose(&robot.target_pose);
    let reference = if target {
        Reference::Target(isometry_from_pose(&robot.target_pose))
    } else {
        Reference::Arm(arm)
    };
    Some((reference, arm))
}

pub struct SafetyEnvelope {
    limits: ControllerLimits,
    last_gripper: u32,
    /// Consecutive accepted actions asking for the other gripper state.
    gripper_requests: u32,
    /// When the last gripper change went out, while the arm waits for the gripper.
    gripper_change_ns: Option<u64>,
    /// The gripper as the bridge last reported it: width (m) and grasp.
    gripper_reading: Option<(f64, bool)>,
    last_cycle: Option<u64>,
    /// A restarted camera numbers its cycles from 1 again: cycles are ordered within an epoch.
    camera_epoch: PeerEpoch,
    stopped: bool,
}

impl SafetyEnvelope {
    pub fn new(limits: ControllerLimits) -> Self {
        SafetyEnvelope {
            limits,
            last_gripper: 0,
            gripper_requests: 0,
            gripper_change_ns: None,
            gripper_reading: None,
            last_cycle: None,
            camera_epoch: PeerEpoch::default(),
            stopped: false,
        }
    }

    /// A new episode: the robot starts again from where it is put, with the gripper open; no
    /// cycle of the last episode is a reference. A Stop stays (it needs a person).
    pub fn new_episode(&mut self) {
        self.last_gripper = 0;
        self.gripper_requests = 0;
        self.gripper_change_ns = None;
        self.last_cycle = None;
    }

    /// Starts in Stop: a Stop was latched before this process started.
    pub fn latched_stop(&mut self) {
        self.stopped = true;
    }

    /// The operator reset the latch (`pointpolicy reset`): the Stop ends. The bridge's
    /// reset drops its target, so the step reference is the arm's pose again.
    pub fn reset_stop(&mut self) {
        self.stopped = false;
        self.gripper_requests = 0;
        self.gripper_change_ns = None;
    }

    /// The gripper as the bridge reports it (its newest `RobotState`): what a gripper change
    /// waits for.
    pub fn observe_gripper(&mut self, width_m: f64, grasped: bool) {
        self.gripper_reading = Some((width_m, grasped));
    }

    /// Whether the gripper has done what it was last told: closed on something or shut, or
    /// open [`ControllerLimits::gripper_open_m`] wide.
    fn gripper_there(&self) -> bool {
        let Some((width_m, grasped)) = self.gripper_reading else {
            return false;
        };
        let closed = GripperState::of_robot(width_m, grasped) == GripperState::Closed;
        if self.last_gripper == 1 {
            closed
        } else {
            !grasped && width_m >= self.limits.gripper_open_m
        }
    }

    /// True once a Stop verdict was seen: nothing is accepted until the operator resets it.
    pub fn stopped(&self) -> bool {
        self.stopped
    }

    /// `action` rejected for `flags` (REJECTED_* bits): the pose repeats the step reference
    /// (the bridge's target, or where the arm is), the gripper its last command.
    pub fn rejection(
        &self,
        action: &ActionFrame,
        robot: Option<&RobotState>,
        flags: u32,
    ) -> Decision {
        let reference = robot.and_then(|r| reference_of(r, action.stamps.episode));
        Decision {
            pose: reference
                .map(|(r, _)| pose_from_isometry(r.pose()))
                .unwrap_or_default(),
            gripper_close: self.last_gripper,
            flags: REJECTED | flags,
            camera_restarted: false,
        }
    }

    /// Judges `action` under the watchdog's `verdict` (as it stands now: a Run that stopped
    /// coming is a Hold), with `robot` the bridge's newest state (the step reference and the
    /// arm's pose). Allocation-free.
    pub fn decide(
        &mut self,
        action: &ActionFrame,
        verdict: SafetyState,
        robot: Option<&RobotState>,
        now_ns: u64,
    ) -> Decision {
        if verdict == SafetyState::Stop {
            self.stopped = true;
        }
        let reference = robot.and_then(|r| reference_of(r, action.stamps.episode));
        let reject = |flags: u32, this: &Self, camera_restarted: bool| Decision {
            camera_restarted,
            ..this.rejection(action, robot, flags)
        };
        // A dead camera's cycle (an epoch older than the newest seen) is not of now.
        let camera_restarted = match self.camera_epoch.see(action.stamps.cycle_epoch, now_ns) {
            EpochSeen::Older | EpochSeen::Future => {
                return reject(REJECTED_OUT_OF_ORDER, self, false);
            }
            EpochSeen::Restarted => {
                self.last_cycle = None;
                true
            }
            EpochSeen::Same => false,
        };
        // What is wrong with the action itself comes first, held or not: a policy sending
        // NaN while the arm is held must show as that, not as a held cycle that keeps time
        // (the watchdog would let it run again, and again).
        if !is_valid_pose(&action.target_pose) {
            return reject(REJECTED_NON_FINITE, self, camera_restarted);
        }
        if self.last_cycle.is_some_and(|c| action.cycle_id <= c) {
            return reject(REJECTED_OUT_OF_ORDER, self, camera_restarted);
        }
        // Never stamped, or stamped later than now: no age to believe.
        match age_ns(action.stamps.t_capture_latest_ns(), now_ns) {
            Some(age) if age <= self.limits.stale_after_ns => {}
            _ => return reject(REJECTED_STALE, self, camera_restarted),
        }
        if self.stopped || verdict != SafetyState::Run {
            return reject(REJECTED_NOT_RUNNING, self, camera_restarted);
        }
        let Some((reference, arm)) = reference else {
            // No robot state yet: no step reference, so no safe way to move.
            return reject(REJECTED_NOT_RUNNING, self, camera_restarted);
        };

        let wanted = isometry_from_pose(&action.target_pose);
        let clamped = match self.limits.envelope.clamp(&wanted, &reference, &arm) {
            Ok(c) => c,
            Err(Violation::NonFinite) => {
                return reject(REJECTED_NON_FINITE, self, camera_restarted);
            }
            Err(_) => return reject(REJECTED_OUTSIDE, self, camera_restarted),
        };
        let mut flags = clamped.flags;
        let wanted = action.gripper_close.min(1);
        if wanted == self.last_gripper {
            self.gripper_requests = 0;
        } else {
            self.gripper_requests += 1;
            if self.gripper_requests >= self.limits.gripper_debounce_cycles.max(1) {
                self.last_gripper = wanted;
                self.gripper_requests = 0;
                self.gripper_change_ns = Some(now_ns);
            } else {
                flags |= GRIPPER_DEBOUNCED;
            }
        }
        // A gripper at work is a blocking action, as the demonstrator's hand is: it stands
        // still while it closes and lets go, and only then moves on. Followed at once, the
        // predicted motion dragged a bottle still between the opening fingers off the table.
        let waiting = self.gripper_change_ns.is_some_and(|since| {
            now_ns.saturating_sub(since) < self.limits.gripper_wait_max_ns && !self.gripper_there()
        });
        if !waiting {
            self.gripper_change_ns = None;
        }
        let target = if waiting {
            flags |= GRIPPER_WAIT;
            // The reference: the target the bridge accepted, or where the arm is, if that is
            // still inside the envelope (the arm has not fallen behind it).
            if self
                .limits
                .envelope
                .admit(reference.pose(), &reference, &arm)
                .is_err()
            {
                return reject(REJECTED_OUTSIDE, self, camera_restarted);
            }
            *reference.pose()
        } else {
            clamped.target
        };
        self.last_cycle = Some(action.cycle_id);
        Decision {
            pose: pose_from_isometry(&target),
            gripper_close: self.last_gripper,
            flags,
            camera_restarted,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::{CycleStamps, RobotMode};

    /// The envelope with an ideal bridge and arm beside it: a decision not rejected becomes
    /// the bridge's target, and the arm is there at once.
    struct Cell {
        envelope: SafetyEnvelope,
        robot: RobotState,
    }

    impl Cell {
        fn new(limits: ControllerLimits) -> Cell {
            let mut robot: RobotState = shared_types::zeroed();
            robot.ee_pose = pose_from_isometry(&home());
            robot.target_pose = robot.ee_pose;
            robot.mode = RobotMode::Holding as u32;
            Cell {
                envelope: SafetyEnvelope::new(limits),
                robot,
            }
        }

        fn decide(&mut self, a: &ActionFrame, verdict: SafetyState, now: u64) -> Decision {
            let d = self.envelope.decide(a, verdict, Some(&self.robot), now);
            if !d.rejected() {
                self.robot.target_pose = d.pose;
                self.robot.has_target = 1;
                self.robot.last_command_stamps.episode = a.stamps.episode;
                self.robot.ee_pose = d.pose;
            }
            d
        }

        /// The arm put at `pose` by hand (a new episode's start).
        fn put_at(&mut self, pose: &Isometry3<f64>) {
            self.robot.ee_pose = pose_from_isometry(pose);
        }
    }

    impl std::ops::Deref for Cell {
        type Target = SafetyEnvelope;
        fn deref(&self) -> &SafetyEnvelope {
            &self.envelope
        }
    }

    impl std::ops::DerefMut for Cell {
        fn deref_mut(&mut self) -> &mut SafetyEnvelope {
            &mut self.envelope
        }
    }

    fn limits() -> ControllerLimits {
        ControllerLimits {
            envelope: EnvelopeLimits {
                workspace_min_m: [0.2, -0.4, 0.05],
                workspace_max_m: [0.8, 0.4, 0.7],
                max_translation_step_m: 0.05,
                max_rotation_step_rad: 0.3,
                max_from_arm_m: 0.15,
                max_turn_from_arm_rad: 0.6,
            },
            stale_after_ns: 200_000_000,
            gripper_debounce_cycles: 2,
            gripper_wait_max_ns: 0,
            gripper_open_m: 0.07,
        }
    }

    fn action(cycle: u64, p: [f64; 3], t_capture: u64) -> ActionFrame {
        ActionFrame {
            cycle_id: cycle,
            epoch: 1,
            stamps: CycleStamps {
                t_capture_ns: [t_capture; 2],
                cycle_epoch: 1,
                ..Default::default()
            },
            target_pose: Pose {
                position_m: p,
                orientation_xyzw: [1.0, 0.0, 0.0, 0.0],
            },
            gripper_close: 0,
            _reserved: 0,
            chunk_robot_points_m: [[[0.0; 3]; 9]; 20],
            chunk_gripper: [0.0; 20],
        }
    }

    fn home() -> Isometry3<f64> {
        isometry_from_pose(&Pose {
            position_m: [0.45, 0.0, 0.35],
            orientation_xyzw: [1.0, 0.0, 0.0, 0.0],
        })
    }

    const NOW: u64 = 10_000_000_000;

    #[test]
    fn small_steps_pass_unchanged() {
        let mut e = Cell::new(limits());
        let d = e.decide(&action(1, [0.46, 0.0, 0.35], NOW), SafetyState::Run, NOW);
        assert_eq!(d.flags, 0);
        assert!((d.pose.position_m[0] - 0.46).abs() < 1e-12);
    }

    #[test]
    fn a_new_episode_steps_from_where_the_robot_was_put_not_from_the_last_target() {
        let mut e = Cell::new(limits());
        // The last episode ended 30 cm away from home, gripper closed.
        let far = Pose {
            position_m: [0.70, 0.1, 0.10],
            orientation_xyzw: [1.0, 0.0, 0.0, 0.0],
        };
        e.put_at(&isometry_from_pose(&far));
        for (c, p) in [(1, [0.72, 0.1, 0.12]), (2, [0.70, 0.1, 0.10])] {
            let mut a = action(c, p, NOW);
            a.gripper_close = 1;
            assert!(!e.decide(&a, SafetyState::Run, NOW).rejected());
        }
        e.new_episode();
        // Put back at home: a target just beside home is reached in one step, gripper open,
        // though the bridge's last target is the last episode's.
        e.put_at(&home());
        let mut a = action(3, [0.46, 0.0, 0.35], NOW);
        a.stamps.episode = 1;
        let d = e.decide(&a, SafetyState::Run, NOW);
        assert_eq!(d.flags, 0, "no step limit from the last episode's target");
        assert!((d.pose.position_m[0] - 0.46).abs() < 1e-12);
        assert_eq!(d.gripper_close, 0);
    }

    #[test]
    fn a_restarted_camera_counting_from_1_again_is_followed_not_rejected_as_out_of_order() {
        // Before, a restarted camera's cycles (1, 2, ...) were all out of order against the
        // dead one's 500 while the watchdog said Run: the arm never got a target again.
        let mut e = Cell::new(limits());
        let d = e.decide(&action(500, [0.46, 0.0, 0.35], NOW), SafetyState::Run, NOW);
        assert!(!d.rejected() && !d.camera_restarted);
        let same_camera = e.decide(&action(1, [0.47, 0.0, 0.35], NOW), SafetyState::Run, NOW);
        assert_eq!(same_camera.flags, REJECTED | REJECTED_OUT_OF_ORDER);
        let mut restarted = action(1, [0.47, 0.0, 0.35], NOW);
        restarted.stamps.cycle_epoch = 2;
        let d = e.decide(&restarted, SafetyState::Run, NOW);
        assert!(d.camera_restarted);
        assert_eq!(d.flags, 0, "{d:?}");
        // The step reference stayed: 0.47 is one small step from the last target 0.46.
        assert!((d.pose.position_m[0] - 0.47).abs() < 1e-12);
        let mut next = action(2, [0.48, 0.0, 0.35], NOW);
        next.stamps.cycle_epoch = 2;
        let d = e.decide(&next, SafetyState::Run, NOW);
        assert!(!d.rejected() && !d.camera_restarted);
    }

    #[test]
    fn the_step_is_measured_from_the_bridges_target_not_from_a_command_it_refused() {
        let mut e = Cell::new(limits());
        let d = e.decide(&action(1, [0.49, 0.0, 0.35], NOW), SafetyState::Run, NOW);
        assert_eq!(d.flags, 0);
        // The bridge refuses the next one (its own checks, its dead-man timer): the cell's
        // bridge does not take it.
        let robot = e.robot;
        let refused = e.envelope.decide(
            &action(2, [0.70, 0.0, 0.35], NOW),
            SafetyState::Run,
            Some(&robot),
            NOW,
        );
        assert!((refused.pose.position_m[0] - 0.54).abs() < 1e-9);
        // The next step is from 0.49, where the bridge's target is, not from 0.54: the
        // controller's targets cannot drift from what the bridge admits.
        let d = e.decide(&action(3, [0.70, 0.0, 0.35], NOW), SafetyState::Run, NOW);
        assert!((d.pose.position_m[0] - 0.54).abs() < 1e-9, "{:?}", d.pose);
    }

    #[test]
    fn a_50_cm_jump_is_clamped_to_the_step_limit() {
        let mut e = Cell::new(limits());
        let d = e.decide(&action(1, [0.45, 0.0, 0.85], NOW), SafetyState::Run, NOW);
        assert_eq!(d.flags, CLAMPED_TRANSLATION_STEP | CLAMPED_WORKSPACE);
        // From where the arm is: the step less what the arm may move before the bridge reads
        // it (the bridge admits up to the step from its own, later reading).
        let first = 0.35 + 0.05 - pp_safety::envelope::ARM_READ_SLACK_M;
        assert!((d.pose.position_m[2] - first).abs() < 1e-9, "{:?}", d.pose);
        // Step by step up to the box's top (0.7), and no further.
        let mut z = first;
        for c in 2..12 {
            let d = e.decide(&action(c, [0.45, 0.0, 0.85], NOW), SafetyState::Run, NOW);
            assert!(d.pose.position_m[2] <= 0.7 + 1e-12, "{:?}", d.pose);
            z = d.pose.position_m[2];
            assert!(d.flags & CLAMPED_WORKSPACE != 0, "asked outside the box");
        }
        assert_eq!(z, 0.7);
    }

    #[test]
    fn nan_stale_repeated_and_not_running_are_rejected_with_the_last_safe_target() {
        let mut e = Cell::new(limits());
        let ok = e.decide(&action(5, [0.47, 0.0, 0.35], NOW), SafetyState::Run, NOW);
        let nan = e.decide(
            &action(6, [f64::NAN, 0.0, 0.35], NOW),
            SafetyState::Run,
            NOW,
        );
        assert_eq!(nan.flags, REJECTED | REJECTED_NON_FINITE);
        assert_eq!(nan.pose, ok.pose);
        let inf = e.decide(
            &action(6, [0.4, f64::INFINITY, 0.35], NOW),
            SafetyState::Run,
            NOW,
        );
        assert!(inf.rejected());
        let repeated = e.decide(&action(5, [0.47, 0.0, 0.35], NOW), SafetyState::Run, NOW);
        assert_eq!(repeated.flags, REJECTED | REJECTED_OUT_OF_ORDER);
        let stale = e.decide(
            &action(7, [0.47, 0.0, 0.35], NOW - 500_000_000),
            SafetyState::Run,
            NOW,
        );
        assert_eq!(stale.flags, REJECTED | REJECTED_STALE);
        let held = e.decide(&action(8, [0.47, 0.0, 0.35], NOW), SafetyState::Hold, NOW);
        assert_eq!(held.flags, REJECTED | REJECTED_NOT_RUNNING);
    }

    #[test]
    fn a_single_gripper_flip_is_held_back_two_in_a_row_go_through() {
        let mut e = Cell::new(limits());
        let mut a = action(1, [0.45, 0.0, 0.35], NOW);
        a.gripper_close = 1;
        let d = e.decide(&a, SafetyState::Run, NOW);
        assert_eq!(
            (d.gripper_close, d.flags & GRIPPER_DEBOUNCED),
            (0, GRIPPER_DEBOUNCED)
        );
        let mut b = action(2, [0.45, 0.0, 0.35], NOW);
        b.gripper_close = 0;
        assert_eq!(e.decide(&b, SafetyState::Run, NOW).gripper_close, 0);
        let mut c = action(3, [0.45, 0.0, 0.35], NOW);
        c.gripper_close = 1;
        e.decide(&c, SafetyState::Run, NOW);
        c.cycle_id = 4;
        let d = e.decide(&c, SafetyState::Run, NOW);
        assert_eq!((d.gripper_close, d.flags), (1, 0));
    }

    /// An envelope that waits for the gripper (1 s at most), gripper change after one action.
    fn waiting() -> Cell {
        Cell::new(ControllerLimits {
            gripper_debounce_cycles: 1,
            gripper_wait_max_ns: 1_000_000_000,
            ..limits()
        })
    }

    fn asking(cycle: u64, x: f64, close: u32, t: u64) -> ActionFrame {
        let mut a = action(cycle, [x, 0.0, 0.35], t);
        a.gripper_close = close;
        a
    }

    #[test]
    fn the_arm_holds_while_the_gripper_closes_and_moves_once_it_holds() {
        let mut e = waiting();
        e.observe_gripper(0.08, false);
        let d = e.decide(&asking(1, 0.46, 0, NOW), SafetyState::Run, NOW);
        assert_eq!((d.flags, d.pose.position_m[0]), (0, 0.46));
        // Close: the arm stays at 0.46 while the fingers travel, whatever the policy asks.
        let ms = 1_000_000;
        for (c, x, width) in [(2, 0.47, 0.08), (3, 0.48, 0.065), (4, 0.49, 0.053)] {
            e.observe_gripper(width, false);
            let t = NOW + c * 100 * ms;
            let d = e.decide(&asking(c, x, 1, t), SafetyState::Run, t);
            assert_eq!(d.gripper_close, 1);
            assert_eq!(d.flags, GRIPPER_WAIT, "cycle {c}");
            assert!(d.clamped());
            assert!(
                (d.pose.position_m[0] - 0.46).abs() < 1e-12,
                "cycle {c}: held"
            );
        }
        // Closed on the 5 cm bottle: the arm goes on.
        e.observe_gripper(0.052, true);
        let t = NOW + 500 * ms;
        let d = e.decide(&asking(5, 0.47, 1, t), SafetyState::Run, t);
        assert_eq!(d.flags, 0);
        assert!((d.pose.position_m[0] - 0.47).abs() < 1e-12);
        // Open: held until the fingers are 7 cm apart (not while they still hold the bottle).
        for (c, width, grasped, held) in [
            (6, 0.052, true, true),
            (7, 0.060, false, true),
            (8, 0.075, false, false),
        ] {
            e.observe_gripper(width, grasped);
            let t = NOW + c * 100 * ms;
            let d = e.decide(&asking(c, 0.40, 0, t), SafetyState::Run, t);
            assert_eq!(d.gripper_close, 0);
            assert_eq!(d.flags & GRIPPER_WAIT != 0, held, "cycle {c}");
            if held {
                assert!(
                    (d.pose.position_m[0] - 0.47).abs() < 1e-12,
                    "cycle {c}: held"
                );
            } else {
                assert!(
                    (d.pose.position_m[0] - 0.42).abs() < 1e-9,
                    "one 5 cm step on"
                );
            }
        }
    }

    /// A first target beside home with the gripper open, as the bridge reports it.
    fn started_open(e: &mut Cell) {
        e.observe_gripper(0.08, false);
        e.decide(&asking(1, 0.46, 0, NOW), SafetyState::Run, NOW);
    }

    #[test]
    fn a_gripper_that_never_gets_there_holds_the_arm_only_until_the_wait_runs_out() {
        let mut e = waiting();
        started_open(&mut e);
        let ms = 1_000_000;
        // The fingers are blocked at 6 cm, grasping nothing.
        e.observe_gripper(0.06, false);
        let d = e.decide(
            &asking(2, 0.47, 1, NOW + 100 * ms),
            SafetyState::Run,
            NOW + 100 * ms,
        );
        assert_eq!(d.flags, GRIPPER_WAIT);
        let t = NOW + 1_200 * ms;
        let d = e.decide(&asking(3, 0.47, 1, t), SafetyState::Run, t);
        assert_eq!(d.flags, 0, "the wait ran out");
        assert!((d.pose.position_m[0] - 0.47).abs() < 1e-12);
        // Without a wait configured, nothing waits.
        let mut e = Cell::new(ControllerLimits {
            gripper_debounce_cycles: 1,
            ..limits()
        });
        started_open(&mut e);
        let d = e.decide(&asking(2, 0.47, 1, NOW), SafetyState::Run, NOW);
        assert_eq!((d.gripper_close, d.flags), (1, 0));
    }

    #[test]
    fn stop_latches() {
        let mut e = Cell::new(limits());
        e.decide(&action(1, [0.45, 0.0, 0.35], NOW), SafetyState::Stop, NOW);
        let d = e.decide(&action(2, [0.45, 0.0, 0.35], NOW), SafetyState::Run, NOW);
        assert!(e.stopped() && d.rejected());
    }
}
