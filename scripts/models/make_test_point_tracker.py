"""Writes services/tracker/models/test_point_tracker.onnx: a small ONNX model with the signature
of CoTracker3 online as pp-tracker runs it (scripts/models/export_cotracker3_online.py), that
keeps every query where it was asked and says it visible. The tracker's ONNX backend is tested
against it (the contract: names, shapes, types, the window), not the quality of its tracks.

    inputs:  video   float32 [1, T, 3, H, W]  RGB 0..255, oldest frame first (T = 16)
             queries float32 [1, N, 3]        (frame index in the window, x, y), pixels
    outputs: tracks     float32 [1, T, N, 2]  x, y per frame of the window
             visibility float32 [1, T, N]     probability the point is seen

    python3 -m venv /tmp/onnx-venv && /tmp/onnx-venv/bin/pip install onnx==1.17.0
    /tmp/onnx-venv/bin/python scripts/models/make_test_point_tracker.py
"""

import os
import sys

import onnx
from onnx import TensorProto, helper

WINDOW = 16


def build() -> onnx.ModelProto:
    video = helper.make_tensor_value_info("video", TensorProto.FLOAT, [1, WINDOW, 3, "H", "W"])
    queries = helper.make_tensor_value_info("queries", TensorProto.FLOAT, [1, "N", 3])
    tracks = helper.make_tensor_value_info("tracks", TensorProto.FLOAT, [1, WINDOW, "N", 2])
    visibility = helper.make_tensor_value_info("visibility", TensorProto.FLOAT, [1, WINDOW, "N"])
    const = lambda name, values, dims: helper.make_node(  # noqa: E731
        "Constant", [], [name],
        value=helper.make_tensor(name + "_v", TensorProto.INT64, dims, values))
    nodes = [
        # xy = queries[:, :, 1:3]                                  [1, N, 2]
        const("starts", [1], [1]), const("ends", [3], [1]), const("axes", [2], [1]),
        helper.make_node("Slice", ["queries", "starts", "ends", "axes"], ["xy"]),
        # tracks = tile(unsqueeze(xy, 1), [1, T, 1, 1])            [1, T, N, 2]
        const("ax1", [1], [1]),
        helper.make_node("Unsqueeze", ["xy", "ax1"], ["xy1"]),
        const("reps", [1, WINDOW, 1, 1], [4]),
        helper.make_node("Tile", ["xy1", "reps"], ["tracks_raw"]),
        # The video takes part (a model that ignored it would not check the input's shape):
        # tracks + 0 * mean(video).
        helper.make_node("ReduceMean", ["video"], ["video_mean"], keepdims=0),
        helper.make_node("Constant", [], ["zero"],
                         value=helper.make_tensor("zero_v", TensorProto.FLOAT, [], [0.0])),
        helper.make_node("Mul", ["video_mean", "zero"], ["nothing"]),
        helper.make_node("Add", ["tracks_raw", "nothing"], ["tracks"]),
        # visibility = ones like tracks[..., 0]                     [1, T, N]
        const("s0", [0], [1]), const("e1", [1], [1]), const("a3", [3], [1]),
        helper.make_node("Slice", ["tracks", "s0", "e1", "a3"], ["first"]),
        helper.make_node("Squeeze", ["first", "a3"], ["first_sq"]),
        helper.make_node("Mul", ["first_sq", "zero"], ["zeros"]),
        helper.make_node("Constant", [], ["one"],
                         value=helper.make_tensor("one_v", TensorProto.FLOAT, [], [1.0])),
        helper.make_node("Add", ["zeros", "one"], ["visibility"]),
    ]
    graph = helper.make_graph(nodes, "test_point_tracker", [video, queries], [tracks, visibility])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)],
                              producer_name="pointpolicy make_test_point_tracker.py")
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


if __name__ == "__main__":
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out = sys.argv[1] if len(sys.argv) > 1 else os.path.join(
        root, "services", "tracker", "models", "test_point_tracker.onnx")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    onnx.save(build(), out)
    print(out)
