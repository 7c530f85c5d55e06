//! The bridge's decisions, apart from any device: which target the arm follows, when it holds,
//! when it stops. Allocation-free.
//!
//! The bridge trusts nothing it receives. Besides the watchdog's verdict and the controller's
//! own flags, it admits every command through the safety kernel's envelope (`pp_safety`, the
//! same predicates the controller clamps with), measured from the last target it *accepted*
//! and from where the arm is; it refuses commands stamped in the future, older than their
//! limit or past their cycle's deadline, and commands of a dead controller (an older epoch).
//! A Run verdict lets targets through only for a few verdict periods after it arrives.

use nalgebra::Isometry3;
use pp_geometry::isometry_from_pose;
use pp_runtime::epoch::{EpochSeen, PeerEpoch};
use pp_safety::{
    EnvelopeLimits, Reference, VerdictTaken, VerdictWindow, Violation, age_ns, is_from_the_future,
    is_valid_pose,
};
use shared_types::{CycleStamps, Epoch, SafetyState, TargetCommand, command_flags};

use crate::Motion;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldCause {
    /// Not yet any valid command.
    NoTarget,
    Verdict,
    /// No valid command within the dead-man time.
    DeadMan,
    /// The last verdict was Run, and no verdict came within its validity.
    RunExpired,
}

/// Why a command did not become the arm's target.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// The controller rejected it itself (its flags say why).
    RejectedUpstream,
    NonFinite,
    /// Sent longer ago than `max_command_age`, or never stamped.
    Old,
    /// Stamped (sent or captured) later than now.
    Future,
    /// Its cycle's deadline (capture + the deployment's cycle deadline) has passed.
    PastDeadline,
    /// From a controller process older than the newest seen.
    OlderEpoch,
    /// Not newer than the last accepted command of its controller.
    OutOfOrder,
    /// Outside the workspace box (the controller clamps into it: a command outside did not
    /// come through the envelope).
    Workspace,
    /// Further from the last accepted target (or from where the arm is) than a step.
    Step,
    /// Further from where the arm is than the envelope allows.
    FarFromArm,
    /// No state of the arm yet: nothing to measure a step from.
    NoArmState,
    /// Stopped, or the verdict is not Run.
    NotRunning,
    /// Without the controller's MAC: written by another process.
    Unauthenticated,
}

impl From<Violation> for Refusal {
    fn from(v: Violation) -> Self {
        match v {
            Violation::NonFinite => Refusal::NonFinite,
            Violation::Workspace => Refusal::Workspace,
            Violation::Step => Refusal::Step,
            Violation::FarFromArm => Refusal::FarFromArm,
        }
    }
}

/// A Stop the bridge must latch: the verdict says Stop, or the watchdog came back without
/// having said it was stopping.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopCause {
    Verdict,
    WatchdogRestarted,
}

/// What the bridge holds against every command and verdict.
#[derive(Debug, Clone)]
pub struct BridgeLimits {
    /// No valid command for this long: hold.
    pub deadman_ns: u64,
    /// A command the controller sent longer ago than this is refused and does not feed the
    /// dead-man timer.
    pub max_command_age_ns: u64,
    /// The deployment's cycle deadline: a command whose capture is older is refused.
    pub cycle_deadline_ns: u64,
    /// A Run verdict the watchdog sent longer ago than this is not taken (a Hold or a Stop is,
    /// whatever its age).
    pub max_verdict_age_ns: u64,
    /// How long a Run verdict lets targets through after it arrives (`[envelope] run_valid_ms`).
    pub run_valid_ns: u64,
    /// The `[envelope]` section's limits, the controller's too.
    pub envelope: EnvelopeLimits,
}

/// The target the arm follows: the last command accepted.
#[derive(Debug, Clone, Copy)]
struct Accepted {
    pose: Isometry3<f64>,
    gripper_close: bool,
    episode: u64,
}

