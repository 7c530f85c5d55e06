//! `pp-watchdog`: Heartbeats + KeypointFrames + TargetCommands -> SafetyVerdict.

use std::time::Duration;

use pp_runtime::ipc::{FramePublisher, FrameSubscriber};
use pp_runtime::latch::{StopLatch, StopRecord, now_unix_s};
use pp_runtime::{
    Beats, Health, Next, Result, ServiceSection, Task, Wakes, Woke, exit_on_error, monotonic_ns,
    serve,
};
use pp_watchdog::{Beating, Judge, WatchdogConfig};
use shared_types::{
    Epoch, Heartbeat, KeypointFrame, RobotState, SafetyState, SafetyVerdict, ServiceCounters,
    ServiceId, ServiceState, TargetCommand, VerdictReason,
};

fn main() {
    exit_on_error(ServiceId::Watchdog, run);
}

fn run() -> Result<()> {
    let (ctx, cfg) = pp_runtime::start::<WatchdogConfig>(ServiceId::Watchdog)?;
    let mut judge = Judge::new(cfg.limits(ctx.deployment.cycle_deadline));
    // A Stop outlives this process: one latched before it started stands until the operator
    // resets it (`pointpolicy reset`), whatever the services say meanwhile.
    let latch = StopLatch::of(&ctx.deployment);
    let mut latched_on_disk = false;
    if let Some(r) = latch.read() {
        judge.latched(
            reason_named(&r.reason),
            r.source.as_deref().and_then(ServiceId::from_name),
        );
        latched_on_disk = true;
        tracing::warn!(reason = %r.reason, by = %r.by, latch = %latch.path().display(),
            "starting in Stop: a Stop is latched (pointpolicy reset clears it)");
    }
    let inputs = Inputs {
        heartbeats: ctx.ipc.subscriber()?,
        keypoints: ctx.ipc.subscriber()?,
        commands: ctx.ipc.subscriber()?,
        robot: ctx.ipc.subscriber()?,
    };
    let mut watchdog = Watchdog {
        judge,
        latch,
        latched_on_disk,
        out: ctx.ipc.publisher()?,
        epoch: ctx.epoch,
        verdict_period: Duration::from_secs_f64(1.0 / cfg.verdict_hz),
        seq: 0,
        warned_unknown: false,
        warned_impostor: false,
    };
    serve(&ctx, cfg.realtime(), &inputs, &mut watchdog)?;
    Ok(())
}

struct Inputs {
    heartbeats: FrameSubscriber<Heartbeat>,
    keypoints: FrameSubscriber<KeypointFrame>,
    commands: FrameSubscriber<TargetCommand>,
    /// The bridge's acceptance of each command (read at every wake-up, not a wake-up of its
    /// own: the verdict tick comes often enough).
    robot: FrameSubscriber<RobotState>,
}

#[derive(Clone, Copy, PartialEq)]
enum Wake {
    Input,
    Verdict,
}

struct Watchdog {
    judge: Judge,
    latch: StopLatch,
    /// Whether this Stop is on disk (written once, at the Stop).
    latched_on_disk: bool,
    out: FramePublisher<SafetyVerdict>,
    epoch: Epoch,
    verdict_period: Duration,
    seq: u64,
    warned_unknown: bool,
    warned_impostor: bool,
}

impl Watchdog {
    fn on_heartbeat(&mut self, hb: &Heartbeat, now: u64) {
        match self.judge.on_heartbeat(hb, now, pp_runtime::process_alive) {
            Beating::Taken => {}
            Beating::Restarted(s) => {
                tracing::warn!(service = s.as_str(), pid = hb.pid, "a restarted service")
            }
            Beating::Impostor(s) if !self.warned_impostor => {
                self.warned_impostor = true;
                tracing::error!(
                    service = s.as_str(),
                    pid = hb.pid,
                    "a second process heartbeats for a service that runs: ignored (counted)"
                );
            }
            Beating::Impostor(_) => {}
            Beating::UnknownService if !self.warned_unknown => {
                self.warned_unknown = true;
                tracing::warn!(
                    service = hb.service,
                    pid = hb.pid,
                    "a heartbeat of an unknown service id: ignored"
                );
            }
            Beating::UnknownService => {}
        }
    }

