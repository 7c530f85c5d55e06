//! `pp-franka-bridge`: TargetCommand + SafetyVerdict -> the arm -> RobotState.

use std::time::Duration;

use nalgebra::{Isometry3, Translation3, Vector3};
use pp_controller::ControllerConfig;
use pp_franka_bridge::config::Arm;
use pp_franka_bridge::fci::FciArm;
use pp_franka_bridge::loopback::LoopbackArm;
use pp_franka_bridge::sim::SimArm;
use pp_franka_bridge::{
    Bridge, BridgeConfig, BridgeLimits, HoldCause, Refusal, RobotBackend, robot_state,
};
use pp_runtime::config::ConfigFile;
use pp_runtime::ipc::{FramePublisher, FrameSubscriber};
use pp_runtime::latch::StopLatch;
use pp_runtime::{
    Beats, Health, Next, Result, RuntimeError, ServiceSection, StopReason, Task, Wakes, Woke,
    exit_on_error, monotonic_ns, serve,
};
use shared_types::{
    Epoch, NO_CYCLE, RobotState, SafetyState, SafetyVerdict, ServiceCounters, ServiceId,
    TargetCommand,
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
            let arm = FciArm::connect(fci).map_err(|e| RuntimeError::failed("fci", e))?;
            Box::new(arm)
        }
    };
    tracing::info!(
        backend = arm.name(),
        deadman_ms = cfg.deadman_ms,
        "bridge up"
    );
    // The controller's envelope, from the same file: the bridge repeats its checks.
    let controller: ControllerConfig = ConfigFile::read(&ctx.config)?.section("controller")?;
    let mut bridge = Bridge::new(BridgeLimits {
        deadman_ns: (cfg.deadman_ms * 1e6) as u64,
        max_command_age_ns: (cfg.max_command_age_ms * 1e6) as u64,
        max_verdict_age_ns: (cfg.max_verdict_age_ms * 1e6) as u64,
        envelope: controller.limits(ctx.deployment.cycle_deadline),
    });
    let latch = StopLatch::of(&ctx.deployment);
    if let Some(r) = latch.read() {
        bridge.latched_stop();
        tracing::warn!(reason = %r.reason, by = %r.by, latch = %latch.path().display(),
            "starting in Stop: a Stop is latched (pointpolicy reset clears it)");
    }
    let inputs = Inputs {
        commands: ctx.ipc.subscriber()?,
        verdicts: ctx.ipc.subscriber()?,
    };
    let mut task = BridgeTask {
        arm,
        bridge,
        latch,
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
    arm: Box<dyn RobotBackend>,
    bridge: Bridge,
    latch: StopLatch,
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
        match self.bridge.on_command(c, now) {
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
        if self.bridge.on_robot_errors(m.error_flags, now) {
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
        ))?;
        Ok(next)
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
                inputs.verdicts.drain(|v| {
                    let state = SafetyState::try_from(v.state).unwrap_or(SafetyState::Stop);
                    self.bridge.on_verdict(state, v.t_ns, v.epoch, now);
                })?;
            }
            Woke::Task(Wake::Command) => {
                inputs.commands.drain(|c| self.on_command(c, now))?;
            }
            Woke::Task(Wake::State) => return self.step(now),
            Woke::Heartbeat => {
                // One `stat` at the heartbeat rate while stopped: the operator's reset ends
                // the Stop (a robot fault needs the bridge restarted: the arm's error recovery).
                if self.bridge.stopped() && !self.latch.is_latched() && self.bridge.reset_stop() {
                    tracing::warn!("the Stop latch was reset: holding until the verdict is Run");
                }
                self.counters.resyncs = self.bridge.resyncs;
            }
        }
        Ok(Next::Wait)
    }

    /// The bridge's state and its robot fault, if any.
    fn health(&self) -> Health {
        Health {
            fault: self.bridge.robot_fault(),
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
