//! `pp-policy`: KeypointFrame (cycle frames) -> ActionFrame.

#![forbid(unsafe_code)]

use pp_policy::config::Model;
use pp_policy::onnx::OnnxPolicy;
use pp_policy::scripted::ScriptedPolicy;
use pp_policy::{PolicyBackend, PolicyConfig, act_on};
use pp_runtime::clock::sleep_until_ns;
use pp_runtime::epoch::{EpochSeen, PeerEpoch};
use pp_runtime::ipc::{FramePublisher, FrameSubscriber};
use pp_runtime::{
    Beats, Health, Next, Result, ServiceSection, Task, Wakes, Woke, exit_on_error, serve,
};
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
    let model = configured.section.model();
    let backend: Box<dyn PolicyBackend> =
        match model.map_err(|e| configured.field_error("policy", e))? {
            Model::Python(python) => {
                // Returns only when the Python host could not be started in this process's place.
                let e = pp_policy::python::exec_host(python, &configured.config);
                return Err(configured.config_error(
                    "policy.python.interpreter",
                    format!("cannot run {}: {e}", python.interpreter.display()),
                ));
            }
            Model::Scripted(scripted) => Box::new(ScriptedPolicy::new(scripted.clone())),
            Model::Onnx(onnx) => Box::new(
                OnnxPolicy::load(onnx)
                    .map_err(|e| configured.config_error("policy.onnx.model", e.to_string()))?,
            ),
        };
    let (ctx, cfg) = pp_runtime::service::open(configured)?;
    tracing::info!(backend = backend.name(), "acting on cycle frames");
    let delay_ns = cfg.test_delay_until_ms.map(|ms| (ms * 1e6) as u64);
    if let Some(ms) = cfg.test_delay_until_ms {
        tracing::warn!(
            ms,
            "test knob: each action held until this long after its capture"
        );
    }
    let inputs = Inputs {
        keypoints: ctx.ipc.subscriber()?,
    };
    let mut policy = Policy {
        backend,
        out: ctx.ipc.publisher()?,
        delay_ns,
        counters: ServiceCounters::default(),
        last_cycle: NO_CYCLE,
        fault: 0,
        episode: 0,
        camera_epoch: PeerEpoch::default(),
        tracker_epoch: PeerEpoch::default(),
    };
    serve(&ctx, cfg.realtime(), &inputs, &mut policy)?;
    Ok(())
}

struct Inputs {
    keypoints: FrameSubscriber<KeypointFrame>,
}

#[derive(Clone, Copy, PartialEq)]
enum Wake {
    Keypoints,
}

struct Policy {
    backend: Box<dyn PolicyBackend>,
    out: FramePublisher<ActionFrame>,
    /// The test knob `test_delay_until_ms`.
    delay_ns: Option<u64>,
    counters: ServiceCounters,
    last_cycle: u64,
    /// The fault of the last cycle (0: it published its action).
    fault: u32,
    /// A new episode (the simulator's evaluation) starts the history and the ensembler afresh.
    episode: u64,
    /// A restarted camera or tracker leaves a gap in the history (and the tracker places the
    /// objects again): the history starts afresh, as at an episode.
    camera_epoch: PeerEpoch,
    tracker_epoch: PeerEpoch,
}

impl Policy {
    /// One cycle frame: its action, or a counted fault.
    fn on_cycle(&mut self, obs: &KeypointFrame) -> Result<()> {
        if obs.stamps.episode != self.episode {
            self.episode = obs.stamps.episode;
            self.backend.reset();
            tracing::info!(episode = self.episode, "new episode: history cleared");
        }
        // Both are recorded (no short-circuit): each input's epoch is followed.
        let now = pp_runtime::monotonic_ns();
        let camera = self.camera_epoch.see(obs.stamps.cycle_epoch, now);
        let tracker = self.tracker_epoch.see(obs.epoch, now);
        if camera.refused() || tracker.refused() {
            // A dead process's frame: no action comes of it.
            self.counters.rejected += 1;
            return Ok(());
        }
        if camera == EpochSeen::Restarted || tracker == EpochSeen::Restarted {
            self.counters.resyncs += 1;
            self.backend.reset();
            tracing::info!("a restarted camera or tracker: history cleared");
        }
        let (backend, delay_ns) = (self.backend.as_mut(), self.delay_ns);
        let mut fault = 0;
        self.out
            .publish_in_place(|action| match act_on(backend, obs, action) {
                Ok(()) => {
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
        self.fault = fault;
        if fault == 0 {
            self.counters.handled += 1;
        } else {
            self.counters.rejected += 1;
        }
        self.last_cycle = obs.cycle_id;
        Ok(())
    }
}

impl Task for Policy {
    type Inputs = Inputs;
    type Wake = Wake;

    fn wakes<'i>(&self, inputs: &'i Inputs, wakes: &mut Wakes<'i, Wake>) {
        wakes.frames(&inputs.keypoints, Wake::Keypoints);
    }

    fn on_wake(&mut self, inputs: &Inputs, woke: Woke<Wake>, beats: &mut Beats) -> Result<Next> {
        if woke.is(Wake::Keypoints) {
            inputs.keypoints.try_drain(|obs| {
                // Tracked frames between cycles feed the tracker, not the policy.
                if obs.cycle_id == NO_CYCLE {
                    return Ok(());
                }
                self.on_cycle(obs)?;
                beats.between_inputs(self.health())
            })?;
        }
        Ok(Next::Wait)
    }

    fn health(&self) -> Health {
        Health {
            fault: self.fault,
            ..Health::of(health(self.fault), self.last_cycle, self.counters)
        }
    }
}
