"""Export of a trained Point Policy: beside `<name>.onnx` (opset 17, dynamic batch, the task's
token count) its normalisation statistics `<name>.stats.json` (`pp_geometry::normalize`'s
format), its card `<name>.card.json` (what made it, from which data, with which command) and a
parity fixture `<name>.parity.npz` (tokens and PyTorch's chunks, for the runtime's test).
"""

import datetime
import hashlib
import json
import os
import subprocess

import numpy as np
import torch

from .model import CHUNK, HISTORY, ROBOT_POINTS, TOKEN_IN, TOKEN_OUT

CARD_FORMAT = "pointpolicy-model-card"
OPSET = 17


def sha256_of(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def code_commit():
    try:
        here = os.path.dirname(os.path.abspath(__file__))
        out = subprocess.run(["git", "-C", here, "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "-C", here, "status", "--porcelain", "--", ".."], capture_output=True,
                               text=True).stdout.strip()
        return out.stdout.strip() + ("+changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


class RuntimeGraph(torch.nn.Module):
    """A trained PointPolicy's function for `tokens` tokens, laid out for ONNX Runtime's CPU
    kernels (the cycle's latency is all inference, docs/learning.md):

    - every token goes through the Linears as one row of a (batch x tokens, width) matrix, so
      that each Linear is one `Gemm` (a 3-D input makes it a `MatMul` and an `Add`);
    - the attention's reshapes use the token count as a constant (no `Shape`, `Gather`,
      `Concat` chains for a dynamic one);
    - the point projector and the transformer's input embedding, two Linears with nothing
      between them, folded into one (W2 W1, W2 b1 + b2);
    - the GELU in the form ONNX Runtime fuses (`gelu_tanh`).

    The same function as the model to float rounding; `write_onnx` checks it (1e-5)."""

    def __init__(self, model, tokens):
        super().__init__()
        model = model.eval()
        self.model, self.tokens = model, tokens
        policy = model.actor._policy
        projector, wte = model.point_projector[0], policy.transformer.wte
        self.embed = torch.nn.Linear(projector.in_features, wte.out_features)
        with torch.no_grad():
            self.embed.weight.copy_(wte.weight @ projector.weight)
            self.embed.bias.copy_(wte.weight @ projector.bias + wte.bias)
        self.register_buffer("position", policy.transformer.wpe.weight[:tokens].detach().clone())

    def attention(self, attn, x):
        t, width = self.tokens, attn.c_proj.in_features
        q, k, v = attn.c_attn(x).split(width, dim=-1)
        shape = (-1, t, attn.heads, width // attn.heads)
        q, k, v = (a.reshape(shape).transpose(1, 2) for a in (q, k, v))
        att = torch.softmax((q @ k.transpose(-2, -1)) * attn.scale, dim=-1)
        return attn.c_proj((att @ v).transpose(1, 2).reshape(-1, width))

    def forward(self, tokens):
        t, width = self.tokens, self.position.shape[1]
        policy = self.model.actor._policy
        x = self.embed(tokens.reshape(-1, TOKEN_IN))
        x = (x.reshape(-1, t, width) + self.position).reshape(-1, width)
        for block in policy.transformer.h:
            x = x + self.attention(block.attn, block.ln_1(x))
            x = x + block.mlp(block.ln_2(x))
        out = self.model.actor._action_head.net(policy.lm_head(policy.transformer.ln_f(x)))
        out = out.reshape(-1, t, TOKEN_OUT)
        return out + self.model.base(tokens) if self.model.residual else out


def write_onnx(model, tokens, path, check=None):
    """Writes the model for `tokens` tokens per observation, any batch, as `RuntimeGraph`
    lays it out; `check` (tokens (K, T, 30)) are inputs on which the graph must give the
    model's output."""
    model = model.eval()
    graph = RuntimeGraph(model, tokens).eval()
    check = torch.zeros(2, tokens, TOKEN_IN) if check is None else torch.as_tensor(check).float()
    with torch.no_grad():
        differ = (graph(check) - model(check)).abs().max().item()
    if differ > 1e-5:
        raise RuntimeError(f"export: the runtime graph differs from the model by {differ:.2e}")
    example = torch.zeros(1, tokens, TOKEN_IN)
    torch.onnx.export(
        graph, (example,), path, opset_version=OPSET, input_names=["tokens"], output_names=["chunk"],
        dynamic_axes={"tokens": {0: "batch"}, "chunk": {0: "batch"}}, do_constant_folding=True,
    )


def export(model, data, out_dir, name, training, parity, stats=None, point_names=None, task=None):
    """Writes the four files for `model` trained on `data` (a `Dataset`, or None with `stats`,
    `point_names` and `task` given); `parity` holds the fixture's `tokens` (K, T, 30) and,
    where known, the frames they were made of (`data.parity_frames`). Returns the paths."""
    os.makedirs(out_dir, exist_ok=True)
    base = os.path.join(out_dir, name)
    point_names = point_names if point_names is not None else data.point_names
    tokens = ROBOT_POINTS + len(point_names) + 1
    onnx_path, stats_path = base + ".onnx", base + ".stats.json"
    card_path, parity_path = base + ".card.json", base + ".parity.npz"
    write_onnx(model, tokens, onnx_path, check=parity["tokens"])
    # The weights for PyTorch (the benchmark's peer, the offline check): the network is
    # rebuilt from the card's `network` and these.
    torch.save(model.state_dict(), base + ".weights.pt")
    with open(stats_path, "w") as f:
        json.dump(stats if stats is not None else data.stats(), f, indent=2)
    model = model.eval()
    parity_tokens = torch.as_tensor(parity["tokens"]).float()
    with torch.no_grad():
        chunk = model(parity_tokens)
    fixture = {k: np.asarray(v) for k, v in parity.items()}
    fixture["tokens"] = parity_tokens.numpy().astype(np.float32)
    fixture["chunk"] = chunk.numpy().astype(np.float32)
    np.savez(parity_path, **fixture)
    cfg = model.config
    card = {
        "format": CARD_FORMAT,
        "version": 1,
        "name": name,
        "task": task if task is not None else data.task,
        "object_points": point_names,
        "tokens": tokens,
        "history": HISTORY,
        "chunk": CHUNK,
        "input": {"name": "tokens", "shape": ["batch", tokens, TOKEN_IN]},
        "output": {"name": "chunk", "shape": ["batch", tokens, TOKEN_OUT]},
        "opset": OPSET,
        "network": {**cfg, "parameters": sum(p.numel() for p in model.parameters())},
        "dataset": None if data is None else {
            "path": data.path, "sha256": data.sha256, "calibration_sha256": data.calibration_sha256,
            "demos": len(data.demos), "frames": int(data.robot.shape[0]), "hands": data.meta.get("hands"),
        },
        "training": training,
        "files": {
            "onnx": os.path.basename(onnx_path), "onnx_sha256": sha256_of(onnx_path),
            "stats": os.path.basename(stats_path), "stats_sha256": sha256_of(stats_path),
            "parity": os.path.basename(parity_path), "weights": os.path.basename(base + ".weights.pt"),
        },
        "code_commit": code_commit(),
        "torch": torch.__version__,
        "created_utc": datetime.datetime.utcnow().replace(microsecond=0).isoformat() + "Z",
        "licence": "Apache-2.0",
    }
    with open(card_path, "w") as f:
        json.dump(card, f, indent=2)
    return [onnx_path, stats_path, card_path, parity_path, base + ".weights.pt"]


def rewrite_onnx(model_path, command):
    """Writes `<name>.onnx` again from the weights and card beside it (a newer graph layout,
    the same trained function): checked against the parity fixture's PyTorch chunks, and the
    card's hash and export command updated. Returns the path."""
    base = model_path[: -len(".onnx")]
    card, net = load_torch(model_path)
    fixture = np.load(base + ".parity.npz")
    with torch.no_grad():
        differ = (net(torch.from_numpy(fixture["tokens"])) - torch.from_numpy(fixture["chunk"])).abs().max().item()
    if differ > 1e-5:
        raise RuntimeError(f"export: {base}.weights.pt is not the model of {base}.parity.npz ({differ:.2e})")
    write_onnx(net, card["tokens"], model_path, check=fixture["tokens"])
    card["files"]["onnx_sha256"] = sha256_of(model_path)
    card["exported"] = {"command": command, "code_commit": code_commit(), "torch": torch.__version__,
                        "utc": datetime.datetime.utcnow().replace(microsecond=0).isoformat() + "Z"}
    with open(base + ".card.json", "w") as f:
        json.dump(card, f, indent=2)
    return model_path


def load_torch(model_path):
    """The PyTorch network of an exported `<name>.onnx` (its card and weights beside it)."""
    from .model import PointPolicy

    base = model_path[: -len(".onnx")]
    card = json.load(open(base + ".card.json"))
    net = PointPolicy(**{k: v for k, v in card["network"].items() if k != "parameters"})
    net.load_state_dict(torch.load(base + ".weights.pt", map_location="cpu"))
    return card, net.eval()


def loss_curve(log, path, name):
    """The training and held-out losses over the steps, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not log:
        return
    steps = [r["step"] for r in log]
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    ax.plot(steps, [r["train_loss"] for r in log], label="training (mean over the logging window)")
    ax.plot(steps, [r["held_out_loss"] for r in log], label="held-out demos")
    ax.set_xlabel("step")
    ax.set_ylabel("masked NLL (Normal, std 0.1)")
    ax.set_title(f"{name}: loss")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
