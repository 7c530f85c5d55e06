//! iceoryx2 ports of a deployment.
//!
//! Each topic is a publish-subscribe service plus an event service of the same name: a
//! [`FramePublisher`] sends the sample, then notifies; a [`FrameSubscriber`]'s listener is
//! attached to the service's WaitSet, so the service sleeps until data, a tick or a deadline.
//! The quality of service of every topic is fixed here, in one place ([`Qos::of`]), because
//! every process that opens a service must ask for compatible settings.
//!
//! Isolation: iceoryx2's file prefix is derived from the deployment name, so two deployments
//! (two robots, or parallel tests) share no file in `/dev/shm` or iceoryx2's root folder; a
//! deployment with a `shm_dir` has a `/dev/shm` of its own ([`crate::shm_root`]).

use core::marker::PhantomData;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use shared_types::names::Topic;
use shared_types::{DeploymentName, Frame, PlainData};

use crate::config::Deployment;
use crate::error::{Result, RuntimeError};

/// The iceoryx2 service type of the runtime: inter-process, single-threaded ports.
pub type IpcService = ipc::Service;

/// The iceoryx2 file prefix of a deployment (every file it creates starts with it).
pub fn iceoryx2_prefix(deployment: &DeploymentName) -> String {
    format!("pp_{}_", deployment.as_str())
}

/// A service file older than this that is still not finalised was left by a creator that died
/// while creating it: creation takes milliseconds.
const ABANDONED_AFTER: std::time::Duration = std::time::Duration::from_secs(10);

/// Removes the deployment's service files whose creation never finished (iceoryx2 writes a
/// service's static configuration with mode 0600 and makes it read-only once complete): a
/// process killed in that moment (a SIGTERM during start-up) leaves one, and every later open
/// of that service fails with `HangsInCreation`, the deployment unable to start again. Dead
/// nodes' cleanup does not see it: no dynamic part exists.
fn remove_abandoned_services(config: &Config) {
    use std::os::unix::fs::PermissionsExt;
    let dir = std::path::PathBuf::from(config.global.service_dir().to_string());
    let prefix = config.global.prefix.to_string();
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Ok(meta) = entry.metadata() else {
            continue;
        };
        let unfinished = meta.is_file() && meta.permissions().mode() & 0o777 == 0o600;
        let old = meta
            .modified()
            .ok()
            .and_then(|m| m.elapsed().ok())
            .is_some_and(|age| age > ABANDONED_AFTER);
        if name.starts_with(&prefix) && unfinished && old {
            match std::fs::remove_file(entry.path()) {
                Ok(()) => tracing::warn!(file = %entry.path().display(),
                    "removed a service file whose creator died while creating it"),
                Err(e) => tracing::warn!(file = %entry.path().display(), error = %e,
                    "a service file whose creator died could not be removed"),
            }
        }
    }
}

/// The iceoryx2 configuration of a deployment: its own file prefix and, if set, its own root.
pub fn iceoryx2_config(deployment: &Deployment) -> Result<Config> {
    let mut config = Config::default();
    let prefix = iceoryx2_prefix(&deployment.name);
    config.global.prefix = FileName::new(prefix.as_bytes())
        .map_err(|e| RuntimeError::ipc(format!("file prefix {prefix:?}"), e))?;
    if let Some(root) = &deployment.iceoryx2_root {
        let mut text = root.display().to_string();
        if !text.ends_with('/') {
            text.push('/');
        }
        let path = Path::new(text.as_bytes())
            .map_err(|e| RuntimeError::ipc(format!("root path {text:?}"), e))?;
        config.global.set_root_path(&path);
    }
    Ok(config)
}

/// Quality of service of one topic.
#[derive(Debug, Clone, Copy)]
pub struct Qos {
    pub max_publishers: usize,
    pub max_subscribers: usize,
    /// Samples a subscriber buffers; the oldest is overwritten when full (safe overflow), so a
    /// slow reader always sees the newest frames and never blocks the writer.
    pub buffer: usize,
    /// Samples a late-joining subscriber receives on connect.
    pub history: usize,
    pub max_nodes: usize,
}

/// Samples a publisher may hold loaned at once (a frame being written, and one spare).
pub const MAX_LOANED_SAMPLES: usize = 2;

impl Qos {
    /// Notifiers of the topic's event service: one per publisher, at least two (a tool).
    pub const fn event_notifiers(&self) -> usize {
        if self.max_publishers > 2 {
            self.max_publishers
        } else {
            2
        }
    }

    /// Listeners of the topic's event service: one per subscriber, at least two.
    pub const fn event_listeners(&self) -> usize {
        if self.max_subscribers > 2 {
            self.max_subscribers
        } else {
            2
        }
    }

