#!/usr/bin/python3
"""Exports a pretrained vision backbone from the user's own environment (DINOv2 by default) to
ONNX with the tracker's `onnx_features` signature, for real cells, where the objects are not
the simulator's kinds and a larger model (on a GPU machine, issue 31) is at hand:

    inputs:  image    float32 [1, 3, 480, 640]  RGB 0..255 (the tracker gives grey as three channels)
    outputs: features float32 [1, C, 480 / S, 640 / S]  one vector per cell, stride S

    python3 -m correspondence.export_backbone --out /etc/pointpolicy/models/dinov2 \\
        [--hub facebookresearch/dinov2 | --hub /path/to/a/clone/of/dinov2] [--model dinov2_vits14] \\
        [--stride 8]

The backbone comes from torch.hub (a clone on disk with `--hub DIR`, or GitHub where the
machine can reach it); nothing here downloads at run time. The image is normalised as the
backbone was trained (ImageNet mean and spread) and resized so that its patches fall on the
tracker's cells: a ViT of patch P sees (480 / S) x (640 / S) patches, the image scaled by
P / S. The output is the last layer's patch tokens, one per cell, which `onnx_features`
normalises.

The image size is fixed at export (a ViT's position embeddings are interpolated to the patch
grid when traced): the tracker's images are 640 x 480 (`shared_types::method`).

Settings the tracker then needs, in `[tracker.correspondence]` `features = "onnx"` and
`[tracker.onnx_features]`: `model` (this file). DINOv2's cosine similarities between two
instances of a kind are lower than the shipped model's: set `min_similarity` from the
reference pair of your own cell (`pp-annotate` shows each point's transfer; 0.6 is the shipped
model's value, not this one's), and keep `ratio` at 0.8.
Not run in this project (no model hub is reachable from its machines); the shipped model is
`models/correspondence` (docs/decisions/0007).
"""

import argparse
import hashlib
import json
import os

import torch
import torch.nn as nn
import torch.nn.functional as F

HEIGHT, WIDTH = 480, 640  # shared_types::method::IMAGE_HEIGHT, IMAGE_WIDTH
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class OnCells(nn.Module):
    """A ViT backbone behind the tracker's signature: RGB 0..255 in, patch tokens on a grid of
    stride `stride` out."""

    def __init__(self, backbone, patch: int, stride: int):
        super().__init__()
        self.backbone = backbone
        self.rows, self.cols = HEIGHT // stride, WIDTH // stride
        self.size = (self.rows * patch, self.cols * patch)
        self.register_buffer("mean", 255.0 * torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", 255.0 * torch.tensor(IMAGENET_STD).view(1, 3, 1, 1))

    def forward(self, image):
        x = (image - self.mean) / self.std
        x = F.interpolate(x, size=self.size, mode="bilinear", align_corners=False)
        tokens = self.backbone.forward_features(x)["x_norm_patchtokens"]  # [1, rows * cols, C]
        return tokens.transpose(1, 2).reshape(1, -1, self.rows, self.cols)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--hub", default="facebookresearch/dinov2",
                   help="torch.hub repository, or a folder holding a clone of it")
    p.add_argument("--model", default="dinov2_vits14")
    p.add_argument("--stride", type=int, default=8, help="pixels per output cell (divides 480 and 640)")
    args = p.parse_args(argv)
    if HEIGHT % args.stride or WIDTH % args.stride:
        p.error(f"--stride {args.stride} does not divide {WIDTH} x {HEIGHT}")
    source = "local" if os.path.isdir(args.hub) else "github"
    backbone = torch.hub.load(args.hub, args.model, source=source).eval()
    patch = backbone.patch_embed.patch_size[0]
    model = OnCells(backbone, patch, args.stride).eval()
    image = 255.0 * torch.rand(1, 3, HEIGHT, WIDTH)
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "features.onnx")
    torch.onnx.export(model, image, path, input_names=["image"], output_names=["features"], opset_version=17)
    with torch.no_grad():
        features = model(image)
    with open(path, "rb") as f:
        sha = hashlib.sha256(f.read()).hexdigest()
    card = {
        "what": f"{args.model} patch tokens under the tracker's onnx_features signature",
        "backbone": {"hub": args.hub, "model": args.model, "patch": patch},
        "signature": {"image": f"float32 [1, 3, {HEIGHT}, {WIDTH}] RGB 0..255",
                      "features": f"float32 {list(features.shape)}"},
        "stride": args.stride,
        "onnx_sha256": sha,
    }
    with open(os.path.join(args.out, "features.card.json"), "w") as f:
        json.dump(card, f, indent=1)
    print(path)


if __name__ == "__main__":
    main()
