"""How well does a silhouette choose among retrieved programs? For each test object, the
retrieval baseline's k nearest training programs (stage-1 CNN embedding, train split,
held-out styles left out) are scored by mask IoU of their own silhouette under their best
camera (fit.fitting.screen), against the photo's estimated object mask (what users get) and
against the renderer's true mask (the ceiling), and the choice rules are compared by the
mean Chamfer distance (paper convention) of what they pick; prints a Markdown table.

    .venv/bin/python benchmarks/bench_selection.py --data out/benchmark/data/chair [--heldout out/benchmark/heldout/chair]
                                                   [-n 20] [-k 8]

Rules: the embedding's nearest; the best IoU; the nearest unless another one's IoU is
higher by a margin (pipeline.rank's rule); and the oracle (the lowest CD of the k).
"""

import argparse
import os
import sys

import cv2
import numpy as np
import torch

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)

from img2cad import pipeline, scoring  # noqa: E402
from img2cad.benchmark import baselines, methods  # noqa: E402
from img2cad.data import dataset  # noqa: E402
from img2cad.fit import fitting  # noqa: E402
from img2cad.server import preprocess  # noqa: E402

MARGINS = (0.02, 0.05, 0.08, 0.1)


def scored(records, retrieval, models, k):
    """Per object, per candidate: (embedding rank, IoU with the estimated mask, IoU with the true mask, CD)."""
    out = []
    for r in records:
        ref = scoring.reference(r)
        prepared = preprocess.prepare(r.image(0))
        truth = preprocess.crop(r.mask(0).astype(np.uint8) * 255, prepared.box, preprocess.MODEL_SIDE,
                                cv2.INTER_LINEAR) >= 128
        row = []
        for rank, (prog, _) in enumerate(retrieval.nearest(models.embed([prepared.image])[0], k)):
            prog = pipeline.repaired(pipeline.Candidate(prog, "retrieval", 0.0)).program
            estimated = fitting.screen(prog, fitting.target(prepared.mask))[0] if prepared.found else 0.0
            row.append((rank, estimated, fitting.screen(prog, fitting.target(truth))[0], scoring.score(prog, ref)[0]["cd"]))
        out.append(row)
    return out


def rules(rows):
    def mean(pick):
        return float(np.mean([pick(row)[3] for row in rows]))

    out = {"nearest": mean(lambda row: row[0]), "best IoU (estimated mask)": mean(lambda row: max(row, key=lambda c: c[1])),
           "best IoU (true mask)": mean(lambda row: max(row, key=lambda c: c[2]))}
    for m in MARGINS:
        out["nearest unless IoU +%.2f" % m] = mean(lambda row: max(row, key=lambda c: c[1] - (m if c[0] else 0.0)))
    out["oracle"] = mean(lambda row: min(row, key=lambda c: c[3]))
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="a benchmark dataset of one category (its train split is the pool)")
    p.add_argument("--heldout", help="a dataset whose held-out-style objects are scored too")
    p.add_argument("-n", type=int, default=20)
    p.add_argument("-k", type=int, default=8)
    args = p.parse_args()
    torch.set_num_threads(1)
    models = methods.Models(methods.Plan(("retrieval",)))
    train = [r for r in dataset.records(args.data, "train") if not dataset.is_heldout(r)]
    retrieval = baselines.Retrieval.build(train, models.embed)
    sets = {"procedural test, training styles": [r for r in dataset.records(args.data, "test")
                                                 if not dataset.is_heldout(r)][:args.n]}
    if args.heldout:
        sets["held-out styles"] = [r for r in dataset.records(args.heldout) if dataset.is_heldout(r)][:args.n]
    table = {name: rules(scored(records, retrieval, models, args.k)) for name, records in sets.items()}
    print("| rule | " + " | ".join("%s (%d)" % (name, len(sets[name])) for name in sets) + " |")
    print("|---|" + "---:|" * len(sets))
    for rule in next(iter(table.values())):
        print("| %s | %s |" % (rule, " | ".join("%.4f" % table[name][rule] for name in sets)))


if __name__ == "__main__":
    main()