pub struct Bridge {
    limits: BridgeLimits,
    target: Option<Accepted>,
    verdicts: VerdictWindow,
    last_command_ns: u64,
    stopped: bool,
    /// The Stop is one latched before this process took the arm: it holds the arm where it
    /// is, in control (so that the operator can reset it), rather than ending control.
    inherited: bool,
    /// The controller's epoch: a restarted controller counts its commands from 1 again.
    controller: PeerEpoch,
    measured: Option<Isometry3<f64>>,
    /// Commands accepted by this process: what the arm follows is numbered by it, so a
    /// restarted controller's numbers do not look old to the backend.
    accepted: u64,
    pub last_command_seq: u64,
    pub last_command_stamps: CycleStamps,
    /// Restarted peers (controller, watchdog) re-synchronised to.
    pub resyncs: u64,
    /// The robot's first error ([`shared_types::robot_errors`] bits, 0: none): it ends motion
    /// for good, until the bridge is restarted (the arm's error recovery).
    robot_fault: u32,
}

impl Bridge {
    pub fn new(limits: BridgeLimits) -> Self {
        Bridge {
            verdicts: VerdictWindow::new(limits.run_valid_ns, limits.max_verdict_age_ns),
            limits,
            target: None,
            last_command_ns: 0,
            stopped: false,
            inherited: false,
            controller: PeerEpoch::default(),
            measured: None,
            accepted: 0,
            last_command_seq: 0,
            last_command_stamps: CycleStamps::default(),
            resyncs: 0,
            robot_fault: 0,
        }
    }

    /// The robot reported `error_flags`: the first error stops motion until the bridge is
    /// restarted. Returns whether this was that first one (to report and latch it at once).
    pub fn on_robot_errors(&mut self, error_flags: u64) -> bool {
        if error_flags == 0 || self.robot_fault != 0 {
            return false;
        }
        self.robot_fault = error_flags as u32;
        self.stop_now();
        true
    }

    /// The robot's first error's bits (0: none).
    pub fn robot_fault(&self) -> u32 {
        self.robot_fault
    }

    /// What the bridge's heartbeat says: Faulted after a robot error, Degraded while stopped,
    /// else Running.
    pub fn service_state(&self) -> shared_types::ServiceState {
        use shared_types::ServiceState;
        if self.robot_fault != 0 {
            ServiceState::Faulted
        } else if self.stopped {
            ServiceState::Degraded
        } else {
            ServiceState::Running
        }
    }

    /// A verdict (number `seq`) the watchdog (`epoch`) sent at `sent_ns`; `stopping`: its
    /// last, at a clean shutdown. Returns what became of it, and the Stop to latch if it
    /// starts one. Its MAC is the caller's to check first.
    pub fn on_verdict(
        &mut self,
        state: SafetyState,
        seq: u64,
        sent_ns: u64,
        epoch: Epoch,
        stopping: bool,
        now_ns: u64,
    ) -> (VerdictTaken, Option<StopCause>) {
        let taken = self
            .verdicts
            .on_verdict(state, seq, sent_ns, epoch, stopping, now_ns);
        let cause = match taken {
            VerdictTaken::Refused(_) => None,
            VerdictTaken::Restarted {
                said_stopping: false,
            } => Some(StopCause::WatchdogRestarted),
            _ if state == SafetyState::Stop && !self.stopped => Some(StopCause::Verdict),
            _ => None,
        };
        if matches!(taken, VerdictTaken::Restarted { .. }) {
            self.resyncs += 1;
        }
        if cause.is_some() {
            self.stop_now();
        }
        (taken, cause)
    }

    /// Verdicts refused (from the future, old Runs, dead watchdogs).
    pub fn refused_verdicts(&self) -> u64 {
        self.verdicts.refused()
    }

    /// Where the arm is now (each state step): a target must stay near it, and it is the step
    /// reference where no target was accepted.
    pub fn on_measured(&mut self, ee: Isometry3<f64>) {
        self.measured = Some(ee);
    }

