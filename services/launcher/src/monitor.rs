//! What the launcher sees of a running deployment over iceoryx2: every service's heartbeat (for
//! the status lines), every TargetCommand (the latency breakdown of each cycle), the bridge's
//! RobotState (the last hop), and the watchdog's verdicts (time in Run / Hold / Stop).

use std::collections::BTreeMap;
use std::time::Instant;

use hdrhistogram::Histogram;
use pp_runtime::ipc::{FrameSubscriber, Ipc};
use pp_runtime::{Result, clock::elapsed_ns};
use shared_types::{
    Heartbeat, RobotState, SafetyState, SafetyVerdict, ServiceId, TargetCommand, command_flags,
};

/// One latency histogram in microseconds.
pub struct Latency(pub Histogram<u64>);

impl Latency {
    fn new() -> Self {
        Latency(Histogram::new_with_bounds(1, 60_000_000, 3).expect("valid histogram bounds"))
    }

    fn record_ns(&mut self, ns: u64) {
        if ns > 0 {
            let _ = self.0.record((ns / 1000).max(1));
        }
    }
}

/// Stages of a cycle, in order: capture to camera publish, then each service's part.
pub const STAGES: [&str; 6] = [
    "camera",
    "tracker",
    "policy",
    "controller",
    "bridge",
    "capture->command",
];

/// The launcher's subscriptions; their listeners wake its WaitSet.
pub struct Monitor {
    heartbeats: FrameSubscriber<Heartbeat>,
    commands: FrameSubscriber<TargetCommand>,
    robot: FrameSubscriber<RobotState>,
    verdicts: FrameSubscriber<SafetyVerdict>,
}

impl Monitor {
    pub fn new(ipc: &Ipc) -> Result<Self> {
        Ok(Monitor {
            heartbeats: ipc.subscriber()?,
            commands: ipc.subscriber()?,
            robot: ipc.subscriber()?,
            verdicts: ipc.subscriber()?,
        })
    }

    pub fn listeners(
        &self,
    ) -> [&iceoryx2::port::listener::Listener<pp_runtime::ipc::IpcService>; 4] {
        [
            self.heartbeats.listener(),
            self.commands.listener(),
            self.robot.listener(),
            self.verdicts.listener(),
        ]
    }
}

/// Cycles and verdict changes kept for the report's plots: about 100 minutes at 6 Hz, the
/// room taken at start (later ones are counted, not kept).
pub const TIMELINE_CYCLES: usize = 36_000;
const TIMELINE_VERDICTS: usize = 4_096;

/// The run over time: each accepted command's stage latencies, and each verdict change.
pub struct Timeline {
    started: Instant,
    /// (seconds since start, milliseconds per stage as in [`STAGES`], the bridge's left out:
    /// it comes later, with the robot state).
    pub cycles: Vec<(f32, [f32; 6])>,
    /// (seconds since start, the new state).
    pub verdicts: Vec<(f32, u32)>,
    /// Each verdict that changed the state, as the watchdog stamped it (its host's clock).
    pub verdict_changes: Vec<SafetyVerdict>,
    pub not_kept: u64,
}

impl Timeline {
    fn new(started: Instant) -> Timeline {
        Timeline {
            started,
            cycles: Vec::with_capacity(TIMELINE_CYCLES),
            verdicts: Vec::with_capacity(TIMELINE_VERDICTS),
            verdict_changes: Vec::with_capacity(TIMELINE_VERDICTS),
            not_kept: 0,
        }
    }

    fn at(&self, now: Instant) -> f32 {
        (now - self.started).as_secs_f32()
    }
}

/// What the launcher learnt from the subscriptions.
pub struct Observed {
    pub timeline: Timeline,
    pub last_beat: BTreeMap<u32, (Heartbeat, Instant)>,
    pub stages: Vec<Latency>,
    pub commands_total: u64,
    pub commands_rejected: u64,
    pub commands_clamped: u64,
    last_bridge_seq: u64,
    pub verdict: Option<SafetyVerdict>,
    /// Seconds spent in Run, Hold, Stop (index = state), sampled at every poll.
    pub time_in_state_s: [f64; 3],
    last_poll: Option<Instant>,
    pub stops: u64,
}

