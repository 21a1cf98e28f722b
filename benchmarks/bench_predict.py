"""Warm photo -> ranked candidates time of img2cad.pipeline (what the server runs per photo,
the CAD build excepted), per fit mode, on one thread; prints a Markdown table.

    .venv/bin/python benchmarks/bench_predict.py [--runs 5] [--threads 1] [--retrieved 8 --retrieved 16]

Every model (stage 1, the assemblers, the encoder, the libraries) is loaded and run once
before timing. Per photo and mode the median of --runs calls of `pipeline.predict` on the
pre-processed photo, with the seconds per stage (stage 1, retrieval, stage 2, contact repair,
the fit) from the pipeline's own report; the modes (and each --retrieved count of library
programs) alternate within each run, so they see the same machine load, and `off` is the
baseline of the ratios.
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

from img2cad import pipeline  # noqa: E402
from img2cad.server import images, preprocess  # noqa: E402
from img2cad.server import pipeline as server_pipeline  # noqa: E402

PHOTOS = (("chair", "chair.jpg"), ("table", "table.jpg"), ("storagefurniture", "cabinet.jpg"))
MODES = ("off", "fast", "full")
STAGES = ("structure", "retrieve", "assemble", "contacts", "fit", "regularise")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--retrieved", type=int, action="append",
                   help="library programs among the candidates (repeatable: each is timed in the same runs; "
                        "default: pipeline.Options's)")
    args = p.parse_args()
    configs = [(mode, k) for k in (args.retrieved or [pipeline.Options.retrieved]) for mode in MODES]
    torch.set_num_threads(args.threads)
    models = pipeline.Models(server_pipeline.predictor_loader(None), server_pipeline.assembler_loader(None))
    rows = []
    for category, name in PHOTOS:
        rgb, alpha = images.load(os.path.join(REPO, "examples", "images", name), name)
        prepared = preprocess.prepare(rgb, alpha)
        times = {c: [] for c in configs}
        stages = {c: {s: [] for s in STAGES} for c in configs}
        best = {}
        for run in range(args.runs + 1):  # run 0 warms every model up
            for mode, k in configs:
                started = time.perf_counter()
                ranked, report = pipeline.predict(models, prepared.image, prepared.mask,
                                                  pipeline.Options(category=category, fit=mode, retrieved=k))
                if run:
                    times[mode, k].append(time.perf_counter() - started)
                    for s in STAGES:
                        stages[mode, k][s].append(report["seconds"].get(s, 0.0))
                best[mode, k] = ranked[0].program.metadata.get("fit", {}).get("iou")
        for mode, k in configs:
            seconds = statistics.median(times[mode, k])
            rows.append((name, mode, k, seconds, seconds / statistics.median(times["off", k]),
                         [statistics.median(stages[mode, k][s]) for s in STAGES], best[mode, k]))
    print("| photo | fit | library programs | s per photo | × off | " + " | ".join("%s s" % s for s in STAGES)
          + " | kept IoU |")
    print("|---|---|---:|---:|---:|" + "---:|" * len(STAGES) + "---:|")
    for name, mode, k, seconds, ratio, parts, iou in rows:
        print("| %s | %s | %d | %.2f | %.2f | %s | %s |" % (name, mode, k, seconds, ratio,
                                                          " | ".join("%.2f" % v for v in parts),
                                                          "—" if iou is None else "%.3f" % iou))


if __name__ == "__main__":
    main()