    /// A command is taken only under a fresh Run, when the controller did not reject it, its
    /// pose is valid, it is inside the envelope (from the last accepted target and near the
    /// arm), and it is of now (sent within `max_command_age`, its cycle's deadline not
    /// passed, no stamp from the future); a command of the live controller that is merely held
    /// (not running, out of order) also feeds the dead-man timer.
    pub fn on_command(&mut self, cmd: &TargetCommand, now_ns: u64) -> Result<(), Refusal> {
        match self.controller.see(cmd.epoch, now_ns) {
            EpochSeen::Older => return Err(Refusal::OlderEpoch),
            EpochSeen::Future => return Err(Refusal::Future),
            EpochSeen::Restarted => {
                // A restarted controller: its numbers start again.
                self.resyncs += 1;
                self.last_command_seq = 0;
            }
            EpochSeen::Same => {}
        }
        let refusal = self.check(cmd, now_ns);
        if let Err(r) = refusal
            && r != Refusal::NotRunning
            && r != Refusal::OutOfOrder
        {
            return Err(r);
        }
        self.last_command_ns = now_ns;
        refusal?;
        self.target = Some(Accepted {
            pose: isometry_from_pose(&cmd.pose),
            gripper_close: cmd.gripper_close != 0,
            episode: cmd.stamps.episode,
        });
        self.accepted += 1;
        self.last_command_seq = cmd.seq;
        self.last_command_stamps = cmd.stamps;
        self.last_command_stamps.t_bridge_ns = now_ns;
        Ok(())
    }

    fn check(&self, cmd: &TargetCommand, now_ns: u64) -> Result<(), Refusal> {
        if cmd.flags & command_flags::REJECTED != 0 {
            return Err(Refusal::RejectedUpstream);
        }
        if !is_valid_pose(&cmd.pose) {
            return Err(Refusal::NonFinite);
        }
        let sent = cmd.stamps.t_command_ns;
        let captured = cmd.stamps.t_capture_latest_ns();
        if is_from_the_future(sent, now_ns) || is_from_the_future(captured, now_ns) {
            return Err(Refusal::Future);
        }
        match age_ns(sent, now_ns) {
            Some(age) if age <= self.limits.max_command_age_ns => {}
            _ => return Err(Refusal::Old),
        }
        match age_ns(captured, now_ns) {
            Some(age) if age <= self.limits.cycle_deadline_ns => {}
            _ => return Err(Refusal::PastDeadline),
        }
        let target = isometry_from_pose(&cmd.pose);
        let Some(arm) = self.measured else {
            return Err(Refusal::NoArmState);
        };
        self.limits
            .envelope
            .admit(&target, &self.reference(cmd.stamps.episode, &arm), &arm)?;
        if self.stopped || self.verdicts.state(now_ns) != SafetyState::Run {
            return Err(Refusal::NotRunning);
        }
        if cmd.seq <= self.last_command_seq {
            return Err(Refusal::OutOfOrder);
        }
        Ok(())
    }

    /// The step reference for a command of `episode`: the last accepted target of that
    /// episode, else where the arm is. The controller reads the same from `RobotState`.
    fn reference(&self, episode: u64, arm: &Isometry3<f64>) -> Reference {
        match self.target {
            Some(t) if t.episode == episode => Reference::Target(t.pose),
            _ => Reference::Arm(*arm),
        }
    }

    /// The target the arm follows or holds, for `RobotState` (`target_pose`, `has_target`).
    pub fn target_pose(&self) -> Option<Isometry3<f64>> {
        self.target.map(|t| t.pose)
    }

    pub fn stopped(&self) -> bool {
        self.stopped
    }

    /// Starts in Stop: a Stop was latched before this process (a restarted bridge must not
    /// move the arm again by itself). The arm was at rest: it is held where it is, under
    /// control, until the operator's reset.
    pub fn latched_stop(&mut self) {
        self.stopped = true;
        self.inherited = true;
    }

