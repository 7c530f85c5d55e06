//! The status lines while running and the report at the end.

use std::time::{Duration, Instant};

use serde_json::json;
use shared_types::{NO_CYCLE, SafetyState, ServiceId, ServiceState, VerdictReason};

use crate::monitor::{Observed, STAGES};
use crate::supervisor::{ChildState, Supervisor};

fn state_name(s: u32) -> &'static str {
    match ServiceState::try_from(s) {
        Ok(ServiceState::Starting) => "starting",
        Ok(ServiceState::Running) => "running",
        Ok(ServiceState::Degraded) => "degraded",
        Ok(ServiceState::Faulted) => "FAULTED",
        Ok(ServiceState::Stopping) => "stopping",
        Err(_) => "?",
    }
}

fn cycle(c: u64) -> String {
    if c == NO_CYCLE {
        "-".into()
    } else {
        c.to_string()
    }
}

/// One line per child: process state, uptime, restarts, and what its heartbeat says.
pub fn status_lines(sup: &Supervisor, mon: &Observed, now: Instant) -> Vec<String> {
    let mut lines = Vec::new();
    for c in &sup.children {
        let proc_state = match &c.state {
            ChildState::Running => format!(
                "up {:>6.1}s",
                c.started.map(|s| (now - s).as_secs_f64()).unwrap_or(0.0)
            ),
            ChildState::Restarting(at) => format!(
                "restart in {} ms",
                at.saturating_duration_since(now).as_millis()
            ),
            ChildState::Exited => format!("exited ({})", c.last_exit.as_deref().unwrap_or("-")),
        };
        let beat = c.spec.service.and_then(|s| mon.beat_of(s)).map(|(hb, seen)| {
            let age_ms = (now - *seen).as_millis();
            format!(
                "{:<9} cycle {:>6}  handled {:>7}  rejected {:>4}  late {:>4}  (hb {age_ms} ms ago)",
                state_name(hb.state),
                cycle(hb.last_cycle_id),
                hb.counters.handled,
                hb.counters.rejected,
                hb.counters.late
            )
        });
        lines.push(format!(
            "{:<14} {:<18} restarts {:>2}  {}",
            c.spec.name,
            proc_state,
            c.restarts,
            beat.unwrap_or_else(|| "no heartbeat".into())
        ));
    }
    let verdict = mon.verdict.map(|v| {
        let state = SafetyState::try_from(v.state)
            .map(|s| format!("{s:?}"))
            .unwrap_or("?".into());
        let reason = VerdictReason::try_from(v.reason)
            .map(|r| format!("{r:?}"))
            .unwrap_or("?".into());
        format!("{state} ({reason})")
    });
    lines.push(format!(
        "{:<14} {}  commands {}  rejected {}  clamped {}",
        "verdict",
        verdict.unwrap_or_else(|| "none yet".into()),
        mon.commands_total,
        mon.commands_rejected,
        mon.commands_clamped
    ));
    lines
}

fn ms(us: u64) -> f64 {
    us as f64 / 1000.0
}

