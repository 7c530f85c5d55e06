#!/usr/bin/env python3
"""The closed-loop evaluation (the paper's tables): for each task and row, N episodes of the
whole service set (camera `sim` -> tracker -> policy `onnx` -> controller -> bridge `sim` ->
pp-sim) in lockstep, the services started once per row and never between episodes.

    scripts/eval.py [--tasks close_drawer,bread_on_plate,bottle_upright] [--rows all]
                    [--episodes 30] [--out docs/eval] [--seeds in_domain=10000,...]

Rows: in_domain (the training distribution of positions), held_out (positions outside it),
novel_annotated (the novel instance: another size, shape, colour and pattern, annotated once
itself), unseen (a new drawn instance each episode, never seen in any training, the tracker
given only the training instance's annotation and the learned correspondence model),
distractors (other objects about).
Seeds of a row: `seed`, `seed+1`, ... (defaults below; demos used 1001-1025, tuning 3000-3999);
the unseen row's episode k shows the instance drawn from UNSEEN_INSTANCE_SEED + k.
Writes <out>/eval.md and eval.json (success rate with a 95 % Wilson interval, time to success,
collisions, Holds and deadline misses per row) and <out>/failures/<task>_<row>/*.png, one per
failed episode. Run it after scripts/setup.sh and a release build (scripts/run.sh does both).
"""

import argparse
import datetime
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TASKS = ["close_drawer", "bread_on_plate", "bottle_upright"]
OBJECT_POINTS = {"close_drawer": 6, "bread_on_plate": 10, "bottle_upright": 7}
# Row: (instance, split, distractors, first seed).
ROWS = {
    "in_domain": ("train", "train", False, 10000),
    "held_out": ("train", "held_out", False, 11000),
    "novel_annotated": ("novel", "train", False, 12000),
    "distractors": ("train", "train", True, 13000),
    "unseen": ("drawn", "train", False, 14000),
}
# The unseen row's first instance (pp_sim::scene::UNSEEN_INSTANCES_FROM is 1 000 000: seeds from
# there on are in no training), fixed before any evaluation of it.
UNSEEN_INSTANCE_SEED = 1_010_000
CORRESPONDENCE_MODEL = "models/correspondence/correspondence.onnx"

# The tracker's correspondence per row. SIFT with every instance annotated: the objects' other
# instance has a reference pair of its own, and on each episode's first frame the tracker
# follows the instance whose reference matches best. Looser than SIFT's defaults: a small loaf
# far from where the reference had it (held-out positions) gave fewer than 5 matches passing
# 0.8 and was never placed (tuning seed 3100).
SIFT_EACH_ANNOTATED = """other_instances = ["{novel_reference}/{task}/reference/annotation.json"]

[tracker.correspondence]
ratio = 0.85
min_inliers = 4
"""
# The learned model with the training instance's annotation only (issue 32).
LEARNED_ONE_ANNOTATION = """[tracker.correspondence]
features = "onnx"

[tracker.onnx_features]
model = "{model}"
"""
REFERENCE_SEED = 1000  # the cell's annotated reference: the datasets' (scripts/make_datasets.sh)


def wilson(successes, n, z=1.96):
    """The 95 % Wilson score interval of a success rate."""
    if n == 0:
        return (0.0, 0.0)
    p = successes / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def service_environment():
    """scripts/env.sh's variables (ONNX Runtime's library, MuJoCo's), so that the command runs
    from any shell: without them every policy start fails and a row holds for its whole time."""
    out = subprocess.run(["bash", "-c", "source scripts/env.sh && env -0"], cwd=ROOT, check=True,
                         capture_output=True).stdout
    for entry in filter(None, out.split(b"\0")):
        k, _, v = entry.decode().partition("=")
        os.environ[k] = v


def run(cmd, **kw):
    return subprocess.run(cmd, cwd=ROOT, check=True, **kw)


def reference(task, out, novel=False):
    """The annotated reference of the task's training instance (or of its novel instance), as
    a user annotates a cell once per object."""
    ref = os.path.join(out, "reference_novel" if novel else "reference")
    if not os.path.exists(os.path.join(ref, task, "reference", "annotation.json")):
        run(["target/release/pp-sim", "demos", "--task", task.replace("_", "-"), "--count", "0",
             "--seed", str(REFERENCE_SEED), "--out", ref] + (["--novel"] if novel else []),
            stdout=subprocess.DEVNULL)
    return ref