    /// A Stop now (a verdict, a fault, a Stop another service latched): motion ends.
    pub fn stop_now(&mut self) {
        self.stopped = true;
        self.inherited = false;
    }

    /// The operator reset the latch: the Stop ends once the verdict is no longer Stop (the
    /// watchdog then holds until every service is healthy). Returns whether it ended. The
    /// step reference is the arm's pose again (it may have been moved by hand).
    pub fn reset_stop(&mut self) -> bool {
        if self.stopped && self.robot_fault == 0 && self.verdicts.last() != SafetyState::Stop {
            self.stopped = false;
            self.inherited = false;
            self.target = None;
            return true;
        }
        false
    }

    /// Why the arm holds now, if it does.
    pub fn hold_cause(&self, now_ns: u64) -> Option<HoldCause> {
        let stale = |t: u64| t == 0 || now_ns.saturating_sub(t) > self.limits.deadman_ns;
        if self.verdicts.run_expired(now_ns) {
            Some(HoldCause::RunExpired)
        } else if stale(self.last_command_ns) {
            Some(HoldCause::DeadMan)
        } else if self.verdicts.state(now_ns) != SafetyState::Run {
            Some(HoldCause::Verdict)
        } else if self.target.is_none() {
            Some(HoldCause::NoTarget)
        } else {
            None
        }
    }

