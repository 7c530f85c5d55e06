//! `pp-controller`: ActionFrame + SafetyVerdict + RobotState -> TargetCommand.

#![forbid(unsafe_code)]

use pp_controller::{ControllerConfig, SafetyEnvelope};
use pp_runtime::config::ConfigFile;
use pp_runtime::epoch::PeerEpoch;
use pp_runtime::ipc::{FramePublisher, FrameSubscriber};
use pp_runtime::{
    Beats, Health, Next, Result, ServiceSection, Task, Wakes, Woke, exit_on_error, monotonic_ns,
    serve,
};
use pp_safety::{EnvelopeConfig, LatchSeen, StopKeeper, VerdictTaken, VerdictWindow};
use shared_types::command_flags::REJECTED_OUT_OF_ORDER;
use shared_types::{
    ActionFrame, Epoch, NO_CYCLE, RobotState, SafetyState, SafetyVerdict, ServiceCounters,
    ServiceId, ServiceState, TargetCommand, VerdictReason,
};

fn main() {
    exit_on_error(ServiceId::Controller, run);
}

fn run() -> Result<()> {
    let (ctx, cfg) = pp_runtime::start::<ControllerConfig>(ServiceId::Controller)?;
    let envelope_cfg: EnvelopeConfig = ConfigFile::read(&ctx.config)?.section("envelope")?;
    let mut envelope =
        SafetyEnvelope::new(cfg.limits(&envelope_cfg, ctx.deployment.cycle_deadline));
    // A Stop outlives this process: one latched before it started stands until the operator
    // resets it, whatever the verdicts say meanwhile.
    let (stop, latched) = StopKeeper::open(&ctx.deployment, ServiceId::Controller);
    if latched {
        envelope.latched_stop();
    }
    // Its commands are signed, and it believes only the watchdog's signed verdicts.
    let key = pp_runtime::auth::load_key(&ctx.deployment, ServiceId::Controller)?;
    let watchdog_key = pp_runtime::auth::load_key(&ctx.deployment, ServiceId::Watchdog)?;
    let inputs = Inputs {
        actions: ctx.ipc.subscriber()?,
        verdicts: ctx.ipc.subscriber()?,
        robot: ctx.ipc.subscriber()?,
    };
    let mut controller = Controller {
        key,
        watchdog_key,
        envelope,
        stop,
        out: ctx.ipc.publisher()?,
        epoch: ctx.epoch,
        // Until the watchdog speaks, the system holds; a Run lasts `run_valid_ms`.
        verdicts: VerdictWindow::new(envelope_cfg.run_valid_ns(), envelope_cfg.run_valid_ns()),
        counters: ServiceCounters::default(),
        seq: 0,
        last_cycle: NO_CYCLE,
        episode: 0,
        policy_epoch: PeerEpoch::default(),
    };
    serve(&ctx, cfg.realtime(), &inputs, &mut controller)?;
    Ok(())
}

struct Inputs {
    actions: FrameSubscriber<ActionFrame>,
    verdicts: FrameSubscriber<SafetyVerdict>,
    /// Read with each action, not a wake-up of its own.
    robot: FrameSubscriber<RobotState>,
}

#[derive(Clone, Copy, PartialEq)]
enum Wake {
    Action,
    Verdict,
}

struct Controller {
    key: pp_runtime::auth::Key,
    watchdog_key: pp_runtime::auth::Key,
    envelope: SafetyEnvelope,
    stop: StopKeeper,
    out: FramePublisher<TargetCommand>,
    epoch: Epoch,
    verdicts: VerdictWindow,
    counters: ServiceCounters,
    seq: u64,
    last_cycle: u64,
    episode: u64,
    /// A restarted policy only counts (its cycles are the camera's; a restarted camera is the
    /// envelope's to follow).
    policy_epoch: PeerEpoch,
}

