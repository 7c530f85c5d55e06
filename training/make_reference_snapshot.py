"""A snapshot in the reference implementation's layout, for the test of the export path
(no reference checkpoint is published): a Point Policy with random weights saved as the
reference's `save_snapshot` does (`actor`, `point_projector` state dicts, the actor's attention
mask buffers `..._policy.transformer.h.{i}.attn.bias` of its 20-entry block, optimiser
placeholders), and the chunks that network gives for some tokens, to compare the export with.

    /usr/bin/python3 training/make_reference_snapshot.py OUT_DIR TOKENS
"""

import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from pointpolicy.model import PointPolicy, TOKEN_IN  # noqa: E402


def main():
    out, tokens = sys.argv[1], int(sys.argv[2])
    os.makedirs(out, exist_ok=True)
    torch.manual_seed(7)
    net = PointPolicy(block_size=20, dim=256, layers=4, heads=2, dropout=0.1).eval()
    # Not an initialised network: weights of every scale, as a trained one has.
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    actor = net.actor.state_dict()
    for i in range(4):
        actor[f"_policy.transformer.h.{i}.attn.bias"] = torch.ones(1, 1, 20, 20)
    payload = {
        "actor": actor,
        "point_projector": net.point_projector.state_dict(),
        "actor_opt": None,
        "point_opt": None,
        "max_episode_len": 1000,
    }
    torch.save(payload, os.path.join(out, "snapshot.pt"))
    x = torch.rand(5, tokens, TOKEN_IN)
    with torch.no_grad():
        y = net(x)
    np.savez(os.path.join(out, "expected.npz"), tokens=x.numpy(), chunk=y.numpy())


if __name__ == "__main__":
    main()
