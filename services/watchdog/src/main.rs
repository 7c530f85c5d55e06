//! `pp-watchdog`: Heartbeats + KeypointFrames + TargetCommands -> SafetyVerdict.

#![forbid(unsafe_code)]

use std::time::Duration;

use pp_runtime::ipc::{FramePublisher, FrameSubscriber};
use pp_runtime::latch::StopRecord;
use pp_runtime::{
    Beats, Health, Next, Result, ServiceSection, StopReason, Task, Wakes, Woke, exit_on_error,
    monotonic_ns, serve,
};
use pp_safety::{LatchSeen, StopKeeper};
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
    let limits = cfg.limits(ctx.deployment.cycle_deadline);
    let expected = limits.expected.clone();
    let mut judge = Judge::new(limits);
    // A Stop outlives this process: one latched before it started stands until the operator
    // resets it (`pointpolicy reset`), whatever the services say meanwhile.
    let (stop, latched) = StopKeeper::open(&ctx.deployment, ServiceId::Watchdog);
    if latched {
        take_latched(&mut judge, &stop);
    }
    let inputs = Inputs {
        heartbeats: ctx.ipc.subscriber()?,
        keypoints: ctx.ipc.subscriber()?,
        commands: ctx.ipc.subscriber()?,
        robot: ctx.ipc.subscriber()?,
    };
    // Its verdicts are signed: nothing but this process can write a Run the bridge believes.
    let key = pp_runtime::auth::load_key(&ctx.deployment, ServiceId::Watchdog)?;
    // And it judges by signed heartbeats only: each service's key, by its id (those of the
    // services it watches are required; another's heartbeats without a key are ignored).
    let mut beat_keys = vec![None; ServiceId::ALL.len() + 1];
    for id in ServiceId::ALL {
        beat_keys[id as usize] = match pp_runtime::auth::load_key(&ctx.deployment, id) {
            Ok(k) => Some(k),
            Err(e) if expected.contains(&id) || id == ServiceId::Watchdog => return Err(e.into()),
            Err(_) => None,
        };
    }
    // A service of another host (its heartbeats come through the gateway) has a process id of
    // that host: whether it lives cannot be asked here.
    let mut remote = vec![false; ServiceId::ALL.len() + 1];
    if let Some(t) = &ctx.deployment.topology {
        for id in ServiceId::ALL {
            remote[id as usize] = t.host_of(id).is_some_and(|h| h != t.local);
        }
    }
    let mut watchdog = Watchdog {
        remote,
        key,
        beat_keys,
        beat_seqs: vec![None; ServiceId::ALL.len() + 1],
        warned_unsigned: false,
        judge,
        stop,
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
    key: pp_runtime::auth::Key,
    /// Each service's key, by its id.
    beat_keys: Vec<Option<pp_runtime::auth::Key>>,
    /// Each service's last heartbeat `(epoch, seq)`: a replayed one is refused.
    beat_seqs: Vec<Option<(shared_types::Epoch, u64)>>,
    /// By service id: the service runs on another host.
    remote: Vec<bool>,
    warned_unsigned: bool,
    judge: Judge,
    stop: StopKeeper,
    out: FramePublisher<SafetyVerdict>,
    epoch: Epoch,
    verdict_period: Duration,
    seq: u64,
    warned_unknown: bool,
    warned_impostor: bool,
}

