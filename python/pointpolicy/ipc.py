"""iceoryx2 ports of a deployment, as the Rust runtime opens them (`pp_runtime::ipc`).

Each topic is a publish-subscribe service plus an event service of the same name: a
`Publisher` writes the frame in place in shared memory, sends it and notifies; a `Subscriber`'s
listener wakes a `WaitSet`. The quality of service of every topic is the contract's (the Rust
`Qos::of`), since every process that opens a service must ask for compatible settings.
"""

from __future__ import annotations

import ctypes
import glob
import os
from typing import Callable, Iterator

import iceoryx2 as iox2

from .contract import WireStruct
from .deployment import Deployment


class IpcError(Exception):
    """A port that cannot be opened or used: names the service and what iceoryx2 said."""


def _config(deployment: Deployment) -> "iox2.Config":
    # The defaults, as the Rust runtime takes them (`Config::default()`), not a config file.
    config = iox2.config.default()
    config.global_cfg.prefix = iox2.FileName.new(deployment.file_prefix)
    if deployment.iceoryx2_root is not None:
        root = str(deployment.iceoryx2_root)
        config.global_cfg.root_path = iox2.Path.new(root if root.endswith("/") else root + "/")
    return config


def _remove_node_counter(prefix: str) -> None:
    """Removes the domain's node counter, as the Rust runtime does once its node exists
    (`pp_runtime::ipc::Ipc::open`): iceoryx2 creates `<prefix>..._node..global_mgmt` in
    /dev/shm at a domain's first node and keeps it forever, world-writable. It is read only
    while a node is created; node ids stay unique without it (pid and creation time are in
    every id). The binding has no call for it, so the file goes by name."""
    for path in glob.glob(os.path.join("/dev/shm", glob.escape(prefix) + "*_node.*.global_mgmt")):
        try:
            os.unlink(path)
        except OSError:
            pass  # another process of the deployment removed it first


class Ipc:
    """A deployment's iceoryx2 node. SIGTERM and SIGINT end its waits (`WaitSet.wait`)."""

    def __init__(self, deployment: Deployment, node_name: str):
        self.deployment = deployment
        self.contract = deployment.contract
        try:
            self.node = (
                iox2.NodeBuilder.new()
                .name(iox2.NodeName.new(node_name))
                .config(_config(deployment))
                .signal_handling_mode(iox2.SignalHandlingMode.HandleTerminationRequests)
                .create(iox2.ServiceType.Ipc)
            )
        except Exception as e:  # iceoryx2's errors are exceptions of its own, one per cause
            raise IpcError(f"node {node_name} of deployment {deployment.name}: {e!r}") from None
        _remove_node_counter(deployment.file_prefix)

    def _services(self, topic: str):
        frame = self.contract.frame_of(topic)
        qos = self.contract.topics[topic]
        name = self.deployment.service_name(topic)
        service = iox2.ServiceName.new(name)
        try:
            pubsub = (
                self.node.service_builder(service)
                .publish_subscribe(frame)
                .max_publishers(qos["max_publishers"])
                .max_subscribers(qos["max_subscribers"])
                .subscriber_max_buffer_size(qos["buffer"])
                .history_size(qos["history"])
                .max_nodes(qos["max_nodes"])
                .enable_safe_overflow(qos["safe_overflow"])
                .open_or_create()
            )
        except Exception as e:
            raise IpcError(
                f"{name}: cannot open it with {frame.type_name()} ({ctypes.sizeof(frame)} bytes): "
                f"{e!r}; a deployment built from another layout of the contract runs there"
            ) from None
        try:
            event = (
                self.node.service_builder(service)
                .event()
                .max_notifiers(qos["event"]["max_notifiers"])
                .max_listeners(qos["event"]["max_listeners"])
                .max_nodes(qos["max_nodes"])
                .open_or_create()
            )
        except Exception as e:
            raise IpcError(f"{name}: event service: {e!r}") from None
        return frame, qos, name, pubsub, event

    def publisher(self, topic: str) -> "Publisher":
        frame, qos, name, pubsub, event = self._services(topic)
        try:
            port = (
                pubsub.publisher_builder().max_loaned_samples(qos["max_loaned_samples"]).create()
            )
            notifier = event.notifier_builder().create()
        except Exception as e:
            raise IpcError(
                f"{name}: no publisher: {e!r} (the topic allows {qos['max_publishers']}; "
                "is the service it belongs to running?)"
            ) from None
        return Publisher(name, frame, port, notifier)

    def subscriber(self, topic: str) -> "Subscriber":
        frame, qos, name, pubsub, event = self._services(topic)
        try:
            port = pubsub.subscriber_builder().buffer_size(qos["buffer"]).create()
            listener = event.listener_builder().create()
        except Exception as e:
            raise IpcError(f"{name}: no subscriber: {e!r}") from None
        return Subscriber(name, frame, port, listener)

    def waitset(self) -> "WaitSet":
        return WaitSet()


