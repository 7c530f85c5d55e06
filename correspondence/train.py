#!/usr/bin/python3
"""Trains the descriptor network on the views of drawn instances (`pp-sim correspondence`).

    /usr/bin/python3 -m correspondence.train --views target/sim/correspondence \
        --out target/correspondence --steps 6000

Each step takes two views of one task showing two different instances, crops both around the
objects, turns them grey as the tracker does, after weighing their colours at random (instances
of a kind differ in colour: the features must not depend on it), and applies the soft cross-entropy of `model.correspondence_loss` both ways.
Every `--validate-every` steps it matches the cells of held-out instances' views (whole images,
no augmentation) and logs the pixel error of each match against the ground truth's nearest
canonical place: median, p90 and the share within 8 px, the figure the tracker is held to.

Seeded; one process on the CPU (`--threads`). Every `--checkpoint-every` steps the state
(model, optimiser, random generators, step, log) goes to <out>/checkpoint.pt; `--resume`
goes on from it. The log is <out>/train_log.csv.
"""

import argparse
import csv
import os
import time

import numpy as np
import torch

from correspondence.data import load_task, split_by_seed
from correspondence.model import SIGMA, STRIDE, DescriptorNet, correspondence_loss

CROP = (192, 256)  # pixels, multiples of STRIDE


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--views", required=True, help="folder of task folders from pp-sim correspondence")
    p.add_argument("--tasks", nargs="*", help="task folders to use (default: every one found)")
    p.add_argument("--out", required=True)
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--anchors", type=int, default=128)
    p.add_argument("--background", type=int, default=256)
    p.add_argument("--validation-share", type=float, default=0.1)
    p.add_argument("--validate-every", type=int, default=250)
    p.add_argument("--checkpoint-every", type=int, default=250)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sigma", type=float, default=SIGMA,
                   help="spread of a match's weight over canonical places at the first step")
    p.add_argument("--sigma-end", type=float,
                   help="its spread at the last step, geometrically from --sigma (default: --sigma): "
                        "a wide spread first finds the part, a narrow one then places within it")
    p.add_argument("--init", help="weights (descriptor.pt) to start from instead of at random")
    p.add_argument("--resume", action="store_true")
    return p.parse_args(argv)


def crop_box(view, rng):
    """A crop (cell units: top, left, height, width) that holds the view's objects."""
    ch, cw = CROP[0] // STRIDE, CROP[1] // STRIDE
    h, w = view.object.shape
    ys, xs = np.nonzero(view.object)
    if len(ys) == 0:
        return int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1)), ch, cw
    lo_y, hi_y = max(0, ys.max() - ch + 1), min(ys.min(), h - ch)
    lo_x, hi_x = max(0, xs.max() - cw + 1), min(xs.min(), w - cw)
    top = int(rng.integers(min(lo_y, hi_y), max(lo_y, hi_y) + 1))
    left = int(rng.integers(min(lo_x, hi_x), max(lo_x, hi_x) + 1))
    return top, left, ch, cw


# The tracker gives the model a grey image as three equal channels (`onnx_features`), grey as
# OpenCV makes it from RGB.
GREY = np.array([0.299, 0.587, 0.114], dtype=np.float32)


def grey(rgb):
    return np.repeat((rgb.astype(np.float32) @ GREY)[..., None], 3, axis=-1)


def recolour(rgb, rng):
    """The grey image of another colouring of the same scene: the channels weighed at random,
    brightness and contrast changed (instances of a kind differ in colour, so their greys do)."""
    w = rng.dirichlet(np.ones(3)).astype(np.float32)
    g = rgb.astype(np.float32) @ w
    g = (g - 128.0) * rng.uniform(0.7, 1.3) + 128.0 + rng.uniform(-25, 25)
    return np.repeat(np.clip(g, 0, 255)[..., None], 3, axis=-1)


def cells(view, box):
    top, left, ch, cw = box
    obj = view.object[top : top + ch, left : left + cw].reshape(-1)
    place = view.place[top : top + ch, left : left + cw].reshape(-1, 3)
    return torch.from_numpy(obj), torch.from_numpy(place)


def image_tensor(rgb):
    return torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))).float()


def sample_pair(by_task, rng):
    task = list(by_task)[rng.integers(len(by_task))]
    views = by_task[task]
    a = views[rng.integers(len(views))]
    others = [v for v in views if v.seed != a.seed]
    return a, others[rng.integers(len(others))]


def step_loss(model, a, b, args, rng, sigma):
    boxes = [crop_box(v, rng) for v in (a, b)]
    imgs = []
    for v, (top, left, ch, cw) in zip((a, b), boxes):
        px = v.rgb[top * STRIDE : (top + ch) * STRIDE, left * STRIDE : (left + cw) * STRIDE]
        imgs.append(image_tensor(recolour(px, rng)))
    f = model(torch.stack(imgs))  # [2, C, ch, cw]
    fa, fb = (x.flatten(1).t() for x in f)  # [cells, C]
    (oa, pa), (ob, pb) = cells(a, boxes[0]), cells(b, boxes[1])
    loss = 0.0
    for (f1, o1, p1), (f2, o2, p2) in (((fa, oa, pa), (fb, ob, pb)), ((fb, ob, pb), (fa, oa, pa))):
        on1 = torch.nonzero(o1 > 0).squeeze(1)
        if len(on1) == 0:
            continue
        anchors = on1[torch.from_numpy(rng.choice(len(on1), min(args.anchors, len(on1)), replace=False))]
        on2 = torch.nonzero(o2 > 0).squeeze(1)
        off2 = torch.nonzero(o2 == 0).squeeze(1)
        bg = off2[torch.from_numpy(rng.choice(len(off2), min(args.background, len(off2)), replace=False))]
        cand = torch.cat([on2, bg])
        loss = loss + correspondence_loss(f1[anchors], f2[cand], p1[anchors], o1[anchors], p2[cand], o2[cand], sigma=sigma)
    return loss


