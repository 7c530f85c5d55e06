//! `pp-watchdog`: Heartbeats + KeypointFrames + TargetCommands -> SafetyVerdict.

use std::time::Duration;

use pp_runtime::ipc::attach_tick;
use pp_runtime::latch::{StopLatch, StopRecord, now_unix_s};
use pp_runtime::{Result, ServiceSection, exit_on_error, monotonic_ns, run_loop};
use pp_watchdog::{Beating, Judge, WatchdogConfig};
use shared_types::{
    Heartbeat, KeypointFrame, RobotState, SafetyState, SafetyVerdict, ServiceCounters, ServiceId,
    ServiceState, TargetCommand, VerdictReason,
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
    let heartbeats = ctx.ipc.subscriber::<Heartbeat>()?;
    let keypoints = ctx.ipc.subscriber::<KeypointFrame>()?;
    let commands = ctx.ipc.subscriber::<TargetCommand>()?;
    // The bridge's acceptance of each command (read at every wake-up, not a wake-up of its
    // own: the verdict tick comes often enough).
    let robot = ctx.ipc.subscriber::<RobotState>()?;
    let out = ctx.ipc.publisher::<SafetyVerdict>()?;
    let mut beat = ctx.heartbeat()?;
    let waitset = ctx.ipc.waitset()?;
    let _on_heartbeat = heartbeats.attach_to(&waitset)?;
    let _on_keypoints = keypoints.attach_to(&waitset)?;
    let _on_command = commands.attach_to(&waitset)?;
    let verdict_tick = attach_tick(
        &waitset,
        Duration::from_secs_f64(1.0 / cfg.verdict_hz),
        "verdict",
    )?;
    let beat_tick = attach_tick(&waitset, ctx.deployment.heartbeat_period(), "heartbeat")?;
    ctx.ready(cfg.realtime(), &beat);

    let mut seq = 0u64;
    let (mut warned_unknown, mut warned_impostor) = (false, false);
    run_loop(&waitset, |id| {
        let now = monotonic_ns();
        // Every input is read at every wake-up, whichever woke it: the judgement below must
        // see every command that has come, or a cycle whose command is queued behind a
        // heartbeat would be judged missed.
        {
            heartbeats.drain(|hb| {
                match judge.on_heartbeat(hb, now, pp_runtime::process_alive) {
                    Beating::Taken => {}
                    Beating::Restarted(s) => {
                        tracing::warn!(service = s.as_str(), pid = hb.pid, "a restarted service")
                    }
                    Beating::Impostor(s) if !warned_impostor => {
                        warned_impostor = true;
                        tracing::error!(
                            service = s.as_str(),
                            pid = hb.pid,
                            "a second process heartbeats for a service that runs: ignored (counted)"
                        );
                    }
                    Beating::Impostor(_) => {}
                    Beating::UnknownService if !warned_unknown => {
                        warned_unknown = true;
                        tracing::warn!(
                            service = hb.service,
                            pid = hb.pid,
                            "a heartbeat of an unknown service id: ignored"
                        );
                    }
                    Beating::UnknownService => {}
                }
            })?;
        }
        keypoints.drain(|kp| judge.on_keypoints(kp))?;
        commands.drain(|c| judge.on_command(c, now))?;
        robot.drain(|r| judge.on_robot_state(r))?;
        let changed = judge.evaluate(monotonic_ns());
        if changed {
            let v = judge.verdict();
            tracing::warn!(state = ?v.state, reason = ?v.reason, source = ?v.source, "verdict");
        }
        if changed || id.has_event_from(&verdict_tick) {
            let v = judge.verdict();
            seq += 1;
            out.publish(&SafetyVerdict {
                seq,
                epoch: ctx.epoch,
                t_ns: monotonic_ns(),
                cycle_id: v.cycle_id,
                state: v.state as u32,
                reason: v.reason as u32,
                source: v.source.map(|s| s as u32).unwrap_or(0),
                _reserved: 0,
            })?;
        }
        if changed && judge.verdict().state == SafetyState::Stop && !latched_on_disk {
            // Written once the Stop is published (above): the fsyncs take milliseconds, which
            // must not delay the verdict; a Stop is rare.
            let v = judge.verdict();
            let record = StopRecord {
                reason: format!("{:?}", v.reason),
                source: v.source.map(|s| s.as_str().to_owned()),
                cycle_id: v.cycle_id,
                unix_s: now_unix_s(),
                by: format!("watchdog (pid {})", std::process::id()),
            };
            match latch.latch(&record) {
                Ok(()) => latched_on_disk = true,
                Err(e) => tracing::error!(error = %e, latch = %latch.path().display(),
                    "could not latch the Stop on disk: it holds until this watchdog ends"),
            }
        }
        if id.has_event_from(&beat_tick) {
            if latched_on_disk && !latch.is_latched() {
                latched_on_disk = false;
                judge.operator_reset();
                tracing::warn!("the Stop latch was reset: Hold until every service is healthy");
            }
            let counters = service_counters(&judge);
            let state = if judge.verdict().state == SafetyState::Stop {
                ServiceState::Degraded
            } else {
                ServiceState::Running
            };
            beat.send(state, judge.verdict().cycle_id, &counters, 0)?;
        }
        Ok(())
    })?;
    beat.stopping(judge.verdict().cycle_id, &service_counters(&judge));
    Ok(())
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
