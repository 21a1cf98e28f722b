"""Structure-prediction metrics: how far a predicted Structure is from the true one.

Parts are matched by name (label and instance), as Structure equality does.
"""

import statistics
import time
from collections import Counter


def _commands(part):
    """A part's command types in order: per extrusion its operation, loops and extent type."""
    out = []
    for ext in part.extrusions:
        out.append("op:" + ext.operation)
        for loop in ext.loops:
            out.append("<SOL>")
            out.extend(loop)
        out.append("E:" + ext.extent)
    return out


def structure_metrics(predicted, truth):
    """dict of rates over paired lists of Structures (same length, at least one pair).

    exact: the whole structure equal; part_count: same number of parts; label_set: the same
    labels present; label_counts: every label's instance count right (what one view can
    determine, benchmarks/structure_ceiling.py); category and
    symmetry (type and order): equal; part_commands: share of true parts that exist in
    the prediction with exactly the same command types; command_tokens: share of the true
    parts' command types predicted at the same position in the same-named part;
    labels: per label, precision and recall of instance counts."""
    if len(predicted) != len(truth) or not truth:
        raise ValueError("need equally many predictions and truths, at least one (got %d and %d)"
                         % (len(predicted), len(truth)))
    n = len(truth)
    same_parts = same_tokens = true_parts = true_tokens = same_sets = same_counts = 0
    hits, guessed, wanted = Counter(), Counter(), Counter()
    for p, t in zip(predicted, truth):
        named = {part.name: part for part in p.parts}
        for part in t.parts:
            true_parts += 1
            want = _commands(part)
            true_tokens += len(want)
            other = named.get(part.name)
            if other is None:
                continue
            got = _commands(other)
            same_parts += got == want
            same_tokens += sum(a == b for a, b in zip(got, want))
        pc, tc = Counter(x.label for x in p.parts), Counter(x.label for x in t.parts)
        same_sets += set(pc) == set(tc)
        same_counts += pc == tc
        guessed.update(pc)
        wanted.update(tc)
        hits.update({label: min(pc[label], tc[label]) for label in pc})
    labels = {}
    for label in sorted(set(guessed) | set(wanted)):
        labels[label] = {"precision": round(hits[label] / guessed[label], 4) if guessed[label] else None,
                         "recall": round(hits[label] / wanted[label], 4) if wanted[label] else None,
                         "true_instances": wanted[label]}
    return {
        "n": n,
        "exact": _rate(sum(p == t for p, t in zip(predicted, truth)), n),
        "part_count": _rate(sum(len(p.parts) == len(t.parts) for p, t in zip(predicted, truth)), n),
        "label_set": _rate(same_sets, n),
        "label_counts": _rate(same_counts, n),
        "category": _rate(sum(p.category == t.category for p, t in zip(predicted, truth)), n),
        "symmetry": _rate(sum((p.symmetry, p.order) == (t.symmetry, t.order) for p, t in zip(predicted, truth)), n),
        "part_commands": _rate(same_parts, true_parts),
        "command_tokens": _rate(same_tokens, true_tokens),
        "labels": labels,
    }


def _rate(k, n):
    return round(k / n, 4) if n else None


def median_seconds(work, images, clock=time.perf_counter):
    """Median time of `work(image)` over the images (e.g. a predictor's `predict`, n=1), after one
    warm-up call. `clock`: wall time by default; time.process_time for the CPU time, which other
    jobs on the machine do not inflate."""
    work(images[0])
    times = []
    for image in images:
        start = clock()
        work(image)
        times.append(clock() - start)
    return round(statistics.median(times), 4)
