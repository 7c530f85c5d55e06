//! `pp-watchdog`: Heartbeats + KeypointFrames + TargetCommands -> SafetyVerdict.

use std::time::Duration;

use pp_runtime::ipc::attach_tick;
use pp_runtime::{Result, ServiceSection, exit_on_error, monotonic_ns, run_loop};
use pp_watchdog::{Judge, WatchdogConfig};
use shared_types::{
    Heartbeat, KeypointFrame, SafetyState, SafetyVerdict, ServiceCounters, ServiceId, ServiceState,
    TargetCommand,
};

fn main() {
    exit_on_error(ServiceId::Watchdog, run);
}

fn run() -> Result<()> {
    let (ctx, cfg) = pp_runtime::start::<WatchdogConfig>(ServiceId::Watchdog)?;
    let mut judge = Judge::new(cfg.limits(ctx.deployment.control_period().as_secs_f64()));
    let heartbeats = ctx.ipc.subscriber::<Heartbeat>()?;
    let keypoints = ctx.ipc.subscriber::<KeypointFrame>()?;
    let commands = ctx.ipc.subscriber::<TargetCommand>()?;
    let out = ctx.ipc.publisher::<SafetyVerdict>()?;
    let mut beat = ctx.heartbeat()?;
    let waitset = ctx.ipc.waitset()?;
    let on_heartbeat = heartbeats.attach_to(&waitset)?;
    let on_keypoints = keypoints.attach_to(&waitset)?;
    let on_command = commands.attach_to(&waitset)?;
    let verdict_tick = attach_tick(
        &waitset,
        Duration::from_secs_f64(1.0 / cfg.verdict_hz),
        "verdict",
    )?;
    let beat_tick = attach_tick(&waitset, ctx.deployment.heartbeat_period(), "heartbeat")?;
    ctx.ready(cfg.realtime(), &beat);

    let mut seq = 0u64;
    let mut unknown = 0u64;
    run_loop(&waitset, |id| {
        let now = monotonic_ns();
        if id.has_event_from(&on_heartbeat) {
            heartbeats.drain(|hb| {
                if !judge.on_heartbeat(hb, now) {
                    unknown += 1;
                }
            })?;
        }
        if id.has_event_from(&on_keypoints) {
            keypoints.drain(|kp| judge.on_keypoints(kp))?;
        }
        if id.has_event_from(&on_command) {
            commands.drain(|c| judge.on_command(c, now))?;
        }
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
                t_ns: monotonic_ns(),
                cycle_id: v.cycle_id,
                state: v.state as u32,
                reason: v.reason as u32,
                source: v.source.map(|s| s as u32).unwrap_or(0),
                _reserved: 0,
            })?;
        }
        if id.has_event_from(&beat_tick) {
            let c = judge.counters;
            let counters = ServiceCounters {
                handled: c.cycles_on_time,
                rejected: unknown,
                clamped: c.holds,
                late: c.cycles_missed,
            };
            let state = if judge.verdict().state == SafetyState::Stop {
                ServiceState::Degraded
            } else {
                ServiceState::Running
            };
            beat.send(state, judge.verdict().cycle_id, &counters, 0)?;
        }
        Ok(())
    })?;
    beat.stopping();
    Ok(())
}
