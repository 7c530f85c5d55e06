"""Writes services/tracker/models/test_features.onnx: a small ONNX model with the signature of a
learned dense-feature extractor as pp-tracker's `onnx` correspondence runs it (the reference
uses DIFT, a diffusion model's features): a fixed random 7x7 convolution, 64 channels, stride 1,
each kernel of zero mean. It describes each pixel by its neighbourhood's texture (not its
brightness; 64 channels so that unrelated texture is not similar by chance), so matching its features finds a shifted texture:
the backend is tested against it (the contract, the matching), not for semantic matches.

    inputs:  image    float32 [1, 3, H, W]  RGB 0..255
    outputs: features float32 [1, C, h, w]  one C-vector per cell; stride H / h

    /tmp/onnx-venv/bin/python scripts/models/make_test_features.py
"""

import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

CHANNELS = 64
KERNEL = 7


def build() -> onnx.ModelProto:
    rng = np.random.default_rng(7)
    weights = rng.standard_normal((CHANNELS, 3, KERNEL, KERNEL)).astype(np.float32)
    weights -= weights.mean(axis=(1, 2, 3), keepdims=True)
    weights /= 255.0
    image = helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "H", "W"])
    features = helper.make_tensor_value_info("features", TensorProto.FLOAT, [1, CHANNELS, "H", "W"])
    nodes = [
        helper.make_node("Conv", ["image", "w"], ["features"],
                         kernel_shape=[KERNEL, KERNEL], pads=[KERNEL // 2] * 4),
    ]
    graph = helper.make_graph(nodes, "test_features", [image], [features],
                              initializer=[numpy_helper.from_array(weights, "w")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)],
                              producer_name="pointpolicy make_test_features.py")
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


if __name__ == "__main__":
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out = sys.argv[1] if len(sys.argv) > 1 else os.path.join(
        root, "services", "tracker", "models", "test_features.onnx")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    onnx.save(build(), out)
    print(out)
