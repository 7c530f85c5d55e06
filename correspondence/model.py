"""The descriptor network and its correspondence loss.

A fully convolutional network: two stride-2 stages to the 4x4 cells of the ground truth, then
dilated residual blocks that see a whole object (a receptive field of about 150 pixels), and a
1x1 projection to `DIMS` unit vectors. It takes RGB in 0..255 as the tracker gives it and
normalises inside, so that the exported graph has the backend's signature.

The loss is a soft cross-entropy over cells: an anchor cell of image A is to match the cells of
image B (another instance of the kind) whose canonical places are nearest its own, weighted by
a Gaussian of the canonical distance, against every other object cell of B and a sample of its
background.
"""

import torch
import torch.nn as nn
import torch.nn.functional as F

DIMS = 24
STRIDE = 4
WIDTH = 48
# Of the canonical distance (the part's half sizes are 1): the spread of a match's weight.
SIGMA = 0.12
TEMPERATURE = 0.07
# Mean and spread of the images' channels (RGB, 0..255), for the normalisation inside.
MEAN = (110.0, 100.0, 90.0)
STD = (60.0, 60.0, 60.0)


class Block(nn.Module):
    def __init__(self, c: int, dilation: int):
        super().__init__()
        self.a = nn.Conv2d(c, c, 3, padding=dilation, dilation=dilation, bias=False)
        self.na = nn.BatchNorm2d(c)
        self.b = nn.Conv2d(c, c, 3, padding=dilation, dilation=dilation, bias=False)
        self.nb = nn.BatchNorm2d(c)

    def forward(self, x):
        y = F.relu(self.na(self.a(x)))
        return F.relu(x + self.nb(self.b(y)))


class DescriptorNet(nn.Module):
    def __init__(self, dims: int = DIMS, width: int = WIDTH):
        super().__init__()
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1))
        self.stem = nn.Sequential(
            nn.Conv2d(3, width // 2, 5, stride=2, padding=2, bias=False),
            nn.BatchNorm2d(width // 2),
            nn.ReLU(inplace=True),
            nn.Conv2d(width // 2, width, 3, stride=2, padding=1, bias=False),
            nn.BatchNorm2d(width),
            nn.ReLU(inplace=True),
        )
        self.blocks = nn.Sequential(*[Block(width, d) for d in (1, 2, 4, 8, 1)])
        self.head = nn.Conv2d(width, dims, 1)

    def forward(self, image):
        """image: float [N, 3, H, W], RGB 0..255; features: float [N, DIMS, H/4, W/4], unit."""
        x = (image - self.mean) / self.std
        f = self.head(self.blocks(self.stem(x)))
        return F.normalize(f, dim=1)


def soft_targets(place_a, object_a, place_b, object_b, sigma: float = SIGMA):
    """Weights [K, M] of B's candidate cells for A's K anchors: a Gaussian of the canonical
    distance among cells of the same part, zero elsewhere; rows without a near cell are zero."""
    d2 = torch.cdist(place_a, place_b).pow(2)
    same = object_a[:, None] == object_b[None, :]
    w = torch.exp(-d2 / (2 * sigma * sigma)) * same
    w = torch.where(w > 1e-3, w, torch.zeros_like(w))
    total = w.sum(1, keepdim=True)
    return w / total.clamp_min(1e-9), total.squeeze(1) > 1e-9


def correspondence_loss(fa, fb, place_a, object_a, place_b, object_b, temperature: float = TEMPERATURE,
                        sigma: float = SIGMA):
    """The soft cross-entropy of anchors `fa` [K, C] against candidates `fb` [M, C]; the mean
    over anchors that have a match."""
    target, matched = soft_targets(place_a, object_a, place_b, object_b, sigma)
    if not bool(matched.any()):
        return fa.sum() * 0.0
    logits = fa @ fb.t() / temperature
    nll = -(target * F.log_softmax(logits, dim=1)).sum(1)
    return nll[matched].mean()
