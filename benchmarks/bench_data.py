"""Procedural data generation: throughput and the dataset's done-when figures; prints Markdown.

    .venv/bin/python benchmarks/bench_data.py [-n 300] [--workers 2] [--seed 0] [--views 2] [--size 512] [--out DIR]

For each category it runs `img2cad data generate` as a user would (a fresh folder, the
given workers, renders included), times the whole command (process start-up included),
and reads the dataset's own statistics: how many samples had to be regenerated, structure
diversity, labels never used, symmetry kinds, objects with cut extrusions.

On a shared machine the wall-clock rate depends on the other load, so the CPU time the
command and its workers used is reported too: `workers / (CPU s per sample)` is the rate
the same work reaches on that many otherwise idle cores.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

from freecad_img2cad import program

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
IMG2CAD = os.path.join(REPO, ".venv", "bin", "img2cad")


def bench(category, args, root):
    out = os.path.join(root, category)
    command = [IMG2CAD, "data", "generate", "--category", category, "-n", str(args.n), "--out", out,
               "--seed", str(args.seed), "--workers", str(args.workers), "--views", str(args.views), "--size", str(args.size)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(command, check=True, stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    seconds = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    with open(os.path.join(out, "manifest.json"), encoding="utf-8") as f:
        manifest = json.load(f)
    st = manifest["statistics"]
    rejected = sum(len(s["rejected"]) for s in manifest["samples"])
    return {
        "category": category, "n": args.n, "seconds": seconds, "rate": args.n / seconds, "cpu": cpu / args.n,
        "rejected": rejected, "first_try": 1.0 - st["regenerated"] / args.n,
        "diversity": st["structure_diversity"], "missing": st["missing_labels"],
        "labels": "%d/%d" % (len(program.VOCABULARY[category]) - len(st["missing_labels"]), len(program.VOCABULARY[category])),
        "symmetry": " ".join("%s %d" % kv for kv in st["symmetry"].items()),
        "cuts": st["cut_fraction"], "parts": st["parts"]["mean"],
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("-n", type=int, default=300)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--views", type=int, default=2)
    p.add_argument("--size", type=int, default=512)
    p.add_argument("--out", default=None, help="keep the datasets here (default: a temporary folder)")
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-data-") as tmp:
        root = args.out or tmp
        rows = [bench(c, args, root) for c in program.CATEGORIES]
    print("%d objects per category, seed %d, %d workers, %d views of %d px\n" % (args.n, args.seed, args.workers, args.views, args.size))
    print("| category | samples/s | seconds | CPU s/sample | built on 1st draw | rejected draws | distinct structures "
          "| labels used | symmetry | objects with cuts | mean parts |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print("| %s | %.2f | %.0f | %.3f | %.1f %% | %d | %.1f %% | %s | %s | %.1f %% | %.1f |" % (
            r["category"], r["rate"], r["seconds"], r["cpu"], 100 * r["first_try"], r["rejected"], 100 * r["diversity"],
            r["labels"], r["symmetry"], 100 * r["cuts"], r["parts"]))
    n = sum(r["n"] for r in rows)
    cpu = sum(r["cpu"] * r["n"] for r in rows) / n
    print("\nAll categories: %.2f samples/s wall clock; %.3f CPU s per sample, i.e. %.2f samples/s on %d idle cores."
          % (n / sum(r["seconds"] for r in rows), cpu, args.workers / cpu, args.workers))
    return 0 if all(not r["missing"] and r["diversity"] >= 0.6 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
