"""How much of an object's structure one view can determine: an estimated ceiling for stage 1.

    .venv/bin/python benchmarks/structure_ceiling.py --data D/chair --data D/table --data D/storagefurniture
                                                     [--view 0] [--workers 2] [--cache FILE]

An oracle that knows exactly which part instances the view shows (`data/visibility.py`: at least
MIN_PIXELS pixels of the part are the nearest surface) and guesses each label's total instance count
as the most common one among training objects of the same style with the same visible count. It is
scored on the test split: the share of objects whose label set it gets right, and whose every
label's count it gets right (which also fixes the part count). Hidden parts' command types, extents
and cuts are not guessed, so exact structure match can only be lower than the count figure; an oracle
that also read correlations between visible and hidden parts could be somewhat higher. Prints a
Markdown table; view 0 is the frontal view of `img2cad data generate`.
"""

import argparse
import collections
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)

from img2cad.data import dataset, visibility  # noqa: E402


def _visible_counts(job):
    """(style, {label: total instances}, {label: visible instances}) of one record's view."""
    record, view = job
    import numpy as np

    with np.load(record.mesh_path) as z:
        parts = [(str(n), str(label)) for n, label in zip(z["part_names"], z["part_labels"])]
    hidden = set(visibility.hidden_parts(record, view) or ())
    total, seen = collections.Counter(), collections.Counter()
    for name, label in parts:
        total[label] += 1
        seen[label] += name not in hidden
    return record.style, dict(total), dict(seen)


def counts_of(root, split, view, workers, cache):
    key = "%s|%s|%d" % (os.path.abspath(root), split, view)
    if key not in cache:
        jobs = [(r, view) for r in dataset.records(root, split) if (r.mesh_path or "").endswith(".npz")]
        with ProcessPoolExecutor(workers) as pool:
            cache[key] = list(pool.map(_visible_counts, jobs, chunksize=8))
    return cache[key]


def oracle(train, test):
    """(objects, label set right, every label's count right, objects with a hidden part) on `test`."""
    prior = collections.defaultdict(collections.Counter)
    labels = sorted({label for _, total, _ in train + test for label in total})
    for style, total, seen in train:
        for label in labels:
            prior[(style, label, seen.get(label, 0))][total.get(label, 0)] += 1
    sets = counts = hidden = 0
    for style, total, seen in test:
        guess = {}
        for label in labels:
            visible = seen.get(label, 0)
            common = prior[(style, label, visible)].most_common(1)
            guess[label] = common[0][0] if common else visible
        sets += all((guess[label] > 0) == (total.get(label, 0) > 0) for label in labels)
        counts += all(guess[label] == total.get(label, 0) for label in labels)
        hidden += any(seen.get(label, 0) < n for label, n in total.items())
    return len(test), sets, counts, hidden


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", action="append", required=True, metavar="DIR", help="a generated dataset (repeatable)")
    ap.add_argument("--view", type=int, default=0, help="view index (0: frontal)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache", metavar="FILE", help="keep the visibility counts here between runs")
    args = ap.parse_args(argv)
    cache = {}
    if args.cache and os.path.exists(args.cache):
        with open(args.cache, encoding="utf-8") as f:
            cache = json.load(f)
    rows, totals = [], [0, 0, 0, 0]
    for root in args.data:
        train = counts_of(root, "train", args.view, args.workers, cache)
        test = counts_of(root, "test", args.view, args.workers, cache)
        n, sets, counts, hidden = oracle(train, test)
        totals = [a + b for a, b in zip(totals, (n, sets, counts, hidden))]
        rows.append((os.path.basename(os.path.normpath(root)), n, sets, counts, hidden))
    if args.cache:
        with open(args.cache, "w", encoding="utf-8") as f:
            json.dump(cache, f)
    print("| category | test objects | some part hidden | oracle label set right | oracle counts right |")
    print("|---|---|---|---|---|")
    for name, n, sets, counts, hidden in rows + [("**all**",) + tuple(totals)]:
        print("| %s | %d | %.1f %% | %.1f %% | %.1f %% |" % (name, n, 100 * hidden / n, 100 * sets / n, 100 * counts / n))
    return 0


if __name__ == "__main__":
    sys.exit(main())