/// The closing report, as text lines and as JSON.
pub fn final_report(
    deployment: &str,
    ran_for: Duration,
    sup: &Supervisor,
    mon: &Observed,
    killed: &[String],
) -> (String, serde_json::Value) {
    let mut t = String::new();
    t.push_str(&format!(
        "\n== pointpolicy report: deployment {deployment}, ran {:.1} s ==\n",
        ran_for.as_secs_f64()
    ));
    t.push_str(&format!(
        "{:<14} {:>8} {:>12} {:>10} {:>9} {:>6} {:>7}  {}\n",
        "service", "restarts", "last cycle", "handled", "rejected", "late", "resyncs", "exit"
    ));
    let mut services = Vec::new();
    let mut recordings_removed = 0;
    for c in &sup.children {
        let hb = c.spec.service.and_then(|s| mon.beat_of(s)).map(|(h, _)| *h);
        let counters = hb.map(|h| h.counters).unwrap_or_default();
        let last = hb.map(|h| h.last_cycle_id).unwrap_or(NO_CYCLE);
        let exit = c.last_exit.clone().unwrap_or_else(|| "-".into());
        t.push_str(&format!(
            "{:<14} {:>8} {:>12} {:>10} {:>9} {:>6} {:>7}  {}\n",
            c.spec.name,
            c.restarts,
            cycle(last),
            counters.handled,
            counters.rejected,
            counters.late,
            counters.resyncs,
            exit
        ));
        services.push(json!({
            "name": c.spec.name, "restarts": c.restarts, "last_cycle": if last == NO_CYCLE { None } else { Some(last) },
            "handled": counters.handled, "rejected": counters.rejected, "clamped": counters.clamped, "late": counters.late,
            "resyncs": counters.resyncs, "exit": exit, "heartbeat_seen": hb.is_some(),
        }));
        if c.spec.service == Some(shared_types::ServiceId::Recorder) && counters.clamped > 0 {
            recordings_removed = counters.clamped;
        }
    }
    if recordings_removed > 0 {
        t.push_str(&format!(
            "recorder: {recordings_removed} old recordings removed (the folder at its max_total_mb)\n"
        ));
    }
    let total_s: f64 = mon.time_in_state_s.iter().sum::<f64>().max(1e-9);
    let pct = |i: usize| 100.0 * mon.time_in_state_s[i] / total_s;
    t.push_str(&format!(
        "cycles: {} commands ({} rejected, {} clamped); verdict time: Run {:.0}%  Hold {:.0}%  Stop {:.0}%\n",
        mon.commands_total,
        mon.commands_rejected,
        mon.commands_clamped,
        pct(0),
        pct(1),
        pct(2)
    ));
    t.push_str(&format!(
        "{:<18} {:>8} {:>9} {:>9} {:>9}\n",
        "latency (ms)", "samples", "p50", "p99", "max"
    ));
    let mut stages = serde_json::Map::new();
    for (name, h) in STAGES.iter().zip(&mon.stages) {
        let h = &h.0;
        let (p50, p99, max) = (h.value_at_quantile(0.5), h.value_at_quantile(0.99), h.max());
        t.push_str(&format!(
            "{:<18} {:>8} {:>9.3} {:>9.3} {:>9.3}\n",
            name,
            h.len(),
            ms(p50),
            ms(p99),
            ms(max)
        ));
        // The histogram itself, as (us, count) pairs: runs pooled for a figure no single run
        // resolves (scripts/bench_recorder.py).
        let histogram: Vec<[u64; 2]> = h
            .iter_recorded()
            .map(|v| [v.value_iterated_to(), v.count_at_value()])
            .collect();
        stages.insert(
            name.to_string(),
            json!({"samples": h.len(), "p50_ms": ms(p50), "p99_ms": ms(p99), "max_ms": ms(max),
                   "histogram_us": histogram}),
        );
    }
    if !killed.is_empty() {
        t.push_str(&format!(
            "needed SIGKILL at shutdown: {}\n",
            killed.join(", ")
        ));
    }
    let json = json!({
        "deployment": deployment,
        "ran_s": ran_for.as_secs_f64(),
        "services": services,
        "commands": {"total": mon.commands_total, "rejected": mon.commands_rejected, "clamped": mon.commands_clamped},
        "verdict_time_s": {"run": mon.time_in_state_s[0], "hold": mon.time_in_state_s[1], "stop": mon.time_in_state_s[2]},
        "stops": mon.stops,
        "verdict_changes": mon.timeline.verdict_changes.iter().map(|v| json!({
            "t_ns": v.t_ns,
            "state": SafetyState::try_from(v.state).map(|s| format!("{s:?}")).unwrap_or_default(),
            "reason": VerdictReason::try_from(v.reason).map(|r| format!("{r:?}")).unwrap_or_default(),
            "source": ServiceId::try_from(v.source).map(|s| s.as_str()).unwrap_or(""),
        })).collect::<Vec<_>>(),
        "latency": stages,
        "killed_at_shutdown": killed,
    });
    (t, json)
}
