"""Policies written in Python: `pp-policy` with `backend = "python"` becomes this host.

```toml
[policy]
backend = "python"
[policy.python]
interpreter = ".deps/python-venv/bin/python"   # what pp-policy runs (exec: same pid, same unit)
policy = "python/examples/circle_policy.py:CirclePolicy"   # or "package.module:Class"
options = { radius_m = 0.05 }                  # keyword arguments of the class
```

The host does what the Rust policy service does around its backend: on every cycle frame (a
KeypointFrame with a cycle id) it builds an `Observation`, asks the policy to `act`, and
publishes the ActionFrame in place with the cycle's stamps (`t_action_ns` set when it is
written); a new episode, or a restarted camera or tracker, calls `reset()`; heartbeats at the
deployment's rate say Running, or Faulted with the fault's code while the last cycle published
nothing (`PolicyFault`, a non-finite or malformed action, an exception in `act`); SIGTERM
ends it with a Stopping heartbeat. The controller, the watchdog and the safety envelope treat
its actions exactly as the Rust policy's: a late or malformed one is rejected and counted.
"""

from __future__ import annotations

import ctypes
import hashlib
import hmac
import importlib
import importlib.util
import logging
import os
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .contract import ContractError, WireStruct
from .deployment import ConfigError, Deployment
from .ipc import Ipc, IpcError

log = logging.getLogger("pp-policy")

# Gripper pointing down: a rotation of pi about the base x axis (DESIGN 6's R_x(pi)).
DOWN_XYZW = (1.0, 0.0, 0.0, 0.0)


def monotonic_ns() -> int:
    """CLOCK_MONOTONIC, the clock of every stamp of the runtime."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


class PolicyFault(Exception):
    """Raised by `act` for a cycle it cannot act on: no action is published, the heartbeat
    says Faulted with `code` (a `policy_faults` value of the contract) and the watchdog holds."""

    def __init__(self, code: str = "OUT_OF_RANGE", message: str = ""):
        super().__init__(message or code)
        self.code = code


@dataclass
class Observation:
    """One cycle's input, copied out of shared memory (the policy may keep it)."""

    cycle_id: int
    episode: int
    #: (9, 3) robot key points, base frame, metres (DESIGN 6, point 0 first).
    robot_points: np.ndarray
    #: (n, 3) object key points, base frame, metres.
    object_points: np.ndarray
    #: (n,) bool: seen in both views and triangulated this cycle.
    object_visible: np.ndarray
    #: "Ok", "Degraded", "Lost" or "Initialising".
    tracking: str
    gripper_closed: bool
    #: The KeypointFrame itself (a copy), for anything else it carries (stamps, flags).
    frame: WireStruct


@dataclass
class Action:
    """What a policy answers: the end-effector target and the gripper, and optionally the
    predicted chunk (robot points of the next CHUNK_LEN cycles, and gripper values)."""

    position_m: Any
    orientation_xyzw: Any = DOWN_XYZW
    gripper_close: bool = False
    chunk_robot_points_m: Any = None
    chunk_gripper: Any = None


class Policy:
    """Base class of a Python policy. `act` runs once per cycle; keep it within the cycle's
    deadline (the controller rejects a stale action)."""

    def act(self, obs: Observation) -> Action:
        raise NotImplementedError

    def reset(self) -> None:
        """A new episode starts (or a restarted camera or tracker left a gap in the history)."""


def load_policy(spec: str, options: dict[str, Any]) -> Policy:
    """`"path/to/file.py:Class"` or `"package.module:Class"`, built with `options` as keywords."""
    where, _, cls_name = spec.rpartition(":")
    if not where or not cls_name:
        raise ConfigError(
            f"key `policy.python.policy`: expected 'module:Class' or 'file.py:Class', found {spec!r}"
        )
    if where.endswith(".py"):
        path = Path(where)
        if not path.is_file():
            raise ConfigError(f"key `policy.python.policy`: no file {where}")
        mod_spec = importlib.util.spec_from_file_location(path.stem, path)
        module = importlib.util.module_from_spec(mod_spec)
        sys.modules[path.stem] = module
        mod_spec.loader.exec_module(module)
    else:
        module = importlib.import_module(where)
    cls = getattr(module, cls_name, None)
    if cls is None:
        raise ConfigError(f"key `policy.python.policy`: {where} has no {cls_name}")
    try:
        return cls(**options)
    except TypeError as e:
        raise ConfigError(f"key `policy.python.options`: {cls_name}: {e}") from None


