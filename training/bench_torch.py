"""PyTorch's eager forward of a trained policy at batch 1 (the peer of the policy service's
benchmark): the model of `<model dir>/checkpoint.pt`, one thread, on the parity fixture's
tokens in turn; prints one JSON line of milliseconds per forward.

    /usr/bin/python3 training/bench_torch.py models/bread_on_plate/bread_on_plate.onnx 2000
"""

import json
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from pointpolicy.export import load_torch  # noqa: E402


def main():
    model_path, iterations = sys.argv[1], int(sys.argv[2])
    torch.set_num_threads(1)
    base = model_path[: -len(".onnx")]
    _, net = load_torch(model_path)
    tokens = torch.from_numpy(np.load(base + ".parity.npz")["tokens"])
    times = []
    with torch.no_grad():
        for i in range(iterations + 50):
            x = tokens[i % tokens.shape[0]].unsqueeze(0)
            t0 = time.perf_counter()
            net(x)
            if i >= 50:
                times.append((time.perf_counter() - t0) * 1e3)
    times.sort()
    print(json.dumps({"samples": len(times), "p50_ms": times[len(times) // 2],
                      "p99_ms": times[int(round((len(times) - 1) * 0.99))], "max_ms": times[-1]}))


if __name__ == "__main__":
    main()
