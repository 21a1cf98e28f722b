"""How should the fit choose among the library's nearest programs? For photos of objects the
library does not hold (a generated dataset, every view it has: frontal, arbitrary, cluttered
room), the shipped library's k nearest programs (embedding and silhouette, library.nearest) are
screened against the photo's estimated object mask as pipeline.rank screens them
(fit.fitting.screen from each program's best bank view), and choice rules are compared by the
mean Chamfer distance of what they pick (library_metric's convention: surface points of the
generator's meshes, unit radius); prints a Markdown table per view.

    .venv/bin/python benchmarks/bench_selection.py --data out/scale/chair --finished --skip 900 -n 250 \\
        --library-data out/lib/chair

Rules: the library's nearest; the best IoU among the first k (pipeline.rank's rule) for several
k; the nearest unless another one's IoU is higher by a margin (the rule before 2026-12-18);
and the oracle (the lowest CD among the first k).
"""

import argparse
import os
import sys

import numpy as np
import torch

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
for path in (REPO, os.path.join(REPO, "inference")):
    if path not in sys.path:
        sys.path.insert(0, path)

from img2cad import library, library_metric, metrics  # noqa: E402
from img2cad.data import dataset  # noqa: E402
from img2cad.features.efficientnet import Encoder  # noqa: E402
from img2cad.fit import fitting  # noqa: E402
from img2cad.server import preprocess  # noqa: E402

KS = (4, 8, 12, 16)
MARGINS = (0.02, 0.05, 0.08)


def screened(lib, library_records, queries, encoder, k):
    """Per query view: (its view number, (k, 2) array of the candidates' screened IoU and CD), nearest first."""
    by_id = {r.id: r for r in library_records}
    clouds, out = {}, []
    for record in queries:
        truth = library_metric.surface(record)
        for view in range(len(record.images)):
            prepared = preprocess.prepare(record.image(view))
            if not prepared.found:
                continue
            target = fitting.target(prepared.mask)
            rows = []
            for n in lib.nearest(encoder.embed([prepared.image])[0], k, prepared.mask):
                if n.id not in clouds:
                    clouds[n.id] = library_metric.surface(by_id[n.id])
                iou, _ = fitting.screen(n.program, target, [np.asarray(n.view, float)])
                rows.append((iou, metrics.chamfer_points(truth, clouds[n.id])))
            out.append((view, np.asarray(rows)))
        print("\r%s" % record.id, end="", file=sys.stderr)
    print(file=sys.stderr)
    return out


def rules(rows):
    """Mean CD of each rule's pick over `rows` (arrays of (IoU, CD), nearest first)."""
    def mean(pick):
        return float(np.mean([r[pick(r), 1] for r in rows]))

    out = {"the library's nearest": mean(lambda r: 0)}
    for k in KS:
        out["best IoU of the first %d" % k] = mean(lambda r: int(np.argmax(r[:k, 0])))
    for m in MARGINS:
        out["nearest unless IoU + %.2f (of 8)" % m] = mean(
            lambda r: int(np.argmax(r[:8, 0] - m * (np.arange(len(r[:8])) > 0))))
    for k in KS:
        out["oracle of the first %d" % k] = mean(lambda r: int(np.argmin(r[:k, 1])))
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="a generated dataset of one category that the library does not hold")
    p.add_argument("--finished", action="store_true", help="take the finished samples of a dataset still in shards")
    p.add_argument("--skip", type=int, default=0, help="leave out its first objects (those the library metric learned on)")
    p.add_argument("-n", type=int, default=50, help="objects to score")
    p.add_argument("--library", help="a library file (default: the shipped one of the data's category)")
    p.add_argument("--library-data", action="append", required=True, metavar="DIR",
                   help="the datasets the library was built from (their surface points give the CD)")
    args = p.parse_args()
    torch.set_num_threads(1)
    queries = [r for r in dataset.records(args.data, None, args.finished) if not dataset.is_heldout(r)]
    queries = queries[args.skip:args.skip + args.n]
    if not queries:
        sys.exit("error: %s has no objects to score after --skip %d" % (args.data, args.skip))
    encoder = Encoder(threads=1)
    lib = library.load_checked(args.library or library.shipped_path(queries[0].category), encoder.id)
    library_records = [r for root in args.library_data for r in dataset.records(root)]
    rows = screened(lib, library_records, queries, encoder, max(KS))
    views = sorted({v for v, _ in rows})
    table = {v: rules([r for w, r in rows if w == v]) for v in views}
    names = {0: "frontal", 1: "arbitrary", 2: "cluttered room"}
    print("%s, %d objects, mean CD of the pick" % (lib.category, len(queries)))
    print("| rule | " + " | ".join("%s (%d)" % (names.get(v, "view %d" % v), sum(w == v for w, _ in rows))
                                     for v in views) + " | mean |")
    print("|---|" + "---:|" * (len(views) + 1))
    for rule in table[views[0]]:
        values = [table[v][rule] for v in views]
        print("| %s | %s | %.4f |" % (rule, " | ".join("%.4f" % x for x in values), np.mean(values)))


if __name__ == "__main__":
    main()
