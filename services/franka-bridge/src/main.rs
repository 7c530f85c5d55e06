//! `pp-franka-bridge`: TargetCommand + SafetyVerdict -> the arm -> RobotState.

#![forbid(unsafe_code)]

use std::time::Duration;

use nalgebra::{Isometry3, Translation3, Vector3};
use pp_franka_bridge::config::Arm;
use pp_franka_bridge::fci::FciArm;
use pp_franka_bridge::loopback::LoopbackArm;
use pp_franka_bridge::sim::SimArm;
use pp_franka_bridge::{
    Bridge, BridgeConfig, HoldCause, Refusal, RobotBackend, StopCause, robot_state,
};
use pp_runtime::config::ConfigFile;
use pp_runtime::ipc::{FramePublisher, FrameSubscriber};
use pp_runtime::{
    Beats, Health, Next, Result, RuntimeError, ServiceSection, StopReason, Task, Wakes, Woke,
    exit_on_error, monotonic_ns, serve,
};
use pp_safety::{EnvelopeConfig, LatchSeen, StopKeeper};
use shared_types::{
    Epoch, NO_CYCLE, RobotState, SafetyState, SafetyVerdict, ServiceCounters, ServiceId,
    TargetCommand, VerdictReason,
};

fn main() {
    exit_on_error(ServiceId::FrankaBridge, run);
}

fn run() -> Result<()> {
    let (ctx, cfg) = pp_runtime::start::<BridgeConfig>(ServiceId::FrankaBridge)?;
    let home = Isometry3::from_parts(
        Translation3::from(Vector3::from(cfg.home_position_m)),
        pp_geometry::backtrack::reference_reset_orientation(),
    );
    // The envelope the controller clamps into, from the same section: the bridge admits
    // every command through it (and sizes the fci backend's deviation guard by its box).
    let envelope: EnvelopeConfig = ConfigFile::read(&ctx.config)?.section("envelope")?;
    let arm: Box<dyn RobotBackend> = match cfg
        .arm()
        .map_err(|e| ctx.field_error("franka-bridge", e))?
    {
        Arm::Loopback => Box::new(LoopbackArm::new(
            home,
            cfg.max_speed_m_s,
            cfg.max_rate_rad_s,
        )),
        Arm::Sim => Box::new(SimArm::new(&ctx.ipc, home)?),
        Arm::Fci(fci) => {
            tracing::warn!(host = %fci.host, "connecting to the arm: it holds its pose, then follows accepted targets");
            let workspace = (envelope.workspace_min_m, envelope.workspace_max_m);
            let arm = FciArm::connect(fci, workspace, envelope.max_translation_step_m)
                .map_err(|e| RuntimeError::failed("fci", e))?;
            Box::new(arm)
        }
    };
    tracing::info!(
        backend = arm.name(),
        deadman_ms = cfg.deadman_ms,
        "bridge up"
    );
    let mut bridge = Bridge::new(cfg.limits(&envelope, ctx.deployment.cycle_deadline));
    // It believes only the watchdog's signed verdicts and the controller's signed commands.
    let watchdog_key = pp_runtime::auth::load_key(&ctx.deployment, ServiceId::Watchdog)?;
    let controller_key = pp_runtime::auth::load_key(&ctx.deployment, ServiceId::Controller)?;
    let (stop, latched) = StopKeeper::open(&ctx.deployment, ServiceId::FrankaBridge);
    if latched {
        bridge.latched_stop();
    }
    let inputs = Inputs {
        commands: ctx.ipc.subscriber()?,
        verdicts: ctx.ipc.subscriber()?,
    };
    let mut task = BridgeTask {
        watchdog_key,
        controller_key,
        arm,
        bridge,
        stop,
        out: ctx.ipc.publisher()?,
        epoch: ctx.epoch,
        state_period: Duration::from_secs_f64(1.0 / cfg.state_rate_hz),
        counters: ServiceCounters::default(),
        state_seq: 0,
        last_cycle: NO_CYCLE,
        last_hold: None,
        last_refusal: None,
    };
    serve(&ctx, cfg.realtime(), &inputs, &mut task)?;
    Ok(())
}

struct Inputs {
    commands: FrameSubscriber<TargetCommand>,
    verdicts: FrameSubscriber<SafetyVerdict>,
}

#[derive(Clone, Copy, PartialEq)]
enum Wake {
    Command,
    Verdict,
    /// The arm's state rate: a motion step and a RobotState.
    State,
}

struct BridgeTask {
    watchdog_key: pp_runtime::auth::Key,
    controller_key: pp_runtime::auth::Key,
    arm: Box<dyn RobotBackend>,
    bridge: Bridge,
    stop: StopKeeper,
    out: FramePublisher<RobotState>,
    epoch: Epoch,
    state_period: Duration,
    counters: ServiceCounters,
    state_seq: u64,
    last_cycle: u64,
    /// The last hold cause and refusal, to log their changes only.
    last_hold: Option<HoldCause>,
    last_refusal: Option<Refusal>,
}

impl BridgeTask {
    fn on_command(&mut self, c: &TargetCommand, now: u64) {
        let judged = if self.controller_key.verify(c) {
            self.bridge.on_command(c, now)
        } else {
            // Not the controller's: another process of the services' user wrote it.
            Err(Refusal::Unauthenticated)
        };
        match judged {
            Ok(()) => {
                self.counters.handled += 1;
                self.last_cycle = c.cycle_id;
            }
            Err(r) => {
                self.counters.rejected += 1;
                // The controller's own rejections and the Holds are the normal course; the
                // others mean something upstream is wrong (logged when it changes).
                let unexpected = !matches!(r, Refusal::RejectedUpstream | Refusal::NotRunning);
                if unexpected && self.last_refusal != Some(r) {
                    tracing::warn!(refusal = ?r, seq = c.seq, "command refused");
                }
                self.last_refusal = Some(r);
            }
        }
    }