@torch.no_grad()
def validate(model, pairs, anchors=64):
    """Pixel errors of matching held-out views' object cells over the whole other view."""
    model.eval()
    errors = []
    for a, b, pick in pairs:
        f = model(torch.stack([image_tensor(grey(a.rgb)), image_tensor(grey(b.rgb))]))
        h, w = a.object.shape
        fa, fb = (x.flatten(1).t() for x in f)
        oa, pa = torch.from_numpy(a.object.reshape(-1)), torch.from_numpy(a.place.reshape(-1, 3))
        ob, pb = torch.from_numpy(b.object.reshape(-1)), torch.from_numpy(b.place.reshape(-1, 3))
        for k in pick[:anchors]:
            same = torch.nonzero(ob == oa[k]).squeeze(1)
            if len(same) == 0:
                continue
            d = (pb[same] - pa[k]).norm(dim=1)
            if float(d.min()) > 0.1:
                continue  # its place is not seen in B
            truth = int(same[d.argmin()])
            best = int((fb @ fa[k]).argmax())
            dy, dx = truth // w - best // w, truth % w - best % w
            errors.append(STRIDE * float(np.hypot(dy, dx)))
    model.train()
    e = np.array(errors) if errors else np.array([np.inf])
    return float(np.median(e)), float(np.percentile(e, 90)), float((e <= 8.0).mean()), len(errors)


def validation_pairs(val_by_task, seed):
    rng = np.random.default_rng(seed + 1)
    pairs = []
    for views in val_by_task.values():
        for _ in range(8):
            a, b = sample_pair({"t": views}, rng)
            on = np.nonzero(a.object.reshape(-1))[0]
            if len(on):
                pairs.append((a, b, rng.choice(on, min(64, len(on)), replace=False)))
    return pairs


def main(argv=None):
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    tasks = args.tasks or sorted(d for d in os.listdir(args.views) if os.path.isdir(os.path.join(args.views, d)))
    train_by_task, val_by_task = {}, {}
    for t in tasks:
        _, views = load_task(os.path.join(args.views, t))
        train_by_task[t], val_by_task[t] = split_by_seed(views, args.validation_share)
        print(f"{t}: {len(train_by_task[t])} training views, {len(val_by_task[t])} validation views", flush=True)
    os.makedirs(args.out, exist_ok=True)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    model = DescriptorNet()
    if args.init:
        model.load_state_dict(torch.load(args.init))
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    warmup = max(1, min(200, args.steps // 20))

    def rate(k):  # a linear warm-up, then a cosine to a tenth
        if k < warmup:
            return (k + 1) / warmup
        return 0.1 + 0.45 * (1 + np.cos(np.pi * min(1.0, (k - warmup) / max(1, args.steps - warmup))))

    sched = torch.optim.lr_scheduler.LambdaLR(opt, rate)
    step, log = 0, []
    ckpt = os.path.join(args.out, "checkpoint.pt")
    if args.resume and os.path.exists(ckpt):
        state = torch.load(ckpt)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        step, log = state["step"], state["log"]
        rng.bit_generator.state = state["numpy_rng"]
        torch.set_rng_state(state["torch_rng"])
        print(f"resumed at step {step}", flush=True)
    pairs = validation_pairs(val_by_task, args.seed)
    started, losses = time.time(), []
    while step < args.steps:
        a, b = sample_pair(train_by_task, rng)
        end = args.sigma if args.sigma_end is None else args.sigma_end
        sigma = args.sigma * (end / args.sigma) ** (step / max(1, args.steps - 1))
        loss = step_loss(model, a, b, args, rng, sigma)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        step += 1
        losses.append(float(loss))
        if step % args.validate_every == 0 or step == args.steps:
            med, p90, within, n = validate(model, pairs)
            row = {
                "step": step,
                "loss": float(np.mean(losses)),
                "val_median_px": med,
                "val_p90_px": p90,
                "val_within_8px": within,
                "val_matches": n,
                "seconds": time.time() - started,
            }
            log.append(row)
            losses = []
            print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
            with open(os.path.join(args.out, "train_log.csv"), "w", newline="") as f:
                wr = csv.DictWriter(f, fieldnames=list(row))
                wr.writeheader()
                wr.writerows(log)
        if step % args.checkpoint_every == 0 or step == args.steps:
            torch.save(
                {
                    "model": model.state_dict(),
                    "optimizer": opt.state_dict(),
                    "scheduler": sched.state_dict(),
                    "step": step,
                    "log": log,
                    "numpy_rng": rng.bit_generator.state,
                    "torch_rng": torch.get_rng_state(),
                    "args": vars(args),
                },
                ckpt + ".tmp",
            )
            os.replace(ckpt + ".tmp", ckpt)
    torch.save(model.state_dict(), os.path.join(args.out, "descriptor.pt"))


if __name__ == "__main__":
    main()
