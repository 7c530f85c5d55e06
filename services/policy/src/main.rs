//! `pp-policy`: KeypointFrame (cycle frames) -> ActionFrame.

use pp_policy::config::Backend;
use pp_policy::onnx::OnnxPolicy;
use pp_policy::scripted::ScriptedPolicy;
use pp_policy::{PolicyBackend, PolicyConfig, act_on};
use pp_runtime::clock::sleep_until_ns;
use pp_runtime::config::ConfigError;
use pp_runtime::epoch::PeerEpoch;
use pp_runtime::ipc::attach_tick;
use pp_runtime::{Result, ServiceSection, exit_on_error, run_loop};
use shared_types::{
    ActionFrame, KeypointFrame, NO_CYCLE, ServiceCounters, ServiceId, ServiceState,
};

/// Faulted while the last cycle published no action (its fault code says why).
fn health(fault: u32) -> ServiceState {
    if fault == 0 {
        ServiceState::Running
    } else {
        ServiceState::Faulted
    }
}

fn main() {
    exit_on_error(ServiceId::Policy, run);
}

fn run() -> Result<()> {
    let configured = pp_runtime::configure::<PolicyConfig>(ServiceId::Policy)?;
    if configured.section.backend == Backend::Python {
        let python = configured.section.python.as_ref().expect("validated");
        let e = pp_policy::python::exec_host(python, &configured.config);
        return Err(ConfigError {
            path: configured.config.clone(),
            key: Some("policy.python.interpreter".into()),
            message: format!("cannot run {}: {e}", python.interpreter.display()),
        }
        .into());
    }
    let (ctx, cfg) = pp_runtime::service::open(configured)?;
    let mut backend: Box<dyn PolicyBackend> = match cfg.backend {
        Backend::Python => unreachable!("handed to the Python host above"),
        Backend::Scripted => Box::new(ScriptedPolicy::new(cfg.scripted.clone())),
        Backend::Onnx => {
            let onnx = cfg.onnx.as_ref().expect("validated");
            Box::new(OnnxPolicy::load(onnx).map_err(|e| ConfigError {
                path: ctx.config.clone(),
                key: Some("policy.onnx.model".into()),
                message: e.to_string(),
            })?)
        }
    };
    let keypoints = ctx.ipc.subscriber::<KeypointFrame>()?;
    let out = ctx.ipc.publisher::<ActionFrame>()?;
    let mut beat = ctx.heartbeat()?;
    let waitset = ctx.ipc.waitset()?;
    let on_keypoints = keypoints.attach_to(&waitset)?;
    let beat_tick = attach_tick(&waitset, ctx.deployment.heartbeat_period(), "heartbeat")?;
    ctx.ready(cfg.realtime(), &beat);
    tracing::info!(backend = backend.name(), "acting on cycle frames");

    let mut counters = ServiceCounters::default();
    let delay_ns = cfg.test_delay_until_ms.map(|ms| (ms * 1e6) as u64);
    if let Some(ms) = cfg.test_delay_until_ms {
        tracing::warn!(
            ms,
            "test knob: each action held until this long after its capture"
        );
    }
    let mut last_cycle = NO_CYCLE;
    // The fault of the last cycle (0: it published its action).
    let mut fault = 0;
    // A new episode (the simulator's evaluation) starts the history and the ensembler afresh.
    let mut episode = 0u64;
    // A restarted camera or tracker leaves a gap in the history (and the tracker places the
    // objects again): the history starts afresh, as at an episode.
    let (mut camera_epoch, mut tracker_epoch) = (PeerEpoch::default(), PeerEpoch::default());
    run_loop(&waitset, |id| {
        if id.has_event_from(&on_keypoints) {
            keypoints.try_drain(|obs| {
                if obs.cycle_id == NO_CYCLE {
                    return Ok(()); // tracked frames between cycles feed the tracker, not the policy
                }
                if obs.stamps.episode != episode {
                    episode = obs.stamps.episode;
                    backend.reset();
                    tracing::info!(episode, "new episode: history cleared");
                }
                // Both are recorded (no short-circuit): each input's epoch is followed.
                let restarted = camera_epoch.restarted(obs.stamps.cycle_epoch)
                    | tracker_epoch.restarted(obs.epoch);
                if restarted {
                    counters.resyncs += 1;
                    backend.reset();
                    tracing::info!("a restarted camera or tracker: history cleared");
                }
                out.publish_in_place(|action| match act_on(backend.as_mut(), obs, action) {
                    Ok(()) => {
                        fault = 0;
                        if let Some(d) = delay_ns {
                            sleep_until_ns(obs.stamps.t_capture_latest_ns() + d);
                        }
                        true
                    }
                    Err(f) => {
                        fault = f.code();
                        false
                    }
                })?;
                if fault == 0 {
                    counters.handled += 1;
                } else {
                    counters.rejected += 1;
                }
                last_cycle = obs.cycle_id;
                if beat.due() {
                    beat.send(health(fault), last_cycle, &counters, fault)?;
                }
                Ok(())
            })?;
        }
        if id.has_event_from(&beat_tick) {
            beat.send(health(fault), last_cycle, &counters, fault)?;
        }
        Ok(())
    })?;
    beat.stopping(last_cycle, &counters);
    Ok(())
}