    pub fn motion(&self, now_ns: u64) -> Motion {
        if self.stopped && self.inherited {
            return Motion::Hold;
        }
        if self.stopped {
            return Motion::Stop;
        }
        match (self.hold_cause(now_ns), self.target) {
            (None, Some(t)) => Motion::Follow {
                target: t.pose,
                gripper_close: t.gripper_close,
                accepted: self.accepted,
                stamps: self.last_command_stamps,
            },
            _ => Motion::Hold,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::Pose;

    const MS: u64 = 1_000_000;
    /// A time of the tests' clock (0 means never).
    const T: u64 = 1000 * MS;

    fn limits(deadman_ns: u64, max_command_age_ns: u64) -> BridgeLimits {
        BridgeLimits {
            deadman_ns,
            max_command_age_ns,
            cycle_deadline_ns: u64::MAX,
            max_verdict_age_ns: 100 * MS,
            run_valid_ns: u64::MAX,
            envelope: EnvelopeLimits {
                workspace_min_m: [-0.5, -0.5, -0.5],
                workspace_max_m: [0.8, 0.5, 0.7],
                max_translation_step_m: 0.05,
                max_rotation_step_rad: 0.3,
                max_from_arm_m: 0.15,
                max_turn_from_arm_rad: 0.6,
            },
        }
    }

    /// A bridge whose arm is at the origin.
    fn bridge(deadman_ns: u64, max_command_age_ns: u64) -> Bridge {
        let mut b = Bridge::new(limits(deadman_ns, max_command_age_ns));
        b.on_measured(Isometry3::identity());
        b
    }

    /// A command of `seq` the controller sent at `sent_ns`, to `x` metres along x.
    fn cmd_to(seq: u64, flags: u32, sent_ns: u64, x: f64) -> TargetCommand {
        TargetCommand {
            seq,
            epoch: 1,
            cycle_id: seq,
            stamps: CycleStamps {
                t_command_ns: sent_ns,
                t_capture_ns: [sent_ns; 2],
                ..CycleStamps::default()
            },
            pose: Pose {
                position_m: [x, 0.0, 0.0],
                ..Pose::IDENTITY
            },
            gripper_close: 0,
            flags,
            mac: [0; 16],
        }
    }

    fn cmd_at(seq: u64, flags: u32, sent_ns: u64) -> TargetCommand {
        cmd_to(seq, flags, sent_ns, 0.0)
    }

    fn cmd(seq: u64, flags: u32) -> TargetCommand {
        cmd_at(seq, flags, 1)
    }

    fn run(b: &mut Bridge, now_ns: u64) {
        assert_eq!(
            verdict(b, SafetyState::Run, now_ns, now_ns),
            VerdictTaken::Taken
        );
    }

    /// A verdict of the watchdog of epoch 1, sent at `sent_ns`.
    fn verdict(b: &mut Bridge, state: SafetyState, sent_ns: u64, now_ns: u64) -> VerdictTaken {
        b.on_verdict(state, next_seq(), sent_ns, 1, false, now_ns).0
    }

    /// The watchdog's verdicts are numbered: each one of the tests' is a new one.
    fn next_seq() -> u64 {
        static SEQ: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
        SEQ.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    }

    #[test]
    fn follows_under_run_and_holds_when_the_link_goes_quiet() {
        let mut b = bridge(300 * MS, u64::MAX);
        run(&mut b, 1000 * MS);
        assert_eq!(b.on_command(&cmd(1, 0), 1000 * MS), Ok(()));
        assert!(matches!(b.motion(1100 * MS), Motion::Follow { .. }));
        // Verdicts keep coming, commands stop: the dead-man timer holds the arm.
        run(&mut b, 1350 * MS);
        assert_eq!(b.hold_cause(1350 * MS), Some(HoldCause::DeadMan));
        assert_eq!(b.motion(1350 * MS), Motion::Hold);
    }

    #[test]
    fn refuses_rejected_repeated_and_held_commands_and_latches_stop() {
        let mut b = bridge(300 * MS, u64::MAX);
        // At 1 ns: the watchdog's epoch (1) is not after now.
        run(&mut b, 1);
        assert_eq!(
            b.on_command(&cmd(1, command_flags::REJECTED), 10),
            Err(Refusal::RejectedUpstream)
        );
        assert_eq!(b.on_command(&cmd(2, 0), 10), Ok(()));
        assert_eq!(b.on_command(&cmd(2, 0), 20), Err(Refusal::OutOfOrder));
        verdict(&mut b, SafetyState::Hold, 30, 30);
        assert_eq!(b.on_command(&cmd(3, 0), 40), Err(Refusal::NotRunning));
        verdict(&mut b, SafetyState::Stop, 50, 50);
        run(&mut b, 60);
        assert_eq!(b.on_command(&cmd(4, 0), 70), Err(Refusal::NotRunning));
        assert_eq!(b.motion(80), Motion::Stop);
    }

    #[test]
    fn an_old_command_is_refused_and_does_not_keep_the_dead_man_timer_alive() {
        // Before, the bridge checked only finiteness and the rejected flag: a command sent a
        // second ago (a stalled queue, a replay) moved the arm.
        let mut b = bridge(300 * MS, 100 * MS);
        run(&mut b, 1000 * MS);
        assert_eq!(b.on_command(&cmd_at(1, 0, 990 * MS), 1000 * MS), Ok(()));
        let old = b.on_command(&cmd_at(2, 0, 100 * MS), 1100 * MS);
        assert_eq!(old, Err(Refusal::Old), "1 s old");
        let never = b.on_command(&cmd_at(3, 0, 0), 1100 * MS);
        assert_eq!(never, Err(Refusal::Old), "never stamped");
        run(&mut b, 1350 * MS);
        assert_eq!(b.hold_cause(1350 * MS), Some(HoldCause::DeadMan));
    }

    #[test]
    fn an_old_run_verdict_is_not_taken_but_an_old_stop_is() {
        // The verdict topic keeps its last sample for subscribers that join: a bridge that
        // starts after the watchdog died got that Run, however old, and followed commands.
        let mut b = bridge(300 * MS, u64::MAX);
        assert_eq!(
            verdict(&mut b, SafetyState::Run, MS, 5000 * MS),
            VerdictTaken::Refused(pp_safety::Distrust::Old)
        );
        assert_eq!(b.refused_verdicts(), 1);
        assert_eq!(
            b.on_command(&cmd_at(1, 0, 5000 * MS), 5000 * MS),
            Err(Refusal::NotRunning)
        );
        let (taken, cause) = b.on_verdict(SafetyState::Stop, next_seq(), MS, 1, false, 5000 * MS);
        assert_eq!(
            (taken, cause),
            (VerdictTaken::Taken, Some(StopCause::Verdict))
        );
        assert!(b.stopped());
    }

    #[test]
    fn commands_outside_the_workspace_or_beyond_a_step_are_refused() {
        // Before, a process that published on the target topic (or a controller with a
        // wrong envelope) moved the arm anywhere: the bridge checked only finiteness.
        let mut b = bridge(300 * MS, u64::MAX);
        run(&mut b, T);
        // From where the arm is (no target yet): one step.
        assert_eq!(
            b.on_command(&cmd_to(1, 0, T, 0.09), T + 5),
            Err(Refusal::Step)
        );
        assert_eq!(b.on_command(&cmd_to(1, 0, T, 0.04), T + 10), Ok(()));
        // From the last accepted target: one step.
        assert_eq!(b.on_command(&cmd_to(2, 0, T, 0.09), T + 15), Ok(()));
        assert_eq!(b.on_command(&cmd_to(3, 0, T, 0.14), T + 20), Ok(()));
        let mut turned = cmd_to(4, 0, T, 0.14);
        turned.pose.orientation_xyzw = [0.0, 0.0, (0.25f64).sin(), (0.25f64).cos()]; // 0.5 rad
        assert_eq!(b.on_command(&turned, T + 30), Err(Refusal::Step));
        assert_eq!(
            b.on_command(&cmd_to(5, 0, T, 0.30), T + 40),
            Err(Refusal::Step)
        );
        assert_eq!(
            b.on_command(&cmd_to(6, 0, T, 0.95), T + 50),
            Err(Refusal::Workspace)
        );
        let follows = |m: Motion| matches!(m, Motion::Follow { target, .. } if (target.translation.x - 0.14).abs() < 1e-12);
        assert!(follows(b.motion(T + 60)), "{:?}", b.motion(T + 60));
    }

    #[test]
    fn a_restarted_controller_counting_from_1_again_is_followed() {
        // Before, the bridge dropped every command of a restarted controller (seq 1, 2, ...
        // against the dead one's 500) while it reported Moving.
        let mut b = bridge(300 * MS, u64::MAX);
        run(&mut b, T);
        assert_eq!(b.on_command(&cmd(500, 0), T + 10), Ok(()));
        assert_eq!(b.on_command(&cmd(1, 0), T + 20), Err(Refusal::OutOfOrder));
        let mut restarted = cmd(1, 0);
        restarted.epoch = 2;
        assert_eq!(b.on_command(&restarted, T + 30), Ok(()));
        assert_eq!(b.resyncs, 1);
        assert_eq!(b.last_command_seq, 1);
        // What the arm follows is numbered by the bridge: two accepted commands.
        assert!(matches!(
            b.motion(T + 40),
            Motion::Follow { accepted: 2, .. }
        ));
    }

    #[test]
    fn a_robot_error_latches_stop_until_a_restart_and_the_state_says_faulted() {
        use shared_types::{RobotMode, ServiceState, robot_errors};
        let mut b = bridge(300 * MS, u64::MAX);
        run(&mut b, T);
        assert_eq!(b.service_state(), ServiceState::Running);
        assert!(!b.on_robot_errors(0), "no error, nothing happens");
        assert!(
            b.on_robot_errors(robot_errors::REFLEX),
            "the first error is reported"
        );
        assert!(
            !b.on_robot_errors(robot_errors::CONNECTION_LOST),
            "and no later one"
        );
        assert_eq!(b.robot_fault(), robot_errors::REFLEX as u32);
        assert_eq!(b.motion(T + 4), Motion::Stop);
        assert_eq!(b.service_state(), ServiceState::Faulted);
        // The operator's reset of the latch does not end a robot fault: only a restart does.
        verdict(&mut b, SafetyState::Hold, T + 5, T + 5);
        assert!(!b.reset_stop());
        assert_eq!(b.motion(T + 6), Motion::Stop);
        // The state message says so whatever the motion was.
        let m = crate::Measured {
            ee: Isometry3::identity(),
            q_rad: [0.0; 7],
            dq_rad_s: [0.0; 7],
            gripper_width_m: 0.08,
            gripper_grasped: false,
            error_flags: robot_errors::REFLEX,
        };
        let s = crate::robot_state(7, 3, T + 7, &m, &Motion::Hold, &b, true);
        assert_eq!(s.mode, RobotMode::Faulted as u32);
        assert_eq!(
            (s.seq, s.epoch, s.t_ns, s.error_flags),
            (7, 3, T + 7, robot_errors::REFLEX)
        );
        let healthy = crate::Measured {
            error_flags: 0,
            ..m
        };
        let s = crate::robot_state(8, 3, T + 8, &healthy, &Motion::Hold, &b, true);
        // No error any more, but the bridge stays stopped until it is restarted.
        assert_eq!(s.mode, RobotMode::Stopped as u32);
    }

    #[test]
    fn a_stop_verdict_is_degraded_and_the_operators_reset_ends_it() {
        use shared_types::ServiceState;
        let mut b = bridge(300 * MS, u64::MAX);
        run(&mut b, T);
        verdict(&mut b, SafetyState::Stop, T + 1, T + 1);
        assert_eq!(b.service_state(), ServiceState::Degraded);
        assert!(!b.reset_stop(), "not while the verdict is Stop");
        verdict(&mut b, SafetyState::Hold, T + 2, T + 2);
        assert!(b.reset_stop());
        assert_eq!(b.service_state(), ServiceState::Running);
    }

    #[test]
    fn a_refused_far_command_is_no_base_for_the_next_one_step_from_it() {
        // The walk-around: the step was measured from the last command, refused or not, so
        // a far command (refused) and then one a step from it (accepted) moved the arm there.
        let mut b = bridge(300 * MS, u64::MAX);
        run(&mut b, T);
        assert_eq!(b.on_command(&cmd_to(1, 0, T, 0.04), T + 1), Ok(()));
        assert_eq!(
            b.on_command(&cmd_to(2, 0, T, 0.60), T + 2),
            Err(Refusal::Step)
        );
        assert_eq!(
            b.on_command(&cmd_to(3, 0, T, 0.56), T + 3),
            Err(Refusal::Step)
        );
        let at = |m: Motion| matches!(m, Motion::Follow { target, .. } if (target.translation.x - 0.04).abs() < 1e-12);
        assert!(at(b.motion(T + 4)), "{:?}", b.motion(T + 4));
        assert_eq!(b.target_pose().map(|p| p.translation.x), Some(0.04));
    }

    #[test]
    fn a_target_far_from_where_the_arm_is_is_refused() {
        let mut b = bridge(300 * MS, u64::MAX);
        run(&mut b, T);
        for (seq, x) in [(1, 0.05), (2, 0.10), (3, 0.15)] {
            assert_eq!(b.on_command(&cmd_to(seq, 0, T, x), T + seq), Ok(()));
        }
        // The arm stayed at the origin (stuck): a step on from its target is too far from it.
        assert_eq!(
            b.on_command(&cmd_to(4, 0, T, 0.19), T + 10),
            Err(Refusal::FarFromArm)
        );
    }

    #[test]
    fn stamps_from_the_future_and_commands_past_their_deadline_are_refused() {
        let mut b = Bridge::new(BridgeLimits {
            cycle_deadline_ns: 167 * MS,
            ..limits(300 * MS, 150 * MS)
        });
        b.on_measured(Isometry3::identity());
        run(&mut b, T);
        let mut future = cmd_at(1, 0, T + 10_000 * MS);
        assert_eq!(b.on_command(&future, T), Err(Refusal::Future));
        future.stamps.t_command_ns = T;
        future.stamps.t_capture_ns = [u64::MAX; 2];
        assert_eq!(b.on_command(&future, T), Err(Refusal::Future));
        // Sent just now, but captured two periods ago: its cycle is over.
        let mut late = cmd_at(2, 0, T);
        late.stamps.t_capture_ns = [T - 340 * MS; 2];
        assert_eq!(b.on_command(&late, T), Err(Refusal::PastDeadline));
        // None of these fed the dead-man timer.
        assert_eq!(b.hold_cause(T + 1), Some(HoldCause::DeadMan));
        let mut ok = cmd_at(3, 0, T);
        ok.stamps.t_capture_ns = [T - 100 * MS; 2];
        assert_eq!(b.on_command(&ok, T), Ok(()));
        // A verdict from the future is refused and counted, and changes nothing.
        assert_eq!(
            verdict(&mut b, SafetyState::Run, u64::MAX, T + 1),
            VerdictTaken::Refused(pp_safety::Distrust::Future)
        );
        assert_eq!(b.refused_verdicts(), 1);
    }

    #[test]
    fn a_dead_controllers_queued_commands_are_refused() {
        let mut b = bridge(300 * MS, u64::MAX);
        run(&mut b, T);
        let mut new = cmd(1, 0);
        new.epoch = 20;
        assert_eq!(b.on_command(&new, T + 1), Ok(()));
        let mut dead = cmd(7, 0);
        dead.epoch = 10;
        assert_eq!(b.on_command(&dead, T + 2), Err(Refusal::OlderEpoch));
    }

    #[test]
    fn a_run_that_stops_coming_holds_the_arm_within_its_validity() {
        let mut b = Bridge::new(BridgeLimits {
            run_valid_ns: 100 * MS,
            ..limits(500 * MS, u64::MAX)
        });
        b.on_measured(Isometry3::identity());
        run(&mut b, T);
        assert_eq!(b.on_command(&cmd_at(1, 0, T), T + MS), Ok(()));
        assert!(matches!(b.motion(T + 100 * MS), Motion::Follow { .. }));
        // The watchdog went quiet: held at 100 ms, not at the 500 ms dead-man time.
        assert_eq!(b.hold_cause(T + 101 * MS), Some(HoldCause::RunExpired));
        assert_eq!(b.motion(T + 101 * MS), Motion::Hold);
        assert_eq!(
            b.on_command(&cmd_at(2, 0, T + 150 * MS), T + 150 * MS),
            Err(Refusal::NotRunning)
        );
    }

    #[test]
    fn a_stop_from_before_this_process_holds_the_arm_and_a_new_one_ends_motion() {
        let mut b = bridge(300 * MS, u64::MAX);
        b.latched_stop();
        run(&mut b, T);
        assert_eq!(
            b.motion(T + 1),
            Motion::Hold,
            "held in control: the operator can reset"
        );
        assert_eq!(
            b.on_command(&cmd_at(1, 0, T), T + 2),
            Err(Refusal::NotRunning)
        );
        b.stop_now();
        assert_eq!(b.motion(T + 3), Motion::Stop);
    }

    #[test]
    fn a_watchdog_back_without_having_said_it_stopped_is_a_stop() {
        let mut b = bridge(300 * MS, u64::MAX);
        assert_eq!(
            b.on_verdict(SafetyState::Run, next_seq(), T, 10, false, T)
                .1,
            None
        );
        let (taken, cause) = b.on_verdict(SafetyState::Hold, next_seq(), T, 20, false, T);
        assert_eq!(
            (taken, cause),
            (
                VerdictTaken::Restarted {
                    said_stopping: false
                },
                Some(StopCause::WatchdogRestarted)
            )
        );
        assert!(b.stopped());
        // A clean restart (its last verdict said so) is none.
        let mut b = bridge(300 * MS, u64::MAX);
        b.on_verdict(SafetyState::Hold, next_seq(), T, 10, true, T);
        assert_eq!(
            b.on_verdict(SafetyState::Hold, next_seq(), T, 20, false, T)
                .1,
            None
        );
        assert!(!b.stopped());
    }
}