class _Systemd:
    """READY, WATCHDOG (at half the unit's WatchdogSec) and STOPPING, as the Rust services send."""

    def __init__(self):
        addr = os.environ.get("NOTIFY_SOCKET")
        self.addr = ("\0" + addr[1:]) if addr and addr.startswith("@") else addr
        usec = os.environ.get("WATCHDOG_USEC")
        self.every_ns = int(usec) * 500 if usec and usec.isdigit() else None
        self.last_ns = 0

    def _send(self, msg: bytes) -> None:
        if not self.addr:
            return
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
            try:
                s.sendto(msg, self.addr)
            except OSError:
                pass

    def ready(self) -> None:
        self._send(b"READY=1")

    def alive(self) -> None:
        if self.every_ns is not None and monotonic_ns() - self.last_ns >= self.every_ns:
            self.last_ns = monotonic_ns()
            self._send(b"WATCHDOG=1")

    def stopping(self) -> None:
        self._send(b"STOPPING=1")


class Host:
    """The service loop around one policy."""

    def __init__(self, deployment: Deployment, policy: Policy):
        c = deployment.contract
        self.c = c
        self.policy = policy
        self.deployment = deployment
        self.epoch = monotonic_ns()
        self.ipc = Ipc(deployment, "policy")
        self.keypoints = self.ipc.subscriber("keypoints")
        self.actions = self.ipc.publisher("action")
        self.beats = self.ipc.publisher("heartbeat")
        self.beat = c.frames["Heartbeat"]()
        # Heartbeats are signed (the contract's `mac`): the watchdog judges by no other.
        self.key = deployment.key("policy")
        self.mac_offset = type(self.beat).mac.offset
        self.beat.epoch = self.epoch
        self.beat.service = c.services["policy"]
        self.beat.pid = os.getpid()
        self.beat.last_cycle_id = c.constants["NO_CYCLE"]
        self.beat_period_ns = int(1e9 / deployment.heartbeat_hz)
        self.states = c.enums["ServiceState"]
        self.faults = c.flags["policy_faults"]
        self.no_cycle = c.constants["NO_CYCLE"]
        self.chunk_len = c.constants["CHUNK_LEN"]
        self.robot_points = c.constants["ROBOT_POINTS"]
        self.fault = 0
        self.episode = 0
        self.camera_epoch: int | None = None
        self.tracker_epoch: int | None = None
        self.systemd = _Systemd()
        self.complaints = 0

    def sign(self, frame) -> None:
        """Writes `frame`'s MAC: HMAC-SHA256 under the service's key over every byte before the
        mac field, its first `mac.bytes` (the contract's `mac`)."""
        covered = ctypes.string_at(ctypes.addressof(frame), self.mac_offset)
        tag = hmac.new(self.key, covered, hashlib.sha256).digest()[: self.c.mac["bytes"]]
        ctypes.memmove(ctypes.addressof(frame) + self.mac_offset, tag, len(tag))

    def send_beat(self, state: str | None = None) -> None:
        b = self.beat
        b.seq += 1
        b.t_ns = monotonic_ns()
        if state is None:
            state = "Running" if self.fault == 0 else "Faulted"
        b.state = self.states[state]
        b.fault = self.fault
        self.sign(b)
        self.beats.publish(b)
        if state != "Faulted":
            self.systemd.alive()

    def _restarted(self, obs: WireStruct) -> bool:
        cam, trk = obs.stamps.cycle_epoch, obs.epoch
        restarted = (self.camera_epoch is not None and self.camera_epoch != cam) or (
            self.tracker_epoch is not None and self.tracker_epoch != trk
        )
        self.camera_epoch, self.tracker_epoch = cam, trk
        return restarted

    def observation(self, f: WireStruct) -> Observation:
        n = int(min(f.object_count, self.c.constants["MAX_OBJECT_POINTS"]))
        mask = int(f.object_visible_mask)
        return Observation(
            cycle_id=int(f.cycle_id),
            episode=int(f.stamps.episode),
            robot_points=f.np("robot_points_m").copy(),
            object_points=f.np("object_points_m")[:n].copy(),
            object_visible=np.array([(mask >> i) & 1 == 1 for i in range(n)], dtype=bool),
            tracking=self.c.enum_name("TrackingStatus", int(f.tracking)),
            gripper_closed=bool(f.gripper_closed),
            frame=self.keypoints.copy(f),
        )

    def _checked(self, a: Any) -> tuple:
        """(position, unit quaternion, gripper close, chunk or None, chunk gripper or None)."""
        if not isinstance(a, Action):
            raise PolicyFault("OUT_OF_RANGE", f"act returned {type(a).__name__}, not an Action")
        p = np.asarray(a.position_m, dtype=np.float64).reshape(3)
        q = np.asarray(a.orientation_xyzw, dtype=np.float64).reshape(4)
        chunk = gripper = None
        if a.chunk_robot_points_m is not None:
            chunk = np.asarray(a.chunk_robot_points_m, dtype=np.float32).reshape(
                self.chunk_len, self.robot_points, 3
            )
        if a.chunk_gripper is not None:
            gripper = np.asarray(a.chunk_gripper, dtype=np.float32).reshape(self.chunk_len)
        for v in (p, q, chunk, gripper):
            if v is not None and not np.all(np.isfinite(v)):
                raise PolicyFault("NON_FINITE")
        n = float(np.linalg.norm(q))
        if not 0.5 < n < 2.0:
            raise PolicyFault("OUT_OF_RANGE", f"orientation of norm {n:.3f}")
        return p, q / n, bool(a.gripper_close), chunk, gripper

    def on_cycle(self, f: WireStruct) -> None:
        if f.stamps.episode != self.episode:
            self.episode = int(f.stamps.episode)
            self.policy.reset()
            log.info("new episode %d: history cleared", self.episode)
        if self._restarted(f):
            self.beat.counters.resyncs += 1
            self.policy.reset()
            log.info("a restarted camera or tracker: history cleared")
        try:
            p, q, gripper_close, chunk, gripper = self._checked(self.policy.act(self.observation(f)))
            self.fault = 0
        except PolicyFault as e:
            self.fault = self.faults.get(e.code, self.faults["OUT_OF_RANGE"])
            self._complain(f"cycle {f.cycle_id}: no action: {e}")
        except (ValueError, TypeError) as e:  # a malformed action (shapes, types)
            self.fault = self.faults["OUT_OF_RANGE"]
            self._complain(f"cycle {f.cycle_id}: malformed action: {e}")
        except Exception as e:  # the model itself failed
            self.fault = self.faults["INFERENCE"]
            self._complain(f"cycle {f.cycle_id}: act failed: {e!r}")
        if self.fault == 0:

            def fill(a: WireStruct) -> None:
                a.cycle_id = f.cycle_id
                a.epoch = self.epoch
                a.target_pose.np("position_m")[:] = p
                a.target_pose.np("orientation_xyzw")[:] = q
                a.gripper_close = 1 if gripper_close else 0
                a._reserved = 0
                a.np("chunk_robot_points_m")[:] = 0.0 if chunk is None else chunk
                a.np("chunk_gripper")[:] = (
                    (1.0 if gripper_close else -1.0) if gripper is None else gripper
                )
                a.stamps = f.stamps
                a.stamps.t_action_ns = monotonic_ns()

            self.actions.publish_in_place(fill)
            self.beat.counters.handled += 1
        else:
            self.beat.counters.rejected += 1
        self.beat.last_cycle_id = f.cycle_id

    def _complain(self, message: str) -> None:
        # The first few of a kind in full, then one line in a hundred: a policy faulting every
        # cycle must not fill the journal.
        self.complaints += 1
        if self.complaints <= 5 or self.complaints % 100 == 0:
            log.warning("%s (%d so far)", message, self.complaints)

    def run(self) -> int:
        ws = self.ipc.waitset()
        on_keypoints = ws.attach(self.keypoints)
        tick = ws.attach_interval(self.beat_period_ns / 1e9)
        self.send_beat("Starting")
        self.systemd.ready()
        log.info("ready: acting on cycle frames with %s", type(self.policy).__name__)
        while True:
            fired, stop = ws.wait()
            if stop:
                break
            for a in fired:
                if a.has_event_from(on_keypoints):
                    for f in self.keypoints.drain():
                        if f.cycle_id == self.no_cycle:
                            continue  # tracked frames between cycles feed the tracker only
                        self.on_cycle(f)
                        if monotonic_ns() - self.beat.t_ns >= self.beat_period_ns:
                            self.send_beat()
                if a.has_event_from(tick):
                    self.send_beat()
        log.info("stopping reason=Signal")
        self.systemd.stopping()
        self.send_beat("Stopping")
        return 0


