"""ONNX Runtime's Python output on a parity fixture: runs `<model>.onnx` on the fixture's
tokens and writes the chunks to an NPZ, so a test compares them with PyTorch's (in the fixture)
and with the Rust service's. Runs with the onnxruntime venv that scripts/setup.sh makes
(.deps/onnxruntime-venv), which is not Debian's python3 with PyTorch.

    .deps/onnxruntime-venv/bin/python training/ort_check.py MODEL.onnx PARITY.npz OUT.npz
"""

import sys

import numpy as np
import onnxruntime as ort


def main():
    model, parity, out = sys.argv[1:4]
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    session = ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])
    tokens = np.load(parity)["tokens"]
    (chunk,) = session.run(["chunk"], {"tokens": tokens})
    np.savez(out, chunk=chunk.astype(np.float32), onnxruntime=np.array(ort.__version__))
    torch_chunk = np.load(parity)["chunk"]
    print(f"onnxruntime {ort.__version__}: max |ort - torch| = {np.abs(chunk - torch_chunk).max():.3e}")


if __name__ == "__main__":
    main()
