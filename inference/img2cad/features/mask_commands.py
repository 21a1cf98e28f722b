"""`img2cad train mask`: train the mask head's decoder on generated renders (exact masks).

The frozen encoder's maps of every training view are computed once and kept in memory as
float16, so each step costs only the decoder. Held-out styles are never used; the datasets'
own val split gives the reported IoU. Both weight files are written atomically.
"""

import json
import os
import shlex
import sys
import time

import cv2
import numpy as np
import torch
from torch.nn import functional as F

from . import efficientnet, mask_head

BATCH = 16
LR = 2e-3
ENCODE_BATCH = 32


def add_train_parser(train_sub):
    p = train_sub.add_parser("mask", help="train the object-mask head (frozen encoder + small decoder) on generated data")
    p.add_argument("--data", required=True, action="append", metavar="DIR", help="a generated dataset (repeatable)")
    p.add_argument("--out", required=True, metavar="STEM", help="writes STEM.json and STEM.safetensors")
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--per-dataset", type=int, default=None, metavar="N",
                   help="use at most N training views of each dataset (default: all)")
    p.set_defaults(run=main)


def command_line(args):
    words = ["img2cad", "train", "mask"]
    for path in args.data:
        words += ["--data", path]
    words += ["--out", args.out, "--steps", str(args.steps), "--seed", str(args.seed), "--threads", str(args.threads)]
    if args.per_dataset:
        words += ["--per-dataset", str(args.per_dataset)]
    return " ".join(shlex.quote(w) for w in words)


def main(args):
    from ..data import dataset

    for name in ("steps", "threads"):
        if getattr(args, name) < 1:
            print("error: --%s must be at least 1" % name, file=sys.stderr)
            return 2
    if args.per_dataset is not None and args.per_dataset < 1:
        print("error: --per-dataset must be at least 1", file=sys.stderr)
        return 2
    try:
        views = {"train": [], "val": []}
        for root in args.data:
            for split, found in training_views(dataset.records(root), args.per_dataset).items():
                views[split] += found
        if not views["train"]:
            raise dataset.DatasetError(args.data[0], "no training views outside the held-out styles")
        train(views, args.out, args.steps, args.seed, args.threads, command_line(args), args.data)
    except (dataset.DatasetError, mask_head.WeightsError, OSError) as e:
        print("error: %s" % e, file=sys.stderr)
        return 1
    return 0


def training_views(records, limit=None):
    """{"train": [(record, view)…], "val": […]}: every view of the non-held-out records by split,
    the training ones capped at `limit`."""
    from ..data import dataset

    out = {"train": [], "val": []}
    for r in records:
        if r.split in out and not dataset.is_heldout(r):
            out[r.split] += [(r, k) for k in range(len(r.images))]
    if limit is not None:
        out["train"] = out["train"][:limit]
    return out


def encode(encoder, views):
    """(float16 maps dict, (N, SIDE, SIDE) float32 target masks) of (record, view) pairs."""
    chunks, masks = [], []
    side = efficientnet.SIDE
    for start in range(0, len(views), ENCODE_BATCH):
        part = views[start:start + ENCODE_BATCH]
        batch = efficientnet.to_tensor([r.image(k) for r, k in part]).contiguous(memory_format=torch.channels_last)
        chunks.append({name: m.half().contiguous() for name, m in mask_head.encoder_maps(encoder.net, batch).items()})
        masks += [cv2.resize(r.mask(k).astype(np.float32), (side, side), interpolation=cv2.INTER_AREA) for r, k in part]
    maps = {name: torch.cat([c[name] for c in chunks]) for name in mask_head.TAPS}
    return maps, torch.from_numpy(np.stack(masks))


def loss_of(logits, target):
    """Binary cross-entropy plus soft dice: BCE for every pixel, dice so thin legs still count."""
    bce = F.binary_cross_entropy_with_logits(logits, target)
    p = torch.sigmoid(logits)
    dice = 1 - (2 * (p * target).sum((1, 2)) + 1) / (p.sum((1, 2)) + target.sum((1, 2)) + 1)
    return bce + dice.mean()


def mean_iou(decoder, maps, masks):
    decoder.eval()
    ious = []
    with torch.inference_mode():
        for start in range(0, len(masks), 64):
            batch = {name: m[start:start + 64].float() for name, m in maps.items()}
            predicted = decoder(batch)[:, 0] > 0
            truth = masks[start:start + 64] >= 0.5
            inter = (predicted & truth).sum((1, 2)).float()
            union = (predicted | truth).sum((1, 2)).float().clamp_min(1)
            ious += (inter / union).tolist()
    decoder.train()
    return float(np.mean(ious))


def train(views, stem, steps, seed, threads, command, data):
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    began = time.time()
    encoder = efficientnet.Encoder()
    train_maps, train_masks = encode(encoder, views["train"])
    val = encode(encoder, views["val"]) if views["val"] else None
    encoded = time.time()
    print("encoded %d training and %d val views in %.0f s" % (len(train_masks), len(views["val"]), encoded - began),
          file=sys.stderr)
    decoder = mask_head.Decoder()
    optimiser = torch.optim.AdamW(decoder.parameters(), lr=LR, weight_decay=1e-4)
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimiser, LR, total_steps=steps, pct_start=0.1)
    for step in range(1, steps + 1):
        pick = torch.from_numpy(rng.integers(0, len(train_masks), min(BATCH, len(train_masks))))
        loss = loss_of(decoder({name: m[pick].float() for name, m in train_maps.items()})[:, 0], train_masks[pick])
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
        if step % 100 == 0 or step == steps:
            print("step %d/%d  loss %.4f  %.0f s" % (step, steps, loss.item(), time.time() - encoded), file=sys.stderr)
    val_iou = mean_iou(decoder, *val) if val else None
    print("val IoU %s" % ("%.4f" % val_iou if val_iou is not None else "n/a (no val views)"), file=sys.stderr)
    model = {"width": mask_head.WIDTH, "taps": sorted(mask_head.TAPS), "input": efficientnet.SIDE}
    meta = {"format": mask_head.FORMAT, "model": model, "encoder": efficientnet.WEIGHTS_ID,
            "training": {"command": command, "data": [os.path.abspath(d) for d in data], "seed": seed, "steps": steps,
                         "batch": BATCH, "lr": LR, "loss": "bce + dice", "train_views": len(train_masks),
                         "val_views": len(views["val"]), "val_iou": val_iou, "threads": threads,
                         "seconds": round(time.time() - began)}}
    write(decoder, meta, stem)
    print("wrote %s (.json, .safetensors)" % stem, file=sys.stderr)


def write(decoder, meta, stem):
    """Both files via temporary names and os.replace: a crash leaves the old pair or none."""
    from safetensors.torch import save_file

    meta_path, tensor_path = mask_head.paths(stem)
    os.makedirs(os.path.dirname(os.path.abspath(tensor_path)), exist_ok=True)
    state = {k: v.detach().contiguous() for k, v in decoder.state_dict().items()}
    save_file(state, tensor_path + ".tmp", metadata={"format": mask_head.FORMAT})
    with open(meta_path + ".tmp", "w", encoding="utf-8") as f:
        f.write(json.dumps(meta, indent=1) + "\n")
    os.replace(tensor_path + ".tmp", tensor_path)
    os.replace(meta_path + ".tmp", meta_path)
