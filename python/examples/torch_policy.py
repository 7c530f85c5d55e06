"""A trained Point Policy run through PyTorch instead of ONNX Runtime: the network of an exported
model (`<name>.card.json` and `<name>.weights.pt` beside the `.onnx`, training/pointpolicy), with
the same steps around it as the Rust `onnx` backend (services/policy/src/onnx.rs): the 10-step
history of normalised points as tokens, the chunk de-normalised, temporally ensembled (ACT,
k = 0.01), the ensembled robot points back-tracked to the end-effector pose against the reset
pose, and the gripper through the reference's hysteresis. A starting point for a model the ONNX
export does not cover: change `forward`.

    [policy]
    backend = "python"
    [policy.python]
    policy = "python/examples/torch_policy.py:TorchPolicy"
    options = { model = "models/bread_on_plate/bread_on_plate.onnx", object_points = 10 }

Needs Debian's PyTorch (the project's venv sees it: scripts/setup.sh).
"""

import importlib.util
import json
from collections import deque
from pathlib import Path

import numpy as np
import torch

from pointpolicy import Action, Observation, Policy, PolicyFault

REPO = Path(__file__).resolve().parents[2]


def load_network(model):
    """The PyTorch network of an exported `<name>.onnx`: training/pointpolicy/model.py's
    PointPolicy with the card's shape and `<name>.weights.pt` (loaded by path: the training
    package's name is this package's too)."""
    spec = importlib.util.spec_from_file_location(
        "pp_training_model", REPO / "training" / "pointpolicy" / "model.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    base = model[: -len(".onnx")]
    card = json.loads(Path(base + ".card.json").read_text())
    net = module.PointPolicy(**{k: v for k, v in card["network"].items() if k != "parameters"})
    net.load_state_dict(torch.load(base + ".weights.pt", map_location="cpu"))
    return card, net.eval()

HISTORY, CHUNK, ROBOT_POINTS = 10, 20, 9
ENSEMBLE_K = 0.01
# DESIGN 6: the robot-point frame is the end effector shifted -0.127 m along its z; points 1..8
# are fixed offsets in it (the finger tips at +-0.04 m open).
TSHIFT_Z_M = -0.127
LOCAL_OPEN = np.array(
    [[0, 0.04, 0.16], [0, -0.04, 0.16], [0, 0, 0.08], [0, 0.05, 0.08], [0, -0.05, 0.08],
     [0, 0, 0.04], [0, 0.05, 0.04], [0, -0.05, 0.04]]
)
# A normalised output this far outside [0, 1] is not a prediction to act on (as in Rust).
MAX_EXCURSION = 1.0


def quat_to_matrix(q):
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(r):
    # Shepperd's method, [x, y, z, w].
    t = np.trace(r)
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        return np.array([(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4])
    i = int(np.argmax(np.diag(r)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
    q = np.zeros(4)
    q[i] = s / 4
    q[j] = (r[j, i] + r[i, j]) / s
    q[k] = (r[k, i] + r[i, k]) / s
    q[3] = (r[k, j] - r[j, k]) / s
    return q


def robot_points(position, rotation):
    """The 9 robot points of an end-effector pose, gripper open."""
    origin = position + rotation @ np.array([0.0, 0.0, TSHIFT_Z_M])
    return np.vstack([origin, origin + LOCAL_OPEN @ rotation.T])


def kabsch(a, b):
    """The rotation R minimising sum |R (a_i - mean a) - (b_i - mean b)|^2."""
    ca, cb = a - a.mean(axis=0), b - b.mean(axis=0)
    u, _, vt = np.linalg.svd(ca.T @ cb)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1.0, 1.0, d]) @ u.T


class TorchPolicy(Policy):
    def __init__(self, model, object_points, reset_position_m=(0.45, 0.0, 0.30)):
        model = str(REPO / model) if not Path(model).is_absolute() else str(model)
        base = model[: -len(".onnx")]
        self.card, self.net = load_network(model)
        stats = json.loads(Path(base + ".stats.json").read_text())
        self.lo, self.hi = np.array(stats["min_m"]), np.array(stats["max_m"])
        self.g_lo, self.g_hi = stats["gripper_min"], stats["gripper_max"]
        self.objects = int(object_points)
        if len(self.card["object_points"]) != self.objects:
            raise TypeError(f"{model}: the model takes {len(self.card['object_points'])} object points")
        self.tokens = ROBOT_POINTS + self.objects + 1
        self.reset_rotation = quat_to_matrix([1.0, 0.0, 0.0, 0.0])  # R_x(pi)
        self.reset_points = robot_points(np.asarray(reset_position_m, float), self.reset_rotation)
        torch.set_num_threads(1)
        self.reset()

    def reset(self):
        self.history = deque(maxlen=HISTORY)
        self.chunks = deque(maxlen=CHUNK)
        self.closed = False

    def forward(self, tokens):
        with torch.no_grad():
            return self.net(torch.from_numpy(tokens)[None])[0].numpy()

    def act(self, obs: Observation) -> Action:
        if len(obs.object_points) != self.objects or obs.tracking in ("Lost", "Initialising"):
            raise PolicyFault("OBJECT_POINTS")
        points = np.vstack([obs.robot_points, obs.object_points])
        norm = (points - self.lo) / (self.hi - self.lo + 1e-5)
        g = ((1.0 if obs.gripper_closed else -1.0) - self.g_lo) / (self.g_hi - self.g_lo + 1e-5)
        if not self.history:
            self.history.extend([(norm, g)] * HISTORY)  # padded with the first observation
        else:
            self.history.append((norm, g))
        tokens = np.zeros((self.tokens, 3 * HISTORY), dtype=np.float32)
        for k, (p, gk) in enumerate(self.history):
            tokens[:-1, 3 * k : 3 * k + 3] = p
            tokens[-1, [k, HISTORY + k, 2 * HISTORY + k]] = gk
        out = self.forward(tokens)
        if not np.all(np.isfinite(out)):
            raise PolicyFault("NON_FINITE")
        robot, gripper_token = out[:ROBOT_POINTS], out[-1]
        if np.any(robot < -MAX_EXCURSION) or np.any(robot > 1 + MAX_EXCURSION):
            raise PolicyFault("OUT_OF_RANGE")
        # (9, 60) -> (20 steps, 9 points, 3), de-normalised.
        chunk = robot.reshape(ROBOT_POINTS, CHUNK, 3).transpose(1, 0, 2) * (self.hi - self.lo) + self.lo
        self.chunks.append(chunk)
        # ACT's ensemble: every chunk that predicts this step, the oldest weighted most.
        n = len(self.chunks)
        w = np.exp(-ENSEMBLE_K * np.arange(n))
        preds = np.stack([c[n - 1 - i] for i, c in enumerate(self.chunks)])
        points = (w[:, None, None] * preds).sum(axis=0) / w.sum()
        delta = kabsch(self.reset_points, points)
        rotation = delta @ self.reset_rotation
        position = points[0] - rotation @ np.array([0.0, 0.0, TSHIFT_Z_M])
        value = gripper_token[0] * (self.g_hi - self.g_lo) + self.g_lo
        if not self.closed and value > -0.3:
            self.closed = True
        elif self.closed and value < 0.6:
            self.closed = False
        return Action(
            position_m=position,
            orientation_xyzw=matrix_to_quat(rotation),
            gripper_close=self.closed,
            chunk_robot_points_m=chunk,
            # As the Rust backend reports it: the gripper token's first CHUNK values.
            chunk_gripper=gripper_token[:CHUNK] * (self.g_hi - self.g_lo) + self.g_lo,
        )
