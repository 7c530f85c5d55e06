//! The watchdog's decisions, apart from any transport. Allocation-free: fixed tables for the
//! services and the cycles in flight.

use pp_runtime::epoch::{EpochSeen, PeerEpoch};
use pp_safety::is_from_the_future;
use shared_types::{
    Epoch, Heartbeat, KeypointFrame, NO_CYCLE, SafetyState, ServiceId, ServiceState, TargetCommand,
    TrackingStatus, VerdictReason, view_flags,
};

#[derive(Debug, Clone)]
pub struct JudgeLimits {
    /// Services whose heartbeat must be fresh.
    pub expected: Vec<ServiceId>,
    pub heartbeat_timeout_ns: u64,
    /// The TargetCommand of cycle k must reach the bridge by t_capture(k) + deadline.
    pub deadline_ns: u64,
    /// How long after a cycle's deadline the bridge's report of accepting its command may
    /// come (the bridge reports acceptance with its next robot state): a command the controller
    /// sent in time and the bridge has not reported accepting by then is missed.
    pub acceptance_report_ns: u64,
    /// No KeypointFrame captured within this: the camera stream is stale.
    pub camera_timeout_ns: u64,
    pub stop_after_misses: u32,
    pub recover_after_cycles: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Verdict {
    pub state: SafetyState,
    pub reason: VerdictReason,
    /// The service the reason is about, if any.
    pub source: Option<ServiceId>,
    pub cycle_id: u64,
}

/// One slot per service id (they count from 1).
const SERVICE_SLOTS: usize = ServiceId::ALL.len() + 1;
const CYCLES_IN_FLIGHT: usize = 16;

/// The last heartbeat of a service, and which process sent it.
#[derive(Debug, Clone, Copy, Default)]
struct Beat {
    t_ns: u64,
    state: u32,
    pid: u32,
    epoch: Epoch,
}

/// A cycle in flight: `(cycle_epoch, cycle_id)` names it (a restarted camera counts from 1).
#[derive(Debug, Clone, Copy)]
struct Pending {
    cycle_epoch: Epoch,
    cycle_id: u64,
    due_ns: u64,
    /// The controller sent its command (this `seq`), not rejected: the cycle ends when the
    /// bridge reports accepting it.
    sent_seq: Option<u64>,
}

/// What became of a heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Beating {
    Taken,
    /// Taken: the first of a new process of the service.
    Restarted(ServiceId),
    /// Ignored: another live process speaks for this service.
    Impostor(ServiceId),
    UnknownService,
}

/// Counters for heartbeats and the report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct JudgeCounters {
    /// Every cycle ends as exactly one of these four: its command reached the bridge by the
    /// deadline (judged at the bridge's acceptance stamp)...
    pub cycles_on_time: u64,
    /// ...reached it after the deadline, or was sent after it (whatever its flags)...
    pub cycles_late: u64,
    /// ...has not come, or the bridge never accepted it (the cycle was judged at its
    /// deadline, and the arm held; if its command comes or is accepted after all, of the last
    /// 16 such, the cycle moves to late)...
    pub cycles_missed: u64,
    /// ...came by the deadline, rejected by the controller (non-finite, stale, out of order,
    /// or the arm held).
    pub cycles_rejected: u64,
    pub holds: u64,
    pub stops: u64,
    /// Services seen restarting (a heartbeat of a new process after the old one ended), and
    /// cameras restarting (a new cycle epoch).
    pub restarts: u64,
    /// Heartbeats ignored because another live process already speaks for that service.
    pub impostor_beats: u64,
    /// Frames refused for what they claim: a stamp from the future, a dead camera's epoch.
    pub distrusted: u64,
}

pub struct Judge {
    limits: JudgeLimits,
    beats: [Option<Beat>; SERVICE_SLOTS],
    pending: [Option<Pending>; CYCLES_IN_FLIGHT],
    /// The last cycles judged missed, in case their command comes after all (late).
    missed: [Option<Pending>; CYCLES_IN_FLIGHT],
    next_missed: usize,
    /// The newest cycle opened, `(cycle_epoch, cycle_id)`.
    last_opened: Option<(Epoch, u64)>,
    last_capture_ns: u64,
    tracking_lost: bool,
    /// The newest frame had a dropped or frozen view: its points are not of now.
    stale_view: bool,
    consecutive_misses: u32,
    healthy_cycles: u32,
    last_cycle: u64,
    /// The episode of the newest frame (`CycleStamps::episode`).
    episode: u64,
    camera: PeerEpoch,
    /// The bridge's newest state `(epoch, seq)`: a gap means states were lost (the watchdog
    /// was held up past the topic's 64-deep buffer), and with them acceptances.
    robot_seq: Option<(Epoch, u64)>,
    /// The run (or episode) has reached Run: from then on misses in a row stop it. Before, the
    /// arm has not moved and a slow start (a tracker placing its points) only holds.
    ran: bool,
    /// A cycle ended late or rejected for a fault since the last evaluation: Hold as a miss.
    faulted_cycle: bool,
    /// A control-side service came back as a new process without having said Stopping.
    restarted_unannounced: Option<ServiceId>,
    verdict: Verdict,
    pub counters: JudgeCounters,
}

impl Judge {
    pub fn new(limits: JudgeLimits) -> Self {
        Judge {
            limits,
            beats: [None; SERVICE_SLOTS],
            pending: [None; CYCLES_IN_FLIGHT],
            missed: [None; CYCLES_IN_FLIGHT],
            next_missed: 0,
            last_opened: None,
            last_capture_ns: 0,
            tracking_lost: false,
            stale_view: false,
            consecutive_misses: 0,
            healthy_cycles: 0,
            last_cycle: NO_CYCLE,
            episode: 0,
            camera: PeerEpoch::default(),
            robot_seq: None,
            ran: false,
            faulted_cycle: false,
            restarted_unannounced: None,
            verdict: Verdict {
                state: SafetyState::Hold,
                reason: VerdictReason::Startup,
                source: None,
                cycle_id: NO_CYCLE,
            },
            counters: JudgeCounters::default(),
        }
    }

    pub fn verdict(&self) -> Verdict {
        self.verdict
    }

    /// Starts (or goes on) in Stop for a cause latched before this process: a restarted
    /// watchdog must not come back in Run by itself.
    pub fn latched(&mut self, reason: VerdictReason, source: Option<ServiceId>) {
        if self.verdict.state != SafetyState::Stop {
            self.counters.stops += 1;
        }
        self.verdict = Verdict {
            state: SafetyState::Stop,
            reason,
            source,
            cycle_id: self.last_cycle,
        };
    }

