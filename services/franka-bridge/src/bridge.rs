//! The bridge's decisions, apart from any device: which target the arm follows, when it holds,
//! when it stops. Allocation-free.

use nalgebra::Isometry3;
use pp_geometry::isometry_from_pose;
use shared_types::{CycleStamps, SafetyState, TargetCommand, command_flags};

use crate::Motion;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldCause {
    /// Not yet any valid command.
    NoTarget,
    Verdict,
    /// No valid command or verdict within the dead-man time.
    DeadMan,
}

pub struct Bridge {
    deadman_ns: u64,
    max_command_age_ns: u64,
    target: Option<(Isometry3<f64>, bool)>,
    verdict: SafetyState,
    last_command_ns: u64,
    last_verdict_ns: u64,
    stopped: bool,
    pub last_command_seq: u64,
    pub last_command_stamps: CycleStamps,
}

impl Bridge {
    /// `max_command_age_ns`: a command sent (the controller's `t_command_ns`) longer ago than
    /// this is refused, and does not feed the dead-man timer: a queue that delivers late, or a
    /// replay, must not move the arm.
    pub fn new(deadman_ns: u64, max_command_age_ns: u64) -> Self {
        Bridge {
            deadman_ns,
            max_command_age_ns,
            target: None,
            verdict: SafetyState::Hold,
            last_command_ns: 0,
            last_verdict_ns: 0,
            stopped: false,
            last_command_seq: 0,
            last_command_stamps: CycleStamps::default(),
        }
    }

    pub fn on_verdict(&mut self, state: SafetyState, now_ns: u64) {
        self.verdict = state;
        self.last_verdict_ns = now_ns;
        if state == SafetyState::Stop {
            self.stopped = true;
        }
    }

    /// A command is taken only under Run, when the controller did not reject it, its pose is
    /// finite and it is fresh (sent within `max_command_age_ns`); a valid command also feeds
    /// the dead-man timer.
    pub fn on_command(&mut self, cmd: &TargetCommand, now_ns: u64) -> bool {
        let sent = cmd.stamps.t_command_ns;
        let fresh = sent != 0 && now_ns.saturating_sub(sent) <= self.max_command_age_ns;
        let valid = cmd.flags & command_flags::REJECTED == 0 && cmd.pose.is_finite() && fresh;
        if valid {
            self.last_command_ns = now_ns;
        }
        if !valid
            || self.stopped
            || self.verdict != SafetyState::Run
            || cmd.seq <= self.last_command_seq
        {
            return false;
        }
        self.target = Some((isometry_from_pose(&cmd.pose), cmd.gripper_close != 0));
        self.last_command_seq = cmd.seq;
        self.last_command_stamps = cmd.stamps;
        self.last_command_stamps.t_bridge_ns = now_ns;
        true
    }

    pub fn stopped(&self) -> bool {
        self.stopped
    }

    /// Starts in Stop: a Stop was latched before this process (a restarted bridge must not
    /// move the arm again by itself).
    pub fn latched_stop(&mut self) {
        self.stopped = true;
    }

    /// The operator reset the latch: the Stop ends once the verdict is no longer Stop (the
    /// watchdog then holds until every service is healthy). Returns whether it ended.
    pub fn reset_stop(&mut self) -> bool {
        if self.stopped && self.verdict != SafetyState::Stop {
            self.stopped = false;
            self.target = None;
            return true;
        }
        false
    }

    /// Why the arm holds now, if it does.
    pub fn hold_cause(&self, now_ns: u64) -> Option<HoldCause> {
        let stale = |t: u64| t == 0 || now_ns.saturating_sub(t) > self.deadman_ns;
        if stale(self.last_verdict_ns) || stale(self.last_command_ns) {
            Some(HoldCause::DeadMan)
        } else if self.verdict != SafetyState::Run {
            Some(HoldCause::Verdict)
        } else if self.target.is_none() {
            Some(HoldCause::NoTarget)
        } else {
            None
        }
    }

    pub fn motion(&self, now_ns: u64) -> Motion {
        if self.stopped {
            return Motion::Stop;
        }
        match (self.hold_cause(now_ns), self.target) {
            (None, Some((target, gripper_close))) => Motion::Follow {
                target,
                gripper_close,
                command_seq: self.last_command_seq,
                episode: self.last_command_stamps.episode,
            },
            _ => Motion::Hold,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::Pose;

    /// A command of `seq` the controller sent at `sent_ns`.
    fn cmd_at(seq: u64, flags: u32, sent_ns: u64) -> TargetCommand {
        TargetCommand {
            seq,
            cycle_id: seq,
            stamps: CycleStamps {
                t_command_ns: sent_ns,
                ..CycleStamps::default()
            },
            pose: Pose::IDENTITY,
            gripper_close: 0,
            flags,
        }
    }

    const MS: u64 = 1_000_000;

    fn cmd(seq: u64, flags: u32) -> TargetCommand {
        cmd_at(seq, flags, 1)
    }

    #[test]
    fn follows_under_run_and_holds_when_the_link_goes_quiet() {
        let mut b = Bridge::new(300 * MS, u64::MAX);
        b.on_verdict(SafetyState::Run, 1000 * MS);
        assert!(b.on_command(&cmd(1, 0), 1000 * MS));
        assert!(matches!(b.motion(1100 * MS), Motion::Follow { .. }));
        // Verdicts keep coming, commands stop: the dead-man timer holds the arm.
        b.on_verdict(SafetyState::Run, 1350 * MS);
        assert_eq!(b.hold_cause(1350 * MS), Some(HoldCause::DeadMan));
        assert_eq!(b.motion(1350 * MS), Motion::Hold);
    }

    #[test]
    fn refuses_rejected_repeated_and_held_commands_and_latches_stop() {
        let mut b = Bridge::new(300 * MS, u64::MAX);
        b.on_verdict(SafetyState::Run, 0);
        assert!(!b.on_command(&cmd(1, command_flags::REJECTED), 10));
        assert!(b.on_command(&cmd(2, 0), 10));
        assert!(!b.on_command(&cmd(2, 0), 20));
        b.on_verdict(SafetyState::Hold, 30);
        assert!(!b.on_command(&cmd(3, 0), 40));
        b.on_verdict(SafetyState::Stop, 50);
        b.on_verdict(SafetyState::Run, 60);
        assert!(!b.on_command(&cmd(4, 0), 70));
        assert_eq!(b.motion(80), Motion::Stop);
    }

    #[test]
    fn an_old_command_is_refused_and_does_not_keep_the_dead_man_timer_alive() {
        // Before, the bridge checked only finiteness and the rejected flag: a command sent a
        // second ago (a stalled queue, a replay) moved the arm.
        let mut b = Bridge::new(300 * MS, 100 * MS);
        b.on_verdict(SafetyState::Run, 1000 * MS);
        assert!(b.on_command(&cmd_at(1, 0, 990 * MS), 1000 * MS));
        assert!(!b.on_command(&cmd_at(2, 0, 100 * MS), 1100 * MS), "1 s old");
        assert!(!b.on_command(&cmd_at(3, 0, 0), 1100 * MS), "never stamped");
        b.on_verdict(SafetyState::Run, 1350 * MS);
        assert_eq!(b.hold_cause(1350 * MS), Some(HoldCause::DeadMan));
    }
}