    pub const fn of(topic: Topic) -> Qos {
        // One publisher per topic but the heartbeats: one camera, one tracker, one policy, one
        // controller (the only commander of the arm), one watchdog (the only source of
        // verdicts), one bridge. A second process opening a publisher on a topic, whatever it
        // is, is refused by iceoryx2 while the first lives; a restarted service gets the port
        // once the dead one's node is cleaned up (`Ipc::open`).
        match topic {
            // 1.8 MB frames: the data segment holds publishers x subscribers x (buffer + borrowed)
            // frames, so keep the counts small (about 15 MB).
            Topic::Stereo | Topic::SimStereo => Qos {
                max_publishers: 1,
                max_subscribers: 4,
                buffer: 2,
                history: 0,
                max_nodes: 8,
            },
            // The watchdog, the launcher, the recorder, and room for tools.
            Topic::Heartbeat => Qos {
                max_publishers: 16,
                max_subscribers: 8,
                buffer: 64,
                history: 0,
                max_nodes: 24,
            },
            // A verdict subscriber that (re)joins must know the current state at once. 64 deep
            // (1.3 s at 50 Hz), like the robot state's (0.64 s at 100 Hz): small frames, and a
            // reader held up (the recorder at SCHED_IDLE under load, a paused watchdog) loses
            // none for that long.
            Topic::Verdict => Qos {
                max_publishers: 1,
                max_subscribers: 8,
                buffer: 64,
                history: 1,
                max_nodes: 16,
            },
            Topic::RobotState | Topic::SimRobotState => Qos {
                max_publishers: 1,
                max_subscribers: 8,
                buffer: 64,
                history: 1,
                max_nodes: 16,
            },
            Topic::Keypoints | Topic::Action | Topic::Target | Topic::SimCommand => Qos {
                max_publishers: 1,
                max_subscribers: 8,
                buffer: 16,
                history: 0,
                max_nodes: 16,
            },
        }
    }
}

/// A deployment's iceoryx2 node.
pub struct Ipc {
    node: Node<IpcService>,
    deployment: DeploymentName,
}

impl Ipc {
    /// Creates the node `node_name` of `deployment`, after removing what dead nodes of the
    /// deployment left behind (a crashed or SIGKILLed service).
    pub fn open(deployment: &Deployment, node_name: &str) -> Result<Ipc> {
        crate::shm_root::check(deployment)?;
        let config = iceoryx2_config(deployment)?;
        let name = NodeName::new(node_name)
            .map_err(|e| RuntimeError::ipc(format!("node name {node_name:?}"), e))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<IpcService>()
            .map_err(|e| RuntimeError::ipc(format!("node {node_name}"), e))?;
        // iceoryx2 creates its domain's node counter (`<prefix>node.<version>.global_mgmt`)
        // at the first node and keeps it forever, world-writable (0666), whatever ends the
        // process. It is read only while a node is created, to make node ids unique with the
        // process id and the creation time: done with it, remove it, so that nothing of a
        // deployment stays in /dev/shm and nothing it leaves is writable by another user.
        // SAFETY: iceoryx2's condition (no other process of the domain running) protects the
        // counter's continuity; ids stay unique without it (pid, seconds and nanoseconds are
        // in every id), and a node created at the same moment keeps its own mapping.
        if let Err(e) =
            unsafe { iceoryx2::testing::remove_global_mgmt_segment::<IpcService>(&config) }
        {
            tracing::warn!(error = ?e, "could not remove the domain's node counter segment");
        }
        remove_abandoned_services(&config);
        let cleaned = node.try_cleanup_dead_nodes();
        if cleaned.cleanups > 0 || cleaned.failed_cleanups > 0 {
            tracing::info!(
                cleaned = cleaned.cleanups,
                failed = cleaned.failed_cleanups,
                "removed resources of dead nodes"
            );
        }
        Ok(Ipc {
            node,
            deployment: deployment.name.clone(),
        })
    }

    pub fn node(&self) -> &Node<IpcService> {
        &self.node
    }

    pub fn deployment(&self) -> &DeploymentName {
        &self.deployment
    }

    /// The iceoryx2 service name of `topic` in this deployment.
    pub fn topic_name(&self, topic: Topic) -> String {
        self.deployment.service_name(topic)
    }

    fn pub_sub<T: PlainData>(
        &self,
        name: &str,
        qos: &Qos,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<IpcService, T, ()>>
    {
        let service = ServiceName::new(name)
            .map_err(|e| RuntimeError::ipc(format!("service name {name:?}"), e))?;
        let factory = self
            .node
            .service_builder(&service)
            .publish_subscribe::<T>()
            .max_publishers(qos.max_publishers)
            .max_subscribers(qos.max_subscribers)
            .subscriber_max_buffer_size(qos.buffer)
            .history_size(qos.history)
            .max_nodes(qos.max_nodes)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| RuntimeError::ipc(format!("publish-subscribe service {name}"), e))?;
        // Opening asks for at least `max_publishers`; a service that another process created
        // with more would let a second commander in. Only the contract's own count is taken.
        let allowed = factory.static_config().max_publishers();
        if allowed != qos.max_publishers {
            return Err(RuntimeError::ipc(
                format!("publish-subscribe service {name}"),
                format!(
                    "it allows {allowed} publishers where the deployment's contract allows {}: \
                     created by a process outside the deployment; stop it",
                    qos.max_publishers
                ),
            ));
        }
        Ok(factory)
    }