def run_row(task, row, episodes, seed, out, model, episode_s):
    instance, split, distractors, _ = ROWS[row]
    row_dir = os.path.join(out, "runs", f"{task}_{row}")
    shutil.rmtree(row_dir, ignore_errors=True)
    os.makedirs(row_dir)
    with open(os.path.join(ROOT, "deploy/config/eval.toml")) as f:
        template = f.read()
    if instance == "drawn":
        correspondence = LEARNED_ONE_ANNOTATION.format(model=os.path.join(ROOT, CORRESPONDENCE_MODEL))
        instance_seed = f"instance_seed = {UNSEEN_INSTANCE_SEED}\n"
    else:
        correspondence = SIFT_EACH_ANNOTATED.format(novel_reference=reference(task, out, novel=True), task=task)
        instance_seed = ""
    config = template.format(
        name=f"ev{TASKS.index(task)}{list(ROWS).index(row)}", task=task, instance=instance, split=split,
        instance_seed=instance_seed, distractors=str(distractors).lower(), seed=seed, episodes=episodes,
        episode_s=episode_s, out=row_dir, object_points=OBJECT_POINTS[task], reference=reference(task, out),
        correspondence=correspondence, model=model)
    path = os.path.join(row_dir, "deployment.toml")
    with open(path, "w") as f:
        f.write(config)
    started = time.time()
    with open(os.path.join(row_dir, "run.log"), "w") as log:
        run(["target/release/pointpolicy", "run", "--config", path, "--duration", str(episodes * (episode_s + 30)),
             "--report-json", os.path.join(row_dir, "report.json")], stdout=log, stderr=subprocess.STDOUT)
    wall = time.time() - started
    chosen = {}
    for line in open(os.path.join(row_dir, "run.log")):
        if "instance chosen" in line:
            which = "novel" if "reference_novel" in line else "training"
            chosen[which] = chosen.get(which, 0) + 1
    sim = json.load(open(os.path.join(row_dir, "sim.json")))
    sim["instances_chosen"] = chosen
    report = json.load(open(os.path.join(row_dir, "report.json")))
    return sim, report, wall, row_dir


