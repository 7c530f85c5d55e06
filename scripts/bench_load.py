#!/usr/bin/env python3
"""The runtime under CPU load, with and without SCHED_FIFO (issue: safety that survives faults).

Runs the skeleton deployment (every service: pattern camera, tracker, scripted policy,
controller, loopback bridge, watchdog) for --seconds, once on a quiet machine and twice with
`stress-ng --cpu N` busy on every core: once as deploy/config/skeleton.toml has it (every
service in SCHED_OTHER), once with the robot PC's real-time settings of
deploy/config/pointpolicy.toml (memory locked, SCHED_FIFO: bridge 80, watchdog 70,
controller 65, tracker and policy 60, camera 50). Prints a markdown table: deadline misses
(the watchdog's late + missed cycles), Holds, time in Run, and the latency per stage (p50 / p99
from the launcher's report).

    scripts/bench_load.py --seconds 60        # needs root (or CAP_SYS_NICE) for SCHED_FIFO
"""

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LAUNCHER = os.path.join(ROOT, "target", "release", "pointpolicy")

REALTIME = {
    "camera": 50,
    "tracker": 60,
    "policy": 60,
    "controller": 65,
    "franka-bridge": 80,
    "watchdog": 70,
}


def config(name, realtime):
    with open(os.path.join(ROOT, "deploy", "config", "skeleton.toml")) as f:
        text = f.read()
    text = re.sub(r'(?m)^name = "skeleton"$', f'name = "{name}"', text, count=1)
    assert f'name = "{name}"' in text, "skeleton.toml: no deployment name to replace"
    text = text.replace("[deployment]\n", "[deployment]\nstate_dir = \"%s\"\n" % os.path.join(
        tempfile.gettempdir(), f"pp-bench-{name}-state"), 1)
    if realtime:
        for service, prio in REALTIME.items():
            text += f"\n[{service}.realtime]\nlock_memory = true\nfifo_priority = {prio}\n"
    return text


def run(label, seconds, load, realtime, workdir):
    path = os.path.join(workdir, f"{label}.toml")
    with open(path, "w") as f:
        f.write(config(f"bench{label}", realtime))
    report = os.path.join(workdir, f"{label}.json")
    stress = None
    if load:
        stress = subprocess.Popen(
            ["stress-ng", "--cpu", str(os.cpu_count()), "--timeout", f"{seconds + 10}s", "--quiet"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    try:
        out = subprocess.run(
            [LAUNCHER, "run", "--config", path, "--duration", str(seconds), "--report-json", report],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
    finally:
        if stress:
            stress.terminate()
            stress.wait()
    if out.returncode != 0:
        sys.exit(f"bench_load: {label}: pointpolicy exited {out.returncode}:\n{out.stdout[-3000:]}")
    with open(report) as f:
        return json.load(f)


def row(label, r):
    watchdog = next(s for s in r["services"] if s["name"] == "watchdog")
    lat = r["latency"]
    t = r["verdict_time_s"]
    total = max(t["run"] + t["hold"] + t["stop"], 1e-9)
    stage = lambda s: f'{lat[s]["p50_ms"]:.2f} / {lat[s]["p99_ms"]:.2f}'
    cycles = watchdog["handled"] + watchdog["late"] + watchdog["rejected"]
    return (
        f'| {label} | {cycles} | {watchdog["late"]} | {watchdog["clamped"]} | '
        f'{100 * t["run"] / total:.0f} % | {stage("tracker")} | {stage("policy")} | '
        f'{stage("controller")} | {stage("capture->command")} |'
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    args = ap.parse_args()
    if not os.path.exists(LAUNCHER):
        sys.exit("bench_load: build first: cargo build --release --workspace --bins")
    if shutil.which("stress-ng") is None:
        sys.exit("bench_load: stress-ng is not installed (scripts/setup.sh installs it)")
    with tempfile.TemporaryDirectory() as workdir:
        rows = [
            row("quiet, SCHED_OTHER", run("quiet", args.seconds, False, False, workdir)),
            row("stress-ng on every core, SCHED_OTHER", run("other", args.seconds, True, False, workdir)),
            row("stress-ng on every core, SCHED_FIFO", run("fifo", args.seconds, True, True, workdir)),
        ]
    print(f"`scripts/bench_load.py --seconds {args.seconds:g}` ({os.cpu_count()} cores)\n")
    print("| run | cycles | late or missed | Holds | time in Run | tracker p50 / p99 ms | "
          "policy | controller | capture->command |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(r)


if __name__ == "__main__":
    main()