    fn event(
        &self,
        name: &str,
        qos: &Qos,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<IpcService>> {
        let service = ServiceName::new(name)
            .map_err(|e| RuntimeError::ipc(format!("service name {name:?}"), e))?;
        self.node
            .service_builder(&service)
            .event()
            .max_notifiers(qos.event_notifiers())
            .max_listeners(qos.event_listeners())
            .max_nodes(qos.max_nodes)
            .open_or_create()
            .map_err(|e| RuntimeError::ipc(format!("event service {name}"), e))
    }

    /// The publisher of a frame's topic.
    pub fn publisher<T: Frame>(&self) -> Result<FramePublisher<T>> {
        self.publisher_on(&self.topic_name(T::TOPIC), &Qos::of(T::TOPIC))
    }

    /// The subscriber of a frame's topic.
    pub fn subscriber<T: Frame>(&self) -> Result<FrameSubscriber<T>> {
        self.subscriber_on(&self.topic_name(T::TOPIC), &Qos::of(T::TOPIC))
    }

    /// A publisher of a frame layout on another topic of the deployment (the simulator's
    /// topics carry the pipeline's layouts).
    pub fn publisher_as<T: PlainData>(&self, topic: Topic) -> Result<FramePublisher<T>> {
        self.publisher_on(&self.topic_name(topic), &Qos::of(topic))
    }

    /// The subscriber counterpart of [`Self::publisher_as`].
    pub fn subscriber_as<T: PlainData>(&self, topic: Topic) -> Result<FrameSubscriber<T>> {
        self.subscriber_on(&self.topic_name(topic), &Qos::of(topic))
    }

    /// A publisher on any service name (benchmarks, tools); the pipeline uses [`Self::publisher`].
    pub fn publisher_on<T: PlainData>(&self, name: &str, qos: &Qos) -> Result<FramePublisher<T>> {
        let publisher = self
            .pub_sub::<T>(name, qos)?
            .publisher_builder()
            .max_loaned_samples(MAX_LOANED_SAMPLES)
            .create()
            .map_err(|e| RuntimeError::ipc(format!("publisher of {name}"), e))?;
        let notifier = self
            .event(name, qos)?
            .notifier_builder()
            .create()
            .map_err(|e| RuntimeError::ipc(format!("notifier of {name}"), e))?;
        Ok(FramePublisher {
            publisher,
            notifier,
            _frame: PhantomData,
        })
    }

    /// A subscriber on any service name; the pipeline uses [`Self::subscriber`].
    pub fn subscriber_on<T: PlainData>(&self, name: &str, qos: &Qos) -> Result<FrameSubscriber<T>> {
        let frames = self.polled_on(name, qos)?;
        let listener = self
            .event(name, qos)?
            .listener_builder()
            .create()
            .map_err(|e| RuntimeError::ipc(format!("listener of {name}"), e))?;
        Ok(FrameSubscriber { frames, listener })
    }

    /// A subscriber of a frame's topic without a listener, read on a timer of its reader's
    /// own: publishers do not wake it (one notification less per publish, no wake-up of its
    /// process per frame). For a reader off the control path that may lag, the recorder.
    pub fn polled_subscriber<T: Frame>(&self) -> Result<PolledSubscriber<T>> {
        self.polled_on(&self.topic_name(T::TOPIC), &Qos::of(T::TOPIC))
    }

    fn polled_on<T: PlainData>(&self, name: &str, qos: &Qos) -> Result<PolledSubscriber<T>> {
        let subscriber = self
            .pub_sub::<T>(name, qos)?
            .subscriber_builder()
            .buffer_size(qos.buffer)
            .create()
            .map_err(|e| RuntimeError::ipc(format!("subscriber of {name}"), e))?;
        Ok(PolledSubscriber { subscriber })
    }

    /// A WaitSet that returns on SIGINT / SIGTERM, so the loop can finish its cycle and exit.
    pub fn waitset(&self) -> Result<WaitSet<IpcService>> {
        WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<IpcService>()
            .map_err(|e| RuntimeError::ipc("waitset", e))
    }
}

/// Publisher and event notifier of one topic.
pub struct FramePublisher<T: PlainData> {
    publisher: Publisher<IpcService, T, ()>,
    notifier: Notifier<IpcService>,
    _frame: PhantomData<T>,
}

impl<T: PlainData> FramePublisher<T> {
    /// Writes the frame in place in shared memory (`fill` gets the loaned sample), sends it and
    /// wakes the subscribers. No copy and no allocation: this is how a 1.8 MB StereoFrame moves.
    ///
    /// `fill` sees the bytes of an earlier frame and must set every field it publishes; it
    /// returns `false` to drop the sample unsent (a failed capture). Returns whether it was sent.
    pub fn publish_in_place(&self, fill: impl FnOnce(&mut T) -> bool) -> Result<bool> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| RuntimeError::ipc("loan", e))?;
        // SAFETY: the sample lies in a shared-memory segment that the kernel zero-filled when it
        // was created and that only ever holds frames of this type, so every byte is initialised;
        // `PlainData` types are plain old data without padding, for which any bytes are a valid value.
        let mut sample = unsafe { sample.assume_init() };
        if !fill(sample.payload_mut()) {
            return Ok(false);
        }
        sample.send().map_err(|e| RuntimeError::ipc("send", e))?;
        self.notify()?;
        Ok(true)
    }

    /// Sends a copy of a small frame and wakes the subscribers.
    pub fn publish(&self, frame: &T) -> Result<()>
    where
        T: Copy,
    {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| RuntimeError::ipc("loan", e))?;
        sample
            .write_payload(*frame)
            .send()
            .map_err(|e| RuntimeError::ipc("send", e))?;
        self.notify()
    }

    fn notify(&self) -> Result<()> {
        self.notifier
            .notify()
            .map_err(|e| RuntimeError::ipc("notify", e))?;
        Ok(())
    }
}

