"""Training windows from a `pp-demos` dataset (DESIGN 10).

For each frame t of each demo (frames at the control rate): the observation is the history of
frames t-9..t (padded at the start by repeating the demo's first frame) of every robot and
object point and of the gripper; the targets are, for each robot point and the gripper, the
next 20 frames t+1..t+20 (past the end the last frame repeats). Tokens, as the runtime builds
them (`pp_geometry::observation`): per point its 10 normalised xyz flattened oldest first, then
one gripper token, the 10 normalised gripper values tiled 3 times; targets per robot point its
20 future xyz, for the gripper the 20 future values tiled 3 times. Object tokens have no target
(zeros) and mask 0.

All windows are built once, as tensors: the training loop then only indexes them, and no loader
competes with the model for the machine's cores.
"""

import hashlib
import json

import numpy as np
import torch

from .model import CHUNK, HISTORY, ROBOT_POINTS

FORMAT = "pointpolicy-dataset"
GRIPPER_MIN, GRIPPER_MAX = -2.0, 2.0
RANGE_EPS = 1e-5


class Dataset:
    """A dataset file: its arrays, metadata and normalisation statistics."""

    def __init__(self, path):
        with open(path, "rb") as f:
            raw = f.read()
        self.path = str(path)
        self.sha256 = hashlib.sha256(raw).hexdigest()
        d = np.load(path)
        self.meta = json.loads(str(d["meta"]))
        if self.meta.get("format") != FORMAT or self.meta.get("version") != 1:
            raise ValueError(f"{path}: not a {FORMAT} version 1 file")
        self.task = self.meta["task"]
        self.point_names = self.meta["point_names"]
        self.robot = d["robot_points"].astype(np.float64)
        self.objects = d["object_points"].astype(np.float64)
        self.gripper = d["gripper"].astype(np.float64)
        self.valid = d["valid"]
        ends = d["episode_ends"].astype(int)
        self.demos = [(0 if i == 0 else ends[i - 1], e) for i, e in enumerate(ends)]
        self.demo_names = [m["name"] for m in self.meta["demos"]]
        self.norm_min = d["norm_min"].astype(np.float64)
        self.norm_max = d["norm_max"].astype(np.float64)
        self.calibration_sha256 = str(d["calibration_sha256"])

    @property
    def object_count(self):
        return len(self.point_names)

    @property
    def tokens(self):
        return ROBOT_POINTS + self.object_count + 1

    def stats(self):
        """The normalisation statistics in `pp_geometry::normalize`'s file format."""
        return {
            "format": "pointpolicy-norm-stats",
            "version": 1,
            "min_m": self.norm_min.tolist(),
            "max_m": self.norm_max.tolist(),
            "gripper_min": GRIPPER_MIN,
            "gripper_max": GRIPPER_MAX,
        }

    def normalise_points(self, p):
        return (p - self.norm_min) / (self.norm_max - self.norm_min + RANGE_EPS)

    def denormalise_points(self, p):
        return p * (self.norm_max - self.norm_min) + self.norm_min

    @staticmethod
    def normalise_gripper(g):
        return (g - GRIPPER_MIN) / (GRIPPER_MAX - GRIPPER_MIN + RANGE_EPS)

    @staticmethod
    def denormalise_gripper(g):
        return g * (GRIPPER_MAX - GRIPPER_MIN) + GRIPPER_MIN


def split_demos(dataset, held_out, first=None):
    """Demo indices for training and the last `held_out` for judging (never trained on), of
    the first `first` demos (all by default)."""
    n = len(dataset.demos) if first is None else min(first, len(dataset.demos))
    if held_out >= n:
        raise ValueError(f"{dataset.path}: {n} demos, cannot hold out {held_out}")
    return list(range(n - held_out)), list(range(n - held_out, n))


def demo_points(dataset, e):
    """One demo's robot points (L, 9, 3) and object points (L, P, 3) in metres, and its
    gripper (L,)."""
    s, end = dataset.demos[e]
    return (dataset.robot[s:end], dataset.objects[s:end].reshape(end - s, dataset.object_count, 3),
            dataset.gripper[s:end])


def windows(dataset, demo_indices, extra=()):
    """(tokens, targets, mask) tensors, float32: (S, T, 30), (S, T, 60), (T,), one sample per
    frame of the given demos and of the `extra` ones ((robot, objects, gripper) in metres, as
    `demo_points` gives them: augmented copies)."""
    n = dataset.object_count
    tokens, targets = [], []
    for robot_m, objects_m, gripper in [demo_points(dataset, e) for e in demo_indices] + list(extra):
        robot = dataset.normalise_points(robot_m)  # (L, 9, 3)
        objects = dataset.normalise_points(objects_m)
        points = np.concatenate([robot, objects], axis=1)  # (L, P, 3)
        grip = dataset.normalise_gripper(gripper)  # (L,)
        length = robot.shape[0]
        for t in range(length):
            past = np.clip(np.arange(t - HISTORY + 1, t + 1), 0, None)
            future = np.clip(np.arange(t + 1, t + 1 + CHUNK), None, length - 1)
            obs_points = points[past].transpose(1, 0, 2).reshape(-1, HISTORY * 3)  # (P, 30)
            obs_grip = np.tile(grip[past], 3)[None]  # (1, 30)
            tokens.append(np.concatenate([obs_points, obs_grip], axis=0))
            fut_robot = robot[future].transpose(1, 0, 2).reshape(ROBOT_POINTS, CHUNK * 3)
            fut_objects = np.zeros((n, CHUNK * 3))
            fut_grip = np.tile(grip[future], 3)[None]
            targets.append(np.concatenate([fut_robot, fut_objects, fut_grip], axis=0))
    mask = np.array([1.0] * ROBOT_POINTS + [0.0] * n + [1.0])
    as_t = lambda a: torch.from_numpy(np.asarray(a, dtype=np.float32))
    return as_t(tokens), as_t(targets), as_t(mask)


def parity_frames(dataset, demo_index, count):
    """The first `count` frames of a demo as the runtime sees them (robot points, object
    points, gripper -1/1, float64) and the tokens training makes of them (float32): the
    fixture on which the service's observation and inference are checked against PyTorch."""
    s, end = dataset.demos[demo_index]
    count = min(count, end - s)
    tokens, _, _ = windows(dataset, [demo_index])
    n = dataset.object_count
    return {
        "frames_robot": dataset.robot[s:s + count],
        "frames_objects": dataset.objects[s:s + count].reshape(count, n, 3),
        "frames_gripper": dataset.gripper[s:s + count],
        "tokens": tokens[:count],
    }
