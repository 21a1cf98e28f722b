"""Contact repair on perturbed generated programs: #SCC before and after, and the time of a repair.

    .venv/bin/python benchmarks/bench_contacts.py [-n 30] [--shift 15] [--seed 0]

For the first n generated objects of each category (`data.sample.valid_object`, object seeds
0..n-1: #SCC 1 as drawn), every part is moved by its own random offset (normal, `--shift` mm
on each axis), the program is put back on the floor (its lowest point at z = 0, as stage 2's
assembler does) and `fit.contacts.repair` runs on it. #SCC is `metrics.connected_components`
of the kernel's mesh (the convention of benchmark/scoring.py); a program the kernel rejects
is counted apart. The time is the repair call alone. Prints a Markdown table.
"""

import argparse
import os
import statistics
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)

from freecad_img2cad import program  # noqa: E402
from img2cad import kernel, meshes, metrics  # noqa: E402
from img2cad.data import sample  # noqa: E402
from img2cad.fit import contacts  # noqa: E402


def perturbed(prog, rng, shift):
    """Every part moved by its own random offset, then the whole program back on the floor."""
    parts = tuple(contacts._translated(p, rng.normal(0.0, shift, 3)) for p in prog.parts)
    moved = program.Program(prog.category, parts, prog.symmetry, dict(prog.metadata))
    return program.transformed(moved, translation=(0.0, 0.0, -program.bounding_box(moved)[0][2]))


def scc(prog):
    """#SCC of the program's mesh, or None when the kernel rejects it."""
    try:
        return metrics.connected_components(meshes.tessellate(kernel.build(prog)).mesh)
    except (program.ProgramError, ValueError):
        return None


def bench(category, n, shift, seed):
    rng = np.random.default_rng(seed)
    rows = {"before": [], "after": [], "ms": [], "rejected": 0, "changes": 0}
    for s in range(n):
        prog = perturbed(sample.valid_object(category, s)[2], rng, shift)
        start = time.perf_counter()
        repaired, report = contacts.repair(prog)
        rows["ms"].append(1e3 * (time.perf_counter() - start))
        rows["changes"] += len(report["changes"])
        before, after = scc(prog), scc(repaired)
        if before is None or after is None:
            rows["rejected"] += 1
            continue
        rows["before"].append(before)
        rows["after"].append(after)
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("-n", type=int, default=30, help="objects per category")
    parser.add_argument("--shift", type=float, default=15.0, help="standard deviation of each part's offset, mm")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print("| category | objects | #SCC perturbed | #SCC repaired | one piece after | changes / object "
          "| repair ms median / max | kernel rejected |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for category in program.CATEGORIES:
        r = bench(category, args.n, args.shift, args.seed)
        print("| %s | %d | %.2f | %.2f | %d / %d | %.1f | %.1f / %.1f | %d |" % (
            category, args.n, np.mean(r["before"]), np.mean(r["after"]), sum(v == 1 for v in r["after"]),
            len(r["after"]), r["changes"] / args.n, statistics.median(r["ms"]), max(r["ms"]), r["rejected"]))
    print("\nparts moved by N(0, %g mm) per axis, seed %d, Python %s" % (args.shift, args.seed, sys.version.split()[0]))


if __name__ == "__main__":
    main()
