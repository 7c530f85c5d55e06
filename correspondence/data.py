"""The views `pp-sim correspondence` writes: per task a folder of `<seed>_<camera>.png` with its
ground truth `<seed>_<camera>.npz` (`object` [h, w]: 0 none, else the part's index + 1;
`place` [h, w, 3]: the cell's place in the part's canonical frame) and `manifest.json`.

Views of instances the manifest keeps from training (`unseen_instances_from`) are refused: the
simulator's split is the one place that says which those are.
"""

import json
import os
import re

import matplotlib.image
import numpy as np

FORMAT = "pointpolicy-correspondence-views"
NAME = re.compile(r"^(\d+)_(.+)\.png$")


class ViewsError(Exception):
    """A views folder that cannot be trained on; the message names the file."""


class View:
    """One rendered view and its ground truth."""

    def __init__(self, task: str, seed: int, camera: str, rgb: np.ndarray, obj: np.ndarray, place: np.ndarray):
        self.task, self.seed, self.camera = task, seed, camera
        self.rgb = rgb  # uint8 [H, W, 3]
        self.object = obj  # int64 [h, w]
        self.place = place  # float32 [h, w, 3]


def load_task(folder: str, allow_unseen: bool = False) -> tuple[dict, list[View]]:
    """The manifest and every view of one task's folder."""
    path = os.path.join(folder, "manifest.json")
    try:
        with open(path) as f:
            manifest = json.load(f)
    except (OSError, ValueError) as e:
        raise ViewsError(f"{path}: {e}") from e
    if manifest.get("format") != FORMAT or manifest.get("version") != 1:
        raise ViewsError(f"{path}: field `format`: expected {FORMAT!r} version 1")
    unseen_from = int(manifest["unseen_instances_from"])
    views = []
    for name in sorted(os.listdir(folder)):
        m = NAME.match(name)
        if not m:
            continue
        seed, camera = int(m.group(1)), m.group(2)
        if seed >= unseen_from and not allow_unseen:
            raise ViewsError(
                f"{os.path.join(folder, name)}: instance {seed} is kept from training (from {unseen_from} on)"
            )
        rgb = (matplotlib.image.imread(os.path.join(folder, name))[..., :3] * 255.0 + 0.5).astype(np.uint8)
        truth = np.load(os.path.join(folder, f"{seed}_{camera}.npz"))
        obj, place = truth["object"].astype(np.int64), truth["place"].astype(np.float32)
        stride = manifest["stride"]
        if obj.shape != (rgb.shape[0] // stride, rgb.shape[1] // stride) or place.shape != obj.shape + (3,):
            raise ViewsError(f"{os.path.join(folder, name)}: ground truth of shape {obj.shape}, image {rgb.shape}")
        views.append(View(manifest["task"], seed, camera, rgb, obj, place))
    if len({v.seed for v in views}) < 2:
        raise ViewsError(f"{folder}: views of fewer than two instances")
    return manifest, views


def split_by_seed(views: list[View], validation_share: float) -> tuple[list[View], list[View]]:
    """Training and validation views, by instance: no instance in both."""
    seeds = sorted({v.seed for v in views})
    # Two at least: a validation pair is of two instances.
    n_val = max(2, int(round(len(seeds) * validation_share)))
    if len(seeds) - n_val < 2:
        raise ViewsError(f"{len(seeds)} instances: too few for training and validation")
    val = set(seeds[-n_val:])
    return [v for v in views if v.seed not in val], [v for v in views if v.seed in val]