impl Observed {
    pub fn new() -> Self {
        Observed {
            timeline: Timeline::new(Instant::now()),
            last_beat: BTreeMap::new(),
            stages: STAGES.iter().map(|_| Latency::new()).collect(),
            commands_total: 0,
            commands_rejected: 0,
            commands_clamped: 0,
            last_bridge_seq: 0,
            verdict: None,
            time_in_state_s: [0.0; 3],
            last_poll: None,
            stops: 0,
        }
    }

    /// Reads everything pending on `m`.
    pub fn poll(&mut self, m: &Monitor, now: Instant) -> Result<()> {
        let beats = &mut self.last_beat;
        m.heartbeats.drain(|hb| {
            beats.insert(hb.service, (*hb, now));
        })?;
        let t = self.timeline.at(now);
        let (stages, total, rejected, clamped, timeline) = (
            &mut self.stages,
            &mut self.commands_total,
            &mut self.commands_rejected,
            &mut self.commands_clamped,
            &mut self.timeline,
        );
        m.commands.drain(|c| {
            *total += 1;
            if c.flags & command_flags::REJECTED != 0 {
                *rejected += 1;
                return; // a rejected cycle's timing says nothing about the pipeline's speed
            }
            if c.flags != 0 {
                *clamped += 1;
            }
            let s = &c.stamps;
            let captured = s.t_capture_latest_ns();
            stages[0].record_ns(elapsed_ns(captured, s.t_camera_publish_ns));
            stages[1].record_ns(elapsed_ns(s.t_camera_publish_ns, s.t_tracked_ns));
            stages[2].record_ns(elapsed_ns(s.t_tracked_ns, s.t_action_ns));
            stages[3].record_ns(elapsed_ns(s.t_action_ns, s.t_command_ns));
            stages[5].record_ns(elapsed_ns(captured, s.t_command_ns));
            let ms = |a, b| elapsed_ns(a, b) as f32 / 1e6;
            let cycle = [
                ms(captured, s.t_camera_publish_ns),
                ms(s.t_camera_publish_ns, s.t_tracked_ns),
                ms(s.t_tracked_ns, s.t_action_ns),
                ms(s.t_action_ns, s.t_command_ns),
                f32::NAN,
                ms(captured, s.t_command_ns),
            ];
            if timeline.cycles.len() < TIMELINE_CYCLES {
                timeline.cycles.push((t, cycle));
            } else {
                timeline.not_kept += 1;
            }
        })?;
        let (stages, last_seq) = (&mut self.stages, &mut self.last_bridge_seq);
        m.robot.drain(|r| {
            if r.last_command_seq > *last_seq {
                *last_seq = r.last_command_seq;
                let s = &r.last_command_stamps;
                stages[4].record_ns(elapsed_ns(s.t_command_ns, s.t_bridge_ns));
            }
        })?;
        if let Some(last) = self.last_poll
            && let Some(v) = &self.verdict
        {
            let i = (v.state as usize).min(2);
            self.time_in_state_s[i] += (now - last).as_secs_f64();
        }
        self.last_poll = Some(now);
        let (verdict, stops, timeline) = (&mut self.verdict, &mut self.stops, &mut self.timeline);
        m.verdicts.drain(|v| {
            let changed = verdict.is_none_or(|old| old.state != v.state);
            if v.state == SafetyState::Stop as u32 && changed {
                *stops += 1;
            }
            if changed {
                if timeline.verdicts.len() < TIMELINE_VERDICTS {
                    timeline.verdicts.push((t, v.state));
                    timeline.verdict_changes.push(*v);
                } else {
                    timeline.not_kept += 1;
                }
            }
            *verdict = Some(*v);
        })?;
        Ok(())
    }

    pub fn beat_of(&self, id: ServiceId) -> Option<&(Heartbeat, Instant)> {
        self.last_beat.get(&(id as u32))
    }
}

impl Default for Observed {
    fn default() -> Self {
        Self::new()
    }
}
