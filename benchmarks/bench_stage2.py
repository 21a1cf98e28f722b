"""Stage 2 sampling speed per object, with and without symmetry guidance; prints a Markdown table.

    .venv/bin/python benchmarks/bench_stage2.py [--category chair] [-n 20] [--threads 2] [--steps 32]
                                                [--data /work/data/stage2/chair] [--split test] [--weights STEM]

For the first n objects of the split (ground-truth structure, one sample each, seed 0):
`flow` is the sampler alone (network forwards, and guidance when on: its set-up and every
guided step), `assembler` the whole `Assembler.sample` call (sampler, decoding, repair,
symmetry estimate, validation and the kernel build). Guided and unguided runs alternate on
each object in the same process, so both see the same machine load. Objects whose
structure has no symmetry are never guided; the table says how many were. CPU seconds
(all threads) are given beside the wall-clock medians, since the wall clock depends on
whatever else the machine runs.
"""

import argparse
import os
import statistics
import sys
import time

import torch

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)

from freecad_img2cad import structure  # noqa: E402
from img2cad.data import dataset  # noqa: E402
from img2cad.stage2 import encoding, examples, flow, guidance  # noqa: E402
from img2cad.stage2.assembler import load_assembler  # noqa: E402


def timed(fn):
    """(wall s, CPU s) of one call."""
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def sampler_only(assembler, image, struct, steps, guided):
    """What Assembler.sample runs before decoding: the batch, the guide and flow.sample."""
    template = encoding.template(struct, assembler.category)
    batch = examples.collate([template], None, assembler.inputs.of_photos([image]))

    def run():
        guide = guidance.Guide(struct, template, assembler.standardiser) if guided and struct.symmetry != "none" else None
        flow.sample(assembler.model, batch, steps=steps, shift=assembler.shift, seed=0, guide=guide)

    return run


def bench(assembler, records, steps):
    times = {(part, guided): [] for part in ("flow", "assembler") for guided in (False, True)}
    for r in records:
        image, struct = r.image(0), structure.structure_of(r.program())
        for guided in (False, True):
            times["flow", guided].append(timed(sampler_only(assembler, image, struct, steps, guided)))
            times["assembler", guided].append(
                timed(lambda: assembler.sample(image, struct, n=1, steps=steps, guidance=guided, seed=0)))
    return times


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--category", default="chair")
    parser.add_argument("-n", type=int, default=20, help="objects (the first n of the split)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=32)
    parser.add_argument("--data", help="dataset folder (default /work/data/stage2/<category>)")
    parser.add_argument("--split", default="test")
    parser.add_argument("--weights", help="assembler weights stem (default: the shipped ones)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    root = args.data or os.path.join("/work/data/stage2", args.category)
    records = [r for r in dataset.records(root, args.split) if r.category == args.category][:args.n]
    if not records:
        sys.exit("no %s objects of category %s in %s" % (args.split, args.category, root))
    assembler = load_assembler(args.weights, args.category)
    first = records[0]
    assembler.sample(first.image(0), structure.structure_of(first.program()), n=1, steps=2)  # warm-up
    times = bench(assembler, records, args.steps)
    guided = sum(structure.structure_of(r.program()).symmetry != "none" for r in records)
    print("| %s, %d objects (%d guided), %d steps, n = 1 | median wall s | median CPU s |" % (
        args.category, len(records), guided, args.steps))
    print("|---|---:|---:|")
    for part in ("flow", "assembler"):
        for g in (False, True):
            wall = statistics.median(w for w, _ in times[part, g])
            cpu = statistics.median(c for _, c in times[part, g])
            print("| %s, guidance %s | %.3f | %.3f |" % (part, "on" if g else "off", wall, cpu))
    print("\n%s split of %s, weights %s, %d torch thread(s), Python %s, %d CPU(s)" % (
        args.split, root, assembler.meta["id"], args.threads, sys.version.split()[0], os.cpu_count() or 0))


if __name__ == "__main__":
    main()
