"""`pointpolicy`: a deployment's frames from a terminal or a notebook.

    pointpolicy echo --config deploy/config/sim.toml keypoints --count 5
    pointpolicy save --config deploy/config/sim.toml keypoints --seconds 3 --out kp.npz
    pointpolicy policy --config deploy/config/sim.toml     # what pp-policy runs for "python"
    pointpolicy contract                                   # the frames this package speaks

Exit status: 0 done, 1 a port or the wait failed, 2 a mistake in the arguments or the file.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from .contract import CONTRACT, ContractError, WireStruct
from .deployment import ConfigError, Deployment
from .ipc import Ipc, IpcError


def _flat(frame: WireStruct, prefix: str = "") -> dict[str, np.ndarray]:
    """Every field as a numpy value, nested structs as `outer.inner` keys (the images of a
    StereoFrame are left out: 1.8 MB a frame)."""
    out: dict[str, np.ndarray] = {}
    for name, _ in frame._fields_:
        v = getattr(frame, name)
        key = prefix + name
        if key == "images":
            continue
        if isinstance(v, WireStruct):
            out.update(_flat(v, key + "."))
        elif hasattr(v, "_length_"):
            out[key] = np.ctypeslib.as_array(v).copy()
        else:
            out[key] = np.asarray(v)
    return out


def _frames(args, deployment: Deployment):
    """Yields copies of the topic's frames until the count, the duration or a signal."""
    ipc = Ipc(deployment, "pointpolicy-cli")
    sub = ipc.subscriber(args.topic)
    ws = ipc.waitset()
    ws.attach(sub)
    end = time.monotonic() + args.seconds if getattr(args, "seconds", None) else None
    seen = 0
    while True:
        left = None if end is None else end - time.monotonic()
        if left is not None and left <= 0:
            return
        _, stop = ws.wait(min(left, 1.0) if left is not None else 1.0)
        if stop:
            return
        for f in sub.drain():
            yield sub.copy(f)
            seen += 1
            if args.count and seen >= args.count:
                return


def _echo(args, deployment: Deployment) -> int:
    for f in _frames(args, deployment):
        d = _flat(f)
        print(json.dumps({k: v.tolist() for k, v in d.items()}), flush=True)
    return 0


def _save(args, deployment: Deployment) -> int:
    rows = [_flat(f) for f in _frames(args, deployment)]
    if not rows:
        print(f"error: pointpolicy save: no {args.topic} frame in {args.seconds} s", file=sys.stderr)
        return 1
    np.savez(args.out, **{k: np.stack([r[k] for r in rows]) for k in rows[0]})
    print(f"{len(rows)} {args.topic} frames -> {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="pointpolicy", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    topics = sorted(CONTRACT.topics)
    e = sub.add_parser("echo", help="print a topic's frames as JSON lines")
    e.add_argument("--config", required=True)
    e.add_argument("topic", choices=topics)
    e.add_argument("--count", type=int, default=0, help="stop after this many (0: never)")
    e.add_argument("--seconds", type=float, default=None)
    s = sub.add_parser("save", help="save a few seconds of a topic to numpy (.npz)")
    s.add_argument("--config", required=True)
    s.add_argument("topic", choices=topics)
    s.add_argument("--seconds", type=float, default=3.0)
    s.add_argument("--count", type=int, default=0)
    s.add_argument("--out", required=True)
    p = sub.add_parser("policy", help="run the deployment's Python policy (pp-policy does)")
    p.add_argument("--config", required=True)
    p.add_argument("--policy", default=None, help="'module:Class' or 'file.py:Class'")
    sub.add_parser("contract", help="the frames and versions this package speaks")
    args = ap.parse_args(argv)

    if args.command == "contract":
        for name, cls in sorted(CONTRACT.frames.items()):
            print(f"{name:14} {cls.type_name():34} {__import__('ctypes').sizeof(cls):8} bytes")
        return 0
    if args.command == "policy":
        from .policy import serve

        return serve(args.config, args.policy)
    try:
        deployment = Deployment.read(args.config)
        return {"echo": _echo, "save": _save}[args.command](args, deployment)
    except (ConfigError, ContractError) as err:
        print(f"error: pointpolicy {args.command}: {err}", file=sys.stderr)
        return 2
    except IpcError as err:
        print(f"error: pointpolicy {args.command}: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