    /// One motion step of the arm and its RobotState; a robot fault asks for a heartbeat now.
    fn step(&mut self, now: u64) -> Result<Next> {
        let motion = self.bridge.motion(now);
        let hold = self.bridge.hold_cause(now);
        if hold != self.last_hold {
            tracing::info!(cause = ?hold, "hold state changed");
            self.last_hold = hold;
        }
        let m = self.arm.step(now, &motion);
        self.bridge.on_measured(m.ee);
        let mut next = Next::Wait;
        if self.bridge.on_robot_errors(m.error_flags) {
            self.stop.stop(
                "BridgeFault",
                Some(ServiceId::FrankaBridge),
                self.last_cycle,
            );
            tracing::error!(
                error_flags = m.error_flags,
                reason = self.arm.fault_reason().unwrap_or("-"),
                "robot fault: motion stopped; restart the bridge and reset the Stop (pointpolicy reset)"
            );
            if let Some(summary) = self.arm.loop_summary() {
                tracing::info!("at the fault: {summary}");
            }
            // Tell the watchdog now, not at the next heartbeat tick.
            next = Next::BeatNow;
        }
        self.state_seq += 1;
        self.out.publish(&robot_state(
            self.state_seq,
            self.epoch,
            now,
            &m,
            &motion,
            &self.bridge,
            self.arm.in_control(),
        ))?;
        Ok(next)
    }
}

impl BridgeTask {
    /// A verdict, distrusted first (refused ones are counted as rejected); a Stop it starts is
    /// latched by the bridge itself.
    fn on_verdict(&mut self, v: &SafetyVerdict) {
        if !self.watchdog_key.verify(v) {
            self.counters.rejected += 1;
            if self.last_refusal != Some(Refusal::Unauthenticated) {
                tracing::warn!(seq = v.seq, "a verdict not signed by the watchdog: refused");
                self.last_refusal = Some(Refusal::Unauthenticated);
            }
            return;
        }
        let now = monotonic_ns();
        let state = SafetyState::try_from(v.state).unwrap_or(SafetyState::Stop);
        let stopping = v.reason == VerdictReason::WatchdogStopping as u32;
        let (taken, cause) = self
            .bridge
            .on_verdict(state, v.seq, v.t_ns, v.epoch, stopping, now);
        if matches!(taken, pp_safety::VerdictTaken::Refused(_)) {
            self.counters.rejected += 1;
        }
        match cause {
            Some(StopCause::Verdict) => {
                let reason = VerdictReason::try_from(v.reason)
                    .map(|r| format!("{r:?}"))
                    .unwrap_or_else(|_| "OperatorStop".into());
                self.stop
                    .stop(&reason, ServiceId::try_from(v.source).ok(), self.last_cycle);
            }
            Some(StopCause::WatchdogRestarted) => {
                tracing::error!("the watchdog came back without having stopped: Stop");
                self.stop.stop(
                    "ServiceRestarted",
                    Some(ServiceId::Watchdog),
                    self.last_cycle,
                );
            }
            None => {}
        }
    }
}

impl Task for BridgeTask {
    type Inputs = Inputs;
    type Wake = Wake;

    fn wakes<'i>(&self, inputs: &'i Inputs, wakes: &mut Wakes<'i, Wake>) {
        wakes.frames(&inputs.commands, Wake::Command);
        wakes.frames(&inputs.verdicts, Wake::Verdict);
        wakes.every(self.state_period, "state", Wake::State);
    }

    fn on_wake(&mut self, inputs: &Inputs, woke: Woke<Wake>, _: &mut Beats) -> Result<Next> {
        let now = monotonic_ns();
        match woke {
            Woke::Task(Wake::Verdict) => {
                inputs.verdicts.drain(|v| self.on_verdict(v))?;
            }
            Woke::Task(Wake::Command) => {
                // Each command judged at its own reading of the clock: one taken before the
                // drain would make a command published meanwhile look stamped in the future.
                inputs
                    .commands
                    .drain(|c| self.on_command(c, monotonic_ns()))?;
            }
            Woke::Task(Wake::State) => return self.step(now),
            Woke::Heartbeat => {
                // One read of the latch at the heartbeat rate: the operator's reset ends the
                // Stop (a robot fault needs the bridge restarted: the arm's error recovery); a
                // Stop another service latched, or a latch gone missing, stops the arm.
                match self.stop.on_heartbeat() {
                    LatchSeen::Clear if self.bridge.stopped() && self.bridge.reset_stop() => {
                        tracing::warn!(
                            "the Stop latch was reset: holding until the verdict is Run"
                        );
                    }
                    LatchSeen::Stopped if !self.bridge.stopped() => {
                        tracing::warn!("a Stop is latched: Stop");
                        self.bridge.stop_now();
                    }
                    _ => {}
                }
                self.counters.resyncs = self.bridge.resyncs;
            }
        }
        Ok(Next::Wait)
    }

    /// The bridge's state and its robot fault, if any.
    fn health(&self) -> Health {
        Health {
            fault: self.bridge.robot_fault() | self.stop.fault(),
            ..Health::of(self.bridge.service_state(), self.last_cycle, self.counters)
        }
    }

    fn finish(&mut self, _inputs: &Inputs, _reason: StopReason) -> Result<()> {
        if let Some(summary) = self.arm.shutdown() {
            tracing::info!("{summary}");
        }
        Ok(())
    }
}