    /// The operator reset the latch (`pointpolicy reset`): from Stop to Hold, and from there
    /// to Run as at start-up, once every service is healthy and cycles are on time again.
    pub fn operator_reset(&mut self) {
        self.pending = [None; CYCLES_IN_FLIGHT];
        self.last_opened = None;
        self.faulted_cycle = false;
        self.restarted_unannounced = None;
        self.consecutive_misses = 0;
        self.healthy_cycles = 0;
        self.ran = false;
        self.verdict = Verdict {
            state: SafetyState::Hold,
            reason: VerdictReason::Startup,
            source: None,
            cycle_id: self.last_cycle,
        };
    }

    /// Records a heartbeat. Each service is one process: a heartbeat of another (a new pid
    /// and epoch) is a restart once the last one has ended (`alive(pid)` false, or it said
    /// Stopping), and is ignored while it lives, even silent: a second process speaking for
    /// a service must not keep it looking healthy. Returns whether it was taken
    /// (an unknown service id or an impostor is not).
    pub fn on_heartbeat(
        &mut self,
        hb: &Heartbeat,
        now_ns: u64,
        alive: impl Fn(u32) -> bool,
    ) -> Beating {
        let Ok(id) = ServiceId::try_from(hb.service) else {
            return Beating::UnknownService;
        };
        let slot = &mut self.beats[id as usize % SERVICE_SLOTS];
        let mut outcome = Beating::Taken;
        if let Some(b) = *slot
            && (b.epoch != hb.epoch || b.pid != hb.pid)
        {
            // Silence alone is no end: a paused process (SIGSTOP) lives on and may resume.
            let said_stopping = b.state == ServiceState::Stopping as u32;
            if !said_stopping && alive(b.pid) {
                self.counters.impostor_beats += 1;
                return Beating::Impostor(id);
            }
            // A restart is not a clean slate: a controller or bridge that died without a
            // word left the arm to nobody, however fast it came back. (A pipeline service's
            // restart holds until it is healthy, as at start-up.)
            if !said_stopping && matches!(id, ServiceId::Controller | ServiceId::FrankaBridge) {
                self.restarted_unannounced.get_or_insert(id);
            }
            self.counters.restarts += 1;
            outcome = Beating::Restarted(id);
        }
        *slot = Some(Beat {
            t_ns: now_ns,
            state: hb.state,
            pid: hb.pid,
            epoch: hb.epoch,
        });
        outcome
    }

    /// A tracked frame, read at `now_ns`: a cycle frame opens a cycle whose deadline runs
    /// from its capture. A capture stamped in the future or a dead camera's frame is refused
    /// and counted: one such stamp would otherwise keep the camera looking fresh for good.
    pub fn on_keypoints(&mut self, kp: &KeypointFrame, now_ns: u64) {
        let captured = kp.stamps.t_capture_latest_ns();
        if is_from_the_future(captured, now_ns) {
            self.counters.distrusted += 1;
            return;
        }
        // The old camera's cycles in flight stay, named by its epoch: their commands may
        // still come, or they are missed.
        match self.camera.see(kp.stamps.cycle_epoch, now_ns) {
            EpochSeen::Older | EpochSeen::Future => {
                self.counters.distrusted += 1;
                return;
            }
            EpochSeen::Restarted => self.counters.restarts += 1,
            EpochSeen::Same => {}
        }
        if kp.stamps.episode != self.episode {
            self.new_episode(kp.stamps.episode);
        }
        self.last_capture_ns = self.last_capture_ns.max(captured);
        // A tracker still initialising (it never found the objects: a restarted tracker, an
        // object not in view) has no object points to act on, as one that lost them.
        self.tracking_lost = kp.tracking == TrackingStatus::Lost as u32
            || kp.tracking == TrackingStatus::Initialising as u32;
        let stale = view_flags::DROPPED | view_flags::FROZEN;
        self.stale_view = kp.view_flags.iter().any(|f| f & stale != 0);
        if kp.cycle_id == NO_CYCLE {
            return;
        }
        // The camera numbers its cycles one by one: ids skipped since the last cycle opened
        // are cycles the tracker never published (a frame dropped, no robot state at its
        // capture). No command comes for them: missed, and the arm holds.
        if let Some((epoch, last)) = self.last_opened
            && epoch == kp.stamps.cycle_epoch
            && kp.cycle_id > last.saturating_add(1)
        {
            // Bounded work whatever the gap (a cycle id near u64::MAX is one frame's word):
            // past the misses that stop the arm, more change nothing.
            let gap = kp.cycle_id - last - 1;
            self.counters.cycles_missed = self.counters.cycles_missed.saturating_add(gap);
            for _ in 0..gap.min(u64::from(self.limits.stop_after_misses) + 1) {
                self.fault_cycle();
            }
            self.faulted_cycle = true;
        }
        self.last_opened = Some((kp.stamps.cycle_epoch, kp.cycle_id));
        let due_ns = captured + self.limits.deadline_ns;
        if self.pending.iter().all(|p| p.is_some()) {
            // More cycles in flight than slots: the oldest is certainly missed. Before, the
            // new cycle was then dropped, judged neither on time nor missed.
            self.expire_oldest();
        }
        if let Some(s) = self.pending.iter_mut().find(|p| p.is_none()) {
            *s = Some(Pending {
                cycle_epoch: kp.stamps.cycle_epoch,
                cycle_id: kp.cycle_id,
                due_ns,
                sent_seq: None,
            });
        }
    }

    /// A new episode starts from Hold as a run does (Startup), until `recover_after_cycles`
    /// cycles are on time; the last episode's cycles in flight are not judged. A Stop stays.
    fn new_episode(&mut self, episode: u64) {
        self.episode = episode;
        self.pending = [None; CYCLES_IN_FLIGHT];
        self.last_opened = None;
        self.faulted_cycle = false;
        self.consecutive_misses = 0;
        self.healthy_cycles = 0;
        self.ran = false;
        if self.verdict.state != SafetyState::Stop {
            self.verdict = Verdict {
                state: SafetyState::Hold,
                reason: VerdictReason::Startup,
                source: None,
                cycle_id: self.last_cycle,
            };
        }
    }

    fn expire_oldest(&mut self) {
        if let Some(i) = (0..CYCLES_IN_FLIGHT)
            .filter(|&i| self.pending[i].is_some())
            .min_by_key(|&i| self.pending[i].map(|p| p.due_ns))
        {
            let p = self.pending[i].take().expect("filtered");
            self.miss(p);
        }
    }