impl Controller {
    /// Every queued action becomes one command (a hold, a clamp or the target itself).
    fn on_actions(&mut self, inputs: &Inputs) -> Result<()> {
        let state = inputs.robot.latest()?;
        if let Some(r) = &state {
            self.envelope
                .observe_gripper(r.gripper_width_m, r.gripper_grasped != 0);
        }
        inputs.actions.try_drain(|action| {
            if action.stamps.episode != self.episode {
                // The robot was put back at its start: the step reference is its pose now.
                self.episode = action.stamps.episode;
                self.envelope.new_episode();
            }
            let now = monotonic_ns();
            let d = if self.policy_epoch.see(action.epoch, now).refused() {
                // A dead policy's action still queued: answered as rejected, never followed.
                self.envelope
                    .rejection(action, state.as_ref(), REJECTED_OUT_OF_ORDER)
            } else {
                self.envelope
                    .decide(action, self.verdicts.state(now), state.as_ref(), now)
            };
            self.seq += 1;
            let mut stamps = action.stamps;
            stamps.t_command_ns = monotonic_ns();
            let mut cmd = TargetCommand {
                seq: self.seq,
                epoch: self.epoch,
                cycle_id: action.cycle_id,
                stamps,
                pose: d.pose,
                gripper_close: d.gripper_close,
                flags: d.flags,
                mac: [0; 16],
            };
            self.key.sign(&mut cmd);
            let c = &mut self.counters;
            c.handled += 1;
            c.resyncs += d.camera_restarted as u64;
            c.rejected += d.rejected() as u64;
            c.clamped += d.clamped() as u64;
            self.last_cycle = action.cycle_id;
            self.out.publish(&cmd)
        })?;
        Ok(())
    }
}

impl Controller {
    /// A verdict, distrusted first: a future stamp, an old Run, a dead watchdog's epoch are
    /// refused and counted. A Stop, and a watchdog that came back without saying it was
    /// stopping, are latched here too: no single process clears a Stop.
    fn on_verdict(&mut self, v: &SafetyVerdict) {
        if !self.watchdog_key.verify(v) {
            // Not the watchdog's: another process of the services' user wrote it.
            self.counters.rejected += 1;
            return;
        }
        let now = monotonic_ns();
        // An unknown state on the wire is treated as the safest one.
        let state = SafetyState::try_from(v.state).unwrap_or(SafetyState::Stop);
        let stopping = v.reason == VerdictReason::WatchdogStopping as u32;
        match self
            .verdicts
            .on_verdict(state, v.seq, v.t_ns, v.epoch, stopping, now)
        {
            VerdictTaken::Refused(_) => {
                self.counters.rejected += 1;
                return;
            }
            VerdictTaken::Restarted {
                said_stopping: false,
            } => {
                tracing::error!("the watchdog came back without having stopped: Stop");
                self.stop_latched("ServiceRestarted", Some(ServiceId::Watchdog));
            }
            VerdictTaken::Restarted { .. } => self.counters.resyncs += 1,
            VerdictTaken::Taken => {}
        }
        if state == SafetyState::Stop && !self.envelope.stopped() {
            let reason = VerdictReason::try_from(v.reason)
                .map(|r| format!("{r:?}"))
                .unwrap_or_else(|_| "OperatorStop".into());
            let source = ServiceId::try_from(v.source).ok();
            self.stop_latched(&reason, source);
        }
    }

    fn stop_latched(&mut self, reason: &str, source: Option<ServiceId>) {
        self.envelope.latched_stop();
        self.stop.stop(reason, source, self.last_cycle);
    }
}

impl Task for Controller {
    type Inputs = Inputs;
    type Wake = Wake;

    fn wakes<'i>(&self, inputs: &'i Inputs, wakes: &mut Wakes<'i, Wake>) {
        wakes.frames(&inputs.actions, Wake::Action);
        wakes.frames(&inputs.verdicts, Wake::Verdict);
    }

    fn on_wake(&mut self, inputs: &Inputs, woke: Woke<Wake>, _: &mut Beats) -> Result<Next> {
        match woke {
            Woke::Task(Wake::Verdict) => {
                inputs.verdicts.drain(|v| self.on_verdict(v))?;
            }
            Woke::Task(Wake::Action) => self.on_actions(inputs)?,
            // One read of the latch at the heartbeat rate: the operator's reset ends a Stop;
            // a Stop another service latched (or a latch gone missing) is this one's too.
            Woke::Heartbeat => match self.stop.on_heartbeat() {
                LatchSeen::Clear
                    if self.envelope.stopped() && self.verdicts.last() != SafetyState::Stop =>
                {
                    self.envelope.reset_stop();
                    tracing::warn!(
                        "the Stop latch was reset: commands again once the verdict is Run"
                    );
                }
                LatchSeen::Stopped if !self.envelope.stopped() => {
                    self.envelope.latched_stop();
                    tracing::warn!("a Stop is latched: Stop");
                }
                _ => {}
            },
        }
        Ok(Next::Wait)
    }

    fn health(&self) -> Health {
        let state = if self.envelope.stopped() {
            ServiceState::Degraded
        } else {
            ServiceState::Running
        };
        Health {
            fault: self.stop.fault(),
            ..Health::of(state, self.last_cycle, self.counters)
        }
    }
}
