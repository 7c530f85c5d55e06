"""Exports the official CoTracker3 online checkpoint to the ONNX signature pp-tracker's `onnx`
point tracker runs (services/tracker/src/onnx_tracker.rs):

    inputs:  video   float32 [1, 16, 3, H, W]  RGB 0..255, oldest frame first
             queries float32 [1, N, 3]         (frame index in the window, x, y), pixels
    outputs: tracks     float32 [1, 16, N, 2]  x, y per frame of the window
             visibility float32 [1, 16, N]     probability the point is seen

The online model keeps state between its steps; the export makes each call stateless: it runs
the model's first step on the whole window (the window is the state, and the tracker slides it
one frame per call: window 16, step 1). Needs PyTorch and the co-tracker repository (network, a
GPU to run it at the cycle rate); not run on the development VM, which has neither.

    pip install torch==2.5.1 git+https://github.com/facebookresearch/co-tracker
    python scripts/models/export_cotracker3_online.py cotracker3_online.onnx
    # then [tracker] point_tracker = "onnx", [tracker.onnx] model = "cotracker3_online.onnx"
"""

import sys

import torch

WINDOW = 16


class Stateless(torch.nn.Module):
    """One window in, the window's tracks out."""

    def __init__(self, online):
        super().__init__()
        self.online = online

    def forward(self, video, queries):
        self.online(video_chunk=video, is_first_step=True, queries=queries, grid_size=0)
        tracks, visibility = self.online(video_chunk=video, grid_size=0)
        return tracks, visibility.float()


def main(out: str) -> None:
    online = torch.hub.load("facebookresearch/co-tracker", "cotracker3_online").eval()
    model = Stateless(online)
    video = torch.zeros(1, WINDOW, 3, 480, 640)
    queries = torch.tensor([[[0.0, 320.0, 240.0]]])
    torch.onnx.export(
        model, (video, queries), out, opset_version=17,
        input_names=["video", "queries"], output_names=["tracks", "visibility"],
        dynamic_axes={"video": {3: "H", 4: "W"}, "queries": {1: "N"},
                      "tracks": {2: "N"}, "visibility": {2: "N"}})
    print(out)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "cotracker3_online.onnx")