impl Watchdog {
    fn on_heartbeat(&mut self, hb: &Heartbeat, now: u64) {
        let id = hb.service as usize;
        let key = self.beat_keys.get(id).and_then(|k| k.as_ref());
        let replayed = matches!(self.beat_seqs.get(id),
            Some(Some((epoch, seq))) if *epoch == hb.epoch && hb.seq <= *seq);
        if !key.is_some_and(|k| k.verify(hb)) || replayed {
            // Not the service's own (another process wrote it, or a service of no key), or a
            // copy of an old one: as if it never came.
            self.judge.counters.distrusted += 1;
            if !self.warned_unsigned {
                self.warned_unsigned = true;
                tracing::error!(
                    service = hb.service,
                    pid = hb.pid,
                    replayed,
                    "a heartbeat not signed by its service, or replayed: ignored (counted)"
                );
            }
            return;
        }
        self.beat_seqs[id] = Some((hb.epoch, hb.seq));
        let remote = self.remote.get(id).copied().unwrap_or(false);
        let alive = |pid: u32| !remote && pp_runtime::process_alive(pid);
        match self.judge.on_heartbeat(hb, now, alive) {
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
        self.publish(v.state, v.reason, v.source, v.cycle_id)
    }

    fn publish(
        &mut self,
        state: SafetyState,
        reason: VerdictReason,
        source: Option<ServiceId>,
        cycle_id: u64,
    ) -> Result<()> {
        self.seq += 1;
        let mut v = SafetyVerdict {
            seq: self.seq,
            epoch: self.epoch,
            t_ns: monotonic_ns(),
            cycle_id,
            state: state as u32,
            reason: reason as u32,
            source: source.map(|s| s as u32).unwrap_or(0),
            _reserved: 0,
            mac: [0; 16],
        };
        self.key.sign(&mut v);
        self.out.publish(&v)
    }

    /// Written once the Stop is published: the fsyncs take milliseconds, which must not delay
    /// the verdict; a Stop is rare.
    fn latch_stop(&mut self) {
        let v = self.judge.verdict();
        let reason = format!("{:?}", v.reason);
        self.stop.stop(&reason, v.source, v.cycle_id);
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
        // Frames stamped by their publishers are judged at their own reading of the clock:
        // one taken before the drain would make a frame published meanwhile look stamped in
        // the future.
        inputs.heartbeats.drain(|hb| self.on_heartbeat(hb, now))?;
        inputs
            .keypoints
            .drain(|kp| self.judge.on_keypoints(kp, monotonic_ns()))?;
        inputs
            .commands
            .drain(|c| self.judge.on_command(c, monotonic_ns()))?;
        inputs.robot.drain(|r| self.judge.on_robot_state(r))?;
        let changed = self.judge.evaluate(monotonic_ns());
        if changed {
            let v = self.judge.verdict();
            tracing::warn!(state = ?v.state, reason = ?v.reason, source = ?v.source, "verdict");
        }
        if changed || woke.is(Wake::Verdict) {
            self.publish_verdict()?;
        }
        let stopped = self.judge.verdict().state == SafetyState::Stop;
        if changed && stopped {
            self.latch_stop();
        }
        if woke == Woke::Heartbeat {
            // One `stat` at the heartbeat rate: the operator's reset ends the Stop; a Stop
            // latched by another service (the bridge's robot fault, a controller that saw the
            // last watchdog die) is this watchdog's too.
            match self.stop.on_heartbeat() {
                LatchSeen::Clear if stopped => {
                    self.judge.operator_reset();
                    tracing::warn!("the Stop latch was reset: Hold until every service is healthy");
                }
                LatchSeen::Stopped if !stopped => {
                    take_latched(&mut self.judge, &self.stop);
                    self.publish_verdict()?;
                }
                _ => {}
            }
        }
        Ok(Next::Wait)
    }

    fn health(&self) -> Health {
        let state = if self.judge.verdict().state == SafetyState::Stop {
            ServiceState::Degraded
        } else {
            ServiceState::Running
        };
        Health {
            fault: self.stop.fault(),
            ..Health::of(
                state,
                self.judge.verdict().cycle_id,
                service_counters(&self.judge),
            )
        }
    }

    /// The last verdict says the watchdog stops on purpose: its successor is no restart to
    /// the bridge and the controller (a Stop stays a Stop).
    fn finish(&mut self, _inputs: &Inputs, _reason: StopReason) -> Result<()> {
        let v = self.judge.verdict();
        let state = match v.state {
            SafetyState::Stop => SafetyState::Stop,
            _ => SafetyState::Hold,
        };
        self.publish(state, VerdictReason::WatchdogStopping, None, v.cycle_id)
    }
}

/// Goes to the Stop the latch holds (the watchdog's own from before, or another service's).
fn take_latched(judge: &mut Judge, stop: &StopKeeper) {
    let r = stop.latch().latched().unwrap_or_else(|| StopRecord {
        reason: "OperatorStop".into(),
        source: None,
        cycle_id: shared_types::NO_CYCLE,
        unix_s: 0.0,
        by: "unknown".into(),
    });
    tracing::warn!(reason = %r.reason, by = %r.by, "a Stop is latched: Stop");
    judge.latched(
        reason_named(&r.reason),
        r.source.as_deref().and_then(ServiceId::from_name),
    );
}

/// The cycles' accounting (JudgeCounters) as a heartbeat's: on time, rejected, and late or
/// missed; `clamped` carries the Holds.
fn service_counters(judge: &Judge) -> ServiceCounters {
    let c = judge.counters;
    ServiceCounters {
        handled: c.cycles_on_time,
        // Frames refused for their stamps or epochs count with the rejected cycles.
        rejected: c.cycles_rejected + c.distrusted,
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