    /// The controller's command of a cycle. Rejected by the controller, it closes the cycle
    /// at once (rejected, or late); sent after the deadline, late. Otherwise the cycle waits
    /// for the bridge to report accepting it ([`Self::on_robot_state`]). A rejection because
    /// the arm is held (`REJECTED_NOT_RUNNING`) is the pipeline keeping time and counts towards
    /// recovery; one for a bad action (non-finite, stale, out of order) and a late command hold
    /// as a miss.
    ///
    /// The send time is the controller's stamp (`t_command_ns`; `now_ns`, the receipt, where
    /// it is unset), not when the watchdog got to it: a watchdog that was itself held up
    /// (paused, preempted) judges the cycles it missed as they happened.
    pub fn on_command(&mut self, cmd: &TargetCommand, now_ns: u64) {
        if is_from_the_future(cmd.stamps.t_command_ns, now_ns) {
            // Not believed: its cycle stays open, and is missed unless a true command comes.
            self.counters.distrusted += 1;
            return;
        }
        let sent_ns = if cmd.stamps.t_command_ns != 0 {
            cmd.stamps.t_command_ns
        } else {
            now_ns
        };
        use shared_types::command_flags::{REJECTED, REJECTED_NOT_RUNNING};
        for p in self.pending.iter_mut() {
            if let Some(pending) = p
                && pending.cycle_id == cmd.cycle_id
                && pending.cycle_epoch == cmd.stamps.cycle_epoch
            {
                let on_time = sent_ns <= pending.due_ns;
                let rejected = cmd.flags & REJECTED != 0;
                if on_time && !rejected {
                    pending.sent_seq = Some(cmd.seq);
                    return;
                }
                *p = None;
                self.last_cycle = cmd.cycle_id;
                let held = cmd.flags & REJECTED_NOT_RUNNING != 0;
                // Time first: a command after the deadline is late, whatever else it is.
                if !on_time {
                    self.counters.cycles_late += 1;
                    self.fault_cycle();
                    self.faulted_cycle = true;
                } else {
                    self.counters.cycles_rejected += 1;
                    if held {
                        self.cycle_kept_time();
                    } else {
                        self.fault_cycle();
                        self.faulted_cycle = true;
                    }
                }
                return;
            }
        }
        self.late_after_all(cmd.stamps.cycle_epoch, |m| m.cycle_id == cmd.cycle_id);
    }

    /// The bridge's state: the last command it accepted (its `seq`, and its stamps with the
    /// bridge's acceptance time) ends that command's cycle, on time if accepted by the
    /// deadline. Cycles whose earlier commands it never reported accepting (it accepts in
    /// order, and refused them) are missed.
    pub fn on_robot_state(&mut self, state: &shared_types::RobotState) {
        let lost_states = matches!(self.robot_seq,
            Some((epoch, seq)) if epoch == state.epoch && state.seq > seq.saturating_add(1));
        self.robot_seq = Some((state.epoch, state.seq));
        let stamps = &state.last_command_stamps;
        if stamps.t_bridge_ns == 0 {
            return;
        }
        let (seq, epoch) = (state.last_command_seq, stamps.cycle_epoch);
        // The accepted command's cycle, by its capture: a command's sequence number alone
        // starts over with a restarted controller.
        // Saturating: the stamps are the bridge's words, unchecked here (a capture stamp near
        // u64::MAX overflowed and ended the watchdog; found by tests/tests/random_frames.rs).
        let accepted_due = stamps
            .t_capture_latest_ns()
            .saturating_add(self.limits.deadline_ns);
        for i in 0..CYCLES_IN_FLIGHT {
            let Some(pending) = self.pending[i] else {
                continue;
            };
            if pending.sent_seq.is_none() || pending.cycle_epoch != epoch {
                continue;
            }
            let this = pending.sent_seq == Some(seq) && pending.due_ns == accepted_due;
            if !this && accepted_due <= pending.due_ns {
                continue;
            }
            self.pending[i] = None;
            self.last_cycle = pending.cycle_id;
            if !this && lost_states {
                // Its acceptance may be among the states lost: judged by its send stamp,
                // which was in time.
                self.counters.cycles_on_time += 1;
                self.cycle_kept_time();
            } else if !this {
                // Passed over for a later cycle's command: the bridge refused this one (stale,
                // outside its envelope, held).
                self.miss(pending);
                self.faulted_cycle = true;
            } else if stamps.t_bridge_ns <= pending.due_ns {
                self.counters.cycles_on_time += 1;
                self.cycle_kept_time();
            } else {
                self.counters.cycles_late += 1;
                self.fault_cycle();
                self.faulted_cycle = true;
            }
        }
        // Accepted after the cycle was judged missed (the report came past its limit).
        self.late_after_all(epoch, |m| {
            m.sent_seq == Some(seq) && m.due_ns == accepted_due
        });
    }

    /// A cycle judged missed that `is_it` names after all: it moves to late, counted once.
    fn late_after_all(&mut self, epoch: Epoch, is_it: impl Fn(&Pending) -> bool) {
        for m in self.missed.iter_mut() {
            if m.is_some_and(|p| p.cycle_epoch == epoch && is_it(&p)) {
                *m = None;
                self.counters.cycles_missed -= 1;
                self.counters.cycles_late += 1;
                return;
            }
        }
    }

    fn cycle_kept_time(&mut self) {
        self.consecutive_misses = 0;
        self.healthy_cycles = self.healthy_cycles.saturating_add(1);
    }

    /// A cycle whose command did not come by its deadline: the arm holds now. It counts as
    /// missed until its command comes after all, which makes it late instead.
    fn miss(&mut self, cycle: Pending) {
        self.counters.cycles_missed += 1;
        self.fault_cycle();
        self.missed[self.next_missed] = Some(cycle);
        self.next_missed = (self.next_missed + 1) % CYCLES_IN_FLIGHT;
    }

    /// A cycle that failed to keep time or brought a bad action: it counts towards a Stop
    /// unless the pipeline is already held for a cause that withholds commands (tracking lost,
    /// a faulted, silent or restarting service, a stale camera: no action comes then), which is
    /// no failure to keep time. The arm is held already; the cause ends, or it stays held.
    fn fault_cycle(&mut self) {
        self.healthy_cycles = 0;
        let withheld = self.verdict.state == SafetyState::Hold
            && matches!(
                self.verdict.reason,
                VerdictReason::TrackingLost
                    | VerdictReason::ServiceFault
                    | VerdictReason::StaleHeartbeat
                    | VerdictReason::StaleCamera
            );
        if !withheld {
            self.consecutive_misses += 1;
        }
    }

    /// Expires overdue cycles and decides the verdict at `now_ns`. Returns true when it changed.
    pub fn evaluate(&mut self, now_ns: u64) -> bool {
        let mut missed_now = std::mem::take(&mut self.faulted_cycle);
        for i in 0..CYCLES_IN_FLIGHT {
            if let Some(pending) = self.pending[i]
                && now_ns > pending.due_ns + self.report_allowance(&pending)
            {
                self.pending[i] = None;
                self.last_cycle = pending.cycle_id;
                self.miss(pending);
                missed_now = true;
            }
        }
        let next = self.decide(now_ns, missed_now);
        let changed = next.state != self.verdict.state
            || next.reason != self.verdict.reason
            || next.source != self.verdict.source;
        if changed {
            match next.state {
                SafetyState::Hold if self.verdict.state == SafetyState::Run => {
                    self.counters.holds += 1
                }
                SafetyState::Stop => self.counters.stops += 1,
                _ => {}
            }
        }
        self.ran |= next.state == SafetyState::Run;
        self.verdict = next;
        changed
    }

