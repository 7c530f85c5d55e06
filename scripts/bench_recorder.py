#!/usr/bin/env python3
"""What recording costs the pipeline: a deployment run with and without pp-recorder,
alternating, and the capture-to-command latency of each run from the launcher's report.

    scripts/bench_recorder.py [--deployment sim|skeleton] [--rounds 3] [--seconds 14]
                              [--control-rate-hz HZ] [--recorder-cpu N]
                              [--json target/bench/recorder-<deployment>.json]

`sim`: deploy/config/sim.toml (software rendering, the tracker, the trained policy, lockstep
at 6 Hz; the recorder encodes 12 views a second). `skeleton`: deploy/config/skeleton.toml (the
test-pattern camera at 30 frames a second, so the recorder encodes 60 views a second, the
scripted policy, the loopback arm), where the pipeline's own latency is a few milliseconds and
a cost of the recorder would show.

Run after scripts/run.sh (the release build and the task's reference). Prints the median over
the rounds of each run's p50 and p99, and the p50 and p99 of all the rounds' cycles pooled (from
the launcher's latency histograms), each with the ratio with/without; the goal is p99 worse by at
most 5 %. With a run's 100-200 cycles its p99 is its second or third largest (runs of the same build
gave 0.45 to 1.95 ms on the 2-core VM, docs/benchmarks.md): the pooled figure is the one to
judge.
`--control-rate-hz` runs the deployment at another rate (the skeleton's camera gives 30 frames a
second: at 30 every frame is a cycle, five times the samples, the recorder's work the same).
`--recorder-cpu N` gives the recorder CPU N alone and every other service the rest.

The pooled ratios come with a 95 % interval, the rounds of each arm resampled: runs of one build
differ more than their cycles do, so it is the number of rounds that narrows it (30 rounds of
10 s at 30 Hz gave about +-10 % at p99 on the 2-core VM, docs/benchmarks.md).
"""

import argparse
import json
import os
import random
import shutil
import statistics
import subprocess
import tomllib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def environment():
    out = subprocess.run(["bash", "-c", "source scripts/env.sh && env -0"], cwd=ROOT, check=True,
                         capture_output=True).stdout
    for entry in filter(None, out.split(b"\0")):
        k, _, v = entry.decode().partition("=")
        os.environ[k] = v


def toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return repr(v)


def write_toml(table, path):
    """Writes a two-level table (sections and their sub-tables) as TOML."""
    lines = []

    def section(name, t):
        lines.append(f"[{name}]")
        subs = []
        for k, v in t.items():
            if isinstance(v, dict):
                subs.append((f"{name}.{k}", v))
            else:
                lines.append(f"{k} = {toml_value(v)}")
        lines.append("")
        for n, s in subs:
            section(n, s)

    for name, t in table.items():
        section(name, t)
    with open(path, "w") as f:
        f.write("\n".join(lines))


def pin(cfg, recorder_cpu):
    """The recorder on a core of its own, every other service on the rest (the launcher, a
    supervisor, is left where the kernel puts it)."""
    n = os.cpu_count()
    others = [c for c in range(n) if c != recorder_cpu]
    for service in cfg["launcher"]["services"]:
        section = cfg.setdefault(service, {})
        realtime = section.setdefault("realtime", {})
        realtime["cpus"] = [recorder_cpu] if service == "recorder" else others