def serve(config: str, spec: str | None = None) -> int:
    """Runs the policy of the deployment file `config` (or `spec`) until SIGTERM / SIGINT."""
    logging.basicConfig(
        level=os.environ.get("POINTPOLICY_LOG", "INFO").upper(),
        format="%(asctime)s %(levelname)s pp-policy[python]: %(message)s",
        stream=sys.stderr,
    )
    try:
        deployment = Deployment.read(config)  # its errors name the file
        try:
            section = deployment.section("policy.python")
            spec = spec or section.get("policy")
            if not isinstance(spec, str):
                raise ConfigError(
                    "key `policy.python.policy`: expected 'module:Class' or 'file.py:Class'"
                )
            options = section.get("options", {})
            if not isinstance(options, dict):
                raise ConfigError("key `policy.python.options`: expected a table")
            try:
                policy = load_policy(spec, options)
            except ConfigError:
                raise
            except Exception as e:  # the policy's module or constructor failed
                raise ConfigError(f"key `policy.python.policy`: {spec}: {e!r}") from None
        except ConfigError as e:
            raise ConfigError(f"{config}: {e}") from None
    except (ConfigError, ContractError) as e:
        print(f"error: pp-policy: {e}", file=sys.stderr)
        return 2
    try:
        host = Host(deployment, policy)
    except ConfigError as e:  # its key: missing or not a key
        print(f"error: pp-policy: {e}", file=sys.stderr)
        return 2
    except IpcError as e:
        print(f"error: pp-policy: {e}", file=sys.stderr)
        return 1
    return host.run()
