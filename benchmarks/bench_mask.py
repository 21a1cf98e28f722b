"""Object-mask IoU against the renderer's true mask: GrabCut seeded from the border, the mask
head alone (p > 0.5) and the head seeding GrabCut (what pre-processing does), by background
kind; prints a Markdown table.

    .venv/bin/python benchmarks/bench_mask.py [--lib out/lib] [--heldout out/benchmark/heldout]
                                              [--val 80] [--heldout-views 24]

Sets: the first --val views of each category's val split of the library datasets (256 px,
styles the head was trained on, objects it was not), the first --heldout-views views of each
category's held-out-style objects (128 px, styles nothing was built from), and the example
photos with their hand-made masks (examples/images/masks/).
"""

import argparse
import collections
import os
import sys

import numpy as np
import torch
from PIL import Image

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)

from img2cad.data import dataset  # noqa: E402
from img2cad.features import mask_head  # noqa: E402
from img2cad.server import preprocess  # noqa: E402

VARIANTS = ("grabcut", "head", "head+grabcut")
CATEGORIES = ("chair", "table", "storagefurniture")


def iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def variants(rgb, head):
    with preprocess._heads_lock:
        preprocess._heads[mask_head.DEFAULT_STEM] = None  # pre-processing without a head: GrabCut from the border
    border = preprocess.object_mask(rgb)
    with preprocess._heads_lock:
        preprocess._heads[mask_head.DEFAULT_STEM] = head
    return {"grabcut": border, "head": head.predict(rgb) > 0.5, "head+grabcut": preprocess.object_mask(rgb)}


def rows(name, views, head):
    scores = collections.defaultdict(list)
    for r, k in views:
        group = "plain+gradient" if r.look(k).get("background") in ("plain", "gradient") else "room+clutter"
        for variant, mask in variants(r.image(k), head).items():
            for g in (group, "all"):
                scores[(g, variant)].append(iou(mask, r.mask(k)))
    for group in ("plain+gradient", "room+clutter", "all"):
        print("| %s | %s | %d | %s |" % (name, group, len(scores[(group, "head")]),
                                         " | ".join("%.3f" % np.mean(scores[(group, v)]) for v in VARIANTS)), flush=True)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--lib", default=os.path.join(REPO, "out", "lib"))
    p.add_argument("--heldout", default=os.path.join(REPO, "out", "benchmark", "heldout"))
    p.add_argument("--val", type=int, default=80)
    p.add_argument("--heldout-views", type=int, default=24)
    args = p.parse_args()
    torch.set_num_threads(1)
    head = mask_head.load()
    val, held = [], []
    for c in CATEGORIES:
        val += [(r, k) for r in dataset.records(os.path.join(args.lib, c), "val") if not dataset.is_heldout(r)
                for k in range(len(r.images))][:args.val]
        held += [(r, k) for r in dataset.records(os.path.join(args.heldout, c)) if dataset.is_heldout(r)
                 for k in range(len(r.images))][:args.heldout_views]
    print("| set | background | views | GrabCut | head | head + GrabCut |\n|---|---|---:|---:|---:|---:|")
    for name in ("chair", "table", "cabinet"):
        rgb = np.asarray(Image.open(os.path.join(REPO, "examples", "images", name + ".jpg")).convert("RGB"))
        truth = np.asarray(Image.open(os.path.join(REPO, "examples", "images", "masks", name + ".png")).convert("L")) >= 128
        masks = variants(rgb, head)
        print("| photo %s | real | 1 | %s |" % (name, " | ".join("%.3f" % iou(masks[v], truth) for v in VARIANTS)))
    rows("val (library data, 256 px)", val, head)
    rows("held-out styles (128 px)", held, head)


if __name__ == "__main__":
    main()