def run(deployment, with_recorder, seconds, out, control_rate_hz=None, recorder_cpu=None):
    with open(os.path.join(ROOT, f"deploy/config/{deployment}.toml"), "rb") as f:
        cfg = tomllib.load(f)
    if "recorder" not in cfg:
        cfg["recorder"] = {}
        cfg["launcher"]["services"].insert(0, "recorder")
    if control_rate_hz:
        cfg["deployment"]["control_rate_hz"] = control_rate_hz
    tag = "with" if with_recorder else "without"
    cfg["deployment"]["name"] = f"benchrec-{deployment}-{tag}"
    cfg["deployment"]["state_dir"] = os.path.join(out, f"state-{tag}")
    shutil.rmtree(cfg["deployment"]["state_dir"], ignore_errors=True)
    cfg["recorder"]["folder"] = os.path.join(out, "recordings")
    if not with_recorder:
        cfg["launcher"]["services"] = [s for s in cfg["launcher"]["services"] if s != "recorder"]
    if recorder_cpu is not None:
        pin(cfg, recorder_cpu)
    path = os.path.join(out, f"{tag}.toml")
    write_toml(cfg, path)
    report = os.path.join(out, f"{tag}.json")
    subprocess.run([os.path.join(ROOT, "target/release/pointpolicy"), "run", "--config", path,
                    "--duration", str(seconds), "--report-json", report], cwd=ROOT, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    with open(report) as f:
        r = json.load(f)
    lat = r["latency"]["capture->command"]
    rec = next((s for s in r["services"] if s["name"] == "recorder"), None)
    return {"p50_ms": lat["p50_ms"], "p99_ms": lat["p99_ms"], "samples": lat["samples"],
            "histogram_us": lat["histogram_us"], "views_dropped": rec["rejected"] if rec else None}


def pooled_quantile(runs, q):
    """The q-quantile (ms) of every cycle of `runs`, from their histograms merged."""
    counts = {}
    for r in runs:
        for value, n in r["histogram_us"]:
            counts[value] = counts.get(value, 0) + n
    total = sum(counts.values())
    rank = max(1, round(q * total))
    seen = 0
    for value in sorted(counts):
        seen += counts[value]
        if seen >= rank:
            return value / 1e3
    return 0.0


def bootstrap_ratio(without, with_, q, resamples=2000, seed=1):
    """A 95 % interval of the pooled q-quantile's ratio with / without: the rounds of each arm
    drawn again with replacement. Runs of the same build differ by more than their cycles do
    (each start places the services anew), so the round is the unit that is resampled."""
    rng = random.Random(seed)
    ratios = sorted(
        pooled_quantile(rng.choices(with_, k=len(with_)), q)
        / pooled_quantile(rng.choices(without, k=len(without)), q)
        for _ in range(resamples))
    return ratios[int(0.025 * resamples)], ratios[int(0.975 * resamples) - 1]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--deployment", choices=["sim", "skeleton"], default="sim")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=int, default=14)
    ap.add_argument("--control-rate-hz", type=float)
    ap.add_argument("--recorder-cpu", type=int,
                    help="give the recorder this CPU alone and the other services the rest")
    ap.add_argument("--json")
    a = ap.parse_args()
    a.json = a.json or os.path.join(ROOT, f"target/bench/recorder-{a.deployment}.json")
    environment()
    out = os.path.join(ROOT, f"target/bench/recorder-{a.deployment}")
    shutil.rmtree(out, ignore_errors=True)
    os.makedirs(out)
    runs = {"without": [], "with": []}
    for i in range(a.rounds):
        # Each arm first in every other round: a drift of the machine (its other tenants, the
        # page cache) falls on both arms alike.
        for tag in ("without", "with") if i % 2 == 0 else ("with", "without"):
            r = run(a.deployment, tag == "with", a.seconds, out, a.control_rate_hz,
                    a.recorder_cpu)
            runs[tag].append(r)
            print(f"round {i + 1} {tag:7} recorder: capture->command p50 {r['p50_ms']:.2f} ms "
                  f"p99 {r['p99_ms']:.2f} ms ({r['samples']} cycles, views dropped "
                  f"{r['views_dropped']})", flush=True)
    med = {t: {k: statistics.median(x[k] for x in rs) for k in ("p50_ms", "p99_ms")}
           for t, rs in runs.items()}
    pooled = {t: {"p50_ms": pooled_quantile(rs, 0.5), "p99_ms": pooled_quantile(rs, 0.99),
                  "samples": sum(x["samples"] for x in rs)} for t, rs in runs.items()}
    ratio = {k: med["with"][k] / med["without"][k] for k in ("p50_ms", "p99_ms")}
    pooled_ratio = {k: pooled["with"][k] / pooled["without"][k] for k in ("p50_ms", "p99_ms")}
    print()
    print("| capture -> command (ms) | median of runs p50 | p99 | all cycles pooled p50 | p99 | cycles |")
    print("|---|---|---|---|---|---|")
    for t in ("without", "with"):
        print(f"| {t} the recorder | {med[t]['p50_ms']:.3f} | {med[t]['p99_ms']:.3f} | "
              f"{pooled[t]['p50_ms']:.3f} | {pooled[t]['p99_ms']:.3f} | {pooled[t]['samples']} |")
    print(f"| ratio with / without | {ratio['p50_ms']:.3f} | {ratio['p99_ms']:.3f} | "
          f"{pooled_ratio['p50_ms']:.3f} | {pooled_ratio['p99_ms']:.3f} | |")
    interval = {k: bootstrap_ratio(runs["without"], runs["with"], q)
                for k, q in (("p50_ms", 0.5), ("p99_ms", 0.99))}
    print(f"| 95 % interval of the pooled ratio (rounds resampled) | | | "
          f"{interval['p50_ms'][0]:.3f}-{interval['p50_ms'][1]:.3f} | "
          f"{interval['p99_ms'][0]:.3f}-{interval['p99_ms'][1]:.3f} | |")
    os.makedirs(os.path.dirname(a.json), exist_ok=True)
    with open(a.json, "w") as f:
        json.dump({"runs": runs, "median": med, "ratio": ratio, "pooled": pooled,
                   "pooled_ratio": pooled_ratio, "pooled_ratio_interval": interval}, f, indent=1)


if __name__ == "__main__":
    main()