/// A subscriber read on its reader's timer ([`Ipc::polled_subscriber`]). Its buffer is the
/// topic's (`Qos::buffer`): a reader that polls less often than the buffer fills loses the
/// oldest frames (safe overflow), so it should see gaps in their sequence numbers.
pub struct PolledSubscriber<T: PlainData> {
    subscriber: Subscriber<IpcService, T, ()>,
}

impl<T: PlainData> PolledSubscriber<T> {
    /// Hands every frame received since the last call to `on_frame`, oldest first, without
    /// copying it out of shared memory. Returns how many.
    pub fn drain(&self, mut on_frame: impl FnMut(&T)) -> Result<usize> {
        self.try_drain(|f| {
            on_frame(f);
            Ok(())
        })
    }

    /// Like [`Self::drain`], for handlers that can fail: stops at the first error and returns
    /// it (the frames after it stay queued).
    pub fn try_drain(&self, mut on_frame: impl FnMut(&T) -> Result<()>) -> Result<usize> {
        let mut n = 0;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| RuntimeError::ipc("receive", e))?
        {
            on_frame(sample.payload())?;
            n += 1;
        }
        Ok(n)
    }
}

/// Subscriber and event listener of one topic.
pub struct FrameSubscriber<T: PlainData> {
    frames: PolledSubscriber<T>,
    listener: Listener<IpcService>,
}

impl<T: PlainData> FrameSubscriber<T> {
    /// The listener to attach to a WaitSet.
    pub fn listener(&self) -> &Listener<IpcService> {
        &self.listener
    }

    /// Consumes the pending wake-ups and hands every received frame to `on_frame`, oldest
    /// first, without copying it out of shared memory. Returns how many frames were handled.
    pub fn drain(&self, on_frame: impl FnMut(&T)) -> Result<usize> {
        self.consume_wakeups()?;
        self.frames.drain(on_frame)
    }

    /// Like [`Self::drain`], for handlers that can fail: stops at the first error and returns it
    /// (the frames after it stay queued for the next wake-up).
    pub fn try_drain(&self, on_frame: impl FnMut(&T) -> Result<()>) -> Result<usize> {
        self.consume_wakeups()?;
        self.frames.try_drain(on_frame)
    }

    fn consume_wakeups(&self) -> Result<()> {
        self.listener
            .try_wait(|_| {})
            .map_err(|e| RuntimeError::ipc("listener", e))?;
        Ok(())
    }

    /// Like [`Self::drain`] but keeps only the newest frame (for inputs where only the latest
    /// matters, such as the robot state), copied out.
    pub fn latest(&self) -> Result<Option<T>>
    where
        T: Copy,
    {
        let mut latest = None;
        self.drain(|f| latest = Some(*f))?;
        Ok(latest)
    }
}

/// Wakes `waitset` every `period` (frame rate, state rate, heartbeats); `what` names it in errors.
pub fn attach_tick<'w>(
    waitset: &'w WaitSet<IpcService>,
    period: core::time::Duration,
    what: &str,
) -> Result<WaitSetGuard<'w, 'static, IpcService>> {
    waitset
        .attach_interval(period)
        .map_err(|e| RuntimeError::ipc(format!("{what} interval"), e))
}
