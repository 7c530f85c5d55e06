#!/usr/bin/python3
"""Exports a trained descriptor network to ONNX with the tracker's `onnx_features` signature:

    inputs:  image    float32 [1, 3, H, W]  RGB 0..255 (the tracker gives grey as three channels)
    outputs: features float32 [1, C, H/4, W/4]  one unit vector per cell

    /usr/bin/python3 -m correspondence.export --run target/correspondence --views target/sim/correspondence \
        --out models/correspondence

Writes <out>/correspondence.onnx, its card (correspondence.card.json: the data, the command,
the steps and the last validation figures, the file's SHA-256) and a parity fixture
(correspondence.parity.npz: a grey crop of a view and PyTorch's features of it) that the Rust test
replays under ONNX Runtime.
"""

import argparse
import hashlib
import json
import os
import sys

import numpy as np
import torch

from correspondence.data import load_task
from correspondence.model import DIMS, STRIDE, DescriptorNet
from correspondence.train import grey

FORMAT = "pointpolicy-correspondence-model"


# The fixture's image: a crop around the objects (the signature takes any size a whole number of
# cells), small enough to commit beside the model.
FIXTURE_CELLS = (40, 56)


def fixture_crop(view):
    ys, xs = np.nonzero(view.object)
    h, w = view.object.shape
    ch, cw = FIXTURE_CELLS
    top = int(np.clip((ys.mean() if len(ys) else h / 2) - ch / 2, 0, h - ch))
    left = int(np.clip((xs.mean() if len(xs) else w / 2) - cw / 2, 0, w - cw))
    rgb = view.rgb[top * STRIDE : (top + ch) * STRIDE, left * STRIDE : (left + cw) * STRIDE]
    return grey(rgb)


def instance_range(folder):
    seeds = sorted({int(n.split("_")[0]) for n in os.listdir(folder) if n.endswith(".png")})
    return {"first": seeds[0], "count": len(seeds)}


def stages(state):
    """The checkpoints of the runs that made `state`, first to last (each --init's run folder)."""
    chain = [state]
    while chain[0]["args"].get("init"):
        earlier = os.path.join(os.path.dirname(chain[0]["args"]["init"]), "checkpoint.pt")
        if not os.path.exists(earlier):
            raise SystemExit(f"{earlier}: the checkpoint of the run this one started from is needed for the card")
        chain.insert(0, torch.load(earlier))
    return chain


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="the training's --out folder (its checkpoint.pt)")
    p.add_argument("--views", required=True, help="the views it trained on (the fixture's view comes from them)")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    state = torch.load(os.path.join(args.run, "checkpoint.pt"))
    model = DescriptorNet()
    model.load_state_dict(state["model"])
    model.eval()
    os.makedirs(args.out, exist_ok=True)
    onnx_path = os.path.join(args.out, "correspondence.onnx")
    tasks = sorted(d for d in os.listdir(args.views) if os.path.isdir(os.path.join(args.views, d)))
    _, views = load_task(os.path.join(args.views, tasks[0]))
    image = torch.from_numpy(np.ascontiguousarray(fixture_crop(views[0]).transpose(2, 0, 1)))[None].float()
    torch.onnx.export(
        model,
        image,
        onnx_path,
        input_names=["image"],
        output_names=["features"],
        dynamic_axes={"image": {2: "height", 3: "width"}, "features": {2: "rows", 3: "cols"}},
        opset_version=13,
    )
    with torch.no_grad():
        features = model(image).numpy()
    np.savez(os.path.join(args.out, "correspondence.parity.npz"), image=image.numpy(), features=features)
    last = state["log"][-1] if state["log"] else {}
    with open(onnx_path, "rb") as f:
        sha = hashlib.sha256(f.read()).hexdigest()
    card = {
        "format": FORMAT,
        "version": 1,
        "what": "dense descriptors for correspondence between instances of a kind (Dense Object Nets family), "
        "trained on the simulator's drawn instances with a soft cross-entropy over canonical places",
        "signature": {"image": "float32 [1, 3, H, W] RGB 0..255", "features": f"float32 [1, {DIMS}, H/{STRIDE}, W/{STRIDE}]"},
        "stride": STRIDE,
        "dims": DIMS,
        "data": {
            "views": args.views,
            "tasks": tasks,
            "instances": {t: instance_range(os.path.join(args.views, t)) for t in tasks},
            "made_by": "pp-sim correspondence --task <task> --from <first> --count <count> --out <views>",
        },
        # The training's stages, first to last: a run started from another's weights (--init)
        # names that run's command before its own.
        "commands": [
            {
                "command": "/usr/bin/python3 -m correspondence.train " + " ".join(
                    f"--{k.replace('_', '-')} {v}" for k, v in stage["args"].items() if v not in (None, False, True)),
                "steps": stage["step"],
                "seconds": round(stage["log"][-1]["seconds"]) if stage["log"] else None,
            }
            for stage in stages(state)
        ],
        "steps": state["step"],
        "validation": last,
        "onnx_sha256": sha,
        "exported_by": " ".join([os.path.basename(sys.executable), "-m", "correspondence.export", *(argv or sys.argv[1:])]),
    }
    with open(os.path.join(args.out, "correspondence.card.json"), "w") as f:
        json.dump(card, f, indent=1)
    print(onnx_path)


if __name__ == "__main__":
    main()