class Publisher:
    """Publisher and event notifier of one topic."""

    def __init__(self, name: str, frame: type, port, notifier):
        self.name, self.frame = name, frame
        self._port, self._notifier = port, notifier

    def publish_in_place(self, fill: Callable[[WireStruct], bool | None]) -> bool:
        """Loans a sample, lets `fill` write the frame in shared memory (it sees an earlier
        frame's bytes and must set every field it publishes; returning False drops it unsent),
        sends it and wakes the subscribers. Returns whether it was sent."""
        sample = self._port.loan_uninit()
        frame = ctypes.cast(sample.payload_ptr, ctypes.POINTER(self.frame)).contents
        if fill(frame) is False:
            sample.delete()
            return False
        sample.assume_init().send()
        self._notifier.notify()
        return True

    def publish(self, frame: WireStruct) -> None:
        """Sends a copy of a (small) frame and wakes the subscribers."""

        def copy(dst: WireStruct) -> None:
            ctypes.memmove(ctypes.addressof(dst), ctypes.addressof(frame), ctypes.sizeof(frame))

        self.publish_in_place(copy)


class Subscriber:
    """Subscriber and event listener of one topic."""

    def __init__(self, name: str, frame: type, port, listener):
        self.name, self.frame = name, frame
        self._port, self.listener = port, listener

    def drain(self) -> Iterator[WireStruct]:
        """Every frame received since the last call, oldest first, in place in shared memory:
        a frame is valid until the iteration moves on (copy what you keep, `copy()`)."""
        # The wake-ups are consumed first: a frame that lands after this wakes the next wait.
        self.listener.try_wait()
        while True:
            sample = self._port.receive()
            if sample is None:
                return
            yield sample.payload().contents
            sample.delete()

    def copy(self, frame: WireStruct) -> WireStruct:
        return self.frame.from_buffer_copy(frame)


class WaitSet:
    """Waits for frames on subscribers and for intervals; SIGTERM / SIGINT end the wait."""

    def __init__(self):
        self._ws = (
            iox2.WaitSetBuilder.new()
            .signal_handling_mode(iox2.SignalHandlingMode.HandleTerminationRequests)
            .create(iox2.ServiceType.Ipc)
        )
        self._guards: list = []

    def attach(self, subscriber: Subscriber):
        guard = self._ws.attach_notification(subscriber.listener)
        self._guards.append(guard)
        return guard

    def attach_interval(self, seconds: float):
        guard = self._ws.attach_interval(iox2.Duration.from_nanos(int(seconds * 1e9)))
        self._guards.append(guard)
        return guard

    def wait(self, timeout_s: float | None = None) -> tuple[list, bool]:
        """Blocks until an attachment fires (or `timeout_s`). Returns the attachment ids that
        fired and whether the process was asked to stop."""
        if timeout_s is None:
            fired, result = self._ws.wait_and_process()
        else:
            fired, result = self._ws.wait_and_process_with_timeout(
                iox2.Duration.from_nanos(int(timeout_s * 1e9))
            )
        return fired, result == iox2.WaitSetRunResult.TerminationRequest