def median(values):
    values = sorted(values)
    return values[len(values) // 2] if values else None


def summarise(task, row, sim, report, wall, seed):
    eps = sim["episodes"]
    n, wins = len(eps), sum(e["success"] for e in eps)
    lo, hi = wilson(wins, n)
    times = sorted(e["time_to_success_s"] for e in eps if e["success"])
    watchdog = next((s for s in report.get("services", []) if s.get("name") == "watchdog"), {})
    return {
        "task": task, "row": row, "episodes": n, "successes": wins, "success_rate": wins / n if n else 0.0,
        "wilson95": [lo, hi], "seeds": [seed, seed + n - 1],
        # The drawn instances shown (the unseen row): the first and last instance seed.
        "instance_seeds": [min(drawn), max(drawn)] if (drawn := [e["instance_seed"] for e in eps
                                                                 if e.get("instance_seed") is not None]) else None,
        "time_to_success_s": {"median": times[len(times) // 2] if times else None, "mean": sum(times) / len(times) if times else None},
        "collisions": sum(e["collisions"] for e in eps),
        # The watchdog's heartbeat counters: `clamped` counts Run -> Hold, `late` missed cycles.
        "holds": watchdog.get("clamped"),
        "deadline_misses": watchdog.get("late"),
        "hold_time_share": report["verdict_time_s"]["hold"] / max(1e-9, sum(report["verdict_time_s"].values())),
        "cycles": sim["cycles"], "stalled_cycles": sim["stalled_cycles"], "wall_s": wall,
        "episodes_per_min": 60.0 * n / wall if wall else None, "cycles_per_s": sim["cycles"] / wall if wall else None,
        # Which instance's reference the tracker chose on each episode's first frame.
        "instances_chosen": sim.get("instances_chosen", {}),
        "failed_seeds": [e["seed"] for e in eps if not e["success"]],
        # Per failed episode, its cycles and how many of them the world advanced without a new
        # command (a pipeline late or holding), beside the succeeded episodes' median share:
        # whether a failure is the policy's or the machine's.
        "failed_episodes": [{"seed": e["seed"], "cycles": e["cycles"], "stalled_cycles": e.get("stalled_cycles")}
                            for e in eps if not e["success"]],
        "stalled_share_of_successes": median([e.get("stalled_cycles", 0) / max(1, e["cycles"]) for e in eps if e["success"]]),
        # A service that restarted during the row (a crash): the row is not what it measures.
        "restarts": {s["name"]: s["restarts"] for s in report.get("services", []) if s.get("restarts")},
    }


def goal(task, row):
    """Issue 14's success goal for a row, in percent (distractors: within 10 points of in-domain)."""
    return {"in_domain": 95, "held_out": 75 if task == "bottle_upright" else 90, "novel_annotated": 80,
            "unseen": 80}.get(row)


def success_chart(rows, path):
    """An SVG bar chart of the rows' success rates, grouped by task: each bar with its 95 % Wilson
    interval and the row's goal as a dashed mark. Hand-written SVG, so that it needs nothing
    the setup script does not install."""
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    order = [k for k in ROWS if any(r["row"] == k for r in rows)]
    colours = {"in_domain": "#1f77b4", "held_out": "#ff7f0e", "novel_annotated": "#2ca02c",
               "distractors": "#9467bd", "unseen": "#d62728"}
    bar, gap, left, top, height = 34, 28, 60, 40, 300
    group = len(order) * bar + gap
    width = left + len(tasks) * group + 20
    y = lambda pct: top + height * (1 - pct / 100)
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{top + height + 80}" '
           f'font-family="sans-serif" font-size="12">',
           f'<rect width="100%" height="100%" fill="white"/>',
           f'<text x="{left}" y="20" font-size="15">closed-loop success (95 % Wilson interval; dashed: goal)</text>']
    for pct in range(0, 101, 20):
        out.append(f'<line x1="{left}" x2="{width - 20}" y1="{y(pct)}" y2="{y(pct)}" stroke="#ddd"/>'
                   f'<text x="{left - 8}" y="{y(pct) + 4}" text-anchor="end">{pct} %</text>')
    for i, task in enumerate(tasks):
        x0 = left + i * group + gap / 2
        out.append(f'<text x="{x0 + len(order) * bar / 2}" y="{top + height + 40}" text-anchor="middle" '
                   f'font-size="13">{task}</text>')
        for j, row in enumerate(order):
            r = next((r for r in rows if r["task"] == task and r["row"] == row), None)
            if r is None:
                continue
            x, pct = x0 + j * bar, 100 * r["success_rate"]
            lo, hi = (100 * v for v in r["wilson95"])
            cx = x + bar / 2 - 2
            out.append(f'<rect x="{x}" y="{y(pct)}" width="{bar - 4}" height="{y(0) - y(pct)}" '
                       f'fill="{colours[row]}"><title>{task} {row}: {r["successes"]}/{r["episodes"]}</title></rect>')
            out.append(f'<line x1="{cx}" x2="{cx}" y1="{y(lo)}" y2="{y(hi)}" stroke="black"/>'
                       f'<line x1="{cx - 5}" x2="{cx + 5}" y1="{y(lo)}" y2="{y(lo)}" stroke="black"/>'
                       f'<line x1="{cx - 5}" x2="{cx + 5}" y1="{y(hi)}" y2="{y(hi)}" stroke="black"/>')
            g = goal(task, row)
            if g is not None:
                out.append(f'<line x1="{x - 2}" x2="{x + bar - 2}" y1="{y(g)}" y2="{y(g)}" stroke="red" '
                           f'stroke-width="2" stroke-dasharray="4,3"/>')
            out.append(f'<text x="{cx}" y="{top + height + 16}" text-anchor="middle" font-size="10">'
                       f'n={r["episodes"]}</text>')
    for j, row in enumerate(order):
        lx = left + j * 120
        out.append(f'<rect x="{lx}" y="{top + height + 56}" width="12" height="12" fill="{colours[row]}"/>'
                   f'<text x="{lx + 16}" y="{top + height + 66}">{row}</text>')
    out.append("</svg>")
    with open(path, "w") as f:
        f.write("\n".join(out) + "\n")


def markdown(rows, chart=None):
    lines = ["# Closed-loop evaluation\n"]
    runs = list(dict.fromkeys((r["command"], r["machine"], r["cores"], r["started_utc"], r.get("note"))
                              for r in rows))
    for command, machine, cores, started, note in runs:
        made = ", ".join(dict.fromkeys(r["row"] for r in rows if r["command"] == command and r["started_utc"] == started))
        lines.append(f"`{command}` on {machine} ({cores} cores), {started} UTC: {made}"
                     + (f" ({note})" if note else "") + ".\n")
    lines.append("Lockstep, the whole service set, services started once per row. Success rate with its 95 % "
                 "Wilson interval.\n")
    if chart:
        lines.append(f"\n![success rate per row]({chart})\n")
    for task in dict.fromkeys(r["task"] for r in rows):
        lines.append(f"\n## {task}\n")
        lines.append("| row | success | 95 % interval | episodes | seeds | time to success (median s) | collisions | Holds | deadline misses | references chosen | episodes/min | cycles/s |")
        lines.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
        for r in (x for x in rows if x["task"] == task):
            t = r["time_to_success_s"]["median"]
            lines.append(
                f"| {r['row']} | {100 * r['success_rate']:.0f} % ({r['successes']}/{r['episodes']}) | "
                f"{100 * r['wilson95'][0]:.0f}-{100 * r['wilson95'][1]:.0f} % | {r['episodes']} | "
                f"{r['seeds'][0]}-{r['seeds'][1]} | {'-' if t is None else f'{t:.1f}'} | {r['collisions']} | "
                f"{r['holds']} | {r['deadline_misses']} | "
                f"{', '.join(f'{k} {v}' for k, v in sorted(r['instances_chosen'].items())) or ('training, the only one' if r.get('instance_seeds') else '-')} | "
                f"{r['episodes_per_min']:.1f} | {r['cycles_per_s']:.1f} |")
        for r in (x for x in rows if x["task"] == task):
            if r.get("restarts"):
                lines.append(f"\n{r['row']}: **services restarted** {r['restarts']} (see runs/{task}_{r['row']}/run.log)")
            if r.get("instance_seeds"):
                lines.append(f"\n{r['row']}: episode k shows the instance drawn from seed "
                             f"{r['instance_seeds'][0]} + k (seeds {r['instance_seeds'][0]}-{r['instance_seeds'][1]})")
            if r["failed_seeds"]:
                # Rows evaluated before the stall counts were kept list their seeds only.
                failed = ", ".join(f"{e['seed']} ({e['stalled_cycles']} of {e['cycles']} cycles stalled)"
                                   for e in r["failed_episodes"]) if "failed_episodes" in r \
                    else ", ".join(str(s) for s in r["failed_seeds"])
                share = r.get("stalled_share_of_successes")
                lines.append(f"\n{r['row']}: failed seeds {failed}"
                             + (f"; the succeeded episodes' median {100 * share:.0f} % stalled" if share is not None else "")
                             + f" (pictures in failures/{task}_{r['row']}/)")
    lines.append("\nObject points: SIFT correspondence with the annotated reference of each instance (the "
                 "training one and the novel one, each annotated once); the tracker follows, per episode, "
                 "the instance its first frame matches best ('references chosen'). The unseen row: the "
                 f"learned correspondence model ({CORRESPONDENCE_MODEL}) and the training instance's "
                 "annotation only.")
    return "\n".join(lines) + "\n"


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default=",".join(TASKS))
    p.add_argument("--rows", default=",".join(ROWS))
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--episode-s", type=float, default=30.0)
    p.add_argument("--seeds", default="", help="row=first seed, ... (overrides the defaults)")
    p.add_argument("--models", default="models", help="<dir>/<task>/<task>.onnx")
    p.add_argument("--out", default="target/eval")
    p.add_argument("--docs", help="also write each task's report (<task>.md, .json, _success.svg) and up to 3 failure pictures per row here (docs/eval)")
    p.add_argument("--redraw", metavar="DIR", help="only write the reports (<task>.md) and their charts in DIR again from their <task>.json")
    args = p.parse_args()
    if args.redraw:
        every = []
        for task in TASKS:
            report = os.path.join(ROOT, args.redraw, f"{task}.json")
            if os.path.exists(report):
                with open(report) as f:
                    rows = json.load(f)["rows"]
                success_chart(rows, os.path.join(ROOT, args.redraw, f"{task}_success.svg"))
                with open(os.path.join(ROOT, args.redraw, f"{task}.md"), "w") as f:
                    f.write(markdown(rows, f"{task}_success.svg"))
                every += rows
        success_chart(every, os.path.join(ROOT, args.redraw, "success.svg"))
        return
    service_environment()
    out = os.path.abspath(os.path.join(ROOT, args.out))
    os.makedirs(out, exist_ok=True)
    seeds = {k: v[3] for k, v in ROWS.items()}
    for kv in filter(None, args.seeds.split(",")):
        k, v = kv.split("=")
        seeds[k] = int(v)
    started = datetime.datetime.utcnow().replace(microsecond=0).isoformat()
    provenance = {"command": " ".join(["scripts/eval.py"] + sys.argv[1:]), "machine": platform.node(),
                  "cores": os.cpu_count(), "started_utc": started}
    results = []
    for task in args.tasks.split(","):
        model = os.path.abspath(os.path.join(ROOT, args.models, task, f"{task}.onnx"))
        for row in args.rows.split(","):
            sim, report, wall, row_dir = run_row(task, row, args.episodes, seeds[row], out, model, args.episode_s)
            r = summarise(task, row, sim, report, wall, seeds[row])
            r.update(provenance)
            results.append(r)
            failures = os.path.join(row_dir, "failures")
            dest = os.path.join(out, "failures", f"{task}_{row}")
            shutil.rmtree(dest, ignore_errors=True)
            if os.path.isdir(failures):
                shutil.copytree(failures, dest)
            print(f"eval: {task} {row}: {r['successes']}/{r['episodes']} "
                  f"({100 * r['wilson95'][0]:.0f}-{100 * r['wilson95'][1]:.0f} %), {wall:.0f} s", flush=True)
    with open(os.path.join(out, "eval.json"), "w") as f:
        json.dump({"command": " ".join(sys.argv), "machine": platform.node(), "started_utc": started,
                   "rows": results}, f, indent=2)
    success_chart(results, os.path.join(out, "success.svg"))
    with open(os.path.join(out, "eval.md"), "w") as f:
        f.write(markdown(results, "success.svg"))
    print(os.path.join(out, "eval.md"))
    if args.docs:
        docs = os.path.join(ROOT, args.docs)
        os.makedirs(docs, exist_ok=True)
        # One report per task; a row evaluated now replaces its last run, the task's other rows
        # are kept with the command that made them.
        for task in args.tasks.split(","):
            report = os.path.join(docs, f"{task}.json")
            kept = json.load(open(report))["rows"] if os.path.exists(report) else []
            fresh = [r for r in results if r["task"] == task]
            rows = [r for r in kept if not any(f["row"] == r["row"] for f in fresh)] + fresh
            rows.sort(key=lambda r: list(ROWS).index(r["row"]))
            with open(report, "w") as f:
                json.dump({"rows": rows}, f, indent=2)
            success_chart(rows, os.path.join(docs, f"{task}_success.svg"))
            with open(os.path.join(docs, f"{task}.md"), "w") as f:
                f.write(markdown(rows, f"{task}_success.svg"))
        for r in results:  # a row evaluated again keeps no pictures of its last run
            shutil.rmtree(os.path.join(docs, "failures", f"{r['task']}_{r['row']}"), ignore_errors=True)
        failures = os.path.join(out, "failures")
        for row in sorted(os.listdir(failures)) if os.path.isdir(failures) else []:
            if not any(row == f"{r['task']}_{r['row']}" for r in results):
                continue
            dest = os.path.join(docs, "failures", row)
            shutil.rmtree(dest, ignore_errors=True)
            os.makedirs(dest)
            for png in sorted(os.listdir(os.path.join(failures, row)))[:3]:
                shutil.copy(os.path.join(failures, row, png), os.path.join(dest, png))
        print(docs)


if __name__ == "__main__":
    main()