    /// Past its deadline a cycle whose command was sent in time waits this much longer for the
    /// bridge's report of accepting it.
    fn report_allowance(&self, p: &Pending) -> u64 {
        if p.sent_seq.is_some() {
            self.limits.acceptance_report_ns
        } else {
            0
        }
    }

    fn decide(&mut self, now_ns: u64, missed_now: bool) -> Verdict {
        let cycle_id = self.last_cycle;
        let v = |state, reason, source| Verdict {
            state,
            reason,
            source,
            cycle_id,
        };
        if self.verdict.state == SafetyState::Stop {
            return Verdict {
                cycle_id,
                ..self.verdict
            };
        }
        if let Some(id) = self.restarted_unannounced {
            return v(SafetyState::Stop, VerdictReason::ServiceRestarted, Some(id));
        }
        if self.ran && self.consecutive_misses >= self.limits.stop_after_misses {
            return v(SafetyState::Stop, VerdictReason::ConsecutiveMisses, None);
        }
        for &id in &self.limits.expected {
            match self.beats[id as usize % SERVICE_SLOTS] {
                None => return v(SafetyState::Hold, VerdictReason::Startup, Some(id)),
                Some(b) if now_ns.saturating_sub(b.t_ns) > self.limits.heartbeat_timeout_ns => {
                    self.healthy_cycles = 0;
                    // A bridge gone quiet without saying it stops (killed, crashed, hung) may
                    // have left the arm to nobody: Stop. One that said Stopping was shut down
                    // and brought the arm to rest itself: Hold.
                    if id == ServiceId::FrankaBridge && b.state != ServiceState::Stopping as u32 {
                        return v(SafetyState::Stop, VerdictReason::StaleHeartbeat, Some(id));
                    }
                    return v(SafetyState::Hold, VerdictReason::StaleHeartbeat, Some(id));
                }
                Some(b) if b.state == ServiceState::Faulted as u32 => {
                    self.healthy_cycles = 0;
                    if id == ServiceId::FrankaBridge {
                        return v(SafetyState::Stop, VerdictReason::BridgeFault, Some(id));
                    }
                    return v(SafetyState::Hold, VerdictReason::ServiceFault, Some(id));
                }
                Some(_) => {}
            }
        }
        let no_frame = self.last_capture_ns == 0
            || now_ns.saturating_sub(self.last_capture_ns) > self.limits.camera_timeout_ns;
        // A stale view: a camera that repeats an image or delivers none. The stream is alive
        // but what the policy would act on is old.
        if no_frame || self.stale_view {
            self.healthy_cycles = 0;
            return v(
                SafetyState::Hold,
                VerdictReason::StaleCamera,
                Some(ServiceId::Camera),
            );
        }
        if self.tracking_lost {
            self.healthy_cycles = 0;
            return v(
                SafetyState::Hold,
                VerdictReason::TrackingLost,
                Some(ServiceId::Tracker),
            );
        }
        if missed_now
            || (self.verdict.state == SafetyState::Hold
                && self.verdict.reason == VerdictReason::MissedDeadline
                && self.healthy_cycles < self.limits.recover_after_cycles)
        {
            return v(SafetyState::Hold, VerdictReason::MissedDeadline, None);
        }
        if self.verdict.state == SafetyState::Hold
            && self.healthy_cycles < self.limits.recover_after_cycles
        {
            return Verdict {
                cycle_id,
                ..self.verdict
            };
        }
        v(SafetyState::Run, VerdictReason::AllHealthy, None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::{CycleStamps, Pose, RobotState, ServiceCounters};

    const MS: u64 = 1_000_000;

    impl Judge {
        /// A heartbeat of a process that is alive.
        fn beat(&mut self, hb: &Heartbeat, now_ns: u64) -> Beating {
            self.on_heartbeat(hb, now_ns, |_| true)
        }
    }
    const SERVICES: [ServiceId; 2] = [ServiceId::Camera, ServiceId::FrankaBridge];

    fn judge() -> Judge {
        Judge::new(JudgeLimits {
            expected: SERVICES.to_vec(),
            heartbeat_timeout_ns: 100 * MS,
            deadline_ns: 167 * MS,
            acceptance_report_ns: 15 * MS,
            camera_timeout_ns: 500 * MS,
            stop_after_misses: 3,
            recover_after_cycles: 2,
        })
    }

    fn hb(id: ServiceId, state: ServiceState) -> Heartbeat {
        Heartbeat {
            seq: 1,
            epoch: 1,
            t_ns: 0,
            last_cycle_id: 0,
            service: id as u32,
            state: state as u32,
            fault: 0,
            pid: 1,
            counters: ServiceCounters::default(),
            mac: [0; 16],
        }
    }

    /// When the tests' frames are read: long after any capture of theirs (the judge's clock
    /// is `evaluate`'s; this one only rules out stamps from the future).
    const READ: u64 = u64::MAX / 2;

    fn kp(cycle: u64, t_capture: u64) -> KeypointFrame {
        KeypointFrame {
            cycle_id: cycle,
            epoch: 1,
            frame_seq: cycle,
            stamps: CycleStamps {
                t_capture_ns: [t_capture; 2],
                ..Default::default()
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

    fn cmd(cycle: u64) -> TargetCommand {
        TargetCommand {
            seq: cycle,
            epoch: 1,
            cycle_id: cycle,
            stamps: CycleStamps::default(),
            pose: Pose::IDENTITY,
            gripper_close: 0,
            flags: 0,
            mac: [0; 16],
        }
    }

    /// The controller's command of the cycle `k` opened, sent at `t`.
    fn command_for(k: &KeypointFrame, t: u64) -> TargetCommand {
        let mut c = cmd(k.cycle_id);
        c.stamps = k.stamps;
        c.stamps.t_command_ns = t;
        c
    }

    /// The bridge's state after accepting `c` at `t_bridge`.
    fn accepted(c: &TargetCommand, t_bridge: u64) -> RobotState {
        let mut stamps = c.stamps;
        stamps.t_bridge_ns = t_bridge;
        RobotState {
            seq: 1,
            epoch: 1,
            t_ns: t_bridge,
            ee_pose: Pose::IDENTITY,
            q_rad: [0.0; 7],
            dq_rad_s: [0.0; 7],
            gripper_width_m: 0.08,
            gripper_grasped: 0,
            mode: 1,
            error_flags: 0,
            last_command_seq: c.seq,
            last_command_stamps: stamps,
            target_pose: c.pose,
            has_target: 1,
            in_control: 1,
        }
    }

    /// The command of `k`'s cycle sent at `t` and accepted by the bridge at once.
    fn sent(j: &mut Judge, k: &KeypointFrame, t: u64) {
        let c = command_for(k, t);
        j.on_command(&c, t);
        j.on_robot_state(&accepted(&c, t));
    }

    /// Runs healthy cycles from `t` until Run; returns the time reached.
    /// `n` cycles whose commands never come, every service heartbeating (the camera with
    /// `camera`'s state); returns the time after them.
    fn miss_cycles(
        j: &mut Judge,
        first_cycle: u64,
        mut t: u64,
        n: u64,
        camera: ServiceState,
    ) -> u64 {
        for c in first_cycle..first_cycle + n {
            for s in SERVICES {
                let state = if s == ServiceId::Camera {
                    camera
                } else {
                    ServiceState::Running
                };
                j.beat(&hb(s, state), t + 170 * MS);
            }
            j.on_keypoints(&kp(c, t), READ);
            j.evaluate(t + 100 * MS);
            j.evaluate(t + 170 * MS);
            t += 200 * MS;
        }
        t
    }

    fn run_healthy(j: &mut Judge, first_cycle: u64, mut t: u64, n: u64) -> u64 {
        for c in first_cycle..first_cycle + n {
            for s in SERVICES {
                j.beat(&hb(s, ServiceState::Running), t);
            }
            let k = kp(c, t);
            j.on_keypoints(&k, READ);
            sent(j, &k, t + 20 * MS);
            t += 50 * MS;
            j.evaluate(t);
        }
        t
    }

    #[test]
    fn starts_in_hold_and_runs_once_everyone_is_healthy() {
        let mut j = judge();
        j.evaluate(0);
        assert_eq!(j.verdict().state, SafetyState::Hold);
        run_healthy(&mut j, 0, 1000 * MS, 3);
        assert_eq!(j.verdict().state, SafetyState::Run);
    }

    #[test]
    fn a_new_episode_starts_from_hold_and_runs_again_after_healthy_cycles_but_a_stop_stays() {
        let mut j = judge();
        let mut t = run_healthy(&mut j, 0, 1000 * MS, 3);
        assert_eq!(j.verdict().state, SafetyState::Run);
        // The next episode's first frame: Hold (Startup), as at the start of a run.
        for s in SERVICES {
            j.beat(&hb(s, ServiceState::Running), t);
        }
        let mut first = kp(3, t);
        first.stamps.episode = 2;
        j.on_keypoints(&first, READ);
        sent(&mut j, &first, t + 20 * MS);
        t += 50 * MS;
        j.evaluate(t);
        assert_eq!(
            (j.verdict().state, j.verdict().reason),
            (SafetyState::Hold, VerdictReason::Startup)
        );
        for c in 4..6 {
            for s in SERVICES {
                j.beat(&hb(s, ServiceState::Running), t);
            }
            let mut f = kp(c, t);
            f.stamps.episode = 2;
            j.on_keypoints(&f, READ);
            sent(&mut j, &f, t + 20 * MS);
            t += 50 * MS;
            j.evaluate(t);
        }
        assert_eq!(
            j.verdict().state,
            SafetyState::Run,
            "three cycles on time: Run"
        );
        assert_eq!(j.counters.holds, 0, "an episode's start is not a hold");
        // A Stop in this episode survives the next one.
        for c in 6..9 {
            t += 200 * MS;
            let mut f = kp(c, t);
            f.stamps.episode = 2;
            j.on_keypoints(&f, READ);
            for s in SERVICES {
                j.beat(&hb(s, ServiceState::Running), t + 170 * MS);
            }
            j.evaluate(t + 170 * MS);
        }
        assert_eq!(j.verdict().state, SafetyState::Stop);
        let mut next = kp(9, t + 400 * MS);
        next.stamps.episode = 3;
        j.on_keypoints(&next, READ);
        j.evaluate(t + 400 * MS);
        assert_eq!(
            j.verdict().state,
            SafetyState::Stop,
            "Stop latches across episodes"
        );
    }

    #[test]
    fn cycles_without_action_while_held_for_a_policy_fault_are_missed_but_do_not_stop() {
        let mut j = judge();
        let t = run_healthy(&mut j, 0, 1000 * MS, 3);
        assert_eq!(j.verdict().state, SafetyState::Run);
        // The policy faults (tracking lost upstream): no command for five cycles.
        let t = miss_cycles(&mut j, 3, t, 5, ServiceState::Faulted);
        assert_eq!(
            j.counters.cycles_missed, 5,
            "every cycle without a command is missed"
        );
        assert_eq!(
            (j.verdict().state, j.verdict().reason),
            (SafetyState::Hold, VerdictReason::ServiceFault),
            "held for the fault, not stopped"
        );
        run_healthy(&mut j, 8, t, 3);
        assert_eq!(
            j.verdict().state,
            SafetyState::Run,
            "and it runs again once healthy"
        );
    }

    #[test]
    fn misses_before_the_first_run_hold_and_do_not_stop() {
        let mut j = judge();
        // A slow start: three cycles whose commands never come, with everyone heartbeating.
        let t = miss_cycles(&mut j, 0, 1000 * MS, 3, ServiceState::Running);
        assert_eq!(j.counters.cycles_missed, 3);
        assert_eq!(
            j.verdict().state,
            SafetyState::Hold,
            "not yet run: Hold, not Stop"
        );
        run_healthy(&mut j, 3, t, 3);
        assert_eq!(
            j.verdict().state,
            SafetyState::Run,
            "then it runs once healthy"
        );
    }

    #[test]
    fn a_missed_deadline_holds_and_three_in_a_row_stop_for_good() {
        let mut j = judge();
        let mut t = run_healthy(&mut j, 0, 1000 * MS, 3);
        j.on_keypoints(&kp(3, t), READ);
        for s in SERVICES {
            j.beat(&hb(s, ServiceState::Running), t + 170 * MS);
        }
        j.evaluate(t + 170 * MS);
        assert_eq!(
            (j.verdict().state, j.verdict().reason),
            (SafetyState::Hold, VerdictReason::MissedDeadline)
        );
        for c in 4..6 {
            t += 200 * MS;
            j.on_keypoints(&kp(c, t), READ);
            for s in SERVICES {
                j.beat(&hb(s, ServiceState::Running), t + 170 * MS);
            }
            j.evaluate(t + 170 * MS);
        }
        assert_eq!(
            (j.verdict().state, j.verdict().reason),
            (SafetyState::Stop, VerdictReason::ConsecutiveMisses)
        );
        run_healthy(&mut j, 6, t + 1000 * MS, 5);
        assert_eq!(j.verdict().state, SafetyState::Stop, "Stop must latch");
        assert_eq!(j.counters.cycles_missed, 3);
    }

    #[test]
    fn a_silent_service_holds_a_silent_bridge_stops_and_a_bridge_fault_stops() {
        // The camera goes quiet: Hold.
        let mut j = judge();
        let t = run_healthy(&mut j, 0, 1000 * MS, 3);
        j.beat(
            &hb(ServiceId::FrankaBridge, ServiceState::Running),
            t + 150 * MS,
        );
        j.evaluate(t + 150 * MS);
        assert_eq!(
            (j.verdict().state, j.verdict().reason, j.verdict().source),
            (
                SafetyState::Hold,
                VerdictReason::StaleHeartbeat,
                Some(ServiceId::Camera)
            )
        );
        // The bridge goes quiet without a word (killed, crashed): nobody holds the arm, Stop.
        // Before, this was a Hold, and a restarted bridge ran again with no person involved.
        let mut j = judge();
        let t = run_healthy(&mut j, 0, 1000 * MS, 3);
        j.beat(&hb(ServiceId::Camera, ServiceState::Running), t + 150 * MS);
        j.evaluate(t + 150 * MS);
        assert_eq!(
            (j.verdict().state, j.verdict().reason, j.verdict().source),
            (
                SafetyState::Stop,
                VerdictReason::StaleHeartbeat,
                Some(ServiceId::FrankaBridge)
            )
        );
        // A bridge that said it stops (SIGTERM: it brought the arm to rest): Hold.
        let mut j = judge();
        let t = run_healthy(&mut j, 0, 1000 * MS, 3);
        j.beat(&hb(ServiceId::FrankaBridge, ServiceState::Stopping), t);
        j.beat(&hb(ServiceId::Camera, ServiceState::Running), t + 150 * MS);
        j.evaluate(t + 150 * MS);
        assert_eq!(j.verdict().state, SafetyState::Hold);
        // A bridge that reports a fault: Stop.
        j.beat(
            &hb(ServiceId::FrankaBridge, ServiceState::Faulted),
            t + 160 * MS,
        );
        j.evaluate(t + 160 * MS);
        assert_eq!(
            (j.verdict().state, j.verdict().reason),
            (SafetyState::Stop, VerdictReason::BridgeFault)
        );
    }

    #[test]
    fn a_latched_stop_holds_through_healthy_cycles_until_the_operator_resets_it() {
        let mut j = judge();
        j.latched(VerdictReason::BridgeFault, Some(ServiceId::FrankaBridge));
        let t = run_healthy(&mut j, 0, 1000 * MS, 10);
        assert_eq!(
            (j.verdict().state, j.verdict().reason),
            (SafetyState::Stop, VerdictReason::BridgeFault)
        );
        j.operator_reset();
        assert_eq!(j.verdict().state, SafetyState::Hold);
        run_healthy(&mut j, 10, t, 3);
        assert_eq!(j.verdict().state, SafetyState::Run);
    }

    #[test]
    fn a_dropped_or_frozen_view_holds_until_healthy_cycles_return() {
        for flag in [view_flags::DROPPED, view_flags::FROZEN] {
            let mut j = judge();
            let t = run_healthy(&mut j, 0, 1000 * MS, 3);
            assert_eq!(j.verdict().state, SafetyState::Run);
            let mut stale = kp(3, t);
            stale.view_flags[1] = flag;
            j.on_keypoints(&stale, READ);
            sent(&mut j, &stale, t + 10 * MS);
            j.evaluate(t + 20 * MS);
            assert_eq!(j.verdict().state, SafetyState::Hold, "flag {flag}");
            assert_eq!(j.verdict().reason, VerdictReason::StaleCamera);
            assert_eq!(j.verdict().source, Some(ServiceId::Camera));
            // One good frame is not enough: the camera must deliver for a few cycles.
            let t = run_healthy(&mut j, 4, t + 50 * MS, 1);
            assert_eq!(j.verdict().state, SafetyState::Hold);
            run_healthy(&mut j, 5, t, 3);
            assert_eq!(j.verdict().state, SafetyState::Run);
        }
    }

    #[test]
    fn a_late_view_does_not_hold() {
        let mut j = judge();
        let t = run_healthy(&mut j, 0, 1000 * MS, 3);
        let mut late = kp(3, t);
        late.view_flags[0] = view_flags::LATE;
        j.on_keypoints(&late, READ);
        sent(&mut j, &late, t + 10 * MS);
        j.evaluate(t + 20 * MS);
        assert_eq!(j.verdict().state, SafetyState::Run);
    }

    fn cmd_flags(cycle: u64, flags: u32) -> TargetCommand {
        TargetCommand {
            flags,
            mac: [0; 16],
            ..cmd(cycle)
        }
    }

    fn heartbeats(j: &mut Judge, t: u64) {
        for s in SERVICES {
            j.beat(&hb(s, ServiceState::Running), t);
        }
    }

    #[test]
    fn every_cycle_ends_as_exactly_one_of_on_time_late_missed_or_rejected() {
        use shared_types::command_flags::{REJECTED, REJECTED_NON_FINITE};
        let mut j = judge();
        let t = run_healthy(&mut j, 0, 1000 * MS, 3);
        let before = j.counters;
        // Late, and judged before the watchdog's next evaluation: before, neither on time nor
        // missed.
        heartbeats(&mut j, t);
        j.on_keypoints(&kp(3, t), READ);
        j.on_command(&cmd(3), t + 170 * MS);
        j.evaluate(t + 171 * MS);
        assert_eq!(j.counters.cycles_late, before.cycles_late + 1);
        assert_eq!(j.verdict().state, SafetyState::Hold, "a late cycle holds");
        let t = t + 200 * MS;
        // Missed at the deadline (the arm holds then); its command coming after all makes
        // it late, counted once.
        heartbeats(&mut j, t);
        j.on_keypoints(&kp(4, t), READ);
        j.evaluate(t + 170 * MS);
        assert_eq!(j.counters.cycles_missed, before.cycles_missed + 1);
        j.on_command(&cmd(4), t + 180 * MS);
        j.on_command(&cmd(4), t + 190 * MS);
        assert_eq!(j.counters.cycles_missed, before.cycles_missed);
        assert_eq!(j.counters.cycles_late, before.cycles_late + 2);
        // Missed for good: no command ever.
        let t = t + 200 * MS;
        heartbeats(&mut j, t);
        j.on_keypoints(&kp(5, t), READ);
        j.evaluate(t + 170 * MS);
        assert_eq!(j.counters.cycles_missed, before.cycles_missed + 1);
        let c = j.counters;
        let ended = |c: JudgeCounters| {
            c.cycles_on_time + c.cycles_late + c.cycles_missed + c.cycles_rejected
        };
        assert_eq!(ended(c), 6, "{c:?}");
        // A policy sending NaN forever: every cycle rejected, Hold, and a Stop once three in a
        // row are (before: counted on time, and the watchdog said Run).
        let mut j = judge();
        let mut t = run_healthy(&mut j, 0, 1000 * MS, 3);
        for c in 3..6 {
            heartbeats(&mut j, t);
            j.on_keypoints(&kp(c, t), READ);
            j.on_command(&cmd_flags(c, REJECTED | REJECTED_NON_FINITE), t + 20 * MS);
            j.evaluate(t + 30 * MS);
            if c == 3 {
                assert_eq!(j.verdict().state, SafetyState::Hold);
            }
            t += 50 * MS;
        }
        assert_eq!(j.counters.cycles_rejected, 3);
        assert_eq!(
            j.counters.cycles_on_time, 3,
            "only the healthy cycles before"
        );
        assert_eq!(j.verdict().state, SafetyState::Stop);
    }

    #[test]
    fn a_second_process_speaking_for_a_service_is_ignored_until_the_first_has_ended() {
        // Before, any process could heartbeat for any service: a paused camera looked alive
        // while another process beat in its name.
        let mut j = judge();
        let t = run_healthy(&mut j, 0, 1000 * MS, 3);
        assert_eq!(j.verdict().state, SafetyState::Run);
        let other = Heartbeat {
            pid: 2,
            epoch: 2,
            ..hb(ServiceId::Camera, ServiceState::Running)
        };
        // The camera (pid 1) is paused: its beats stop, the other process keeps beating.
        let mut now = t;
        for _ in 0..10 {
            now += 20 * MS;
            let alive = |pid: u32| pid == 1 || pid == 2;
            assert_eq!(
                j.on_heartbeat(&other, now, alive),
                Beating::Impostor(ServiceId::Camera)
            );
            j.beat(&hb(ServiceId::FrankaBridge, ServiceState::Running), now);
            j.evaluate(now);
        }
        assert_eq!(j.verdict().state, SafetyState::Hold);
        assert_eq!(j.verdict().reason, VerdictReason::StaleHeartbeat);
        assert_eq!(j.counters.impostor_beats, 10);
        // Once pid 1 has ended, the same heartbeat is a restart of the camera.
        let dead = |pid: u32| pid != 1;
        assert_eq!(
            j.on_heartbeat(&other, now, dead),
            Beating::Restarted(ServiceId::Camera)
        );
        assert_eq!(j.counters.restarts, 1);
        assert_eq!(j.beat(&other, now + 20 * MS), Beating::Taken);
    }

    #[test]
    fn a_restarted_camera_counting_from_1_again_is_judged_by_its_own_epoch() {
        let mut j = judge();
        let t = run_healthy(&mut j, 500, 1000 * MS, 3);
        assert_eq!(j.verdict().state, SafetyState::Run);
        // Cycle 502 of the old camera is in flight when it dies; the new one counts from 1.
        heartbeats(&mut j, t);
        j.on_keypoints(&kp(502, t), READ);
        let new = |c: u64, at: u64| {
            let mut k = kp(c, at);
            k.stamps.cycle_epoch = 7;
            k
        };
        j.on_keypoints(&new(1, t + 10 * MS), READ);
        assert_eq!(j.counters.restarts, 1);
        // The old camera's command for its own cycle 1 (long judged) closes nothing new.
        let before = j.counters;
        j.on_command(&cmd(1), t + 20 * MS);
        assert_eq!(j.counters, before);
        sent(&mut j, &new(1, t + 10 * MS), t + 30 * MS);
        assert_eq!(j.counters.cycles_on_time, before.cycles_on_time + 1);
        // The dead camera's cycle in flight is missed at its deadline, not forgotten.
        j.evaluate(t + 200 * MS);
        assert_eq!(j.counters.cycles_missed, before.cycles_missed + 1);
    }

    #[test]
    fn a_watchdog_held_up_judges_the_cycles_by_their_commands_stamps() {
        // Before, a watchdog paused for a second judged every cycle of that second late when
        // it resumed (at its own receipt), and stopped a pipeline that had kept time.
        let mut j = judge();
        let mut t = run_healthy(&mut j, 0, 1000 * MS, 3);
        let resumed = t + 1000 * MS;
        for c in 3..9 {
            let k = kp(c, t);
            j.on_keypoints(&k, READ);
            let c = command_for(&k, t + 30 * MS);
            j.on_command(&c, resumed);
            j.on_robot_state(&accepted(&c, t + 31 * MS));
            t += 167 * MS;
        }
        heartbeats(&mut j, resumed);
        j.evaluate(resumed);
        assert_eq!(j.counters.cycles_on_time, 9);
        assert_eq!(j.counters.cycles_late, 0);
        assert_eq!(j.verdict().state, SafetyState::Run);
        // Held up past the robot state's buffer: of six cycles' acceptances only the last
        // state is left (its seq jumped). The others are judged by their send stamps, not
        // taken as refused.
        let resumed = t + 1000 * MS;
        let mut last = None;
        for c in 9..15 {
            let k = kp(c, t);
            j.on_keypoints(&k, READ);
            let sent = command_for(&k, t + 30 * MS);
            j.on_command(&sent, resumed);
            last = Some(sent);
            t += 167 * MS;
        }
        let mut state = accepted(&last.unwrap(), t - 137 * MS);
        state.seq = 100;
        j.on_robot_state(&state);
        heartbeats(&mut j, resumed);
        j.evaluate(resumed);
        assert_eq!(j.counters.cycles_on_time, 15, "{:?}", j.counters);
        assert_eq!(j.counters.cycles_missed, 0);
        assert_eq!(j.verdict().state, SafetyState::Run);
    }

    #[test]
    fn cycles_missed_while_a_silent_service_holds_the_arm_do_not_stop_it() {
        // A controller paused for a second: its heartbeat goes stale (Hold), and the cycles
        // of that second get no command. Before, they counted as misses in a row: a Stop.
        let mut j = judge();
        let mut t = run_healthy(&mut j, 0, 1000 * MS, 3);
        for c in 3..9 {
            // The camera (SERVICES' other one) goes silent; the bridge beats on.
            j.beat(&hb(ServiceId::FrankaBridge, ServiceState::Running), t);
            j.on_keypoints(&kp(c, t), READ);
            j.evaluate(t + 150 * MS);
            j.evaluate(t + 170 * MS);
            t += 167 * MS;
        }
        assert!(j.counters.cycles_missed >= 5, "{:?}", j.counters);
        assert_eq!(j.verdict().state, SafetyState::Hold);
        assert_eq!(j.verdict().reason, VerdictReason::StaleHeartbeat);
        // It continues: Run again after healthy cycles, no Stop.
        run_healthy(&mut j, 9, t, 4);
        assert_eq!(j.verdict().state, SafetyState::Run);
    }

    #[test]
    fn a_cycle_the_tracker_never_published_is_missed() {
        // Before, a cycle frame the tracker dropped (a full input queue, no robot state at its
        // capture) was never opened: judged neither on time nor missed.
        let mut j = judge();
        let t = run_healthy(&mut j, 0, 1000 * MS, 3);
        let before = j.counters;
        heartbeats(&mut j, t);
        j.on_keypoints(&kp(5, t), READ); // 3 and 4 never came
        sent(&mut j, &kp(5, t), t + 20 * MS);
        j.evaluate(t + 30 * MS);
        assert_eq!(j.counters.cycles_missed, before.cycles_missed + 2);
        assert_eq!(j.counters.cycles_on_time, before.cycles_on_time + 1);
        assert_eq!(j.verdict().state, SafetyState::Hold);
        // A new camera (epoch) counts from 1 again: no gap.
        let mut k = kp(1, t + 100 * MS);
        k.stamps.cycle_epoch = 9;
        j.on_keypoints(&k, READ);
        assert_eq!(j.counters.cycles_missed, before.cycles_missed + 2);
    }

    #[test]
    fn a_seventeenth_cycle_in_flight_is_judged_not_dropped() {
        let mut j = judge();
        let t = 1000 * MS;
        heartbeats(&mut j, t);
        for c in 0..=CYCLES_IN_FLIGHT as u64 {
            j.on_keypoints(&kp(c, t + c * MS), READ);
        }
        // The oldest went out as missed to make room; the newest is in flight and on time.
        assert_eq!(j.counters.cycles_missed, 1);
        let newest = CYCLES_IN_FLIGHT as u64;
        sent(&mut j, &kp(newest, t + newest * MS), t + 40 * MS);
        assert_eq!(j.counters.cycles_on_time, 1);
    }

    #[test]
    fn a_tracker_that_never_found_the_objects_holds() {
        let mut j = judge();
        let t = run_healthy(&mut j, 0, 1000 * MS, 3);
        assert_eq!(j.verdict().state, SafetyState::Run);
        for s in SERVICES {
            j.beat(&hb(s, ServiceState::Running), t);
        }
        let mut frame = kp(3, t);
        frame.tracking = TrackingStatus::Initialising as u32;
        j.on_keypoints(&frame, READ);
        j.evaluate(t + 10 * MS);
        assert_eq!(
            (j.verdict().state, j.verdict().reason),
            (SafetyState::Hold, VerdictReason::TrackingLost)
        );
    }

    #[test]
    fn tracking_loss_holds_until_healthy_cycles_return() {
        let mut j = judge();
        let t = run_healthy(&mut j, 0, 1000 * MS, 3);
        let mut lost = kp(3, t);
        lost.tracking = TrackingStatus::Lost as u32;
        j.on_keypoints(&lost, READ);
        sent(&mut j, &lost, t + 10 * MS);
        j.evaluate(t + 20 * MS);
        assert_eq!(j.verdict().reason, VerdictReason::TrackingLost);
        run_healthy(&mut j, 4, t + 50 * MS, 3);
        assert_eq!(j.verdict().state, SafetyState::Run);
    }

    #[test]
    fn a_command_the_bridge_never_accepts_is_missed_and_holds() {
        // Before, the watchdog judged at the controller's send stamp: a bridge that refused
        // or never got the command (stalled, its envelope) was a cycle on time, and Run.
        let mut j = judge();
        let t = run_healthy(&mut j, 0, 1000 * MS, 3);
        let before = j.counters;
        heartbeats(&mut j, t);
        let k = kp(3, t);
        j.on_keypoints(&k, READ);
        j.on_command(&command_for(&k, t + 20 * MS), t + 20 * MS);
        // Past the deadline, within the report's allowance: still in flight.
        heartbeats(&mut j, t + 170 * MS);
        j.evaluate(t + 175 * MS);
        assert_eq!(j.counters.cycles_missed, before.cycles_missed);
        assert_eq!(j.verdict().state, SafetyState::Run);
        j.evaluate(t + 183 * MS);
        assert_eq!(j.counters.cycles_missed, before.cycles_missed + 1);
        assert_eq!(j.counters.cycles_on_time, before.cycles_on_time);
        assert_eq!(j.verdict().state, SafetyState::Hold);
    }

    #[test]
    fn the_bridges_acceptance_stamp_judges_the_cycle() {
        let mut j = judge();
        let t = run_healthy(&mut j, 0, 1000 * MS, 3);
        let before = j.counters;
        heartbeats(&mut j, t);
        // Sent in time, reported within the allowance, accepted in time: on time.
        let k = kp(3, t);
        j.on_keypoints(&k, READ);
        let c = command_for(&k, t + 160 * MS);
        j.on_command(&c, t + 160 * MS);
        j.evaluate(t + 170 * MS);
        j.on_robot_state(&accepted(&c, t + 166 * MS));
        assert_eq!(j.counters.cycles_on_time, before.cycles_on_time + 1);
        // Sent in time, accepted after the deadline: late, and the arm holds.
        let t = t + 200 * MS;
        heartbeats(&mut j, t);
        let k = kp(4, t);
        j.on_keypoints(&k, READ);
        let c = command_for(&k, t + 160 * MS);
        j.on_command(&c, t + 160 * MS);
        j.on_robot_state(&accepted(&c, t + 170 * MS));
        j.evaluate(t + 171 * MS);
        assert_eq!(j.counters.cycles_late, before.cycles_late + 1);
        assert_eq!(j.verdict().state, SafetyState::Hold);
        // Passed over: the bridge accepted the next cycle's command, never this one's.
        let t = t + 200 * MS;
        heartbeats(&mut j, t);
        let (k5, k6) = (kp(5, t), kp(6, t + 100 * MS));
        j.on_keypoints(&k5, READ);
        j.on_command(&command_for(&k5, t + 20 * MS), t + 20 * MS);
        j.on_keypoints(&k6, READ);
        let c6 = command_for(&k6, t + 120 * MS);
        j.on_command(&c6, t + 120 * MS);
        j.on_robot_state(&accepted(&c6, t + 121 * MS));
        assert_eq!(j.counters.cycles_missed, before.cycles_missed + 1);
        assert_eq!(j.counters.cycles_on_time, before.cycles_on_time + 2);
        // A report that came past the allowance: missed at the time, late once it came.
        let t = t + 300 * MS;
        heartbeats(&mut j, t);
        let k = kp(7, t);
        j.on_keypoints(&k, READ);
        let c = command_for(&k, t + 20 * MS);
        j.on_command(&c, t + 20 * MS);
        j.evaluate(t + 190 * MS);
        assert_eq!(j.counters.cycles_missed, before.cycles_missed + 2);
        j.on_robot_state(&accepted(&c, t + 21 * MS));
        assert_eq!(j.counters.cycles_missed, before.cycles_missed + 1);
        assert_eq!(j.counters.cycles_late, before.cycles_late + 2);
        let c = j.counters;
        let ended = c.cycles_on_time + c.cycles_late + c.cycles_missed + c.cycles_rejected;
        assert_eq!(ended, 8, "every cycle ended once: {c:?}");
    }
}
