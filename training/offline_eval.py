#!/usr/bin/python3
"""The offline check of a trained policy: on its held-out demos (never trained on, named in
its card), the error of the predicted chunk per horizon step (mm, mean over the 9 robot
points and every frame whose future is inside the demo), beside a constant-velocity baseline
(each robot point goes on at its last step's velocity). Prints a markdown table.

    /usr/bin/python3 training/offline_eval.py models/bread_on_plate/bread_on_plate.onnx ...
"""

import json
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from pointpolicy.data import Dataset, windows  # noqa: E402
from pointpolicy.export import load_torch  # noqa: E402
from pointpolicy.model import CHUNK, ROBOT_POINTS  # noqa: E402

STEPS_SHOWN = [1, 2, 5, 10, 15, 20]


def evaluate(model_path, on_training=False):
    card, net = load_torch(model_path)
    data = Dataset(card["dataset"]["path"])
    held = [data.demo_names.index(n) for n in card["training"]["held_out_demos"]]
    if on_training:
        held = [i for i in range(len(data.demos)) if i not in held][:3]
    err_model = [[] for _ in range(CHUNK)]
    err_cv = [[] for _ in range(CHUNK)]
    for e in held:
        s, end = data.demos[e]
        robot = data.robot[s:end]  # (L, 9, 3), metres
        tokens, _, _ = windows(data, [e])
        with torch.no_grad():
            chunk = net(tokens).numpy()  # (L, T, 60), normalised
        length = end - s
        for t in range(length):
            pred = chunk[t, :ROBOT_POINTS].reshape(ROBOT_POINTS, CHUNK, 3).transpose(1, 0, 2)
            pred = data.denormalise_points(pred)
            velocity = robot[t] - robot[max(t - 1, 0)]
            for h in range(1, CHUNK + 1):
                if t + h >= length:
                    break
                truth = robot[t + h]
                err_model[h - 1].append(1e3 * np.linalg.norm(pred[h - 1] - truth, axis=1).mean())
                err_cv[h - 1].append(1e3 * np.linalg.norm(robot[t] + h * velocity - truth, axis=1).mean())
    return card, [np.mean(v) for v in err_model], [np.mean(v) for v in err_cv], [len(v) for v in err_model]


def main():
    on_training = "--training-demos" in sys.argv
    for path in [a for a in sys.argv[1:] if not a.startswith("--")]:
        card, model, cv, counts = evaluate(path, on_training)
        print(f"\n{card['task']} ({os.path.basename(path)}, held-out demos "
              f"{', '.join(card['training']['held_out_demos'])}; mm, mean over the 9 robot points)\n")
        print("| horizon step | " + " | ".join(str(h) for h in STEPS_SHOWN) + " |")
        print("|---|" + "---|" * len(STEPS_SHOWN))
        print("| policy | " + " | ".join(f"{model[h - 1]:.1f}" for h in STEPS_SHOWN) + " |")
        print("| constant velocity | " + " | ".join(f"{cv[h - 1]:.1f}" for h in STEPS_SHOWN) + " |")
        print("| frames | " + " | ".join(str(counts[h - 1]) for h in STEPS_SHOWN) + " |")
        beats = all(m < c for m, c in zip(model, cv))
        print(f"\npolicy below the baseline at every one of the {CHUNK} steps: {'yes' if beats else 'no'}")


if __name__ == "__main__":
    main()
