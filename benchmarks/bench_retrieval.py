"""Which retrieval signal finds the program nearest the photo's object? For each test object
(procedural test split in training styles, and held-out styles), the shipped library's
programs are ranked by the frozen image embedding alone, by the silhouette bank alone (the
photo's estimated object mask against each program's best bank view), and by their
standardised sum at several silhouette weights (library.nearest); the mean Chamfer
distance (paper convention, CadQuery meshes) of each ranking's first program, and the
oracle of the fused ranking's first 8, are printed as a Markdown table.

    .venv/bin/python benchmarks/bench_retrieval.py --data out/benchmark/data/chair \\
        [--heldout out/benchmark/heldout/chair] [-n 20]
"""

import argparse
import os
import sys

import numpy as np
import torch

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)

from img2cad import library, scoring  # noqa: E402
from img2cad.data import dataset  # noqa: E402
from img2cad.features.efficientnet import Encoder  # noqa: E402
from img2cad.server import preprocess  # noqa: E402

WEIGHTS = (0.5, 1.0, 2.0, 4.0)
ORACLE_OF = 8


def rankings(lib, encoder, record):
    """{rule: program index order} for one object's frontal view, pre-processed as a user's photo."""
    prepared = preprocess.prepare(record.image(0))
    similarity, overlap, _ = lib.scores(encoder.embed([prepared.image])[0], prepared.mask if prepared.found else None)
    out = {"embedding": np.argsort(-similarity, kind="stable")}
    if overlap is not None:
        out["silhouette"] = np.argsort(-overlap, kind="stable")
        for w in WEIGHTS:
            out["embedding + %.1f x silhouette" % w] = np.argsort(-library.fused(similarity, overlap, w), kind="stable")
    return out


def table(lib, encoder, records):
    """{rule: mean CD of its first program}, with the oracle of the shipped ranking's first ORACLE_OF."""
    picked = {}
    for r in records:
        ref, cds = scoring.reference(r), {}

        def cd(i):
            if i not in cds:
                row = scoring.score(lib.program(int(i)), ref)[0]
                cds[i] = row["cd"] if row["ok"] else np.nan
            return cds[i]

        orders = rankings(lib, encoder, r)
        for rule, order in orders.items():
            picked.setdefault(rule, []).append(cd(order[0]))
        shipped = orders.get("embedding + %.1f x silhouette" % library.SHAPE_WEIGHT, orders["embedding"])
        picked.setdefault("oracle of the first %d (weight %.1f)" % (ORACLE_OF, library.SHAPE_WEIGHT), []).append(
            min(cd(i) for i in shipped[:ORACLE_OF]))
    return {rule: float(np.nanmean(v)) for rule, v in picked.items()}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="a benchmark dataset of one category (its test split)")
    p.add_argument("--heldout", help="a dataset whose held-out-style objects are scored too")
    p.add_argument("-n", type=int, default=20)
    args = p.parse_args()
    torch.set_num_threads(1)
    encoder = Encoder(threads=1)
    test = [r for r in dataset.records(args.data, "test") if not dataset.is_heldout(r)][:args.n]
    lib = library.load_checked(library.shipped_path(test[0].category), encoder.id)
    sets = {"procedural test, training styles": test}
    if args.heldout:
        sets["held-out styles"] = [r for r in dataset.records(args.heldout) if dataset.is_heldout(r)][:args.n]
    tables = {name: table(lib, encoder, records) for name, records in sets.items()}
    print("| %s rule | " % test[0].category + " | ".join("%s (%d)" % (n, len(sets[n])) for n in sets) + " |")
    print("|---|" + "---:|" * len(sets))
    for rule in next(iter(tables.values())):
        print("| %s | %s |" % (rule, " | ".join("%.4f" % tables[n][rule] for n in sets)))


if __name__ == "__main__":
    main()
