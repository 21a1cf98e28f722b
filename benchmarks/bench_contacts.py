"""Contact repair on perturbed generated programs or stage-2 samples: #SCC before and after, and
the time of a repair.

    .venv/bin/python benchmarks/bench_contacts.py [-n 30] [--shift 15] [--seed 0]
    .venv/bin/python benchmarks/bench_contacts.py --source stage2 [-n 10] [--threads 2]

For the first n generated objects of each category (`data.sample.valid_object`, object seeds
0..n-1: #SCC 1 as drawn), `perturbed` moves every part by its own random offset (normal,
`--shift` mm on each axis) and puts the program back on the floor (its lowest point at z = 0,
as stage 2's assembler does); `stage2` renders the object (one view) and takes one sample of
the shipped assembler for its true structure. Then `fit.contacts.repair` runs. #SCC is
`metrics.connected_components` of the kernel's mesh (the convention of benchmark/scoring.py);
a program the kernel rejects is counted apart. The time is the repair call alone. Prints a
Markdown table.
"""

import argparse
import dataclasses
import os
import statistics
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)

from freecad_img2cad import program, structure  # noqa: E402
from img2cad import kernel, meshes, metrics  # noqa: E402
from img2cad.data import sample  # noqa: E402
from img2cad.fit import contacts  # noqa: E402


def moved(part, offset):
    """The part with every sketch plane moved by `offset`."""
    return dataclasses.replace(part, extrusions=tuple(dataclasses.replace(e, plane=dataclasses.replace(
        e.plane, origin=tuple(float(o + d) for o, d in zip(e.plane.origin, offset)))) for e in part.extrusions))


def perturbed(prog, rng, shift):
    """Every part moved by its own random offset, then the whole program back on the floor."""
    parts = tuple(moved(p, rng.normal(0.0, shift, 3)) for p in prog.parts)
    shaken = program.Program(prog.category, parts, prog.symmetry, dict(prog.metadata))
    return program.transformed(shaken, translation=(0.0, 0.0, -program.bounding_box(shaken)[0][2]))


def scc(prog):
    """#SCC of the program's mesh, or None when the kernel rejects it."""
    try:
        return metrics.connected_components(meshes.tessellate(kernel.build(prog)).mesh)
    except (program.ProgramError, ValueError):
        return None


def stage2_sample(category, seed):
    """One sample of the shipped assembler for a rendered view of the generated object."""
    from img2cad.stage2.assembler import load_assembler

    drawn = sample.generate(category, seed, views=1, size=256)
    assembler = load_assembler(None, category)
    return assembler.sample(drawn.views[0].image, structure.structure_of(drawn.program), n=1, seed=seed)[0]


def bench(category, args):
    rng = np.random.default_rng(args.seed)
    rows = {"before": [], "after": [], "ms": [], "rejected": 0, "changes": 0}
    for s in range(args.n):
        if args.source == "stage2":
            prog = stage2_sample(category, s)
        else:
            prog = perturbed(sample.valid_object(category, s)[2], rng, args.shift)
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
    parser.add_argument("--source", choices=("perturbed", "stage2"), default="perturbed")
    parser.add_argument("-n", type=int, default=30, help="objects per category")
    parser.add_argument("--shift", type=float, default=15.0, help="standard deviation of each part's offset, mm")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2, help="torch threads (stage2)")
    args = parser.parse_args()
    if args.source == "stage2":
        import torch

        torch.set_num_threads(args.threads)
    print("| category | objects | #SCC before | #SCC repaired | one piece after | changes / object "
          "| repair ms median / max | kernel rejected |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for category in program.CATEGORIES:
        r = bench(category, args)
        print("| %s | %d | %.2f | %.2f | %d / %d | %.1f | %.1f / %.1f | %d |" % (
            category, args.n, np.mean(r["before"]), np.mean(r["after"]), sum(v == 1 for v in r["after"]),
            len(r["after"]), r["changes"] / args.n, statistics.median(r["ms"]), max(r["ms"]), r["rejected"]))
    what = ("stage-2 samples (shipped weights, true structure, one rendered view)" if args.source == "stage2"
            else "parts moved by N(0, %g mm) per axis, seed %d" % (args.shift, args.seed))
    print("\n%s, Python %s, %d CPU(s)" % (what, sys.version.split()[0], os.cpu_count() or 0))


if __name__ == "__main__":
    main()