    fn publish_verdict(&mut self) -> Result<()> {
        let v = self.judge.verdict();
        self.seq += 1;
        self.out.publish(&SafetyVerdict {
            seq: self.seq,
            epoch: self.epoch,
            t_ns: monotonic_ns(),
            cycle_id: v.cycle_id,
            state: v.state as u32,
            reason: v.reason as u32,
            source: v.source.map(|s| s as u32).unwrap_or(0),
            _reserved: 0,
        })
    }

    /// Written once the Stop is published: the fsyncs take milliseconds, which must not delay
    /// the verdict; a Stop is rare.
    fn latch_stop(&mut self) {
        let v = self.judge.verdict();
        let record = StopRecord {
            reason: format!("{:?}", v.reason),
            source: v.source.map(|s| s.as_str().to_owned()),
            cycle_id: v.cycle_id,
            unix_s: now_unix_s(),
            by: format!("watchdog (pid {})", std::process::id()),
        };
        match self.latch.latch(&record) {
            Ok(()) => self.latched_on_disk = true,
            Err(e) => tracing::error!(error = %e, latch = %self.latch.path().display(),
                "could not latch the Stop on disk: it holds until this watchdog ends"),
        }
    }
}

impl Task for Watchdog {
    type Inputs = Inputs;
    type Wake = Wake;

    fn wakes<'i>(&self, inputs: &'i Inputs, wakes: &mut Wakes<'i, Wake>) {
        wakes.frames(&inputs.heartbeats, Wake::Input);
        wakes.frames(&inputs.keypoints, Wake::Input);
        wakes.frames(&inputs.commands, Wake::Input);
        wakes.every(self.verdict_period, "verdict", Wake::Verdict);
    }

    fn on_wake(&mut self, inputs: &Inputs, woke: Woke<Wake>, _: &mut Beats) -> Result<Next> {
        let now = monotonic_ns();
        // Every input is read at every wake-up, whichever woke it: the judgement below must
        // see every command that has come, or a cycle whose command is queued behind a
        // heartbeat would be judged missed.
        inputs.heartbeats.drain(|hb| self.on_heartbeat(hb, now))?;
        inputs.keypoints.drain(|kp| self.judge.on_keypoints(kp))?;
        inputs.commands.drain(|c| self.judge.on_command(c, now))?;
        inputs.robot.drain(|r| self.judge.on_robot_state(r))?;
        let changed = self.judge.evaluate(monotonic_ns());
        if changed {
            let v = self.judge.verdict();
            tracing::warn!(state = ?v.state, reason = ?v.reason, source = ?v.source, "verdict");
        }
        if changed || woke.is(Wake::Verdict) {
            self.publish_verdict()?;
        }
        if changed && self.judge.verdict().state == SafetyState::Stop && !self.latched_on_disk {
            self.latch_stop();
        }
        if woke == Woke::Heartbeat && self.latched_on_disk && !self.latch.is_latched() {
            self.latched_on_disk = false;
            self.judge.operator_reset();
            tracing::warn!("the Stop latch was reset: Hold until every service is healthy");
        }
        Ok(Next::Wait)
    }

    fn health(&self) -> Health {
        let state = if self.judge.verdict().state == SafetyState::Stop {
            ServiceState::Degraded
        } else {
            ServiceState::Running
        };
        Health::of(
            state,
            self.judge.verdict().cycle_id,
            service_counters(&self.judge),
        )
    }
}

/// The cycles' accounting (JudgeCounters) as a heartbeat's: on time, rejected, and late or
/// missed; `clamped` carries the Holds.
fn service_counters(judge: &Judge) -> ServiceCounters {
    let c = judge.counters;
    ServiceCounters {
        handled: c.cycles_on_time,
        rejected: c.cycles_rejected,
        clamped: c.holds,
        late: c.cycles_late + c.cycles_missed,
        resyncs: c.restarts,
    }
}

/// The verdict reason a latch file names (its `Debug` name); one this build does not know,
/// or an unreadable file, is an operator's Stop.
fn reason_named(name: &str) -> VerdictReason {
    (0..32u32)
        .filter_map(|i| VerdictReason::try_from(i).ok())
        .find(|r| format!("{r:?}") == name)
        .unwrap_or(VerdictReason::OperatorStop)
}
