//! The safety envelope: the controller never forwards a target that is non-finite, stale, out of
//! order, outside the workspace box or beyond the per-cycle step limits (DESIGN 5).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use pp_geometry::{GripperState, isometry_from_pose, pose_from_isometry};
use pp_runtime::epoch::PeerEpoch;
use shared_types::command_flags::*;
use shared_types::{ActionFrame, Pose, SafetyState};

#[derive(Debug, Clone, PartialEq)]
pub struct EnvelopeLimits {
    pub workspace_min_m: [f64; 3],
    pub workspace_max_m: [f64; 3],
    pub max_translation_step_m: f64,
    pub max_rotation_step_rad: f64,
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
                | GRIPPER_DEBOUNCED
                | GRIPPER_WAIT)
            != 0
    }
}

pub struct SafetyEnvelope {
    limits: EnvelopeLimits,
    last_target: Option<Isometry3<f64>>,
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
    pub fn new(limits: EnvelopeLimits) -> Self {
        SafetyEnvelope {
            limits,
            last_target: None,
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
    /// target or cycle of the last episode is a reference. A Stop stays (it needs a person).
    pub fn new_episode(&mut self) {
        self.last_target = None;
        self.last_gripper = 0;
        self.gripper_requests = 0;
        self.gripper_change_ns = None;
        self.last_cycle = None;
    }

    /// Starts in Stop: a Stop was latched before this process started.
    pub fn latched_stop(&mut self) {
        self.stopped = true;
    }

    /// The operator reset the latch (`pointpolicy reset`): the Stop ends. The step reference
    /// is the arm's pose again, as at start (the arm may have been moved by hand meanwhile).
    pub fn reset_stop(&mut self) {
        self.stopped = false;
        self.last_target = None;
        self.gripper_requests = 0;
        self.gripper_change_ns = None;
    }

    /// The gripper as the bridge reports it (its newest `RobotState`): what a gripper change
    /// waits for.
    pub fn observe_gripper(&mut self, width_m: f64, grasped: bool) {
        self.gripper_reading = Some((width_m, grasped));
    }

    /// Whether the gripper has done what it was last told: closed on something or shut, or
    /// open [`EnvelopeLimits::gripper_open_m`] wide.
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

    /// Judges `action` under the watchdog's `verdict`, with `measured` the robot's current pose
    /// (the step reference before the first accepted target). Allocation-free.
    pub fn decide(
        &mut self,
        action: &ActionFrame,
        verdict: SafetyState,
        measured: Option<&Isometry3<f64>>,
        now_ns: u64,
    ) -> Decision {
        if verdict == SafetyState::Stop {
            self.stopped = true;
        }
        // The step reference stays across a camera restart: the arm is where it was told to be.
        let camera_restarted = self.camera_epoch.restarted(action.stamps.cycle_epoch);
        if camera_restarted {
            self.last_cycle = None;
        }
        let reference = self.last_target.or_else(|| measured.copied());
        let reject = |flags: u32, this: &Self| Decision {
            pose: reference
                .map(|r| pose_from_isometry(&r))
                .unwrap_or_default(),
            gripper_close: this.last_gripper,
            flags: REJECTED | flags,
            camera_restarted,
        };
        // What is wrong with the action itself comes first, held or not: a policy sending
        // NaN while the arm is held must show as that, not as a held cycle that keeps time
        // (the watchdog would let it run again, and again).
        let finite = action.target_pose.is_finite()
            && action
                .target_pose
                .orientation_xyzw
                .iter()
                .map(|v| v * v)
                .sum::<f64>()
                > 1e-6;
        if !finite {
            return reject(REJECTED_NON_FINITE, self);
        }
        if self.last_cycle.is_some_and(|c| action.cycle_id <= c) {
            return reject(REJECTED_OUT_OF_ORDER, self);
        }
        let captured = action.stamps.t_capture_latest_ns();
        if captured == 0 || now_ns.saturating_sub(captured) > self.limits.stale_after_ns {
            return reject(REJECTED_STALE, self);
        }
        if self.stopped || verdict != SafetyState::Run {
            return reject(REJECTED_NOT_RUNNING, self);
        }
        let Some(reference) = reference else {
            // No measured pose yet: no step reference, so no safe way to move.
            return reject(REJECTED_NOT_RUNNING, self);
        };

        let mut flags = 0;
        let wanted = isometry_from_pose(&action.target_pose);
        let mut p = wanted.translation.vector;
        for i in 0..3 {
            let c = p[i].clamp(
                self.limits.workspace_min_m[i],
                self.limits.workspace_max_m[i],
            );
            if c != p[i] {
                flags |= CLAMPED_WORKSPACE;
                p[i] = c;
            }
        }
        let step = p - reference.translation.vector;
        if step.norm() > self.limits.max_translation_step_m {
            p = reference.translation.vector
                + step * (self.limits.max_translation_step_m / step.norm());
            flags |= CLAMPED_TRANSLATION_STEP;
        }
        let mut q = wanted.rotation;
        let angle = reference.rotation.angle_to(&q);
        if angle > self.limits.max_rotation_step_rad {
            let t = self.limits.max_rotation_step_rad / angle;
            q = reference
                .rotation
                .try_slerp(&q, t, 1e-9)
                .unwrap_or(reference.rotation);
            flags |= CLAMPED_ROTATION_STEP;
        }
        let target = Isometry3::from_parts(
            Translation3::from(Vector3::from(p)),
            UnitQuaternion::from(q),
        );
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
            reference
        } else {
            target
        };
        self.last_target = Some(target);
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
    use shared_types::CycleStamps;

    fn limits() -> EnvelopeLimits {
        EnvelopeLimits {
            workspace_min_m: [0.2, -0.4, 0.05],
            workspace_max_m: [0.8, 0.4, 0.7],
            max_translation_step_m: 0.05,
            max_rotation_step_rad: 0.3,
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
        let mut e = SafetyEnvelope::new(limits());
        let d = e.decide(
            &action(1, [0.46, 0.0, 0.35], NOW),
            SafetyState::Run,
            Some(&home()),
            NOW,
        );
        assert_eq!(d.flags, 0);
        assert!((d.pose.position_m[0] - 0.46).abs() < 1e-12);
    }

    #[test]
    fn a_new_episode_steps_from_where_the_robot_was_put_not_from_the_last_target() {
        let mut e = SafetyEnvelope::new(limits());
        // The last episode ended 30 cm away from home, gripper closed.
        let far = Pose {
            position_m: [0.70, 0.1, 0.10],
            orientation_xyzw: [1.0, 0.0, 0.0, 0.0],
        };
        for (c, p) in [(1, [0.72, 0.1, 0.12]), (2, [0.70, 0.1, 0.10])] {
            let mut a = action(c, p, NOW);
            a.gripper_close = 1;
            e.decide(&a, SafetyState::Run, Some(&isometry_from_pose(&far)), NOW);
        }
        e.new_episode();
        // Put back at home: a target just beside home is reached in one step, gripper open.
        let d = e.decide(
            &action(3, [0.46, 0.0, 0.35], NOW),
            SafetyState::Run,
            Some(&home()),
            NOW,
        );
        assert_eq!(d.flags, 0, "no step limit from the last episode's target");
        assert!((d.pose.position_m[0] - 0.46).abs() < 1e-12);
        assert_eq!(d.gripper_close, 0);
    }

    #[test]
    fn a_restarted_camera_counting_from_1_again_is_followed_not_rejected_as_out_of_order() {
        // Before, a restarted camera's cycles (1, 2, ...) were all out of order against the
        // dead one's 500 while the watchdog said Run: the arm never got a target again.
        let mut e = SafetyEnvelope::new(limits());
        let d = e.decide(
            &action(500, [0.46, 0.0, 0.35], NOW),
            SafetyState::Run,
            Some(&home()),
            NOW,
        );
        assert!(!d.rejected() && !d.camera_restarted);
        let same_camera = e.decide(
            &action(1, [0.47, 0.0, 0.35], NOW),
            SafetyState::Run,
            Some(&home()),
            NOW,
        );
        assert_eq!(same_camera.flags, REJECTED | REJECTED_OUT_OF_ORDER);
        let mut restarted = action(1, [0.47, 0.0, 0.35], NOW);
        restarted.stamps.cycle_epoch = 2;
        let d = e.decide(&restarted, SafetyState::Run, Some(&home()), NOW);
        assert!(d.camera_restarted);
        assert_eq!(d.flags, 0, "{d:?}");
        // The step reference stayed: 0.47 is one small step from the last target 0.46.
        assert!((d.pose.position_m[0] - 0.47).abs() < 1e-12);
        let mut next = action(2, [0.48, 0.0, 0.35], NOW);
        next.stamps.cycle_epoch = 2;
        let d = e.decide(&next, SafetyState::Run, Some(&home()), NOW);
        assert!(!d.rejected() && !d.camera_restarted);
    }

    #[test]
    fn a_50_cm_jump_is_clamped_to_the_step_limit() {
        let mut e = SafetyEnvelope::new(limits());
        let d = e.decide(
            &action(1, [0.45, 0.0, 0.85], NOW),
            SafetyState::Run,
            Some(&home()),
            NOW,
        );
        assert!(d.flags & CLAMPED_TRANSLATION_STEP != 0 && d.flags & CLAMPED_WORKSPACE != 0);
        assert!((d.pose.position_m[2] - 0.40).abs() < 1e-9, "{:?}", d.pose);
    }

    #[test]
    fn nan_stale_repeated_and_not_running_are_rejected_with_the_last_safe_target() {
        let mut e = SafetyEnvelope::new(limits());
        let ok = e.decide(
            &action(5, [0.47, 0.0, 0.35], NOW),
            SafetyState::Run,
            Some(&home()),
            NOW,
        );
        let nan = e.decide(
            &action(6, [f64::NAN, 0.0, 0.35], NOW),
            SafetyState::Run,
            Some(&home()),
            NOW,
        );
        assert_eq!(nan.flags, REJECTED | REJECTED_NON_FINITE);
        assert_eq!(nan.pose, ok.pose);
        let inf = e.decide(
            &action(6, [0.4, f64::INFINITY, 0.35], NOW),
            SafetyState::Run,
            Some(&home()),
            NOW,
        );
        assert!(inf.rejected());
        let repeated = e.decide(
            &action(5, [0.47, 0.0, 0.35], NOW),
            SafetyState::Run,
            Some(&home()),
            NOW,
        );
        assert_eq!(repeated.flags, REJECTED | REJECTED_OUT_OF_ORDER);
        let stale = e.decide(
            &action(7, [0.47, 0.0, 0.35], NOW - 500_000_000),
            SafetyState::Run,
            Some(&home()),
            NOW,
        );
        assert_eq!(stale.flags, REJECTED | REJECTED_STALE);
        let held = e.decide(
            &action(8, [0.47, 0.0, 0.35], NOW),
            SafetyState::Hold,
            Some(&home()),
            NOW,
        );
        assert_eq!(held.flags, REJECTED | REJECTED_NOT_RUNNING);
    }

    #[test]
    fn a_single_gripper_flip_is_held_back_two_in_a_row_go_through() {
        let mut e = SafetyEnvelope::new(limits());
        let mut a = action(1, [0.45, 0.0, 0.35], NOW);
        a.gripper_close = 1;
        let d = e.decide(&a, SafetyState::Run, Some(&home()), NOW);
        assert_eq!(
            (d.gripper_close, d.flags & GRIPPER_DEBOUNCED),
            (0, GRIPPER_DEBOUNCED)
        );
        let mut b = action(2, [0.45, 0.0, 0.35], NOW);
        b.gripper_close = 0;
        assert_eq!(
            e.decide(&b, SafetyState::Run, Some(&home()), NOW)
                .gripper_close,
            0
        );
        let mut c = action(3, [0.45, 0.0, 0.35], NOW);
        c.gripper_close = 1;
        e.decide(&c, SafetyState::Run, Some(&home()), NOW);
        c.cycle_id = 4;
        let d = e.decide(&c, SafetyState::Run, Some(&home()), NOW);
        assert_eq!((d.gripper_close, d.flags), (1, 0));
    }

    /// An envelope that waits for the gripper (1 s at most), gripper change after one action.
    fn waiting() -> SafetyEnvelope {
        SafetyEnvelope::new(EnvelopeLimits {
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
        let d = e.decide(
            &asking(1, 0.46, 0, NOW),
            SafetyState::Run,
            Some(&home()),
            NOW,
        );
        assert_eq!((d.flags, d.pose.position_m[0]), (0, 0.46));
        // Close: the arm stays at 0.46 while the fingers travel, whatever the policy asks.
        let ms = 1_000_000;
        for (c, x, width) in [(2, 0.47, 0.08), (3, 0.48, 0.065), (4, 0.49, 0.053)] {
            e.observe_gripper(width, false);
            let t = NOW + c * 100 * ms;
            let d = e.decide(&asking(c, x, 1, t), SafetyState::Run, Some(&home()), t);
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
        let d = e.decide(&asking(5, 0.47, 1, t), SafetyState::Run, Some(&home()), t);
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
            let d = e.decide(&asking(c, 0.40, 0, t), SafetyState::Run, Some(&home()), t);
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
    fn started_open(e: &mut SafetyEnvelope) {
        e.observe_gripper(0.08, false);
        e.decide(
            &asking(1, 0.46, 0, NOW),
            SafetyState::Run,
            Some(&home()),
            NOW,
        );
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
            None,
            NOW + 100 * ms,
        );
        assert_eq!(d.flags, GRIPPER_WAIT);
        let t = NOW + 1_200 * ms;
        let d = e.decide(&asking(3, 0.47, 1, t), SafetyState::Run, None, t);
        assert_eq!(d.flags, 0, "the wait ran out");
        assert!((d.pose.position_m[0] - 0.47).abs() < 1e-12);
        // Without a wait configured, nothing waits.
        let mut e = SafetyEnvelope::new(EnvelopeLimits {
            gripper_debounce_cycles: 1,
            ..limits()
        });
        started_open(&mut e);
        let d = e.decide(&asking(2, 0.47, 1, NOW), SafetyState::Run, None, NOW);
        assert_eq!((d.gripper_close, d.flags), (1, 0));
    }

    #[test]
    fn stop_latches() {
        let mut e = SafetyEnvelope::new(limits());
        e.decide(
            &action(1, [0.45, 0.0, 0.35], NOW),
            SafetyState::Stop,
            Some(&home()),
            NOW,
        );
        let d = e.decide(
            &action(2, [0.45, 0.0, 0.35], NOW),
            SafetyState::Run,
            Some(&home()),
            NOW,
        );
        assert!(e.stopped() && d.rejected());
    }
}
